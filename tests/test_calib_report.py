"""calib.report: the calibration report `shadowqr calibrate` writes beside the profile.

A small plate rendered by the ao engine (lambertian-0.87 on AO: gray = 0.87 AO) is
calibrated with --bounces 0 through the CLI; the report must hold its figures (the photo
with the plate as found, the fit with its band), the model table with the BIC of every
candidate, the held-out error, the valid range and the verdict, all inside the page.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json

import cv2
import numpy as np
import pytest

from calib.fit import calibrate_response
from calib.plate import make_plate, plate_mesh, write_plate
from calib.profile import read_profile
from calib.report import criterion_rows
from html_page import read_page
from protocols.cli import main
from sim.camera import Camera
from sim.render import render

#: The photo: pixels per mm on the plate, rays per pixel, and its margin round the plate.
PX_PER_MM = 8
PHOTO_RAYS = 32
FRAME = 1.2
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The calibrate CLI on one ao render of a 12-pocket plate: (folder, exit code, summary)."""
    folder = tmp_path_factory.mktemp("report")
    plate = make_plate(sizes=(1.2, 2.0, 3.0), depths=(0.4, 1.0, 2.0, 4.0))
    write_plate(plate, folder)
    cx, cy, top = plate.width_mm / 2, plate.height_mm / 2, plate.thickness_mm
    size = (int(plate.width_mm * FRAME * PX_PER_MM), int(plate.height_mm * FRAME * PX_PER_MM))
    cam = Camera.look_at((cx + 0.03, cy + 0.03, top + 100.0), (cx + 0.03, cy + 0.03, top),
                         width_mm=plate.width_mm * FRAME, resolution=size)
    shot = render(plate_mesh(plate), cam, engine="ao", material="lambertian-0.87", bounces=0, n_rays=PHOTO_RAYS,
                  supersample=1, seed=1, background=0.05)
    cv2.imwrite(str(folder / "photo.png"), shot.to_uint8())
    with contextlib.redirect_stdout(io.StringIO()) as said:
        code = main(["calibrate", str(folder / "photo.png"), "--plate", str(folder / "plate.json"),
                     "--out", str(folder / "p.toml"), "--bounces", "0", "--rays", "32", "--printer", "mk4",
                     "--nozzle", "0.4", "--lighting", "overcast window", "--json"])
    return folder, code, json.loads(said.getvalue())


def test_the_report_holds_its_figures_and_the_model_table(run):
    folder, code, summary = run
    assert code == 0, summary["message"]
    report = folder / "p.html"
    assert summary["files"]["report"] == str(report)
    text = report.read_text()
    page = read_page(text)
    # figures inside the page: the photo with the plate as found, the fit; nothing fetched
    assert len(page.images) == 2 and not [link for link in page.links if "//" in link]
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG_MAGIC
    assert 'id="photo-plot"' in text and 'id="fit-plot"' in text
    # one row per model compared, the chosen one marked, its BIC as the summary's
    table = page.text["criterion-table"]
    for c in summary["candidates"]:
        assert c["method"] in table and f"{c['bic']:.1f}" in table
    assert f"{summary['method']} (chosen)" in table and table.count("(chosen)") == 1
    assert "BIC = n ln" in text
    # the verdict, the held-out error, the valid range, what was printed
    assert page.text["verdict"].startswith("OK")
    assert f"{summary['heldout_rms']:.4f}" in page.text["heldout"]
    profile = read_profile(folder / "p.toml")
    lo, hi = profile.validity.sizes_mm
    assert f"{lo:g} to {hi:g} mm" in page.text["validity"]
    assert "mk4" in page.text["about"] and "overcast window" in page.text["about"] and profile.created in text


def test_the_model_table_says_how_much_worse_each_candidate_is():
    rng = np.random.default_rng(3)
    E = np.linspace(0.1, 1.0, 30)
    gray = 0.8 * E**0.7 + rng.normal(0.0, 0.003, E.shape)
    cal = calibrate_response(E, gray, methods=("linear", "gamma", "spline"))
    rows = criterion_rows(cal)
    chosen = [r for r in rows if r.chosen]
    assert len(chosen) == 1 and chosen[0].method == cal.fit.method and chosen[0].delta == 0.0
    assert all(r.delta >= 0 for r in rows if r.ok)  # the chosen one is the lowest of those that fit well
    linear = next(r for r in rows if r.method == "linear")
    assert linear.delta > 10  # a straight line through a power law: very strong evidence against it


@pytest.mark.parametrize("option", ["--report", "--plot"])
def test_outputs_on_each_other_are_refused_before_any_work(run, tmp_path, capsys, option):
    folder, _, _ = run
    other = "--plot" if option == "--report" else "--report"
    code = main(["calibrate", str(folder / "photo.png"), "--plate", str(folder / "plate.json"),
                 "--out", str(tmp_path / "q.toml"), option, str(tmp_path / "x.out"), other, str(tmp_path / "x.out")])
    assert code == 2
    err = capsys.readouterr().err
    assert "path of another output" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
