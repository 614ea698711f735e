"""sim.path (Mitsuba 3): camera match, radiance units, and agreement with our engine.

Noise model of the comparisons (pocket floor regions of ``m`` pixels, eroded 0.3 mm away
from the pocket walls so that a pixel of edge disagreement cannot enter):

- path engine: each pixel is a mean of ``spp`` independent samples; the region mean's
  standard error is measured from the pixels themselves, ``sd(path - reference) / sqrt(m)``
  (the reference removes the geometry's own variation across the floor);
- our estimate: each value is a mean over ``n_rays`` paths whose value lies in [0, 1]
  (a path that escapes after j hits adds albedo**j), so its standard deviation is at most
  ``sqrt(E (1 - E) / n_rays)`` (Bhatia-Davis; stratified directions only lower it), times
  the albedo in gray. The floor points share one direction set, so this error is not
  divided by ``sqrt(m)``.

The tolerance is ``Z`` times the two combined. Measured (path seed 1, spp 256, 48 x 48 px,
ours 4096 rays): path - ours per pocket floor -0.004 to +0.009 (RMS 0.005 over the 12
pocket/bounce pairs) at bounces 0, 1 and 3, against tolerances of 0.019-0.035; open
surface 0.8698 (path) against 0.8700 (ao), standard error 0.0004.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, maximum_filter, minimum_filter

from carve.pockets import Pocket, pocketed_plate
from sim import irradiance
from sim.camera import Camera
from sim.errors import InputError
from sim.path import (
    SKY_FIRST_RAYS,
    _fields_one_by_one,
    load_mitsuba,
    max_depth_for,
    mitsuba_available,
    mitsuba_scene,
    path_light_fields,
    path_radiance,
)
from sim.rays import engine_for
from sim.render import DirectionalLight, render

pytestmark = pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")

ALBEDO = 0.87
#: z-score of every sampling tolerance here.
Z = 4.0
#: Path samples per pixel of the comparison renders.
SPP = 256
#: Rays per point of our reference values (irradiance at pocket floor points).
N_RAYS = 4096
#: Half side of the floor-centre regions compared, mm (pockets are 1.2 mm wide).
FLOOR_HALF_MM = 0.3
#: The ao engine against sim.irradiance at the same points, rays and seed (hit points
#: differ by float32 rounding, which may flip a grazing ray or two of the 4096).
SAME_ESTIMATE_TOL = 2.0 * ALBEDO / N_RAYS
#: float32 rounding of Mitsuba's deterministic (noise-free) radiance.
FLOAT32_TOL = 1e-5

POCKETS = (
    Pocket(1.0, 1.0, 1.2, 1.2, 1.0),
    Pocket(3.6, 1.0, 1.2, 1.2, 1.5),
    Pocket(1.0, 3.6, 1.2, 1.2, 2.0),
    Pocket(3.6, 3.6, 1.2, 1.2, 1.2),
)
THICKNESS = 3.0
PLATE = pocketed_plate(6.0, 6.0, THICKNESS, POCKETS)
VIEW = Camera.look_at((3.0, 3.0, 10.0), (3.0, 3.0, THICKNESS), width_mm=6.0, resolution=(48, 48))


def _regions():
    """Per pocket, the pixel indices (flat) whose centre ray hits its floor's centre region."""
    origins, directions = VIEW.rays()
    hits = engine_for(PLATE).first_hit(origins, directions)
    p = hits.points
    out = []
    for pk in POCKETS:
        cx, cy = pk.x + pk.w / 2, pk.y + pk.h / 2
        sel = (np.abs(p[:, 0] - cx) <= FLOOR_HALF_MM) & (np.abs(p[:, 1] - cy) <= FLOOR_HALF_MM)
        sel &= np.abs(p[:, 2] - (THICKNESS - pk.depth)) < 1e-6
        out.append(np.flatnonzero(sel))
    return p, out


