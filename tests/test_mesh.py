"""carve.mesh: what a mesh file may hold, the repairs made on load with a note, and the right
reason for a mesh that is not a closed outward volume; the one module-size bound."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from carve.mesh import check_closed, duplicate_faces, load_mesh, mesh_repairs
from carve.placement import MODULE_SIZE_RANGE_MM, Placement, check_module_size, placement_for
from carve.pockets import module_pocket_plate
from carve.region import find_region
from protocols.cli import main
from sim.errors import MeshError, PlacementError

#: The plate the CLI tests carve without --at: room for a Version 1 code of 1.2 mm modules.
PLATE_MM = (44.0, 44.0, 10.0)
#: Quick carve settings: one uniform depth (no depth loop), few samples, rays and spp.
QUICK = ["--uniform", "3", "--samples", "3", "--rays", "16", "--spp", "8"]


def _plate() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=PLATE_MM)


def _one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    return lines[0]


def _write(mesh: trimesh.Trimesh, path) -> str:
    with np.errstate(invalid="ignore"):  # face normals of a NaN vertex
        mesh.export(path)
    return str(path)


# --------------------------------------------------------------------- files that are no mesh


def test_random_bytes_stl_is_not_a_valid_stl(tmp_path, capsys):
    path = tmp_path / "noise.stl"
    path.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(MeshError, match="not a valid STL file"):
        load_mesh(path)
    assert main(["carve", str(path), "--data", "x", "--out", str(tmp_path / "out")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "not a valid STL file" in line and "module" not in line  # not "No module named ..."
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("suffix", [".obj", ".off", ".ply", ".3mf"])
def test_random_bytes_in_other_formats_are_not_valid_files(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(1).bytes(5000))
    with pytest.raises(MeshError, match=f"not a valid {suffix[1:].upper()} file") as info:
        load_mesh(path)
    assert "No module named" not in str(info.value)


def test_binary_and_ascii_stl_still_load(tmp_path):
    box = _plate()
    binary = tmp_path / "b.stl"
    binary.write_bytes(trimesh.exchange.stl.export_stl(box))
    ascii_ = tmp_path / "a.stl"
    ascii_.write_text(trimesh.exchange.stl.export_stl_ascii(box))
    for path in (binary, ascii_):
        mesh = load_mesh(path)
        assert mesh.is_watertight and mesh.volume == pytest.approx(box.volume) and mesh_repairs(mesh) == ()


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_vertex_is_named(tmp_path, suffix, value):
    box = _plate()
    vertices = box.vertices.copy()
    vertices[0, 0] = value
    path = _write(trimesh.Trimesh(vertices, box.faces, process=False), tmp_path / f"bad{suffix}")
    with pytest.raises(MeshError, match="NaN or infinite coordinate"):
        load_mesh(path)


def test_nan_vertex_through_the_cli_names_the_nan(tmp_path, capsys):
    box = _plate()
    vertices = box.vertices.copy()
    vertices[3] = np.nan
    path = _write(trimesh.Trimesh(vertices, box.faces, process=False), tmp_path / "nan.stl")
    assert main(["carve", path, "--data", "x", "--out", str(tmp_path / "out")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "NaN or infinite coordinate" in line and "open edges" not in line


def test_check_closed_names_nan_in_memory():
    box = _plate()
    vertices = box.vertices.copy()
    vertices[0] = np.nan
    with pytest.raises(MeshError, match="NaN or infinite"):
        check_closed(trimesh.Trimesh(vertices, box.faces, process=False))


# ------------------------------------------------------------------------ repairs with a note


def test_duplicate_faces_are_dropped_on_load_with_a_note(tmp_path):
    box = _plate()
    doubled = trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:3]]), process=False)
    assert int(duplicate_faces(doubled).sum()) == 3
    with pytest.raises(MeshError, match="3 duplicated faces"):
        check_closed(doubled)  # in memory: named, not "0 open edges"
    mesh = load_mesh(_write(doubled, tmp_path / "dup.ply"))
    assert len(mesh.faces) == len(box.faces) and mesh.is_watertight
    (note,) = mesh_repairs(mesh)
    assert "dropped 3 duplicated faces" in note
    check_closed(mesh)


def test_inward_mesh_is_inverted_on_load_with_a_note(tmp_path):
    inward = _plate()
    inward.invert()
    assert inward.volume < 0
    mesh = load_mesh(_write(inward, tmp_path / "inward.stl"))
    (note,) = mesh_repairs(mesh)
    assert "wound inward" in note and "inverted" in note
    assert mesh.volume == pytest.approx(-inward.volume)
    check_closed(mesh)
    unrepaired = load_mesh(tmp_path / "inward.stl", repair=False)
    assert unrepaired.volume < 0 and mesh_repairs(unrepaired) == ()


def test_inward_mesh_in_memory_is_refused_with_the_right_reason():
    inward = _plate()
    inward.invert()
    with pytest.raises(MeshError, match="normals point inward"):
        find_region(inward, 21, module_size=1.2, n_candidates=50)  # not "hidden by another part"


def test_inward_mesh_with_duplicate_faces_carves_without_at_and_says_so(tmp_path, capsys):
    """A CAD export wound inward with doubled faces: repaired on load, carved, noted."""
    box = _plate()
    bad = trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:2]])[:, ::-1], process=False)
    path = _write(bad, tmp_path / "cad.stl")
    out = tmp_path / "out"
    code = main(["carve", path, "--data", "x", "--out", str(out), "--json", *QUICK])
    captured = capsys.readouterr()
    assert code in (0, 1), captured.err
    notes = [line for line in captured.err.splitlines() if "note:" in line]
    assert len(notes) == 2 and "duplicated faces" in notes[0] and "wound inward" in notes[1]
    report = json.loads((out / "report.json").read_text())
    assert len(report["mesh_repairs"]) == 2 and "placement_chosen" in report
    carved = load_mesh(out / "carved.stl")
    assert carved.is_watertight and carved.volume > 0 and mesh_repairs(carved) == ()


# ----------------------------------------------------------------------------- module size


@pytest.mark.parametrize("size", [1e-9, 0.0, -1.0, 1e6, float("nan"), "1.2", True])
def test_module_size_out_of_range_is_refused_where_it_enters(size):
    with pytest.raises(PlacementError, match="module_size must be a number of mm from 0.1 to 100"):
        Placement(point=(0, 0, 0), direction=(0, 0, -1), up=(0, 1, 0), module_size=size)
    with pytest.raises(PlacementError, match="module_size"):
        placement_for(_plate(), (0, 0, 5), module_size=size)
    with pytest.raises(PlacementError, match="module_size"):
        module_pocket_plate(np.ones((3, 3)), size)


def test_module_size_bounds_are_accepted():
    for size in MODULE_SIZE_RANGE_MM:
        assert check_module_size(size) == size


@pytest.mark.parametrize("at", [[], ["--at", "0,0,5"]])
def test_tiny_module_size_through_the_cli_is_one_line(tmp_path, capsys, at):
    path = _write(_plate(), tmp_path / "plate.stl")
    assert main(["carve", path, "--data", "x", "--out", str(tmp_path / "out"), "--module-size", "1e-9", *at]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "--module-size must be a number of mm from 0.1 to 100" in line and "zero vector" not in line
    assert not (tmp_path / "out").exists()


def test_tiny_module_size_in_a_study_is_one_line(tmp_path, capsys):
    protocol = tmp_path / "p.toml"
    protocol.write_text(
        '[study]\nname = "tiny"\ntrials = 1\nseed = 1\ndecoders = ["zxing-cpp"]\nvalidator = false\n'
        'design = "one-at-a-time"\n[source]\nkind = "render"\nengine = "ao"\nmaterial = "lambertian-0.87"\n'
        '[source.plate]\npayload = "x"\nversion = 1\necc = "M"\ndepth_mm = 3.0\nmodule_mm = 1.2\n'
        "[factors]\nmodule_mm = [1e-9]\n"
    )
    assert main(["study", str(protocol), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "module_mm levels must lie in [0.1, 100] mm" in err and "zero vector" not in err


# --------------------------------------------------------------------- units and folders


def test_a_folder_given_as_the_mesh_is_named_a_folder(tmp_path):
    # before: "mesh file '.../part.stl' not found" for a folder of that name
    folder = tmp_path / "part.stl"
    folder.mkdir()
    with pytest.raises(MeshError, match="is a folder; give the path to a mesh file"):
        load_mesh(folder)


def test_units_note_for_a_mesh_far_from_mm():
    from carve.mesh import units_note

    assert "--scale 1000" in units_note(trimesh.creation.box(extents=(0.04, 0.04, 0.01)), "m.stl")
    assert "0.001 for micrometres" in units_note(trimesh.creation.box(extents=(4e5, 4e5, 1e5)), "m.stl")
    assert units_note(_plate(), "m.stl") is None


def test_a_mesh_in_metres_through_the_cli_says_scale_in_its_one_line(tmp_path, capsys):
    # before: "... 800 leave the mesh; use ... a larger mesh (--scale)": nothing said the file was in metres
    plate = _plate()
    plate.apply_scale(0.001)
    path = _write(plate, tmp_path / "plate_m.stl")
    assert main(["carve", path, "--data", "x", "--out", str(tmp_path / "out"), "--qr-version", "1", *QUICK]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "no region of this mesh" in line and "plate_m.stl is only 0.044 mm across" in line
    assert "--scale 1000" in line and not (tmp_path / "out").exists()


def test_the_last_meshs_manifold_is_kept_while_it_lives_unchanged():
    import gc

    import carve.mesh as mesh_module

    box = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    first = mesh_module.to_manifold(box)
    assert mesh_module.to_manifold(box) is first
    box.vertices = box.vertices * 2.0  # a changed mesh is converted again
    again = mesh_module.to_manifold(box)
    assert again is not first and abs(again.volume() - 8000.0) < 1e-6
    del box
    gc.collect()
    assert mesh_module._LAST_MANIFOLD[0] is None
