"""calib.photo: loading (RAW linear, sRGB decoded), finding and measuring the plate, bad photos.

The plate photos here are drawn: the plate frame at 16 px/mm, each feature a flat gray,
warped into a photo by a homography (rotation, perspective), so the floor grays are
known exactly. Path renders are in tests/test_calib_roundtrip.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.photo import (
    load_photo,
    locate_plate,
    measure_plate,
    photo_from_array,
)
from calib.plate import DEFAULT_DEPTHS, make_plate
from sim.errors import PhotoError

#: Shared photos (``shared.photos(...)``): a camera RAW and plantcv's ColorChecker set.
DNG = ("raw", "Blackmagic.dng")
COLORCHECKER = "colorchecker-plantcv"

#: Drawing resolution of the plate frame (px per mm) and the photo's own scale.
DRAW_PX_PER_MM = 16
PHOTO_PX_PER_MM = 8.0
WHITE = 0.87
#: Floor grays recovered from a drawn photo (linear gray).
FLOOR_TOL = 0.01
#: With a light gradient of GRADIENT across the plate, after correction.
GRADIENT = 0.3
GRADIENT_TOL = 0.015
#: Corner ring centres located in the photo (px): under perspective a ring's centroid lies
#: off its projected centre (0.3 px measured), square on it is exact.
CORNER_TOL_PX = 0.5
#: A speck on a floor (a hot pixel) and how much it may move the floor's spread.
SPECK = 1.0
SPREAD_TOL = 1e-3
NOISE_SIGMA = 0.005
#: The RAW path is linear: log-log slope of luminance against the raw mosaic (black subtracted).
RAW_SLOPE_RANGE = (0.9, 1.1)
RAW_MIN_CORRELATION = 0.99
#: No auto-brightening: mean luminance over the mean of the raw mosaic scaled to its range
#: (black to white level) stays near the colour matrix's gain (1.31 measured; LibRaw's
#: auto-brightening doubles it, 2.5), and next to nothing is pushed to full scale (0.02%
#: measured; auto-brightening clips 1%).
RAW_LEVEL_RANGE = (0.8, 1.8)
RAW_MAX_SATURATED = 0.001
#: ColorChecker neutrals: decoded luminance against the reference reflectance.
NEUTRAL_MIN_CORRELATION = 0.95
#: Reflectance (Y) of the ColorChecker Classic neutrals 8, 6.5, 5, 3.5 (BabelColor averages).
NEUTRAL_Y = (0.591, 0.362, 0.198, 0.090)
#: Their labels in plantcv's colorcard_mask.png (for source1_img.png and target_img.png).
NEUTRAL_LABELS = (40, 80, 120, 160)


@pytest.fixture(scope="module")
def plate():
    return make_plate()


def _truth(plate):
    depth = plate.depth_of
    size = plate.size_of
    return WHITE * (0.25 + 0.75 * np.exp(-depth / size))  # any distinct grays will do


def draw_plate(plate, floors, *, gradient=0.0):
    """The plate frame as an image (row 0 at the top edge), linear gray."""
    s = DRAW_PX_PER_MM
    h, w = int(plate.height_mm * s), int(plate.width_mm * s)
    img = np.full((h, w), WHITE)
    rects = plate.feature_rects()
    values = list(floors) + [0.25] * (len(rects) - len(floors))
    for (rect, _), value in zip(rects, values):
        x0, y0 = rect.low
        c0, c1 = int(round(x0 * s)), int(round((x0 + rect.size_mm[0]) * s))
        r0, r1 = int(round((plate.height_mm - y0 - rect.size_mm[1]) * s)), int(round((plate.height_mm - y0) * s))
        img[r0:r1, c0:c1] = value
    if gradient:
        img *= 1.0 + gradient * (np.linspace(-0.5, 0.5, w)[None, :])
    return img


def photograph(drawn, plate, *, angle_deg=0.0, perspective=0.0, px_per_mm=PHOTO_PX_PER_MM, background=0.03,
               mirror=False, size=None):
    """Warp the drawn plate into a photo: rotated about its centre, with some keystone.

    Coordinates are OpenCV's (pixel centres at integers): the drawing's outer edges lie
    at -0.5 and w - 0.5, and ``m`` maps drawing coordinates to photo coordinates.
    """
    s = DRAW_PX_PER_MM
    h, w = drawn.shape
    span = px_per_mm * 1.5 * max(plate.width_mm, plate.height_mm)
    W = H = int(span) if size is None else size
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]]) - 0.5
    k = px_per_mm / s
    half = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) * k / 2
    half[:2, 0] *= 1.0 - perspective  # the top edge narrower: a camera tilted back
    if mirror:
        half[:, 0] *= -1
    a = np.radians(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    dst = np.float32(half @ rot.T + [W / 2 - 0.5, H / 2 - 0.5])
    m = cv2.getPerspectiveTransform(src, dst)
    out = cv2.warpPerspective(drawn.astype(np.float32), m, (W, H), flags=cv2.INTER_AREA,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    return out.astype(np.float64), m


@pytest.mark.parametrize("angle,perspective", [(0.0, 0.0), (90.0, 0.0), (180.0, 0.05), (-97.0, 0.1), (33.0, 0.0)])
def test_floors_recovered_under_rotation_and_perspective(plate, angle, perspective):
    truth = _truth(plate)
    photo_img, m = photograph(draw_plate(plate, truth), plate, angle_deg=angle, perspective=perspective)
    photo = photo_from_array(photo_img, transfer="linear")
    meas = measure_plate(photo, plate)
    assert meas.id_read == plate.id_number
    ok = np.isfinite(meas.floor_gray)
    assert ok.sum() >= len(truth) - len(plate.depths_mm)  # at most the 0.6 mm column left out
    np.testing.assert_allclose(meas.floor_gray[ok], truth[ok], atol=FLOOR_TOL)
    assert meas.white == pytest.approx(WHITE, abs=FLOOR_TOL)
    # every ring, the bottom-left one first, is where the drawing put it (OpenCV
    # coordinates: a feature's centre at mm * DRAW_PX_PER_MM - 0.5 in the drawing)
    for i, (x, y) in enumerate(plate.mark_centers_mm):
        drawn_px = np.array([x * DRAW_PX_PER_MM - 0.5, (plate.height_mm - y) * DRAW_PX_PER_MM - 0.5, 1.0])
        expect = (m @ drawn_px)[:2] / (m @ drawn_px)[2]
        np.testing.assert_allclose(meas.location.corners_px[i], expect, atol=CORNER_TOL_PX)


def test_large_photo_is_searched_reduced_and_measured_in_full(plate):
    truth = _truth(plate)
    img, _ = photograph(draw_plate(plate, truth), plate, angle_deg=10.0, px_per_mm=20.0)
    assert max(img.shape) > 1600  # DETECT_MAX_SIDE: the marks are found on a reduced copy
    meas = measure_plate(photo_from_array(img, transfer="linear"), plate)
    assert meas.location.px_per_mm == pytest.approx(20.0, rel=0.01)
    assert np.isfinite(meas.floor_gray).all()  # at 12 px per mm even the 0.6 mm floors count
    np.testing.assert_allclose(meas.floor_gray, truth, atol=FLOOR_TOL)


def test_light_gradient_is_corrected(plate):
    truth = _truth(plate)
    img, _ = photograph(draw_plate(plate, truth, gradient=GRADIENT), plate)
    meas = measure_plate(photo_from_array(img, transfer="linear"), plate)
    assert meas.gradient == pytest.approx(GRADIENT, rel=0.2)
    ok = np.isfinite(meas.floor_gray)
    np.testing.assert_allclose(meas.floor_gray[ok], truth[ok], atol=GRADIENT_TOL)


def test_white_reference_rescales(plate):
    img, _ = photograph(draw_plate(plate, _truth(plate)), plate)
    meas = measure_plate(photo_from_array(img * 0.5, transfer="linear"), plate, white_reference=WHITE)
    assert meas.white == pytest.approx(WHITE)
    assert np.median(meas.rectified[meas.rectified > 0.7 * WHITE]) == pytest.approx(WHITE, abs=FLOOR_TOL)
    ok = np.isfinite(meas.floor_gray)
    np.testing.assert_allclose(meas.floor_gray[ok], _truth(plate)[ok], atol=FLOOR_TOL)


def test_srgb_file_is_decoded(plate, tmp_path):
    from sim.color import to_uint8_srgb

    img, _ = photograph(draw_plate(plate, _truth(plate)), plate)
    path = tmp_path / "plate.png"
    cv2.imwrite(str(path), to_uint8_srgb(img))
    photo = load_photo(path)
    assert photo.source == "srgb-decoded" and photo.sha256 and len(photo.sha256) == 64
    meas = measure_plate(photo, plate)
    ok = np.isfinite(meas.floor_gray)
    np.testing.assert_allclose(meas.floor_gray[ok], _truth(plate)[ok], atol=FLOOR_TOL)
    tiff = tmp_path / "plate.tif"
    cv2.imwrite(str(tiff), np.round(img * 65535).astype(np.uint16))
    assert load_photo(tiff, transfer="linear").source == "linear"
    np.testing.assert_allclose(load_photo(tiff, transfer="linear").luminance, img, atol=1e-4)


def test_no_plate(plate):
    rng = np.random.default_rng(0)
    with pytest.raises(PhotoError, match="plate not found"):
        measure_plate(photo_from_array(rng.uniform(0, 1, (300, 300)), transfer="linear"), plate)
    with pytest.raises(PhotoError, match="plate not found"):
        measure_plate(photo_from_array(np.full((300, 300), 0.5), transfer="linear"), plate)


@pytest.mark.parametrize("name", ["boofcv-data-example-qrcode/image01.jpg", "colorchecker-plantcv/source1_img.png"])
def test_real_photo_without_the_plate(shared, plate, name):
    path = shared.photos(name)
    with pytest.raises(PhotoError, match="plate not found"):
        measure_plate(load_photo(path), plate)


def test_clipped_photo(plate):
    from sim.color import to_uint8_srgb

    img, _ = photograph(draw_plate(plate, _truth(plate)), plate)
    with pytest.raises(PhotoError, match="clipped"):
        measure_plate(photo_from_array(to_uint8_srgb(np.clip(img * 1.6, 0, 1))), plate)


def test_too_small(plate):
    img, _ = photograph(draw_plate(plate, _truth(plate)), plate, px_per_mm=3.0)
    with pytest.raises(PhotoError, match="too small"):
        measure_plate(photo_from_array(img, transfer="linear"), plate)


def test_another_plates_file(plate):
    other = make_plate(depths=DEFAULT_DEPTHS[:-1] + (4.2,))
    assert (other.width_mm, other.height_mm) == (plate.width_mm, plate.height_mm) and other.id != plate.id
    img, _ = photograph(draw_plate(plate, _truth(plate)), plate)
    with pytest.raises(PhotoError, match="pass the plate.json of the photographed plate"):
        measure_plate(photo_from_array(img, transfer="linear"), other)


def test_mirrored_photo_has_no_orientation(plate):
    img, _ = photograph(draw_plate(plate, _truth(plate)), plate, mirror=True)
    with pytest.raises(PhotoError, match="orientation not found"):
        locate_plate(photo_from_array(img, transfer="linear"), plate)


def test_bad_files(tmp_path):
    with pytest.raises(PhotoError, match="does not exist"):
        load_photo(tmp_path / "none.jpg")
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    with pytest.raises(PhotoError, match="cannot decode"):
        load_photo(bad)
    txt = tmp_path / "photo.txt"
    txt.write_text("x")
    with pytest.raises(PhotoError, match="unknown photo type"):
        load_photo(txt)


def test_raw_path_is_linear(shared):
    import rawpy

    dng = shared.photos(*DNG)
    photo = load_photo(dng)
    assert photo.source == "raw-linear" and photo.luminance.shape == (2176, 4128)
    assert photo.info["black_level"] == [512] * 4 and photo.info["white_level"] == 65535
    assert 0.0 <= photo.luminance.min() and photo.luminance.max() <= 1.0
    with rawpy.imread(str(dng)) as raw:
        mosaic = raw.raw_image_visible.astype(np.float64) - 512.0

    def blocks(a, b=32):
        h, w = a.shape[0] // b * b, a.shape[1] // b * b
        return a[:h, :w].reshape(h // b, b, w // b, b).mean(axis=(1, 3))

    x, y = blocks(mosaic), blocks(photo.luminance)
    keep = x > np.percentile(x, 5)
    slope = np.polyfit(np.log(x[keep]), np.log(y[keep]), 1)[0]
    assert RAW_SLOPE_RANGE[0] < slope < RAW_SLOPE_RANGE[1]
    assert np.corrcoef(x[keep], y[keep])[0, 1] > RAW_MIN_CORRELATION
    level = photo.luminance.mean() / (mosaic.mean() / (photo.info["white_level"] - 512.0))
    assert RAW_LEVEL_RANGE[0] < level < RAW_LEVEL_RANGE[1]
    assert photo.saturated.mean() < RAW_MAX_SATURATED


@pytest.mark.parametrize("name", ["source1_img.png", "target_img.png"])
def test_colorchecker_neutrals_in_order_and_roughly_linear(shared, name):
    photo = load_photo(shared.photos(COLORCHECKER, name))
    assert photo.source == "srgb-decoded"
    mask = cv2.imread(str(shared.photos(COLORCHECKER, "colorcard_mask.png")), cv2.IMREAD_UNCHANGED)
    y = np.array([np.median(photo.luminance[mask == label]) for label in NEUTRAL_LABELS])
    assert np.all(np.diff(y) < 0)  # lightest to darkest, as the reference
    assert np.corrcoef(y, NEUTRAL_Y)[0, 1] > NEUTRAL_MIN_CORRELATION


def test_calibrate_cli_two_exposures_and_a_poor_fit(plate, tmp_path, capsys):
    """Drawn grays do not follow the simulated irradiance: the fit is poor, exit 1, still written."""
    import json

    from calib.plate import write_plate
    from calib.profile import read_profile
    from protocols.cli import main

    write_plate(plate, tmp_path)
    rng = np.random.default_rng(5)
    truth = rng.uniform(0.2, 0.8, len(plate.pockets))
    img, _ = photograph(draw_plate(plate, truth), plate)
    for name, gain in (("a.tif", 1.0), ("b.tif", 0.6)):
        cv2.imwrite(str(tmp_path / name), np.round(img * gain * 65535).astype(np.uint16))
    out = tmp_path / "poor.toml"
    code = main(["calibrate", str(tmp_path / "a.tif"), str(tmp_path / "b.tif"), "--plate", str(tmp_path / "plate.json"),
                 "--out", str(out), "--transfer", "linear", "--rays", "32", "--methods", "gamma", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 1 and not summary["ok"] and "poor" in summary["message"]
    assert [p["white"] for p in summary["photos"]] == pytest.approx([WHITE, 0.6 * WHITE], abs=FLOOR_TOL)
    profile = read_profile(out)  # written, and marked
    assert "poor" in profile.fit.message and len(profile.photos) == 2
    assert profile.fit.n_points == sum(p["pockets_measured"] for p in summary["photos"])
    # a pocket held out is held out in both photos: the held-out error is a prediction
    from calib.fit import HOLDOUT_FRACTION

    assert profile.fit.n_heldout == 2 * round(HOLDOUT_FRACTION * summary["photos"][0]["pockets_measured"])
    assert (tmp_path / "poor.png").is_file()
    assert "<b>NOT OK</b>: no model fitted well" in (tmp_path / "poor.html").read_text()  # the report says so
    assert main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(tmp_path / "plate.json"),
                 "--out", str(tmp_path / "a.tif")]) == 2
    # the plot must not land on the profile (it would replace it)
    before = out.read_bytes()
    assert main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(tmp_path / "plate.json"),
                 "--out", str(out), "--plot", str(out)]) == 2
    assert out.read_bytes() == before


def test_float_arrays_are_linear_by_default():
    """photo_from_array defaults to "auto", as load_photo: floats linear, integers sRGB."""
    linear = np.linspace(0.0, 1.0, 64).reshape(8, 8)
    photo = photo_from_array(linear)
    assert photo.source == "linear"
    np.testing.assert_array_equal(photo.luminance, linear)
    encoded = photo_from_array(np.full((8, 8), 128, np.uint8))
    assert encoded.source == "srgb-decoded"
    assert encoded.luminance[0, 0] == pytest.approx(0.2158605, abs=1e-6)


def test_protocol_resolution_keeps_the_smallest_pockets(plate):
    """At the pixels per mm protocol.html asks for, every pocket is measured, 0.6 mm too."""
    from calib.sheet import protocol_html, recommended_px_per_mm

    px = recommended_px_per_mm(plate)
    assert f"At least {px} pixels per mm" in protocol_html(plate)
    truth = _truth(plate)
    img, _ = photograph(draw_plate(plate, truth), plate, px_per_mm=float(px))
    meas = measure_plate(photo_from_array(img, transfer="linear"), plate)
    assert np.isfinite(meas.floor_gray).all() and not meas.warnings
    np.testing.assert_allclose(meas.floor_gray, truth, atol=FLOOR_TOL)


def test_a_speck_on_a_floor_is_left_out_of_its_gray_and_spread(plate):
    truth = _truth(plate)
    img, m = photograph(draw_plate(plate, truth), plate)
    img += np.random.default_rng(2).normal(0.0, NOISE_SIGMA, img.shape)  # sensor noise: a spread to judge by
    big = max(plate.pockets, key=lambda p: (p.size_mm, -p.depth_mm))
    x, y = big.center_mm
    c = m @ np.array([x * DRAW_PX_PER_MM - 0.5, (plate.height_mm - y) * DRAW_PX_PER_MM - 0.5, 1.0])
    col, row = np.round(c[:2] / c[2]).astype(int)
    clean = measure_plate(photo_from_array(img, transfer="linear"), plate)
    img[row, col] = SPECK  # a hot pixel at the floor's centre
    meas = measure_plate(photo_from_array(img, transfer="linear"), plate)
    assert meas.floor_pixels[big.index] == clean.floor_pixels[big.index]
    assert meas.floor_gray[big.index] == pytest.approx(truth[big.index], abs=FLOOR_TOL)
    assert meas.floor_spread[big.index] == pytest.approx(clean.floor_spread[big.index], abs=SPREAD_TOL)


@pytest.mark.parametrize("option", [["--nozzle", "-0.4"], ["--layer-height", "nan"], ["--name", " "],
                                    ["--seed", "-1"], ["--rays", "0"], ["--holdout", "1"]])
def test_calibrate_cli_refuses_bad_options_before_any_work(tmp_path, capsys, option):
    """Options a profile could not hold, or the fit could not use, exit 2 on one line, writing nothing."""
    from protocols.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(tmp_path / "plate.json"),
              "--out", str(tmp_path / "p.toml"), *option])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert option[0] in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_calibrate_cli_json_is_strict_json_and_text_output_has_the_warnings(plate, tmp_path, capsys):
    """--json stays valid JSON when a figure is undefined (no held-out pockets): null, not NaN."""
    import json

    from calib.plate import write_plate
    from protocols.cli import main

    write_plate(plate, tmp_path)
    img, _ = photograph(draw_plate(plate, _truth(plate)), plate)
    cv2.imwrite(str(tmp_path / "a.tif"), np.round(img * 65535).astype(np.uint16))
    main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(tmp_path / "plate.json"), "--out",
          str(tmp_path / "p.toml"), "--transfer", "linear", "--rays", "16", "--methods", "gamma",
          "--holdout", "0", "--json"])

    def refuse(name):
        raise AssertionError(f"{name} in --json output")

    summary = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert summary["heldout_rms"] is None
    # without --json the photo's warnings are said too: at 8 px per mm the 0.6 mm pockets are left out
    assert summary["photos"][0]["warnings"]
    main(["calibrate", str(tmp_path / "a.tif"), "--plate", str(tmp_path / "plate.json"), "--out",
          str(tmp_path / "q.toml"), "--transfer", "linear", "--rays", "16", "--methods", "gamma"])
    lines = capsys.readouterr().out.splitlines()
    assert f"warning: a.tif: {summary['photos'][0]['warnings'][0]}" in lines


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_srgb_photos_decode_as_colour_science_does(dtype):
    """One sRGB definition (sim.color), bit for bit the one of colour-science it replaced here."""
    from colour import cctf_decoding

    full = np.iinfo(dtype).max
    codes = np.linspace(0, full, 256 * 16).astype(dtype).reshape(64, 64)
    photo = photo_from_array(codes, transfer="srgb")
    assert photo.source == "srgb-decoded"
    np.testing.assert_array_equal(photo.luminance, cctf_decoding(codes.astype(np.float64) / full, function="sRGB"))
