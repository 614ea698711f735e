"""protocols.batch and ``shadowqr batch``: a tiny batch on a flat plate, resume, bad rows and input."""

from __future__ import annotations

import csv
import json

import pytest
import trimesh

from carve.placement import placement_for, write_placement
from protocols.batch import BatchSettings, BatchTask, compute_row, read_payloads, run_batch, write_row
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
                         n_rays=8, engine="ao", spp=8, px_per_module=8)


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


def test_workers_write_nothing_the_batch_process_writes_the_files(tmp_path, plate):
    # a Dask worker on another machine cannot write into the batch's output folder: it sends
    # the carve back (pickled), and the process running the batch writes it
    import pickle

    task = BatchTask("SN-7", "SN-0007", str(tmp_path / "out" / "SN-7"), _settings(plate))
    output = pickle.loads(pickle.dumps(compute_row(task)))
    assert not (tmp_path / "out").exists()
    assert output.row["status"] == "done" and output.mesh.is_watertight
    row = write_row(output, inputs=[task.settings.mesh, task.settings.placement])
    assert row["decoded"] and row["id"] == "SN-7"
    for name in ("carved.stl", "render.png", "validation.json", "report.json"):
        assert (tmp_path / "out" / "SN-7" / name).is_file()


def test_resume_refuses_another_payload_or_other_settings(tmp_path, plate):
    # rows ids are folder names: a folder carved for one payload or one set of settings is never
    # passed off as another's (rows numbered by position shift when a row is inserted)
    import dataclasses

    out = tmp_path / "out"
    first = run_batch([("0001", TOO_LONG)], _settings(plate), out, workers=1, progress=False)
    assert first.rows[0]["status"] == "error"
    before = (out / "0001" / "report.json").read_bytes()
    with pytest.raises(InputError, match="holds the carve of payload"):
        run_batch([("0001", TOO_LONG + "Y")], _settings(plate), out, workers=1, progress=False)
    with pytest.raises(InputError, match="other settings.*spp 8 -> 16"):
        run_batch([("0001", TOO_LONG)], dataclasses.replace(_settings(plate), spp=16), out, workers=1, progress=False)
    assert (out / "0001" / "report.json").read_bytes() == before
    again = run_batch([("0001", TOO_LONG)], _settings(plate), out, workers=1, progress=False)
    assert (again.n_run, again.n_skipped) == (0, 1)


def test_cli_batch_never_writes_over_the_payload_file(tmp_path, plate, capsys):
    mesh_path, place_path = plate
    out = tmp_path / "out"
    out.mkdir()
    payloads = out / "summary.csv"
    payloads.write_text("payload\nA\n", encoding="utf-8")
    code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(place_path), "--out", str(out)])
    assert code == 2 and "is an input file" in capsys.readouterr().err
    assert payloads.read_text(encoding="utf-8") == "payload\nA\n"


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


def test_batch_on_a_dask_local_cluster(tmp_path, plate):
    from distributed import LocalCluster

    rows = [("SN-1", "SN-0001"), ("long", TOO_LONG)]
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        result = run_batch(rows, _settings(plate), tmp_path / "out", dask_address=cluster.scheduler_address,
                           progress=False)
    assert [r["status"] for r in result.rows] == ["done", "error"] and result.rows[0]["decoded"]
    assert (tmp_path / "out" / "SN-1" / "carved.stl").is_file() and (tmp_path / "out" / "long" / "report.json").is_file()


