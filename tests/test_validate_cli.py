"""``shadowqr validate`` as a lab uses it: expected texts per image, order, summary, JSON, annotations, odd files."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from carve.qr import encode, to_image
from protocols.cli import main
from protocols.validate import DEFAULT_RETRIES, RETRY_MAX_PIXELS, load_image, validate
from protocols.validate.retries import reduce_for_retries, upscale
from sim.color import from_uint8_srgb

PAYLOAD = "SHADOWQR 42"
LONG = "line one\r\nline two 'quoted' and \"double\"\r\n" + "x" * 80
MODULE_PX = 6


def _code(text: str = PAYLOAD) -> np.ndarray:
    return to_image(encode(text, ecc="M").matrix, module_px=MODULE_PX)


def _png(path: Path, image: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
    return path


def _header_only_png(path: Path, width: int, height: int) -> Path:
    """A PNG whose header claims width x height (its pixels are never decoded)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00")) + chunk(b"IEND", b""))
    return path


# ----------------------------------------------------------------------------- expected texts, order, summary
def test_expected_text_beside_each_image_and_the_summary(tmp_path, capsys):
    a = _png(tmp_path / "a.png", _code(PAYLOAD))
    b = _png(tmp_path / "b.png", _code(LONG))
    a.with_suffix(".txt").write_bytes(PAYLOAD.encode())
    b.with_suffix(".txt").write_bytes(LONG.encode())
    assert main(["validate", str(a), str(b), "--expect-beside", "--no-retries"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3
    assert out[1].count("...") == 1 and f"({len(LONG)} chars)" in out[1]
    literal = out[1].split(") ", 1)[1].split("...")[0]
    assert eval(literal) == LONG[:60]  # a closed literal, never cut inside its quotes
    assert out[2] == "2 image(s): 2 read, 2 of 2 matched their expected text; grades A 2 B 0 C 0 D 0 F 0"


def test_expected_texts_from_a_csv_manifest(tmp_path, capsys):
    _png(tmp_path / "shots" / "one.png", _code(PAYLOAD))
    _png(tmp_path / "shots" / "two.png", _code("OTHER"))
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("image,expected\nshots/one.png,SHADOWQR 42\nshots/two.png,NOT THIS\n", encoding="utf-8-sig")
    assert main(["validate", str(tmp_path / "shots"), "--expect-from", str(manifest), "--no-retries", "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert [r["matches"] for r in result] == [True, False]
    assert [r["expected"] for r in result] == ["SHADOWQR 42", "NOT THIS"]
    manifest.write_text("image,expected\nshots/one.png,SHADOWQR 42\n", encoding="utf-8")
    assert main(["validate", str(tmp_path / "shots"), "--expect-from", str(manifest)]) == 2
    err = capsys.readouterr().err
    assert "no row for" in err and err.count("\n") == 1


def test_missing_text_beside_an_image_is_one_line(tmp_path, capsys):
    _png(tmp_path / "a.png", _code())
    assert main(["validate", str(tmp_path / "a.png"), "--expect-beside"]) == 2
    err = capsys.readouterr().err
    assert "a.txt does not exist" in err and err.count("\n") == 1


def test_folder_images_in_natural_order(tmp_path, capsys):
    for name in ("10.png", "2.png", "1.png"):
        _png(tmp_path / name, _code())
    assert main(["validate", str(tmp_path), "--no-retries", "--json"]) == 0
    assert [Path(r["source"]).name for r in json.loads(capsys.readouterr().out)] == ["1.png", "2.png", "10.png"]


def test_json_carries_versions_identifier_and_decoder_errors(tmp_path, capsys):
    path = _png(tmp_path / "a.png", _code())
    assert main(["validate", str(path), "--expect", PAYLOAD, "--json", "--aperture", "5", "--wavelength", "W",
                 "--angle", "45"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["schema_version"] >= 1 and record["shadowqr_version"]
    assert list(record)[:2] == ["schema_version", "shadowqr_version"]
    assert record["software"]["zxing-cpp"]
    assert record["symbology_identifier"] == "]Q1"
    assert record["decoder_errors"] == {}
    assert record["notation"] == "4.0/05/W/45" and record["numeric_grade"] == 4.0
    assert record["measures"]["parameters"]["symbol_contrast"] == {"grade": "A", "numeric": 4}


# ----------------------------------------------------------------------------- annotations
def test_annotations_of_same_named_images_never_share_a_file(tmp_path, capsys):
    paths = [_png(tmp_path / "a" / "x.png", _code()), _png(tmp_path / "b" / "x.png", _code()),
             _png(tmp_path / "x-2.png", _code())]
    out_dir = tmp_path / "ann"
    assert main(["validate", *map(str, paths), "--no-retries", "--annotate", str(out_dir), "--json"]) == 0
    written = [r["annotation"] for r in json.loads(capsys.readouterr().out)]
    assert len(set(written)) == 3 and all(Path(w).is_file() for w in written)
    picture = np.asarray(Image.open(written[0]))
    assert picture.shape[0] > picture.shape[1]  # the legend under the symbol


# ----------------------------------------------------------------------------- odd files (issue 10)
def test_float32_tiff_is_read_as_linear_gray(tmp_path, capsys):
    linear = from_uint8_srgb(_code()).astype(np.float32)
    path = tmp_path / "linear.tif"
    Image.fromarray(linear, mode="F").save(path)
    assert np.array_equal(load_image(path), _code())
    assert main(["validate", str(path), "--expect", PAYLOAD, "--no-retries"]) == 0
    assert "read by" in capsys.readouterr().out


def test_sixteen_bit_image_is_full_scale_65535_whatever_its_values(tmp_path, capsys):
    code = _code()
    dim = np.where(code > 127, 250, 10).astype(np.uint16)  # a 16-bit image whose values stay <= 255
    path = tmp_path / "dim16.png"
    Image.fromarray(dim).save(path)
    loaded = load_image(path)
    assert loaded.max() <= 1  # 250 of 65535, not 250 of 255
    full = np.where(code > 127, 65535, 0).astype(np.uint16)
    Image.fromarray(full).save(tmp_path / "full16.png")
    assert np.array_equal(load_image(tmp_path / "full16.png"), np.where(code > 127, 255, 0))
    assert main(["validate", str(tmp_path / "full16.png"), "--expect", PAYLOAD, "--no-retries"]) == 0


@pytest.mark.parametrize("megapixels", [100, 196])
def test_huge_images_are_refused_before_decoding(tmp_path, capsys, megapixels):
    side = int(round((megapixels * 1e6) ** 0.5))
    path = _header_only_png(tmp_path / "huge.png", side, side)
    with _no_warnings():
        assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "megapixels, over the limit" in err or "over 64 megapixels" in err
    assert err.count("\n") == 1 and "Traceback" not in err and "DecompressionBomb" not in err


class _no_warnings:
    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self._log = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        assert not self._log, [str(w.message) for w in self._log]
        return False


def test_max_pixels_option_lowers_the_limit(tmp_path, capsys):
    path = _png(tmp_path / "a.png", _code())
    assert main(["validate", str(path), "--max-pixels", "100"]) == 2
    err = capsys.readouterr().err
    side = _code().shape[0]
    # before: "0 megapixels, over the limit of 0.0001 megapixels" (and 64.008 MP read "64, over ... 64")
    assert f"{side * side / 1e6:.6g} megapixels, over the limit of 0.0001 megapixels" in err


def test_retry_work_on_a_large_blank_image_is_bounded():
    blank = np.full((3000, 4000), 200, np.uint8)  # 12 megapixels, no code
    small = reduce_for_retries(blank)
    assert small.image.size <= RETRY_MAX_PIXELS
    assert upscale(small.image) is None
    back = small.to_original @ np.array([small.image.shape[1], small.image.shape[0], 1.0])
    assert back[:2] / back[2] == pytest.approx([4000, 3000], rel=1e-3)
    v = validate(blank, decoders=["zxing-cpp"], measure=False)
    assert not v and all(a.method != "upscale" for a in v.attempts)


@pytest.mark.parametrize("option", [["--wavelength", "red"], ["--aperture", "0"], ["--angle", "120"]])
def test_bad_measuring_conditions_are_one_line(tmp_path, capsys, option):
    path = _png(tmp_path / "a.png", _code())
    assert main(["validate", str(path), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_manifest_that_is_not_utf8_is_one_line(tmp_path, capsys):
    path = _png(tmp_path / "a.png", _code())
    manifest = tmp_path / "m.csv"
    manifest.write_bytes("image,expected\na.png,caf\xe9\n".encode("latin-1"))
    assert main(["validate", str(path), "--expect-from", str(manifest)]) == 2
    err = capsys.readouterr().err
    assert "not UTF-8" in err and err.count("\n") == 1


def test_blank_twelve_megapixel_photo_through_the_cli(tmp_path, capsys):
    # 94 s through every retry at full size before; now the retries see a 2-megapixel copy
    path = _png(tmp_path / "blank.png", np.full((3000, 4000), 200, np.uint8))
    assert main(["validate", str(path), "--decoders", "zxing-cpp", "--json"]) == 1
    (record,) = json.loads(capsys.readouterr().out)
    # the image as given, then every retry but upscale (not past RETRY_MAX_PIXELS) and the two
    # rectified ones (no symbol located to rectify)
    assert not record["read"] and record["attempts"] == 1 + len(DEFAULT_RETRIES) - 3
    assert record["message"].startswith("no symbol found")


@pytest.mark.parametrize("content, words", [
    # before: "needs a header with columns image,expected" for a manifest that has that header
    ("image,expected\n", "has a header but no rows"),
    # before: a row without its expected text was validated against any text (exit 0)
    ("image,expected\na.png\n", "row 1: a row needs an image and its expected text"),
    # before: the last of two rows for one image won, silently
    (f"image,expected\na.png,WRONG\na.png,{PAYLOAD}\n", "row 2: a.png is listed again (first in row 1)"),
    ("file,text\na.png,x\n", "needs a header with columns image,expected, got ['file', 'text']"),
])
def test_a_manifest_that_cannot_be_meant_is_one_line(tmp_path, capsys, content, words):
    path = _png(tmp_path / "a.png", _code())
    manifest = tmp_path / "m.csv"
    manifest.write_text(content, encoding="utf-8")
    assert main(["validate", str(path), "--expect-from", str(manifest), "--no-retries"]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1, err


def test_a_camera_raw_file_is_named_as_one(tmp_path, capsys):
    # before: "cannot read Blackmagic.dng as an image (cannot identify image file ...); pass a PNG, JPEG or TIFF"
    raw = tmp_path / "shot.dng"
    raw.write_bytes(b"II*\x00" + b"\x00" * 64)  # a TIFF header, as a DNG starts
    assert main(["validate", str(raw)]) == 2
    err = capsys.readouterr().err
    assert "is a camera RAW file (.dng)" in err and "develop it to a PNG, JPEG or TIFF" in err
    assert err.count("\n") == 1


def test_annotate_under_a_file_is_refused_before_any_image(tmp_path, capsys):
    path = _png(tmp_path / "a.png", _code())
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert main(["validate", str(path), "--annotate", str(blocker / "ann")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "it is a file, not a folder" in captured.err and captured.err.count("\n") == 1
