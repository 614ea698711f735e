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


def test_a_failed_write_names_the_path_given_not_a_temp_file(tmp_path):
    # before: render --out onto a folder named x.png said "cannot read or write .../.x.png.a3cnhsli.tmp"
    folder = tmp_path / "x.png"
    folder.mkdir()
    with pytest.raises(IsADirectoryError) as info:
        atomic_write_bytes(folder, b"png")
    assert info.value.filename == str(folder)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(OSError) as info:
        atomic_write_bytes(blocker / "out.bin", b"abc")
    assert ".tmp" not in str(info.value.filename)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "x.png"] and not any(folder.iterdir())


def test_an_unwritable_out_is_refused_before_any_work(tmp_path):
    # before: a carve into a read-only folder failed after all its work, naming a hidden staging folder
    from sim.files import OutputSet, check_writable_folder

    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(NotADirectoryError) as info:
        OutputSet(blocker / "out" / "deeper", ["report.json"], marker="report.json")
    assert info.value.filename == str(blocker)
    check_writable_folder(tmp_path / "new" / "folder")  # made later: its nearest existing folder is writable
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("this user may write into a read-only folder (root)")
        with pytest.raises(PermissionError) as info:
            OutputSet(locked / "out", ["report.json"], marker="report.json")
        assert info.value.filename == str(locked) and list(locked.iterdir()) == []
    finally:
        locked.chmod(0o755)


def test_read_user_text_of_a_binary_file_or_a_folder_says_what_it_is(tmp_path):
    # before: "cannot read placement file box.stl: 'utf-8' codec can't decode byte 0x80 in position 86: ..."
    from sim.files import read_user_text

    binary = tmp_path / "box.stl"
    binary.write_bytes(b"\x80\x81binary mesh")
    with pytest.raises(InputError, match=r"box.stl is not UTF-8 text \(byte 0: invalid start byte\); give the right"):
        read_user_text(binary, "placement file")
    with pytest.raises(InputError, match="is a folder; give the path to a file"):
        read_user_text(tmp_path, "conditions file")
