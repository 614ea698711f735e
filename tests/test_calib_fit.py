"""calib.fit: certified curves recovered, model choice, hold-out, failures as results, plate irradiance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.fit import (
    FIT_METHODS,
    calibrate_response,
    curve_sigma,
    fit_response,
    holdout_split,
    pocket_irradiance,
)
from calib.plate import make_plate, plate_mesh
from sim.errors import InputError
from sim.material import response_curve

#: Digits of the certified parameters recovered from noise-free data.
DIGITS = 6
#: Plate irradiance: MC error of the floor-centre AO (1024 rays at one point) against the view factor.
VIEW_FACTOR_TOL = 0.02
#: Noise of the synthetic measurements (linear gray) and the RMS a good fit must reach.
NOISE = 0.004
GOOD_RMS = 1.5 * NOISE
#: The curve's standard error by central differences against the analytic delta method (relative).
SIGMA_RTOL = 1e-5

E = np.linspace(0.04, 1.0, 40)

CERTIFIED = [
    ("linear", {"a": 0.87}),
    ("gamma", {"a": 0.81, "gamma": 0.47}),
    ("gamma-offset", {"a": 0.62, "gamma": 0.8, "b": 0.07}),
    ("encoded-gamma", {"a": 195.6 / 255, "gamma": 0.09219, "b": 0.0}),
]


@pytest.mark.parametrize("method,params", CERTIFIED)
def test_certified_parameters_recovered(method, params):
    curve = response_curve(method, **params)
    fit = fit_response(E, curve.gray(E), method)
    assert fit and fit.method == method and fit.curve.method == method
    for name, value in params.items():
        assert fit.params[name] == pytest.approx(value, abs=10.0**-DIGITS), name
    assert fit.rms < 1e-8


def test_spline_follows_a_smooth_curve_and_reports_knot_uncertainty():
    rng = np.random.default_rng(3)
    truth = response_curve("gamma-offset", a=0.7, gamma=0.5, b=0.05)
    fit = fit_response(E, truth.gray(E) + rng.normal(0, NOISE, E.shape), "spline")
    assert fit and fit.rms < GOOD_RMS
    assert np.all(np.diff(fit.curve.gray(np.linspace(0, 1, 50))) > 0)
    assert fit.covariance is not None and fit.covariance.shape == (5, 5)
    assert all(v is not None and v > 0 for v in fit.stderr.values())


def test_bic_prefers_the_simpler_model_and_the_offset_when_there_is_one():
    rng = np.random.default_rng(0)
    noise = rng.normal(0, NOISE, E.shape)
    plain = calibrate_response(E, response_curve("gamma", a=0.8, gamma=0.6).gray(E) + noise,
                               methods=("gamma", "gamma-offset"))
    assert plain and plain.fit.method == "gamma"
    offset = calibrate_response(E, response_curve("gamma-offset", a=0.5, gamma=1.4, b=0.2).gray(E) + noise,
                                methods=("gamma", "gamma-offset"))
    assert offset and offset.fit.method == "gamma-offset"
    assert offset.heldout_rms < GOOD_RMS and offset.fit.stderr["b"] > 0
    assert len(offset.heldout) == round(0.2 * len(E))


def test_holdout_is_seeded_and_keeps_the_extremes():
    train, held = holdout_split(E, 0.25, seed=1)
    again = holdout_split(E, 0.25, seed=1)
    np.testing.assert_array_equal(held, again[1])
    assert 0 in train and len(E) - 1 in train and len(np.intersect1d(train, held)) == 0
    assert len(train) + len(held) == len(E)


def test_failures_are_results():
    few = fit_response([0.5, 0.6], [0.4, 0.5], "gamma-offset")
    assert not few and "too few points" in few.message and few.curve is None
    rng = np.random.default_rng(1)
    poor = fit_response(E, 0.5 + 0.2 * rng.standard_normal(E.shape), "gamma")
    assert not poor and "poor fit" in poor.message and poor.rms > 0.03
    cal = calibrate_response(E, 0.5 + 0.2 * rng.standard_normal(E.shape))
    assert not cal and "no model fitted" in cal.message


@pytest.mark.parametrize("E_bad,g_bad", [([0.1, np.nan, 0.5], [0.1, 0.2, 0.3]), ([-0.1, 0.2, 0.3], [0.1, 0.2, 0.3]),
                                         ([0.1, 0.2], [0.1, 0.2, 0.3]), (np.ones((2, 2)), np.ones((2, 2)))])
def test_bad_input_raises(E_bad, g_bad):
    with pytest.raises(InputError):
        fit_response(E_bad, g_bad, "gamma")


def test_unknown_method_or_criterion():
    with pytest.raises(InputError, match="fit method"):
        fit_response(E, E, "cubic")
    with pytest.raises(InputError, match="criterion"):
        calibrate_response(E, E, criterion="r2")
    assert set(FIT_METHODS) >= {"gamma", "gamma-offset", "spline"}


def _view_factor(w: float, t: float) -> float:
    """AO at the centre of a square pocket's floor (DESIGN.md)."""
    x = w / (2 * t)
    s = x / math.sqrt(1 + x * x)
    return (2 / math.pi) * 2 * s * math.atan(s)


