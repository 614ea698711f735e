"""calib.plate: the reference plate's geometry, plate.json, `shadowqr plate`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.plate import (
    DEFAULT_DEPTHS,
    DEFAULT_SIZES,
    ID_BITS,
    ID_DEPTH_MM,
    MARK_OUTER_MM,
    MARK_SLOT_MM,
    make_plate,
    plate_from_dict,
    plate_mesh,
    plate_to_dict,
    read_plate,
)
from protocols.cli import main
from sim.errors import InputError

#: Volume agreement of the boolean (mm^3, relative).
VOLUME_RTOL = 1e-6


@pytest.fixture(scope="module")
def plate():
    return make_plate()


def test_defaults_span_what_carving_uses(plate):
    assert min(plate.sizes_mm) == pytest.approx(0.6) and max(plate.sizes_mm) == pytest.approx(3.0)
    assert min(plate.depths_mm) == pytest.approx(0.2) and max(plate.depths_mm) == pytest.approx(4.0)
    assert len(plate.pockets) == len(DEFAULT_SIZES) * len(DEFAULT_DEPTHS)
    # sizes grow along x, depths along y
    p = plate.pockets
    assert p[1].size_mm > p[0].size_mm and p[1].center_mm[0] > p[0].center_mm[0]
    assert p[len(DEFAULT_SIZES)].depth_mm > p[0].depth_mm and p[len(DEFAULT_SIZES)].center_mm[1] > p[0].center_mm[1]
    assert 0 <= plate.id_number < 2**ID_BITS and plate.id.startswith("SQP-")


def test_mesh_is_watertight_and_removes_the_pocket_volume(plate):
    mesh = plate_mesh(plate)
    assert mesh.is_watertight and mesh.is_winding_consistent
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [plate.width_mm, plate.height_mm, plate.thickness_mm]])
    pockets = sum(p.size_mm**2 * p.depth_mm for p in plate.pockets)
    rings = 4 * (MARK_OUTER_MM**2 - (MARK_OUTER_MM - 2 * MARK_SLOT_MM) ** 2) * plate.mark_depth_mm
    bar = plate.orientation.size_mm[0] * plate.orientation.size_mm[1] * plate.mark_depth_mm
    ids = sum(plate.id_bits) * plate.id_cells[0].size_mm[0] ** 2 * ID_DEPTH_MM
    solid = plate.width_mm * plate.height_mm * plate.thickness_mm
    assert mesh.volume == pytest.approx(solid - pockets - rings - bar - ids, rel=VOLUME_RTOL)


def test_features_do_not_touch(plate):
    rects = [r for r, _ in plate.feature_rects()]
    # the ring sides overlap at the ring corners by design; every other pair keeps a wall
    rings = set(range(len(plate.pockets), len(plate.pockets) + 16))
    for i, a in enumerate(rects):
        for j in range(i + 1, len(rects)):
            if i in rings and j in rings and (i - len(plate.pockets)) // 4 == (j - len(plate.pockets)) // 4:
                continue
            b = rects[j]
            gap_x = abs(a.center_mm[0] - b.center_mm[0]) - (a.size_mm[0] + b.size_mm[0]) / 2
            gap_y = abs(a.center_mm[1] - b.center_mm[1]) - (a.size_mm[1] + b.size_mm[1]) / 2
            assert max(gap_x, gap_y) >= 0.5, (i, j)


def test_plate_json_round_trip_and_edits_refused(plate, tmp_path):
    data = json.loads(json.dumps(plate_to_dict(plate)))
    assert plate_from_dict(data) == plate
    edited = dict(data, pockets=data["pockets"][:-1])
    with pytest.raises(InputError, match="do not match"):
        plate_from_dict(edited)
    with pytest.raises(InputError, match="not a shadowqr plate"):
        plate_from_dict({"format": "other"})
    with pytest.raises(InputError, match="version"):
        plate_from_dict(dict(data, version=99))
    with pytest.raises(InputError, match="does not exist"):
        read_plate(tmp_path / "missing.json")
    # the mesh passed where plate.json belongs: say what to pass, not a codec error
    stl = tmp_path / "plate.stl"
    stl.write_bytes(b"solid\x00\xbc\xff" * 20)
    with pytest.raises(InputError, match="pass the plate.json written by `shadowqr plate`"):
        read_plate(stl)


@pytest.mark.parametrize("kwargs", [dict(sizes=()), dict(sizes=(1.0, -1.0)), dict(depths=(1.0, 1.0)),
                                    dict(thickness=2.0), dict(sizes=(float("nan"),)),
                                    dict(thickness="thick"), dict(thickness=[6.0])])
def test_bad_layouts(kwargs):
    with pytest.raises(InputError):
        make_plate(**kwargs)


def test_other_layouts_get_other_ids():
    assert make_plate(sizes=(1.0, 2.0)).id != make_plate(sizes=(1.0, 2.5)).id


def test_plate_cli_writes_the_five_files(tmp_path, capsys):
    out = tmp_path / "plate"
    assert main(["plate", "--out", str(out), "--sizes", "1,2", "--depths", "0.5,1,2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == ["plate.3mf", "plate.json", "plate.png", "plate.stl", "protocol.html"]
    plate = read_plate(out / "plate.json")
    assert summary["id"] == plate.id and summary["pockets"] == 6
    html = (out / "protocol.html").read_text()
    for words in ("no supports", "RAW", "No direct sun", "clipped", plate.id):
        assert words in html
    with pytest.raises(SystemExit) as exc:
        main(["plate", "--out", str(out), "--sizes", "1,x"])
    assert exc.value.code == 2
    assert main(["plate", "--out", str(tmp_path / "t"), "--thickness", "1"]) == 2


def test_a_plate_json_with_a_wrong_thickness_is_an_input_error(plate, tmp_path):
    """An edited plate.json (thickness not a number) is exit 2 with one line, no traceback."""
    data = dict(plate_to_dict(plate), thickness_mm="5.5 mm")
    with pytest.raises(InputError, match="thickness must be a number"):
        plate_from_dict(data)
    path = tmp_path / "plate.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="thickness must be a number"):
        read_plate(path)
    assert main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(path), "--out", str(tmp_path / "p.toml")]) == 2


def test_unwritable_out_is_exit_2_with_one_line(tmp_path, capsys):
    """A --out under a file: one line on stderr naming the folder, no traceback, for plate and calibrate."""
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert main(["plate", "--out", str(blocker / "plate"), "--sizes", "1,2", "--depths", "0.5,1"]) == 2
    err = capsys.readouterr().err
    assert "cannot write the plate files" in err and len(err.strip().splitlines()) == 1
    assert main(["plate", "--out", str(tmp_path / "p"), "--sizes", "1,2", "--depths", "0.5,1"]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(tmp_path / "photo.tif"), "--plate", str(tmp_path / "p" / "plate.json"),
                 "--out", str(blocker / "profile.toml")]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and len(err.strip().splitlines()) == 1


def test_default_plot_path_on_a_photo_says_to_give_plot(tmp_path, capsys):
    """photo.png calibrated to photo.toml: the default plot photo.png would replace the photo."""
    photo = tmp_path / "photo.png"
    photo.write_bytes(b"not read")
    assert main(["calibrate", str(photo), "--plate", str(tmp_path / "plate.json"), "--out", str(tmp_path / "photo.toml")]) == 2
    err = capsys.readouterr().err
    assert "give --plot another path" in err and len(err.strip().splitlines()) == 1
    assert photo.read_bytes() == b"not read"


@pytest.mark.parametrize("argv, words", [
    # before: "sizes must not repeat a value" and "white_reference must lie in (0, 1]": no flag named
    (["plate", "--sizes", "1,1", "--depths", "0.5,1"], "shadowqr plate: --sizes must not repeat a value"),
    (["plate", "--sizes", "1,2", "--depths", "0.5,3", "--thickness", "2"], "shadowqr plate: --thickness 2.0 mm"),
    (["calibrate", "PHOTO", "--plate", "PLATE", "--white-reference", "-1"],
     "shadowqr calibrate: --white-reference must lie in (0, 1]"),
])
def test_plate_and_calibrate_errors_name_the_flag(tmp_path, capsys, argv, words):
    import cv2

    assert main(["plate", "--out", str(tmp_path / "p"), "--sizes", "1,2", "--depths", "0.5,1"]) == 0
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), np.full((64, 64), 200, np.uint8))
    argv = [{"PHOTO": str(photo), "PLATE": str(tmp_path / "p" / "plate.json")}.get(a, a) for a in argv]
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / ("out.toml" if argv[0] == "calibrate" else "out"))]) == 2
    err = capsys.readouterr().err
    assert err.startswith(words) and err.count("\n") == 1, err
