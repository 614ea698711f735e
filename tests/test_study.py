"""protocols.study and ``shadowqr study``: tiny rendered studies, resume, Dask, photo manifests, bad input."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest

from protocols.cli import main
from protocols.study import (
    VALIDATOR_LINE,
    load_protocol,
    parse_protocol,
    render_trial_image,
    run_study,
    run_tasks,
    summarize,
    trial_specs,
    wilson_interval,
)
from sim.errors import InputError

SHARED = Path(__file__).resolve().parents[2] / "shared"
STUDIES = Path(__file__).resolve().parents[1] / "protocols" / "studies"
DECODERS = ["zxing-cpp", "zbar", "opencv"]
#: A V1 code at 6 px a module, ao engine with few rays: about 0.3 s a render here.
TINY_SOURCE = {"kind": "render", "engine": "ao", "n_rays": 8, "supersample": 1,
               "plate": {"payload": "HI", "version": 1, "depth_mm": 3.0}}
#: Wilson interval reference (Newcombe 1998, Table I: 81/263 -> 0.2553 to 0.3662).
WILSON_REFERENCE = (81, 263, 0.2553, 0.3662)
WILSON_TOLERANCE = 5e-4


def _protocol(factors, trials=1, validator=True, design="grid", decoders=DECODERS):
    return parse_protocol({"study": {"name": "tiny", "trials": trials, "seed": 3, "decoders": decoders,
                                     "validator": validator, "design": design},
                           "source": TINY_SOURCE, "factors": factors})


def _strip(rows):
    """Trial rows without their timings."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_small_plate_study_tilt_and_light(tmp_path):
    protocol = _protocol({"tilt_deg": [0, 25, 50], "light_irradiance": [0.0, 1.0], "light_elevation_deg": [30]},
                         trials=2)
    result = run_study(protocol, tmp_path / "study", workers=1, progress=False)
    assert result.n_trials == 12 and result.n_run == 12 and result.n_skipped == 0
    rows = _rows(result.trials_csv)
    assert len(rows) == 12 * (len(DECODERS) + 1)
    assert {r["decoder"] for r in rows} == {*DECODERS, VALIDATOR_LINE}
    # the validator reads whatever a decoder alone reads (it starts with the same decodes)
    by_trial = {}
    for r in rows:
        by_trial.setdefault(r["trial_id"], {})[r["decoder"]] = r["correct"] == "True"
    for outcome in by_trial.values():
        assert outcome[VALIDATOR_LINE] >= any(outcome[d] for d in DECODERS)
    assert result.rate(VALIDATOR_LINE) >= max(result.rate(d) for d in DECODERS)
    assert sorted(Path(p).name for p in result.plots) == ["light_irradiance.png", "tilt_deg.png"]
    report = Path(result.report_html).read_text()
    assert "plots/tilt_deg.png" in report and "validator" in report
    summary = _rows(result.summary_csv)
    assert {r["factor"] for r in summary} == {"all", "tilt_deg", "light_irradiance", "light_elevation_deg"}
    for r in summary:
        assert float(r["ci_low"]) <= float(r["rate"]) <= float(r["ci_high"])


