"""Materials: how gray follows from geometry.

A :class:`Material` is an albedo, an irradiance model and a response curve:

- ``albedo`` in (0, 1]: the diffuse reflectance used when light is bounced between
  surfaces (``sim.irradiance``) or path traced;
- ``bounces``: the irradiance model. 0 = ambient occlusion only; an integer k = k
  diffuse inter-reflections after the first hit; ``None`` = converged (in Mitsuba terms
  bounces = k is ``max_depth = k + 2``);
- ``curve``: the response gray = f(E). E is irradiance relative to an open sky (1 on an
  open flat surface, AO when no bounces are traced, more with bounces, and more again
  when a renderer adds direct light: E then includes the direct irradiance
  contribution, ``cos(theta) * strength`` in the same sky-relative units, and the same
  curve maps the total to gray). Gray is linear in [0, 1] (reflected light relative
  to a perfect white); only 8-bit images are sRGB-encoded (:mod:`sim.color`).

Response curves are frozen dataclasses with ``.gray(E)``, its inverse
``.irradiance(gray)``, a ``.method`` name and a ``.params`` dict, so that
``response_curve(curve.method, **curve.params) == curve``: that pair is what profile
files store. Every curve is strictly increasing on E >= 0 and is evaluated as its
formula, not clipped: values above 1 (brighter than a perfect white under open sky,
as direct light can make) and, for fits with a negative offset, below 0 are returned
as they are; image writers clip (``sim.color.to_uint8_srgb`` does).

The inverse ``.irradiance(gray)`` is defined for gray >= ``curve.gray(0)``; a lower
gray has no irradiance and raises :class:`~sim.errors.InputError`, unless
``clip=True``, which maps it to E = 0.

Built-in materials (:data:`MATERIALS`):

- ``pla-white-measured`` (the default, :data:`DEFAULT_MATERIAL`): the method's authors'
  white PLA, albedo 0.87, bounces 0. Their curve maps AO to 8-bit camera-stored gray,
  ``g = 195.6 * AO**0.09219``; taken as sRGB-encoded, so the linear gray is
  ``srgb_decode(195.6 * E**0.09219 / 255)``.
- ``lambertian-0.87``: an ideal matte material, albedo 0.87, converged bounces,
  ``gray = 0.87 * E`` (what a path render shows).

Examples
--------
>>> m = get_material("lambertian-0.87")
>>> float(m.gray(0.5))
0.435
>>> c = response_curve("gamma", a=0.8, gamma=0.5)
>>> float(c.irradiance(c.gray(0.25)))
0.25
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from sim.color import srgb_decode_unbounded, srgb_encode_unbounded
from sim.errors import InputError, ProfileError
from sim.checks import check_finite, validate_method

if TYPE_CHECKING:
    from scipy.interpolate import PchipInterpolator

__all__ = [
    "ResponseCurve",
    "LinearCurve",
    "GammaCurve",
    "EncodedGammaCurve",
    "SplineCurve",
    "ResponseMethod",
    "RESPONSE_METHODS",
    "response_curve",
    "Material",
    "MATERIALS",
    "DEFAULT_MATERIAL",
    "get_material",
    "PLA_WHITE_ALBEDO",
    "PLA_WHITE_8BIT_SCALE",
    "PLA_WHITE_GAMMA",
    "SPLINE_INVERSE_ITERATIONS",
]

#: Albedo of the method's authors' white PLA.
PLA_WHITE_ALBEDO = 0.87
#: 8-bit gray of the authors' white PLA at AO = 1 (their camera's stored value).
PLA_WHITE_8BIT_SCALE = 195.6
#: Exponent of the authors' curve g = 195.6 * AO**0.09219.
PLA_WHITE_GAMMA = 0.09219
#: Bisection steps of the spline inverse inside one knot interval (2**-60 of its width).
SPLINE_INVERSE_ITERATIONS = 60


def _as_irradiance(E: ArrayLike) -> np.ndarray:
    """Return ``E`` as float64, finite and >= 0."""
    arr = np.asarray(E, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError("irradiance E contains nan or inf values; pass finite values >= 0")
    if arr.size and arr.min() < 0:
        raise InputError(
            f"irradiance E must be >= 0 (relative to an open sky), got a minimum of {arr.min():.6g}"
        )
    return arr


def _as_gray(gray: ArrayLike) -> np.ndarray:
    """Return ``gray`` as finite float64."""
    arr = np.asarray(gray, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError("gray contains nan or inf values; pass finite linear gray")
    return arr


def _check_reachable(gray: np.ndarray, gray0: float, clip: bool) -> None:
    """Raise unless every gray is >= gray0 (the curve at E = 0) or ``clip`` is set."""
    if not clip and gray.size and gray.min() < gray0:
        raise InputError(
            f"gray {gray.min():.6g} is darker than the curve reaches (gray at E = 0 is "
            f"{gray0:.6g}); pass clip=True to map such values to E = 0"
        )


def _positive(value: Any, name: str) -> float:
    """Return ``value`` as a finite float > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number > 0, got {value!r}") from None
    if not np.isfinite(number) or number <= 0:
        raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    return number


