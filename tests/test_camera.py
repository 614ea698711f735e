"""sim.camera: ray geometry, projection, poses and bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.camera import Camera, rotate_about_axis
from sim.errors import InputError

#: Float tolerance of pure geometry (float64 arithmetic).
GEOM_TOL = 1e-9

ORTHO = dict(width_mm=8.0)


def _cameras():
    return {
        "ortho-down": Camera.look_at((1.0, 2.0, 10.0), (1.0, 2.0, 0.0), width_mm=8.0, resolution=(7, 5)),
        "persp-oblique": Camera.look_at((3.0, -4.0, 6.0), (0.5, 0.5, 0.0), fov_deg=35.0, resolution=(9, 6)),
        "ortho-tilted": Camera.view_along((2.0, 2.0, 1.0), (0, 0, -1), distance=5.0, tilt_deg=25.0,
                                          width_mm=4.0, resolution=(6, 8)),
        "persp-tilted": Camera.view_along((0, 0, 0), (0, 1, -1), distance=20.0, tilt_deg=-15.0, azimuth_deg=60.0,
                                          fov_deg=50.0, resolution=(8, 8)),
    }


CAMERAS = _cameras()


def test_orthographic_rays_are_parallel_and_span_the_view():
    cam = CAMERAS["ortho-down"]
    origins, directions = cam.rays()
    assert origins.shape == directions.shape == (35, 3)
    np.testing.assert_allclose(directions, np.tile([0.0, 0.0, -1.0], (35, 1)), atol=GEOM_TOL)
    # origins on the eye plane, pixel centres spaced one pixel apart
    np.testing.assert_allclose(origins[:, 2], 10.0, atol=GEOM_TOL)
    pitch = cam.width_mm / cam.width_px
    np.testing.assert_allclose(np.diff(origins[:7, 0]), pitch, atol=GEOM_TOL)
    assert math.isclose(origins[:, 0].max() - origins[:, 0].min(), cam.width_mm - pitch)
    assert math.isclose(cam.height_mm, 8.0 * 5 / 7)


def test_row_zero_is_the_top_of_the_image_and_x_goes_right():
    cam = CAMERAS["ortho-down"]  # looking down -Z: +X right, +Y up (the fallback up)
    assert cam.up == pytest.approx((0.0, 1.0, 0.0)) and cam.right == pytest.approx((1.0, 0.0, 0.0))
    origins, _ = cam.rays()
    grid = origins.reshape(5, 7, 3)
    assert np.all(np.diff(grid[:, 0, 1]) < 0)  # rows go down in +Y
    assert np.all(np.diff(grid[0, :, 0]) > 0)  # columns go right in +X


@pytest.mark.parametrize("name", ["ortho-down", "persp-oblique"])
def test_look_at_centre_ray_passes_through_target(name):
    eye = np.array(CAMERAS[name].eye)
    target = np.array([1.0, 2.0, 0.0]) if name == "ortho-down" else np.array([0.5, 0.5, 0.0])
    cam = dataclasses.replace(CAMERAS[name], width_px=5, height_px=5)
    origins, directions = cam.rays()
    o, d = origins[12], directions[12]  # centre pixel of 5 x 5
    to_target = target - o
    # the target lies on the centre ray: no component across it, positive along it
    assert np.linalg.norm(to_target - (to_target @ d) * d) < 1e-9
    assert to_target @ d > 0
    np.testing.assert_allclose(cam.forward, (target - eye) / np.linalg.norm(target - eye), atol=GEOM_TOL)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_project_inverts_rays(name):
    cam = CAMERAS[name]
    origins, directions = cam.rays()
    points = origins + 3.7 * directions
    uv = cam.project(points)
    rows, cols = np.divmod(np.arange(cam.width_px * cam.height_px), cam.width_px)
    np.testing.assert_allclose(uv[:, 0], cols, atol=1e-7)
    np.testing.assert_allclose(uv[:, 1], rows, atol=1e-7)


@pytest.mark.parametrize("name", ["ortho-down", "persp-tilted"])
def test_supersampled_rays_average_to_pixel_centres(name):
    cam = CAMERAS[name]
    s = 3
    origins, directions = cam.rays(supersample=s)
    assert origins.shape == (cam.width_px * cam.height_px * s * s, 3)
    uv = cam.project(origins + 2.0 * directions).reshape(cam.height_px, s, cam.width_px, s, 2)
    centres = uv.mean(axis=(1, 3))
    rows, cols = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    np.testing.assert_allclose(centres[..., 0], cols, atol=1e-6)
    np.testing.assert_allclose(centres[..., 1], rows, atol=1e-6)


def test_jitter_is_seeded_and_stays_inside_its_cell():
    cam = CAMERAS["ortho-down"]
    a = cam.rays(2, jitter=True, seed=3)[0]
    b = cam.rays(2, jitter=True, seed=3)[0]
    c = cam.rays(2, jitter=True, seed=4)[0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    centres = cam.rays(2)[0]
    half_cell = cam.width_mm / cam.width_px / 4
    assert np.abs(a - centres).max() <= half_cell + GEOM_TOL


def test_perspective_rays_start_at_the_eye_and_span_the_fov():
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), fov_deg=60.0, resolution=(4, 2))
    origins, directions = cam.rays()
    np.testing.assert_allclose(origins, np.tile([0, 0, 10.0], (8, 1)))
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=GEOM_TOL)
    # the top edge of the view is fov/2 above the axis: rows at +-1/2 of the half height
    up_angle = math.degrees(math.atan2(directions[0] @ np.array(cam.up), directions[0] @ np.array(cam.forward)))
    assert math.isclose(math.tan(math.radians(up_angle)), math.tan(math.radians(30.0)) / 2, rel_tol=1e-9)


def test_tilt_rotates_about_the_target_as_stated():
    target = np.array([1.0, 2.0, 3.0])
    base = Camera.view_along(target, (0, 0, -1), distance=10.0, width_mm=5.0, resolution=(8, 8))
    tilted = Camera.view_along(target, (0, 0, -1), distance=10.0, tilt_deg=30.0, width_mm=5.0, resolution=(8, 8))
    fwd = np.array(tilted.forward)
    # 30 degrees from the untilted direction, about the untilted right axis (+X)
    assert math.isclose(math.degrees(math.acos(fwd @ np.array([0, 0, -1.0]))), 30.0, rel_tol=1e-9)
    assert abs(fwd @ np.array(base.right)) < GEOM_TOL
    # the eye stays at the distance, and moves towards the image bottom (-up of the base view)
    eye = np.array(tilted.eye)
    assert math.isclose(np.linalg.norm(eye - target), 10.0)
    assert (eye - target) @ np.array(base.up) < 0
    np.testing.assert_allclose(tilted.project(target[None]), [[3.5, 3.5]], atol=1e-9)
    np.testing.assert_allclose(np.array(tilted.up) @ fwd, 0.0, atol=GEOM_TOL)
    # azimuth 90: the tilt axis is the base up axis instead, so the eye moves along right
    side = Camera.view_along(target, (0, 0, -1), distance=10.0, tilt_deg=30.0, azimuth_deg=90.0,
                             width_mm=5.0, resolution=(8, 8))
    assert abs(np.array(side.forward) @ np.array(base.up)) < GEOM_TOL
    # an explicit axis equal to the default gives the same camera
    explicit = Camera.view_along(target, (0, 0, -1), distance=10.0, tilt_deg=30.0, tilt_axis=(1, 0, 0.3),
                                 width_mm=5.0, resolution=(8, 8))
    np.testing.assert_allclose(explicit.forward, tilted.forward, atol=GEOM_TOL)
    np.testing.assert_allclose(explicit.eye, tilted.eye, atol=1e-9)


def test_rotate_about_axis_stacks():
    v = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    out = rotate_about_axis(v, (0, 0, 2), 90.0)
    np.testing.assert_allclose(out, [[0, 1, 0], [-1, 0, 0]], atol=GEOM_TOL)


def test_project_behind_a_perspective_camera_is_nan():
    cam = CAMERAS["persp-oblique"]
    behind = np.array(cam.eye) - np.array(cam.forward)
    assert np.all(np.isnan(cam.project(behind[None])))


def test_camera_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CAMERAS["ortho-down"].width_px = 3


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(resolution=(0, 4), **ORTHO),
        dict(resolution=(4, -1), **ORTHO),
        dict(resolution=(4.5, 4), **ORTHO),
        dict(resolution=(4,), **ORTHO),
        dict(resolution=(4, 4)),  # neither width nor fov
        dict(resolution=(4, 4), width_mm=3.0, fov_deg=30.0),
        dict(resolution=(4, 4), fov_deg=180.0),
        dict(resolution=(4, 4), width_mm=0.0),
        dict(resolution=(4, 4), width_mm=float("nan")),
    ],
)
def test_bad_camera_settings_raise(kwargs):
    with pytest.raises(InputError):
        Camera.look_at((0, 0, 5), (0, 0, 0), **kwargs)


@pytest.mark.parametrize(
    "call",
    [
        lambda: Camera.look_at((0, 0, 0), (0, 0, 0), **ORTHO),  # eye on target
        lambda: Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 0, 3), **ORTHO),  # up along the view
        lambda: Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 0, 0), **ORTHO),
        lambda: Camera.view_along((0, 0, 0), (0, 0, 0), distance=5.0, **ORTHO),  # zero direction
        lambda: Camera.view_along((0, 0, 0), (0, 0, -1), distance=0.0, **ORTHO),
        lambda: Camera.view_along((0, 0, 0), (0, 0, -1), distance=5.0, tilt_axis=(0, 0, 1), tilt_deg=5, **ORTHO),
        lambda: Camera.view_along((0, 0, 0), (0, 0, -1), distance=5.0, tilt_deg=float("inf"), **ORTHO),
        lambda: Camera.view_along((0, 0, float("nan")), (0, 0, -1), distance=5.0, **ORTHO),
        lambda: CAMERAS["ortho-down"].rays(supersample=0),
        lambda: CAMERAS["ortho-down"].project(np.zeros((3, 2))),
        lambda: Camera((0, 0, 1), (0, 0, -1), (0, 1, 0), 4, 4, projection="fisheye", width_mm=1.0),
    ],
)
def test_bad_poses_raise(call):
    with pytest.raises(InputError):
        call()
