"""carve.depth: layer snapping, the view-factor oracle, and the depth loop on a flat plate."""

from __future__ import annotations

import numpy as np
import pytest

from carve.depth import (
    isolated_module_depth,
    module_max_depths,
    optimize_depths,
    pocket_view_factor,
    shallowest_uniform_depths,
    snap_to_layers,
    uniform_depths,
    worst_margin,
)
from carve.modules import NeighbourhoodModel, optimize
from carve.placement import placement_for
from carve.pockets import pocketed_plate
from carve.qr import encode
from carve.surface import project_grid
from sim.errors import InputError
from sim.material import get_material

#: Small and quick: Version 1, 3 x 3 samples a module, 32 ray directions.
SAMPLES = 3
N_RAYS = 32
#: Width of the shallowest-uniform search's final bracket (mm).
UNIFORM_TOL_MM = 0.1
#: Rounding slack of whole-layer depths.
LAYER_TOL = 1e-9


def test_snap_to_layers_rounds_up_to_whole_layers():
    depths = np.array([0.0, 1.37, 1.4, 0.01, 2.0000000001])
    assert np.allclose(snap_to_layers(depths, 0.2), [0.0, 1.4, 1.4, 0.2, 2.0])
    assert np.allclose(snap_to_layers(depths, None), depths)
    with pytest.raises(InputError):
        snap_to_layers(depths, 0.0)


def test_view_factor_oracle_and_its_inverse():
    # X = w / 2t = 1: F = (4/pi) (1/sqrt 2) atan(1/sqrt 2)
    expected = 4 / np.pi / np.sqrt(2) * np.arctan(1 / np.sqrt(2))
    assert pocket_view_factor(2.0, 1.0) == pytest.approx(expected, rel=1e-12)
    depths = np.array([0.3, 1.0, 3.0, 10.0])
    ao = pocket_view_factor(1.2, depths)
    assert np.all(np.diff(ao) < 0)
    assert np.allclose(isolated_module_depth(ao, 1.2), depths, rtol=1e-9)


@pytest.fixture(scope="module")
def plate_case():
    symbol = encode("shadowqr", version=1, ecc="M")
    modules = optimize(symbol, NeighbourhoodModel())
    n = symbol.size
    thickness = 8.0
    plate = pocketed_plate(40.0, 40.0, thickness)
    placement = placement_for(plate, (20.0, 20.0, thickness), samples=SAMPLES)
    surface = project_grid(plate, placement, n)
    return plate, surface, modules.matrix, modules.symbol.function_mask


@pytest.fixture(scope="module")
def optimized(plate_case):
    plate, surface, matrix, func = plate_case
    return optimize_depths(
        plate, surface, matrix, func, material=get_material("lambertian-0.87"), target="paper", n_rays=N_RAYS
    )


def test_optimized_depths_meet_the_target_shallower_than_uniform(plate_case, optimized):
    plate, surface, matrix, func = plate_case
    material = get_material("lambertian-0.87")
    assert optimized.meets_target
    depths = optimized.depths
    assert np.all(depths[~matrix] == 0) and np.all(depths[matrix] > 0)
    assert np.all(depths <= optimized.max_depths + LAYER_TOL)
    mean = float(depths[matrix].mean())
    # uniform carving at the optimized mean misses the target; the shallowest uniform depth
    # that meets it is about the deepest module's (4.32 mm against 4.30 and 4.78 by the two
    # loops of carve.depth.CLOSE_SHORT), far past the mean
    at_mean = uniform_depths(plate, surface, matrix, func, mean, material=material, n_rays=N_RAYS)
    assert not at_mean.meets_target
    uniform = shallowest_uniform_depths(plate, surface, matrix, func, material=material, n_rays=N_RAYS)
    assert uniform.meets_target
    assert mean < 0.8 * float(uniform.depths[matrix].max())
    assert mean < 0.8 * float(depths.max())
    # the carved mesh of the result is the one the check was made on
    assert optimized.mesh.is_watertight and optimized.mesh.body_count == 1