def _finite(value: Any, name: str) -> float:
    """Return ``value`` as a finite float."""
    return check_finite(value, name)


@runtime_checkable
class ResponseCurve(Protocol):
    """What a response curve offers: gray = f(E), its inverse, a method name and params."""

    @property
    def method(self) -> str: ...

    @property
    def params(self) -> dict[str, Any]: ...

    def gray(self, E: ArrayLike) -> np.ndarray: ...

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray: ...


@dataclass(frozen=True)
class LinearCurve:
    """gray = a * E: a matte (Lambertian) surface of reflectance ``a``.

    Parameters
    ----------
    a : float > 0
        Gray at E = 1 (the albedo for an ideal matte material).
    """

    a: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _positive(self.a, "a"))

    @property
    def method(self) -> str:
        """Method name in :data:`RESPONSE_METHODS`: ``"linear"``."""
        return "linear"

    @property
    def params(self) -> dict[str, Any]:
        """Parameters for :func:`response_curve` (and profile files)."""
        return {"a": self.a}

    def gray(self, E: ArrayLike) -> np.ndarray:
        """Linear gray of irradiance ``E``.

        Parameters
        ----------
        E : (...) float >= 0, relative to open sky

        Returns
        -------
        (...) float64, linear gray (not clipped)
        """
        return (self.a * _as_irradiance(E))[()]

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray:
        """Irradiance that gives linear ``gray``: the inverse of :meth:`gray`.

        Parameters
        ----------
        gray : (...) float, linear; >= 0 unless ``clip``
        clip : bool
            Map gray below the curve's value at E = 0 to E = 0 instead of raising.

        Returns
        -------
        (...) float64 >= 0, relative to open sky
        """
        g = _as_gray(gray)
        _check_reachable(g, 0.0, clip)
        return np.maximum(g / self.a, 0.0)[()]


@dataclass(frozen=True)
class GammaCurve:
    """gray = b + a * E**gamma: a power law with an optional offset.

    Parameters
    ----------
    a : float > 0
        Linear gray gained from E = 0 to E = 1.
    gamma : float > 0
        Exponent; < 1 is a flat (saturating) curve.
    b : float, default 0
        Offset: linear gray at E = 0. Method ``"gamma"`` when 0, ``"gamma-offset"`` else.
    """

    a: float
    gamma: float
    b: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _positive(self.a, "a"))
        object.__setattr__(self, "gamma", _positive(self.gamma, "gamma"))
        object.__setattr__(self, "b", _finite(self.b, "b"))

    @property
    def method(self) -> str:
        """``"gamma"`` without offset, ``"gamma-offset"`` with one."""
        return "gamma" if self.b == 0.0 else "gamma-offset"

    @property
    def params(self) -> dict[str, Any]:
        """Parameters for :func:`response_curve` (and profile files)."""
        if self.b == 0.0:
            return {"a": self.a, "gamma": self.gamma}
        return {"a": self.a, "gamma": self.gamma, "b": self.b}

    def gray(self, E: ArrayLike) -> np.ndarray:
        """Linear gray of irradiance ``E``.

        Parameters
        ----------
        E : (...) float >= 0, relative to open sky

        Returns
        -------
        (...) float64, linear gray (not clipped)
        """
        return (self.b + self.a * _as_irradiance(E) ** self.gamma)[()]

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray:
        """Irradiance that gives linear ``gray``: the inverse of :meth:`gray`.

        Parameters
        ----------
        gray : (...) float, linear; >= ``b`` unless ``clip``
        clip : bool
            Map gray below ``b`` (the curve at E = 0) to E = 0 instead of raising.

        Returns
        -------
        (...) float64 >= 0, relative to open sky
        """
        g = _as_gray(gray)
        _check_reachable(g, self.b, clip)
        return ((np.maximum(g - self.b, 0.0) / self.a) ** (1.0 / self.gamma))[()]


