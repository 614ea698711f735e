"""Named readability targets: what the simulated gray of a carved code must reach.

A target judges per-module grays of one symbol (DESIGN.md, Conventions):

- ``paper`` (the default), on camera-encoded gray (the sRGB encoding of linear gray, as
  the paper measured photos): every black function-pattern module's mean at most
  ``white - 0.2``, every black data/EC module's mean at most ``white - 0.12``, and
  SC >= 0.2. ``white`` is the white level of the symbol: the mean of the 10 % lightest
  sample values (the light tail of SC, so a curved, partly occluded surface sets its
  own white).
- ``iso-c``, on linear reflectance as ISO/IEC 15415 measures: SC >= 0.40 and every
  module's modulation MOD = 2 |R - GT| / SC >= 0.30 on the right side of the global
  threshold GT (black modules below it, white modules above): grade C on those two.

A camera blurs what it sees: ``sc_blur_samples`` takes SC after a Gaussian blur of the
sample image (sigma in sample pitches, the symbol bordered by its white level as by a
quiet zone), as a blurred render or photo is measured; module means are already
Gaussian-weighted and stay on the samples.

Module means are the Gaussian-weighted means of :func:`sim.measures.module_means_from_samples`
(sigma one sample pitch); white (uncarved) modules are judged only where the target
says so (``iso-c``). :func:`evaluate_target` returns a :class:`TargetCheck`, a result
(false-valued when the target is not met), never an exception for a failing code.

Examples
--------
>>> import numpy as np
>>> gray = np.full((2, 2, 3, 3), 0.8)
>>> gray[0, 0] = 0.2                       # one dark module
>>> matrix = np.array([[True, False], [False, False]])
>>> check = evaluate_target(gray, matrix, np.zeros((2, 2), bool), "iso-c")
>>> bool(check), round(check.sc, 3)
(True, 0.6)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from numpy.typing import ArrayLike

from sim.color import srgb_encode
from sim.errors import InputError
from sim.measures import SC_FRACTION, module_means_from_samples, symbol_contrast
from sim.checks import validate_method

__all__ = [
    "DEFAULT_TARGET",
    "READ_TARGET",
    "ENCODINGS",
    "FLOOR_SHAPES",
    "TARGETS",
    "CONDITIONED_TARGETS",
    "Target",
    "TargetCheck",
    "get_target",
    "to_target_units",
    "blurred_samples",
    "evaluate_target",
    "worst_check",
]

#: Target used when none is named: the paper's, on camera-encoded gray.
DEFAULT_TARGET = "paper"
#: Target of ``shadowqr carve`` and the demo when none is named: readable in a room.
READ_TARGET = "room"
#: The ``room`` target's rules under each lighting of its conditions (camera-encoded gray):
#: the paper's drops, a little more for data modules and SC against sensor noise and JPEG;
#: the decoders in the loop ask for more where a view needs it (:mod:`carve.room`).
#: (A function drop of 0.26, three check seeds on the bench's bunny, block and plate: one or two
#: views of 72 more on each, within the seed spread, for 0.3-0.4 mm more depth.)
ROOM_FUNCTION_DROP = 0.20
ROOM_DATA_DROP = 0.14
ROOM_MIN_SC = 0.22
#: The ``room`` target judges a black module not by its centre-weighted mean but by the
#: gray that 80% of its samples are darker than (data modules) or by its lightest sample
#: (function patterns): decoders binarize every pixel, so a pocket dark at its centre whose
#: edges glow reads as a dot, a finder ring as a thin line and a finder's centre as too
#: small a blob, and the pattern finders miss them. (The bunny's room carve, lambertian-0.87:
#: the mean rule read 12 of 24 views at 2.02 mm; 0.8 and 0.8 18 at 1.95 mm; 0.8 and 1 20 at
#: 2.23 mm; 1 and 1 17 at 2.85 mm. Function modules at 0.9, six check seeds on the bench's
#: bunny, block and plate: 9% shallower on all three, 3% fewer views read.)
ROOM_DATA_QUANTILE = 0.8
ROOM_FUNCTION_QUANTILE = 1.0
#: How a target reads gray: ``srgb`` = sRGB-encoded (camera gray), ``linear`` = reflectance.
ENCODINGS = ("srgb", "linear")
#: Pocket floors: ``flat`` (the paper's square pockets) and ``sloped``
#: (:class:`carve.pockets.SlopedFloors`); each target names its own.
FLOOR_SHAPES = ("flat", "sloped")


@dataclass(frozen=True)
class Target:
    """A named readability target.

    Attributes
    ----------
    name : str
    encoding : {'srgb', 'linear'}
        Gray the target is measured on.
    function_drop : float or None
        Black function-pattern modules must be at most ``white - function_drop``
        (target units); None: no such rule.
    data_drop : float or None
        The same for black data/EC modules.
    min_sc : float
        Least symbol contrast of the samples (target units).
    min_modulation : float or None
        Least modulation of every module, on the right side of GT; None: no such rule.
    description : str
    floors : {'flat', 'sloped'}
        The pocket floors carved for it unless asked otherwise (:data:`FLOOR_SHAPES`).
    data_quantile : float in (0, 1] or None
        What of a black data module ``data_drop`` judges: None, its Gaussian-weighted mean
        (the paper's); ``q``, the ``q``-quantile of its samples (1: its lightest sample).
    function_quantile : float in (0, 1] or None
        The same for black function-pattern modules and ``function_drop``.
    """

    name: str
    encoding: str
    function_drop: float | None
    data_drop: float | None
    min_sc: float
    min_modulation: float | None
    description: str = ""
    floors: str = "flat"
    data_quantile: float | None = None
    function_quantile: float | None = None

    def __post_init__(self) -> None:
        validate_method(self.encoding, ENCODINGS, "target encoding")
        for field_name in ("data_quantile", "function_quantile"):
            q = getattr(self, field_name)
            if q is not None and not (np.isfinite(q) and 0 < q <= 1):
                raise InputError(f"target {field_name} must be None or in (0, 1], got {q!r}")
        validate_method(self.floors, FLOOR_SHAPES, "target floors")
        for field_name in ("function_drop", "data_drop", "min_modulation"):
            value = getattr(self, field_name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise InputError(f"target {field_name} must be None or a number >= 0, got {value!r}")
        if not (np.isfinite(self.min_sc) and self.min_sc >= 0):
            raise InputError(f"target min_sc must be a number >= 0, got {self.min_sc!r}")


#: The built-in targets by name.
TARGETS: Mapping[str, Target] = {
    "paper": Target(
        name="paper",
        encoding="srgb",
        function_drop=0.20,
        data_drop=0.12,
        min_sc=0.20,
        min_modulation=None,
        description=(
            "The paper's Eq. 7-9 on camera-encoded gray: black function modules <= white - 0.2, "
            "black data modules <= white - 0.12, SC >= 0.2."
        ),
    ),
    "iso-c": Target(
        name="iso-c",
        encoding="linear",
        function_drop=None,
        data_drop=None,
        min_sc=0.40,
        min_modulation=0.30,
        description="ISO/IEC 15415 grade C on linear reflectance: SC >= 0.40, every module's MOD >= 0.30.",
    ),
    "room": Target(
        name="room",
        encoding="srgb",
        function_drop=ROOM_FUNCTION_DROP,
        data_drop=ROOM_DATA_DROP,
        min_sc=ROOM_MIN_SC,
        min_modulation=None,
        description=(
            "Readable in a room: the paper's rules with margins for sensor noise and JPEG (black function "
            f"modules <= white - {ROOM_FUNCTION_DROP:g}, data modules <= white - {ROOM_DATA_DROP:g}, "
            f"SC >= {ROOM_MIN_SC:g}, camera-encoded gray), a black data module judged by the gray "
            f"{ROOM_DATA_QUANTILE:.0%} of its samples are darker than and a function module by its lightest "
            "sample, under every lighting and camera of the viewing conditions (the worst, not the average), "
            "then views decoded in the loop and confirmed on path renders; sloped pocket floors."
        ),
        floors="sloped",
        data_quantile=ROOM_DATA_QUANTILE,
        function_quantile=ROOM_FUNCTION_QUANTILE,
    ),
}
#: Targets judged under viewing conditions (lamps, cameras) rather than the uniform sky alone.
CONDITIONED_TARGETS = ("room",)


def get_target(target: str | Target) -> Target:
    """The :class:`Target` named ``target`` (a Target is returned as it is).

    Raises
    ------
    InputError
        Unknown name; the message lists the built-in targets.
    """
    if isinstance(target, Target):
        return target
    if not isinstance(target, str):
        raise InputError(f"target must be a name ({', '.join(TARGETS)}) or a Target, got {type(target).__name__}")
    return TARGETS[validate_method(target, TARGETS, "target")]


def to_target_units(gray: ArrayLike, target: str | Target) -> np.ndarray:
    """Linear gray in the units a target is measured on.

    Parameters
    ----------
    gray : (...) float, linear gray (clipped to [0, 1] first)
    target : str or Target

    Returns
    -------
    (...) float64: sRGB-encoded for ``srgb`` targets, linear otherwise.
    """
    t = get_target(target)
    arr = np.clip(np.asarray(gray, dtype=np.float64), 0.0, 1.0)
    return np.asarray(srgb_encode(arr), dtype=np.float64) if t.encoding == "srgb" else arr


@dataclass(frozen=True, eq=False)
class TargetCheck:
    """How one symbol's simulated grays fare against a target (false-valued when not met).

    Attributes
    ----------
    target : Target
    values : (n, n, s, s) float, target units
        The sample values judged (sRGB-encoded or linear, as the target says).
    module_means : (n, n) float, target units
        The value each module is judged on: its Gaussian-weighted mean R, or for a black
        module of a target with a ``data_quantile`` / ``function_quantile`` that quantile
        of its samples.
    white : float, target units
        White level: mean of the ``SC_FRACTION`` lightest values.
    sc : float, target units
        Symbol contrast of the values.
    threshold : float, target units
        Global threshold GT (midpoint of the lightest and darkest Gaussian-weighted module mean).
    modulation : (n, n) float
        MOD of every module (of its Gaussian-weighted mean).
    goal : (n, n) float, target units
        Largest mean a black module may have (nan for white modules).
    floor : (n, n) float, target units
        Smallest mean a white module may have (-inf where the target sets none; nan for black).
    module_ok : (n, n) bool
        The module meets its rule.
    sc_ok : bool
    """

    target: Target
    values: np.ndarray
    module_means: np.ndarray
    white: float
    sc: float
    threshold: float
    modulation: np.ndarray
    goal: np.ndarray
    floor: np.ndarray
    module_ok: np.ndarray
    sc_ok: bool

    @property
    def meets(self) -> bool:
        """SC and every module meet the target."""
        return bool(self.sc_ok and self.module_ok.all())

    def __bool__(self) -> bool:
        return self.meets

    @property
    def failing(self) -> np.ndarray:
        """(k, 2) int: (row, column) of the modules that miss their rule."""
        return np.argwhere(~self.module_ok)

    @property
    def margin(self) -> np.ndarray:
        """(n, n) float, target units: ``goal - mean`` for black modules, ``mean - floor`` for
        white ones; >= 0 where the module passes (inf for a white module without a rule)."""
        with np.errstate(invalid="ignore"):
            return np.where(np.isnan(self.goal), self.module_means - self.floor, self.goal - self.module_means)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def blurred_samples(values: ArrayLike, sigma_samples: float, border: float) -> np.ndarray:
    """Per-sample values after a Gaussian blur of the symbol's sample image.

    Parameters
    ----------
    values : (n, n, s, s) float, linear gray
        Sample values [row, column, sub-row, sub-column] (blur linear light, then encode).
    sigma_samples : float >= 0
        Blur sigma in sample pitches (0 returns a copy).
    border : float
        Value around the symbol (its quiet zone) while blurring.

    Returns
    -------
    (n, n, s, s) float64
    """
    from scipy.ndimage import gaussian_filter

    v = np.asarray(values, dtype=np.float64)
    sigma = float(sigma_samples)
    if not (np.isfinite(sigma) and sigma >= 0):
        raise InputError(f"sc_blur_samples must be a number >= 0 (sample pitches), got {sigma_samples!r}")
    if sigma == 0:
        return v.copy()
    n, _, s, _ = v.shape
    img = v.transpose(0, 2, 1, 3).reshape(n * s, n * s)
    pad = int(np.ceil(4.0 * sigma))
    img = gaussian_filter(np.pad(img, pad, constant_values=float(border)), sigma, mode="nearest")[pad:-pad, pad:-pad]
    return img.reshape(n, s, n, s).transpose(0, 2, 1, 3)


def evaluate_target(
    gray: ArrayLike,
    matrix: ArrayLike,
    function_mask: ArrayLike,
    target: str | Target = DEFAULT_TARGET,
    *,
    sc_blur_samples: float = 0.0,
    goal_offset: ArrayLike | None = None,
    judged_samples: ArrayLike | None = None,
) -> TargetCheck:
    """Judge per-sample linear grays of a symbol against a named target.

    Parameters
    ----------
    gray : (n, n, s, s) float, linear gray in [0, 1]
        Simulated (or measured) gray at ``s x s`` samples of every symbol module (quiet
        zone excluded), indexed [row, column, sub-row, sub-column].
    matrix : (n, n) bool
        True for modules meant to read black (carved).
    function_mask : (n, n) bool
        True for finder, separator, timing, alignment, format and version modules.
    target : str or Target
        ``'paper'`` or ``'iso-c'`` (:data:`TARGETS`).
    sc_blur_samples : float >= 0
        SC (and the modulation's SC) are taken after a Gaussian blur of this sigma (sample
        pitches) of the sample image: the camera's blur when the samples predict a blurred
        render or photo (:func:`blurred_samples`). 0: on the samples as they are.
    goal_offset : (n, n) float >= 0, target units, optional
        Black modules must reach this much below the target's goal as well (a margin the
        decoders asked for: :mod:`carve.room`).
    judged_samples : (n, n, s, s) bool, optional
        The samples a black module's quantile rule (``data_quantile``, ``function_quantile``)
        is taken over: those over its pocket (:meth:`carve.pockets.SlopedFloors.pocket_samples`
        leaves out the surface beside an inset blob's opening). None: all of them.

    Returns
    -------
    TargetCheck
        True-valued when the target is met.

    Raises
    ------
    InputError
        Shapes that do not match, non-finite gray, or an unknown target.
    """
    t = get_target(target)
    g = np.asarray(gray, dtype=np.float64)
    if g.ndim != 4 or g.shape[0] != g.shape[1] or g.size == 0:
        raise InputError(f"gray must have shape (n, n, s, s), got {g.shape}")
    if not np.all(np.isfinite(g)):
        raise InputError("gray contains nan or inf values")
    black = np.asarray(matrix, dtype=bool)
    func = np.asarray(function_mask, dtype=bool)
    if black.shape != g.shape[:2] or func.shape != g.shape[:2]:
        raise InputError(
            f"matrix {black.shape} and function_mask {func.shape} must match the (n, n) of gray {g.shape}"
        )
    values = to_target_units(g, t)
    means = module_means_from_samples(values)
    gt = float(0.5 * (means.max() + means.min()))
    judged = means
    partial = None
    if judged_samples is not None:
        keep = np.asarray(judged_samples, dtype=bool)
        if keep.shape != g.shape:
            raise InputError(f"judged_samples must have the shape {g.shape} of gray, got {keep.shape}")
        keep = keep | ~keep.any(axis=(2, 3), keepdims=True)  # a module with none judged keeps all
        partial = np.nonzero(~keep.all(axis=(2, 3)))
    for q, kind in ((t.data_quantile, ~func), (t.function_quantile, func)):
        if q is not None:
            quantile = np.quantile(values, q, axis=(2, 3))
            if partial is not None and len(partial[0]):
                quantile[partial] = [np.quantile(v[k], q) for v, k in zip(values[partial], keep[partial])]
            judged = np.where(black & kind, quantile, judged)
    flat = values.ravel()
    k = max(1, int(round(SC_FRACTION * flat.size)))
    white = float(np.partition(flat, flat.size - k)[flat.size - k :].mean())
    # the camera blurs linear light; its image is then encoded as the target reads it
    g_flat = np.clip(g, 0.0, 1.0).ravel()
    white_lin = float(np.partition(g_flat, g_flat.size - k)[g_flat.size - k :].mean())
    sc = symbol_contrast(to_target_units(blurred_samples(g, sc_blur_samples, white_lin), t))
    mod = 2.0 * np.abs(means - gt) / sc if sc > 0 else np.zeros_like(means)

    goal = np.full(means.shape, np.inf)
    floor = np.full(means.shape, -np.inf)
    if t.function_drop is not None:
        goal = np.where(func, np.minimum(goal, white - t.function_drop), goal)
    if t.data_drop is not None:
        goal = np.where(~func, np.minimum(goal, white - t.data_drop), goal)
    if t.min_modulation is not None:
        half = 0.5 * t.min_modulation * sc
        goal = np.minimum(goal, gt - half)
        floor = np.maximum(floor, gt + half)
    if goal_offset is not None:
        offset = np.asarray(goal_offset, dtype=np.float64)
        if offset.shape != means.shape or not np.all(np.isfinite(offset)):
            raise InputError(f"goal_offset must be a finite {means.shape} array, got {offset.shape}")
        goal = goal - offset
    goal = np.where(black, goal, np.nan)
    floor = np.where(black, np.nan, floor)
    module_ok = np.where(black, judged <= goal, judged >= floor)
    return TargetCheck(
        target=t,
        values=_frozen(values),
        module_means=_frozen(judged),
        white=white,
        sc=float(sc),
        threshold=gt,
        modulation=_frozen(mod),
        goal=_frozen(goal),
        floor=_frozen(floor),
        module_ok=_frozen(module_ok),
        sc_ok=bool(sc >= t.min_sc - 1e-12),
    )


def worst_check(checks) -> TargetCheck:
    """One check that holds only where every one of ``checks`` holds (the same symbol seen
    under several lightings or cameras): each module as under the check where its margin
    is least, SC the least SC.

    Parameters
    ----------
    checks : sequence of TargetCheck, at least one, of one target and symbol size

    Returns
    -------
    TargetCheck
        ``meets`` exactly when every check meets; ``values``, ``white`` and ``threshold``
        those of the check with the least SC.
    """
    checks = tuple(checks)
    if not checks:
        raise InputError("worst_check needs at least one TargetCheck")
    if len(checks) == 1:
        return checks[0]
    margins = np.stack([np.where(np.isfinite(c.margin), c.margin, np.inf) for c in checks])
    pick = np.argmin(margins, axis=0)

    def per_module(name: str) -> np.ndarray:
        stack = np.stack([getattr(c, name) for c in checks])
        return _frozen(np.take_along_axis(stack, pick[None], axis=0)[0])

    low = min(checks, key=lambda c: c.sc)
    return TargetCheck(
        target=checks[0].target,
        values=low.values,
        module_means=per_module("module_means"),
        white=low.white,
        sc=low.sc,
        threshold=low.threshold,
        modulation=per_module("modulation"),
        goal=per_module("goal"),
        floor=per_module("floor"),
        module_ok=_frozen(np.all(np.stack([c.module_ok for c in checks]), axis=0)),
        sc_ok=all(c.sc_ok for c in checks),
    )
