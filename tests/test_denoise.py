"""sim.denoise: path-traced irradiance smoothed within each surface, never across a rim."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from carve.pockets import Pocket, pocketed_plate
from sim.camera import Camera
from sim.denoise import SurfaceGuide, smooth_on_surfaces, surface_guide
from sim.errors import InputError


@pytest.fixture(scope="module")
def pocket_view():
    """A 6 x 6 mm pocket 2 mm deep seen straight down: E = 1 on the top, 0.1 on the floor."""
    mesh = pocketed_plate(20.0, 20.0, 5.0, [Pocket(7.0, 7.0, 6.0, 6.0, 2.0)])
    camera = Camera.look_at((10.0, 10.0, 50.0), (10.0, 10.0, 5.0), width_mm=10.0, resolution=(80, 80))
    guide = surface_guide(mesh, camera)
    floor = guide.hit & (guide.points[..., 2] < 4.0)
    return guide, floor


def _noisy(truth, seed=0, relative=0.5):
    rng = np.random.default_rng(seed)
    return truth * (1.0 + relative * rng.standard_normal(truth.shape))


def test_the_floor_keeps_its_irradiance_at_the_rim_while_its_noise_falls(pocket_view):
    guide, floor = pocket_view
    assert guide.hit.all() and 0.2 < floor.mean() < 0.5
    truth = np.where(floor, 0.1, 1.0)
    noisy = _noisy(truth)
    smooth = smooth_on_surfaces(noisy, guide, sigma_px=2.0)
    # the floor's pixels next to the rim: a plain blur mixes the lit top into them
    rim = floor & ~(np.roll(floor, 2, 0) & np.roll(floor, -2, 0) & np.roll(floor, 2, 1) & np.roll(floor, -2, 1))
    assert rim.sum() > 20
    blurred = gaussian_filter(noisy, 2.0)
    assert blurred[rim].mean() > 0.25  # what the guide prevents
    assert smooth[rim].mean() == pytest.approx(0.1, abs=0.01)
    assert smooth[~floor].mean() == pytest.approx(1.0, abs=0.01)
    # averaging ~25 pixels: the noise falls by well over 3x on both surfaces
    for where, level in ((floor, 0.1), (~floor, 1.0)):
        assert np.std(smooth[where] - level) < np.std(noisy[where] - level) / 3


def test_a_steep_face_is_averaged_along_its_plane():
    # a face rising 5 mm per mm across the image (a sloped floor's 79 degrees), seen from above
    H, W = 40, 40
    x = np.arange(W) * 0.13
    points = np.zeros((H, W, 3))
    points[..., 0] = x[None, :]
    points[..., 1] = np.arange(H)[:, None] * 0.13
    points[..., 2] = 5.0 * x[None, :]
    normal = np.array([-5.0, 0.0, 1.0]) / np.sqrt(26.0)
    guide = SurfaceGuide(points, np.broadcast_to(normal, (H, W, 3)).copy(), np.ones((H, W), bool))
    noisy = _noisy(np.full((H, W), 0.2), seed=1)
    smooth = smooth_on_surfaces(noisy, guide, sigma_px=1.5)
    inner = (slice(4, -4), slice(4, -4))
    assert np.std(smooth[inner]) < np.std(noisy[inner]) / 3
    assert smooth[inner].mean() == pytest.approx(0.2, abs=0.01)


def test_smoothing_is_linear_in_the_fields_and_leaves_misses_alone(pocket_view):
    guide, _floor = pocket_view
    a, b = _noisy(np.ones((80, 80)), seed=2), _noisy(np.ones((80, 80)), seed=3)
    both = smooth_on_surfaces(np.stack([a, b, a + 2 * b]), guide, sigma_px=1.2)
    np.testing.assert_allclose(both[2], both[0] + 2 * both[1], rtol=1e-12)
    missed = SurfaceGuide(guide.points, guide.normals, np.zeros_like(guide.hit))
    np.testing.assert_array_equal(smooth_on_surfaces(a, missed, sigma_px=1.2), a)
    np.testing.assert_array_equal(smooth_on_surfaces(a, guide, sigma_px=0.0), a)


@pytest.mark.parametrize("kwargs", [dict(sigma_px=-1.0), dict(sigma_px=np.nan), dict(sigma_px=1.0, plane_mm=0.0)])
def test_bad_smoothing_parameters_are_refused(pocket_view, kwargs):
    guide, _floor = pocket_view
    with pytest.raises(InputError):
        smooth_on_surfaces(np.ones((80, 80)), guide, **kwargs)


def test_fields_of_another_size_are_refused(pocket_view):
    guide, _floor = pocket_view
    with pytest.raises(InputError, match="do not match"):
        smooth_on_surfaces(np.ones((40, 80)), guide, sigma_px=1.0)