def test_layer_height_gives_whole_layers_and_still_meets(plate_case):
    _plate, surface, matrix, func = plate_case
    layer = 0.2
    # white PLA's flat curve wants finder centres near AO 0.04: about 10 mm deep
    thick = pocketed_plate(40.0, 40.0, 16.0)
    thick_surface = project_grid(thick, placement_for(thick, (20.0, 20.0, 16.0), samples=SAMPLES), surface.modules)
    result = optimize_depths(
        thick, thick_surface, matrix, func, material=get_material("pla-white-measured"), target="paper",
        layer_height=layer, n_rays=N_RAYS,
    )
    d = result.depths[matrix]
    assert result.meets_target
    assert np.allclose(d / layer, np.round(d / layer), atol=1e-6)
    assert np.all(result.max_depths / layer - np.round(result.max_depths / layer) < 1e-6)


def test_target_out_of_reach_reports_modules_at_their_maximal_depth(plate_case):
    plate, surface, matrix, func = plate_case
    thin = pocketed_plate(40.0, 40.0, 2.5)
    placement = placement_for(thin, (20.0, 20.0, 2.5), samples=SAMPLES)
    thin_surface = project_grid(thin, placement, surface.modules)
    assert np.allclose(module_max_depths(thin_surface), 1.5)
    result = optimize_depths(
        thin, thin_surface, matrix, func, material=get_material("pla-white-measured"), target="paper",
        n_rays=N_RAYS, max_iterations=4,
    )
    assert not result.meets_target
    assert result.at_max.any()
    assert np.all(result.depths <= 1.5 + LAYER_TOL)


def test_shallowest_uniform_depth_meets_and_a_tolerance_less_does_not(plate_case):
    plate, surface, matrix, func = plate_case
    material = get_material("lambertian-0.87")
    found = shallowest_uniform_depths(
        plate, surface, matrix, func, material=material, tolerance=UNIFORM_TOL_MM, n_rays=N_RAYS
    )
    assert found.meets_target and found.converged and found.method == "uniform"
    depth = float(found.depths[matrix].max())
    assert np.allclose(found.depths[matrix], depth) and np.all(found.depths[~matrix] == 0)
    assert worst_margin(found.check) >= 0
    # the bracket closed: one tolerance shallower misses the target
    less = uniform_depths(plate, surface, matrix, func, depth - UNIFORM_TOL_MM, material=material, n_rays=N_RAYS)
    assert not less.meets_target and worst_margin(less.check) < 0
    # every trial on the material's own model is recorded
    assert any(it.meets for it in found.iterations) and any(not it.meets for it in found.iterations)


def test_shallowest_uniform_depth_on_whole_layers(plate_case):
    plate, surface, matrix, func = plate_case
    material = get_material("lambertian-0.87")
    layer = 0.2
    found = shallowest_uniform_depths(
        plate, surface, matrix, func, material=material, layer_height=layer, n_rays=N_RAYS
    )
    depth = float(found.depths[matrix].max())
    assert found.meets_target
    assert abs(depth / layer - round(depth / layer)) < 1e-6
    less = uniform_depths(plate, surface, matrix, func, depth - layer, material=material, n_rays=N_RAYS)
    assert not less.meets_target


def test_shallowest_uniform_depth_out_of_reach_returns_the_deepest_trial(plate_case):
    # under the white-PLA curve a uniform carve needs far more than this 8 mm plate allows
    plate, surface, matrix, func = plate_case
    found = shallowest_uniform_depths(
        plate, surface, matrix, func, material=get_material("pla-white-measured"), n_rays=N_RAYS
    )
    assert not found.meets_target and not found.converged
    assert np.allclose(found.depths[matrix], found.max_depths[matrix])
    assert found.at_max.any()


