"""Viewing conditions as data: records checked where made, TOML round trips, the CLI's answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carve.conditions import (
    ROOM,
    ConditionsError,
    Conditions,
    DecoderRequirement,
    conditions_from_dict,
    conditions_to_toml,
    load_conditions,
    parse_conditions,
)
from protocols.cli import main
from sim.conditions import CameraModel, Lamp, Lighting, View, exposed_irradiance, photograph
from sim.errors import InputError, ShadowQRError

CUSTOM = """
[conditions]
name = "light-box"
[decoders]
required = ["zxing-cpp"]
min_count = 2
[[lighting]]
name = "box"
ambient = 0.8
[[lighting.lamp]]
elevation_deg = 60
azimuth_deg = 90
irradiance = 0.5
[[lighting.lamp]]
elevation_deg = 35
azimuth_deg = 270
irradiance = 0.25
[[camera]]
name = "phone"
px_per_module = 7
blur_sigma_px = 0.8
noise_sigma = 0.006
jpeg_quality = 85
[[view]]
tilt_deg = 0
"""


@pytest.mark.parametrize("panel", [ROOM, parse_conditions(CUSTOM)], ids=["room", "custom"])
def test_toml_round_trip(panel, tmp_path):
    path = tmp_path / "panel.toml"
    path.write_text(conditions_to_toml(panel), encoding="utf-8")
    assert load_conditions(path) == panel


def test_room_panel_numbers():
    elevations = sorted({lamp.elevation_deg for L in ROOM.lightings for lamp in L.lamps})
    assert elevations[0] == 30 and elevations[-1] == 75
    assert len({lamp.azimuth_deg for L in ROOM.lightings for lamp in L.lamps}) >= 4
    assert any(not L.lamps for L in ROOM.lightings)  # the sky alone
    assert max(lamp.irradiance for L in ROOM.lightings for lamp in L.lamps) == pytest.approx(1 / 3)
    assert {c.px_per_module for c in ROOM.cameras} == {7.0, 9.0}
    assert {v.tilt_deg for v in ROOM.views} == {0.0, 10.0}
    assert len(ROOM.cases()) == len(ROOM.lightings) * len(ROOM.cameras) * len(ROOM.views)
    assert ROOM.decoders.met_by({"zxing-cpp", "zbar", "wechat"})
    assert not ROOM.decoders.met_by({"zbar", "opencv", "wechat"})  # zxing-cpp missing


@pytest.mark.parametrize(
    "make",
    [
        lambda: Lamp(0.0),
        lambda: Lamp(-10.0),
        lambda: Lamp(95.0),
        lambda: Lamp(45.0, irradiance=-0.1),
        lambda: Lamp(float("nan")),
        lambda: Lighting("dark", ambient=0.0),
        lambda: CameraModel("c", px_per_module=2),
        lambda: CameraModel("c", jpeg_quality=101),
        lambda: CameraModel("c", response="log"),
        lambda: View(tilt_deg=70),
        lambda: DecoderRequirement(min_count=6),
        lambda: DecoderRequirement(required=("nope",)),
        lambda: Conditions("x", lightings=(), cameras=(CameraModel("c"),)),
    ],
)
def test_bad_records_refused(make):
    with pytest.raises(InputError):
        make()


def test_exposure_keeps_open_white():
    L = Lighting("l", lamps=(Lamp(60.0, 0.0, 1 / 3), Lamp(30.0, 90.0, 0.2)))
    open_lamps = np.array([[math.sin(math.radians(60))], [math.sin(math.radians(30))]])
    assert exposed_irradiance([1.0], open_lamps, L)[0] == pytest.approx(1.0)
    # a floor the lamps miss reads darker than under the sky alone
    assert exposed_irradiance([0.5], np.zeros((2, 1)), L)[0] < 0.5


def test_photograph_resamples_and_stores():
    gray = np.full((90, 90), 0.5)
    out = photograph(gray, CameraModel("c", px_per_module=7, noise_sigma=0.01, jpeg_quality=80), scale=7 / 9, seed=1)
    assert out.dtype == np.uint8 and out.shape == (70, 70)
    assert abs(float(out.mean()) - 188) < 3  # sRGB of linear 0.5


BAD_FILES = {
    "unknown field": CUSTOM.replace("ambient = 0.8", "ambient = 0.8\nbrightness = 2"),
    "unknown table": CUSTOM + "\n[extras]\nx = 1\n",
    "lamp below horizon": CUSTOM.replace("elevation_deg = 35", "elevation_deg = -5"),
    "negative irradiance": CUSTOM.replace("irradiance = 0.25", "irradiance = -0.25"),
    "not toml": "[[lighting]\nname=",
    "unknown decoder": CUSTOM.replace('required = ["zxing-cpp"]', 'required = ["zxing"]'),
}


@pytest.mark.parametrize("text", BAD_FILES.values(), ids=BAD_FILES.keys())
def test_bad_files_exit_2(text, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConditionsError):
        load_conditions(path)
    assert main(["conditions", "show", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and str(path) in err


def test_show_room(capsys):
    assert main(["conditions", "show", "room"]) == 0
    out = capsys.readouterr().out
    assert "lamp-60-240" in out and "zxing-cpp" in out
    assert main(["conditions", "show", "room", "--toml"]) == 0
    assert parse_conditions(capsys.readouterr().out) == ROOM


def test_unknown_name_is_a_user_error():
    with pytest.raises(ShadowQRError):
        load_conditions("attic")
    with pytest.raises(ConditionsError):
        conditions_from_dict({"lighting": "sky"})
