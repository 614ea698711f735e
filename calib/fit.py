"""Fitting a response curve gray = f(E) to (simulated irradiance, measured gray) pairs.

The irradiance of each plate pocket's floor comes from :func:`sim.irradiance` on the
plate's own mesh, with bounces at the profile's albedo (:func:`pocket_irradiance`), so
the curve only has to absorb the camera and the material, not the geometry of the
light. :func:`fit_response` fits one model of :data:`FIT_METHODS` with lmfit;
:func:`calibrate_response` fits several on all but a held-out share of the pockets,
chooses one by an information criterion (BIC by default), reports the prediction
error on the held-out pockets and refits the chosen model on all of them.

A fit that does not converge, has too few points or fits poorly is a result whose
``ok`` is False (and which is false-valued) with a ``message``; it is not an exception.

Examples
--------
>>> import numpy as np
>>> E = np.linspace(0.1, 1.0, 12)
>>> fit = fit_response(E, 0.8 * E ** 0.5, "gamma")
>>> bool(fit), round(fit.params["a"], 6), round(fit.params["gamma"], 6)
(True, 0.8, 0.5)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from calib.plate import FLOOR_INNER_FRACTION, plate_mesh
from sim.checks import check_positive_int, check_seed, validate_method
from sim.color import srgb_encode
from sim.errors import InputError
from sim.irradiance import irradiance as sim_irradiance
from sim.material import ResponseCurve, response_curve

__all__ = [
    "FIT_METHODS",
    "DEFAULT_METHODS",
    "CRITERIA",
    "DEFAULT_CRITERION",
    "POOR_FIT_RMS",
    "HOLDOUT_FRACTION",
    "SPLINE_KNOTS",
    "FLOOR_SAMPLES",
    "IRRADIANCE_RAYS",
    "SIGMA_FLOOR",
    "ResponseFit",
    "Calibration",
    "fit_response",
    "calibrate_response",
    "holdout_split",
    "curve_sigma",
    "pocket_irradiance",
]

#: Models a fit may use (each a method of sim.material.RESPONSE_METHODS).
FIT_METHODS = ("linear", "gamma", "gamma-offset", "encoded-gamma", "spline")
#: Models :func:`calibrate_response` compares unless told otherwise.
DEFAULT_METHODS = ("gamma", "gamma-offset", "spline")
#: Information criteria for the model choice (lower is better).
CRITERIA = ("bic", "aic")
DEFAULT_CRITERION = "bic"
#: A fit with a residual RMS above this (linear gray) is reported as poor (ok False).
POOR_FIT_RMS = 0.03
#: Share of the pockets held out of the fit to measure its prediction error.
HOLDOUT_FRACTION = 0.2
#: Knots of the monotone spline model (at quantiles of the irradiance).
SPLINE_KNOTS = 5
#: Points per side of the grid on which a pocket floor's irradiance is averaged.
FLOOR_SAMPLES = 5
#: Least uncertainty given to one pocket's gray (linear gray), under the standard error of
#: its pixels: the simulated irradiance it is paired with has its own sampling error
#: (about 0.003 in E at IRRADIANCE_RAYS paths on each of FLOOR_SAMPLES**2 points).
SIGMA_FLOOR = 0.003
#: Paths per point for the plate's irradiance (each grid point its own direction set).
IRRADIANCE_RAYS = 256


@dataclass(frozen=True)
class ResponseFit:
    """The outcome of fitting one response model; false-valued when ``ok`` is False.

    Attributes
    ----------
    method : str
    ok : bool
        Converged, enough points, RMS at most the poor-fit limit.
    message : str
        What happened, in words (why it failed, or "fit converged").
    curve : ResponseCurve or None
        The fitted curve (None when no curve could be built).
    params : dict of str to float
        Fitted parameters of the lmfit model (for the spline: knot grays).
    stderr : dict of str to float or None
        Their standard errors (None where not estimated).
    covariance_names : tuple of str
    covariance : (k, k) float or None
        Covariance of ``covariance_names`` (None where not estimated).
    rms : float
        Residual RMS on the points fitted, linear gray (nan when failed before fitting).
    max_abs : float
        Largest absolute residual.
    aic, bic : float
    n_points : int
    n_params : int
    """

    method: str
    ok: bool
    message: str
    curve: ResponseCurve | None
    params: dict[str, float] = field(default_factory=dict)
    stderr: dict[str, float | None] = field(default_factory=dict)
    covariance_names: tuple[str, ...] = ()
    covariance: np.ndarray | None = None
    rms: float = math.nan
    max_abs: float = math.nan
    aic: float = math.nan
    bic: float = math.nan
    n_points: int = 0
    n_params: int = 0

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class Calibration:
    """A response calibration: candidate fits, the choice, held-out error, final curve.

    Attributes
    ----------
    fit : ResponseFit
        The chosen model refitted on every point (what a profile stores).
    candidates : tuple of ResponseFit
        Each model fitted on the training points only.
    criterion : str
        "bic" or "aic".
    heldout : (h,) int
        Indices (into the pairs given) held out of the candidate fits.
    heldout_rms, heldout_max : float
        Prediction error of the chosen candidate on them (nan when none held out).
    ok : bool
        The chosen fit is ok; false-valued otherwise.
    message : str
    """

    fit: ResponseFit
    candidates: tuple[ResponseFit, ...]
    criterion: str
    heldout: np.ndarray
    heldout_rms: float
    heldout_max: float
    ok: bool
    message: str

    def __bool__(self) -> bool:
        return self.ok


# ------------------------------------------------------------------ models


@dataclass(frozen=True)
class _Model:
    """An lmfit parametrisation of one response method."""

    names: tuple[str, ...]
    guess: Callable[[np.ndarray, np.ndarray], dict[str, tuple[float, float, float]]]
    evaluate: Callable[[Mapping[str, float], np.ndarray], np.ndarray]
    curve: Callable[[Mapping[str, float]], ResponseCurve]


def _power_guess(E: np.ndarray, g: np.ndarray) -> tuple[float, float]:
    """a, gamma of g = a E**gamma by a straight line in log-log (positive points)."""
    keep = (E > 0) & (g > 0)
    if keep.sum() >= 2 and np.ptp(np.log(E[keep])) > 0:
        slope, intercept = np.polyfit(np.log(E[keep]), np.log(g[keep]), 1)
        return float(np.exp(intercept)), float(np.clip(slope, 0.02, 5.0))
    return float(max(np.max(g), 1e-3)), 1.0


_INF = math.inf


def _spline_knots(E: np.ndarray) -> np.ndarray:
    k = min(SPLINE_KNOTS, max(2, len(np.unique(E)) // 2))
    knots = np.unique(np.quantile(E, np.linspace(0.0, 1.0, k)))
    return knots


def _spline_model(knots: np.ndarray) -> _Model:
    k = len(knots)
    names = ("g0",) + tuple(f"d{i}" for i in range(1, k))

    def grays(p: Mapping[str, float]) -> np.ndarray:
        steps = np.exp([p[f"d{i}"] for i in range(1, k)])
        return p["g0"] + np.concatenate([[0.0], np.cumsum(steps)])

    def guess(E, g):
        line = np.polyfit(E, g, 1) if np.ptp(E) > 0 else (0.0, float(np.mean(g)))
        at = np.polyval(line, knots)
        steps = np.maximum(np.diff(at), 1e-4)
        out = {"g0": (float(at[0]), -_INF, _INF)}
        out.update({f"d{i}": (float(np.log(s)), -20.0, 5.0) for i, s in enumerate(steps, start=1)})
        return out

    def curve(p):
        return response_curve("spline", knots_irradiance=list(knots), knots_gray=list(grays(p)))

    def evaluate(p, E):
        return curve(p).gray(E)

    return _Model(names, guess, evaluate, curve)


def _model(method: str, E: np.ndarray) -> _Model:
    if method == "linear":
        return _Model(("a",), lambda E, g: {"a": (float(max(np.sum(E * g) / max(np.sum(E * E), 1e-12), 1e-3)), 1e-6, _INF)},
                      lambda p, E: p["a"] * E, lambda p: response_curve("linear", a=p["a"]))
    if method == "gamma":
        def guess(E, g):
            a, gm = _power_guess(E, g)
            return {"a": (a, 1e-6, _INF), "gamma": (gm, 1e-4, 20.0)}
        return _Model(("a", "gamma"), guess, lambda p, E: p["a"] * E ** p["gamma"],
                      lambda p: response_curve("gamma", a=p["a"], gamma=p["gamma"]))
    if method == "gamma-offset":
        def guess(E, g):
            a, gm = _power_guess(E, g)
            return {"a": (a, 1e-6, _INF), "gamma": (gm, 1e-4, 20.0), "b": (0.0, -1.0, 1.0)}

        def curve(p):
            # the curve's method is "gamma" when b is exactly 0; keep the name a fit asked for
            return response_curve("gamma-offset", a=p["a"], gamma=p["gamma"], b=p["b"] or 1e-300)
        return _Model(("a", "gamma", "b"), guess, lambda p, E: p["b"] + p["a"] * E ** p["gamma"], curve)
    if method == "encoded-gamma":
        def guess(E, g):
            a, gm = _power_guess(E, srgb_encode(np.clip(np.asarray(g, dtype=np.float64), 0.0, 1.0)))
            return {"a": (a, 1e-6, _INF), "gamma": (gm, 1e-4, 20.0), "b": (0.0, -1.0, 1.0)}

        def curve(p):
            return response_curve("encoded-gamma", a=p["a"], gamma=p["gamma"], b=p["b"])
        # the curve's own gray(): the sRGB decoding continued past [0, 1] as the fit wanders
        return _Model(("a", "gamma", "b"), guess, lambda p, E: curve(p).gray(E), curve)
    return _spline_model(_spline_knots(E))


def _failed(method: str, message: str, n: int = 0, k: int = 0) -> ResponseFit:
    return ResponseFit(method=method, ok=False, message=message, curve=None, n_points=n, n_params=k)


def _as_pairs(irradiance, gray) -> tuple[np.ndarray, np.ndarray]:
    E = np.asarray(irradiance, dtype=np.float64)
    g = np.asarray(gray, dtype=np.float64)
    if E.ndim != 1 or g.shape != E.shape:
        raise InputError(f"irradiance and gray must be 1-D arrays of one length, got shapes {E.shape} and {g.shape}")
    if not (np.all(np.isfinite(E)) and np.all(np.isfinite(g))):
        raise InputError("irradiance and gray must be finite; drop unmeasured pockets (nan) first")
    if E.size and E.min() < 0:
        raise InputError(f"irradiance must be >= 0, got a minimum of {E.min():.6g}")
    return E, g


def _as_sigma(sigma, n: int) -> np.ndarray | None:
    if sigma is None:
        return None
    arr = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,))
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError("sigma (the measurement uncertainty of each gray) must be finite and > 0")
    return np.array(arr)


def fit_response(
    irradiance, gray, method: str = "gamma", *, sigma=None, poor_rms: float = POOR_FIT_RMS
) -> ResponseFit:
    """Fit gray = f(E) of the response model ``method`` by least squares (lmfit).

    Parameters
    ----------
    irradiance : (n,) float >= 0, relative to open sky
        Simulated floor irradiance of each pocket.
    gray : (n,) float, linear
        Measured floor gray of each pocket.
    method : str
        One of :data:`FIT_METHODS`: "linear", "gamma" (as in the paper), "gamma-offset",
        "encoded-gamma" (the paper's power law on sRGB-encoded gray), "spline" (monotone,
        :data:`SPLINE_KNOTS` knots at irradiance quantiles, gray steps kept positive).
    sigma : (n,) float > 0 or float, optional
        Uncertainty of each gray (linear gray): residuals are weighted by 1 / sigma
        (small, noisy pockets count less); the criteria use the weighted chi-square.
        The reported ``rms`` is unweighted.
    poor_rms : float
        A residual RMS above this makes the fit not ok ("poor").

    Returns
    -------
    ResponseFit
        False-valued, with a message, when it did not converge, had too few points
        (at least parameters + 1) or fitted poorly.

    Raises
    ------
    InputError
        Unknown method, arrays of the wrong shape, nan values, negative irradiance.
    """
    import lmfit

    validate_method(method, FIT_METHODS, "fit method")
    E, g = _as_pairs(irradiance, gray)
    weight = _as_sigma(sigma, len(E))
    weight = 1.0 if weight is None else 1.0 / weight
    model = _model(method, E) if len(E) else None
    k = len(model.names) if model else 1
    if len(E) < k + 1 or len(np.unique(E)) < min(k, 2):
        return _failed(method, f"too few points to fit {method!r}: {len(E)} pairs with "
                       f"{len(np.unique(E))} distinct irradiances for {k} parameters; measure more pockets", len(E), k)
    params = lmfit.Parameters()
    for name, (value, lo, hi) in model.guess(E, g).items():
        params.add(name, value=float(np.clip(value, lo, hi)), min=lo, max=hi)

    def residual(p):
        values = {n: p[n].value for n in model.names}
        return (model.evaluate(values, E) - g) * weight

    try:
        result = lmfit.minimize(residual, params, method="leastsq")
    except (ValueError, FloatingPointError, InputError) as exc:
        return _failed(method, f"the {method!r} fit failed: {exc}", len(E), k)
    values = {n: float(result.params[n].value) for n in model.names}
    try:
        curve = model.curve(values)
    except InputError as exc:
        return _failed(method, f"the {method!r} fit gave no valid curve: {exc}", len(E), k)
    res = curve.gray(E) - g
    rms, worst = float(np.sqrt(np.mean(res**2))), float(np.max(np.abs(res)))
    names, cov = _covariance(method, model, result, values)
    if method == "spline":
        shown = {f"knots_gray[{i}]": float(v) for i, v in enumerate(curve.params["knots_gray"])}
        err = {n: (float(np.sqrt(cov[i, i])) if cov is not None else None) for i, n in enumerate(shown)}
    else:
        shown = values
        err = {n: (None if result.params[n].stderr is None else float(result.params[n].stderr)) for n in model.names}
    ok, message = True, "fit converged"
    if not result.success:
        ok, message = False, f"the {method!r} fit did not converge: {result.message}"
    elif rms > poor_rms:
        ok, message = False, (f"poor fit: residual RMS {rms:.4f} > {poor_rms} gray; check the photos "
                              "(light, focus, plate found right) or try another model")
    elif cov is None:
        message = "fit converged; parameter uncertainties could not be estimated"
    return ResponseFit(
        method=method, ok=ok, message=message, curve=curve, params=shown, stderr=err,
        covariance_names=names, covariance=cov, rms=rms, max_abs=worst,
        aic=float(result.aic), bic=float(result.bic), n_points=len(E), n_params=k,
    )


def _covariance(method, model, result, values):
    """Covariance of the curve's parameters (the knot grays for the spline), or None."""
    covar = getattr(result, "covar", None)
    if covar is None or not np.all(np.isfinite(covar)):
        names = tuple(f"knots_gray[{i}]" for i in range(len(model.names))) if method == "spline" else model.names
        return names, None
    order = list(result.var_names)
    idx = [order.index(n) for n in model.names]
    cov = np.asarray(covar)[np.ix_(idx, idx)]
    if method != "spline":
        return tuple(model.names), cov
    k = len(model.names)
    jac = np.zeros((k, k))
    jac[:, 0] = 1.0
    for j in range(1, k):
        jac[j:, j] = math.exp(values[f"d{j}"])
    return tuple(f"knots_gray[{i}]" for i in range(k)), jac @ cov @ jac.T


