"""protocols.batch and ``shadowqr batch``: a tiny batch on a flat plate, resume, bad rows and input."""

from __future__ import annotations

import csv
import json

import pytest
import trimesh

from carve.placement import placement_for, write_placement
from protocols.batch import BatchSettings, read_payloads, run_batch
from protocols.cli import main
from sim.errors import InputError

#: A payload no code at this placement can hold (its region would leave the plate).
TOO_LONG = "X" * 3000


@pytest.fixture()
def plate(tmp_path):
    mesh = trimesh.creation.box((40.0, 40.0, 8.0))
    mesh.apply_translation((0.0, 0.0, -4.0))
    mesh_path = tmp_path / "plate.stl"
    mesh.export(mesh_path)
    placement = placement_for(mesh, (0.0, 0.0, 0.0), direction=(0.0, 0.0, -1.0), module_size=1.2, samples=3)
    place_path = write_placement(placement, tmp_path / "placement.json")
    return mesh_path, place_path


def _settings(plate):
    mesh_path, place_path = plate
    # uniform 3 mm pockets, a matte material, a quick ao check render
    return BatchSettings(mesh=str(mesh_path), placement=str(place_path), profile="lambertian-0.87", uniform=3.0,
                         n_rays=8, engine="ao", spp=8, px_per_module=6)


def test_batch_carves_validates_and_resumes(tmp_path, plate):
    payloads = tmp_path / "payloads.csv"
    payloads.write_text(f"id,payload\nSN-1,SN-0001\nlong,{TOO_LONG}\n", encoding="utf-8")
    rows = read_payloads(payloads)
    out = tmp_path / "out"
    result = run_batch(rows, _settings(plate), out, workers=1, progress=False)
    assert result.n_run == 2 and not result.all_met
    good, bad = result.rows
    assert good["status"] == "done" and good["version"] == 1 and good["decoded"], good
    for name in ("carved.stl", "render.png", "validation.json", "report.json"):
        assert (out / "SN-1" / name).is_file()
    assert trimesh.load(out / "SN-1" / "carved.stl").is_watertight
    assert json.loads((out / "SN-1" / "validation.json").read_text())["text"] == "SN-0001"
    assert bad["status"] == "error" and "leaves the mesh" in bad["message"]
    with open(result.summary_csv, newline="", encoding="utf-8") as fh:
        assert [r["id"] for r in csv.DictReader(fh)] == ["SN-1", "long"]
    again = run_batch(rows, _settings(plate), out, workers=1, progress=False)
    assert (again.n_run, again.n_skipped) == (0, 2)
    assert [r["id"] for r in again.rows] == ["SN-1", "long"]


@pytest.mark.parametrize(
    "content, words",
    [("id,text\n1,a\n", "needs a 'payload' column"), ("id,payload\n", "has no rows"),
     ("id,payload\na b,x\n", "may hold only"), ("id,payload\nA,x\nA,y\n", "repeated"), ("id,payload\nA,\n", "empty")],
)
def test_bad_payload_files(tmp_path, content, words):
    path = tmp_path / "p.csv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(InputError, match=words):
        read_payloads(path)


def test_cli_batch_missing_placement_exit_2(tmp_path, plate, capsys):
    mesh_path, _ = plate
    payloads = tmp_path / "payloads.csv"
    payloads.write_text("payload\nA\n", encoding="utf-8")
    code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err
    assert "placement" in err and err.count("\n") == 1
