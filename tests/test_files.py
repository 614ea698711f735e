"""Outputs are written atomically, with ordinary permissions, never over an input."""

import os
import stat

import numpy as np
import pytest

from sim.files import atomic_write_bytes, atomic_write_json, check_not_input, png_bytes
from sim.errors import InputError


def test_atomic_write_leaves_no_temp_file_and_an_ordinary_mode(tmp_path):
    umask = os.umask(0o022)
    try:
        path = atomic_write_bytes(tmp_path / "sub" / "out.bin", b"abc")
    finally:
        os.umask(umask)
    assert path.read_bytes() == b"abc"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in path.parent.iterdir()] == ["out.bin"]


def test_json_and_input_guard(tmp_path):
    src = tmp_path / "in.json"
    atomic_write_json(src, {"a": 1})
    assert src.read_text().strip().startswith("{")
    with pytest.raises(InputError, match="input"):
        check_not_input(src, [src])


def test_png_bytes_round_trip_keeps_rgb_order():
    import cv2

    rgb = np.zeros((4, 5, 3), dtype=np.uint8)
    rgb[..., 0] = 200  # red
    back = cv2.imdecode(np.frombuffer(png_bytes(rgb), np.uint8), cv2.IMREAD_COLOR)
    assert back[0, 0].tolist() == [0, 0, 200]  # OpenCV reads BGR
    gray = np.arange(20, dtype=np.uint8).reshape(4, 5)
    assert np.array_equal(cv2.imdecode(np.frombuffer(png_bytes(gray), np.uint8), cv2.IMREAD_UNCHANGED), gray)
    with pytest.raises(InputError):
        png_bytes(np.zeros((4, 5)))


def test_json_is_strict(tmp_path):
    import json

    path = atomic_write_json(tmp_path / "r.json", {"sc": float("nan"), "rows": [1.0, float("inf")], "ok": True})
    assert json.loads(path.read_text()) == {"sc": None, "rows": [1.0, None], "ok": True}
    assert "NaN" not in path.read_text()