@dataclass(frozen=True)
class EncodedGammaCurve:
    """A power law fitted on sRGB-encoded gray: gray = srgb_decode(a * E**gamma + b).

    This is the form of a curve fitted on camera-stored (sRGB-encoded) photo gray;
    ``a`` and ``b`` are in encoded units (8-bit value / 255). The sRGB decoding is the
    IEC 61966-2-1 formula, continued past 1 (power segment) and below 0 (straight
    segment) so that the curve stays strictly increasing for every E.

    Parameters
    ----------
    a : float > 0
        Encoded gray gained from E = 0 to E = 1.
    gamma : float > 0
        Exponent.
    b : float, default 0
        Encoded gray at E = 0.
    """

    a: float
    gamma: float
    b: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _positive(self.a, "a"))
        object.__setattr__(self, "gamma", _positive(self.gamma, "gamma"))
        object.__setattr__(self, "b", _finite(self.b, "b"))

    @property
    def method(self) -> str:
        """Method name in :data:`RESPONSE_METHODS`: ``"encoded-gamma"``."""
        return "encoded-gamma"

    @property
    def params(self) -> dict[str, Any]:
        """Parameters for :func:`response_curve` (and profile files)."""
        return {"a": self.a, "gamma": self.gamma, "b": self.b}

    def encoded(self, E: ArrayLike) -> np.ndarray:
        """sRGB-encoded gray of irradiance ``E``: ``a * E**gamma + b`` (not clipped).

        Parameters
        ----------
        E : (...) float >= 0, relative to open sky

        Returns
        -------
        (...) float64, sRGB-encoded gray (multiply by 255 for 8-bit values)
        """
        return (self.b + self.a * _as_irradiance(E) ** self.gamma)[()]

    def gray(self, E: ArrayLike) -> np.ndarray:
        """Linear gray of irradiance ``E``.

        Parameters
        ----------
        E : (...) float >= 0, relative to open sky

        Returns
        -------
        (...) float64, linear gray (not clipped)
        """
        return srgb_decode_unbounded(np.asarray(self.encoded(E)))[()]

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray:
        """Irradiance that gives linear ``gray``: the inverse of :meth:`gray`.

        Parameters
        ----------
        gray : (...) float, linear; >= ``srgb_decode(b)`` unless ``clip``
        clip : bool
            Map gray below the curve at E = 0 to E = 0 instead of raising.

        Returns
        -------
        (...) float64 >= 0, relative to open sky
        """
        g = _as_gray(gray)
        _check_reachable(g, float(srgb_decode_unbounded(np.float64(self.b))), clip)
        encoded = srgb_encode_unbounded(g)
        return ((np.maximum(encoded - self.b, 0.0) / self.a) ** (1.0 / self.gamma))[()]


