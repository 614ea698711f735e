"""sim.render: the ao engine's shading, lights, post-processing, the path engine on a flat
plate, and bad input. Engine-against-engine agreement lives in test_path.py."""

from __future__ import annotations

import numpy as np
import pytest

from carve.pockets import Pocket, pocketed_plate
from sim.camera import Camera
from sim.color import to_uint8_srgb
from sim.errors import InputError, MeshError, ProfileError
from sim.material import get_material
from sim.path import mitsuba_available
from sim.render import RENDER_ENGINES, DirectionalLight, render

#: Exact arithmetic on an open surface (no sampling involved), linear gray.
EXACT_TOL = 1e-12
#: Path engine: standard deviation of one sample's radiance on an open flat surface under the
#: uniform sky, in units of albedo * ambient (multiple importance sampling spread; measured 0.24).
PATH_FLAT_SAMPLE_SD = 0.3
#: z-score for sampling tolerances.
Z = 4.0
#: Relative tolerance on the measured standard deviation of the added sensor noise
#: (2304 pixels: the standard error of a sample standard deviation is 1.5 %).
NOISE_SD_RTOL = 0.06

needs_mitsuba = pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")

PLATE = pocketed_plate(4.0, 4.0, 1.0)
#: Views inside the flat plate's top face.
TOP_ORTHO = Camera.look_at((2.0, 2.0, 6.0), (2.0, 2.0, 1.0), width_mm=3.0, resolution=(24, 24))
TOP_PERSP = Camera.view_along((2.0, 2.0, 1.0), (0, 0, -1), distance=8.0, tilt_deg=25.0, azimuth_deg=30.0,
                              fov_deg=12.0, resolution=(24, 20))
DEEP = Pocket(1.4, 1.4, 1.2, 1.2, 2.0)
POCKETED = pocketed_plate(4.0, 4.0, 3.0, [DEEP])
POCKET_VIEW = Camera.look_at((2.0, 2.0, 8.0), (2.0, 2.0, 3.0), width_mm=4.0, resolution=(32, 32))


def _floor_centre(camera: Camera, pocket: Pocket, half_mm: float) -> np.ndarray:
    """(H, W) bool: pixels whose centres fall within ``half_mm`` of the pocket's centre."""
    origins, _ = camera.rays()
    cx, cy = pocket.x + pocket.w / 2, pocket.y + pocket.h / 2
    sel = (np.abs(origins[:, 0] - cx) <= half_mm) & (np.abs(origins[:, 1] - cy) <= half_mm)
    return sel.reshape(camera.shape)


def _open_top(camera: Camera, pocket: Pocket, margin_mm: float) -> np.ndarray:
    origins, _ = camera.rays()
    x, y = origins[:, 0], origins[:, 1]
    outside = (x < pocket.x - margin_mm) | (x > pocket.x + pocket.w + margin_mm) | (y < pocket.y - margin_mm) | (
        y > pocket.y + pocket.h + margin_mm
    )
    return outside.reshape(camera.shape)


@pytest.mark.parametrize("material", ["pla-white-measured", "lambertian-0.87"])
@pytest.mark.parametrize("camera", [TOP_ORTHO, TOP_PERSP], ids=["ortho", "persp-tilted"])
def test_flat_plate_renders_uniformly_at_gray_of_one(material, camera):
    out = render(PLATE, camera, material=material, n_rays=16, supersample=2)
    expected = float(get_material(material).gray(1.0))
    assert out.gray.shape == camera.shape and out.hit.all() and np.all(out.coverage == 1.0)
    np.testing.assert_allclose(out.gray, expected, atol=EXACT_TOL)
    assert out.engine == "ao" and out.material.name == material


def test_inward_wound_mesh_renders_the_same():
    inverted = PLATE.copy()
    inverted.invert()
    a = render(PLATE, TOP_ORTHO, n_rays=16)
    b = render(inverted, TOP_ORTHO, n_rays=16)
    np.testing.assert_allclose(b.gray, a.gray, atol=EXACT_TOL)


def test_pla_white_flat_plate_is_8bit_196():
    out = render(PLATE, TOP_ORTHO, n_rays=8)  # default material: pla-white-measured, 195.6 at E = 1
    img = out.to_uint8()
    assert img.dtype == np.uint8 and img.shape == TOP_ORTHO.shape
    assert np.all(img == 196)
    np.testing.assert_array_equal(img, to_uint8_srgb(out.gray))


