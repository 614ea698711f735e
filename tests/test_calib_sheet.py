"""calib.sheet and `shadowqr plate`: the technician's sheet, the nozzle, the bounds.

The sheet's calibrate command is run as printed on a path render of the plate it was
written for; its list of refusals is held against the PhotoError messages of calib.photo.
"""

from __future__ import annotations

import ast
import contextlib
import html
import io
import json
import math
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest

import calib.photo
from calib.plate import DEFAULT_SIZES, FLOOR_INNER_FRACTION, MIN_POCKET_NOZZLES, make_plate, plate_mesh, read_plate
from calib.profile import read_profile
from calib.sheet import (
    COMMAND_PLACEHOLDERS,
    REFUSALS,
    PrintSettings,
    max_view_angle_deg,
    min_distance_mm,
    protocol_html,
    refusal_for,
)
from html_page import read_page
from protocols.cli import main
from sim.errors import PhotoError

#: Angles and distances recomputed from the geometry (degrees, relative).
ANGLE_TOL = 1e-9
#: Render of the sheet's round trip: width (px; about 8 px per mm over the plate), samples,
#: and the exposure the sheet asks for: below clipping (at 1.0 the sampling noise of the
#: white margin clips 1.2% of it, and the photo is refused as the sheet says).
RENDER_WIDTH = 520
RENDER_SPP = 16
RENDER_EXPOSURE = 0.8


def _photo_error_texts() -> list[str]:
    """The fixed words of each PhotoError raised in calib/photo.py (formatted parts as NUL)."""
    tree = ast.parse(Path(calib.photo.__file__).read_text(encoding="utf-8"))
    texts = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "PhotoError" and node.args:
            arg = node.args[0]
            parts = arg.values if isinstance(arg, ast.JoinedStr) else [arg]
            texts.append("".join(p.value if isinstance(p, ast.Constant) else "\0" for p in parts))
    return texts


def test_every_refusal_of_a_photo_is_on_the_sheet_and_every_entry_is_a_refusal():
    texts = _photo_error_texts()
    assert len(texts) >= 15  # the analysis has that many ways to refuse
    for text in texts:
        assert any(r.key in text for r in REFUSALS), f"no sheet entry for the refusal {text!r}"
    for r in REFUSALS:
        assert any(r.key in text for text in texts), f"sheet entry {r.key!r} matches no refusal of calib.photo"
    page = protocol_html(make_plate())
    for r in REFUSALS:
        assert html.escape(r.key) in page and html.escape(r.remedy) in page


def _file(folder: Path, name: str, data: bytes) -> Path:
    (folder / name).write_bytes(data)
    return folder / name


@pytest.mark.parametrize("make,words", [
    (lambda tmp: calib.photo.load_photo(tmp / "missing.jpg"), "does not exist"),
    (lambda tmp: calib.photo.load_photo(_file(tmp, "a.gif", b"GIF89a")), "unknown photo type"),
    (lambda tmp: calib.photo.load_photo(_file(tmp, "a.png", b"not a png")), "cannot decode the image"),
    (lambda tmp: calib.photo.photo_from_array(np.zeros((8, 8, 2))), "must be (H, W) gray"),
    (lambda tmp: calib.photo.photo_from_array(np.full((8, 8), np.nan)), "nan or inf"),
    (lambda tmp: calib.photo.measure_plate(calib.photo.photo_from_array(np.zeros((64, 64))), make_plate()),
     "the photo is black"),
    (lambda tmp: calib.photo.measure_plate(calib.photo.photo_from_array(np.full((64, 64), 0.5)), make_plate()),
     "plate not found"),
])
def test_real_refusals_find_their_entry(tmp_path, make, words):
    with pytest.raises(PhotoError) as exc:
        make(tmp_path)
    message = str(exc.value)
    entry = refusal_for(message)
    assert words in message and entry is not None and entry.key in message


def test_view_angle_is_where_the_wall_reaches_the_measured_floor():
    plate = make_plate()
    theta = math.radians(max_view_angle_deg(plate))
    # the narrowest deep pocket's wall hides exactly its clearance round the measured region
    hidden = [p.depth_mm * math.tan(theta) - p.size_mm * (1 - FLOOR_INNER_FRACTION) / 2 for p in plate.pockets]
    assert max(hidden) == pytest.approx(0.0, abs=ANGLE_TOL)
    narrow, deep = min(plate.sizes_mm), max(plate.depths_mm)
    assert math.tan(theta) == pytest.approx(narrow * (1 - FLOOR_INNER_FRACTION) / 2 / deep, rel=ANGLE_TOL)
    # from the closest distance, square on over the centre, a corner is seen at that angle
    corner = math.atan(0.5 * math.hypot(plate.width_mm, plate.height_mm) / min_distance_mm(plate))
    assert corner == pytest.approx(theta, rel=ANGLE_TOL)
    # shallower pockets allow more
    assert max_view_angle_deg(make_plate(depths=(0.2, 1.0))) > max_view_angle_deg(plate)


