"""carve.pockets.surface_pockets: prism pockets along d on any surface."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import carve.pockets as pockets
from carve.carving import check_closed
from carve.placement import placement_for
from carve.pockets import (
    TOOL_CLEARANCE_MM,
    SlopedFloors,
    floors_for,
    grid_corner_depths,
    module_pocket_plate,
    surface_pockets,
)
from carve.qr import encode
from sim.errors import InputError, MeshError

MODULE = 1.2
QUIET = 4
#: The connectors at diagonal pinches add hair-thin columns to the pockets' volume.
VOLUME_RTOL = 1e-5
#: Curved floors are four-corner facets of the surface moved along d: the removed volume
#: differs from module area x depth by the sagitta of a module (< 0.1 % here).
CURVED_VOLUME_RTOL = 0.01
#: The pocket tool built as one mesh and the union of its prisms are one solid: their
#: volumes, and the volume of their symmetric difference, agree to rounding.
SAME_SOLID_RTOL = 1e-9
#: First hits along d (float64 rays) on the two carves: the simplification after the cut
#: (SIMPLIFY_TOLERANCE_MM) may move a face by as much.
HIT_ATOL_MM = 1e-6
#: Samples on a triangle's edge count as inside it (barycentric slack).
BARYCENTRIC_SLACK = 1e-9


@pytest.fixture(scope="module")
def symbol():
    return encode("shadowqr", version=1, ecc="M", mask=0)


def _plate(n, thickness=5.0):
    return module_pocket_plate(np.zeros((n, n)), MODULE, quiet_zone=QUIET, thickness=thickness)


def test_flat_plate_agrees_with_module_pocket_plate(symbol):
    n = symbol.size
    rng = np.random.default_rng(0)
    depths = symbol.matrix * rng.uniform(0.5, 3.0, symbol.matrix.shape)
    plate = _plate(n)
    side = (n + 2 * QUIET) * MODULE
    placement = placement_for(plate, (side / 2, side / 2, 5.0))
    carved = surface_pockets(plate, placement, depths)
    reference = module_pocket_plate(depths, MODULE, quiet_zone=QUIET, thickness=5.0)
    assert carved.is_watertight and carved.body_count == 1
    assert carved.volume == pytest.approx(reference.volume, rel=VOLUME_RTOL)
    assert plate.volume - carved.volume == pytest.approx(float((depths * MODULE**2).sum()), rel=VOLUME_RTOL)
    assert np.allclose(carved.bounds, plate.bounds)


def test_carved_mesh_stays_watertight_through_an_stl_file(symbol, tmp_path):
    # diagonal neighbours (a checkerboard) would meet at bare edges: a file that merges
    # vertices by position (STL, float32) must still read back as one closed body
    from carve.export import export_mesh
    from carve.mesh import load_mesh

    n = symbol.size
    checker = (np.add.outer(np.arange(n), np.arange(n)) % 2 == 0) * 1.0
    plate = _plate(n)
    side = (n + 2 * QUIET) * MODULE
    carved = surface_pockets(plate, placement_for(plate, (side / 2, side / 2, 5.0)), checker)
    back = load_mesh(export_mesh(carved, tmp_path / "checker.stl"))
    assert back.is_watertight and back.body_count == 1
    # without the connectors (the depth loop's traced meshes) the same pockets, less columns
    # 2e-3 modules wide, but the file's merged vertices leave edges of four faces
    bare = surface_pockets(plate, placement_for(plate, (side / 2, side / 2, 5.0)), checker, connectors=False)
    width = 2 * pockets.CONNECTOR_HALF_WIDTH_MODULES * MODULE
    columns = len(pockets._pinches(checker)) * width**2 * (checker.max() + pockets.CONNECTOR_EXTRA_DEPTH_MM)
    assert 0 < bare.volume - carved.volume <= columns
    assert not load_mesh(export_mesh(bare, tmp_path / "bare.stl")).is_watertight


@pytest.mark.parametrize("shape", ["sphere", "cylinder"])
def test_curved_surface_pockets_follow_the_surface(symbol, shape):
    n = symbol.size
    if shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=5, radius=35.0)
    else:
        mesh = trimesh.creation.cylinder(radius=30.0, height=60.0, sections=256)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    top = float(mesh.bounds[1, 2])
    placement = placement_for(mesh, (0.0, 0.0, top), direction=(0, 0, -1))
    depths = symbol.matrix * 1.5
    corners = grid_corner_depths(mesh, placement, n)
    carved = surface_pockets(mesh, placement, depths, corner_depths=corners)
    assert carved.is_watertight and carved.body_count == 1
    removed = mesh.volume - carved.volume
    assert removed == pytest.approx(float((depths * MODULE**2).sum()), rel=CURVED_VOLUME_RTOL)
    # the floors lie 1.5 mm along d below the surface: the carved mesh's first hits along d
    # at module centres are deeper than the uncarved surface by the depth
    from carve.surface import project_grid

    before = project_grid(mesh, placement, n, check=False)
    after = project_grid(carved, placement, n, check=False)
    mid = placement.samples // 2
    step = after.depth[..., mid, mid] - before.depth[..., mid, mid]
    assert np.allclose(step[symbol.matrix], 1.5, atol=0.02)
    assert np.allclose(step[~symbol.matrix], 0.0, atol=1e-4)


def test_open_mesh_is_refused_with_a_repair_hint():
    box = trimesh.creation.box(extents=(10, 10, 10))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    with pytest.raises(MeshError, match="fill holes"):
        check_closed(open_box)
    with pytest.raises(MeshError):
        surface_pockets(open_box, placement_for(box, (0, 0, 5)), np.ones((3, 3)))


def test_bad_depths_are_refused(symbol):
    plate = _plate(symbol.size)
    placement = placement_for(plate, (17.4, 17.4, 5.0))
    for bad in (np.ones((3, 4)), -np.ones((3, 3)), np.full((3, 3), np.nan)):
        with pytest.raises(InputError):
            surface_pockets(plate, placement, bad)


def _depth_grid(rng, n, pattern):
    """(n, n) mm with uncarved modules: equal neighbours (``levels``), diagonal-only contacts
    (``checker``) or depths all different (``uniform``)."""
    if pattern == "levels":
        depths = rng.choice([0.0, 0.6, 0.6, 1.1], (n, n))
    elif pattern == "checker":
        checker = np.add.outer(np.arange(n), np.arange(n)) % 2 == 0
        depths = checker * rng.choice([0.5, 0.9], (n, n)) * (rng.random((n, n)) < 0.85)
    else:
        depths = np.where(rng.random((n, n)) < 0.7, rng.uniform(0.2, 2.0, (n, n)), 0.0)
    depths[n // 2, n // 2] = 0.7
    return depths


def _floors(rng, floor, depths):
    """(floors, max_depths) for ``flat``, ``sloped`` and ``capped`` (caps that bind)."""
    n = depths.shape[0]
    if floor == "flat":
        return None, None
    floors = SlopedFloors(cells=rng.random((n, n)) < 0.5, subdivisions=4)
    caps = depths + rng.uniform(0.0, 1.5, (n, n)) if floor == "capped" else np.full((n, n), 20.0)
    return floors, caps


def _assert_same_solid(a, b):
    assert a.volume() == pytest.approx(b.volume(), rel=SAME_SOLID_RTOL)
    assert (a - b).volume() + (b - a).volume() < SAME_SOLID_RTOL * b.volume()


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("pattern", ["levels", "checker", "uniform"])
@pytest.mark.parametrize("floor", ["flat", "sloped", "capped"])
def test_the_direct_tool_is_the_union_of_the_prisms(floor, pattern, seed):
    import manifold3d

    rng = np.random.default_rng(seed)
    n = 7
    depths = _depth_grid(rng, n, pattern)
    corners = rng.uniform(-0.4, 0.4, (n + 1, n + 1))  # a bumpy surface
    floors, caps = _floors(rng, floor, depths)
    top = float(corners.min()) - TOOL_CLEARANCE_MM
    args = (depths, corners, top, floors, MODULE, caps)
    vertices, faces = pockets._direct_mesh(*args)
    # edge-manifold before manifold3d sees it (which pairs an edge's four faces as it likes)
    built = trimesh.Trimesh(vertices, faces, process=False)
    assert built.is_watertight and built.is_winding_consistent and built.volume > 0
    direct = pockets._direct_tool(*args)
    prisms = pockets._prism_tools(*args)
    modules = int((depths > 0).sum())
    _assert_same_solid(direct, manifold3d.Manifold.batch_boolean(prisms[:modules], manifold3d.OpType.Add))
    # with the connectors at the diagonal contacts, as surface_pockets cuts it
    _assert_same_solid(pockets._pocket_tool(*args), manifold3d.Manifold.batch_boolean(prisms, manifold3d.OpType.Add))


def _first_hits(mesh, placement, n):
    """(n, n, s, s) float, mm: depth along d of the first face each sample's ray meets, in
    float64 (the ray engine works in float32: 1e-5 mm at these coordinates)."""
    x, y = placement.sample_xy(n)
    xs, ys = np.unique(x), np.unique(y)  # the samples lie on a grid
    front = mesh.face_normals @ placement.d < 0  # faces toward the camera; not the walls
    tri = placement.to_grid(mesh.triangles[front])  # (f, 3, 3): x, y, depth
    lo, hi = tri[..., :2].min(axis=1) - BARYCENTRIC_SLACK, tri[..., :2].max(axis=1) + BARYCENTRIC_SLACK
    # each face against the samples in its bounding box
    x0, x1 = np.searchsorted(xs, lo[:, 0]), np.searchsorted(xs, hi[:, 0], side="right")
    y0, y1 = np.searchsorted(ys, lo[:, 1]), np.searchsorted(ys, hi[:, 1], side="right")
    wide, count = x1 - x0, (x1 - x0) * (y1 - y0)
    f = np.repeat(np.arange(len(tri)), count)
    step = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    px, py = x0[f] + step % wide[f], y0[f] + step // wide[f]
    a, e1, e2 = tri[f, 0], tri[f, 1] - tri[f, 0], tri[f, 2] - tri[f, 0]
    rel = np.column_stack([xs[px], ys[py]]) - a[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    l1 = (rel[:, 0] * e2[:, 1] - rel[:, 1] * e2[:, 0]) / det
    l2 = (e1[:, 0] * rel[:, 1] - e1[:, 1] * rel[:, 0]) / det
    inside = (l1 >= -BARYCENTRIC_SLACK) & (l2 >= -BARYCENTRIC_SLACK) & (l1 + l2 <= 1 + BARYCENTRIC_SLACK)
    best = np.full((len(ys), len(xs)), np.inf)
    np.minimum.at(best, (py[inside], px[inside]), (a[:, 2] + l1 * e1[:, 2] + l2 * e2[:, 2])[inside])
    return best[np.searchsorted(ys, y), np.searchsorted(xs, x)]


@pytest.mark.parametrize("floor", ["flat", "sloped", "capped"])
def test_surface_pockets_carves_what_the_union_of_prisms_carves(symbol, floor, monkeypatch):
    n = symbol.size
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=35.0)
    placement = placement_for(mesh, (0.0, 0.0, 35.0), direction=(0, 0, -1), samples=3)
    rng = np.random.default_rng(1)
    depths = symbol.matrix * rng.choice([0.8, 0.8, 1.4, 2.0], (n, n))  # equal and diagonal neighbours
    floors = None if floor == "flat" else floors_for("sloped", symbol.function_mask)
    caps = None if floor == "flat" else depths + (0.6 if floor == "capped" else 20.0)
    kwargs = dict(corner_depths=grid_corner_depths(mesh, placement, n), floors=floors, max_depths=caps)
    carved = surface_pockets(mesh, placement, depths, **kwargs)
    monkeypatch.setattr(pockets, "_direct_tool", lambda *args: None)  # the prisms united by manifold3d
    united = surface_pockets(mesh, placement, depths, **kwargs)
    assert carved.is_watertight and carved.body_count == 1
    assert carved.volume == pytest.approx(united.volume, rel=SAME_SOLID_RTOL)
    assert mesh.volume - carved.volume == pytest.approx(mesh.volume - united.volume, rel=SAME_SOLID_RTOL)
    np.testing.assert_allclose(_first_hits(carved, placement, n), _first_hits(united, placement, n),
                               rtol=0, atol=HIT_ATOL_MM)