def test_resume_runs_only_missing_trials(tmp_path):
    protocol = _protocol({"tilt_deg": [0, 40]}, validator=False, decoders=["zbar"])
    out = tmp_path / "study"
    first = run_study(protocol, out, workers=1, progress=False)
    again = run_study(protocol, out, workers=1, progress=False)
    assert (again.n_run, again.n_skipped) == (0, 2)
    rows = _rows(first.trials_csv)
    kept = [r for r in rows if not r["trial_id"].startswith("tilt_deg=40")]
    with open(first.trials_csv, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(kept)
    third = run_study(protocol, out, workers=1, progress=False)
    assert (third.n_run, third.n_skipped) == (1, 1)
    assert _strip(_rows(third.trials_csv)) == _strip(rows), "a rerun trial gives the same row (seeded)"


def test_resume_refuses_trials_of_another_protocol(tmp_path):
    # same levels and trial ids, but another seed or another decoder: nothing of it may be reused
    out = tmp_path / "study"
    run_study(_protocol({"tilt_deg": [0]}, validator=False, decoders=["zbar"]), out, workers=1, progress=False)
    before = (out / "trials.csv").read_bytes()
    reseeded = parse_protocol({"study": {"trials": 1, "seed": 4, "decoders": ["zbar"]}, "source": TINY_SOURCE,
                               "factors": {"tilt_deg": [0]}})
    with pytest.raises(InputError, match="seed [0-9]+, decoder 'zbar'.*another protocol"):
        run_study(reseeded, out, workers=1, progress=False)
    with pytest.raises(InputError, match="decoder 'zbar'.*another protocol"):
        run_study(_protocol({"tilt_deg": [0]}, validator=False, decoders=["opencv"]), out, workers=1, progress=False)
    assert (out / "trials.csv").read_bytes() == before, "a refused resume leaves trials.csv as it was"
    # a decoder added: the trial is run again, with every line
    grown = run_study(_protocol({"tilt_deg": [0]}, validator=False, decoders=["zbar", "opencv"]), out, workers=1,
                      progress=False)
    assert (grown.n_run, grown.n_skipped) == (1, 0)
    assert sorted(r["decoder"] for r in _rows(grown.trials_csv)) == ["opencv", "zbar"]


def test_levels_closer_than_g_format_are_separate_cells():
    specs = trial_specs(_protocol({"noise_sigma": [0.01000001, 0.01000002]}))
    assert len({s.trial_id for s in specs}) == 2 and len({s.seed for s in specs}) == 2


#: Tasks of the pool test, and how long each healthy one sleeps (s).
N_POOL_TASKS = 16
POOL_TASK_S = 0.25


def _mark_then_sleep_or_fail(task):
    """A picklable task: leave a marker file, then fail (negative seconds) or sleep."""
    marker, seconds = task
    Path(marker).touch()
    if seconds < 0:
        raise InputError("this task fails on purpose")
    time.sleep(seconds)
    return seconds


def test_a_failing_task_stops_the_local_pool(tmp_path):
    tasks = [(str(tmp_path / f"{i}.started"), -1.0 if i == 0 else POOL_TASK_S) for i in range(N_POOL_TASKS)]
    with pytest.raises(InputError, match="on purpose"):
        run_tasks(_mark_then_sleep_or_fail, tasks, workers=2, progress=False)
    started = len(list(tmp_path.glob("*.started")))
    assert started <= N_POOL_TASKS // 2, f"{started} of {N_POOL_TASKS} tasks ran after the first one failed"


def test_dask_local_cluster_gives_the_same_trials(tmp_path):
    from distributed import LocalCluster

    protocol = _protocol({"tilt_deg": [0, 30]}, validator=False, decoders=["zbar"])
    local = run_study(protocol, tmp_path / "local", workers=1, progress=False)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        remote = run_study(protocol, tmp_path / "dask", dask_address=cluster.scheduler_address, progress=False)
    assert _strip(_rows(remote.trials_csv)) == _strip(_rows(local.trials_csv))


def test_unreachable_dask_scheduler_is_a_clear_error(tmp_path, monkeypatch):
    import protocols.study as study

    monkeypatch.setattr(study, "DASK_CONNECT_TIMEOUT_S", 1)
    protocol = _protocol({"tilt_deg": [0]}, validator=False, decoders=["zbar"])
    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        run_study(protocol, tmp_path / "out", dask_address="tcp://127.0.0.1:9", progress=False)


def test_cli_unreachable_dask_scheduler_is_one_line_on_stderr(tmp_path, monkeypatch, capsys):
    import protocols.study as study

    monkeypatch.setattr(study, "DASK_CONNECT_TIMEOUT_S", 1)
    toml = tmp_path / "tiny.toml"
    toml.write_text('[study]\ndecoders = ["zbar"]\n[source]\nkind = "render"\n[source.plate]\npayload = "HI"\n'
                    '[factors]\ntilt_deg = [0]\n')
    assert main(["study", str(toml), "--out", str(tmp_path / "out"), "--dask", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler" in err and err.count("\n") == 1, err


def test_local_process_pool_gives_the_same_trials(tmp_path):
    protocol = _protocol({"tilt_deg": [0, 30]}, validator=False, decoders=["zbar"])
    serial = run_study(protocol, tmp_path / "serial", workers=1, progress=False)
    pooled = run_study(protocol, tmp_path / "pool", workers=2, progress=False)
    assert pooled.n_run == 2
    assert _strip(_rows(pooled.trials_csv)) == _strip(_rows(serial.trials_csv))


def test_one_at_a_time_design_and_seeds():
    protocol = _protocol({"tilt_deg": [0, 20, 40], "noise_sigma": [0.0, 0.02]}, trials=2, design="one-at-a-time")
    specs = trial_specs(protocol)
    cells = list(dict.fromkeys(s.cell for s in specs))
    assert cells == ["tilt_deg=0|noise_sigma=0", "tilt_deg=20|noise_sigma=0", "tilt_deg=40|noise_sigma=0",
                     "tilt_deg=0|noise_sigma=0.02"]
    assert len({s.seed for s in specs}) == len(specs)
    assert [s.seed for s in trial_specs(protocol)] == [s.seed for s in specs]


def test_wilson_interval_reference_and_summary():
    k, n, lo, hi = WILSON_REFERENCE
    got = wilson_interval(k, n)
    assert got[0] == pytest.approx(lo, abs=WILSON_TOLERANCE) and got[1] == pytest.approx(hi, abs=WILSON_TOLERANCE)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0) and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    rows = [{"decoder": "a", "correct": c, "tilt_deg": t} for c, t in ((True, "0"), (False, "0"), (True, "30"))]
    summary = summarize(rows, ["tilt_deg"])
    assert [(r["factor"], r["level"], r["n"], r["correct"]) for r in summary] == [
        ("all", "", 3, 2), ("tilt_deg", "0", 2, 1), ("tilt_deg", "30", 1, 1)]
    with pytest.raises(InputError):
        wilson_interval(3, 2)


def test_shipped_fig11_protocol_loads():
    protocol = load_protocol(STUDIES / "paper_fig11.toml")
    assert protocol.design == "one-at-a-time" and protocol.trials == 50
    assert set(protocol.factors) >= {"tilt_deg", "module_mm", "light_irradiance"}
    assert max(protocol.factors["tilt_deg"]) == 60
    assert len(trial_specs(protocol)) == 50 * 14


# ----------------------------------------------------------------------------- photos
def _photo_folder(tmp_path, n=2):
    import shutil

    src = SHARED / "photos" / "zxing-qrcode-3"
    if not src.is_dir():
        pytest.skip(f"shared photo set {src} is absent")
    folder = tmp_path / "photos"
    folder.mkdir()
    lines = ["file,expected,angle"]
    for i, name in enumerate(["01.png", "10.png"][:n]):
        shutil.copy(src / name, folder / name)
        text = (src / name).with_suffix(".txt").read_bytes().decode("utf-8")
        lines.append(f'{name},"{text}",{i * 30}')
    (folder / "manifest.csv").write_bytes(("\n".join(lines) + "\n").encode("utf-8"))
    return folder


def test_a_photo_listed_twice_is_two_trials(tmp_path):
    from PIL import Image

    Image.new("L", (8, 8), 255).save(tmp_path / "a.png")
    (tmp_path / "m.csv").write_text("file,expected,angle\na.png,HI,0\na.png,HI,0\n")
    protocol = parse_protocol({"study": {"decoders": ["zbar"]},
                               "source": {"kind": "photos", "folder": ".", "manifest": "m.csv"}}, base=tmp_path)
    assert len({s.trial_id for s in trial_specs(protocol)}) == 2, "resume matches on trial ids: they must be unique"


def test_photo_study_never_writes_over_its_manifest(tmp_path):
    folder = _photo_folder(tmp_path, n=1)
    (folder / "manifest.csv").rename(folder / "summary.csv")
    before = (folder / "summary.csv").read_bytes()
    protocol = parse_protocol({"study": {"decoders": ["zbar"]},
                               "source": {"kind": "photos", "folder": ".", "manifest": "summary.csv"}}, base=folder)
    with pytest.raises(InputError, match="is an input file"):
        run_study(protocol, folder, workers=1, progress=False)
    assert (folder / "summary.csv").read_bytes() == before


def test_photo_study_from_a_manifest(tmp_path):
    folder = _photo_folder(tmp_path)
    protocol = parse_protocol({"study": {"decoders": ["zxing-cpp", "zbar"]},
                               "source": {"kind": "photos", "folder": str(folder), "manifest": "manifest.csv"}},
                              base=folder)
    assert list(protocol.factors) == ["angle"]
    result = run_study(protocol, tmp_path / "out", workers=1, progress=False)
    assert result.n_trials == 2 and result.rate("zxing-cpp") == 1.0


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "change, words",
    [
        ({"factors": {"humidity": [0.5]}}, "unknown factor"),
        ({"factors": {"tilt_deg": [0, 75]}}, "tilt_deg levels"),
        ({"factors": {"tilt_deg": []}}, "non-empty list"),
        ({"study": {"decoders": ["zxing"]}}, "unknown decoder"),
        ({"study": {"design": "latin-square"}}, "unknown study design"),
        ({"source": {"kind": "video"}}, "unknown source kind"),
        ({"source": {"kind": "render", "engine": "ao"}}, "exactly one of mesh"),
        ({"source": {**TINY_SOURCE, "lens": "fisheye"}}, "unknown key"),
        ({"study": {"validator": "no"}}, "true or false"),
        ({"source": {**TINY_SOURCE, "plate": {"payload": "HI", "depth_mm": -1.0}}}, "depth_mm levels must be > 0"),
        ({"source": {**TINY_SOURCE, "plate": {"payload": "HI", "quiet_zone": -2}}}, "quiet_zone"),
    ],
)
def test_bad_protocols_say_what_is_wrong(change, words):
    data = {"study": {"decoders": DECODERS}, "source": TINY_SOURCE, "factors": {"tilt_deg": [0]}}
    data.update(change)
    with pytest.raises(InputError, match=words):
        parse_protocol(data)


def test_empty_manifest_and_missing_files(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "manifest.csv").write_text("file,expected\n")
    source = {"kind": "photos", "folder": str(folder), "manifest": "manifest.csv"}
    with pytest.raises(InputError, match="lists no photos .*no images"):
        parse_protocol({"source": source}, base=folder)
    (folder / "manifest.csv").write_text("file,expected\ngone.png,HI\n")
    with pytest.raises(InputError, match="1 missing file.*gone.png"):
        parse_protocol({"source": source}, base=folder)
    (folder / "broken.png").write_bytes(b"not an image")
    (folder / "manifest.csv").write_text("file,expected\nbroken.png,HI\n")
    with pytest.raises(InputError, match="cannot read .*broken.png"):
        parse_protocol({"source": source}, base=folder)


def test_cli_runs_a_study_and_reports_bad_protocols(tmp_path, capsys):
    toml = tmp_path / "tiny.toml"
    toml.write_text('[study]\nname = "cli"\ndecoders = ["zbar"]\n\n[source]\nkind = "render"\nn_rays = 8\n'
                    'supersample = 1\n[source.plate]\npayload = "HI"\n\n[factors]\ntilt_deg = [0]\n')
    assert main(["study", str(toml), "--out", str(tmp_path / "out"), "--workers", "1", "--no-progress", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 1 and (tmp_path / "out" / "report.html").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text('[source]\nkind = "render"\n[source.plate]\n[factors]\nhumidity = [1]\n')
    assert main(["study", str(bad), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert "unknown factor" in err and err.count("\n") == 1


def test_study_of_a_mesh_file(tmp_path):
    from carve.pockets import module_pocket_plate
    from carve.qr import encode

    sym = encode("HI", version=1)
    mesh = module_pocket_plate(np.where(sym.matrix, 3.0, 0.0), 1.2, quiet_zone=4)
    path = tmp_path / "plate.stl"
    mesh.export(path)
    protocol = parse_protocol({"study": {"decoders": ["zbar"]},
                               "source": {"kind": "render", "mesh": "plate.stl", "expected": "HI", "module_mm": 1.2,
                                          "size_modules": sym.size, "n_rays": 8, "supersample": 1},
                               "factors": {"tilt_deg": [0]}}, base=tmp_path)
    result = run_study(protocol, tmp_path / "out", workers=1, progress=False)
    assert result.n_run == 1 and result.rate("zbar") == 1.0
    with pytest.raises(InputError, match="does not exist"):
        parse_protocol({"source": {"kind": "render", "mesh": "nope.stl"}}, base=tmp_path)
    bad = {"kind": "render", "mesh": "plate.stl", "expected": "HI", "module_mm": 1.2, "size_modules": sym.size}
    for change, words in (({"module_mm": "abc"}, "not a finite number"), ({"size_modules": 21.5}, "integer >= 1"),
                          ({"center": [1.0, 2.0]}, "three finite numbers")):
        with pytest.raises(InputError, match=words):
            parse_protocol({"source": {**bad, **change}}, base=tmp_path)
    (tmp_path / "junk.stl").write_text("junk\n")
    junk = parse_protocol({"study": {"decoders": ["zbar"]}, "source": {**bad, "mesh": "junk.stl"}}, base=tmp_path)
    with pytest.raises(InputError, match="not a valid STL file"):
        run_study(junk, tmp_path / "junk-out", workers=1, progress=False)
    assert not (tmp_path / "junk-out" / "trials.csv").exists(), "a mesh that cannot load stops the study before any trial"


def test_plot_names_of_manifest_columns_stay_in_plots():
    from protocols.study import _plot_name

    assert _plot_name("tilt_deg") == "plots/tilt_deg.png"
    for column in ("light/dir", "../../escape", "a b"):
        name = _plot_name(column)
        assert Path(name).parent == Path("plots") and Path(name).suffix == ".png", name


def test_module_size_factor_keeps_the_camera():
    # a smaller module seen by the same camera gets fewer pixels (Fig. 11's 0.6 mm codes)
    protocol = _protocol({"module_mm": [1.2, 0.6], "px_per_module": [6]})
    sizes = {}
    for spec in trial_specs(protocol):
        image, expected = render_trial_image(spec)
        sizes[spec.levels["module_mm"]] = image.shape
    assert sizes[1.2][0] == pytest.approx(2 * sizes[0.6][0], abs=1)