def test_plate_cli_leaves_out_pockets_too_narrow_for_the_nozzle(tmp_path, capsys):
    out = tmp_path / "default"
    assert main(["plate", "--out", str(out), "--depths", "1,2"]) == 0
    said = capsys.readouterr().out
    narrow = tuple(s for s in DEFAULT_SIZES if s < MIN_POCKET_NOZZLES * 0.4)
    assert narrow == (0.6,) and "warning:" in said and "0.6 mm" in said and "--keep-narrow" in said
    assert read_plate(out / "plate.json").sizes_mm == DEFAULT_SIZES[1:]
    sheet = (out / "protocol.html").read_text()
    assert "Sizes 0.6 mm are left out" in sheet and "--keep-narrow" in sheet
    # asked to keep them: kept, and still warned
    assert main(["plate", "--out", str(tmp_path / "kept"), "--depths", "1,2", "--keep-narrow", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["sizes_mm"] == list(DEFAULT_SIZES) and summary["warnings"] and summary["left_out_mm"] == []
    # a finer nozzle prints them
    assert main(["plate", "--out", str(tmp_path / "fine"), "--depths", "1,2", "--nozzle", "0.3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["sizes_mm"] == list(DEFAULT_SIZES) and not summary["warnings"] and summary["nozzle_mm"] == 0.3
    # nothing left to print: exit 2, one line, nothing written
    assert main(["plate", "--out", str(tmp_path / "none"), "--sizes", "0.5,0.7", "--nozzle", "0.6"]) == 2
    err = capsys.readouterr().err
    assert "every pocket size is narrower" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "none").exists()


@pytest.mark.parametrize("option,words", [
    (["--sizes", "1000"], "sizes must be at most"),
    (["--depths", "1,50"], "depths must be at most"),
    (["--sizes", ",".join(f"{1 + 0.1 * i:g}" for i in range(40))], "a side"),
    (["--thickness", "500"], "thickness 500 mm is over"),
])
def test_plate_cli_bounds_the_layout(tmp_path, capsys, option, words):
    """`plate --sizes 1000` made a 1026 x 8040 mm plate: now exit 2 with one line, nothing written."""
    assert main(["plate", "--out", str(tmp_path / "p"), *option]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p").exists()


def test_the_sheet_works_offline_and_lists_what_calibrate_checks(tmp_path, capsys):
    out = tmp_path / "plate"
    assert main(["plate", "--out", str(out), "--sizes", "1.2,2,3", "--depths", "0.5,1,2", "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    picture = Path(files["picture"]).read_bytes()
    assert picture[:8] == b"\x89PNG\r\n\x1a\n"
    text = Path(files["protocol"]).read_text()
    page = read_page(text)
    assert len(page.images) == 1 and page.images[0].startswith("data:image/png;base64,")
    assert not [link for link in page.links if "//" in link]  # nothing fetched from elsewhere
    from calib.sheet import _checks

    plate = read_plate(files["json"])
    assert page.checkboxes == len(_checks(plate)) >= 8
    for words in ("Take 3 photos", f"within {max_view_angle_deg(plate):.1f}&deg;", "histogram", "RAW",
                  "No direct sun", "no supports", "clipped", plate.id, "0.4 mm", "0.2 mm"):
        assert words in text


@pytest.fixture(scope="module")
def sheet_run(tmp_path_factory):
    """`shadowqr plate`, a path render of that plate as each photo the sheet names, and the
    sheet's calibrate command run in the plate's folder as printed."""
    from sim.camera import Camera
    from sim.path import mitsuba_available
    from sim.render import render

    if not mitsuba_available():
        pytest.skip("Mitsuba 3 is not installed")
    folder = tmp_path_factory.mktemp("sheet")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["plate", "--out", str(folder)]) == 0
    plate = read_plate(folder / "plate.json")
    cx, cy, top = plate.width_mm / 2, plate.height_mm / 2, plate.thickness_mm
    width_mm = plate.width_mm * 1.1
    cam = Camera.look_at((cx, cy, top + 200.0), (cx, cy, top), width_mm=width_mm,
                         resolution=(RENDER_WIDTH, int(RENDER_WIDTH * plate.height_mm * 1.1 / width_mm)))
    shot = render(plate_mesh(plate), cam, engine="path", material="lambertian-0.87", spp=RENDER_SPP, seed=3,
                  ambient=RENDER_EXPOSURE)
    page = read_page((folder / "protocol.html").read_text())
    argv = shlex.split(page.text["calibrate-command"])
    for name in argv[2:argv.index("--plate")]:
        cv2.imwrite(str(folder / name), shot.to_uint8(), [cv2.IMWRITE_JPEG_QUALITY, 95])
    import os

    here = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(io.StringIO()) as said:
            code = main(argv[1:])
    finally:
        os.chdir(here)
    return folder, plate, argv, code, said.getvalue()


def test_the_sheets_command_calibrates_a_photo_of_its_plate(sheet_run):
    folder, plate, argv, code, said = sheet_run
    assert argv[:2] == ["shadowqr", "calibrate"]
    named = {w for w in argv if w.startswith("--")}
    assert {"--plate", "--out", "--printer", "--nozzle", "--layer-height", "--material", "--colour",
            "--lighting"} <= named
    assert code == 0, said
    profile = read_profile(folder / COMMAND_PLACEHOLDERS["--out"])
    settings = PrintSettings()
    assert profile.plate_id == plate.id and len(profile.photos) == len(argv[2:argv.index("--plate")])
    assert profile.printer.nozzle_mm == settings.nozzle_mm and profile.printer.layer_height_mm == settings.layer_height_mm
    assert (profile.printer.name, profile.material_name, profile.colour, profile.lighting) == tuple(
        COMMAND_PLACEHOLDERS[k] for k in ("--printer", "--material", "--colour", "--lighting"))
    assert (folder / COMMAND_PLACEHOLDERS["--out"]).with_suffix(".html").is_file()