@dataclass(frozen=True)
class SplineCurve:
    """A monotone cubic (PCHIP) through knots (E_i, gray_i), extended linearly.

    Between the first and the last knot the curve is scipy's PCHIP interpolant, which
    keeps strictly increasing data strictly increasing. Outside, it continues as a
    straight line with the end derivative of the interpolant (or, where PCHIP sets
    that derivative to 0, the slope of the end interval), so the curve is strictly
    increasing on all E >= 0 and invertible.

    Parameters
    ----------
    knots_irradiance : (n,) float >= 0, n >= 2, strictly increasing
        Irradiance of the knots, relative to open sky.
    knots_gray : (n,) float, strictly increasing
        Linear gray at the knots.
    """

    knots_irradiance: tuple[float, ...]
    knots_gray: tuple[float, ...]
    _pchip: PchipInterpolator = field(init=False, repr=False, compare=False)
    _slopes: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        e = np.asarray(self.knots_irradiance, dtype=np.float64)
        g = np.asarray(self.knots_gray, dtype=np.float64)
        if e.ndim != 1 or g.ndim != 1 or e.shape != g.shape or e.size < 2:
            raise InputError(
                "knots_irradiance and knots_gray must be 1-D sequences of the same length >= 2, "
                f"got shapes {e.shape} and {g.shape}"
            )
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(g))):
            raise InputError("spline knots contain nan or inf values")
        if e[0] < 0 or np.any(np.diff(e) <= 0):
            raise InputError("knots_irradiance must be >= 0 and strictly increasing")
        if np.any(np.diff(g) <= 0):
            raise InputError(
                "knots_gray must be strictly increasing (a response curve is monotone); "
                "merge or drop knots that are not"
            )
        object.__setattr__(self, "knots_irradiance", tuple(float(v) for v in e))
        object.__setattr__(self, "knots_gray", tuple(float(v) for v in g))
        # imported here: scipy.interpolate costs most of a second, and only spline curves need it
        from scipy.interpolate import PchipInterpolator

        pchip = PchipInterpolator(e, g, extrapolate=False)
        derivative = pchip.derivative()
        secants = np.diff(g) / np.diff(e)
        d_lo, d_hi = float(derivative(e[0])), float(derivative(e[-1]))
        object.__setattr__(self, "_pchip", pchip)
        object.__setattr__(
            self, "_slopes", (d_lo if d_lo > 0 else secants[0], d_hi if d_hi > 0 else secants[-1])
        )

    @property
    def method(self) -> str:
        """Method name in :data:`RESPONSE_METHODS`: ``"spline"``."""
        return "spline"

    @property
    def params(self) -> dict[str, Any]:
        """Parameters for :func:`response_curve` (and profile files): knot lists."""
        return {
            "knots_irradiance": list(self.knots_irradiance),
            "knots_gray": list(self.knots_gray),
        }

    def gray(self, E: ArrayLike) -> np.ndarray:
        """Linear gray of irradiance ``E``.

        Parameters
        ----------
        E : (...) float >= 0, relative to open sky

        Returns
        -------
        (...) float64, linear gray (not clipped)
        """
        e = _as_irradiance(E)
        e0, e1 = self.knots_irradiance[0], self.knots_irradiance[-1]
        g0, g1 = self.knots_gray[0], self.knots_gray[-1]
        d_lo, d_hi = self._slopes
        inside = self._pchip(np.clip(e, e0, e1))
        out = np.where(e < e0, g0 + d_lo * (e - e0), np.where(e > e1, g1 + d_hi * (e - e1), inside))
        return out[()]

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray:
        """Irradiance that gives linear ``gray``: the inverse of :meth:`gray`.

        Solved by bisection inside the knot interval (to 2**-60 of its width), exactly
        on the straight extensions.

        Parameters
        ----------
        gray : (...) float, linear; >= ``self.gray(0)`` unless ``clip``
        clip : bool
            Map gray below the curve at E = 0 to E = 0 instead of raising.

        Returns
        -------
        (...) float64 >= 0, relative to open sky
        """
        g = _as_gray(gray)
        e_knots = np.asarray(self.knots_irradiance)
        g_knots = np.asarray(self.knots_gray)
        d_lo, d_hi = self._slopes
        gray0 = g_knots[0] - d_lo * e_knots[0]
        _check_reachable(g, gray0, clip)
        # Segment of each gray among the knot grays; its cubic is monotone on [lo, hi].
        seg = np.clip(np.searchsorted(g_knots, g, side="right") - 1, 0, len(g_knots) - 2)
        lo = e_knots[seg]
        hi = e_knots[seg + 1]
        coeffs = self._pchip.c[:, seg]
        target = np.clip(g, g_knots[seg], g_knots[seg + 1])
        for _ in range(SPLINE_INVERSE_ITERATIONS):
            mid = 0.5 * (lo + hi)
            t = mid - e_knots[seg]
            value = ((coeffs[0] * t + coeffs[1]) * t + coeffs[2]) * t + coeffs[3]
            below = value < target
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        inside = 0.5 * (lo + hi)
        low_line = e_knots[0] + (g - g_knots[0]) / d_lo
        high_line = e_knots[-1] + (g - g_knots[-1]) / d_hi
        out = np.where(g < g_knots[0], low_line, np.where(g > g_knots[-1], high_line, inside))
        return np.maximum(out, 0.0)[()]


