"""carve.surface: the module grid projected along d, thickness, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from carve.mesh import load_mesh
from carve.placement import Placement, closest_surface_point, placement_for
from carve.pockets import pocketed_plate
from carve.surface import MAX_STRETCH, MIN_USEFUL_DEPTH_MM, MIN_WALL_MM, project_grid
from sim.errors import PlacementError


V1 = 21  # modules a side, QR Version 1
V4 = 33
#: Embree returns float32 distances: error of a hit a few mm from the grid plane.
FLOAT32_MM = 1e-5
#: An icosphere of radius 30 mm with 4 subdivisions lies up to 0.034 mm inside the sphere.
SPHERE_FACET_MM = 0.05
#: Face normals of that icosphere are within 2.6 degrees of the radial direction.
SPHERE_NORMAL_COS = 0.998
#: Stretch from one module's facets against the analytic 1/cos at its centre.
SPHERE_STRETCH_TOL = 0.01
#: Chord through the faceted sphere against the analytic 2 sqrt(r^2 - rho^2) (two facet errors).
SPHERE_CHORD_MM = 0.1


def _plate(width=60.0, height=60.0, thickness=5.0):
    return pocketed_plate(width, height, thickness)


@pytest.fixture(scope="module")
def plate():
    return _plate()


def test_flat_plate_samples_on_exact_grid(plate):
    p = placement_for(plate, (30.0, 30.0, 5.0))
    s = project_grid(plate, p, V1)
    assert s.ok and s.modules == V1 and s.samples == 5
    assert s.points.shape == (V1, V1, 5, 5, 3) and s.max_depth.shape == (V1, V1, 5, 5)
    assert s.stretch.shape == (V1, V1)
    # sample (a, b) of module (i, j): x = 30 + (j + (b + 1/2)/5 - 21/2) * 1.2, y likewise downwards
    idx = np.arange(V1)[:, None] + (np.arange(5)[None, :] + 0.5) / 5
    xs = 30.0 + (idx - V1 / 2) * 1.2
    ys = 30.0 - (idx - V1 / 2) * 1.2
    np.testing.assert_allclose(s.points[..., 0], np.broadcast_to(xs[None, :, None, :], s.hit.shape), atol=1e-12)
    np.testing.assert_allclose(s.points[..., 1], np.broadcast_to(ys[:, None, :, None], s.hit.shape), atol=1e-12)
    np.testing.assert_allclose(s.points[..., 2], 5.0, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.normals, np.broadcast_to([0, 0, 1], s.normals.shape))
    np.testing.assert_allclose(s.depth, 0.0, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.thickness, 5.0, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.max_depth, 5.0 - MIN_WALL_MM, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.stretch, 1.0)
    assert s.hit.all() and not s.points.flags.writeable


def test_min_wall_is_a_parameter(plate):
    s = project_grid(plate, placement_for(plate, (30.0, 30.0, 5.0)), V1, min_wall=2.5)
    np.testing.assert_allclose(s.max_depth, 2.5, atol=FLOAT32_MM)


@pytest.mark.parametrize("tilt_deg", [20.0, 40.0, 55.0])
def test_tilted_view_stretches_modules(tilt_deg):
    plate = _plate(120.0, 120.0, 5.0)
    t = np.radians(tilt_deg)
    p = placement_for(plate, (60.0, 60.0, 5.0), direction=(0.0, np.sin(t), -np.cos(t)), up=(0.0, 0.0, 1.0))
    s = project_grid(plate, p, V1)
    np.testing.assert_allclose(s.stretch, 1.0 / np.cos(t), rtol=1e-9)
    # across the tilt the grid lands 1/cos longer; along the tilt axis it is unchanged
    x, y = p.sample_xy(V1)
    np.testing.assert_allclose(s.points[..., 0], 60.0 + x, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.points[..., 1], 60.0 + y / np.cos(t), atol=FLOAT32_MM)
    np.testing.assert_allclose(s.points[..., 2], 5.0, atol=FLOAT32_MM)
    np.testing.assert_allclose(s.max_depth, 5.0 / np.cos(t) - MIN_WALL_MM, atol=FLOAT32_MM)


def test_too_steep_is_refused_with_the_limit():
    plate = _plate(200.0, 200.0, 5.0)
    t = np.radians(65.0)
    p = placement_for(plate, (100.0, 100.0, 5.0), direction=(0.0, np.sin(t), -np.cos(t)))
    with pytest.raises(PlacementError, match="too steep") as info:
        project_grid(plate, p, V1)
    assert f"{MAX_STRETCH:g}x" in str(info.value) and "60 degrees" in str(info.value)
    assert "leaves the mesh" not in str(info.value)
    s = project_grid(plate, p, V1, check=False)
    np.testing.assert_allclose(s.stretch, 1.0 / np.cos(t), rtol=1e-9)


def test_sphere_points_normals_stretch_and_chord():
    r = 30.0
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    p = placement_for(sphere, (0.0, 0.0, r))
    s = project_grid(sphere, p, V1)
    radius = np.linalg.norm(s.points, axis=-1)
    assert np.all(radius <= r + FLOAT32_MM) and np.all(radius >= r - SPHERE_FACET_MM)
    radial = s.points / radius[..., None]
    assert np.all(np.einsum("...k,...k->...", s.normals, radial) > SPHERE_NORMAL_COS)
    rho2 = (s.module_points[..., :2] ** 2).sum(-1)
    np.testing.assert_allclose(s.stretch, r / np.sqrt(r * r - rho2), atol=SPHERE_STRETCH_TOL)
    assert s.stretch.max() > 1.2  # the corners of a 25 mm symbol on a 30 mm sphere do stretch
    chord = 2.0 * np.sqrt(r * r - (s.points[..., :2] ** 2).sum(-1))
    np.testing.assert_allclose(s.thickness, chord, atol=SPHERE_CHORD_MM)
    np.testing.assert_allclose(s.max_depth, s.thickness - MIN_WALL_MM)


def test_off_the_edge_is_refused(plate):
    p = placement_for(plate, (8.0, 8.0, 5.0))
    with pytest.raises(PlacementError, match="leaves the mesh") as info:
        project_grid(plate, p, V1)
    assert "bottom-left" in str(info.value)
    s = project_grid(plate, p, V1, check=False)
    assert not s.ok and not s.hit.all() and s.hit.any()


def test_quiet_zone_must_be_on_the_surface(plate):
    # symbol 25.2 mm wide centred 15 mm from the edge: on the plate; its quiet zone is not
    p = placement_for(plate, (15.0, 30.0, 5.0))
    with pytest.raises(PlacementError, match="quiet zone"):
        project_grid(plate, p, V1)
    s = project_grid(plate, Placement(p.point, p.direction, p.up, quiet_zone=0), V1)
    assert s.ok


def _plate_under_bar(bar_low_x: float):
    """A plate with a separate bar floating 20 mm above it (two bodies, one mesh)."""
    bar = trimesh.creation.box(bounds=[(bar_low_x, 0.0, 25.0), (bar_low_x + 20.0, 60.0, 30.0)])
    return trimesh.util.concatenate([_plate(), bar])


def test_point_hidden_behind_another_part():
    scene = _plate_under_bar(20.0)  # the bar covers the point
    p = Placement(point=(30.0, 30.0, 5.0), direction=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0))
    with pytest.raises(PlacementError, match="self-occlusion") as info:
        project_grid(scene, p, V1)
    assert "25.0 mm in front of the point" in str(info.value)  # the bar's top is at z = 30


def test_region_partly_hidden_is_not_one_patch():
    scene = _plate_under_bar(38.0)  # the bar covers the right part of the region
    p = Placement(point=(30.0, 30.0, 5.0), direction=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0))
    with pytest.raises(PlacementError, match="not one continuous patch"):
        project_grid(scene, p, V1)


def test_too_thin_gives_thickness_and_wall():
    thin = _plate(60.0, 60.0, 1.4)
    p = placement_for(thin, (30.0, 30.0, 1.4))
    with pytest.raises(PlacementError, match="too thin here") as info:
        project_grid(thin, p, V1)
    message = str(info.value)
    assert "1.40 mm thick" in message and "1 mm wall" in message and f"{MIN_USEFUL_DEPTH_MM:g} mm" in message
    s = project_grid(thin, p, V1, min_wall=0.6)
    np.testing.assert_allclose(s.max_depth, 0.8, atol=FLOAT32_MM)


def test_inward_normals_are_refused(plate):
    inverted = plate.copy()
    inverted.invert()
    p = Placement(point=(30.0, 30.0, 5.0), direction=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0))
    with pytest.raises(PlacementError, match="from behind"):
        project_grid(inverted, p, V1)


@pytest.mark.parametrize("modules", [0, 2.5, True])
def test_bad_module_count(plate, modules):
    p = placement_for(plate, (30.0, 30.0, 5.0))
    with pytest.raises(PlacementError, match="modules"):
        project_grid(plate, p, modules)


# --- real meshes (../shared) ------------------------------------------------------------


@pytest.fixture(scope="module")
def bunny60(shared):
    return load_mesh(shared.mesh("bunny.off"), scale=385.0)  # 60 mm long


def test_bunny_back_v1_is_refused_clearly(bunny60):
    # the back, behind the ears: a V1 with its quiet zone (34.8 mm) is most of a 60 mm bunny
    p = placement_for(bunny60, (-5.0, 52.0, 3.6))
    assert p.direction[1] < -0.9  # looking down onto the back
    with pytest.raises(PlacementError) as info:
        project_grid(bunny60, p, V1)
    message = str(info.value)
    assert "leaves the mesh" in message and "34.8 mm wide" in message and "smaller modules" in message


def test_bunny_behind_its_ear_is_self_occluded(bunny60):
    p = placement_for(bunny60, (-5.0, 52.0, 3.6))
    ear = bunny60.vertices[bunny60.vertices[:, 1] > 62.0]
    ear = ear[ear[:, 0] > -20.0].mean(axis=0)  # the nearer ear
    hidden = placement_for(bunny60, p.point, direction=p.center - ear, module_size=0.3, quiet_zone=0)
    with pytest.raises(PlacementError, match="self-occlusion"):
        project_grid(bunny60, hidden, V1)


def test_bunny_150mm_takes_a_v4_on_its_flank(shared):
    bunny = load_mesh(shared.mesh("bunny.off"), scale=962.0)  # 150 mm long, as in the paper
    p = placement_for(bunny, (7.5, 55.5, 51.0))
    s = project_grid(bunny, p, V4)
    assert s.ok and s.hit.all()
    assert np.all(s.cos_incidence > 0) and s.stretch.max() <= MAX_STRETCH
    assert s.max_depth_min >= MIN_USEFUL_DEPTH_MM
    rng = np.random.default_rng(0)
    for k in rng.choice(s.hit.size, 5, replace=False):
        sample = s.points.reshape(-1, 3)[k]
        assert closest_surface_point(bunny, sample)[1] < FLOAT32_MM * 10


def _line_crossings(mesh, origin, direction) -> np.ndarray:
    """Sorted distances (mm) at which a ray crosses the mesh's triangles (Moller-Trumbore)."""
    tri = np.asarray(mesh.triangles)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", tvec, pvec) * inv
    qvec = np.cross(tvec, e1)
    v = (qvec @ direction) * inv
    t = np.einsum("ij,ij->i", e2, qvec) * inv
    inside = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.sort(t[inside])