@pytest.mark.parametrize(
    "change, words",
    [(["--profile", "nonsense"], "built-in profile"), ("junk-mesh", "not a valid STL file"),
     ("open-mesh", "not a closed volume (3 open edges)"), (["--px-per-module", "1"], "from 8 to 64 pixels a module"),
     (["--seed", "4294967296"], "seed from 0 to 4294967295"), (["--seed", "-1"], "seed from 0 to 4294967295"),
     # before: a placement that misses the mesh (here: the mesh scaled to metres) failed every row (exit 1)
     (["--scale", "0.001"], "does not fit --mesh"),
     # before: --workers 0 was refused only after --out was made
     (["--workers", "0"], "argument --workers: expected an integer >= 1")],
)
def test_cli_bad_shared_input_is_exit_2_not_failed_rows(tmp_path, plate, capsys, change, words):
    # before: an open mesh failed every row (exit 1), --px-per-module 1 was accepted, and
    # --seed 4294967296 was a traceback from Mitsuba (path engine) or a failed row
    mesh_path, place_path = plate
    if change == "junk-mesh":
        mesh_path = tmp_path / "junk.stl"
        mesh_path.write_text("junk\n")
    elif change == "open-mesh":
        mesh = trimesh.load(mesh_path)
        mesh.update_faces(list(range(1, len(mesh.faces))))  # one triangle of the box left out
        mesh_path = tmp_path / "open.stl"
        mesh.export(mesh_path)
    payloads = tmp_path / "payloads.csv"
    payloads.write_text("payload\nA\n", encoding="utf-8")
    extra = change if isinstance(change, list) else []
    try:
        code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(place_path),
                     "--out", str(tmp_path / "out"), "--engine", "ao", "--no-progress", *extra])
    except SystemExit as exc:  # refused by the option's own type, as argparse does: exit 2
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists(), "nothing is written for input that cannot be processed"


@pytest.mark.parametrize("row_id", ["..", ".", ".hidden", "summary.csv", "-x"])
def test_cli_batch_refuses_ids_that_are_not_plain_folder_names(tmp_path, plate, capsys, row_id):
    # before: id '..' wrote its carve into the folder above --out, over what was there (exit 0),
    # and '.' wrote it into the --out root beside summary.csv
    mesh_path, place_path = plate
    work = tmp_path / "work"
    work.mkdir()
    (work / "carved.stl").write_text("an earlier carve\n")
    payloads = tmp_path / "payloads.csv"
    payloads.write_text(f"id,payload\n{row_id},SN-0001\n", encoding="utf-8")
    code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(place_path),
                 "--out", str(work / "out"), "--engine", "ao", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "not a plain folder name" in err and err.count("\n") == 1, err
    assert sorted(p.name for p in work.iterdir()) == ["carved.stl"], "nothing is written, outside --out or in it"
    assert (work / "carved.stl").read_text() == "an earlier carve\n"


def test_run_batch_refuses_a_path_as_row_id(tmp_path, plate):
    with pytest.raises(InputError, match="not a plain folder name"):
        run_batch([("../x", "SN-0001")], _settings(plate), tmp_path / "out", workers=1, progress=False)
    assert not (tmp_path / "out").exists()


def test_ids_differing_only_in_case_are_repeated(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("id,payload\nSN-a,x\nsn-A,y\n", encoding="utf-8")
    with pytest.raises(InputError, match="repeated"):
        read_payloads(path)


@pytest.mark.parametrize("content, words", [(b"id,payload\nA,caf\xe9\n", "not UTF-8 text"),
                                            (b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR", "not UTF-8 text"),
                                            (b"id,payload\nA," + b"x" * 200_000 + b"\n", "not a CSV file")])
def test_cli_batch_payload_file_that_is_not_utf8_csv(tmp_path, plate, capsys, content, words):
    # before: a Latin-1 payload file was a UnicodeDecodeError traceback
    mesh_path, place_path = plate
    payloads = tmp_path / "payloads.csv"
    payloads.write_bytes(content)
    code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(place_path),
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1, err


def test_payload_file_with_a_byte_order_mark(tmp_path):
    path = tmp_path / "p.csv"
    path.write_bytes("\ufeffid,payload\nSN-1,café\n".encode("utf-8"))
    assert read_payloads(path) == [("SN-1", "café")]


def test_cli_batch_says_how_many_rows_could_not_be_carved(tmp_path, plate, capsys):
    # before: "1 rows (1 carved, 0 already done)" for a row that could not be carved
    mesh_path, place_path = plate
    payloads = tmp_path / "payloads.csv"
    payloads.write_text(f"id,payload\nlong,{TOO_LONG}\n", encoding="utf-8")
    code = main(["batch", str(payloads), "--mesh", str(mesh_path), "--placement", str(place_path),
                 "--out", str(tmp_path / "out"), "--engine", "ao", "--workers", "1", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 1 and "1 rows (1 run now, 0 already done, 1 could not be carved" in out, out
