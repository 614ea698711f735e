"""``shadowqr render``: the PNG it writes, its JSON summary, and bad input (exit 2)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from carve.pockets import Pocket, pocketed_plate
from protocols.cli import main
from protocols.commands.render import default_camera
from sim.path import mitsuba_available

#: Open-surface 8-bit value of pla-white-measured: its curve gives 195.6 at E = 1.
PLA_WHITE_8BIT = 196


@pytest.fixture()
def plate_file(tmp_path):
    mesh = pocketed_plate(6.0, 6.0, 3.0, [Pocket(2.4, 2.4, 1.2, 1.2, 2.0)])
    path = tmp_path / "plate.stl"
    mesh.export(path)
    return path


def test_render_writes_an_srgb_png_and_a_summary(plate_file, tmp_path, capsys):
    out = tmp_path / "out" / "render.png"
    code = main(["render", str(plate_file), "--out", str(out), "--size", "40x30", "--rays", "16", "--json"])
    assert code == 0
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image.dtype == np.uint8 and image.shape == (30, 40)
    summary = json.loads(capsys.readouterr().out)
    assert summary["engine"] == "ao" and summary["material"] == "pla-white-measured"
    assert summary["size"] == [40, 30] and summary["camera"]["projection"] == "orthographic"
    assert summary["encoding"] == "sRGB 8-bit gray"
    # the default view fits the whole plate: its open top is white PLA, the pocket darker
    assert image.max() == PLA_WHITE_8BIT and image.min() < PLA_WHITE_8BIT
    assert 0 < summary["hit_fraction"] < 1
    assert not list(out.parent.glob(".*.tmp"))  # the atomic write left no temp file


def test_default_camera_fits_the_mesh():
    bounds = np.array([[0.0, 0.0, 0.0], [6.0, 4.0, 3.0]])
    cam = default_camera(bounds, size=(30, 30))
    corners = np.array([[x, y, 3.0] for x in (0, 6) for y in (0, 4)])
    uv = cam.project(corners)
    assert np.all((uv > -0.5) & (uv < 29.5))
    assert cam.forward == pytest.approx((0, 0, -1)) and cam.eye[2] > 3.0
    tilted = default_camera(bounds, size=(30, 20), tilt_deg=30.0, fov_deg=30.0)
    uv = tilted.project(np.array([[x, y, z] for x in (0, 6) for y in (0, 4) for z in (0, 3)]))
    assert np.all((uv[:, 0] > -0.5) & (uv[:, 0] < 29.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < 19.5))


@pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")
def test_render_path_engine_with_light_and_tilt(plate_file, tmp_path):
    out = tmp_path / "path.png"
    code = main([
        "render", str(plate_file), "--out", str(out), "--engine", "path", "--material", "lambertian-0.87",
        "--size", "24", "--spp", "4", "--tilt", "20", "--fov", "30", "--light-dir", "0,0.5,1",
        "--light-irradiance", "0.3", "--ambient", "0.7", "--noise", "0.01", "--blur", "0.5",
    ])
    assert code == 0
    assert cv2.imread(str(out), cv2.IMREAD_UNCHANGED).shape == (24, 24)


@pytest.mark.parametrize(
    "extra",
    [
        ["--light-irradiance", "0.5"],  # no --light-dir
        ["--light-dir", "0,0,0"],
        ["--ortho-width", "-1"],
        ["--rays", "0"],
        ["--noise", "-0.1"],
        ["--view-dir", "0,0,0"],
    ],
)
def test_bad_options_exit_2_with_one_line(plate_file, tmp_path, capsys, extra):
    try:
        code = main(["render", str(plate_file), "--out", str(tmp_path / "r.png"), "--size", "8", *extra])
    except SystemExit as exc:  # a zero direction is refused by the option's own type, as argparse does: exit 2
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("shadowqr render:") and err.count("\n") == 1
    assert not (tmp_path / "r.png").exists()


def test_missing_mesh_exits_2(tmp_path, capsys):
    code = main(["render", str(tmp_path / "missing.stl"), "--out", str(tmp_path / "r.png")])
    assert code == 2
    assert "not found" in capsys.readouterr().err


def test_never_overwrites_its_input(plate_file, tmp_path):
    before = plate_file.read_bytes()
    assert main(["render", str(plate_file), "--out", str(plate_file)]) == 2
    png_named = tmp_path / "mesh.png"
    png_named.write_bytes(before)
    assert main(["render", str(png_named), "--out", str(png_named)]) == 2
    assert plate_file.read_bytes() == before and png_named.read_bytes() == before


@pytest.mark.parametrize("bad", [["--size", "0x5"], ["--target", "1,2"], ["--bounces", "-1"], ["--engine", "x"]])
def test_malformed_arguments_exit_2(plate_file, tmp_path, bad):
    with pytest.raises(SystemExit) as exc:
        main(["render", str(plate_file), "--out", str(tmp_path / "r.png"), *bad])
    assert exc.value.code == 2
