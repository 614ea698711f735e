"""Bounced irradiance: the integrating-sphere oracle, the AO limit, monotonicity, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from carve.pockets import Pocket, pocketed_plate
from sim import ambient_occlusion, irradiance
from sim.errors import InputError
from sim.irradiance import CONVERGED_TOLERANCE, converged_bounces

#: Paths per point in the integrating-sphere checks.
SPHERE_RAYS = 8192
#: A path's value lies in [0, 1], so its variance is at most E (1 - E): the standard
#: error of one point's estimate is at most sqrt(E (1 - E) / n). 4 of them bound it.
SPHERE_SIGMAS = 4.0
#: A faceted sphere (icosphere, 4 subdivisions) is not quite a sphere: view factors
#: between its facets differ from area fractions by this much (E units).
FACETING_TOL = 0.005
SPHERE_RADIUS_MM = 10.0
SPHERE_ALBEDO = 0.8
PLATE_THICKNESS_MM = 4.0
UP = np.array([[0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def integrating_sphere():
    """Inner surface of a sphere with a port (a cap cut off above z = R/2), and its port fraction.

    From any point of a sphere the view factor to any region of it is that region's
    share of the sphere's area, so every wall point sees the sky through the port with
    AO = f (the port's area fraction), and with albedo rho, k bounces give
    E_k = f * sum_{j<=k} (rho (1 - f))**j, E_inf = f / (1 - rho (1 - f)).
    """
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=SPHERE_RADIUS_MM)
    keep = sphere.triangles_center[:, 2] < SPHERE_RADIUS_MM / 2.0
    wall = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)
    port_fraction = 1.0 - wall.area / sphere.area
    rng = np.random.default_rng(7)
    faces = rng.choice(len(wall.faces), 12, replace=False)
    # wall points see the inside: their "outward" normal points to the centre
    return wall, wall.triangles_center[faces], -wall.face_normals[faces], port_fraction


def sphere_irradiance(f: float, albedo: float, bounces: int | None) -> float:
    q = albedo * (1.0 - f)
    if bounces is None:
        return f / (1.0 - q)
    return f * sum(q**j for j in range(bounces + 1))


@pytest.mark.parametrize("bounces", [0, 1, 3, None])
def test_integrating_sphere(integrating_sphere, bounces):
    wall, points, normals, f = integrating_sphere
    expected = sphere_irradiance(f, SPHERE_ALBEDO, bounces)
    tol = SPHERE_SIGMAS * math.sqrt(expected * (1.0 - expected) / SPHERE_RAYS) + FACETING_TOL
    e = irradiance(wall, points, normals, albedo=SPHERE_ALBEDO, bounces=bounces, n_rays=SPHERE_RAYS)
    assert np.max(np.abs(e - expected)) <= tol


def square_pockets():
    """A plate with a square, a long and a deep pocket, and points on their floors (mm)."""
    pockets = [Pocket(1, 1, 1.2, 1.2, 1.0), Pocket(4, 1, 1.2, 6.0, 1.5), Pocket(7, 7, 1.2, 1.2, 2.5)]
    plate = pocketed_plate(10.0, 10.0, PLATE_THICKNESS_MM, pockets)
    floors = np.array([[p.x + p.w / 2, p.y + p.h / 2, PLATE_THICKNESS_MM - p.depth] for p in pockets])
    corners = np.array([[p.x + 0.1, p.y + 0.1, PLATE_THICKNESS_MM - p.depth] for p in pockets])
    return plate, np.vstack([floors, corners])


def test_zero_bounces_is_ambient_occlusion():
    plate, points = square_pockets()
    normals = np.repeat(UP, len(points), axis=0)
    ao = ambient_occlusion(plate, points, normals, n_rays=300, seed=4)
    e = irradiance(plate, points, normals, albedo=0.87, bounces=0, n_rays=300, seed=4)
    np.testing.assert_array_equal(e, ao)
    np.testing.assert_array_equal(irradiance(plate, points, normals, albedo=0.0, n_rays=300, seed=4), ao)


def test_more_bounces_never_darker():
    plate, points = square_pockets()
    normals = np.repeat(UP, len(points), axis=0)
    values = [
        irradiance(plate, points, normals, albedo=0.87, bounces=b, n_rays=512) for b in (0, 1, 2, 8, None)
    ]
    for fewer, more in zip(values, values[1:]):
        assert np.all(more >= fewer)
    assert np.all(values[1] > values[0])
    assert np.all(values[-1] <= 1.0)


@pytest.mark.parametrize("albedo", [0.0, 0.5, 0.87, 1.0])
def test_open_flat_surface_is_one(albedo):
    plate, _ = square_pockets()
    points = np.array([[0.5, 0.5, PLATE_THICKNESS_MM], [9.5, 3.0, PLATE_THICKNESS_MM]])
    e = irradiance(plate, points, np.repeat(UP, 2, axis=0), albedo=albedo, n_rays=128)
    np.testing.assert_array_equal(e, 1.0)


def test_closed_box_inside_is_dark():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    e = irradiance(box, [[0.0, 0.0, -1.0]], [[0.0, 0.0, 1.0]], albedo=0.87, bounces=5, n_rays=64)
    assert e[0] == 0.0


def test_seeded_and_independent_of_batch():
    plate, points = square_pockets()
    normals = np.repeat(UP, len(points), axis=0)
    a = irradiance(plate, points, normals, albedo=0.87, n_rays=128, seed=2)
    np.testing.assert_array_equal(a, irradiance(plate, points, normals, albedo=0.87, n_rays=128, seed=2))
    np.testing.assert_array_equal(a[2:3], irradiance(plate, points[2:3], normals[2:3], albedo=0.87, n_rays=128, seed=2))
    assert not np.array_equal(a, irradiance(plate, points, normals, albedo=0.87, n_rays=128, seed=3))


@pytest.mark.parametrize("n_points, n_rays, threads", [(11650, 96, 2), (5000, 96, 2), (7, 96, 2), (1, 8, 4), (0, 96, 2),
                                                       (40000, 256, 1)])
def test_work_items_cover_the_points_in_items_of_similar_size(n_points, n_rays, threads):
    from sim.irradiance import RAYS_PER_TASK, TASKS_PER_THREAD, _chunks
    from sim.rays import MIN_RAYS_PER_THREAD

    items = _chunks(n_points, n_rays, threads)
    assert [i for s in items for i in range(s.start, s.stop)] == list(range(n_points))
    sizes = [s.stop - s.start for s in items]
    assert all(0 < size * n_rays <= max(RAYS_PER_TASK, n_rays) for size in sizes)
    assert not sizes or max(sizes) - min(sizes) <= 1
    if n_points * n_rays >= TASKS_PER_THREAD * threads * MIN_RAYS_PER_THREAD:
        assert len(items) >= TASKS_PER_THREAD * threads


def test_the_values_do_not_depend_on_the_work_items(monkeypatch):
    import importlib

    module = importlib.import_module("sim.irradiance")
    plate, points = square_pockets()
    points = np.repeat(points, 50, axis=0)
    normals = np.repeat(UP, len(points), axis=0)
    kw = dict(albedo=0.87, n_rays=64, seed=1, roulette=True)
    whole = irradiance(plate, points, normals, **kw)
    monkeypatch.setattr(module, "RAYS_PER_TASK", 64 * 7)  # items of 7 points, and one of the rest
    monkeypatch.setattr(module, "TASKS_PER_THREAD", 1)
    np.testing.assert_array_equal(irradiance(plate, points, normals, **kw), whole)


def test_converged_bounces():
    assert converged_bounces(0.0) == 0
    k = converged_bounces(0.87)
    assert 0.87 ** (k + 1) <= CONVERGED_TOLERANCE < 0.87**k
    assert k > 40  # eight bounces are not converged at this albedo


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(albedo=-0.1), "albedo"),
        (dict(albedo=1.5), "albedo"),
        (dict(albedo=float("nan")), "albedo"),
        (dict(albedo="white"), "albedo"),
        (dict(bounces=-1), "bounces"),
        (dict(bounces=1.5), "bounces"),
        (dict(bounces=True), "bounces"),
        (dict(n_rays=0), "n_rays"),
        (dict(normals=[[0, 0, 1], [0, 0, 1]]), "one row per point"),
    ],
)
def test_bad_inputs(kwargs, match):
    plate, points = square_pockets()
    args = dict(mesh=plate, points=points[:1], normals=UP, albedo=0.5) | kwargs
    with pytest.raises(InputError, match=match):
        irradiance(**args)


def test_albedo_is_keyword_only():
    plate, points = square_pockets()
    with pytest.raises(TypeError):
        irradiance(plate, points[:1], UP, 0.5)


#: Float32 rounding differs between a plate and its translated copy, so a few paths of
#: n may take another way at an edge; each changes a point's value by at most 1 / n.
TRANSLATED_PATH_FLIPS = 2


@pytest.mark.parametrize("shift", [(150.0, -150.0, 150.0), (-400.0, 0.0, 0.0)])
def test_far_from_origin_gives_same_irradiance(shift):
    """Bounce origins leave their faces by the float32 spacing there: no path hits its own face."""
    plate, points = square_pockets()
    normals = np.repeat(UP, len(points), axis=0)
    near = irradiance(plate, points, normals, albedo=0.87, n_rays=256)
    far_plate = plate.copy()
    far_plate.apply_translation(shift)
    far = irradiance(far_plate, points + np.array(shift), normals, albedo=0.87, n_rays=256)
    assert np.max(np.abs(far - near)) <= TRANSLATED_PATH_FLIPS / 256


def test_pocket_near_origin_of_large_tilted_plate():
    """Bounce origins must clear float32 rounding of a 400 mm plate's big triangles.

    The same pocket in a 10 mm and a 400 mm plate (both tilted alike) sees the same
    light: beyond the pocket both are the same open plane.
    """
    rotation = trimesh.transformations.euler_matrix(0.3, 0.2, 0.0)
    pocket = Pocket(1.0, 1.0, 1.2, 1.2, 1.0)
    # two on the floor, one on the pocket's +x wall (facing -x)
    points = np.array([[1.6, 1.6, 2.0], [1.1, 1.3, 2.0], [2.2, 1.6, 2.5]]) @ rotation[:3, :3].T
    normals = np.array([[0, 0, 1.0], [0, 0, 1.0], [-1.0, 0, 0]]) @ rotation[:3, :3].T
    values = []
    for size in (10.0, 400.0):
        plate = pocketed_plate(size, size, 3.0, [pocket])
        plate.apply_transform(rotation)
        values.append(irradiance(plate, points, normals, albedo=0.87, n_rays=256))
    assert np.max(np.abs(values[1] - values[0])) <= TRANSLATED_PATH_FLIPS / 256


def test_russian_roulette_keeps_the_integrating_sphere_mean(integrating_sphere):
    """Roulette (the depth loop's) ends paths early but leaves every path's expected value as it
    was: the sphere's converged irradiance still holds. A surviving path's value is at most 1,
    so the same variance bound applies."""
    wall, points, normals, f = integrating_sphere
    expected = sphere_irradiance(f, SPHERE_ALBEDO, None)
    tol = SPHERE_SIGMAS * math.sqrt(expected * (1.0 - expected) / SPHERE_RAYS) + FACETING_TOL
    e = irradiance(wall, points, normals, albedo=SPHERE_ALBEDO, n_rays=SPHERE_RAYS, roulette=True)
    assert np.max(np.abs(e - expected)) <= tol
    # repeatable, and the same whichever points are traced together
    again = irradiance(wall, points[:5], normals[:5], albedo=SPHERE_ALBEDO, n_rays=SPHERE_RAYS, roulette=True)
    np.testing.assert_array_equal(again, e[:5])


def test_russian_roulette_in_pockets_matches_the_full_paths():
    plate, points = square_pockets()
    normals = np.repeat(UP, len(points), axis=0)
    full = irradiance(plate, points, normals, albedo=0.87, n_rays=4096, seed=2)
    rr = irradiance(plate, points, normals, albedo=0.87, n_rays=4096, seed=2, roulette=True)
    tol = SPHERE_SIGMAS * np.sqrt(full * (1.0 - full) / 4096)
    assert np.all(np.abs(rr - full) <= tol + 0.005)


@pytest.mark.parametrize("bounce_rays", [SPHERE_RAYS // 2, SPHERE_RAYS // 4])
def test_fewer_bounced_paths_keep_the_integrating_sphere_mean(integrating_sphere, bounce_rays):
    """Only ``bounce_rays`` of a point's paths go on past the first hit, weighted to stand for
    all: the sphere's converged irradiance still holds, with roulette as in the depth loop.
    A weighted path's value is at most ``n_rays / bounce_rays``, so the bound on the standard
    error is that of ``bounce_rays`` paths."""
    wall, points, normals, f = integrating_sphere
    expected = sphere_irradiance(f, SPHERE_ALBEDO, None)
    tol = SPHERE_SIGMAS * math.sqrt(expected * (1.0 - expected) / bounce_rays) + FACETING_TOL
    e = irradiance(wall, points, normals, albedo=SPHERE_ALBEDO, n_rays=SPHERE_RAYS, roulette=True,
                   bounce_rays=bounce_rays)
    assert np.max(np.abs(e - expected)) <= tol
    # the visibility of the sky is still every first ray's: with no bounces it is AO exactly
    ao = irradiance(wall, points, normals, albedo=SPHERE_ALBEDO, bounces=0, n_rays=SPHERE_RAYS)
    first = irradiance(wall, points, normals, albedo=SPHERE_ALBEDO, bounces=1, n_rays=SPHERE_RAYS,
                       bounce_rays=bounce_rays)
    assert np.all(first >= ao)


def test_fewer_bounced_paths_leave_an_open_surface_at_one():
    plate = pocketed_plate(40.0, 40.0, 5.0)
    pts = np.array([[20.0, 20.0, 5.0], [5.0, 31.0, 5.0]])
    e = irradiance(plate, pts, np.repeat(UP, 2, axis=0), albedo=0.87, n_rays=64, bounce_rays=16)
    np.testing.assert_allclose(e, 1.0, atol=1e-12)


@pytest.mark.parametrize("k, n_rays, within", [(24, 96, 96), (16, 96, 48), (12, 96, 96), (8, 64, 32)])
def test_the_windows_of_successive_points_cover_every_path(k, n_rays, within):
    """Each point keeps ``k`` paths of the ``within`` it continues, and points that follow each
    other keep every one of those of their outer windows in turn: a module's samples together
    trace the whole direction set."""
    from sim.irradiance import _in_window

    points = np.arange(4 * n_rays)
    ray = np.tile(np.arange(n_rays), len(points))
    point = np.repeat(points, n_rays)
    inner = _in_window(ray, point, k, n_rays, within).reshape(len(points), n_rays)
    outer = _in_window(ray, point, within, n_rays, n_rays).reshape(len(points), n_rays)
    assert np.all(inner.sum(axis=1) == k)
    assert np.all(inner <= outer)  # within the paths that go on
    cycle = (n_rays // within) * (within // k)
    counts = inner[:cycle].sum(axis=0)
    assert np.all(counts == 1)  # one cycle of points keeps every path once
