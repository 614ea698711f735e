"""sim.color: sRGB transfer functions (against colour-science), 8-bit images, luminance."""

from __future__ import annotations

import numpy as np
import pytest
from colour import RGB_COLOURSPACES, RGB_luminance
from colour.models import eotf_inverse_sRGB, eotf_sRGB

from sim.color import (
    REC709_LUMINANCE_WEIGHTS,
    from_uint8_srgb,
    luminance,
    srgb_decode,
    srgb_encode,
    to_uint8_srgb,
)
from sim.errors import InputError

#: Agreement with colour-science's implementation of the same standard.
COLOUR_TOL = 1e-12
#: Round trip encode -> decode.
ROUND_TRIP_TOL = 1e-12
#: Rec. 709 weights as printed (4 digits) against colour's derived sRGB matrix.
WEIGHTS_TOL = 1e-4

# Grid that hits both segments and both thresholds of the standard.
GRID = np.concatenate([np.linspace(0.0, 1.0, 1001), [0.0031308, 0.04045, 1e-6, 0.999999]])


class TestSrgbEncode:
    def test_matches_colour(self):
        np.testing.assert_allclose(srgb_encode(GRID), eotf_inverse_sRGB(GRID), atol=COLOUR_TOL)

    def test_reference_values(self):
        # IEC 61966-2-1: 18 % gray encodes to 0.4614, 0.5 to 0.7354.
        np.testing.assert_allclose(
            srgb_encode([0.18, 0.5, 0.001]), [0.461356129500, 0.735356983052, 0.01292], atol=1e-11
        )

    def test_stacked_shapes(self):
        values = GRID[:24].reshape(2, 3, 4)
        out = srgb_encode(values)
        assert out.shape == (2, 3, 4)
        np.testing.assert_allclose(out.ravel(), srgb_encode(GRID[:24]))
        assert np.ndim(srgb_encode(0.5)) == 0

    def test_empty(self):
        assert srgb_encode(np.empty((0, 3))).shape == (0, 3)

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -0.01, 1.01])
    def test_bad_values(self, bad):
        with pytest.raises(InputError):
            srgb_encode([0.2, bad])

    def test_rounding_outside_range_is_clipped(self):
        assert srgb_encode(1.0 + 1e-12) == pytest.approx(1.0)
        assert srgb_encode(-1e-12) == 0.0


class TestSrgbDecode:
    def test_matches_colour(self):
        np.testing.assert_allclose(srgb_decode(GRID), eotf_sRGB(GRID), atol=COLOUR_TOL)

    def test_round_trip(self):
        np.testing.assert_allclose(srgb_decode(srgb_encode(GRID)), GRID, atol=ROUND_TRIP_TOL)
        np.testing.assert_allclose(srgb_encode(srgb_decode(GRID)), GRID, atol=ROUND_TRIP_TOL)

    def test_monotone(self):
        assert np.all(np.diff(srgb_decode(np.linspace(0, 1, 4001))) > 0)

    def test_stacked_shapes(self):
        assert srgb_decode(np.full((3, 2, 3), 0.5)).shape == (3, 2, 3)

    @pytest.mark.parametrize("bad", [np.nan, -np.inf, -0.5, 2.0])
    def test_bad_values(self, bad):
        with pytest.raises(InputError, match="encoded"):
            srgb_decode(np.array([bad]))


class TestUint8:
    def test_matches_colour_rounded(self):
        linear = np.linspace(-0.1, 1.2, 777)
        expected = np.rint(eotf_inverse_sRGB(np.clip(linear, 0, 1)) * 255)
        out = to_uint8_srgb(linear)
        assert out.dtype == np.uint8
        np.testing.assert_array_equal(out, expected)

    def test_clips(self):
        np.testing.assert_array_equal(to_uint8_srgb([-1.0, 0.0, 1.0, 5.0]), [0, 0, 255, 255])

    def test_all_codes_round_trip(self):
        codes = np.arange(256, dtype=np.uint8)
        linear = from_uint8_srgb(codes)
        assert linear.dtype == np.float64
        np.testing.assert_allclose(linear, eotf_sRGB(codes / 255.0), atol=COLOUR_TOL)
        np.testing.assert_array_equal(to_uint8_srgb(linear), codes)

    def test_rgb_image_shape(self):
        image = np.random.default_rng(0).random((4, 5, 3))
        assert to_uint8_srgb(image).shape == (4, 5, 3)
        assert from_uint8_srgb(to_uint8_srgb(image)).shape == (4, 5, 3)

    def test_nan_rejected(self):
        with pytest.raises(InputError, match="nan"):
            to_uint8_srgb([[0.5, np.nan]])

    def test_from_uint8_rejects_floats(self):
        with pytest.raises(InputError, match="srgb_decode"):
            from_uint8_srgb(np.array([0.5]))

    def test_from_uint8_rejects_out_of_range(self):
        with pytest.raises(InputError, match=r"\[0, 255\]"):
            from_uint8_srgb(np.array([0, 300], dtype=np.int16))


class TestLuminance:
    def test_matches_colour(self):
        srgb = RGB_COLOURSPACES["sRGB"]
        rgb = np.random.default_rng(1).random((6, 7, 3))
        expected = RGB_luminance(rgb, srgb.primaries, srgb.whitepoint)
        np.testing.assert_allclose(luminance(rgb), expected, atol=WEIGHTS_TOL)

    def test_reference_values(self):
        np.testing.assert_allclose(luminance(np.eye(3)), REC709_LUMINANCE_WEIGHTS, rtol=0, atol=0)
        assert luminance([0.5, 0.5, 0.5]) == pytest.approx(0.5)

    def test_stacked_shapes(self):
        assert luminance(np.ones((2, 3, 4, 3))).shape == (2, 3, 4)
        assert np.ndim(luminance([0.1, 0.2, 0.3])) == 0

    @pytest.mark.parametrize("shape", [(3, 4), (4,), ()])
    def test_wrong_shape(self, shape):
        with pytest.raises(InputError, match=r"\(\.\.\., 3\)"):
            luminance(np.ones(shape))

    def test_nan(self):
        with pytest.raises(InputError):
            luminance([0.1, np.nan, 0.3])
