"""protocols.study and ``shadowqr study``: tiny rendered studies, resume, Dask, photo manifests, bad input."""

from __future__ import annotations

import csv
import html
import json
import time
from pathlib import Path

import numpy as np
import pytest

from sim.versions import tool_version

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
    with pytest.raises(InputError, match="trials of another protocol .*seed 3 -> 4"):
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
    import protocols.runner as runner

    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 1)
    protocol = _protocol({"tilt_deg": [0]}, validator=False, decoders=["zbar"])
    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        run_study(protocol, tmp_path / "out", dask_address="tcp://127.0.0.1:9", progress=False)


def test_cli_unreachable_dask_scheduler_is_one_line_on_stderr(tmp_path, monkeypatch, capsys):
    import protocols.runner as runner

    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 1)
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
def _photo_folder(shared, tmp_path, n=2):
    import shutil

    src = shared.photos("zxing-qrcode-3")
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


def test_photo_study_never_writes_over_its_manifest(shared, tmp_path):
    folder = _photo_folder(shared, tmp_path, n=1)
    (folder / "manifest.csv").rename(folder / "summary.csv")
    before = (folder / "summary.csv").read_bytes()
    protocol = parse_protocol({"study": {"decoders": ["zbar"]},
                               "source": {"kind": "photos", "folder": ".", "manifest": "summary.csv"}}, base=folder)
    with pytest.raises(InputError, match="is an input file"):
        run_study(protocol, folder, workers=1, progress=False)
    assert (folder / "summary.csv").read_bytes() == before


def test_photo_study_from_a_manifest(shared, tmp_path):
    folder = _photo_folder(shared, tmp_path)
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
        # before: "version must be in [1, 40] ...", not saying where in the protocol
        ({"source": {**TINY_SOURCE, "plate": {"payload": "HI", "version": 41}}}, r"source.plate: version must be in"),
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


def test_plot_names_of_manifest_columns_stay_in_plots_one_file_each():
    from protocols.study import _plot_names

    columns = ["tilt_deg", "light/dir", "../../escape", "a b", "a_b", "A_B", "a?b"]
    names = _plot_names(columns)
    assert names["tilt_deg"] == "plots/tilt_deg.png" and names["a_b"] == "plots/a_b.png"
    for name in names.values():
        assert Path(name).parent == Path("plots") and Path(name).suffix == ".png", name
    # before: 'a b' and 'a_b' shared plots/a_b.png, the second plot replacing the first
    assert len({n.lower() for n in names.values()}) == len(columns), names


def test_module_size_factor_keeps_the_camera():
    # a smaller module seen by the same camera gets fewer pixels (Fig. 11's 0.6 mm codes)
    protocol = _protocol({"module_mm": [1.2, 0.6], "px_per_module": [6]})
    sizes = {}
    for spec in trial_specs(protocol):
        image, expected = render_trial_image(spec)
        sizes[spec.levels["module_mm"]] = image.shape
    assert sizes[1.2][0] == pytest.approx(2 * sizes[0.6][0], abs=1)


# ----------------------------------------------------------------------------- issue 10: resume, inputs, bounds
TINY_TOML = ('[study]\nname = "cli"\ndecoders = ["zbar"]\n\n[source]\nkind = "render"\nengine = "ao"\nn_rays = 8\n'
             'supersample = 1\n[source.plate]\npayload = "HI"\ndepth_mm = 3.0\n\n[factors]\ntilt_deg = [0]\n')


