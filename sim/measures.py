"""Image measures of a code: symbol contrast, threshold, modulation and their grades.

One definition for samples (simulated values at s x s points a module) and for pixels
(a rendered or photographed gray image with a known module grid), over the symbol area
only (quiet zone excluded), after ISO/IEC 15415 and the paper:

- symbol contrast SC = mean of the :data:`SC_FRACTION` (10 %) lightest values - mean of
  the 10 % darkest;
- global threshold GT = midpoint of the lightest and the darkest module mean;
- modulation of a module MOD = 2 |R - GT| / SC, with R the module's Gaussian-weighted
  mean (sigma one sample pitch, centred on the module: the paper's Eq. 3);
- local threshold LT of a module (:func:`local_threshold`): the midpoint of the mean
  dark and the mean light module of its neighbourhood (:data:`LOCAL_WINDOW_MODULES`
  modules a side), as a decoder's local binarizer sees it. Shadow codes need it: the
  black of a pocket depends on the blob it belongs to (an isolated pocket is darker
  than a large one, a finder centre lightest), so one global midpoint puts the blacks
  of large blobs on the light side while every decoder reads them dark.

Grades are letters A-F with the ISO numeric value beside them (A = 4 ... F = 0,
:func:`numeric_grade`, :func:`letter_grade`).

The measures do not care how gray is encoded: pass linear reflectance for ISO/IEC 15415
grades, sRGB-encoded gray for the paper's camera-gray targets. Values are floats
(unsigned-integer images are refused: an 8-bit image would give SC in units of 255;
convert it with ``sim.color.from_uint8_srgb`` or divide by 255).

Pixel coordinates: pixel (row r, column c) covers [c, c + 1) x [r, r + 1) in (x, y),
so its centre is at (c + 0.5, r + 0.5); a grid origin (x, y) = (40, 40) with 10 px
modules puts module (0, 0) on rows and columns 40 to 49.

Examples
--------
>>> import numpy as np
>>> means = np.array([[0.1, 0.9], [0.9, 0.35]])
>>> m = measure_symbol(means, means)
>>> round(m.sc, 6), round(m.threshold, 6), round(m.min_modulation, 6), m.grade
(0.8, 0.5, 0.375, 'C')
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sim.errors import InputError
from sim.checks import check_positive_int

__all__ = [
    "SC_FRACTION",
    "SAMPLES_PER_MODULE",
    "SIGMA_SAMPLES",
    "SC_GRADES",
    "MODULATION_GRADES",
    "GRADE_TOLERANCE",
    "gaussian_module_weights",
    "module_means_from_samples",
    "module_means_from_image",
    "symbol_pixels",
    "symbol_contrast",
    "global_threshold",
    "local_threshold",
    "LOCAL_WINDOW_MODULES",
    "LOCAL_THRESHOLD_ITERATIONS",
    "GRADE_LETTERS",
    "grade_value",
    "numeric_grade",
    "letter_grade",
    "modulation",
    "grade_symbol_contrast",
    "grade_modulation",
    "SymbolMeasures",
    "measure_symbol",
    "measure_samples",
    "measure_image",
]

#: Fraction of the lightest and of the darkest values averaged for symbol contrast.
SC_FRACTION = 0.10
#: Samples along each side of a module (the paper's 5 x 5); sets the sample pitch.
SAMPLES_PER_MODULE = 5
#: Sigma of the Gaussian module weights, in sample pitches (the paper's Eq. 3: one).
SIGMA_SAMPLES = 1.0
#: ISO/IEC 15415 symbol contrast grades: (grade, lowest SC), best first; below all: F.
SC_GRADES = (("A", 0.70), ("B", 0.55), ("C", 0.40), ("D", 0.20))
#: ISO/IEC 15415 modulation grades: (grade, lowest modulation), best first; else F.
MODULATION_GRADES = (("A", 0.50), ("B", 0.40), ("C", 0.30), ("D", 0.20))
#: A value this far below a grade boundary still earns the grade (float rounding).
GRADE_TOLERANCE = 1e-9
#: Grade letters best first; ISO numeric grade 4 (A) to 0 (F).
GRADE_LETTERS = ("A", "B", "C", "D", "F")
#: Side (modules) of the neighbourhood of the local threshold (zxing-cpp's binarizer
#: averages 5 x 5 blocks; 7 keeps a finder's 3 x 3 centre and its rings in one window).
LOCAL_WINDOW_MODULES = 7
#: Refinements of the local threshold from the window mean to the dark/light midpoint.
LOCAL_THRESHOLD_ITERATIONS = 2


def _as_values(values: ArrayLike, name: str, min_ndim: int = 0) -> np.ndarray:
    """Return ``values`` as finite float64 with at least one element."""
    arr = np.asarray(values)
    if arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.unsignedinteger):
        # An 8-bit image would give SC in units of 255 and every grade an A.
        raise InputError(
            f"{name} must be float gray in [0, 1], got dtype {arr.dtype}; convert 8-bit "
            "images with sim.color.from_uint8_srgb (linear) or divide by 255 (encoded)"
        )
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.signedinteger)):
        raise InputError(f"{name} must be a real float array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if arr.ndim < min_ndim:
        raise InputError(f"{name} must have at least {min_ndim} dimensions, got shape {arr.shape}")
    if arr.size == 0:
        raise InputError(f"{name} is empty; pass at least one value (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains nan or inf values")
    return arr


def _check_sigma(sigma_samples: float) -> float:
    """Return ``sigma_samples`` as a finite float > 0."""
    sigma = float(sigma_samples)
    if not np.isfinite(sigma) or sigma <= 0:
        raise InputError(f"sigma_samples must be a finite number > 0, got {sigma_samples!r}")
    return sigma


def gaussian_module_weights(
    rows: int, cols: int | None = None, sigma_samples: float = SIGMA_SAMPLES
) -> np.ndarray:
    """Normalised Gaussian weights of a module's ``rows x cols`` samples.

    Samples sit at the centres of a regular ``rows x cols`` grid over the module; the
    weights fall off with the distance to the module centre, sigma ``sigma_samples``
    sample pitches, and sum to 1.

    Parameters
    ----------
    rows, cols : int >= 1
        Samples along each side (``cols`` defaults to ``rows``).
    sigma_samples : float > 0
        Sigma in sample pitches.

    Returns
    -------
    (rows, cols) float64, sums to 1

    Examples
    --------
    >>> w = gaussian_module_weights(3)
    >>> round(float(w[1, 1] / w[0, 1]), 6)  # one pitch away: exp(-1/2)
    1.648721
    """
    rows = check_positive_int(rows, "rows")
    cols = rows if cols is None else check_positive_int(cols, "cols")
    sigma = _check_sigma(sigma_samples)
    wy = np.exp(-0.5 * ((np.arange(rows) - (rows - 1) / 2) / sigma) ** 2)
    wx = np.exp(-0.5 * ((np.arange(cols) - (cols - 1) / 2) / sigma) ** 2)
    w = np.outer(wy, wx)
    return w / w.sum()


def module_means_from_samples(
    samples: ArrayLike, sigma_samples: float = SIGMA_SAMPLES
) -> np.ndarray:
    """Gaussian-weighted mean R of each module from its s x t samples.

    Parameters
    ----------
    samples : (..., s, t) float, gray
        ``s x t`` sample values a module, on a regular grid over the module (row-major,
        e.g. (h, w, 5, 5) for an h x w symbol); at least 3 dimensions.
    sigma_samples : float > 0
        Sigma of the weights in sample pitches (default one).

    Returns
    -------
    (...) float64
        One mean per module, e.g. (h, w).

    Raises
    ------
    InputError
        If ``samples`` has fewer than 3 dimensions, is empty, of unsigned dtype, or has
        nan or inf values.
    """
    arr = _as_values(samples, "samples", min_ndim=3)
    weights = gaussian_module_weights(arr.shape[-2], arr.shape[-1], sigma_samples)
    return np.einsum("...ij,ij->...", arr, weights)


def _grid_axis_weights(
    n_modules: int, n_pixels: int, origin: float, module_px: float, sigma_px: float, axis: str
) -> np.ndarray:
    """(n_modules, n_pixels) normalised Gaussian weights along one image axis."""
    centres_px = np.arange(n_pixels) + 0.5
    starts = origin + module_px * np.arange(n_modules)
    inside = (centres_px[None, :] >= starts[:, None]) & (
        centres_px[None, :] < starts[:, None] + module_px
    )
    if not np.all(inside.any(axis=1)):
        raise InputError(
            f"some modules hold no pixel centre along {axis} (module_px {module_px:g}); "
            "render or photograph the code with modules of at least 1 px"
        )
    d = (centres_px[None, :] - (starts[:, None] + module_px / 2)) / sigma_px
    w = np.where(inside, np.exp(-0.5 * d**2), 0.0)
    return w / w.sum(axis=1, keepdims=True)


def _check_grid(
    image: np.ndarray, origin_px: ArrayLike, module_px: float, shape: tuple[int, int]
) -> tuple[float, float, float, int, int]:
    """Validate a module grid against an (H, W) image; return x0, y0, module_px, h, w."""
    if image.ndim != 2:
        raise InputError(
            f"image must be a gray image of shape (H, W), got {image.shape}; reduce RGB "
            "images first (sim.color.luminance on linear R, G, B)"
        )
    origin = np.asarray(origin_px, dtype=np.float64)
    if origin.shape != (2,) or not np.all(np.isfinite(origin)):
        raise InputError(f"origin_px must be two finite numbers (x, y), got {origin_px!r}")
    module = float(module_px)
    if not np.isfinite(module) or module <= 0:
        raise InputError(f"module_px must be a finite number > 0, got {module_px!r}")
    if len(tuple(shape)) != 2:
        raise InputError(f"shape must be (h, w) modules, got {shape!r}")
    h = check_positive_int(shape[0], "shape[0] (module rows)")
    w = check_positive_int(shape[1], "shape[1] (module columns)")
    x0, y0 = float(origin[0]), float(origin[1])
    H, W = image.shape
    tol = 1e-9 * max(H, W)
    if x0 < -tol or y0 < -tol or x0 + w * module > W + tol or y0 + h * module > H + tol:
        raise InputError(
            f"the module grid [{x0:g}, {x0 + w * module:g}] x [{y0:g}, {y0 + h * module:g}] "
            f"(x, y) leaves the {W} x {H} image; check origin_px (x, y), module_px and shape"
        )
    return x0, y0, module, h, w


def module_means_from_image(
    image: ArrayLike,
    origin_px: ArrayLike,
    module_px: float,
    shape: tuple[int, int],
    *,
    samples_per_module: int = SAMPLES_PER_MODULE,
    sigma_samples: float = SIGMA_SAMPLES,
) -> np.ndarray:
    """Gaussian-weighted mean R of each module of a gray image with a known grid.

    Every pixel whose centre lies in a module is weighted by a Gaussian of its distance
    to the module centre, sigma one sample pitch of an ``s x s`` sampling
    (``module_px / samples_per_module * sigma_samples``): the same weights
    :func:`module_means_from_samples` gives its samples.

    Parameters
    ----------
    image : (H, W) float, gray
        One channel (linear or encoded, as the measure wants); rows top to bottom.
    origin_px : (2,) float, px
        (x, y) = (column, row) of the top-left corner of the symbol, quiet zone
        excluded, in pixel-edge coordinates (pixel (r, c) spans [c, c+1) x [r, r+1)).
    module_px : float > 0, px
        Module size (fractions allowed); the grid is axis-aligned.
    shape : (int, int)
        (h, w): module rows and columns of the symbol.
    samples_per_module : int >= 1
        s, the samples a module side of the sampling whose pitch sets sigma.
    sigma_samples : float > 0
        Sigma in sample pitches.

    Returns
    -------
    (h, w) float64

    Raises
    ------
    InputError
        If the image is not (H, W) float and finite, or the grid leaves the image or
        has modules without a pixel.
    """
    arr = _as_values(image, "image")
    x0, y0, module, h, w = _check_grid(arr, origin_px, module_px, shape)
    s = check_positive_int(samples_per_module, "samples_per_module")
    sigma_px = module / s * _check_sigma(sigma_samples)
    wy = _grid_axis_weights(h, arr.shape[0], y0, module, sigma_px, "y")
    wx = _grid_axis_weights(w, arr.shape[1], x0, module, sigma_px, "x")
    # The weights are separable, so the means are two small matrix products.
    return wy @ arr @ wx.T


def symbol_pixels(
    image: ArrayLike, origin_px: ArrayLike, module_px: float, shape: tuple[int, int]
) -> np.ndarray:
    """The pixels of the symbol area (quiet zone excluded), flattened.

    Parameters
    ----------
    image : (H, W) float, gray
    origin_px : (2,) float, px
        (x, y) of the symbol's top-left corner, as in :func:`module_means_from_image`.
    module_px : float > 0, px
    shape : (int, int)
        (h, w) modules.

    Returns
    -------
    (n,) float64
        The pixels whose centres lie in the symbol area, row by row.
    """
    arr = _as_values(image, "image")
    x0, y0, module, h, w = _check_grid(arr, origin_px, module_px, shape)
    cy = np.arange(arr.shape[0]) + 0.5
    cx = np.arange(arr.shape[1]) + 0.5
    rows = (cy >= y0) & (cy < y0 + h * module)
    cols = (cx >= x0) & (cx < x0 + w * module)
    out = arr[np.ix_(rows, cols)].ravel()
    if out.size == 0:
        raise InputError("the symbol area holds no pixel centre; check origin_px and module_px")
    return out


def symbol_contrast(values: ArrayLike, fraction: float = SC_FRACTION) -> float:
    """Symbol contrast: mean of the lightest ``fraction`` minus mean of the darkest.

    Each tail holds ``max(1, round(fraction * n))`` of the n values.

    Parameters
    ----------
    values : (...) float, gray
        Samples or pixels of the symbol area (quiet zone excluded); flattened.
    fraction : float in (0, 0.5]
        Share of the values in each tail (ISO/IEC 15415: 10 %).

    Returns
    -------
    float >= 0, in the units of ``values``

    Raises
    ------
    InputError
        If ``values`` is empty, of unsigned dtype or not finite, or ``fraction`` is out
        of range.

    Examples
    --------
    >>> round(symbol_contrast(np.linspace(0.0, 1.0, 11)), 6)  # 1 value a tail: 1 - 0
    1.0
    """
    arr = _as_values(values, "values").ravel()
    frac = float(fraction)
    if not (0.0 < frac <= 0.5):
        raise InputError(f"fraction must lie in (0, 0.5], got {fraction!r}")
    n = arr.size
    k = max(1, int(round(frac * n)))
    if k >= n:
        ordered = np.sort(arr)
        dark, light = ordered[:k], ordered[n - k :]
    else:
        part = np.partition(arr, (k - 1, n - k))
        dark, light = part[:k], part[n - k :]
    return float(light.mean() - dark.mean())


def global_threshold(module_means: ArrayLike) -> float:
    """Global threshold GT: midpoint of the lightest and the darkest module mean.

    Parameters
    ----------
    module_means : (...) float
        Module means R (e.g. (h, w) from :func:`module_means_from_samples`).

    Returns
    -------
    float

    Raises
    ------
    InputError
        If ``module_means`` is empty, of unsigned dtype or not finite.
    """
    arr = _as_values(module_means, "module_means")
    return float(0.5 * (arr.max() + arr.min()))


def local_threshold(
    module_means: ArrayLike,
    window: int = LOCAL_WINDOW_MODULES,
    iterations: int = LOCAL_THRESHOLD_ITERATIONS,
) -> np.ndarray:
    """Local threshold LT of each module: dark/light midpoint of its neighbourhood.

    Starts from the mean of the ``window x window`` modules around each module (edges
    repeated), then ``iterations`` times splits the window at the current threshold and
    takes the midpoint of the mean dark and the mean light module (an isodata step, so
    that a window mostly dark or mostly light does not pull the threshold to its side).
    A window whose modules all fall on one side keeps its previous threshold.

    Parameters
    ----------
    module_means : (h, w) float
        Module means R.
    window : int >= 1, modules
    iterations : int >= 0

    Returns
    -------
    (h, w) float64

    Examples
    --------
    >>> m = np.array([[0.2, 0.8, 0.8, 0.8, 0.8, 0.8]])  # one dark among five light
    >>> t = local_threshold(m, window=7)
    >>> bool(t[0, 0] > 0.45 and t[0, 0] < 0.55), bool((m < t)[0, 0]), int((m < t).sum())
    (True, True, 1)
    """
    from scipy.ndimage import uniform_filter

    arr = _as_values(module_means, "module_means", min_ndim=2)
    if arr.ndim != 2:
        raise InputError(f"module_means must have shape (h, w), got {arr.shape}")
    size = check_positive_int(window, "window")
    if int(iterations) < 0:
        raise InputError(f"iterations must be >= 0, got {iterations!r}")

    def box(x: np.ndarray) -> np.ndarray:
        return uniform_filter(x, size, mode="nearest")

    t = box(arr)
    for _ in range(int(iterations)):
        dark = arr < t
        share = box(dark.astype(np.float64))
        dark_sum, light_sum = box(np.where(dark, arr, 0.0)), box(np.where(dark, 0.0, arr))
        both = (share > 1e-9) & (share < 1.0 - 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            mid = 0.5 * (dark_sum / share + light_sum / (1.0 - share))
        t = np.where(both, mid, t)
    return t


def modulation(
    module_means: ArrayLike, sc: float | None = None, threshold: float | None = None
) -> np.ndarray:
    """Modulation of each module: MOD = 2 |R - GT| / SC.

    Parameters
    ----------
    module_means : (...) float
        Module means R.
    sc : float >= 0, optional
        Symbol contrast of the symbol's samples or pixels (:func:`symbol_contrast`);
        by default that of ``module_means``. With SC = 0 there is no contrast and every
        modulation is 0.
    threshold : float or (...) float, optional
        GT, or one threshold a module (e.g. :func:`local_threshold`); by default
        :func:`global_threshold` of ``module_means``.

    Returns
    -------
    (...) float64 >= 0
        Same shape as ``module_means``; may exceed 1 where a module is darker or lighter
        than the 10 % tails.

    Raises
    ------
    InputError
        If ``module_means`` is empty or not finite, or ``sc`` is negative or not finite.
    """
    arr = _as_values(module_means, "module_means")
    sc = symbol_contrast(arr) if sc is None else float(sc)
    if not np.isfinite(sc) or sc < 0:
        raise InputError(f"sc must be a finite number >= 0, got {sc!r}")
    gt = global_threshold(arr) if threshold is None else np.asarray(threshold, dtype=np.float64)
    if not np.all(np.isfinite(gt)):
        raise InputError(f"threshold must be finite, got {threshold!r}")
    if sc == 0.0:
        return np.zeros_like(arr)
    return 2.0 * np.abs(arr - gt) / sc


def grade_value(value: float, grades: tuple[tuple[str, float], ...]) -> str:
    """Letter of one value against (grade, lowest value) pairs, best first (F below all).

    Examples
    --------
    >>> grade_value(0.40, SC_GRADES), grade_value(0.399, SC_GRADES)
    ('C', 'D')
    """
    return str(_grade(value, grades, "value"))


def numeric_grade(letter: str) -> int:
    """ISO numeric grade of a letter: A 4, B 3, C 2, D 1, F 0."""
    if letter not in GRADE_LETTERS:
        raise InputError(f"grade must be one of {', '.join(GRADE_LETTERS)}, got {letter!r}")
    return 4 - GRADE_LETTERS.index(letter)


def letter_grade(numeric: float) -> str:
    """Letter of an ISO numeric grade: A >= 3.5, B >= 2.5, C >= 1.5, D >= 0.5, else F.

    Examples
    --------
    >>> letter_grade(4), letter_grade(2.5), letter_grade(0.4)
    ('A', 'B', 'F')
    """
    value = float(numeric)
    if not np.isfinite(value):
        raise InputError(f"numeric grade must be finite, got {numeric!r}")
    for k, letter in enumerate(GRADE_LETTERS[:-1]):
        if value >= 3.5 - k - GRADE_TOLERANCE:
            return letter
    return "F"


def _grade(value: ArrayLike, grades: tuple[tuple[str, float], ...], name: str) -> str | np.ndarray:
    """Letter grade of each value against (grade, lowest value) pairs, best first."""
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains nan or inf values; it cannot be graded")
    out = np.full(arr.shape, "F", dtype="<U1")
    for letter, lowest in reversed(grades):
        out[arr >= lowest - GRADE_TOLERANCE] = letter
    return str(out[()]) if out.ndim == 0 else out


def grade_symbol_contrast(sc: ArrayLike) -> str | np.ndarray:
    """ISO/IEC 15415 grade of symbol contrast: A >= 0.70, B >= 0.55, C >= 0.40, D >= 0.20, else F.

    Parameters
    ----------
    sc : float or (...) float, reflectance in [0, 1]

    Returns
    -------
    str for a scalar, (...) str array (``'<U1'``) otherwise

    Examples
    --------
    >>> grade_symbol_contrast(0.40), grade_symbol_contrast(0.399)
    ('C', 'D')
    """
    return _grade(sc, SC_GRADES, "sc")


def grade_modulation(mod: ArrayLike) -> str | np.ndarray:
    """ISO/IEC 15415 grade of modulation: A >= 0.50, B >= 0.40, C >= 0.30, D >= 0.20, else F.

    Parameters
    ----------
    mod : float or (...) float

    Returns
    -------
    str for a scalar, (...) str array (``'<U1'``) otherwise
    """
    return _grade(mod, MODULATION_GRADES, "mod")


@dataclass(frozen=True, eq=False)
class SymbolMeasures:
    """Measures of one symbol (see the module docstring for the definitions).

    Attributes
    ----------
    sc : float
        Symbol contrast of the samples or pixels.
    threshold : float
        Global threshold GT of the module means.
    module_means : (h, w) float64, read-only
        Module means R.
    modulation : (h, w) float64, read-only
        MOD of every module.
    min_modulation : float
        The lowest modulation (the symbol's modulation for grading).
    sc_grade, modulation_grade : str
        ISO/IEC 15415 letters of ``sc`` and ``min_modulation``.
    grade : str
        The worse of the two.
    """

    sc: float
    threshold: float
    module_means: np.ndarray
    modulation: np.ndarray
    min_modulation: float
    sc_grade: str
    modulation_grade: str
    grade: str


def measure_symbol(module_means: ArrayLike, values: ArrayLike) -> SymbolMeasures:
    """SC, threshold, modulation and grades of a symbol.

    Parameters
    ----------
    module_means : (h, w) float
        Module means R (:func:`module_means_from_samples` / :func:`module_means_from_image`).
    values : (...) float
        All samples or pixels of the symbol area (quiet zone excluded) for SC.

    Returns
    -------
    SymbolMeasures
    """
    means = _as_values(module_means, "module_means").copy()
    sc = symbol_contrast(values)
    gt = global_threshold(means)
    mod = modulation(means, sc=sc, threshold=gt)
    means.setflags(write=False)
    mod.setflags(write=False)
    min_mod = float(mod.min())
    sc_grade = grade_symbol_contrast(sc)
    mod_grade = grade_modulation(min_mod)
    return SymbolMeasures(
        sc=sc,
        threshold=gt,
        module_means=means,
        modulation=mod,
        min_modulation=min_mod,
        sc_grade=sc_grade,
        modulation_grade=mod_grade,
        grade=max(sc_grade, mod_grade),  # letters: later is worse
    )


def measure_samples(samples: ArrayLike, sigma_samples: float = SIGMA_SAMPLES) -> SymbolMeasures:
    """:func:`measure_symbol` of (h, w, s, s) samples (the symbol area only).

    Parameters
    ----------
    samples : (h, w, s, t) float, gray
    sigma_samples : float > 0

    Returns
    -------
    SymbolMeasures
    """
    arr = _as_values(samples, "samples")
    if arr.ndim != 4:
        raise InputError(f"samples must have shape (h, w, s, t), got {arr.shape}")
    return measure_symbol(module_means_from_samples(arr, sigma_samples), arr)


def measure_image(
    image: ArrayLike,
    origin_px: ArrayLike,
    module_px: float,
    shape: tuple[int, int],
    *,
    samples_per_module: int = SAMPLES_PER_MODULE,
    sigma_samples: float = SIGMA_SAMPLES,
) -> SymbolMeasures:
    """:func:`measure_symbol` of a gray image with a known module grid.

    Parameters are those of :func:`module_means_from_image`; SC is taken over
    :func:`symbol_pixels`.

    Returns
    -------
    SymbolMeasures
    """
    means = module_means_from_image(
        image,
        origin_px,
        module_px,
        shape,
        samples_per_module=samples_per_module,
        sigma_samples=sigma_samples,
    )
    return measure_symbol(means, symbol_pixels(image, origin_px, module_px, shape))
