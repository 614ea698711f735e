"""Module optimization: fewer, smaller black blobs within the Reed-Solomon budget.

A carved pocket reads dark only when it is small: an isolated black module darkens
far more than one inside a big black blob at the same depth. :func:`optimize` makes
the black modules of a symbol darker in three steps:

1. ``mask``: the data mask (any of the 8 gives a valid code) with the lowest energy.
2. ``padding``: the padding codewords after the terminator, which decoders ignore
   (the EC codewords follow them), chosen for each mask by coordinate descent to
   minimise the mean black connectivity under the model's ``kernel`` (the proxy's
   neighbour weights; :class:`NeighbourhoodModel`'s defaults for a model without
   one); then the mask and padding of lowest energy.
   Steps 1 and 2 spend no error-correction budget.
3. ``flips``: the paper's greedy module optimization (its Eq. 3-6). Black data/EC
   modules are flipped to white, each time the move that lowers

       E_m = (1 - lam) / N * sum_{m black} I(m) / I(m0) + lam * L(Q)

   most, until no flip lowers it. ``I(m)`` is the intensity of black module ``m`` now,
   ``I(m0)`` before the flips, ``N`` the number of black modules, and
   ``L(Q) = mean over blocks of (e_b / eps_b) ** 2`` with ``e_b`` the erroneous
   codewords of block ``b`` and ``eps_b`` its ``max_errors`` (infinite past it).
   No block spends more than ``max_errors - reserve`` codewords. The paper's moves
   flip one module (``search='module'``); the default ``search='codeword'`` also
   weighs the best run of flips inside a fresh codeword as one move, since only the
   first flip of a codeword costs budget.

Intensities come from a model the caller chooses: a callable ``model(matrix) ->
(h, w) float`` giving each module's gray or irradiance (lower is darker), outside the
matrix white. :class:`NeighbourhoodModel` is a fast proxy with a ``radius`` (flips
are then evaluated on small windows); :class:`AOModel` is the real one, ambient
occlusion from :mod:`sim` on a pocketed flat plate, to check a result with.

Steps 1-2 change which modules are black, so ``I(m0)`` is undefined across them;
energies compared across steps (:attr:`StageReport.energy`) use the white surface
as reference, ``I(m0) = model(all white)``, i.e. (1 - lam) times the mean black
intensity relative to white, plus lam * L.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from carve.pockets import module_pocket_plate
from carve.qr import N_MASKS, QRSymbol, mask_pattern, with_codewords
from carve.rs import ec_bit_basis
from carve.settings import DEFAULT_SEED  # defined with every carve setting
from sim.checks import check_nonnegative_int, check_positive_int, check_seed, validate_method
from sim.errors import InputError
from sim.irradiance import ambient_occlusion
from sim.material import get_material
from sim.measures import module_means_from_samples

__all__ = [
    "DEFAULT_LAM",
    "DEFAULT_RESERVE",
    "DEFAULT_SEED",
    "STEPS",
    "FLIP_SEARCHES",
    "DEFAULT_SEARCH",
    "PADDING_PASSES",
    "ENERGY_TOLERANCE",
    "PROXY_BASE",
    "PROXY_EDGE",
    "PROXY_CORNER",
    "PROXY_FAR",
    "AO_DEPTH_MM",
    "AO_MODULE_MM",
    "AO_SAMPLES",
    "AO_N_RAYS",
    "AO_FLOOR_MM",
    "AO_BORDER",
    "IntensityModel",
    "NeighbourhoodModel",
    "fit_neighbourhood_model",
    "AOModel",
    "BlobStats",
    "StageReport",
    "ModuleResult",
    "blob_stats",
    "module_energy",
    "optimize",
]

DEFAULT_LAM = 0.1
#: Correctable codewords left unspent in every block.
DEFAULT_RESERVE = 1
#: The optimization steps, in the order they run.
STEPS = ("mask", "padding", "flips")
#: Moves of the flip step (see :func:`optimize`).
FLIP_SEARCHES = ("codeword", "module")
DEFAULT_SEARCH = "codeword"
#: Coordinate-descent passes over the padding codewords.
PADDING_PASSES = 2
#: A flip must lower E_m by more than this to be taken.
ENERGY_TOLERANCE = 1e-12

#: Proxy defaults, least-squares fit to per-module AO of carved flat plates (1 mm deep
#: pockets, 1.2 mm modules, 5 x 5 samples, 64 rays; 6 symbols, versions 3-6, with and
#: without random flips; RMS 0.018): intensity of an isolated black module and what
#: each black neighbour adds, by offset: edge (1, 0), corner (1, 1), far (2, 0).
#: Farther neighbours add < 0.002 each.
PROXY_BASE = 0.259
PROXY_EDGE = 0.112
PROXY_CORNER = 0.0144
PROXY_FAR = 0.0049

#: AOModel defaults: pocket depth, module pitch, samples per module side, rays per
#: sample, floor left under the pockets and white border (quiet zone) in modules.
AO_DEPTH_MM = 1.0
AO_MODULE_MM = 1.2
AO_SAMPLES = 5
AO_N_RAYS = 64
AO_FLOOR_MM = 1.0
AO_BORDER = 4

#: An intensity model: bool (h, w) matrix, True = black -> (h, w) float, lower darker.
IntensityModel = Callable[[np.ndarray], np.ndarray]


def _neighbour_kernel(edge: float, corner: float, far: float) -> np.ndarray:
    """(5, 5) weights by offset: edge (1, 0), corner (1, 1), far (2, 0); zero centre."""
    k = np.zeros((5, 5))
    d2 = (np.arange(-2, 3)[:, None] ** 2) + (np.arange(-2, 3)[None, :] ** 2)
    k[d2 == 1] = edge
    k[d2 == 2] = corner
    k[d2 == 4] = far
    return k


@dataclass(frozen=True)
class NeighbourhoodModel:
    """Fast proxy of a module's darkness from its black neighbourhood.

    A black module's intensity is ``base + sum over black neighbours of their
    weight``: ``edge`` for the 4 edge neighbours, ``corner`` for the 4 diagonal ones,
    ``far`` for the 4 at two modules straight out (outside the matrix white). White
    modules get 1. On a flat plate a pocket floor is darker the more walls surround it:
    each missing wall lets in light, the defaults are a fit to AO (see
    :data:`PROXY_BASE`); refit for other depths with :func:`fit_neighbourhood_model`.

    Attributes
    ----------
    base, edge, corner, far : float
        Intensity units (AO for the defaults).
    radius : int
        2: a flip changes intensities only this far (modules); :func:`optimize` uses it.
    """

    base: float = PROXY_BASE
    edge: float = PROXY_EDGE
    corner: float = PROXY_CORNER
    far: float = PROXY_FAR

    radius = 2

    def __post_init__(self) -> None:
        for name in ("base", "edge", "corner", "far"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise InputError(f"{name} must be finite, got {v!r}")
        if not self.base > 0:
            raise InputError(f"base must be > 0 (the intensity of an isolated black module), got {self.base!r}")

    @property
    def kernel(self) -> np.ndarray:
        """(5, 5) float: the neighbour weights, zero centre (built once: module optimization
        asks for it 3,000 times; read-only)."""
        kernel = self.__dict__.get("_kernel")
        if kernel is None:
            kernel = _neighbour_kernel(self.edge, self.corner, self.far)
            kernel.setflags(write=False)
            object.__setattr__(self, "_kernel", kernel)
        return kernel

    def __call__(self, matrix: np.ndarray) -> np.ndarray:
        """(h, w) float intensities of the modules of ``matrix`` ((h, w) bool, True black)."""
        from scipy.ndimage import correlate

        b = np.asarray(matrix, dtype=bool)
        near = correlate(b.astype(np.float64), self.kernel, mode="constant", cval=0.0)
        return np.where(b, self.base + near, 1.0)


def fit_neighbourhood_model(matrices: Sequence[np.ndarray], intensities: Sequence[np.ndarray]) -> NeighbourhoodModel:
    """Least-squares :class:`NeighbourhoodModel` from black-module intensities.

    Parameters
    ----------
    matrices : sequence of (h, w) bool
        Symbols, True = black.
    intensities : sequence of (h, w) float
        Their per-module intensities (e.g. from :class:`AOModel`); only black modules count.

    Returns
    -------
    NeighbourhoodModel
    """
    from scipy.ndimage import correlate

    if len(matrices) != len(intensities) or not matrices:
        raise InputError("need as many intensity arrays as matrices, at least one")
    rows, target = [], []
    for m, v in zip(matrices, intensities):
        b = np.asarray(m, dtype=bool)
        v = np.asarray(v, dtype=np.float64)
        if v.shape != b.shape:
            raise InputError(f"intensities of shape {v.shape} for a {b.shape} matrix")
        feats = [correlate(b.astype(np.float64), _neighbour_kernel(*unit), mode="constant")[b]
                 for unit in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
        rows.append(np.column_stack([np.ones(int(b.sum()))] + feats))
        target.append(v[b])
    a = np.vstack(rows)
    y = np.concatenate(target)
    if len(y) < 4:
        raise InputError("need at least 4 black modules to fit 4 parameters")
    coef = np.linalg.lstsq(a, y, rcond=None)[0]
    return NeighbourhoodModel(*(float(c) for c in coef))


@dataclass(frozen=True)
class AOModel:
    """Ambient occlusion of each module of a symbol carved into a flat plate.

    Black modules become pockets ``depth`` deep in the top of a plate (built on the
    integer module grid by :func:`carve.pockets.module_pocket_plate`); ``samples x samples`` points per module on the
    pocket floors and the top, AO by :func:`sim.ambient_occlusion`, and per-module
    Gaussian-weighted means (:func:`sim.measures.module_means_from_samples`).

    Attributes
    ----------
    depth : float > 0, mm
    module : float > 0, mm
        Module pitch.
    samples : int >= 1
        Samples per module side.
    n_rays : int >= 1
        AO rays per sample.
    seed : int >= 0
    floor : float > 0, mm
        Material left under the pockets.
    border : int >= 0, modules
        White plate around the symbol.
    material : str, optional
        If given, return that material's linear gray (``sim.material``) instead of AO.
    """

    depth: float = AO_DEPTH_MM
    module: float = AO_MODULE_MM
    samples: int = AO_SAMPLES
    n_rays: int = AO_N_RAYS
    seed: int = 0
    floor: float = AO_FLOOR_MM
    border: int = AO_BORDER
    material: str | None = None

    def __post_init__(self) -> None:
        for name in ("depth", "module", "floor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be > 0 mm, got {v!r}")
        check_positive_int(self.samples, "samples")
        check_positive_int(self.n_rays, "n_rays")
        if isinstance(self.border, bool) or not isinstance(self.border, (int, np.integer)) or self.border < 0:
            raise InputError(f"border must be an integer >= 0 modules, got {self.border!r}")

    def plate(self, matrix: np.ndarray):
        """The carved plate (watertight trimesh, mm) for ``matrix``; x right, y up, top z = thickness."""
        b = np.asarray(matrix, dtype=bool)
        return module_pocket_plate(
            b * self.depth, self.module, quiet_zone=self.border, thickness=self.depth + self.floor
        )

    def sample_points(self, matrix: np.ndarray) -> np.ndarray:
        """(h, w, samples, samples, 3) float, mm: sample points on the floors and the top."""
        b = np.asarray(matrix, dtype=bool)
        h, w = b.shape
        n = self.samples
        s = self.module
        q = self.border
        frac = (np.arange(n) + 0.5) / n
        rows, cols = np.arange(h), np.arange(w)
        # sample (i, j) of module (r, c): row i runs down the module, like the matrix
        y = (q + (h - 1 - rows)[:, None] + (1.0 - frac)[None, :]) * s  # (h, n)
        x = (q + cols[:, None] + frac[None, :]) * s  # (w, n)
        top = self.depth + self.floor
        z = np.where(b, top - self.depth, top)  # (h, w)
        pts = np.empty((h, w, n, n, 3))
        pts[..., 0] = x[None, :, None, :]
        pts[..., 1] = y[:, None, :, None]
        pts[..., 2] = z[:, :, None, None]
        return pts

    def __call__(self, matrix: np.ndarray) -> np.ndarray:
        """(h, w) float: per-module mean AO (or gray if ``material``), 1 on open white."""
        b = np.asarray(matrix, dtype=bool)
        h, w = b.shape
        pts = self.sample_points(b)
        flat = pts.reshape(-1, 3)
        normals = np.zeros_like(flat)
        normals[:, 2] = 1.0
        ao = ambient_occlusion(self.plate(b), flat, normals, n_rays=self.n_rays, seed=self.seed)
        values = ao.reshape(h, w, self.samples, self.samples)
        if self.material is not None:
            values = get_material(self.material).gray(values)
        return module_means_from_samples(values)


@dataclass(frozen=True)
class BlobStats:
    """Black blobs (4-connected) of a matrix.

    Attributes
    ----------
    n_black : int
    n_blobs : int
    sizes : tuple of int
        Blob sizes in modules, largest first.
    """

    n_black: int
    n_blobs: int
    sizes: tuple[int, ...] = field(repr=False)

    @property
    def max_size(self) -> int:
        return self.sizes[0] if self.sizes else 0

    @property
    def mean_size(self) -> float:
        return self.n_black / self.n_blobs if self.n_blobs else 0.0

    @property
    def n_isolated(self) -> int:
        """Blobs of one module."""
        return sum(1 for s in self.sizes if s == 1)

    @property
    def module_weighted_mean_size(self) -> float:
        """Mean, over black modules, of the size of the blob a module is in."""
        return float(sum(s * s for s in self.sizes) / self.n_black) if self.n_black else 0.0


def blob_stats(matrix) -> BlobStats:
    """Count and size the 4-connected black blobs of a (h, w) bool matrix (True black)."""
    from scipy.ndimage import label

    b = np.asarray(matrix, dtype=bool)
    if b.ndim != 2:
        raise InputError(f"matrix must be 2-d, got shape {b.shape}")
    labels, n = label(b)
    sizes = np.bincount(labels.ravel())[1:]
    return BlobStats(int(b.sum()), int(n), tuple(int(s) for s in sorted(sizes, reverse=True)))


def _loss(errors: np.ndarray, max_errors: np.ndarray) -> float:
    if np.any(errors > max_errors):
        return float("inf")
    ratio = np.divide(errors, max_errors, out=np.zeros(len(errors)), where=max_errors > 0)
    return float(np.mean(ratio**2))


def module_energy(
    matrix,
    intensities,
    reference,
    errors: Sequence[int],
    max_errors: Sequence[int],
    *,
    lam: float = DEFAULT_LAM,
) -> float:
    """The paper's E_m of a matrix (its Eq. 3-6).

    Parameters
    ----------
    matrix : (h, w) bool
        True = black.
    intensities : (h, w) float
        I(m) now.
    reference : (h, w) float
        I(m0), the intensities before the change (or of a white surface).
    errors, max_errors : (n_blocks,) int
        Erroneous codewords of each block and what it survives.
    lam : float in [0, 1]

    Returns
    -------
    float
        (1 - lam) * mean over black m of I(m) / I(m0) + lam * L(Q); inf past a budget.
    """
    b = np.asarray(matrix, dtype=bool)
    n = int(b.sum())
    ratio = float(np.sum(np.asarray(intensities)[b] / np.asarray(reference)[b])) / n if n else 0.0
    return (1.0 - lam) * ratio + lam * _loss(np.asarray(errors), np.asarray(max_errors))


@dataclass(frozen=True)
class StageReport:
    """The symbol after one optimization step.

    Attributes
    ----------
    step : str
        'original', 'mask', 'padding' or 'flips'.
    mask : int
    energy : float
        E_m with a white reference (comparable across steps).
    mean_black : float
        Mean intensity of the black modules, model units (AO for :class:`AOModel`).
    blobs : BlobStats
    errors : tuple of int
        Erroneous codewords per block (flips only).
    matrix : (h, w) bool
        The matrix after the step, True = black (read-only).
    """

    step: str
    mask: int
    energy: float
    mean_black: float
    blobs: BlobStats
    errors: tuple[int, ...]
    matrix: np.ndarray = field(repr=False, default=None)


@dataclass(frozen=True)
class ModuleResult:
    """What :func:`optimize` made.

    Attributes
    ----------
    symbol : QRSymbol
        The error-free symbol after the mask and padding steps (what the flips are
        errors against; its ``matrix`` decodes without using any budget).
    matrix : (h, w) bool
        The final matrix, True = black: ``symbol.matrix`` with ``flipped`` set white.
    flipped : (k, 2) int
        (row, column) of the flipped modules, in the order they were flipped.
    energy_before, energy_after : float
        E_m of the flip step (paper's definition, reference = before the flips).
    budget_used : tuple of int
        Erroneous codewords per block.
    budget : tuple of int
        Codewords each block may spend: max_errors - reserve (at least 0).
    stages : tuple of StageReport
        The input symbol and the symbol after each step that ran.
    """

    symbol: QRSymbol
    matrix: np.ndarray = field(repr=False)
    flipped: np.ndarray = field(repr=False)
    energy_before: float = 0.0
    energy_after: float = 0.0
    budget_used: tuple[int, ...] = ()
    budget: tuple[int, ...] = ()
    stages: tuple[StageReport, ...] = ()


def _model_values(model: IntensityModel, matrix: np.ndarray) -> np.ndarray:
    values = np.asarray(model(matrix), dtype=np.float64)
    if values.shape != matrix.shape:
        raise InputError(f"the intensity model returned shape {values.shape} for a {matrix.shape} matrix")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise InputError("the intensity model must return finite intensities > 0")
    return values


def _stage(step, symbol_mask, matrix, model, white, errors, max_errors, lam) -> StageReport:
    values = _model_values(model, matrix)
    energy = module_energy(matrix, values, white, errors, max_errors, lam=lam)
    mean_black = float(values[matrix].mean()) if matrix.any() else 0.0
    frozen = np.array(matrix, dtype=bool)
    frozen.setflags(write=False)
    return StageReport(step, int(symbol_mask), energy, mean_black, blob_stats(matrix), tuple(int(e) for e in errors),
                       frozen)


@dataclass(frozen=True)
class _PaddingPlan:
    """What the padding search needs that does not depend on the mask.

    For each free codeword: the (P, 2) modules that change with it (its own 8, MSB
    first, then its block's EC modules), the bits those take for each of the 256
    values relative to the current EC (EC is GF(2)-linear in the data), and the
    module pairs within the kernel radius among them.
    """

    free: tuple[tuple[int, int], ...]
    pcoords: dict
    ec_flip_bits: dict  # (k, pos) -> (256, 8 n_ec) bool: EC bits flipped by value v
    ec_tables: dict  # (k, pos) -> (256, n_ec) int: EC codewords contributed by value v
    pairs: dict  # (k, pos) -> (P, P) sparse symmetric kernel weights among the P modules


def _codeword_coords(symbol: QRSymbol) -> dict[tuple[int, int], np.ndarray]:
    """(block, codeword) -> (8, 2) module coordinates, bit 7 first."""
    cmap = symbol.codeword_map
    rr, cc = np.nonzero(cmap[..., 0] >= 0)
    order = np.lexsort((-cmap[rr, cc, 2], cmap[rr, cc, 1], cmap[rr, cc, 0]))
    rr, cc = rr[order], cc[order]
    blk, idx = cmap[rr, cc, 0], cmap[rr, cc, 1]
    starts = np.flatnonzero(np.r_[True, (blk[1:] != blk[:-1]) | (idx[1:] != idx[:-1])])
    ends = np.r_[starts[1:], len(rr)]
    return {(int(blk[a]), int(idx[a])): np.stack([rr[a:e], cc[a:e]], axis=1) for a, e in zip(starts, ends)}


def _padding_plan(symbol: QRSymbol, kernel: np.ndarray) -> _PaddingPlan:
    from scipy.sparse import csr_matrix

    radius = kernel.shape[0] // 2
    free = tuple(symbol.free_codewords())
    coords = _codeword_coords(symbol)
    values = np.arange(256)
    lsb_bits = (values[:, None] >> np.arange(8)[None, :]) & 1  # (256, 8), bit b = 1 << b
    msb = np.arange(7, -1, -1)

    def close_pairs(pa, pb, same):
        d = pa[:, None, :] - pb[None, :, :]
        close = np.abs(d).max(axis=2) <= radius
        if same:
            close = np.triu(close, 1)
        ia, ib = np.nonzero(close)
        return ia, ib, kernel[d[ia, ib, 0] + radius, d[ia, ib, 1] + radius]

    by_block: dict[int, list[int]] = {}
    for k, i in free:
        by_block.setdefault(k, []).append(i)
    pcoords, flips, tables, pairs = {}, {}, {}, {}
    for k, positions in by_block.items():
        blk = symbol.blocks[k]
        e_coords = np.concatenate([coords[(k, blk.n_data + e)] for e in range(blk.n_ec)])
        ea, eb, ew = close_pairs(e_coords, e_coords, True)
        basis = ec_bit_basis(blk.n_data, blk.n_ec, positions).astype(np.int64)  # (p, 8, n_ec)
        for j, pos in enumerate(positions):
            table = np.bitwise_xor.reduce(lsb_bits[:, :, None] * basis[j][None, :, :], axis=1)
            own = coords[(k, pos)]
            n_own = len(own)
            oa, ob, ow = close_pairs(own, own, True)
            xa, xb, xw = close_pairs(own, e_coords, False)
            key = (k, pos)
            pcoords[key] = np.concatenate([own, e_coords])
            tables[key] = table
            flips[key] = ((table[:, :, None] >> msb[None, None, :]) & 1).reshape(256, -1).astype(bool)
            ia = np.concatenate([oa, xa, ea + n_own])
            ib = np.concatenate([ob, xb + n_own, eb + n_own])
            n_p = len(pcoords[key])
            upper = csr_matrix((np.concatenate([ow, xw, ew]), (ia, ib)), shape=(n_p, n_p))
            pairs[key] = (upper + upper.T).tocsr()  # symmetric kernel weights within P
    return _PaddingPlan(free, pcoords, flips, tables, pairs)


def _optimize_padding(
    symbol: QRSymbol, kernel: np.ndarray, plan: _PaddingPlan, rng: np.random.Generator
) -> QRSymbol:
    """Coordinate descent over the padding codewords: minimise mean black connectivity.

    Connectivity A / N, with A the sum over ordered pairs of black modules of the
    kernel weight (the proxy's quadratic form) and N the black modules. For one
    codeword all 256 values are scored at once: its own 8 modules and its block's
    EC modules change, every other module stays.
    """
    from scipy.ndimage import correlate

    if not plan.free:
        return symbol
    maskpat = mask_pattern(symbol.mask, symbol.size)
    msb = np.arange(7, -1, -1)
    value_bits = ((np.arange(256)[:, None] >> msb[None, :]) & 1).astype(bool)  # (256, 8)
    data = [symbol.data_codewords(k).astype(np.int64).copy() for k in range(len(symbol.blocks))]
    ec = [symbol.ec_codewords(k).astype(np.int64).copy() for k in range(len(symbol.blocks))]
    b = np.array(symbol.matrix, dtype=bool)
    near = correlate(b.astype(np.float64), kernel, mode="constant", cval=0.0)
    total = float(near[b].sum())
    n_black = int(b.sum())
    for _ in range(PADDING_PASSES):
        changed = False
        for t_idx in rng.permutation(len(plan.free)):
            k, pos = key = plan.free[t_idx]
            pc = plan.pcoords[key]
            kpp = plan.pairs[key]
            table = plan.ec_tables[key]
            u = int(data[k][pos])
            base_ec = ec[k] ^ table[u]  # EC with this codeword's contribution removed
            base_bits = ((base_ec[:, None] >> msb[None, :]) & 1).reshape(-1).astype(bool)
            pmask = maskpat[pc[:, 0], pc[:, 1]]
            x = np.concatenate([value_bits, plan.ec_flip_bits[key] ^ base_bits[None, :]], axis=1)
            x ^= pmask[None, :]
            x0 = b[pc[:, 0], pc[:, 1]].astype(np.float64)
            kx0 = kpp @ x0
            c = near[pc[:, 0], pc[:, 1]] - kx0  # K * (black modules outside P), at P
            a_out = total - 2.0 * x0 @ c - x0 @ kx0
            xt = np.ascontiguousarray(x.T, dtype=np.float64)  # (P, 256)
            a = a_out + 2.0 * c @ xt + np.sum(np.asarray(kpp @ xt) * xt, axis=0)
            nb = n_black - x0.sum() + xt.sum(axis=0)
            score = np.divide(a, nb, out=np.zeros_like(a), where=nb > 0)
            best = int(np.argmin(score))
            if score[best] < score[u] - ENERGY_TOLERANCE:
                data[k][pos] = best
                ec[k] = base_ec ^ table[best]
                b[pc[:, 0], pc[:, 1]] = x[best]
                near = correlate(b.astype(np.float64), kernel, mode="constant", cval=0.0)
                total = float(near[b].sum())
                n_black = int(b.sum())
                changed = True
        if not changed:
            break
    out = with_codewords(symbol, data)
    if not np.array_equal(out.matrix, b):  # pragma: no cover - internal consistency
        raise RuntimeError("padding optimization lost track of the matrix")
    return out


def _flip_greedy(symbol, model, lam, budget, rng, search="module"):
    """Greedy flips of black data/EC modules to white.

    ``search='module'`` is the paper's: each move flips one module. ``'codeword'``
    also scores, for every codeword not yet erroneous, the best run of flips inside
    it (built greedily, any length 1-8) as one move: the first flip of a codeword
    pays its L(Q) cost, the next ones in it are free, which one-module moves cannot
    see. Returns (matrix, flipped, e_before, e_after, errors).
    """
    flips = _GreedyFlips(symbol, model, lam, budget, rng, search)
    while flips.n_black > 1:
        best_e, move = flips.best_module_move()
        if len(flips.cids):
            best_e, move = flips.best_codeword_move(best_e, move)
        if move is None or not best_e < flips.energy - ENERGY_TOLERANCE:
            break
        flips.apply(move)
    # recompute from scratch: the running sums are exact for windowed models only
    b = flips.b
    final = _model_values(model, b)
    e_after = module_energy(b, final, flips.reference, flips.errors, flips.max_errors, lam=lam)
    return b, np.array(flips.flipped, dtype=np.int64).reshape(-1, 2), flips.e_before, e_after, flips.errors


def _block_term(e, me):
    """A block's term of L(Q): (erroneous / max errors) squared, 0 for a block that allows none."""
    return np.where(me > 0, (e / np.maximum(me, 1)) ** 2, 0.0)


class _GreedyFlips:
    """The state of :func:`_flip_greedy`: the matrix ``b`` as flipped so far, the model's
    intensities ``current`` against the ``reference`` before any flip, the running sum of
    their ratios over black modules, the erroneous codewords and errors per block, and the
    candidate moves with the change each would make (``delta``; codeword runs ``g_delta``)."""

    def __init__(self, symbol, model, lam: float, budget: np.ndarray, rng, search: str):
        self.model, self.lam, self.budget, self.search = model, lam, budget, search
        b = np.array(symbol.matrix, dtype=bool)
        self.b = b
        self.h, self.w = h, w = b.shape
        cmap = symbol.codeword_map
        self.cmap = cmap
        self.n_blocks = len(symbol.blocks)
        self.max_errors = np.array([blk.max_errors for blk in symbol.blocks])
        offsets = np.cumsum([0] + [blk.n_total for blk in symbol.blocks])
        self.cw_id = cw_id = np.where(cmap[..., 0] >= 0, offsets[np.maximum(cmap[..., 0], 0)] + cmap[..., 1], -1)
        cw_block = np.repeat(np.arange(self.n_blocks), [blk.n_total for blk in symbol.blocks])
        self.erroneous = np.zeros(offsets[-1], dtype=bool)
        self.errors = np.zeros(self.n_blocks, dtype=np.int64)
        self.current = _model_values(model, b)
        self.reference = self.current.copy()
        self.s_sum = float(np.sum(self.current[b] / self.reference[b]))
        self.n_black = int(b.sum())
        self.e_before = module_energy(b, self.current, self.reference, self.errors, self.max_errors, lam=lam)
        radius = getattr(model, "radius", None)
        self.radius = max(h, w) if radius is None else int(radius)

        cand = np.argwhere(b & (cw_id >= 0))
        self.cand = cand = cand[rng.permutation(len(cand))]
        self.alive = np.ones(len(cand), dtype=bool)
        self.delta = np.zeros(len(cand))
        self.cand_index = -np.ones((h, w), dtype=np.int64)
        self.cand_index[cand[:, 0], cand[:, 1]] = np.arange(len(cand))
        self.cand_cw = cw_id[cand[:, 0], cand[:, 1]]
        self.cand_block = cmap[cand[:, 0], cand[:, 1], 0]
        for t in range(len(cand)):
            self.delta[t] = self.local_delta(cand[t : t + 1])[0]

        # codeword moves: row g of g_delta holds the change of the ratio sum for flipping the
        # best 1..8 modules of codeword cids[g] (inf where none); g_mods the modules
        self.members: dict[int, np.ndarray] = {}
        if search == "codeword":
            for cid in np.unique(self.cand_cw):
                self.members[int(cid)] = np.flatnonzero(self.cand_cw == cid)
        self.cids = cids = np.array(sorted(self.members), dtype=np.int64)
        self.row_of = {int(c): g for g, c in enumerate(cids)}
        self.g_delta = np.full((len(cids), 8), np.inf)
        self.g_mods: dict[int, list[np.ndarray]] = {}
        for cid in self.members:
            self.update_group(cid)
        self.g_block = cw_block[cids] if len(cids) else np.zeros(0, dtype=np.int64)
        self.flipped: list[tuple[int, int]] = []
        self.loss_now = _loss(self.errors, self.max_errors)
        self.energy = self.e_before

    def local_delta(self, mods: np.ndarray):
        """Flip ``mods`` ((k, 2) rows, cols): change of the sum of ratios, new inner intensities."""
        b, radius, h, w = self.b, self.radius, self.h, self.w
        rs, cs = mods[:, 0], mods[:, 1]
        r_lo, r_hi, c_lo, c_hi = int(rs.min()), int(rs.max()), int(cs.min()), int(cs.max())
        r0, r1 = max(r_lo - 2 * radius, 0), min(r_hi + 2 * radius + 1, h)
        c0, c1 = max(c_lo - 2 * radius, 0), min(c_hi + 2 * radius + 1, w)
        win = b[r0:r1, c0:c1].copy()
        win[rs - r0, cs - c0] = False
        vals = _model_values(self.model, win)
        i0, i1 = max(r_lo - radius, 0), min(r_hi + radius + 1, h)
        j0, j1 = max(c_lo - radius, 0), min(c_hi + radius + 1, w)
        new = vals[i0 - r0 : i1 - r0, j0 - c0 : j1 - c0]
        blk_new = win[i0 - r0 : i1 - r0, j0 - c0 : j1 - c0]
        blk_old = b[i0:i1, j0:j1]
        ref = self.reference[i0:i1, j0:j1]
        old = self.current[i0:i1, j0:j1]
        d = float(np.sum(new[blk_new] / ref[blk_new]) - np.sum(old[blk_old] / ref[blk_old]))
        return d, (i0, i1, j0, j1, new)

    def update_group(self, cid: int) -> None:
        """The best runs of 1..8 flips inside codeword ``cid``, built greedily."""
        ts = [t for t in self.members[cid] if self.alive[t]]
        chosen: list[int] = []
        row = np.full(8, np.inf)
        prefixes = []
        while ts:
            trial = [self.local_delta(self.cand[chosen + [t]])[0] for t in ts]
            k = int(np.argmin(trial))
            chosen.append(ts.pop(k))
            row[len(chosen) - 1] = trial[k]
            prefixes.append(self.cand[chosen].copy())
        self.g_delta[self.row_of[cid]] = row
        self.g_mods[cid] = prefixes

    def best_module_move(self):
        """(energy after, (1, 2) module) of the best one-module flip; (inf, None) if none."""
        blocks, errors, lam = self.cand_block, self.errors, self.lam
        new_err = ~self.erroneous[self.cand_cw]
        ok = self.alive & ~(new_err & (errors[blocks] >= self.budget[blocks]))
        if self.search == "codeword":
            ok &= ~new_err  # a codeword's first flip is a codeword move
        loss_c = self.loss_now + (_block_term(errors[blocks] + new_err, self.max_errors[blocks])
                                  - _block_term(errors[blocks], self.max_errors[blocks])) / self.n_blocks
        e_c = (1 - lam) * (self.s_sum + self.delta) / (self.n_black - 1) + lam * loss_c
        e_c[~ok] = np.inf
        best = int(np.argmin(e_c)) if len(e_c) else -1
        best_e = e_c[best] if best >= 0 else np.inf
        return best_e, (None if best < 0 else self.cand[best : best + 1])

    def best_codeword_move(self, best_e, move):
        """The best codeword run where it beats ``best_e``, else (``best_e``, ``move``)."""
        g_block, errors, lam = self.g_block, self.errors, self.lam
        g_n = np.arange(1, 9)[None, :]
        room = (errors[g_block] < self.budget[g_block])[:, None] & (g_n < self.n_black)
        loss_g = self.loss_now + (_block_term(errors[g_block] + 1, self.max_errors[g_block])
                                  - _block_term(errors[g_block], self.max_errors[g_block])) / self.n_blocks
        e_g = (1 - lam) * (self.s_sum + self.g_delta) / np.maximum(self.n_black - g_n, 1) + lam * loss_g[:, None]
        e_g[~room | ~np.isfinite(self.g_delta)] = np.inf
        flat = int(np.argmin(e_g))
        if e_g.flat[flat] < best_e:
            g, j = divmod(flat, 8)
            return e_g[g, j], self.g_mods[int(self.cids[g])][j]
        return best_e, move

    def apply(self, move: np.ndarray) -> None:
        """Flip ``move`` ((k, 2) modules) white; rescore the moves whose neighbourhood it changed."""
        d, (i0, i1, j0, j1, new) = self.local_delta(move)
        self.b[move[:, 0], move[:, 1]] = False
        self.current[i0:i1, j0:j1] = new
        self.s_sum += d
        self.n_black -= len(move)
        for r, c in move:
            cid = int(self.cw_id[r, c])
            if not self.erroneous[cid]:
                self.erroneous[cid] = True
                self.errors[self.cmap[r, c, 0]] += 1
                if cid in self.row_of:
                    self.g_delta[self.row_of[cid]] = np.inf
            self.alive[self.cand_index[r, c]] = False
            self.flipped.append((int(r), int(c)))
        self.loss_now = _loss(self.errors, self.max_errors)
        self.energy = (1 - self.lam) * self.s_sum / self.n_black + self.lam * self.loss_now
        # moves within 2 radius of a flip see a changed neighbourhood
        radius = self.radius
        rr0, rr1 = max(move[:, 0].min() - 2 * radius, 0), min(move[:, 0].max() + 2 * radius + 1, self.h)
        cc0, cc1 = max(move[:, 1].min() - 2 * radius, 0), min(move[:, 1].max() + 2 * radius + 1, self.w)
        near = self.cand_index[rr0:rr1, cc0:cc1]
        near = near[near >= 0]
        for t in near:
            if self.alive[t]:
                self.delta[t] = self.local_delta(self.cand[t : t + 1])[0]
        if self.search == "codeword":
            for cid in {int(self.cand_cw[t]) for t in near}:
                if not self.erroneous[cid]:
                    self.update_group(cid)


def optimize(
    symbol: QRSymbol,
    intensity_model: IntensityModel,
    *,
    lam: float = DEFAULT_LAM,
    reserve: int = DEFAULT_RESERVE,
    seed: int = DEFAULT_SEED,
    steps: Sequence[str] = STEPS,
    search: str = DEFAULT_SEARCH,
) -> ModuleResult:
    """Make the black modules of a symbol darker: mask, padding, then the paper's flips.

    Parameters
    ----------
    symbol : QRSymbol
        From :func:`carve.qr.encode`.
    intensity_model : callable
        ``model(matrix (h, w) bool) -> (h, w) float``, intensity per module, lower is
        darker, outside the matrix white. With a ``radius`` attribute (modules: a
        flip changes intensities only that far) flips are scored on small windows;
        without, every candidate costs a full call. :class:`NeighbourhoodModel` is the
        fast proxy; check results with :class:`AOModel`.
    lam : float in [0, 1]
        Weight of the error-budget term L(Q).
    reserve : int >= 0
        Correctable codewords left unspent in each block.
    seed : int >= 0
        Order of the candidate flips and padding codewords (ties).
    steps : sequence of {'mask', 'padding', 'flips'}
        Which steps run (all by default, always in that order).
    search : {'codeword', 'module'}
        Moves of the flip step: ``'module'`` flips one module a move (the paper);
        ``'codeword'`` also weighs the best run of flips inside a fresh codeword as
        one move (its L(Q) cost is paid once), so it finds flips one-module moves
        never start. Same energy, same budget.

    Returns
    -------
    ModuleResult
    """
    if not isinstance(symbol, QRSymbol):
        raise InputError(f"symbol must be a QRSymbol from carve.qr.encode, got {type(symbol).__name__}")
    if not callable(intensity_model):
        raise InputError("intensity_model must be callable: model(matrix) -> (h, w) intensities")
    lam = float(lam)
    if not 0.0 <= lam <= 1.0:
        raise InputError(f"lam must lie in [0, 1], got {lam}")
    check_nonnegative_int(reserve, "reserve (codewords)")
    check_seed(seed)
    if isinstance(steps, str):
        steps = (steps,)
    for s in steps:
        validate_method(s, STEPS, "optimization step")
    validate_method(search, FLIP_SEARCHES, "flip search")
    rng = np.random.default_rng(seed)
    max_errors = np.array([blk.max_errors for blk in symbol.blocks])
    budget = np.maximum(max_errors - int(reserve), 0)
    zeros = np.zeros(len(symbol.blocks), dtype=np.int64)
    white = _model_values(intensity_model, np.zeros_like(symbol.matrix, dtype=bool))
    kernel = getattr(intensity_model, "kernel", None)
    if kernel is None:
        kernel = NeighbourhoodModel().kernel

    def energy_of(sym: QRSymbol) -> float:
        vals = _model_values(intensity_model, sym.matrix)
        return module_energy(sym.matrix, vals, white, zeros, max_errors, lam=lam)

    stages = [_stage("original", symbol.mask, symbol.matrix, intensity_model, white, zeros, max_errors, lam)]
    current = symbol
    if "mask" in steps or "padding" in steps:
        data = [symbol.data_codewords(k) for k in range(len(symbol.blocks))]
        masks = range(N_MASKS) if "mask" in steps else (symbol.mask,)
        variants = [symbol if m == symbol.mask else with_codewords(symbol, data, mask=m) for m in masks]
        if "mask" in steps:
            current = min(variants, key=energy_of)
            stages.append(_stage("mask", current.mask, current.matrix, intensity_model, white, zeros, max_errors, lam))
        if "padding" in steps:
            pool = variants
            kernel = np.asarray(kernel, dtype=np.float64)
            plan = _padding_plan(symbol, kernel)
            padded = [_optimize_padding(v, kernel, plan, rng) for v in pool]
            best = min(padded, key=energy_of)
            if energy_of(best) < energy_of(current):
                current = best
            stages.append(
                _stage("padding", current.mask, current.matrix, intensity_model, white, zeros, max_errors, lam)
            )
    if "flips" in steps:
        matrix, flipped, e0, e1, errors = _flip_greedy(current, intensity_model, lam, budget, rng, search)
        stages.append(_stage("flips", current.mask, matrix, intensity_model, white, errors, max_errors, lam))
    else:
        matrix, flipped, errors = np.array(current.matrix), np.zeros((0, 2), dtype=np.int64), zeros
        values = _model_values(intensity_model, matrix)
        e0 = e1 = module_energy(matrix, values, values, zeros, max_errors, lam=lam)
    matrix = np.ascontiguousarray(matrix)
    matrix.setflags(write=False)
    flipped.setflags(write=False)
    return ModuleResult(
        symbol=current,
        matrix=matrix,
        flipped=flipped,
        energy_before=float(e0),
        energy_after=float(e1),
        budget_used=tuple(int(e) for e in errors),
        budget=tuple(int(x) for x in budget),
        stages=tuple(stages),
    )