@pytest.fixture(scope="module")
def floors():
    points, regions = _regions()
    assert all(len(r) >= 16 for r in regions)
    return points, regions


@pytest.fixture(scope="module")
def path_grays():
    """Path renders of the pocketed plate at 0, 1 and 3 bounces (lambertian-0.87: gray = radiance)."""
    return {
        k: render(PLATE, VIEW, engine="path", material="lambertian-0.87", bounces=k, spp=SPP, seed=1).gray.ravel()
        for k in (0, 1, 3)
    }


def _reference(points, region, bounces):
    normals = np.tile([0.0, 0.0, 1.0], (len(region), 1))
    E = irradiance(PLATE, points[region], normals, albedo=ALBEDO, bounces=bounces, n_rays=N_RAYS, seed=0)
    return ALBEDO * E


def _tolerance(path_values, reference):
    se_path = np.std(path_values - reference, ddof=1) / np.sqrt(len(reference))
    mu = float(np.clip(reference.mean() / ALBEDO, 0.0, 1.0))
    se_ours = ALBEDO * np.sqrt(mu * (1.0 - mu) / N_RAYS)
    return Z * float(np.hypot(se_path, se_ours))


def test_max_depth_is_bounces_plus_two():
    assert [max_depth_for(k) for k in (0, 1, 3)] == [2, 3, 5]
    assert max_depth_for(None) == -1
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(InputError):
            max_depth_for(bad)


@pytest.mark.parametrize(
    "camera",
    [
        Camera.view_along((2.5, 3.0, 3.0), (0, 0, -1), distance=12.0, tilt_deg=35.0, azimuth_deg=20.0,
                          width_mm=7.0, resolution=(40, 30)),
        Camera.look_at((-3.0, 1.0, 9.0), (2.0, 3.5, 2.0), fov_deg=40.0, resolution=(36, 36)),
    ],
    ids=["ortho-tilted", "perspective"],
)
def test_mitsuba_sees_what_our_camera_rays_see(camera):
    s, spp = 4, 16
    origins, directions = camera.rays(s)
    ours = engine_for(PLATE).first_hit(origins, directions).hit
    cov = ours.reshape(camera.height_px, s, camera.width_px, s).mean(axis=(1, 3))
    alpha = path_radiance(PLATE, camera, albedo=ALBEDO, bounces=0, spp=spp, seed=0).alpha
    # away from the silhouette (3 x 3 neighbourhood all in or all out) coverage is exact
    full = minimum_filter(cov, size=3, mode="nearest") == 1.0
    empty = maximum_filter(cov, size=3, mode="nearest") == 0.0
    assert full.sum() > 100 and empty.sum() > 10
    assert np.all(alpha[full] == 1.0) and np.all(alpha[empty] == 0.0)
    # along it the covered areas agree within the sampling of both (each <= 1/4 variance a sample)
    edge = ~(full | empty)
    sd = np.sqrt(edge.sum() * (0.25 / (s * s) + 0.25 / spp))
    assert abs(alpha.sum() - cov.sum()) < Z * sd


def test_open_surface_radiance_is_albedo_times_ambient():
    cam = Camera.look_at((3.0, 3.0, 10.0), (3.0, 0.5, THICKNESS), width_mm=0.8, resolution=(16, 16))  # open strip
    out = path_radiance(PLATE, cam, albedo=ALBEDO, ambient=0.5, bounces=None, spp=32, seed=2)
    values = out.radiance.ravel()
    assert np.all(out.alpha == 1.0)
    assert abs(values.mean() - ALBEDO * 0.5) < Z * values.std(ddof=1) / np.sqrt(values.size)