def _cli(args, capsys):
    """Exit code and stderr of one ``shadowqr`` run (stdout dropped)."""
    code = main(args)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("old, new, words", [
    ('payload = "HI"', 'payload = "HO"', "source.plate.payload 'HI' -> 'HO'"),
    ("depth_mm = 3.0", "depth_mm = 0.5", "source.plate.depth_mm 3.0 -> 0.5"),
    ('engine = "ao"', 'engine = "path"', "source.engine 'ao' -> 'path'"),
])
def test_cli_resume_refuses_a_folder_of_another_protocol(tmp_path, capsys, old, new, words):
    # before: payload, depth or engine changed, the old trials were reused (0 run, exit 0)
    toml = tmp_path / "p.toml"
    toml.write_text(TINY_TOML)
    out = tmp_path / "out"
    assert main(["study", str(toml), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    before = (out / "trials.csv").read_bytes()
    toml.write_text(TINY_TOML.replace(old, new))
    code, err = _cli(["study", str(toml), "--out", str(out), "--workers", "1", "--no-progress"], capsys)
    assert code == 2 and "trials of another protocol" in err and words in err and err.count("\n") == 1, err
    assert (out / "trials.csv").read_bytes() == before


def test_cli_resume_with_more_trials_runs_only_the_new_ones(tmp_path, capsys):
    toml = tmp_path / "p.toml"
    toml.write_text(TINY_TOML)
    out = tmp_path / "out"
    args = ["study", str(toml), "--out", str(out), "--workers", "1", "--no-progress", "--json"]
    assert main(args) == 0
    capsys.readouterr()
    assert main([*args, "--trials", "3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["trials"], summary["run"], summary["skipped"]) == (3, 2, 1)


@pytest.mark.parametrize("content, words", [
    (bytes(range(256)) * 8, "is not a trials.csv a study wrote"),
    (b"trial_id,cell\nx,y,z\n", "do not match its header"),
])
def test_cli_a_trials_csv_this_tool_did_not_write(tmp_path, capsys, content, words):
    # before: a binary trials.csv in the folder was a UnicodeDecodeError traceback
    toml = tmp_path / "p.toml"
    toml.write_text(TINY_TOML)
    out = tmp_path / "out"
    out.mkdir()
    (out / "trials.csv").write_bytes(content)
    code, err = _cli(["study", str(toml), "--out", str(out), "--workers", "1", "--no-progress"], capsys)
    assert code == 2 and words in err and err.count("\n") == 1, err
    assert (out / "trials.csv").read_bytes() == content


def test_trials_csv_without_its_protocol_record_is_not_resumed(tmp_path):
    out = tmp_path / "out"
    protocol = _protocol({"tilt_deg": [0]}, validator=False, decoders=["zbar"])
    run_study(protocol, out, workers=1, progress=False)
    (out / "study.json").write_text(json.dumps({"name": "tiny", "protocol": "/old/tiny.toml"}))
    with pytest.raises(InputError, match="names its protocol only by path"):
        run_study(protocol, out, workers=1, progress=False)
    (out / "study.json").unlink()
    with pytest.raises(InputError, match="no study.json"):
        run_study(protocol, out, workers=1, progress=False)


def _manifest_study(shared, tmp_path, header, rows, encoding="utf-8"):
    """A photo study over the shared photos 01.png and 10.png: its protocol file."""
    folder = _photo_folder(shared, tmp_path)
    texts = {n: (shared.photos("zxing-qrcode-3") / n).with_suffix(".txt").read_text(encoding="utf-8")
             for n in ("01.png", "10.png")}
    lines = [header] + [row.format(**{f"t{n[:2]}": texts[n].replace('"', '""') for n in texts}) for row in rows]
    (folder / "m.csv").write_bytes(("\n".join(lines) + "\n").encode(encoding))
    toml = folder / "p.toml"
    toml.write_text('[study]\ndecoders = ["zbar"]\n[source]\nkind = "photos"\nfolder = "."\nmanifest = "m.csv"\n')
    return toml


def test_cli_photo_manifest_with_a_byte_order_mark_is_read(shared, tmp_path, capsys):
    # before: Excel's CSV UTF-8 (a BOM) was refused, "needs a 'file' column, got ['\ufefffile', ...]"
    toml = _manifest_study(shared, tmp_path, "file,expected,angle", ['01.png,"{t01}",0', '10.png,"{t10}",30'],
                           encoding="utf-8-sig")
    code, err = _cli(["study", str(toml), "--out", str(tmp_path / "out"), "--workers", "1", "--no-progress"], capsys)
    assert code == 0, err
    assert load_protocol(toml).factors == {"angle": ("0", "30")}


def test_cli_photo_manifest_that_is_not_utf8(shared, tmp_path, capsys):
    # before: a UnicodeDecodeError traceback
    toml = _manifest_study(shared, tmp_path, "file,expected,place", ['01.png,"{t01}",café', '10.png,"{t10}",x'],
                           encoding="latin-1")
    code, err = _cli(["study", str(toml), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "is not UTF-8 text" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("column", ["decoder", "read", "correct", "all", "Seed", "error"])
def test_manifest_columns_named_like_the_studys_own_are_refused(shared, tmp_path, column):
    # before: a 'correct' column wrote two 'correct' columns into trials.csv, and the
    # summary counted the manifest's values
    toml = _manifest_study(shared, tmp_path, f"file,expected,{column}", ['01.png,"{t01}",no', '10.png,"{t10}",yes'])
    with pytest.raises(InputError, match=f"condition column\\(s\\) '{column}'.*rename"):
        load_protocol(toml)


@pytest.mark.parametrize("header, words", [("file,expected,a,a", "more than once"), ("file,expected,", "without a name")])
def test_manifest_columns_must_be_named_once(shared, tmp_path, header, words):
    toml = _manifest_study(shared, tmp_path, header, ['01.png,"{t01}",1,2', '10.png,"{t10}",1,2'])
    with pytest.raises(InputError, match=words):
        load_protocol(toml)


def test_cli_out_in_the_photo_folder_never_replaces_a_photo(shared, tmp_path, capsys):
    # before: a photo at plots/angle.png was overwritten by the angle plot (exit 0)
    toml = _manifest_study(shared, tmp_path, "file,expected,angle", ['plots/angle.png,"{t01}",0', '10.png,"{t10}",30'])
    folder = toml.parent
    (folder / "plots").mkdir()
    (folder / "01.png").rename(folder / "plots" / "angle.png")
    before = (folder / "plots" / "angle.png").read_bytes()
    code, err = _cli(["study", str(toml), "--out", str(folder), "--workers", "1", "--no-progress"], capsys)
    assert code == 2 and "angle.png is an input file" in err and err.count("\n") == 1, err
    assert (folder / "plots" / "angle.png").read_bytes() == before
    assert not (folder / "trials.csv").exists()


@pytest.mark.parametrize("change, words", [
    ({"factors": {"px_per_module": [1e6]}}, "more than 4096"),
    ({"factors": {"px_per_module": [0.01]}}, "fewer than 1"),
    ({"factors": {"module_mm": [1e-9]}}, r"module_mm levels must lie in \[0.1, 100\] mm"),
    ({"factors": {"module_mm": [1000.0]}}, "module_mm levels must lie"),
    ({"factors": {"depth_mm": [1e-9]}}, "depth_mm levels must lie"),
    ({"study": {"trials": 10**9}}, "holds 1000000000 trials, more than 100000"),
    ({"factors": {f: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7] for f in ("ambient", "noise_sigma", "blur_sigma_px",
                                                                     "light_azimuth_deg", "light_irradiance", "tilt_deg")}},
     "holds 262144 trials"),
])
def test_sizes_out_of_bounds_are_refused_before_any_trial(change, words):
    # before: px_per_module = [1e6] was a MemoryError traceback, huge trials a runaway, and
    # module_mm = [1e-9] "normals[0] is a zero vector"
    data = {"study": {"decoders": ["zbar"]}, "source": TINY_SOURCE, "factors": {"tilt_deg": [0]}}
    data.update(change)
    with pytest.raises(InputError, match=words):
        parse_protocol(data)


def test_cli_huge_px_per_module_is_one_line(tmp_path, capsys):
    toml = tmp_path / "p.toml"
    toml.write_text(TINY_TOML.replace("tilt_deg = [0]", "px_per_module = [1e6]"))
    code, err = _cli(["study", str(toml), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "more than 4096" in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- Dask address that is no scheduler
#: Seconds the Dask check may wait in these tests, and the most a refusal may take.
DASK_TEST_TIMEOUT_S = 1.0
DASK_REFUSAL_LIMIT_S = 15.0


@pytest.fixture(params=["silent", "garbage"])
def not_a_scheduler(request):
    """A loopback TCP service that is not Dask: one that accepts and stays silent (as an HTTP
    server waiting for a request does), or one that answers garbage. Yields its address."""
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.2)
    stop, accepted = threading.Event(), []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            accepted.append(conn)
            if request.param == "garbage":
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n" + bytes(range(256)) * 4)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join(2)
    for conn in accepted:
        conn.close()
    server.close()


def test_cli_study_and_batch_refuse_a_service_that_is_not_dask(tmp_path, capsys, monkeypatch, not_a_scheduler):
    # before: a MemoryError traceback (garbage) or a hang past 100 s (silence)
    import protocols.runner as runner
    import trimesh

    from carve.placement import placement_for, write_placement

    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", DASK_TEST_TIMEOUT_S)
    toml = tmp_path / "p.toml"
    toml.write_text(TINY_TOML)
    plate = trimesh.creation.box((40.0, 40.0, 8.0))
    plate.apply_translation((0.0, 0.0, -4.0))
    plate.export(tmp_path / "plate.stl")
    write_placement(placement_for(plate, (0.0, 0.0, 0.0), direction=(0.0, 0.0, -1.0), module_size=1.2, samples=3),
                    tmp_path / "placement.json")
    (tmp_path / "payloads.csv").write_text("payload\nA\n", encoding="utf-8")
    for args in (["study", str(toml), "--out", str(tmp_path / "study")],
                 ["batch", str(tmp_path / "payloads.csv"), "--mesh", str(tmp_path / "plate.stl"), "--placement",
                  str(tmp_path / "placement.json"), "--out", str(tmp_path / "batch"), "--engine", "ao"]):
        t0 = time.perf_counter()
        code, err = _cli([*args, "--dask", not_a_scheduler, "--no-progress"], capsys)
        seconds = time.perf_counter() - t0
        assert code == 2 and "Dask scheduler" in err and err.count("\n") == 1, err
        assert "Traceback" not in err and seconds < DASK_REFUSAL_LIMIT_S, (seconds, err)
    assert not (tmp_path / "study").exists() and not (tmp_path / "batch").exists(), "refused: nothing is written"


# ----------------------------------------------------------------------------- issue 15: records, quick study
def test_cli_shipped_protocol_by_name_from_anywhere_records_how_it_was_made(tmp_path, capsys, monkeypatch):
    # before: `shadowqr study paper_fig11.toml` outside the repo: "does not exist"
    monkeypatch.chdir(tmp_path)
    code = main(["study", "quick.toml", "--out", "out", "--trials", "1", "--workers", "1", "--no-progress", "--json"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 6 and summary["run"] == 6
    record = json.loads((tmp_path / "out" / "study.json").read_text(encoding="utf-8"))
    assert record["schema_version"] >= 2 and record["complete"] is True
    assert record["shadowqr_version"] == tool_version()
    shipped = (STUDIES / "quick.toml").read_text(encoding="utf-8")
    assert record["protocol"]["text"] == shipped and record["protocol"]["trials"] == 1
    for name in ("shadowqr", "mitsuba", "embreex", "zxing-cpp", "pyzbar", "numpy"):
        assert record["software"][name], name
    assert set(record["decoders"]) == {"zxing-cpp", "zbar", "opencv", "opencv-aruco", "wechat"}
    assert record["decoders"]["zbar"].startswith("libzbar ") and record["decoders"]["opencv"].startswith("OpenCV ")
    assert record["machine"]["cpu_count"] >= 1 and record["started_utc"] <= record["finished_utc"]
    report = (tmp_path / "out" / "report.html").read_text(encoding="utf-8")
    assert "How this study was made" in report and "mitsuba" in report and html.escape('name = "quick"') in report
    assert "Run with 1 trial(s) a cell instead of the file's 3" in report
    assert summary["rates"][0]["decoder"] == "zxing-cpp"


def test_shipped_quick_protocol_is_small():
    protocol = load_protocol(STUDIES / "quick.toml")
    assert protocol.source["engine"] == "ao" and len(trial_specs(protocol)) <= 24
    with pytest.raises(InputError, match="does not exist.*quick.toml"):
        load_protocol("no-such-study.toml")


def test_trials_csv_keeps_a_decoders_error_message(tmp_path, monkeypatch):
    # a decoder that raises on an image is a miss with its message, not a silent miss
    from carve.decoders import DECODERS

    def broken(self, backend, image):
        raise RuntimeError("zbar_scan_image failed on purpose")

    monkeypatch.setattr(type(DECODERS["zbar"]), "_read", broken)
    protocol = _protocol({"tilt_deg": [0]}, validator=True, decoders=["zbar", "opencv"])
    result = run_study(protocol, tmp_path / "out", workers=1, progress=False)
    rows = {r["decoder"]: r for r in _rows(result.trials_csv)}
    assert rows["zbar"]["read"] == "False" and rows["zbar"]["error"] == "RuntimeError: zbar_scan_image failed on purpose"
    assert rows["opencv"]["error"] == ""


def test_plot_sets_the_decoders_side_by_side():
    from protocols.study import DODGE_SHARE, _dodge

    positions = [0.0, 30.0, 60.0]
    shifts = [_dodge(positions, i, 4) for i in range(4)]
    assert shifts == sorted(shifts) and len(set(shifts)) == 4
    assert shifts[-1] - shifts[0] == pytest.approx(DODGE_SHARE * 30.0) and sum(shifts) == pytest.approx(0.0)
    assert _dodge(positions, 0, 1) == 0.0


@pytest.mark.parametrize("rows, words", [(['01.png,"{t01}"', '10.png,"{t10}",1'], "fewer fields"),
                                         (['01.png,"{t01}",1,2', '10.png,"{t10}",1'], "more fields")])
def test_manifest_rows_must_match_the_header(shared, tmp_path, rows, words):
    toml = _manifest_study(shared, tmp_path, "file,expected,angle", rows)
    with pytest.raises(InputError, match=words):
        load_protocol(toml)


def test_bad_workers_write_nothing(tmp_path):
    # before: --workers 0 was refused after study.json and an empty trials.csv were written, so the
    # next run into that folder with another protocol was refused as "the trials of another protocol"
    protocol = _protocol({"tilt_deg": [0]})
    with pytest.raises(InputError, match="workers must be an integer >= 1"):
        run_study(protocol, tmp_path / "out", workers=0, progress=False)
    assert not (tmp_path / "out").exists()