def _as_groups(groups, n: int) -> np.ndarray:
    if groups is None:
        return np.arange(n)
    arr = np.asarray(groups)
    if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"groups must be (n,) integers, one per point ({n}), got shape {arr.shape} "
                         f"of {arr.dtype}")
    return arr


def holdout_split(
    irradiance, fraction: float = HOLDOUT_FRACTION, seed: int = 0, *, groups=None
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, held out): a seeded ``fraction`` of the points, never the extremes.

    The lowest and highest irradiance always stay in the training set, so held-out
    points are predicted inside the fitted range, not extrapolated.

    Parameters
    ----------
    irradiance : (n,) float
    fraction : float in [0, 1)
        Share of the groups held out.
    seed : int >= 0
    groups : (n,) int, optional
        Points of one group are held out together or not at all: the same pocket in
        several photos is one group, so that a held-out pocket is not also fitted (its
        error would then say how alike the photos are, not how well the curve predicts).
        Default: every point its own group.

    Raises
    ------
    InputError
        ``fraction`` outside [0, 1), a seed that is not an integer >= 0, bad ``groups``.
    """
    E = np.asarray(irradiance, dtype=np.float64)
    seed = check_seed(seed)
    if not 0.0 <= fraction < 1.0:
        raise InputError(f"holdout fraction must lie in [0, 1), got {fraction!r}")
    n = len(E)
    group = _as_groups(groups, n)
    names = np.unique(group)
    extremes = group[[int(np.argmin(E)), int(np.argmax(E))]] if n else np.zeros(0, dtype=int)
    candidates = np.setdiff1d(names, extremes)
    h = min(int(round(fraction * len(names))), len(candidates))
    rng = np.random.default_rng(seed)
    chosen = rng.choice(candidates, size=h, replace=False) if h else np.zeros(0, dtype=group.dtype)
    held = np.flatnonzero(np.isin(group, chosen))
    return np.setdiff1d(np.arange(n), held), held


def calibrate_response(
    irradiance,
    gray,
    *,
    methods=DEFAULT_METHODS,
    criterion: str = DEFAULT_CRITERION,
    holdout_fraction: float = HOLDOUT_FRACTION,
    seed: int = 0,
    sigma=None,
    poor_rms: float = POOR_FIT_RMS,
    groups=None,
) -> Calibration:
    """Fit ``methods`` on the training pockets, choose one, score it on the held-out ones.

    Parameters
    ----------
    irradiance, gray : (n,) float
        As :func:`fit_response`.
    methods : sequence of str
        Models to compare (:data:`FIT_METHODS`).
    criterion : {"bic", "aic"}
        The ok candidate with the lowest value wins.
    holdout_fraction : float in [0, 1)
        Share of the points held out (seeded, see :func:`holdout_split`).
    seed : int
    sigma : (n,) float > 0 or float, optional
        Uncertainty of each gray, as :func:`fit_response`.
    poor_rms : float
        Poor-fit limit for every fit, and for the held-out RMS.
    groups : (n,) int, optional
        Points held out together (the pocket index, when several photos measure the same
        plate; see :func:`holdout_split`).

    Returns
    -------
    Calibration
        ``fit`` is the chosen model refitted on every point; false-valued with a message
        when no candidate fitted well (the best of them is still refitted and kept, to
        inspect), or the held-out error is poor.
    """
    validate_method(criterion, CRITERIA, "model criterion")
    methods = tuple(methods)
    if not methods:
        raise InputError("give at least one fit method")
    for m in methods:
        validate_method(m, FIT_METHODS, "fit method")
    E, g = _as_pairs(irradiance, gray)
    sig = _as_sigma(sigma, len(E))
    train, held = holdout_split(E, holdout_fraction, seed, groups=groups)
    candidates = tuple(
        fit_response(E[train], g[train], m, sigma=None if sig is None else sig[train], poor_rms=poor_rms)
        for m in methods
    )
    good = [c for c in candidates if c.ok]
    usable = good or [c for c in candidates if c.curve is not None and np.isfinite(getattr(c, criterion))]
    if not usable:
        reasons = "; ".join(f"{c.method}: {c.message}" for c in candidates)
        return Calibration(candidates[0], candidates, criterion, held, math.nan, math.nan, False,
                           f"no model fitted: {reasons}")
    best = min(usable, key=lambda c: getattr(c, criterion))
    if len(held):
        err = best.curve.gray(E[held]) - g[held]
        h_rms, h_max = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    else:
        h_rms = h_max = math.nan
    final = fit_response(E, g, best.method, sigma=sig, poor_rms=poor_rms)
    ok = bool(good) and bool(final) and not (h_rms > poor_rms)
    if not good:
        reasons = "; ".join(f"{c.method}: {c.message}" for c in candidates)
        message = f"no model fitted well ({reasons}); the best, {best.method}, is kept for inspection"
    elif not final:
        message = final.message
    elif h_rms > poor_rms:
        message = f"poor prediction: held-out RMS {h_rms:.4f} > {poor_rms} gray"
    else:
        n_held = len(np.unique(_as_groups(groups, len(E))[held]))  # a pocket in several photos counts once
        message = (f"{best.method} chosen by {criterion.upper()}; fit RMS {final.rms:.4f}, "
                   f"held-out RMS {h_rms:.4f} on {n_held} pockets")
    return Calibration(final, candidates, criterion, held, h_rms, h_max, ok, message)


def curve_sigma(fit: ResponseFit, irradiance) -> np.ndarray:
    """Standard error of a fitted curve's gray at ``irradiance`` (delta method).

    The gradient of gray(E) in the curve's parameters (central differences; the knot
    grays for the spline) through :attr:`ResponseFit.covariance`, which lmfit scales by
    the reduced chi-square: the band widens with the scatter actually seen.

    Parameters
    ----------
    fit : ResponseFit
    irradiance : (m,) float >= 0, relative to open sky

    Returns
    -------
    (m,) float, linear gray
        nan everywhere when the fit has no curve or no covariance.

    Examples
    --------
    >>> E = np.linspace(0.1, 1.0, 10)
    >>> fit = fit_response(E, 0.8 * E + 0.01 * np.sin(40 * E), "linear")
    >>> bool(np.allclose(curve_sigma(fit, E), E * fit.stderr["a"]))
    True
    """
    E = np.atleast_1d(np.asarray(irradiance, dtype=np.float64))
    if fit.curve is None or fit.covariance is None:
        return np.full(E.shape, np.nan)
    method, params = fit.curve.method, dict(fit.curve.params)
    jac = np.empty((len(E), len(fit.covariance_names)))
    for j, name in enumerate(fit.covariance_names):
        if name.startswith("knots_gray["):
            key, index = "knots_gray", int(name[len("knots_gray["):-1])
            base = float(params[key][index])
        else:
            key, index, base = name, None, float(params[name])
        step = 1e-6 * max(abs(base), 1e-3)

        def shifted(delta: float) -> np.ndarray:
            if index is None:
                return response_curve(method, **dict(params, **{key: base + delta})).gray(E)
            knots = list(params[key])
            knots[index] = base + delta
            return response_curve(method, **dict(params, **{key: knots})).gray(E)

        jac[:, j] = (shifted(step) - shifted(-step)) / (2 * step)
    variance = np.einsum("ij,jk,ik->i", jac, np.asarray(fit.covariance), jac)
    return np.sqrt(np.maximum(variance, 0.0))


def pocket_irradiance(
    plate,
    mesh=None,
    *,
    albedo: float,
    bounces: int | None = None,
    n_rays: int = IRRADIANCE_RAYS,
    seed: int = 0,
    samples: int = FLOOR_SAMPLES,
) -> np.ndarray:
    """Simulated irradiance on each pocket floor of ``plate``, averaged over its measured region.

    Parameters
    ----------
    plate : calib.plate.Plate
    mesh : trimesh.Trimesh, optional
        The plate's mesh (default: :func:`calib.plate.plate_mesh` of ``plate``).
    albedo : float in [0, 1]
        The material's albedo for the bounced light.
    bounces : int >= 0 or None
        Inter-reflections (None converged; 0 is ambient occlusion).
    n_rays : int
        Paths per point.
    seed : int
        Grid point k of every floor uses the direction set ``seed * samples**2 + k``.
    samples : int
        Points per side of the grid over the inner floor region
        (:data:`calib.plate.FLOOR_INNER_FRACTION` of the side), averaged.

    Returns
    -------
    (n,) float, relative to open sky, one per pocket (plate order).

    Raises
    ------
    InputError
        ``samples`` not an integer >= 1, ``seed`` not an integer >= 0, or what
        :func:`sim.irradiance` refuses (albedo, bounces, n_rays).
    """
    samples = check_positive_int(samples, "samples")
    seed = check_seed(seed)
    if mesh is None:
        mesh = plate_mesh(plate)
    t = (np.arange(samples) + 0.5) / samples - 0.5  # cell centres in [-0.5, 0.5]
    ux, uy = np.meshgrid(t, t)
    centre = np.array([p.center_mm for p in plate.pockets])
    inner = np.array([p.size_mm for p in plate.pockets]) * FLOOR_INNER_FRACTION  # side of the measured region
    floor = np.array([plate.thickness_mm - p.depth_mm for p in plate.pockets])
    normals = np.tile([0.0, 0.0, 1.0], (len(centre), 1))
    total = np.zeros(len(centre))
    # one direction set per grid point: the same set everywhere would repeat its error in
    # every point of a floor instead of averaging it out
    for k, (dx, dy) in enumerate(zip(ux.ravel(), uy.ravel())):
        points = np.column_stack([centre[:, 0] + dx * inner, centre[:, 1] + dy * inner, floor])
        total += sim_irradiance(mesh, points, normals, albedo=albedo, bounces=bounces, n_rays=n_rays,
                                seed=seed * samples * samples + k)
    return total / (samples * samples)