def test_vase_wall_bounds_the_depth(shared):
    path = shared.mesh("smooth_vase.obj")
    vase = trimesh.load(path, force="mesh")
    # its OBJ splits vertices at UV seams: merge by position only to close it
    vase.merge_vertices(merge_tex=True, merge_norm=True)
    vase.apply_scale(1000.0)  # metres -> mm: 400 mm tall, wall ~5.5 mm
    assert vase.is_watertight
    p = placement_for(vase, (101.7, -100.0, 0.0))
    s = project_grid(vase, p, V1)
    # the wall at the centre, found independently of embree (float64, every triangle)
    along = _line_crossings(vase, p.center - 50.0 * p.d, p.d)
    wall = along[1] - along[0]
    assert 5.0 < wall < 6.0
    centre = s.thickness[V1 // 2, V1 // 2, 2, 2]
    assert centre == pytest.approx(wall, abs=0.05)  # the centre sample is 0.12 mm off the axis
    # across a 25 mm symbol on a 200 mm wide vase the wall along d stays within 10 percent
    assert np.all(np.abs(s.max_depth - (wall - MIN_WALL_MM)) < 0.1 * wall)
    with pytest.raises(PlacementError, match="too thin here"):
        project_grid(vase, p, V1, min_wall=5.5)
    # the same vase 100 mm tall: a 1.4 mm wall leaves no useful depth behind a 1 mm wall
    small = vase.copy()
    small.apply_scale(0.25)
    with pytest.raises(PlacementError, match=r"too thin here: the material behind the surface is only 1\.3"):
        project_grid(small, placement_for(small, p.center * 0.25), V1)


def test_a_region_that_misses_the_mesh_entirely_says_so(plate):
    # before: "... miss it at the all over of the code ...: move the point away from that edge"
    p = Placement(point=(500.0, 0.0, 5.0), direction=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0))
    with pytest.raises(PlacementError, match="misses the mesh: all .* sample rays miss it") as info:
        project_grid(plate, p, V1)
    assert "all over" not in str(info.value) and "--scale" in str(info.value)
