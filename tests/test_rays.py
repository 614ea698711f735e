"""Ray engine: occlusion and first hits against known geometry, threading, offsets, caching."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sim.errors import InputError, MeshError
from sim.rays import MIN_RAYS_PER_THREAD, RAY_OFFSET_MIN_MM, RayEngine, RayHits, engine_for, ray_offset

#: Embree returns distances in float32; a 1 mm scale gives this much slack.
DISTANCE_TOL_MM = 1e-5


@pytest.fixture
def box():
    """Unit cube [0, 1]^3 (mm)."""
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    mesh.apply_translation((0.5, 0.5, 0.5))
    return mesh


def test_occluded_hits_and_misses(box):
    engine = RayEngine(box)
    origins = [[0.5, 0.5, 3.0], [0.5, 0.5, 3.0], [3.0, 3.0, 3.0]]
    directions = [[0, 0, -1], [0, 0, 1], [0, 0, -1]]
    assert engine.occluded(origins, directions).tolist() == [True, False, False]


def test_occluded_respects_tmax(box):
    engine = RayEngine(box)
    origins = [[0.5, 0.5, 3.0]] * 2
    directions = [[0, 0, -1]] * 2
    # the top face is 2 mm away
    assert engine.occluded(origins, directions, tmax=[1.9, 2.1]).tolist() == [False, True]


def test_first_hit_fields(box):
    engine = RayEngine(box)
    origins = np.array([[0.25, 0.5, 3.0], [-2.0, 0.5, 0.5], [3.0, 3.0, 3.0]])
    # un-normalised directions are normalised: distances in mm
    directions = np.array([[0, 0, -5.0], [2.0, 0, 0], [0, 0, -1.0]])
    hits = engine.first_hit(origins, directions)
    assert isinstance(hits, RayHits)
    assert hits.hit.tolist() == [True, True, False]
    np.testing.assert_allclose(hits.distance[:2], [2.0, 2.0], atol=DISTANCE_TOL_MM)
    np.testing.assert_allclose(hits.points[:2], [[0.25, 0.5, 1.0], [0.0, 0.5, 0.5]], atol=DISTANCE_TOL_MM)
    np.testing.assert_allclose(hits.normals[:2], box.face_normals[hits.triangle[:2]])
    np.testing.assert_allclose(hits.normals[:2], [[0, 0, 1], [-1, 0, 0]], atol=1e-12)
    assert hits.triangle[2] == -1 and np.isinf(hits.distance[2])
    assert np.all(np.isnan(hits.points[2])) and np.all(np.isnan(hits.normals[2]))


def test_first_hit_tmax(box):
    hits = RayEngine(box).first_hit([[0.5, 0.5, 3.0]], [[0, 0, -1]], tmax=1.0)
    assert hits.triangle.tolist() == [-1]


def test_threaded_batch_equals_one_thread(box):
    rng = np.random.default_rng(0)
    n = 4 * MIN_RAYS_PER_THREAD
    origins = rng.uniform(-1.0, 2.0, (n, 3))
    directions = rng.normal(size=(n, 3))
    one, two = RayEngine(box, threads=1), RayEngine(box, threads=2)
    np.testing.assert_array_equal(one.occluded(origins, directions), two.occluded(origins, directions))
    h1, h2 = one.first_hit(origins, directions), two.first_hit(origins, directions)
    np.testing.assert_array_equal(h1.triangle, h2.triangle)
    np.testing.assert_array_equal(h1.distance, h2.distance)


def test_empty_batch(box):
    engine = RayEngine(box)
    assert engine.occluded(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)
    assert engine.first_hit(np.zeros((0, 3)), np.zeros((0, 3))).points.shape == (0, 3)


def test_far_from_origin_precision(box):
    """The engine shifts the mesh to its centre: a 0.5 um gap resolves at 1000 mm."""
    far = box.copy()
    far.apply_translation((1000.0, 1000.0, 1000.0))
    engine = RayEngine(far)
    top = 1001.0
    hits = engine.first_hit([[1000.5, 1000.5, top + 0.5]], [[0, 0, -1]])
    np.testing.assert_allclose(hits.distance, [0.5], atol=1e-4)


def test_ray_offset_scales_with_float32_spacing():
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -150.0, 3.0], [1000.0, 0.0, 0.0]])
    off = ray_offset(points)
    assert off[0] == RAY_OFFSET_MIN_MM
    # well above float32 resolution where the points are, well below pocket scales (1e-2 mm)
    assert np.all(off > 8 * np.spacing(np.abs(points).max(axis=1).astype(np.float32)))
    assert np.all(off <= 1e-3)
    assert off[2] > 1e-6 * 10  # a fixed 1e-6 mm would be lost at 150 mm


def test_engine_for_caches_and_invalidates(box):
    engine = engine_for(box)
    assert engine_for(box) is engine
    box.apply_translation((1.0, 0.0, 0.0))
    moved = engine_for(box)
    assert moved is not engine
    assert moved.occluded([[1.5, 0.5, 3.0]], [[0, 0, -1]]).tolist() == [True]
    assert engine_for(box.copy()) is not moved


def test_engine_rejects_non_mesh():
    with pytest.raises(MeshError, match="trimesh.Trimesh"):
        RayEngine(np.zeros((3, 3)))


@pytest.mark.parametrize(
    "origins, directions, tmax, match",
    [
        ([[0, 0, 0]], [[0, 0, 1], [0, 0, 1]], None, "directions must have shape"),
        ([[0, 0, 0]], [[0, 0, 0]], None, "non-zero"),
        ([[0, 0, 0]], [[0, 0, 1]], 0.0, "tmax"),
        ([[0, 0, np.nan]], [[0, 0, 1]], None, "nan"),
        ([0, 0, 0], [[0, 0, 1]], None, "shape"),
    ],
)
def test_bad_rays(box, origins, directions, tmax, match):
    with pytest.raises(InputError, match=match):
        RayEngine(box).occluded(origins, directions, tmax=tmax)


def test_engine_usable_from_pool_threads(box):
    """A batch query made inside a pool task runs there instead of waiting on the pool."""
    from sim.rays import parallel_map

    engine = RayEngine(box, threads=2)
    rng = np.random.default_rng(1)
    origins = rng.uniform(-1.0, 2.0, (4 * MIN_RAYS_PER_THREAD, 3))
    directions = rng.normal(size=origins.shape)
    expected = engine.occluded(origins, directions)
    results = parallel_map(lambda _: engine.occluded(origins, directions), [0, 1, 2, 3], threads=2)
    for result in results:
        np.testing.assert_array_equal(result, expected)


def test_engine_offset_covers_large_triangles():
    """Near the origin of a 400 mm plate the offset follows the plate's float32 spacing."""
    from carve.pockets import pocketed_plate

    plate = pocketed_plate(400.0, 400.0, 1.0)
    points = np.array([[0.5, 0.5, 1.0]])
    engine = engine_for(plate)
    assert engine.offset >= 8 * np.spacing(np.float32(200.0))
    assert engine.offset <= 1e-3
    np.testing.assert_array_equal(ray_offset(points, plate), engine.ray_offset(points))
    assert ray_offset(points, plate)[0] > ray_offset(points)[0]
