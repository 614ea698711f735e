"""carve.pockets.surface_pockets: prism pockets along d on any surface."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from carve.carving import check_closed
from carve.placement import placement_for
from carve.pockets import grid_corner_depths, module_pocket_plate, surface_pockets
from carve.qr import encode
from sim.errors import InputError, MeshError

MODULE = 1.2
QUIET = 4
#: The connectors at diagonal pinches add hair-thin columns to the pockets' volume.
VOLUME_RTOL = 1e-5
#: Curved floors are four-corner facets of the surface moved along d: the removed volume
#: differs from module area x depth by the sagitta of a module (< 0.1 % here).
CURVED_VOLUME_RTOL = 0.01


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