def test_background_and_coverage_at_the_plate_edge():
    wide = Camera.look_at((2.0, 2.0, 6.0), (2.0, 2.0, 1.0), width_mm=6.0, resolution=(24, 24))  # plate: 4 of 6 mm
    out = render(PLATE, wide, material="lambertian-0.87", n_rays=8, supersample=2, background=0.25)
    missed = out.coverage == 0
    assert np.all(out.gray[missed] == 0.25)
    # 4 mm of 6 mm at 4 px/mm: 16 x 16 pixels are covered, the edges fall on pixel borders
    assert out.hit.sum() == 16 * 16 and set(np.unique(out.coverage)) == {0.0, 1.0}
    off = Camera.look_at((2.125, 2.0, 6.0), (2.125, 2.0, 1.0), width_mm=6.0, resolution=(24, 24))
    half = render(PLATE, off, n_rays=8, supersample=2).coverage
    # shifted by half a pixel: the side edges fall between the 2 x 2 samples of a column
    assert set(np.unique(half)) == {0.0, 0.5, 1.0}


def test_directional_light_from_above_adds_exactly_its_irradiance():
    material = get_material("lambertian-0.87")
    base = render(PLATE, TOP_ORTHO, material=material, ambient=0.5, n_rays=8)
    lit = render(PLATE, TOP_ORTHO, material=material, ambient=0.5, n_rays=8,
                 light=DirectionalLight((0, 0, 1), irradiance=0.4))
    np.testing.assert_allclose(lit.gray - base.gray, material.albedo * 0.4, atol=EXACT_TOL)
    below = render(PLATE, TOP_ORTHO, material=material, ambient=0.5, n_rays=8,
                   light=DirectionalLight((0, 0.3, -1), irradiance=0.4))
    np.testing.assert_allclose(below.gray, base.gray, atol=EXACT_TOL)


def test_shadow_rays_darken_a_deep_pocket_floor():
    material = get_material("lambertian-0.87")
    floor = _floor_centre(POCKET_VIEW, DEEP, 0.3)
    top = _open_top(POCKET_VIEW, DEEP, 0.2)
    # direct light only (bounces=0): the shadow rays alone decide
    overhead = render(POCKETED, POCKET_VIEW, material=material, ambient=0.0, n_rays=4, bounces=0,
                      light=DirectionalLight((0, 0, 1), irradiance=1.0))
    np.testing.assert_allclose(overhead.gray[floor], 0.87, atol=EXACT_TOL)
    # 60 degrees from vertical: the 2 mm walls shade 3.5 mm, more than the 1.2 mm floor
    slanted_light = DirectionalLight((np.sin(np.pi / 3), 0, np.cos(np.pi / 3)), irradiance=1.0)
    slanted = render(POCKETED, POCKET_VIEW, material=material, ambient=0.0, n_rays=4, bounces=0, light=slanted_light)
    np.testing.assert_allclose(slanted.gray[floor], 0.0, atol=EXACT_TOL)
    np.testing.assert_allclose(slanted.gray[top], 0.87 * 0.5, atol=1e-9)
    # with the material's bounces the shaded floor gets the lamp's light off the lit wall
    bounced = render(POCKETED, POCKET_VIEW, material=material, ambient=0.0, n_rays=64, light=slanted_light)
    assert np.all(bounced.gray[floor] > 0.0)
    np.testing.assert_allclose(bounced.gray[top], 0.87 * 0.5, atol=1e-9)


def test_more_bounces_never_darken_the_ao_engine():
    grays = [render(POCKETED, POCKET_VIEW, material="lambertian-0.87", bounces=k, n_rays=32).gray for k in (0, 1, 3)]
    floor = _floor_centre(POCKET_VIEW, DEEP, 0.3)
    for darker, lighter in zip(grays, grays[1:]):
        assert np.all(lighter >= darker - EXACT_TOL)
        assert lighter[floor].mean() > darker[floor].mean()


def test_same_seed_same_image_and_seeded_noise():
    material = get_material("lambertian-0.87")
    cam = Camera.look_at((2.0, 2.0, 6.0), (2.0, 2.0, 1.0), width_mm=3.0, resolution=(48, 48))
    clean = render(PLATE, cam, material=material, ambient=0.5, n_rays=4, supersample=1)
    a = render(PLATE, cam, material=material, ambient=0.5, n_rays=4, supersample=1, noise_sigma=0.05, seed=7)
    b = render(PLATE, cam, material=material, ambient=0.5, n_rays=4, supersample=1, noise_sigma=0.05, seed=7)
    c = render(PLATE, cam, material=material, ambient=0.5, n_rays=4, supersample=1, noise_sigma=0.05, seed=8)
    np.testing.assert_array_equal(a.gray, b.gray)
    assert not np.array_equal(a.gray, c.gray)
    assert abs((a.gray - clean.gray).std() / 0.05 - 1.0) < NOISE_SD_RTOL
    assert 0.0 <= a.gray.min() and a.gray.max() <= 1.0