def test_directional_light_units_and_two_sided_surfaces():
    light = DirectionalLight((0.0, 0.6, 0.8), irradiance=0.5)
    cam = Camera.look_at((3.0, 3.0, 10.0), (3.0, 0.5, THICKNESS), width_mm=0.8, resolution=(8, 8))
    out = path_radiance(PLATE, cam, albedo=ALBEDO, ambient=0.0, light=light, bounces=0, spp=4)
    np.testing.assert_allclose(out.radiance, ALBEDO * 0.5 * 0.8, atol=FLOAT32_TOL)
    inverted = PLATE.copy()
    inverted.invert()
    flipped = path_radiance(inverted, cam, albedo=ALBEDO, ambient=0.0, light=light, bounces=0, spp=4)
    np.testing.assert_allclose(flipped.radiance, out.radiance, atol=FLOAT32_TOL)


def test_direct_light_engines_agree_on_floors_and_open_surface(floors, path_grays):
    """bounces = 0 (max_depth 2) under the uniform sky: radiance = albedo x AO."""
    points, regions = floors
    ao_image = render(PLATE, VIEW, material="lambertian-0.87", bounces=0, n_rays=N_RAYS, supersample=1).gray.ravel()
    for region in regions:
        ours = ao_image[region]
        path = path_grays[0][region]
        assert abs(path.mean() - ours.mean()) < _tolerance(path, ours)
        # the ao engine's pixel is albedo * sim.irradiance at its hit point (same rays and seed)
        np.testing.assert_allclose(ours, _reference(points, region, 0), atol=SAME_ESTIMATE_TOL)
    # open top surface, eroded by a pixel: pixels that straddle a pocket edge are left out
    top = (np.abs(points[:, 2] - THICKNESS) < 1e-6).reshape(VIEW.shape)
    top = binary_erosion(top, np.ones((3, 3), bool)).ravel()
    np.testing.assert_allclose(ao_image[top], ALBEDO, atol=1e-12)
    open_path = path_grays[0][top]
    assert abs(open_path.mean() - ALBEDO) < Z * open_path.std(ddof=1) / np.sqrt(open_path.size)


@pytest.mark.parametrize("bounces", [1, 3])
def test_bounced_irradiance_agrees_with_path_pocket_by_pocket(floors, path_grays, bounces):
    points, regions = floors
    for pk, region in zip(POCKETS, regions):
        ref = _reference(points, region, bounces)
        path = path_grays[bounces][region]
        assert abs(path.mean() - ref.mean()) < _tolerance(path, ref), f"pocket {pk.depth} mm deep"


def test_more_bounces_give_lighter_pockets_in_the_path_engine(floors, path_grays):
    _, regions = floors
    for region in regions:
        means = [path_grays[k][region].mean() for k in (0, 1, 3)]
        sds = [path_grays[k][region].std(ddof=1) / np.sqrt(len(region)) for k in (0, 1, 3)]
        for i in range(2):
            assert means[i + 1] - means[i] > -Z * np.hypot(sds[i], sds[i + 1])
        assert means[2] - means[0] > Z * np.hypot(sds[0], sds[2])


def test_bad_scene_settings_raise():
    with pytest.raises(InputError):
        mitsuba_scene(PLATE, VIEW, albedo=0.0)
    with pytest.raises(InputError):
        mitsuba_scene(PLATE, VIEW, albedo=ALBEDO, ambient=-1.0)
    with pytest.raises(InputError):
        mitsuba_scene(PLATE, VIEW, albedo=ALBEDO, bounces=-2)
    with pytest.raises(InputError):
        path_radiance(PLATE, VIEW, albedo=ALBEDO, spp=0)


#: (elevation, azimuth) degrees of the lamps traced on one set of paths; two light the floors.
LAMPS_DEG = ((70.0, 0.0), (55.0, 120.0), (30.0, 240.0))


def _towards(elevation, azimuth):
    el, az = np.radians(elevation), np.radians(azimuth)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