def test_repair_share_out_of_range_is_refused(plate_case):
    plate, surface, matrix, func = plate_case
    with pytest.raises(InputError, match="repair_share"):
        optimize_depths(plate, surface, matrix, func, material=get_material("lambertian-0.87"), n_rays=N_RAYS,
                        max_iterations=2, repair_share=1.5)


def test_with_repair_share_the_loop_stops_shrinking_once_few_modules_fail(plate_case):
    """From REPAIR_FROM on, with every module allowed to count as few, no passing module gets
    shallower and the carve still meets the target."""
    from carve.depth import REPAIR_FROM

    plate, surface, matrix, func = plate_case
    seen = []
    result = optimize_depths(plate, surface, matrix, func, material=get_material("lambertian-0.87"),
                             n_rays=N_RAYS, repair_share=1.0, progress=seen.append)
    assert result.meets_target
    assert len(seen) > REPAIR_FROM + 1  # the loop went past REPAIR_FROM: the test is not vacuous
    means = [it.mean_depth_mm for it in seen]
    assert all(b >= a - 1e-9 for a, b in zip(means[REPAIR_FROM:], means[REPAIR_FROM + 1:]))


def test_close_short_ends_a_bracket_whose_passing_end_misses_the_aim():
    """A bracketed module whose passing end passes by less than the loop's margin is done there
    with ``close_short``; without it regula falsi probes shallower, inside the bracket."""
    from carve.depth import GOAL_MARGIN, _Brackets, _next_depths

    br = _Brackets.empty(2)
    br.lo[:], br.g_lo[:] = 1.0, 0.40  # failing at 1 mm
    br.hi[:] = 1.5  # passing at 1.5 mm: (0, 0) by less than the margin, (1, 1) by more
    goal = np.full((2, 2), 0.30)
    aim = goal - GOAL_MARGIN
    br.g_hi[:] = goal - GOAL_MARGIN / 2
    br.g_hi[1, 1] = goal[1, 1] - 5 * GOAL_MARGIN
    depth = np.full((2, 2), 1.5)
    means = br.g_hi.copy()
    passing = np.ones((2, 2), dtype=bool)
    args = (br, depth, means, aim, np.full((2, 2), np.nan), passing, ~passing, 0.05, False)
    probed, bracket, closed = _next_depths(*args)
    assert bracket.all() and not closed.any()
    assert np.all((probed > 1.0) & (probed < 1.5))
    new, _bracket, closed = _next_depths(*args, close_short=True)
    assert closed[0, 0] and not closed[1, 1]
    assert new[0, 0] == 1.5 and 1.0 < new[1, 1] < 1.5


def test_the_loop_with_close_short_meets_the_target_about_as_deep(plate_case):
    """Closing short of the aim (the default with bounced light) ends the loop sooner, on a met
    target, within 3% of the depth of the loop that creeps on (17 iterations against 15 here)."""
    plate, surface, matrix, func = plate_case
    kw = dict(material=get_material("lambertian-0.87"), target="paper", n_rays=N_RAYS)
    full = optimize_depths(plate, surface, matrix, func, **kw, close_short=False)
    short = optimize_depths(plate, surface, matrix, func, **kw)
    assert short.meets_target and full.meets_target
    assert len(short.iterations) < len(full.iterations)
    mean = short.state.depths[matrix].mean()
    assert mean == pytest.approx(full.state.depths[matrix].mean(), rel=0.03)


def test_a_blob_is_one_depth_within_each_modules_limit():
    """The loop carves a wide blob at its neediest module's depth, but never past the maximal
    depth of a module under which the part is thinner (its wall stays)."""
    from carve.depth import _DepthLimits, _one_depth_a_blob

    blobs = np.zeros((4, 4), dtype=int)
    blobs[1:4, 1:4] = 1
    black = blobs > 0
    black[0, 0] = True
    max_d = np.full((4, 4), 6.0)
    max_d[3, 3] = 2.5  # thin under one corner of the blob
    limits = _DepthLimits(max_d=max_d, lowest=0.1, layer=None, tol=0.01)
    depth = np.where(black, 1.0, 0.0)
    depth[2, 2] = 4.0
    out = _one_depth_a_blob(depth, blobs, limits, black)
    assert np.all(out <= max_d) and out[3, 3] == 2.5
    others = (blobs > 0) & (max_d > 2.5)
    assert np.all(out[others] == 4.0)
    assert out[0, 0] == 1.0 and not out[~black].any()


