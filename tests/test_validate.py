"""protocols.validate and ``shadowqr validate``: real decoders, synthetic codes with known grades, real photos."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import segno

from carve.qr import encode, to_image
from carve.rs import ec_codewords, rs_correct
from protocols.cli import main
from carve.decoders import available_decoders
from protocols.validate import (
    DEFAULT_RETRIES,
    Validation,
    annotate,
    cell_contrast,
    codeword_grade,
    estimate_version,
    find_finder_patterns,
    grade_cell_contrast,
    grade_uec,
    preprocess,
    unused_error_correction,
    validate,
)
from sim.color import from_uint8_srgb, srgb_encode, to_uint8_srgb
from sim.errors import InputError


PAYLOAD = "SHADOWQR 42"
#: Pixels per module of the synthetic codes: every decoder reads these clean.
MODULE_PX = 8
QUIET_ZONE = 4
#: Measures of synthetic images agree with hand values to this (8-bit quantisation, resampling).
MEASURE_TOLERANCE = 0.02
GRADE_ORDER = "ABCDF"


def _clean(payload: str = PAYLOAD, *, ecc: str = "M", version: int | None = None, mask: int | None = None):
    sym = encode(payload, ecc=ecc, version=version, mask=mask)
    return sym, to_image(sym.matrix, module_px=MODULE_PX, quiet_zone=QUIET_ZONE)


def _with_levels(image: np.ndarray, light: float, dark: float) -> np.ndarray:
    """The binary image with linear reflectances ``light`` and ``dark``, sRGB 8-bit."""
    return to_uint8_srgb(np.where(image > 127, light, dark))


def _worse_or_equal(a: str, b: str) -> bool:
    return GRADE_ORDER.index(b) >= GRADE_ORDER.index(a)


# ----------------------------------------------------------------------------- clean codes
def test_clean_segno_code_grades_a_and_every_decoder_reads_it():
    qr = segno.make(PAYLOAD, error="m", micro=False, boost_error=False)
    image = np.array(qr.matrix, dtype=bool)
    img = to_image(image, module_px=MODULE_PX, quiet_zone=QUIET_ZONE)
    v = validate(img, expected=PAYLOAD)
    assert v and v.read_by.method == "original"
    assert all(r.text == PAYLOAD for r in v.decodes.values())
    assert set(v.decodes) == set(available_decoders())
    assert (v.version, v.ecc, v.mask) == (qr.version, "M", qr.mask)
    assert v.grade == "A"
    assert (v.sc_grade, v.modulation_grade, v.reflectance_margin_grade, v.uec_grade, v.cell_contrast_grade) == ("A",) * 5
    assert v.uec == pytest.approx(1.0) and v.uec_method == "rs-decode"
    assert v.n_wrong_modules == 0


def test_optimized_padding_is_not_counted_as_errors():
    # carve.modules chooses the padding codewords: the symbol differs from a re-encoding of
    # its text, yet nothing in it is misread
    from carve.modules import NeighbourhoodModel, optimize

    symbol = encode(PAYLOAD, version=4, ecc="M")
    result = optimize(symbol, NeighbourhoodModel(), steps=("mask", "padding"))
    assert not np.array_equal(result.matrix, encode(PAYLOAD, version=4, ecc="M", mask=result.symbol.mask).matrix)
    v = validate(to_image(result.matrix, module_px=MODULE_PX, quiet_zone=QUIET_ZONE), expected=PAYLOAD)
    assert v and v.n_wrong_modules == 0
    assert v.uec == pytest.approx(1.0) and v.uec_method == "rs-decode"


def test_hand_computed_contrast_and_cell_contrast():
    sym, img = _clean()
    light, dark = 0.8, 0.2
    v = validate(_with_levels(img, light, dark), expected=PAYLOAD)
    ql, qd = (float(from_uint8_srgb(to_uint8_srgb(np.array(x)))) for x in (light, dark))
    assert v.sc == pytest.approx(ql - qd, abs=MEASURE_TOLERANCE)  # 0.6: grade B
    assert v.sc_grade == "B"
    assert v.cell_contrast == pytest.approx((ql - qd) / ql, abs=MEASURE_TOLERANCE)  # 0.75: A
    assert v.cell_contrast_grade == "A"
    assert v.grade == "B"  # the lowest part: SC
    encoded = validate(_with_levels(img, light, dark), expected=PAYLOAD, gray="encoded")
    assert encoded.sc == pytest.approx(float(srgb_encode(ql) - srgb_encode(qd)), abs=MEASURE_TOLERANCE)


def test_uec_counts_the_codewords_made_wrong():
    sym, _ = _clean(ecc="M", version=1)
    cmap = sym.codeword_map
    matrix = sym.matrix.copy()
    for codeword in (0, 3):  # flip the top bit of two data codewords
        r, c = np.argwhere((cmap[..., 0] == 0) & (cmap[..., 1] == codeword) & (cmap[..., 2] == 7))[0]
        matrix[r, c] = ~matrix[r, c]
    img = to_image(matrix, module_px=MODULE_PX, quiet_zone=QUIET_ZONE)
    v = validate(img, expected=PAYLOAD)
    assert v, "two codeword errors are within the block's budget of 4"
    assert v.block_errors == (2,)
    # V1-M: 10 EC codewords, 2 for misdecode protection: UEC = 1 - 2 * 2 / 8
    assert v.uec == pytest.approx(0.5) and v.uec_grade == "B"
    assert v.n_wrong_modules == 2
    assert v.grade == "B"


@pytest.mark.parametrize("kind", ["blur", "contrast", "noise"])
def test_degradations_lower_the_grade_monotonically(kind):
    _, img = _clean()
    linear = np.where(img > 127, 0.85, 0.05)
    rng = np.random.default_rng(0)
    levels = {"blur": (0.0, 2.0, 3.5, 5.0), "contrast": (0.8, 0.5, 0.3, 0.15), "noise": (0.0, 0.15, 0.4, 1.0)}[kind]
    results = []
    for level in levels:
        if kind == "blur":
            from scipy.ndimage import gaussian_filter

            g = gaussian_filter(linear, level) if level else linear
        elif kind == "contrast":
            g = np.where(img > 127, 0.05 + level, 0.05)
        else:
            g = linear + rng.normal(0.0, level, linear.shape)
        results.append(validate(to_uint8_srgb(np.clip(g, 0, 1)), expected=PAYLOAD))
    grades = [r.grade for r in results]
    assert all(_worse_or_equal(a, b) for a, b in zip(grades, grades[1:])), grades
    assert grades[0] != grades[-1], f"the strongest {kind} must cost a grade: {grades}"
    if kind != "noise":
        sc = [r.sc for r in results if r.sc is not None]
        assert all(b <= a + MEASURE_TOLERANCE for a, b in zip(sc, sc[1:])), sc


def test_perspective_view_is_rectified():
    import cv2

    sym, img = _clean(version=3, ecc="Q")
    h, w = img.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[60, 40], [w + 20, 70], [w - 10, h + 30], [40, h + 60]])
    warped = cv2.warpPerspective(img, cv2.getPerspectiveTransform(src, dst), (w + 100, h + 100),
                                 flags=cv2.INTER_LINEAR, borderValue=255)
    v = validate(warped, expected=PAYLOAD)
    assert v and v.version == 3 and v.ecc == "Q" and v.mask == sym.mask
    assert v.n_wrong_modules == 0 and v.uec == pytest.approx(1.0)


def test_mirror_image_code_is_read_through_its_transpose():
    sym, img = _clean(version=2)
    v = validate(np.ascontiguousarray(img.T), expected=PAYLOAD, decoders=["zxing-cpp"])
    assert v and v.mirrored and (v.version, v.mask) == (2, sym.mask)
    assert v.n_wrong_modules == 0 and v.grade == "A"
    assert not validate(img, expected=PAYLOAD, decoders=["zxing-cpp"]).mirrored


def test_a_located_symbol_is_measured_where_it_was_found():
    """The same camera's next photograph (the room check: every lighting of a view) is measured
    at the corners and version already found: the same module reads and margin as a search
    gives, and also where another lighting washed out a finder, so that no decoder reads it."""
    import cv2

    sym, img = _clean(version=3)
    h, w = img.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[50, 30], [w + 30, 60], [w, h + 40], [30, h + 50]])

    def photo(image):
        return cv2.warpPerspective(image, cv2.getPerspectiveTransform(src, dst), (w + 100, h + 100),
                                   flags=cv2.INTER_LINEAR, borderValue=255)

    warped = photo(img)
    found = validate(warped, expected=PAYLOAD)
    given = validate(warped, expected=PAYLOAD, located=found.grid)
    assert given.corners_from == "given" and given.version == 3
    np.testing.assert_array_equal(given.corners, found.corners)
    np.testing.assert_array_equal(given.matrix_read, found.matrix_read)
    assert given.min_reflectance_margin == pytest.approx(found.min_reflectance_margin)
    assert given.pattern_correlation == pytest.approx(found.pattern_correlation)
    washed = img.copy()
    q = QUIET_ZONE * MODULE_PX
    washed[q : q + 7 * MODULE_PX, q : q + 7 * MODULE_PX] = 255  # the top-left finder gone
    lost = validate(photo(washed), expected=PAYLOAD, retries=())
    assert not lost and lost.version is None
    seen = validate(photo(washed), expected=PAYLOAD, retries=(), located=found.grid)
    assert not seen and seen.n_wrong_modules > 0 and seen.min_reflectance_margin < 0


def test_a_bad_located_symbol_is_refused():
    import dataclasses

    _sym, img = _clean(version=2)
    grid = validate(img, expected=PAYLOAD).grid
    with pytest.raises(InputError, match="no QR version"):
        validate(img, located=dataclasses.replace(grid, size=26))
    with pytest.raises(InputError, match="ModuleGrid"):
        validate(img, located=grid.corners)


def test_version_is_found_from_the_patterns():
    sym, img = _clean(version=5)
    q = QUIET_ZONE * MODULE_PX
    side = sym.size * MODULE_PX
    corners = np.array([[q, q], [q + side, q], [q + side, q + side], [q, q + side]], dtype=float)
    rotated = np.roll(corners, 1, axis=0)  # any cyclic order of the corners
    version, ordered, corr = estimate_version(img.astype(float) / 255, rotated)
    assert version == 5 and corr > 0.95
    np.testing.assert_allclose(ordered, corners)


def test_own_finder_search_locates_a_rotated_code():
    import cv2

    sym, img = _clean(version=3)
    img = np.pad(img, 60, constant_values=255)
    h, w = img.shape
    rotation = cv2.getRotationMatrix2D((w / 2, h / 2), 30, 1.0)
    rotated = cv2.warpAffine(img, rotation, (w, h), borderValue=255)
    o, side = 60 + QUIET_ZONE * MODULE_PX, sym.size * MODULE_PX
    truth = np.c_[np.array([[o, o], [o + side, o], [o + side, o + side], [o, o + side]], float), np.ones(4)] @ rotation.T
    found = find_finder_patterns(rotated)
    assert found is not None
    np.testing.assert_allclose(found, truth, atol=MODULE_PX)  # within a module, in the symbol's corner order
    assert find_finder_patterns(np.full((50, 50), 255, np.uint8)) is None


# ----------------------------------------------------------------------------- retries
def test_inverted_code_is_read_by_the_inverted_retry():
    _, img = _clean()
    v = validate(255 - img, expected=PAYLOAD, decoders=["opencv"])
    assert not v.decodes["opencv"], "opencv does not read light-on-dark codes as given"
    assert v and v.read_by.method == "inverted" and v.read_by.decoder == "opencv"
    assert [a.method for a in v.attempts][0] == "original"


def test_no_retries_keeps_the_miss():
    _, img = _clean()
    v = validate(255 - img, expected=PAYLOAD, decoders=["opencv"], retries=())
    assert not v and v.grade == "F" and len(v.attempts) == 1


@pytest.mark.parametrize("method", DEFAULT_RETRIES)
def test_every_retry_gives_an_image(method):
    _, img = _clean()
    corners = np.array([[32, 32], [200, 32], [200, 200], [32, 200]], dtype=float)
    pre = preprocess(img, method, corners)
    assert pre.image.dtype == np.uint8 and pre.image.ndim == 2
    assert pre.to_original.shape == (3, 3)


# ----------------------------------------------------------------------------- grading parts
def test_rs_correct_fixes_up_to_its_capacity():
    rng = np.random.default_rng(1)
    for n_data, n_ec in ((19, 7), (16, 10), (13, 13), (15, 18)):
        data = rng.integers(0, 256, n_data)
        word = np.r_[data, ec_codewords(data, n_ec)].astype(np.uint8)
        for t in range(n_ec // 2 + 1):
            bad = word.copy()
            pos = rng.choice(word.size, t, replace=False)
            bad[pos] ^= rng.integers(1, 256, t).astype(np.uint8)
            fixed, errors = rs_correct(bad, n_ec)
            assert errors == t
            np.testing.assert_array_equal(fixed, word)


def test_rs_correct_respects_misdecode_protection():
    data = np.arange(1, 20)
    word = np.r_[data, ec_codewords(data, 7)].astype(np.uint8)
    word[[0, 4, 9]] ^= 0x33  # 3 errors: correctable with p = 0, not with p = 3 (1-L)
    assert rs_correct(word, 7, 0)[1] == 3
    assert rs_correct(word, 7, 3) == (None, -1)


def test_uec_and_cell_contrast_grades_at_their_boundaries():
    assert [grade_uec(x) for x in (0.62, 0.619, 0.50, 0.37, 0.25, 0.249)] == ["A", "B", "B", "C", "D", "F"]
    assert [grade_cell_contrast(x) for x in (0.30, 0.25, 0.20, 0.15, 0.149)] == ["A", "B", "C", "D", "F"]
    assert unused_error_correction([0, 1, 0, 0], 5, "Q") == pytest.approx(1 - 2 / 18)
    assert unused_error_correction([-1], 1, "M") == 0.0
    assert cell_contrast(np.array([[0.2, 0.8]]), np.array([[True, False]])) == pytest.approx(0.75)
    with pytest.raises(InputError):
        unused_error_correction([0], 5, "Q")


@pytest.mark.parametrize("n_low, expected", [(0, "A"), (3, "A"), (5, "C")])
def test_codeword_modulation_grade_by_hand(n_low, expected):
    # V1-M: 26 codewords, budget 8. Codewords graded D count as erasures at levels A-C:
    # 3 -> UEC 0.625 (A); 5 -> 0.375 (C), and level D has no erasures: min(C-level, A) = C.
    sym = encode(PAYLOAD, version=1, ecc="M")
    values = np.ones(sym.matrix.shape)
    for k in range(n_low):
        r, c = np.argwhere((sym.codeword_map[..., 0] == 0) & (sym.codeword_map[..., 1] == k))[0]
        values[r, c] = 0.25
    assert codeword_grade(values, 1, "M") == expected


# ----------------------------------------------------------------------------- results
def test_annotation_and_json_summary():
    _, img = _clean()
    v = validate(img, expected=PAYLOAD, lighting="diffuse dome")
    picture = annotate(v)
    n = v.matrix_read.shape[0]
    assert picture.dtype == np.uint8 and picture.shape[2] == 3 and picture.shape[0] > n * 4
    d = json.loads(json.dumps(v.to_dict()))
    assert d["grades"]["overall"] == "A" and d["lighting"] == "diffuse dome" and d["read"] is True


def test_unreadable_image_gives_a_false_result():
    blank = np.full((120, 120), 200, np.uint8)
    v = validate(blank, expected=PAYLOAD)
    assert isinstance(v, Validation) and not v
    assert v.grade == "F" and v.version is None and "no symbol found" in v.message
    assert annotate(v) is None


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"image": np.zeros((8, 8), float)}, "uint8"),
        ({"image": np.zeros((8, 8), np.uint8), "retries": ["sharpest"]}, "retry method"),
        ({"image": np.zeros((8, 8), np.uint8), "gray": "log"}, "gray space"),
        ({"image": np.zeros((8, 8), np.uint8), "decoders": "zbar"}, "list of names"),
    ],
)
def test_bad_input_raises_input_error(kwargs, words):
    image = kwargs.pop("image")
    with pytest.raises(InputError, match=words):
        validate(image, **kwargs)


# ----------------------------------------------------------------------------- real photos
def _photo_set(shared, name: str):
    folder = shared.photos(name)
    from PIL import Image

    out = []
    for path in sorted(folder.glob("*.png")):
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"))
        out.append((path, rgb, path.with_suffix(".txt").read_bytes().decode("utf-8")))
    return out


@pytest.mark.parametrize("photo", ["1.png", "13.png", "16.png"])
def test_real_photos_are_located_and_their_codewords_corrected(shared, photo):
    path, rgb, truth = next(p for p in _photo_set(shared, "zxing-qrcode-1") if p[0].name == photo)
    v = validate(rgb, expected=truth)
    assert v and v.version is not None and v.pattern_correlation > 0.9
    assert all(e >= 0 for e in v.block_errors), "every block of a photo that decodes must correct"
    assert 0.0 < v.uec <= 1.0 and v.sc > 0.2


#: Modules of a read photo the local grid may still mark wrong (blur at the card's edge);
#: one homography marked 262 on the curved business card.
MAX_WRONG_ON_PHOTOS = 5


@pytest.mark.parametrize("photo", ["1.png", "13.png", "16.png"])
def test_real_photos_are_sampled_where_their_modules_are(shared, photo):
    # 16.png: a business card bent in the hand, a V10 code; a single homography drifts off
    # by a module in the lower left, the local grid follows it
    path, rgb, truth = next(p for p in _photo_set(shared, "zxing-qrcode-1") if p[0].name == photo)
    v = validate(rgb, expected=truth)
    assert v and v.n_wrong_modules <= MAX_WRONG_ON_PHOTOS
    assert v.grid is not None and v.grades.grid_nonuniformity is not None
    if v.grade == "F":
        assert v.reasons and v.grades.limited_by


#: Photos of zxing-qrcode-3 downscaled to this factor: small modules, where retries matter.
DOWNSCALE = 0.3
N_DOWNSCALED_PHOTOS = 12


def test_validator_reads_more_downscaled_photos_than_the_best_decoder_alone(shared):
    import cv2

    photos = _photo_set(shared, "zxing-qrcode-3")[:N_DOWNSCALED_PHOTOS]
    alone: dict[str, int] = {}
    validator = 0
    for _, rgb, truth in photos:
        small = cv2.resize(rgb, None, fx=DOWNSCALE, fy=DOWNSCALE, interpolation=cv2.INTER_AREA)
        v = validate(small, expected=truth, measure=False)
        for name, r in v.decodes.items():
            alone[name] = alone.get(name, 0) + (r.text == truth)
        validator += bool(v)
    assert validator > max(alone.values()), (validator, alone)


# ----------------------------------------------------------------------------- command line
def _write_png(path: Path, image: np.ndarray) -> Path:
    import cv2

    cv2.imwrite(str(path), image)
    return path


def test_cli_exit_codes_json_and_annotation(tmp_path, capsys):
    _, img = _clean()
    good = _write_png(tmp_path / "good.png", img)
    assert main(["validate", str(good), "--expect", PAYLOAD, "--json", "--annotate", str(tmp_path / "ann")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out[0]["read"] and out[0]["grades"]["overall"] == "A"
    assert Path(out[0]["annotation"]).is_file()
    assert main(["validate", str(good), "--expect", "SOMETHING ELSE"]) == 1
    assert "NOT MATCHED" in capsys.readouterr().out


def test_cli_folder_of_images_and_empty_folder(tmp_path, capsys):
    _, img = _clean()
    folder = tmp_path / "shots"
    folder.mkdir()
    for name in ("a.png", "b.png"):
        _write_png(folder / name, img)
    assert main(["validate", str(folder), "--expect", PAYLOAD, "--no-retries", "--json"]) == 0
    assert [Path(r["source"]).name for r in json.loads(capsys.readouterr().out)] == ["a.png", "b.png"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["validate", str(empty)]) == 2
    assert "holds no images" in capsys.readouterr().err


def test_cli_checks_every_image_before_validating_any(tmp_path, capsys):
    _, img = _clean()
    good = _write_png(tmp_path / "a.png", img)
    bad = tmp_path / "b.png"
    bad.write_bytes(b"not an image")
    assert main(["validate", str(good), str(bad), "--expect", PAYLOAD]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "cannot read" in captured.err and captured.err.count("\n") == 1


def test_cli_reads_a_code_on_a_transparent_background(tmp_path, capsys):
    # dark modules opaque, light ones transparent (as web generators write them): white behind
    from PIL import Image

    _, img = _clean()
    rgba = np.zeros((*img.shape, 4), np.uint8)
    rgba[..., 3] = np.where(img < 128, 255, 0)
    path = tmp_path / "transparent.png"
    Image.fromarray(rgba, "RGBA").save(path)
    assert main(["validate", str(path), "--expect", PAYLOAD, "--no-retries"]) == 0
    assert "read by" in capsys.readouterr().out


@pytest.mark.parametrize("content, words", [(None, "does not exist"), (b"not an image", "cannot read")])
def test_cli_bad_images_one_line_exit_2(tmp_path, capsys, content, words):
    path = tmp_path / "photo.png"
    if content is not None:
        path.write_bytes(content)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1 and "Traceback" not in err