@dataclass(frozen=True)
class ResponseMethod:
    """One entry of :data:`RESPONSE_METHODS`: how to build a curve and its parameters.

    Attributes
    ----------
    build : callable
        Called with the parameters as keywords; returns a :class:`ResponseCurve`.
    required : tuple of str
        Parameters that must be given (in the order a fit would list them).
    optional : tuple of str
        Parameters that may be given.
    description : str
        One line for help texts and profile files.
    """

    build: Callable[..., ResponseCurve]
    required: tuple[str, ...]
    optional: tuple[str, ...] = ()
    description: str = ""


#: Response curve methods by name: gray = f(E) forms a profile may name.
RESPONSE_METHODS: Mapping[str, ResponseMethod] = {
    "linear": ResponseMethod(LinearCurve, ("a",), (), "gray = a * E"),
    "gamma": ResponseMethod(
        lambda a, gamma: GammaCurve(a, gamma), ("a", "gamma"), (), "gray = a * E**gamma"
    ),
    "gamma-offset": ResponseMethod(
        lambda a, gamma, b: GammaCurve(a, gamma, b), ("a", "gamma", "b"), (),
        "gray = b + a * E**gamma",
    ),
    "encoded-gamma": ResponseMethod(
        EncodedGammaCurve, ("a", "gamma"), ("b",),
        "gray = srgb_decode(a * E**gamma + b), a and b in encoded units",
    ),
    "spline": ResponseMethod(
        lambda knots_irradiance, knots_gray: SplineCurve(
            tuple(knots_irradiance), tuple(knots_gray)
        ),
        ("knots_irradiance", "knots_gray"), (),
        "monotone cubic (PCHIP) through knots (E_i, gray_i), linear outside",
    ),
}


def response_curve(method: str, **params: Any) -> ResponseCurve:
    """Build the response curve ``method`` from its parameters.

    Parameters
    ----------
    method : str
        One of :data:`RESPONSE_METHODS`: ``"linear"`` (a), ``"gamma"`` (a, gamma),
        ``"gamma-offset"`` (a, gamma, b), ``"encoded-gamma"`` (a, gamma, optional b),
        ``"spline"`` (knots_irradiance, knots_gray).
    **params
        The method's parameters, by name.

    Returns
    -------
    ResponseCurve
        A frozen curve with ``.gray(E)``, ``.irradiance(gray)``, ``.method``, ``.params``.

    Raises
    ------
    InputError
        If the method is unknown, a parameter is missing or unknown, or a value is out
        of range; the message names what is allowed.

    Examples
    --------
    >>> response_curve("encoded-gamma", a=195.6 / 255, gamma=0.09219).method
    'encoded-gamma'
    """
    validate_method(method, RESPONSE_METHODS, "response method")
    spec = RESPONSE_METHODS[method]
    allowed = spec.required + spec.optional
    unknown = sorted(set(params) - set(allowed))
    missing = [name for name in spec.required if name not in params]
    if unknown or missing:
        problem = "; ".join(
            part
            for part in (
                f"unknown parameter(s) {', '.join(unknown)}" if unknown else "",
                f"missing parameter(s) {', '.join(missing)}" if missing else "",
            )
            if part
        )
        optional = f" (optional: {', '.join(spec.optional)})" if spec.optional else ""
        raise InputError(
            f"response method {method!r}: {problem}; it takes {', '.join(spec.required)}{optional}"
        )
    return spec.build(**params)