def test_pocket_irradiance_matches_the_view_factor_and_bounces_add_light():
    plate = make_plate(sizes=(1.0, 3.0), depths=(0.5, 2.0))
    mesh = plate_mesh(plate)
    ao = pocket_irradiance(plate, mesh, albedo=0.87, bounces=0, n_rays=1024, samples=1)
    expected = [_view_factor(p.size_mm, p.depth_mm) for p in plate.pockets]
    np.testing.assert_allclose(ao, expected, atol=VIEW_FACTOR_TOL)
    bounced = pocket_irradiance(plate, mesh, albedo=0.87, bounces=None, n_rays=256)
    assert np.all(bounced > pocket_irradiance(plate, mesh, albedo=0.87, bounces=0, n_rays=256))
    assert np.all(bounced <= 1.0)


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_bad_seeds_are_input_errors(seed):
    """A seed the generators refuse is named as such (not numpy's ValueError, not seed * 25)."""
    with pytest.raises(InputError, match=rf"seed must be an integer >= 0, got {seed!r}$"):
        holdout_split(E, seed=seed)
    with pytest.raises(InputError, match=rf"seed must be an integer >= 0, got {seed!r}$"):
        calibrate_response(E, 0.8 * E, seed=seed)
    with pytest.raises(InputError, match=rf"seed must be an integer >= 0, got {seed!r}$"):
        pocket_irradiance(make_plate(sizes=(1.0,), depths=(0.5,)), albedo=0.87, seed=seed, n_rays=8, samples=1)


def test_encoded_gamma_fit_starts_from_encoded_grays_past_white():
    """Grays a little over 1 (a bright photo) still give a start and a fit of the paper's form."""
    curve = response_curve("encoded-gamma", a=1.02, gamma=0.2, b=0.0)
    fit = fit_response(E, curve.gray(E), "encoded-gamma")
    assert fit and fit.params["a"] == pytest.approx(1.02, abs=10.0**-DIGITS)


def test_holdout_by_group_keeps_a_pocket_seen_twice_on_one_side():
    """Two photos of one plate: a held-out pocket is held out of the fit in both."""
    pockets = np.tile(np.arange(len(E)), 2)
    E2 = np.tile(E, 2)
    train, held = holdout_split(E2, 0.25, seed=1, groups=pockets)
    assert len(np.intersect1d(pockets[train], pockets[held])) == 0
    assert len(held) == 2 * round(0.25 * len(E)) and len(train) + len(held) == len(E2)
    assert 0 in pockets[train] and len(E) - 1 in pockets[train]
    # one group a point is the plain split
    np.testing.assert_array_equal(holdout_split(E, 0.25, seed=1, groups=np.arange(len(E)))[1],
                                  holdout_split(E, 0.25, seed=1)[1])
    cal = calibrate_response(E2, 0.8 * E2, methods=("linear",), groups=pockets)
    assert len(np.intersect1d(pockets[cal.heldout], np.setdiff1d(pockets, pockets[cal.heldout]))) == 0
    with pytest.raises(InputError, match="groups"):
        holdout_split(E2, groups=pockets[:-1])


def test_plotted_heldout_residuals_are_the_prediction_errors():
    """The plot's held-out residuals are those of the fit without them: their RMS is heldout_rms."""
    from calib.report import plot_fit, plot_residuals

    rng = np.random.default_rng(4)
    g = 0.8 * E**0.9 + rng.normal(0, NOISE, E.shape)
    cal = calibrate_response(E, g, methods=("gamma",))
    fitted, predicted = plot_residuals(E, g, cal)
    assert len(predicted) == len(cal.heldout) and len(fitted) + len(predicted) == len(E)
    assert np.sqrt(np.mean(predicted**2)) == pytest.approx(cal.heldout_rms, rel=1e-12)
    assert plot_fit(E, g, cal)[:8] == b"\x89PNG\r\n\x1a\n"


def test_curve_sigma_is_the_delta_method_of_the_covariance():
    """gamma: d gray / d a = E^g, d gray / d g = a E^g ln E, through the fit's covariance."""
    rng = np.random.default_rng(6)
    g = 0.8 * E**0.6 + rng.normal(0.0, NOISE, E.shape)
    fit = fit_response(E, g, "gamma")
    a, gm = fit.params["a"], fit.params["gamma"]
    jac = np.column_stack([E**gm, a * E**gm * np.log(E)])
    expected = np.sqrt(np.einsum("ij,jk,ik->i", jac, fit.covariance, jac))
    np.testing.assert_allclose(curve_sigma(fit, E), expected, rtol=SIGMA_RTOL)
    linear = fit_response(E, 0.8 * E + rng.normal(0.0, NOISE, E.shape), "linear")
    np.testing.assert_allclose(curve_sigma(linear, E), E * linear.stderr["a"], rtol=SIGMA_RTOL)
    # the spline: through the covariance of its knot grays; at a knot, that knot's own error
    spline = fit_response(E, g, "spline")
    knots = np.asarray(spline.curve.params["knots_irradiance"])
    np.testing.assert_allclose(curve_sigma(spline, knots), np.sqrt(np.diag(spline.covariance)), rtol=SIGMA_RTOL)
    # no covariance, no band
    failed = fit_response(E[:1], g[:1], "gamma")
    assert np.isnan(curve_sigma(failed, E)).all()
