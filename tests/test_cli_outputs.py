"""Output sets and interruptions through the CLI: a reader never sees a new file beside an old
one, SIGTERM is handled like SIGINT, an interrupted path render is not a result, demo checks
its input before writing, every JSON we write carries the versions, progress is drawn."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import threading
from pathlib import Path

import pytest

from sim.files import STAGING_PREFIX, OutputSet, atomic_write_json, atomic_write_text
from carve.pockets import Pocket, pocketed_plate
from protocols.cli import main
from protocols.commands.carve import OUTPUTS
from sim.errors import InputError
from sim.interrupts import Interrupted
from sim.path import mitsuba_available
from sim.versions import SCHEMA_VERSION, tool_version

#: A quick carve: Version 1 on a flat plate at one uniform depth, 3 x 3 samples, 16 rays, 4 spp.
FAST = ["--data", "shadowqr", "--qr-version", "1", "--at", "20,20,8", "--uniform", "3", "--samples", "3",
        "--rays", "16", "--spp", "4"]
#: What a carve with FAST (--uniform: the paper target) writes: no contact sheet of room views.
PAPER_OUTPUTS = tuple(name for name in OUTPUTS if name != "views.png")
#: Seconds before the timer interrupts a path render that would take minutes.
INTERRUPT_AFTER_S = 0.5


@pytest.fixture(scope="module")
def plate_mesh(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "plate.stl"
    pocketed_plate(40.0, 40.0, 8.0).export(path)
    return path


@pytest.fixture(scope="module")
def old_set(plate_mesh, tmp_path_factory):
    """A complete carve set from an earlier run (another seed, so its files differ)."""
    out = tmp_path_factory.mktemp("old") / "out"
    assert main(["carve", str(plate_mesh), "--out", str(out), *FAST, "--seed", "7", "--json"]) in (0, 1)
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# --- the mechanism ----------------------------------------------------------------------


def test_output_set_replaces_the_old_set_marker_last(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "b.txt").write_text("old b, not in the new set")
    (tmp_path / "report.json").write_text("{}")
    (tmp_path / "keep.txt").write_text("not ours")
    with OutputSet(tmp_path, ["a.txt", "b.txt", "report.json"], marker="report.json") as files:
        atomic_write_text(files.path("a.txt"), "new a")
        atomic_write_json(files.path("report.json"), {"new": True})
        # staged, nothing moved in yet: the old set is whole
        assert (tmp_path / "a.txt").read_text() == "old a" and (tmp_path / "b.txt").exists()
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(STAGING_PREFIX)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "keep.txt", "report.json"]
    assert (tmp_path / "a.txt").read_text() == "new a" and json.loads((tmp_path / "report.json").read_text())


def test_output_set_keeps_the_old_set_when_the_run_fails(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "report.json").write_text("{}")
    before = _snapshot(tmp_path)
    with pytest.raises(RuntimeError, match="boom"):
        with OutputSet(tmp_path, ["a.txt", "report.json"], marker="report.json") as files:
            atomic_write_text(files.path("a.txt"), "new a")
            raise RuntimeError("boom")
    assert _snapshot(tmp_path) == before
    fresh = tmp_path / "fresh"
    with pytest.raises(RuntimeError):
        with OutputSet(fresh, ["a.txt", "report.json"], marker="report.json") as files:
            atomic_write_text(files.path("a.txt"), "x")
            raise RuntimeError("boom")
    assert not fresh.exists()  # the folder it made is gone again


def test_output_set_refuses_an_input_and_a_file_as_folder(tmp_path):
    mesh = tmp_path / "carved.stl"
    mesh.write_text("solid")
    with pytest.raises(InputError, match="input"):
        OutputSet(tmp_path, OUTPUTS, marker="report.json", inputs=[mesh])
    with pytest.raises(InputError, match="is a file"):
        OutputSet(mesh, OUTPUTS, marker="report.json")


def test_output_set_without_its_marker_is_not_committed(tmp_path):
    files = OutputSet(tmp_path / "o", ["a.txt", "report.json"], marker="report.json")
    atomic_write_text(files.path("a.txt"), "x")
    with pytest.raises(RuntimeError, match="report.json"):
        files.commit()
    assert not (tmp_path / "o").exists()


# --- interruptions through the CLI ------------------------------------------------------


@pytest.mark.parametrize("signum,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_carve_interrupted_between_writes_leaves_the_old_set_whole(
    plate_mesh, old_set, tmp_path, monkeypatch, capsys, signum, code
):
    # before: the new carved.stl stood beside the previous run's report.json; SIGTERM printed
    # nothing, exited -15 and left a 0-byte .carved.3mf.*.tmp
    import carve.export

    out = tmp_path / "out"
    shutil.copytree(old_set, out)
    before = _snapshot(out)
    write = carve.export.export_mesh

    def write_then_signal(mesh, path, **kwargs):
        written = write(mesh, path, **kwargs)
        if Path(path).name == "carved.stl":
            os.kill(os.getpid(), signum)  # a real signal, handled at the next bytecode
        return written

    monkeypatch.setattr(carve.export, "export_mesh", write_then_signal)
    assert main(["carve", str(plate_mesh), "--out", str(out), *FAST, "--json"]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"shadowqr carve: interrupted by {signal.Signals(signum).name}"]
    assert _snapshot(out) == before  # the same files, byte for byte, and no temp file or staging folder


def test_a_complete_carve_replaces_the_old_set(plate_mesh, old_set, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(old_set, out)
    before = _snapshot(out)
    assert main(["carve", str(plate_mesh), "--out", str(out), *FAST, "--json"]) in (0, 1)
    after = _snapshot(out)
    assert sorted(after) == sorted(PAPER_OUTPUTS) and after["report.json"] != before["report.json"]
    report = json.loads(capsys.readouterr().out)
    assert report == json.loads(after["report.json"])
    assert report["schema_version"] == SCHEMA_VERSION and report["shadowqr_version"] == tool_version()
    placement = json.loads(after["placement.json"])
    assert placement["schema_version"] == 1 and placement["shadowqr_version"] == tool_version()
    from carve.placement import read_placement

    read_placement(out / "placement.json")  # the reader takes the stamped file


@pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")
def test_an_interrupted_path_render_is_an_interruption_not_an_image():
    # Mitsuba catches SIGINT, winds down and returns: before, a 99.9 % black image came back
    # whenever SIGINT did not reach Python's default handler
    from sim.camera import Camera
    from sim.path import path_radiance

    mesh = pocketed_plate(10.0, 10.0, 3.0, [Pocket(4.0, 4.0, 2.0, 2.0, 2.0)])
    camera = Camera.view_along((5.0, 5.0, 3.0), (0.0, 0.0, -1.0), distance=20.0, width_mm=10.0, resolution=(64, 64))
    previous = signal.signal(signal.SIGINT, lambda s, f: None)  # a handler that does not raise
    timer = threading.Timer(INTERRUPT_AFTER_S, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        with pytest.raises(Interrupted, match="path render was interrupted"):
            path_radiance(mesh, camera, albedo=0.87, spp=1 << 16)  # minutes, uninterrupted
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)


@pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")
def test_render_interrupted_writes_nothing_and_exits_130(tmp_path, capsys):
    mesh = tmp_path / "m.stl"
    pocketed_plate(10.0, 10.0, 3.0, [Pocket(4.0, 4.0, 2.0, 2.0, 2.0)]).export(mesh)
    out = tmp_path / "r.png"
    timer = threading.Timer(INTERRUPT_AFTER_S, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        code = main(["render", str(mesh), "--out", str(out), "--engine", "path", "--size", "64", "--spp", "65536"])
    finally:
        timer.cancel()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "interrupted by SIGINT" in err[0]
    assert list(tmp_path.iterdir()) == [mesh]


# --- demo, plate ------------------------------------------------------------------------


def test_demo_refuses_a_bad_payload_before_writing_anything(tmp_path, capsys):
    # before: shape.stl was written, then the payload refused
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--data", "x" * 3000]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "payload" in err[0]
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["demo", "--out", str(out), "--px-per-module", "4"])
    assert not out.exists()


def test_demo_writes_its_shape_with_the_carve_as_one_stamped_set(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "report.json").write_text("{}")  # a previous run's marker, replaced
    code = main(["demo", "--out", str(out), "--data", "HI", "--uniform", "4", "--samples", "3", "--rays", "16",
                 "--spp", "4"])
    captured = capsys.readouterr()
    assert code in (0, 1) and "shadowqr carve" not in captured.err
    assert sorted(p.name for p in out.iterdir()) == sorted(("shape.stl", *PAPER_OUTPUTS))
    report = json.loads((out / "report.json").read_text())
    assert report["payload"] == "HI" and report["shadowqr_version"] == tool_version()
    assert {"shape", "load", "render", "total"} <= set(report["timings_s"])


def test_plate_files_are_a_stamped_set(tmp_path, capsys):
    out = tmp_path / "plate"
    assert main(["plate", "--out", str(out), "--sizes", "1,2", "--depths", "1,2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["schema_version"] == SCHEMA_VERSION and summary["shadowqr_version"] == tool_version()
    assert sorted(p.name for p in out.iterdir()) == ["plate.3mf", "plate.json", "plate.png", "plate.stl", "protocol.html"]
    plate = json.loads((out / "plate.json").read_text())
    assert plate["schema_version"] == SCHEMA_VERSION and plate["shadowqr_version"] == tool_version()
    from calib.plate import read_plate

    assert read_plate(out / "plate.json").id == summary["id"]


def test_a_plate_interrupted_between_writes_leaves_the_old_plate(tmp_path, monkeypatch, capsys):
    import calib.plate

    out = tmp_path / "plate"
    assert main(["plate", "--out", str(out), "--sizes", "1,2", "--depths", "1,2"]) == 0
    before = _snapshot(out)
    write = calib.plate.export_mesh

    def write_then_signal(mesh, path, **kwargs):
        written = write(mesh, path, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)
        return written

    monkeypatch.setattr(calib.plate, "export_mesh", write_then_signal)
    assert main(["plate", "--out", str(out), "--sizes", "1,3", "--depths", "1,2"]) == 143
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "shadowqr plate: interrupted by SIGTERM" and _snapshot(out) == before


# --- progress ---------------------------------------------------------------------------


def test_stage_bar_draws_stages_and_iterations_only_when_asked():
    from carve.depth import DepthIteration
    from protocols.progress import StageBar

    shown = io.StringIO()
    with StageBar(["load", "depth loop"], file=shown, force=True) as bar:
        bar.stage("load")
        bar.stage("depth loop")
        bar.iteration(DepthIteration(index=2, mean_depth_mm=1.5, n_failing=4, sc=0.25, meets=False, seconds=0.1))
    text = shown.getvalue()
    assert "[1/2] load" in text and "[2/2] depth loop" in text and "iteration 3: mean 1.50 mm, 4 failing" in text
    quiet = io.StringIO()
    with StageBar(["load"], file=quiet) as bar:  # not a terminal
        bar.stage("load")
    with StageBar(["load"], file=shown, force=True, enabled=False) as bar:  # --json
        bar.stage("load")
    assert quiet.getvalue() == ""


def test_carve_reports_its_stages_and_the_region_search_time(tmp_path, monkeypatch, capsys):
    import protocols.progress

    stages = []
    real = protocols.progress.StageBar.stage
    monkeypatch.setattr(protocols.progress.StageBar, "stage", lambda self, label: (stages.append(label),
                                                                                   real(self, label))[1])
    mesh = tmp_path / "plate.stl"
    pocketed_plate(40.0, 40.0, 8.0).export(mesh)
    argv = [a for a in FAST if a not in ("--at", "20,20,8")]
    assert main(["carve", str(mesh), "--out", str(tmp_path / "o"), *argv]) in (0, 1)
    captured = capsys.readouterr()
    assert "\r" not in captured.err  # stderr is not a terminal here: no progress line
    assert stages == ["load", "region search", "encode", "surface projection", "module optimization",
                      "depth loop (pockets cut and simulated)", "path render", "decode", "write"]
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["timings_s"]["region_search"] > 0 and "placement_chosen" in report


def test_validate_json_records_carry_the_versions(tmp_path, capsys):
    import segno

    png = tmp_path / "code.png"
    segno.make("shadowqr", micro=False).save(str(png), scale=8, border=4)
    assert main(["validate", str(png), "--expect", "shadowqr", "--json"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["schema_version"] == SCHEMA_VERSION and record["shadowqr_version"] == tool_version()
    assert record["read"]
