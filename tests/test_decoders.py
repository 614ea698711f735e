"""carve.decoders against the real decoders: clean segno codes, real photos, bad input."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import segno

from carve.decoders import (
    DECODERS,
    DecodeResult,
    Decoder,
    available_decoders,
    decode,
    decode_all,
    get_decoder,
)
from sim.errors import BackendUnavailable, InputError


EXPECTED_NAMES = ("zxing-cpp", "zbar", "opencv", "opencv-aruco", "wechat")
ROBUST_DECODERS = ("zxing-cpp", "zbar")
OPENCV_DECODERS = ("opencv", "opencv-aruco", "wechat")

#: QR quiet zone, modules (ISO/IEC 18004).
QUIET_ZONE = 4
#: Pixels per module for the clean codes the robust decoders must read.
SMALL_SCALE = 4
#: Pixels per module for the clean codes every decoder must read.
GENEROUS_SCALE = 8
#: Corner points agree with the drawn symbol corners to a quarter module at GENEROUS_SCALE.
CORNER_TOLERANCE_PX = 2.0
#: ZXing's own pass mark for qrcode-1 (QRCodeBlackBox1TestCase: 17 of 20 upright).
ZXING_QRCODE1_MIN_CORRECT = 17


def _need(name: str) -> None:
    adapter = get_decoder(name)
    if not adapter.available:
        pytest.skip(f"decoder {name} unavailable here: {adapter.reason}")


def render_code(payload: str, version: int, error: str = "m", scale: int = SMALL_SCALE) -> np.ndarray:
    """A clean full-size QR code as an (H, W) uint8 image, black 0 on white 255, with quiet zone."""
    qr = segno.make(payload, version=version, error=error, micro=False, boost_error=False)
    matrix = np.array(qr.matrix, dtype=bool)
    image = np.where(matrix, 0, 255).astype(np.uint8)
    image = np.kron(image, np.ones((scale, scale), dtype=np.uint8))
    return np.pad(image, QUIET_ZONE * scale, constant_values=255)


def _photo_set(shared, folder: str) -> list[tuple[str, np.ndarray, str]]:
    """(file name, (H, W, 3) uint8 RGB, expected text) for each photo of a shared set."""
    from PIL import Image

    directory = shared.photos(folder)
    out = []
    for png in sorted(directory.glob("*.png"), key=lambda p: int(p.stem)):
        with Image.open(png) as im:
            rgb = np.asarray(im.convert("RGB"))
        # Bytes, not text mode: the expected payloads hold CR LF line ends.
        out.append((png.name, rgb, png.with_suffix(".txt").read_bytes().decode("utf-8")))
    return out


# ---------------------------------------------------------------- registry


def test_registry_names_and_order():
    assert tuple(DECODERS) == EXPECTED_NAMES
    assert all(DECODERS[name].name == name for name in EXPECTED_NAMES)
    available = available_decoders()
    assert available == tuple(n for n in EXPECTED_NAMES if n in available)
    for name in EXPECTED_NAMES:
        adapter = get_decoder(name)
        assert adapter.available == (name in available)
        assert (adapter.reason is None) == adapter.available


def test_unknown_decoder_lists_names():
    with pytest.raises(InputError, match="zxing-cpp.*zbar.*opencv.*opencv-aruco.*wechat"):
        get_decoder("quirc")
    with pytest.raises(InputError):
        decode(render_code("x", 1), decoder="ZXing")
    with pytest.raises(InputError):
        get_decoder(None)


# ---------------------------------------------------------------- clean codes


@pytest.mark.parametrize("decoder", ROBUST_DECODERS)
@pytest.mark.parametrize(
    "version, error", [(1, "l"), (2, "m"), (4, "q"), (7, "h"), (10, "m"), (15, "l"), (25, "q")]
)
def test_robust_decoders_read_clean_codes(decoder, version, error):
    _need(decoder)
    payload = f"shadowqr v{version}-{error}" + ("/" + "data" * version if version >= 4 else "")
    result = decode(render_code(payload, version, error), decoder=decoder)
    assert isinstance(result, DecodeResult)
    assert result, result
    assert result.decoder == decoder
    assert result.text == payload
    assert result.error is None
    assert result.seconds >= 0


@pytest.mark.parametrize("decoder", OPENCV_DECODERS)
@pytest.mark.parametrize("version", [1, 2, 3, 4])
def test_opencv_decoders_read_small_clean_codes(decoder, version):
    _need(decoder)
    payload = f"V{version} shadowqr"
    result = decode(render_code(payload, version, "m", GENEROUS_SCALE), decoder=decoder)
    assert result.text == payload


@pytest.mark.parametrize("decoder", EXPECTED_NAMES)
@pytest.mark.parametrize("quarter_turns", [0, 1, 2, 3])
def test_corner_points_in_symbol_order(decoder, quarter_turns):
    _need(decoder)
    version, s, b = 2, GENEROUS_SCALE, QUIET_ZONE * GENEROUS_SCALE
    image = render_code("CORNERS", version, "m", s)
    side = (17 + 4 * version) * s
    upright = np.array([(b, b), (b + side, b), (b + side, b + side), (b, b + side)], dtype=float)
    # np.rot90 turns counter-clockwise: pixel (x, y) goes to (y, W - x).
    width = image.shape[1]
    expected = upright.copy()
    for _ in range(quarter_turns):
        expected = np.column_stack([expected[:, 1], width - expected[:, 0]])
    result = decode(np.rot90(image, quarter_turns), decoder=decoder)
    assert result.text == "CORNERS"
    assert result.points.shape == (4, 2)
    assert result.points.dtype == np.float64
    np.testing.assert_allclose(result.points, expected, atol=CORNER_TOLERANCE_PX)


@pytest.mark.parametrize("decoder", EXPECTED_NAMES)
def test_rgb_and_gray_give_the_same_result(decoder):
    _need(decoder)
    gray = render_code("RGB or gray", 3, "q", GENEROUS_SCALE)
    rgb = np.repeat(gray[:, :, None], 3, axis=2)
    from_gray, from_rgb = decode(gray, decoder), decode(rgb, decoder)
    assert from_gray.text == from_rgb.text == "RGB or gray"
    np.testing.assert_array_equal(from_gray.points, from_rgb.points)


def test_colour_photo_and_its_gray_agree(shared):
    import cv2

    for name, rgb, expected in _photo_set(shared, "zxing-qrcode-1")[:5]:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        assert decode(rgb).text == decode(gray).text == expected, name


#: cv2.QRCodeDetector reads nothing from an image with two codes (see OpenCVDecoder).
MULTI_CODE_READERS = ("zxing-cpp", "zbar", "opencv-aruco", "wechat")


@pytest.mark.parametrize("decoder", MULTI_CODE_READERS)
def test_two_codes_return_one_of_them(decoder):
    _need(decoder)
    left, right = render_code("LEFT", 2, "m", GENEROUS_SCALE), render_code("RIGHT", 2, "m", GENEROUS_SCALE)
    result = decode(np.hstack([left, right]), decoder)
    assert result.text in {"LEFT", "RIGHT"}


@pytest.mark.parametrize("decoder", EXPECTED_NAMES)
@pytest.mark.parametrize("level", [0, 128, 255])
def test_blank_image_is_a_falsy_result(decoder, level):
    _need(decoder)
    result = decode(np.full((120, 160, 3), level, dtype=np.uint8), decoder)
    assert not result
    assert result.text is None and result.points is None and result.error is None
    assert result.decoder == decoder


def test_noise_image_reads_nothing():
    noise = np.random.default_rng(0).integers(0, 256, size=(200, 200), dtype=np.uint8)
    results = decode_all(noise)
    assert not any(results.values())
    assert all(r.error is None for r in results.values())


# ---------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    "image, match",
    [
        (np.full((40, 40), 0.5), "to_uint8_srgb"),
        (np.full((40, 40, 3), 0.5, dtype=np.float32), "to_uint8_srgb"),
        (np.ones((40, 40), dtype=bool), "uint8"),
        (np.full((40, 40), 200, dtype=np.int64), "uint8"),
        (np.zeros(40, dtype=np.uint8), r"\(H, W\)"),
        (np.zeros((2, 40, 40, 3), dtype=np.uint8), r"\(H, W\)"),
        (np.zeros((40, 40, 2), dtype=np.uint8), r"\(H, W\)"),
        (np.zeros((40, 40, 4), dtype=np.uint8), "alpha"),
        (np.zeros((0, 0), dtype=np.uint8), "empty"),
        (np.zeros((0, 40, 3), dtype=np.uint8), "empty"),
    ],
)
def test_bad_images_raise_input_error(image, match):
    with pytest.raises(InputError, match=match):
        decode(image)
    with pytest.raises(InputError, match=match):
        decode_all(image)


def test_non_contiguous_views_are_accepted():
    image = render_code("view", 2, "m", GENEROUS_SCALE)
    rgb = np.repeat(image[:, :, None], 3, axis=2)
    assert decode(rgb[:, ::-1][:, ::-1]).text == "view"
    assert decode(np.asfortranarray(image)).text == "view"


# ---------------------------------------------------------------- decode_all


def test_decode_all_default_is_every_available_decoder():
    payload = "all of them"
    results = decode_all(render_code(payload, 2, "m", GENEROUS_SCALE))
    assert tuple(results) == available_decoders()
    for name, result in results.items():
        assert result.decoder == name
        assert result.text == payload


def test_decode_all_subset_keeps_registry_order():
    results = decode_all(render_code("subset", 1, "m", GENEROUS_SCALE), decoders=["zbar", "zxing-cpp"])
    assert tuple(results) == ("zxing-cpp", "zbar")
    with pytest.raises(InputError, match="list of names"):
        decode_all(render_code("subset", 1), decoders="zbar")
    with pytest.raises(InputError, match="unknown decoder"):
        decode_all(render_code("subset", 1), decoders=["zbar", "nope"])


# ---------------------------------------------------------------- unavailable and failing backends


class _NotInstalled(Decoder):
    """Stands for a decoder whose library is missing here (no decoding is faked)."""

    name = "not-installed"

    def _probe(self):
        return "libnothing is missing; install it with `apt-get install libnothing`"

    def _make(self):  # pragma: no cover - never reached when unavailable
        raise AssertionError("an unavailable backend must not be built")

    def _read(self, backend, image):  # pragma: no cover
        raise AssertionError("an unavailable backend must not be called")


class _Raises(Decoder):
    """A backend that raises on every image, as a decoder can on odd input."""

    name = "raises"

    def _probe(self):
        return None

    def _make(self):
        return object()

    def _read(self, backend, image):
        raise RuntimeError("backend fell over")


def test_unavailable_decoder_reports_reason(monkeypatch):
    monkeypatch.setitem(DECODERS, "not-installed", _NotInstalled())
    adapter = get_decoder("not-installed")
    assert not adapter.available
    assert "apt-get install libnothing" in adapter.reason
    assert "not-installed" not in available_decoders()
    assert "not-installed" not in decode_all(render_code("x", 1))
    image = render_code("x", 1)
    with pytest.raises(BackendUnavailable, match="libnothing"):
        decode(image, "not-installed")
    with pytest.raises(BackendUnavailable, match="libnothing"):
        decode_all(image, ["zxing-cpp", "not-installed"])


def test_missing_libraries_give_install_hints(monkeypatch):
    """Fresh adapters probed with the library made unimportable (None in sys.modules)."""
    import sys

    from carve.decoders import WeChatDecoder, ZBarDecoder, ZXingCppDecoder

    monkeypatch.setitem(sys.modules, "pyzbar", None)
    monkeypatch.setitem(sys.modules, "cv2", None)
    monkeypatch.setitem(sys.modules, "zxingcpp", None)
    zbar, wechat, zxing = ZBarDecoder(), WeChatDecoder(), ZXingCppDecoder()
    assert not zbar.available and "apt-get install --no-install-recommends libzbar0" in zbar.reason
    assert not wechat.available and "pip install opencv-contrib-python-headless" in wechat.reason
    assert not zxing.available and "pip install zxing-cpp" in zxing.reason
    with pytest.raises(BackendUnavailable, match="libzbar0"):
        zbar.decode(render_code("x", 1))


def test_decoder_exception_becomes_error_result(monkeypatch):
    monkeypatch.setitem(DECODERS, "raises", _Raises())
    result = decode(render_code("x", 1), "raises")
    assert not result
    assert result.text is None and result.points is None
    assert result.error == "RuntimeError: backend fell over"


def test_result_is_frozen_and_points_read_only():
    result = decode(render_code("frozen", 1, "m", GENEROUS_SCALE))
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.text = "other"
    with pytest.raises(ValueError):
        result.points[0, 0] = 0.0


def test_one_adapter_from_several_threads():
    _need("opencv")
    payloads = [f"thread {i}" for i in range(8)]
    images = [render_code(p, 2, "m", GENEROUS_SCALE) for p in payloads]
    with ThreadPoolExecutor(max_workers=2) as pool:
        texts = list(pool.map(lambda im: decode(im, "opencv").text, images))
    assert texts == payloads


# ---------------------------------------------------------------- real photos


def test_zxing_reads_zxing_qrcode1_to_its_own_mark(shared):
    photos = _photo_set(shared, "zxing-qrcode-1")
    correct = [name for name, rgb, expected in photos if decode(rgb, "zxing-cpp").text == expected]
    assert len(photos) == 20
    assert len(correct) >= ZXING_QRCODE1_MIN_CORRECT, sorted(set(n for n, _, _ in photos) - set(correct))


@pytest.mark.parametrize("folder", ["zxing-qrcode-1", "zxing-qrcode-3"])
def test_every_decoder_handles_real_photos(shared, folder):
    """Rates are reported by bench/bench_decoders.py; here every call must give a clean result."""
    for name, rgb, _expected in _photo_set(shared, folder):
        for decoder, result in decode_all(rgb).items():
            assert result.error is None, (name, decoder, result.error)
            assert (result.points is None) == (result.text is None), (name, decoder)
