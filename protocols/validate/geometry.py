"""Where the modules are: version and corners from the function patterns, and a local module grid.

The symbol is first located as one homography (:func:`estimate_version`,
:func:`refine_corners`: every known function module sampled through it). Codes on
curved surfaces, bent paper or warped by the lens are not one homography: the grid
drifts by a module or more across a large symbol. :func:`fit_module_grid` follows the
symbol piece by piece, as a decoder follows its finder, timing and alignment patterns:
patches of :data:`GRID_PATCH_MODULES` modules (the known function patterns, and the
modules as read elsewhere) are matched against the image within half a module, and a
smooth polynomial displacement of the module coordinates (:class:`ModuleGrid`) is fitted
to their shifts, outliers left out. Its departure from the best single homography is
ISO/IEC 15415 grid non-uniformity; its pitch along the two axes gives axial
non-uniformity.

Coordinates: symbol module coordinates (x = column, y = row) span [0, n]; image pixel
coordinates are pixel-edge coordinates (:mod:`sim.warp`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Iterable

import numpy as np

from carve.qr import MAX_VERSION, MIN_VERSION, function_pattern_mask
from protocols.validate.codewords import format_reference
from sim.measures import module_means_from_image
from sim.warp import apply_homography, homography_from_points, sample_bilinear

__all__ = [
    "RECTIFIED_MODULE_PX",
    "RECTIFIED_QUIET_ZONE",
    "MIN_MODULE_PX",
    "REFINE_STEP_MODULES",
    "REFINE_MAX_EVALUATIONS",
    "MIN_PATTERN_CORRELATION",
    "GRID_PATCH_MODULES",
    "GRID_PATCH_STEP_MODULES",
    "GRID_SEARCH_MODULES",
    "GRID_MIN_PATCH_SCORE",
    "GRID_ITERATIONS",
    "ModuleGrid",
    "symbol_homography",
    "estimate_version",
    "refine_corners",
    "pattern_correlation",
    "known_function_modules",
    "fit_module_grid",
    "rectify_symbol",
    "axial_nonuniformity",
    "grid_nonuniformity",
]

#: Rectified image for measuring: pixels per module and quiet zone (modules) kept around.
RECTIFIED_MODULE_PX = 8
RECTIFIED_QUIET_ZONE = 1
#: Smallest module (px) the version search considers on the located quadrilateral.
MIN_MODULE_PX = 1.0
#: Corner refinement: first simplex step (modules) and the most objective evaluations.
REFINE_STEP_MODULES = 0.3
REFINE_MAX_EVALUATIONS = 800
#: A version whose finder/timing correlation is below this is not trusted (no measures).
MIN_PATTERN_CORRELATION = 0.5
#: Local grid: side of a matched patch (modules), spacing of the patch centres (modules),
#: the farthest shift searched (modules), the lowest normalised correlation of a patch
#: that counts, and the rounds of match and fit.
GRID_PATCH_MODULES = 7
GRID_PATCH_STEP_MODULES = 3
GRID_SEARCH_MODULES = 0.5
GRID_MIN_PATCH_SCORE = 0.5
GRID_ITERATIONS = 3
#: Polynomial order of the displacement: quadratic up to this version, cubic above.
GRID_QUADRATIC_MAX_VERSION = 6
#: A patch whose shift is this many robust standard deviations off the fit is dropped.
GRID_OUTLIER_SIGMAS = 3.0


def symbol_homography(corners: np.ndarray, size: int) -> np.ndarray:
    """Homography from symbol module coordinates to image pixels.

    Parameters
    ----------
    corners : (4, 2) float, px
        Outer corners of the module grid TL, TR, BR, BL (symbol frame).
    size : int
        Modules per side n; symbol coordinates (x = column, y = row) span [0, n].

    Returns
    -------
    (3, 3) float64
        Maps (x, y, 1) in modules to homogeneous pixel coordinates.
    """
    n = float(size)
    return homography_from_points([[0, 0], [n, 0], [n, n], [0, n]], corners)


@lru_cache(maxsize=None)
def _pattern_modules(version: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, light) of the finder, separator and timing modules of a version."""
    n = 4 * version + 17
    light = np.full((n, n), -1, dtype=np.int8)
    finder = np.ones((7, 7), dtype=np.int8)
    finder[1:6, 1:6] = 0
    finder[2:5, 2:5] = 1
    finder = 1 - finder  # 1 = light
    for r0, c0 in ((0, 0), (0, n - 7), (n - 7, 0)):
        light[r0 : r0 + 7, c0 : c0 + 7] = finder
    light[7, :8] = light[:8, 7] = 1
    light[7, n - 8 :] = light[:8, n - 8] = 1
    light[n - 8, :8] = light[n - 8 :, 7] = 1
    idx = np.arange(8, n - 8)
    light[6, idx] = idx % 2
    light[idx, 6] = idx % 2
    rows, cols = np.nonzero(light >= 0)
    return rows, cols, light[rows, cols].astype(np.float64)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = a.std(), b.std()
    if sa < 1e-12 or sb < 1e-12:
        return 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def estimate_version(
    gray: np.ndarray, corners: np.ndarray, versions: Iterable[int] | None = None
) -> tuple[int | None, np.ndarray, float]:
    """The version and corner order that best fit the finder and timing patterns.

    Every version in ``versions`` and every cyclic order of the corners is tried: the
    finder, separator and timing modules are sampled at their centres through the
    homography and correlated with their known light/dark pattern.

    Parameters
    ----------
    gray : (H, W) float, gray (any encoding)
    corners : (4, 2) float, px
        The located symbol, TL, TR, BR, BL up to a cyclic shift.
    versions : iterable of int, optional
        Candidates; default those with modules of at least :data:`MIN_MODULE_PX` px.

    Returns
    -------
    version : int or None
        None when no candidate reaches :data:`MIN_PATTERN_CORRELATION`.
    corners : (4, 2) float64
        Reordered so the finder-less corner is BR.
    correlation : float
        The best correlation found, in [-1, 1].
    """
    corners = np.asarray(corners, dtype=np.float64)
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    if versions is None:
        versions = [v for v in range(MIN_VERSION, MAX_VERSION + 1) if (4 * v + 17) * MIN_MODULE_PX <= side]
    best = (None, corners, -1.0)
    for v in versions:
        rows, cols, light = _pattern_modules(v)
        centres = np.c_[cols + 0.5, rows + 0.5]
        for shift in range(4):
            quad = np.roll(corners, -shift, axis=0)
            values = sample_bilinear(gray, apply_homography(symbol_homography(quad, 4 * v + 17), centres))
            score = _correlation(values, light)
            if score > best[2]:
                best = (v, quad, score)
    version, quad, score = best
    if score < MIN_PATTERN_CORRELATION:
        return None, corners, score
    return version, quad, score