def test_the_loops_samples_do_not_follow_the_carved_meshs_triangles(monkeypatch):
    """The same pockets built as other triangles (the prisms united by manifold3d instead of
    one mesh) give every sample the same irradiance: no sample ray meets a face's edge, where
    it would take whichever face the ray engine's tree gives it (5 x 5 samples a module put 9
    on the creases of a sloped floor's pit)."""
    import trimesh

    import carve.depth as depth_module
    import carve.pockets as pockets
    from carve.depth import simulate_irradiance
    from carve.pockets import floors_for, surface_pockets

    symbol = encode("crease", version=1, ecc="L")
    n = symbol.size
    mesh = trimesh.creation.box(extents=(40.0, 40.0, 8.0))
    placement = placement_for(mesh, (0.0, 0.0, 4.0), direction=(0, 0, -1), module_size=1.2, samples=5)
    surface = project_grid(mesh, placement, n)
    rng = np.random.default_rng(3)
    depths = symbol.matrix * rng.choice([0.6, 1.0, 1.5], (n, n))
    floors = floors_for("sloped", symbol.function_mask)
    carved = surface_pockets(mesh, placement, depths, floors=floors, max_depths=module_max_depths(surface))
    monkeypatch.setattr(pockets, "_direct_tool", lambda *args: None)  # the prisms united by manifold3d
    united = surface_pockets(mesh, placement, depths, floors=floors, max_depths=module_max_depths(surface))
    assert len(carved.faces) != len(united.faces) or not np.array_equal(carved.faces, united.faces)
    material = get_material("lambertian-0.87")
    lamp = np.array([[0.3, 0.2, 0.93]])
    a = simulate_irradiance(carved, surface, material, lamp, n_rays=N_RAYS, seed=0)
    b = simulate_irradiance(united, surface, material, lamp, n_rays=N_RAYS, seed=0)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-6)
    # on the grid's points themselves some samples change face with the triangles
    monkeypatch.setattr(depth_module, "SAMPLE_NUDGE_MODULES", (0.0, 0.0))
    a0 = simulate_irradiance(carved, surface, material, lamp, n_rays=N_RAYS, seed=0)
    b0 = simulate_irradiance(united, surface, material, lamp, n_rays=N_RAYS, seed=0)
    assert np.abs(a0[0] - b0[0]).max() > 1e-3


def test_the_loop_keeps_a_mesh_with_its_connectors(plate_case, optimized, tmp_path):
    """The loop traces its meshes without the connector columns; the mesh it returns has
    them, so diagonal pockets survive a file that merges vertices (STL)."""
    from carve.export import export_mesh
    from carve.mesh import load_mesh
    from carve.pockets import _pinches

    assert len(_pinches(optimized.depths))  # the symbol has diagonal contacts
    back = load_mesh(export_mesh(optimized.mesh, tmp_path / "carved.stl"))
    assert back.is_watertight and back.body_count == 1


def test_the_samples_a_loop_traces_meet_the_mesh_where_all_of_them_do(plate_case, optimized):
    from carve.depth import _hit_samples

    _plate, surface, _matrix, _func = plate_case
    carved = optimized.state.mesh
    points, normals = _hit_samples(carved, surface)
    which = np.flatnonzero(np.random.default_rng(5).random(len(points)) < 0.3)
    some_points, some_normals = _hit_samples(carved, surface, which)
    np.testing.assert_array_equal(some_points, points[which])
    np.testing.assert_array_equal(some_normals, normals[which])