def test_blur_keeps_a_uniform_image_and_smooths_pockets():
    flat = render(PLATE, TOP_ORTHO, material="lambertian-0.87", n_rays=8, blur_sigma_px=1.5)
    np.testing.assert_allclose(flat.gray, 0.87, atol=1e-9)
    sharp = render(POCKETED, POCKET_VIEW, material="lambertian-0.87", bounces=0, n_rays=16)
    soft = render(POCKETED, POCKET_VIEW, material="lambertian-0.87", bounces=0, n_rays=16, blur_sigma_px=1.5)
    assert soft.gray.std() < sharp.gray.std()
    assert np.abs(np.diff(soft.gray, axis=1)).max() < np.abs(np.diff(sharp.gray, axis=1)).max()


@needs_mitsuba
def test_path_engine_flat_plate_is_uniform_within_its_noise():
    spp = 64
    out = render(PLATE, TOP_ORTHO, engine="path", material="lambertian-0.87", spp=spp, seed=3)
    assert out.hit.all() and out.engine == "path" and out.samples == spp
    pixel_sd = PATH_FLAT_SAMPLE_SD * 0.87 / np.sqrt(spp)
    assert out.gray.std() < pixel_sd
    assert abs(out.gray.mean() - 0.87) < Z * pixel_sd / np.sqrt(out.gray.size)


@needs_mitsuba
@pytest.mark.parametrize("material", ["pla-white-measured", "lambertian-0.87"])
def test_a_path_trace_made_already_is_finished_as_render_finishes_it(material):
    """sim.render.path_render_of: the trace render() makes, given to it, gives render()'s image to the bit."""
    from sim.denoise import smooth_on_surfaces, surface_guide
    from sim.path import path_radiance
    from sim.render import path_irradiance, path_render_of

    mat = get_material(material)
    kw = dict(spp=16, seed=4, blur_sigma_px=0.8, noise_sigma=0.01, background=0.2)
    made = render(POCKETED, POCKET_VIEW, engine="path", material=mat, denoise_px=2.0, **kw)
    trace = path_radiance(POCKETED, POCKET_VIEW, albedo=mat.albedo, bounces=mat.bounces, spp=16, seed=4)
    alpha = trace.alpha.astype(np.float64)
    E = smooth_on_surfaces(path_irradiance(trace.radiance, alpha, mat.albedo), surface_guide(POCKETED, POCKET_VIEW),
                           sigma_px=2.0, weight=alpha)
    given = path_render_of(E, alpha, POCKET_VIEW, material=mat, denoise_px=2.0, **kw)
    np.testing.assert_array_equal(given.gray, made.gray)
    np.testing.assert_array_equal(given.coverage, made.coverage)
    assert given.settings == made.settings and (given.engine, given.samples) == (made.engine, made.samples)
    with pytest.raises(InputError):
        path_render_of(E[:-1], alpha[:-1], POCKET_VIEW, material=mat, spp=16)


def test_engines_are_named():
    assert set(RENDER_ENGINES) == {"ao", "path"}


@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(engine="raytrace"), InputError),
        (dict(material="unobtainium"), ProfileError),
        (dict(material=0.87), InputError),
        (dict(bounces="lots"), InputError),
        (dict(bounces=-1), InputError),
        (dict(bounces=1.5), InputError),
        (dict(ambient=-1.0), InputError),
        (dict(noise_sigma=-0.1), InputError),
        (dict(blur_sigma_px=float("nan")), InputError),
        (dict(background=2.0), InputError),
        (dict(supersample=0), InputError),
        (dict(n_rays=0), InputError),
        (dict(spp=0), InputError),
        (dict(seed=-1), InputError),
        (dict(light=(0, 0, 1)), InputError),
    ],
)
def test_bad_render_settings_raise(kwargs, error):
    with pytest.raises(error):
        render(PLATE, TOP_ORTHO, **kwargs)


def test_bad_scene_raises():
    with pytest.raises(MeshError):
        render("plate.stl", TOP_ORTHO)
    with pytest.raises(InputError):
        render(PLATE, "camera")
    with pytest.raises(InputError):
        DirectionalLight((0, 0, 0))
    with pytest.raises(InputError):
        DirectionalLight((0, 0, 1), irradiance=-1.0)
    with pytest.raises(InputError):
        Camera.look_at((2, 2, 6), (2, 2, 1), width_mm=3.0, resolution=(0, 24))