def pattern_correlation(gray: np.ndarray, corners: np.ndarray, version: int) -> float:
    """Correlation of the image at the known function modules of the version with their values,
    the corners as given (what :func:`refine_corners` maximises)."""
    rows, cols, light = _known_modules(version)
    return _known_correlation(gray, np.asarray(corners, dtype=np.float64), 4 * version + 17,
                              np.c_[cols + 0.5, rows + 0.5], light)


def _known_correlation(gray, quad, n: int, centres, light) -> float:
    return _correlation(sample_bilinear(gray, apply_homography(symbol_homography(quad, n), centres)), light)


@lru_cache(maxsize=None)
def _known_modules(version: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, light) of every function module whose value does not depend on level and mask."""
    known = function_pattern_mask(version).copy()
    known[8, :] = False  # format information (and the dark module) depend on level and mask
    known[:, 8] = False
    rows, cols = np.nonzero(known)
    light = ~format_reference(version, "L", 0)[rows, cols]
    return rows, cols, light.astype(np.float64)


def refine_corners(gray: np.ndarray, corners: np.ndarray, version: int) -> tuple[np.ndarray, float]:
    """Move the four corners to best fit every known function module of the version.

    The finder, separator, timing, alignment and version-information modules are sampled
    at their centres through the homography; the corners (8 numbers) are moved, within
    about a module, to maximise the correlation with their known values (Nelder-Mead).
    Decoders give corners to a pixel or two, which is not enough for small modules or
    large versions.

    Parameters
    ----------
    gray : (H, W) float, gray
    corners : (4, 2) float, px
        TL, TR, BR, BL (symbol frame).
    version : int

    Returns
    -------
    corners : (4, 2) float64
    correlation : float
        Correlation at the refined corners (never below that at the given ones).
    """
    from scipy.optimize import minimize

    n = 4 * version + 17
    rows, cols, light = _known_modules(version)
    centres = np.c_[cols + 0.5, rows + 0.5]
    corners = np.asarray(corners, dtype=np.float64)
    module = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1))) / n

    def score(delta: np.ndarray) -> float:
        return -_known_correlation(gray, corners + module * delta.reshape(4, 2), n, centres, light)

    start = score(np.zeros(8))
    simplex = np.vstack([np.zeros(8), REFINE_STEP_MODULES * np.eye(8)])
    res = minimize(score, np.zeros(8), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxfev": REFINE_MAX_EVALUATIONS, "xatol": 1e-3, "fatol": 1e-5})
    if res.fun >= start:
        return corners, -start
    return corners + module * res.x.reshape(4, 2), -float(res.fun)



def _poly_terms(uv: np.ndarray, size: int, order: int) -> np.ndarray:
    """(m, k) monomials s^i t^j, i + j <= order, of coordinates scaled to [-0.5, 0.5]."""
    s = np.clip(uv[:, 0], 0.0, size) / size - 0.5  # clamped: the fit does not extrapolate
    t = np.clip(uv[:, 1], 0.0, size) / size - 0.5
    return np.column_stack([s**i * t**j for i in range(order + 1) for j in range(order + 1 - i)])


@dataclass(frozen=True, eq=False)
class ModuleGrid:
    """Where each point of a symbol lies in the image: a homography and a smooth local displacement.

    A point (x, y) in module coordinates lies at ``homography`` applied to
    (x, y) + D(x, y), D a polynomial of ``order`` (coefficients ``coefficients``, modules)
    of the coordinates scaled to [-0.5, 0.5], held constant outside the symbol.

    Attributes
    ----------
    size : int
        Modules per side n.
    corners : (4, 2) float64, px
        TL, TR, BR, BL of the homography (symbol frame).
    homography : (3, 3) float64
        Module coordinates -> pixels.
    order : int
        Order of the displacement polynomial (0 with no displacement).
    coefficients : (k, 2) float64, modules
        Polynomial coefficients of (dx, dy); zeros for a plain homography.
    patches : int
        Patches whose shifts the displacement was fitted to (0: not fitted).
    """

    size: int
    corners: np.ndarray
    homography: np.ndarray
    order: int = 0
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((1, 2)))
    patches: int = 0

    @classmethod
    def from_corners(cls, corners: np.ndarray, size: int) -> "ModuleGrid":
        """The plain homography grid of four corners."""
        corners = np.asarray(corners, dtype=np.float64)
        return cls(int(size), corners, symbol_homography(corners, size), 0, np.zeros((1, 2)))

    def displacement(self, uv: np.ndarray) -> np.ndarray:
        """(m, 2) float64, modules: D at module coordinates ``uv`` (m, 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        return _poly_terms(uv, self.size, self.order) @ self.coefficients

    def to_image(self, uv: np.ndarray) -> np.ndarray:
        """(m, 2) float64, px: image points of module coordinates ``uv`` (m, 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        return apply_homography(self.homography, uv + self.displacement(uv))

    def module_centres(self) -> np.ndarray:
        """(n, n, 2) float64, px: image points of the module centres, [row, column]."""
        n = self.size
        c = np.arange(n) + 0.5
        uu, vv = np.meshgrid(c, c)
        return self.to_image(np.column_stack([uu.ravel(), vv.ravel()])).reshape(n, n, 2)

    def with_displacement(self, order: int, coefficients: np.ndarray, patches: int) -> "ModuleGrid":
        return ModuleGrid(self.size, self.corners, self.homography, int(order), np.asarray(coefficients), int(patches))


def rectify_symbol(
    gray: np.ndarray, grid: "ModuleGrid | np.ndarray", size: int | None = None, *,
    module_px: int = RECTIFIED_MODULE_PX, quiet_zone: int = RECTIFIED_QUIET_ZONE,
) -> np.ndarray:
    """Resample a located symbol on an axis-aligned grid of ``module_px`` px a module.

    Parameters
    ----------
    gray : (H, W) float, gray
    grid : ModuleGrid, or (4, 2) float corners TL, TR, BR, BL (px, symbol frame)
        Where the modules are; corners give the plain homography.
    size : int, optional
        Modules per side (needed with corners).
    module_px : int
        Pixels per module of the output.
    quiet_zone : int
        Modules of surround kept on every side (edge pixels repeated outside the image).

    Returns
    -------
    ((n + 2 q) module_px, same) float64
        The symbol's top-left module corner at (q module_px, q module_px).
    """
    if not isinstance(grid, ModuleGrid):
        grid = ModuleGrid.from_corners(np.asarray(grid, dtype=np.float64), int(size))
    k, q, n = int(module_px), int(quiet_zone), grid.size
    total = (n + 2 * q) * k
    c = (np.arange(total) + 0.5) / k - q  # output pixel centres in module coordinates
    uu, vv = np.meshgrid(c, c)
    xy = grid.to_image(np.column_stack([uu.ravel(), vv.ravel()]))
    return sample_bilinear(gray, xy).reshape(total, total)


def known_function_modules(version: int) -> np.ndarray:
    """(n, n) int8: 1 light, 0 dark, -1 unknown (format information and data) for every module."""
    n = 4 * version + 17
    out = np.full((n, n), -1, dtype=np.int8)
    rows, cols, light = _known_modules(version)
    out[rows, cols] = light.astype(np.int8)
    return out


def _template(light: np.ndarray, k: int, q: int) -> np.ndarray:
    """The ideal rectified symbol (1 light, 0 dark), quiet zone light, k px a module."""
    padded = np.pad(light.astype(np.float64), q, constant_values=1.0)
    return np.kron(padded, np.ones((k, k)))


def _patch_shifts(rect: np.ndarray, template: np.ndarray, centres: np.ndarray, k: int, q: int,
                  half: int, search: int) -> tuple[np.ndarray, np.ndarray]:
    """Best shift (modules) of each patch of ``template`` in ``rect`` and its correlation."""
    import cv2

    shifts = np.full((len(centres), 2), np.nan)
    scores = np.full(len(centres), -1.0)
    r32, t32 = rect.astype(np.float32), template.astype(np.float32)
    for i, (cu, cv) in enumerate(centres):
        x0, y0 = (q + cu - half) * k, (q + cv - half) * k
        side = (2 * half + 1) * k
        patch = t32[y0 : y0 + side, x0 : x0 + side]
        if patch.std() < 0.2:  # a blank patch has no position
            continue
        area = r32[y0 - search : y0 + side + search, x0 - search : x0 + side + search]
        if area.shape != (side + 2 * search, side + 2 * search) or area.std() < 1e-6:
            continue
        score = cv2.matchTemplate(area, patch, cv2.TM_CCOEFF_NORMED)
        iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
        best = float(score[iy, ix])
        if not np.isfinite(best) or iy in (0, score.shape[0] - 1) or ix in (0, score.shape[1] - 1):
            continue  # at the edge of the search: no peak inside it

        def vertex(a: float, b: float, c: float) -> float:
            d = a - 2 * b + c
            return 0.0 if abs(d) < 1e-12 else 0.5 * (a - c) / d

        dx = ix + vertex(score[iy, ix - 1], best, score[iy, ix + 1]) - search
        dy = iy + vertex(score[iy - 1, ix], best, score[iy + 1, ix]) - search
        shifts[i] = (dx / k, dy / k)
        scores[i] = best
    return shifts, scores


def _fit_displacement(uv: np.ndarray, target: np.ndarray, size: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares polynomial of the displacements, outliers (robust sigmas) dropped twice."""
    keep = np.ones(len(uv), dtype=bool)
    terms = _poly_terms(uv, size, order)
    coef = np.zeros((terms.shape[1], 2))
    for _ in range(3):
        if keep.sum() < 2 * terms.shape[1]:
            break
        coef = np.linalg.lstsq(terms[keep], target[keep], rcond=None)[0]
        resid = np.linalg.norm(terms @ coef - target, axis=1)
        sigma = 1.4826 * np.median(resid[keep]) + 0.02  # modules: a floor for clean images
        new_keep = resid <= GRID_OUTLIER_SIGMAS * sigma
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return coef, keep


def fit_module_grid(
    gray: np.ndarray,
    corners: np.ndarray,
    version: int,
    read: Callable[[np.ndarray], np.ndarray],
    *,
    iterations: int = GRID_ITERATIONS,
) -> ModuleGrid:
    """A local module grid: the homography of ``corners`` plus a fitted smooth displacement.

    Each round rectifies the symbol through the current grid, reads its modules with
    ``read`` (module means -> modules dark) where they are not known function modules,
    matches patches of the ideal image against it within :data:`GRID_SEARCH_MODULES`
    and refits the displacement to the shifts found. A round that does not raise the
    mean patch correlation ends the fit (a flat, well-located code keeps its homography).

    Parameters
    ----------
    gray : (H, W) float, gray
    corners : (4, 2) float, px
        TL, TR, BR, BL (symbol frame), e.g. from :func:`refine_corners`.
    version : int
    read : callable
        ``read(module_means) -> (n, n) bool`` modules dark, the validator's classification.
    iterations : int >= 0

    Returns
    -------
    ModuleGrid
    """
    n = 4 * version + 17
    k, q = RECTIFIED_MODULE_PX, GRID_PATCH_MODULES // 2 + 1
    half = GRID_PATCH_MODULES // 2
    search = int(round(GRID_SEARCH_MODULES * k))
    order = 2 if version <= GRID_QUADRATIC_MAX_VERSION else 3
    known = known_function_modules(version)
    axis = np.unique(np.r_[np.arange(half, n - half, GRID_PATCH_STEP_MODULES), n - 1 - half])
    cu, cv = np.meshgrid(axis, axis)
    centres = np.column_stack([cu.ravel(), cv.ravel()]).astype(int)
    uv = centres + 0.5
    grid = ModuleGrid.from_corners(corners, n)
    best_score = -np.inf
    for _ in range(int(iterations) + 1):
        rect = rectify_symbol(gray, grid, module_px=k, quiet_zone=q)
        means = module_means_from_image(rect, (q * k, q * k), k, (n, n))
        light = np.where(known >= 0, known == 1, ~read(means))
        shifts, scores = _patch_shifts(rect, _template(light, k, q), centres, k, q, half, search)
        good = np.isfinite(shifts[:, 0]) & (scores >= GRID_MIN_PATCH_SCORE)
        mean_score = float(np.mean(np.where(good, scores, 0.0)))
        if mean_score <= best_score + 1e-4:
            break
        best_grid, best_score = grid, mean_score
        if good.sum() < 4 * order + 4:
            break
        target = grid.displacement(uv[good]) + shifts[good]
        coef, keep = _fit_displacement(uv[good], target, n, order)
        grid = grid.with_displacement(order, coef, int(keep.sum()))
    return best_grid


def axial_nonuniformity(grid: ModuleGrid) -> float:
    """ISO/IEC 15415 axial non-uniformity |X - Y| / ((X + Y) / 2) of the mean module pitches along the axes."""
    centres = grid.module_centres()
    x = float(np.mean(np.linalg.norm(np.diff(centres, axis=1), axis=2)))
    y = float(np.mean(np.linalg.norm(np.diff(centres, axis=0), axis=2)))
    return abs(x - y) / (0.5 * (x + y)) if x + y > 0 else 0.0


def grid_nonuniformity(grid: ModuleGrid) -> float:
    """ISO/IEC 15415 grid non-uniformity: largest distance of a module centre from the ideal grid, in modules.

    The ideal grid is the homography that best fits the module centres (least squares
    over the four corners' positions, refined on every centre), so a perspective view
    is not counted; only the grid's bending and uneven spacing are.
    """
    import cv2

    n = grid.size
    centres = grid.module_centres().reshape(-1, 2)
    c = np.arange(n) + 0.5
    uu, vv = np.meshgrid(c, c)
    src = np.column_stack([uu.ravel(), vv.ravel()])
    h, _ = cv2.findHomography(src, centres, 0)
    if h is None:
        return 0.0
    ideal = apply_homography(h, src)
    pitch = 0.5 * (np.linalg.norm(np.diff(centres.reshape(n, n, 2), axis=1), axis=2).mean()
                   + np.linalg.norm(np.diff(centres.reshape(n, n, 2), axis=0), axis=2).mean())
    return float(np.max(np.linalg.norm(centres - ideal, axis=1)) / pitch) if pitch > 0 else 0.0
