"""Pockets by boolean: checked by properties (watertight, volume removed, bounds)."""

import numpy as np
import pytest
import trimesh

from carve.mesh import load_mesh, to_manifold
from carve.export import export_mesh
from carve.pockets import (
    Pocket,
    _pinches,
    connector_volume,
    module_pocket_plate,
    pocketed_plate,
)
from sim.errors import InputError, MeshError

VOLUME_RTOL = 1e-9
#: STL stores float32 vertices
STL_VOLUME_RTOL = 1e-5


def test_pocketed_plate_removes_exact_volume():
    pockets = [Pocket(2, 2, 1.2, 1.2, 1.0), Pocket(5, 5, 3.0, 0.6, 2.5)]
    mesh = pocketed_plate(10, 10, 3, pockets)
    assert mesh.is_watertight
    removed = sum(p.w * p.h * p.depth for p in pockets)
    assert mesh.volume == pytest.approx(300 - removed, rel=VOLUME_RTOL)
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [10, 10, 3]])


def test_module_plate_adjacent_modules_leave_no_slivers(tmp_path):
    rng = np.random.default_rng(0)
    depths = np.where(rng.random((21, 21)) < 0.5, rng.uniform(0.2, 2.0, (21, 21)), 0.0)
    assert _pinches(depths), "the pattern must hold diagonal contacts for this test"
    mesh = module_pocket_plate(depths, 1.2, quiet_zone=4, thickness=3.0)
    assert mesh.is_watertight
    assert mesh.body_count == 1
    side = (21 + 8) * 1.2
    expected = side * side * 3.0 - depths.sum() * 1.2 * 1.2 - connector_volume(depths, 1.2)
    assert mesh.volume == pytest.approx(expected, rel=VOLUME_RTOL)
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [side, side, 3.0]], atol=1e-9)
    # a file merges vertices by position: diagonal contacts must not pinch the solid there
    export_mesh(mesh, tmp_path / "plate.stl")
    reread = load_mesh(tmp_path / "plate.stl")
    assert reread.is_watertight
    assert reread.volume == pytest.approx(expected, rel=STL_VOLUME_RTOL)


def test_module_plate_orientation_row_zero_on_top():
    depths = np.zeros((3, 3))
    depths[0, 2] = 1.0  # top-right module
    mesh = module_pocket_plate(depths, 1.0, quiet_zone=0, thickness=2.0)
    lowest_top = mesh.vertices[np.isclose(mesh.vertices[:, 2], 1.0)]
    assert np.all(lowest_top[:, 0] >= 2.0 - 1e-9) and np.all(lowest_top[:, 1] >= 2.0 - 1e-9)


@pytest.mark.parametrize(
    "depths, kwargs",
    [
        (np.ones((2, 2)) * 3.0, {"thickness": 3.0}),
        (np.full((2, 2), np.nan), {}),
        (-np.ones((2, 2)), {}),
        (np.ones(4), {}),
    ],
)
def test_module_plate_bad_input(depths, kwargs):
    with pytest.raises(InputError):
        module_pocket_plate(depths, 1.2, **kwargs)


def test_pocket_outside_plate_is_refused():
    with pytest.raises(InputError, match="leaves"):
        pocketed_plate(10, 10, 3, [Pocket(9.5, 0, 1, 1, 1)])
    with pytest.raises(InputError, match="floor"):
        pocketed_plate(10, 10, 3, [Pocket(1, 1, 1, 1, 3)])


def test_open_mesh_is_refused_by_manifold():
    box = trimesh.creation.box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    with pytest.raises(MeshError, match="not a closed manifold"):
        to_manifold(open_box)


def test_load_mesh_errors(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "missing.stl")
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    with pytest.raises(MeshError, match="unknown mesh type"):
        load_mesh(bad)
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00" * 10)
    with pytest.raises(MeshError):
        load_mesh(garbage)


def test_load_mesh_scales_to_mm(shared):
    path = shared.mesh("bunny.off")
    mesh = load_mesh(path, scale=385.0)
    assert mesh.is_watertight
    assert 50 < mesh.extents.max() < 70
