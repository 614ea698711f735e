"""Ambient occlusion against the analytic view factor of a square pocket, and its properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from carve.pockets import Pocket, pocketed_plate
from sim import ambient_occlusion
from sim.errors import InputError, MeshError

#: Rays per point for the oracle checks.
ORACLE_RAYS = 2048
#: Tolerance in standard errors of the estimator. Each ray is a Bernoulli draw with
#: p = AO, so the plain Monte Carlo standard error is sqrt(AO (1 - AO) / n); the
#: stratified set does better, so 4 of them is a safe bound for a fixed seed.
ORACLE_SIGMAS = 4.0
#: Two plates that differ only by a translation may differ by a ray or two per point
#: where a ray grazes an edge (float32 rounding differs); in AO units at n rays: n_flips / n.
TRANSLATION_RAY_FLIPS = 2
PLATE_THICKNESS_MM = 4.0


def square_pocket_ao(width: float, depth: float) -> float:
    """AO at the centre of the floor of a square pocket: the view factor to its opening."""
    x = width / (2.0 * depth)
    a = x / math.sqrt(1.0 + x * x)
    return (4.0 / math.pi) * a * math.atan(a)


def pocket_plate(width: float, depth: float, size: float = 10.0):
    lo = (size - width) / 2.0
    plate = pocketed_plate(size, size, PLATE_THICKNESS_MM, [Pocket(lo, lo, width, width, depth)])
    floor = np.array([[size / 2.0, size / 2.0, PLATE_THICKNESS_MM - depth]])
    return plate, floor


UP = np.array([[0.0, 0.0, 1.0]])


@pytest.mark.parametrize("width, depth", [(1.2, 1.0), (1.2, 0.3), (1.2, 0.6), (1.0, 2.0), (3.6, 1.5)])
def test_square_pocket_floor_matches_view_factor(width, depth):
    plate, floor = pocket_plate(width, depth)
    expected = square_pocket_ao(width, depth)
    sigma = math.sqrt(expected * (1.0 - expected) / ORACLE_RAYS)
    ao = ambient_occlusion(plate, floor, UP, n_rays=ORACLE_RAYS)
    assert abs(ao[0] - expected) <= ORACLE_SIGMAS * sigma


def test_oracle_formula_limits():
    # a wide shallow pocket sees the whole sky, a deep narrow one almost none
    assert square_pocket_ao(1e6, 1.0) == pytest.approx(1.0, abs=1e-5)
    assert square_pocket_ao(1e-3, 1.0) == pytest.approx(0.0, abs=1e-5)


def test_open_flat_surface_is_one():
    plate = pocketed_plate(10.0, 10.0, 2.0)
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(0.5, 9.5, (50, 2)), np.full(50, 2.0)])
    ao = ambient_occlusion(plate, points, np.repeat(UP, 50, axis=0), n_rays=128)
    np.testing.assert_array_equal(ao, 1.0)


def test_far_from_origin_gives_same_ao():
    """Ray origins offset by the float32 spacing: at 150 mm no ray hits its own surface."""
    plate, floor = pocket_plate(1.2, 1.0)
    points = np.vstack([floor, [[1.0, 1.0, PLATE_THICKNESS_MM]], [[4.7, 5.0, 3.0]]])
    normals = np.repeat(UP, len(points), axis=0)
    near = ambient_occlusion(plate, points, normals, n_rays=512)
    shift = np.array([150.0, -150.0, 150.0])
    far_plate = plate.copy()
    far_plate.apply_translation(shift)
    far = ambient_occlusion(far_plate, points + shift, normals, n_rays=512)
    assert far[1] == 1.0
    assert np.max(np.abs(far - near)) <= TRANSLATION_RAY_FLIPS / 512


def test_inside_closed_box_is_zero():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    ao = ambient_occlusion(box, [[0.0, 0.0, -1.0]], [[0.0, 0.0, 1.0]], n_rays=64)
    assert ao[0] == 0.0


def test_max_distance_ignores_far_occluders():
    plate, floor = pocket_plate(1.2, 1.0)
    full = ambient_occlusion(plate, floor, UP, n_rays=256)
    # walls are 0.6 mm away sideways: nothing nearer than 0.5 mm
    assert ambient_occlusion(plate, floor, UP, n_rays=256, max_distance=0.5)[0] == 1.0
    assert ambient_occlusion(plate, floor, UP, n_rays=256, max_distance=100.0)[0] == full[0]
    assert full[0] < ambient_occlusion(plate, floor, UP, n_rays=256, max_distance=0.8)[0] < 1.0


def test_seeded_and_independent_of_batch():
    plate, floor = pocket_plate(1.2, 1.0)
    points = np.vstack([floor, [[4.5, 4.6, 3.0], [1.0, 1.0, 4.0]]])
    normals = np.repeat(UP, 3, axis=0)
    a = ambient_occlusion(plate, points, normals, n_rays=200, seed=5)
    np.testing.assert_array_equal(a, ambient_occlusion(plate, points, normals, n_rays=200, seed=5))
    alone = ambient_occlusion(plate, points[1:2], normals[1:2], n_rays=200, seed=5)
    assert alone[0] == a[1]
    assert ambient_occlusion(plate, floor, UP, n_rays=200, seed=6)[0] != a[0]


def test_shapes_and_normalisation():
    plate, floor = pocket_plate(1.2, 1.0)
    assert ambient_occlusion(plate, np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)
    # normals need not be unit
    assert ambient_occlusion(plate, floor, 5.0 * UP, n_rays=64)[0] == ambient_occlusion(plate, floor, UP, n_rays=64)[0]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(mesh="plate.stl"), MeshError, "trimesh.Trimesh"),
        (dict(points=[[0, 0, 0], [1, 1, 1]]), InputError, "one row per point"),
        (dict(normals=[[0, 0, 0]]), InputError, "zero vector"),
        (dict(points=[[np.nan, 0, 0]]), InputError, "nan"),
        (dict(n_rays=0), InputError, "n_rays"),
        (dict(seed=-1), InputError, "seed"),
        (dict(max_distance=0.0), InputError, "max_distance"),
    ],
)
def test_bad_inputs(kwargs, error, match):
    plate, floor = pocket_plate(1.2, 1.0)
    args = dict(mesh=plate, points=floor, normals=UP) | kwargs
    with pytest.raises(error, match=match):
        ambient_occlusion(**args)


def test_open_tilted_surface_near_origin_of_large_plate():
    """Embree sees coordinates shifted to the mesh centre, 200 mm away: offsets must cover
    float32 rounding there, not only at the (tiny) coordinates of the points."""
    plate = pocketed_plate(400.0, 400.0, 1.0)
    rotation = trimesh.transformations.euler_matrix(0.3, 0.2, 0.0)
    plate.apply_transform(rotation)
    rng = np.random.default_rng(0)
    top = np.column_stack([rng.uniform(0.0, 3.0, (100, 2)), np.ones(100)])
    points = top @ rotation[:3, :3].T
    normals = np.repeat(UP, 100, axis=0) @ rotation[:3, :3].T
    np.testing.assert_array_equal(ambient_occlusion(plate, points, normals, n_rays=128), 1.0)