@pytest.mark.parametrize("bounces", [0, None])
def test_light_fields_are_each_lights_own_trace(floors, bounces):
    """path_light_fields: the sky's image and each lamp's, as Mitsuba's ``path`` traces each light
    alone (floor by floor within the noise of both), exact on the open top, where the sky's light is
    the albedo and a lamp's its cosine times the albedo."""
    points, regions = floors
    dirs = np.array([_towards(*lamp) for lamp in LAMPS_DEG])
    spp = 64
    joint = path_light_fields(PLATE, VIEW, dirs, albedo=ALBEDO, ambient=0.5, bounces=bounces, spp=spp, seed=3)
    alone = _fields_one_by_one(PLATE, VIEW, dirs, albedo=ALBEDO, ambient=0.5, bounces=bounces, spp=spp, seed=7,
                               start=0.0)
    assert joint.integrator == ("diffuse-paths" if load_mitsuba().variant().startswith("llvm") else "path")
    assert alone.integrator == "path" and SKY_FIRST_RAYS[bounces is None] == (1 if bounces is None else 2)
    assert joint.lamps.shape == (len(dirs), *VIEW.shape) and joint.sky.shape == VIEW.shape
    np.testing.assert_array_equal(joint.alpha, alone.alpha)  # every pixel fully in the plate
    top = (np.abs(points[:, 2] - THICKNESS) < 1e-6).reshape(VIEW.shape)
    top = binary_erosion(top, np.ones((3, 3), bool))
    if joint.integrator == "diffuse-paths":  # Mitsuba's own samples the sky's direction too: not exact
        np.testing.assert_allclose(joint.sky[top], ALBEDO * 0.5, atol=FLOAT32_TOL)
    lit_floors = 0
    for j, image in enumerate([joint.sky, *joint.lamps]):
        if j:
            np.testing.assert_allclose(image[top], ALBEDO * dirs[j - 1][2], atol=FLOAT32_TOL)
        other = [alone.sky, *alone.lamps][j]
        for region in regions:
            a, b = image.ravel()[region], other.ravel()[region]
            se = np.hypot(a.std(ddof=1), b.std(ddof=1)) / np.sqrt(len(region))
            assert abs(a.mean() - b.mean()) <= Z * se + FLOAT32_TOL, (j, bounces)
            lit_floors += j > 0 and b.mean() > 0.05
    assert lit_floors >= 2  # the lamps' comparison is not only of dark floors


@pytest.mark.parametrize("bounces", [0, None])
def test_light_fields_count_the_rays_they_trace(bounces):
    """On an open strip of the plate every camera sample casts its camera ray, a shadow ray a lamp
    (both face up), the first vertex's extra sky rays and one bounce, which escapes; the count goes
    to the ray tally's ``path``."""
    from sim.rays import ray_tally

    if not load_mitsuba().variant().startswith("llvm"):
        pytest.skip("Mitsuba's own path integrator counts no rays")
    cam = Camera.look_at((3.0, 3.0, 10.0), (3.0, 0.5, THICKNESS), width_mm=0.8, resolution=(16, 16))  # open strip
    dirs = np.array([_towards(70.0, 0.0), _towards(40.0, 200.0)])
    spp = 8
    before = ray_tally().snapshot()
    out = path_light_fields(PLATE, cam, dirs, albedo=ALBEDO, ambient=1.0, bounces=bounces, spp=spp, seed=1)
    after = ray_tally().snapshot()
    samples = cam.width_px * cam.height_px * spp
    assert out.rays == (2 * samples, (len(dirs) + SKY_FIRST_RAYS[bounces is None] - 1) * samples)
    assert (after["path_intersect"] - before["path_intersect"], after["path_occluded"] - before["path_occluded"]) \
        == out.rays
    assert (after["occluded"], after["intersect"]) == (before["occluded"], before["intersect"])


def test_light_fields_refuse_bad_lights():
    for bad in ([0.0, 0.0, 0.0], [[np.nan, 0.0, 1.0]]):
        with pytest.raises(InputError):
            path_light_fields(PLATE, VIEW, bad, albedo=ALBEDO, spp=1)
    with pytest.raises(InputError):
        path_light_fields(PLATE, VIEW, albedo=ALBEDO, ambient=-1.0, spp=1)
