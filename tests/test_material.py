"""sim.material: response curves, the dispatcher, materials and the built-ins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from sim.color import srgb_decode, srgb_encode, to_uint8_srgb
from sim.errors import InputError, ProfileError
from sim.material import (
    DEFAULT_MATERIAL,
    MATERIALS,
    RESPONSE_METHODS,
    EncodedGammaCurve,
    GammaCurve,
    LinearCurve,
    Material,
    SplineCurve,
    get_material,
    response_curve,
)

#: Inverse round trip in E, relative (bisection in the spline: 2**-60 of an interval).
INVERSE_TOL = 1e-10
#: At a knot where the derivative is 0, E is only known to about sqrt(float eps).
FLAT_KNOT_TOL = 1e-7
#: Round trip in gray.
GRAY_TOL = 1e-12
#: 8-bit value of the authors' curve at E = 1, read back through the sRGB encoding.
EIGHT_BIT_TOL = 1e-9
#: "A 0.2 drop below white needs AO near 0.04" (DESIGN): the drop at 0.04, encoded units.
DROP_AT_004_TOL = 0.01

# Knots with a zero PCHIP derivative at the last knot (concave tail): the hard case.
KNOTS_E = (0.04, 0.2, 0.5, 1.0)
KNOTS_GRAY = (0.2, 0.4, 0.55, 0.6)
# Knots whose PCHIP derivative stays positive everywhere.
SMOOTH_E = (0.0, 0.25, 0.5, 1.0, 2.0)
SMOOTH_GRAY = (0.05, 0.3, 0.45, 0.6, 0.7)

CURVES = {
    "linear": LinearCurve(0.87),
    "gamma": GammaCurve(0.8, 0.45),
    "gamma-offset": GammaCurve(0.7, 1.3, 0.05),
    "encoded-gamma": EncodedGammaCurve(195.6 / 255, 0.09219),
    "encoded-gamma-offset": EncodedGammaCurve(0.6, 0.4, 0.1),
    "spline": SplineCurve(SMOOTH_E, SMOOTH_GRAY),
    "spline-flat-end": SplineCurve(KNOTS_E, KNOTS_GRAY),
}
E_GRID = np.concatenate([[0.0], np.geomspace(1e-4, 5.0, 400)])


@pytest.fixture(params=sorted(CURVES))
def curve(request):
    return CURVES[request.param]


class TestReferenceValues:
    def test_linear(self):
        np.testing.assert_allclose(LinearCurve(0.87).gray([0.0, 0.5, 2.0]), [0.0, 0.435, 1.74])

    def test_gamma(self):
        np.testing.assert_allclose(GammaCurve(0.8, 0.5).gray([0.0, 0.25, 1.0]), [0.0, 0.4, 0.8])
        np.testing.assert_allclose(GammaCurve(0.8, 2.0, 0.1).gray([0.0, 0.5]), [0.1, 0.3])

    def test_encoded_gamma(self):
        c = EncodedGammaCurve(0.5, 1.0, 0.25)
        np.testing.assert_allclose(c.encoded([0.0, 0.5, 1.0]), [0.25, 0.5, 0.75])
        np.testing.assert_allclose(c.gray([0.5]), srgb_decode([0.5]))

    def test_spline_through_knots_and_pchip_inside(self):
        c = SplineCurve(KNOTS_E, KNOTS_GRAY)
        np.testing.assert_allclose(c.gray(KNOTS_E), KNOTS_GRAY, atol=GRAY_TOL)
        inside = np.linspace(KNOTS_E[0], KNOTS_E[-1], 50)
        np.testing.assert_allclose(c.gray(inside), PchipInterpolator(KNOTS_E, KNOTS_GRAY)(inside))

    def test_spline_inverse_at_flat_knot(self):
        c = SplineCurve(KNOTS_E, KNOTS_GRAY)
        np.testing.assert_allclose(c.irradiance(KNOTS_GRAY), KNOTS_E, atol=FLAT_KNOT_TOL)

    def test_spline_extends_linearly(self):
        c = SplineCurve(KNOTS_E, KNOTS_GRAY)
        # PCHIP's derivative is 0 at E = 1 here; the extension falls back to the end secant.
        slope_hi = (KNOTS_GRAY[-1] - KNOTS_GRAY[-2]) / (KNOTS_E[-1] - KNOTS_E[-2])
        np.testing.assert_allclose(c.gray([2.0, 3.0]), [0.6 + slope_hi, 0.6 + 2 * slope_hi])
        below = c.gray([0.0, 0.02])
        assert below[0] < below[1] < KNOTS_GRAY[0]
        assert np.diff(below) / 0.02 == pytest.approx((KNOTS_GRAY[0] - below[1]) / 0.02)


class TestCurveProperties:
    def test_strictly_increasing(self, curve):
        assert np.all(np.diff(curve.gray(E_GRID)) > 0)

    def test_inverse_round_trip_in_gray(self, curve):
        g = curve.gray(E_GRID)
        np.testing.assert_allclose(curve.gray(curve.irradiance(g)), g, atol=GRAY_TOL)

    def test_inverse_round_trip_in_e(self, curve):
        E = E_GRID[1:]
        np.testing.assert_allclose(curve.irradiance(curve.gray(E)), E, rtol=INVERSE_TOL)
        assert curve.irradiance(curve.gray(0.0)) == pytest.approx(0.0, abs=INVERSE_TOL)

    def test_stacked_shapes(self, curve):
        E = np.linspace(0.0, 2.0, 24).reshape(2, 3, 4)
        g = curve.gray(E)
        assert g.shape == (2, 3, 4)
        np.testing.assert_allclose(g.ravel(), curve.gray(E.ravel()))
        assert curve.irradiance(g).shape == (2, 3, 4)
        assert np.ndim(curve.gray(0.5)) == 0

    def test_empty(self, curve):
        assert curve.gray(np.empty(0)).shape == (0,)
        assert curve.irradiance(np.empty((0, 2))).shape == (0, 2)

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -0.1])
    def test_bad_irradiance(self, curve, bad):
        with pytest.raises(InputError, match="irradiance E"):
            curve.gray([0.5, bad])

    def test_nan_gray(self, curve):
        with pytest.raises(InputError, match="nan"):
            curve.irradiance([np.nan])

    def test_unreachable_gray(self, curve):
        too_dark = float(curve.gray(0.0)) - 0.01
        with pytest.raises(InputError, match="clip=True"):
            curve.irradiance(too_dark)
        clipped = curve.irradiance([too_dark, float(curve.gray(0.0))], clip=True)
        np.testing.assert_allclose(clipped, [0.0, 0.0], atol=INVERSE_TOL)

    def test_dispatcher_round_trip(self, curve):
        assert response_curve(curve.method, **curve.params) == curve

    def test_frozen(self, curve):
        field = dataclasses.fields(curve)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(curve, field, 1.0)


class TestDispatcher:
    def test_methods(self):
        expected = {"linear", "gamma", "gamma-offset", "encoded-gamma", "spline"}
        assert set(RESPONSE_METHODS) == expected

    def test_gamma_method_names(self):
        assert GammaCurve(0.8, 0.5).method == "gamma"
        assert GammaCurve(0.8, 0.5, 0.1).method == "gamma-offset"
        assert response_curve("gamma-offset", a=0.8, gamma=0.5, b=0.1) == GammaCurve(0.8, 0.5, 0.1)

    def test_encoded_gamma_offset_optional(self):
        assert response_curve("encoded-gamma", a=0.7, gamma=0.1) == EncodedGammaCurve(0.7, 0.1, 0.0)

    def test_unknown_method(self):
        with pytest.raises(InputError, match="choose one of: linear, gamma"):
            response_curve("gama", a=1.0)

    def test_missing_parameter(self):
        with pytest.raises(InputError, match="missing parameter.*gamma.*takes a, gamma"):
            response_curve("gamma", a=0.5)

    def test_unknown_parameter(self):
        with pytest.raises(InputError, match="unknown parameter.*offset"):
            response_curve("gamma", a=0.5, gamma=0.5, offset=0.1)

    @pytest.mark.parametrize(
        "method, params",
        [
            ("linear", {"a": 0.0}),
            ("gamma", {"a": 0.5, "gamma": -1.0}),
            ("gamma-offset", {"a": 0.5, "gamma": 1.0, "b": np.nan}),
            ("encoded-gamma", {"a": "x", "gamma": 1.0}),
            ("spline", {"knots_irradiance": [0.0, 1.0], "knots_gray": [0.5, 0.4]}),
        ],
    )
    def test_bad_values(self, method, params):
        with pytest.raises(InputError):
            response_curve(method, **params)


class TestSplineKnots:
    @pytest.mark.parametrize(
        "e, g",
        [
            ((0.5,), (0.3,)),  # one knot
            ((0.0, 0.5, 1.0), (0.1, 0.2)),  # lengths differ
            ((0.0, 0.5, 0.5), (0.1, 0.2, 0.3)),  # E not strictly increasing
            ((-0.1, 0.5), (0.1, 0.2)),  # negative E
            ((0.0, 0.5, 1.0), (0.1, 0.3, 0.3)),  # gray not strictly increasing
            ((0.0, np.nan), (0.1, 0.2)),
        ],
    )
    def test_rejected(self, e, g):
        with pytest.raises(InputError):
            SplineCurve(e, g)

    def test_two_knots_are_a_line(self):
        c = SplineCurve((0.0, 1.0), (0.1, 0.9))
        np.testing.assert_allclose(c.gray([0.25, 2.0]), [0.3, 1.7])
        np.testing.assert_allclose(c.irradiance([0.3, 1.7]), [0.25, 2.0])

    def test_hashable_and_params_are_lists(self):
        c = SplineCurve(KNOTS_E, KNOTS_GRAY)
        assert hash(c) == hash(SplineCurve(list(KNOTS_E), list(KNOTS_GRAY)))
        assert c.params == {"knots_irradiance": list(KNOTS_E), "knots_gray": list(KNOTS_GRAY)}


class TestMaterial:
    def test_gray_delegates_to_curve(self):
        m = Material("m", 0.8, 2, GammaCurve(0.8, 0.5))
        np.testing.assert_allclose(m.gray([0.25, 1.0]), [0.4, 0.8])
        assert m.irradiance(0.4) == pytest.approx(0.25)

    def test_with_curve(self):
        m = Material("m", 0.8, 2, GammaCurve(0.8, 0.5))
        n = m.with_curve(LinearCurve(0.8), name="m-linear")
        assert (n.name, n.albedo, n.bounces, n.curve) == ("m-linear", 0.8, 2, LinearCurve(0.8))
        assert m.with_curve(LinearCurve(0.5)).name == "m"

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"albedo": 0.0}, "albedo"),
            ({"albedo": 1.2}, "albedo"),
            ({"albedo": np.nan}, "albedo"),
            ({"bounces": -1}, "bounces"),
            ({"bounces": 1.5}, "bounces"),
            ({"bounces": True}, "bounces"),
            ({"curve": lambda E: E}, "response curve"),
            ({"name": ""}, "name"),
        ],
    )
    def test_rejected(self, kwargs, match):
        args = {"name": "m", "albedo": 0.5, "bounces": 0, "curve": LinearCurve(0.5)} | kwargs
        with pytest.raises(InputError, match=match):
            Material(**args)

    def test_bounces_none_and_numpy_int(self):
        assert Material("m", 1.0, None, LinearCurve(1.0)).bounces is None
        assert Material("m", 1.0, np.int64(3), LinearCurve(1.0)).bounces == 3


class TestBuiltins:
    def test_default_is_pla(self):
        assert DEFAULT_MATERIAL == "pla-white-measured"
        assert get_material(DEFAULT_MATERIAL) is MATERIALS[DEFAULT_MATERIAL]

    def test_pla_white_measured(self):
        m = get_material("pla-white-measured")
        assert (m.albedo, m.bounces, m.curve.method) == (0.87, 0, "encoded-gamma")
        white = float(m.gray(1.0))
        assert srgb_encode(white) * 255 == pytest.approx(195.6, abs=EIGHT_BIT_TOL)
        assert int(to_uint8_srgb(white)) == 196  # 195.6 stored as an 8-bit value
        drop = srgb_encode(white) - srgb_encode(float(m.gray(0.04)))
        assert drop == pytest.approx(0.2, abs=DROP_AT_004_TOL)

    def test_pla_is_the_authors_curve(self):
        m = get_material("pla-white-measured")
        ao = np.linspace(0.01, 1.0, 100)
        np.testing.assert_allclose(
            m.gray(ao), srgb_decode(195.6 * ao**0.09219 / 255), atol=GRAY_TOL
        )

    def test_lambertian(self):
        m = get_material("lambertian-0.87")
        assert (m.albedo, m.bounces) == (0.87, None)
        np.testing.assert_allclose(m.gray([0.0, 0.5, 1.0]), [0.0, 0.435, 0.87])

    def test_unknown_name_lists_names(self):
        with pytest.raises(ProfileError, match="pla-white-measured, lambertian-0.87"):
            get_material("pla-black")