@dataclass(frozen=True)
class Material:
    """A printable material: albedo, irradiance model and response curve.

    Parameters
    ----------
    name : str
        Non-empty name (a profile's name).
    albedo : float in (0, 1]
        Diffuse reflectance used for bounced light and path renders.
    bounces : int >= 0 or None
        Irradiance model: 0 = ambient occlusion, k = k inter-reflections after the first
        hit, None = converged. Mitsuba's ``max_depth`` is ``bounces + 2``.
    curve : ResponseCurve
        gray = f(E), E relative to open sky including any direct light.
    description : str
        Free text: where the numbers come from.
    """

    name: str
    albedo: float
    bounces: int | None
    curve: ResponseCurve
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"a material needs a non-empty name, got {self.name!r}")
        try:
            albedo = float(self.albedo)
        except (TypeError, ValueError):
            raise InputError(f"albedo must be a number in (0, 1], got {self.albedo!r}") from None
        if not (0.0 < albedo <= 1.0):
            raise InputError(f"albedo must lie in (0, 1], got {self.albedo!r}")
        object.__setattr__(self, "albedo", albedo)
        if self.bounces is not None:
            if isinstance(self.bounces, bool) or not isinstance(self.bounces, (int, np.integer)):
                raise InputError(
                    f"bounces must be None (converged) or an integer >= 0, got {self.bounces!r}"
                )
            if self.bounces < 0:
                raise InputError(f"bounces must be None (converged) or >= 0, got {self.bounces}")
            object.__setattr__(self, "bounces", int(self.bounces))
        if not isinstance(self.curve, ResponseCurve):
            raise InputError(
                "curve must be a response curve with gray, irradiance, method and params "
                f"(see response_curve), got {type(self.curve).__name__}"
            )
        if not isinstance(self.description, str):
            raise InputError(f"description must be a string, got {type(self.description).__name__}")

    def gray(self, E: ArrayLike) -> np.ndarray:
        """Linear gray of irradiance ``E`` (relative to open sky): ``self.curve.gray(E)``.

        Parameters
        ----------
        E : (...) float >= 0

        Returns
        -------
        (...) float64, linear gray (not clipped)
        """
        return self.curve.gray(E)

    def irradiance(self, gray: ArrayLike, *, clip: bool = False) -> np.ndarray:
        """Irradiance (relative to open sky) that gives linear ``gray``: the curve's inverse."""
        return self.curve.irradiance(gray, clip=clip)

    def with_curve(self, curve: ResponseCurve, *, name: str | None = None) -> "Material":
        """The same material with another response curve (and optionally a new name)."""
        return dataclasses.replace(self, curve=curve, name=self.name if name is None else name)


#: Name of the default material for carving: what a printed white PLA part needs.
DEFAULT_MATERIAL = "pla-white-measured"

#: Built-in materials by name.
MATERIALS: Mapping[str, Material] = {
    "pla-white-measured": Material(
        name="pla-white-measured",
        albedo=PLA_WHITE_ALBEDO,
        bounces=0,
        curve=EncodedGammaCurve(a=PLA_WHITE_8BIT_SCALE / 255.0, gamma=PLA_WHITE_GAMMA),
        description=(
            "White PLA as calibrated by the method's authors: 8-bit camera gray "
            "195.6 * AO**0.09219, taken as sRGB-encoded; AO only (bounces 0)."
        ),
    ),
    "lambertian-0.87": Material(
        name="lambertian-0.87",
        albedo=PLA_WHITE_ALBEDO,
        bounces=None,
        curve=LinearCurve(a=PLA_WHITE_ALBEDO),
        description="Ideal matte material, albedo 0.87, converged bounces: gray = 0.87 * E.",
    ),
}


def get_material(name: str) -> Material:
    """The built-in material ``name``.

    Parameters
    ----------
    name : str
        One of :data:`MATERIALS`.

    Returns
    -------
    Material

    Raises
    ------
    ProfileError
        If no built-in material has that name; the message lists those that do.
    """
    if not isinstance(name, str) or name not in MATERIALS:
        raise ProfileError(
            f"unknown material {name!r}; built-in materials: {', '.join(MATERIALS)} "
            "(or load a profile file)"
        )
    return MATERIALS[name]
