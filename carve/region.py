"""Choose where a code goes when the user names no point: the flattest carvable region.

A code is read undistorted only along its view direction ``d``; seen ``t`` degrees off
``d``, every point shifts by its depth along ``d`` times ``sin t``. A plane only shears
the code, which decoders undo (they fit one homography); what the surface leaves after
its best plane bends the rows and columns, which they do not (see
:class:`carve.surface.PlaneDeviation`). So the region a user wants by default is the one
whose surface strays least from a plane, among those open to the room's light (a flat floor
at the bottom of a vase is flat but dim: :data:`MIN_OPENNESS`) and deep enough for pockets.

:func:`find_region` samples candidate points evenly over the surface, looks at each
squarely (against the mean normal of the patch around it), screens every candidate's
module grid at one sample a module in a few batched ray queries, with the same checks
:func:`carve.surface.project_grid` makes (scaled to the coarser grid), moves refused
candidates that only just left their patch once away from its edge, turns the view
direction of the best ones to the normal of their points' best-fit plane, polishes the
best few by small moves across the view, and verifies the winners with
:func:`~carve.surface.project_grid` at the requested samples.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from carve.mesh import check_closed
from carve.placement import (
    _NORMAL_AGREEMENT_COS,
    DEFAULT_MODULE_SIZE,
    DEFAULT_QUIET_ZONE,
    DEFAULT_SAMPLES,
    NORMAL_RADIUS_MODULES,
    UP_SWITCH_COS,
    Placement,
    check_grid,
    check_module_size,
    placement_for,
)
from carve.surface import (
    GRID_CLEARANCE_MM,
    MAX_DEPTH_JUMP_MODULES,
    MAX_STRETCH,
    MIN_USEFUL_DEPTH_MM,
    MIN_WALL_MM,
    POINT_TOLERANCE_MODULES,
    PlaneDeviation,
    SurfaceSamples,
    plane_deviation,
    project_grid,
)
from sim.checks import as_direction, check_positive_int, check_seed
from sim.errors import PlacementError
from sim.irradiance import ambient_occlusion
from sim.rays import engine_for, even_slices, parallel_map

__all__ = [
    "DEFAULT_CANDIDATES",
    "SCREEN_SAMPLES",
    "REFINE_ROUNDS",
    "REFINE_TOP",
    "REFINE_GAIN_MM",
    "VERIFY_TOP",
    "POLISH_STEPS",
    "POLISH_TOP",
    "POLISH_DIRECTIONS",
    "POLISH_SPREAD",
    "REPAIR_FAR",
    "REPAIR_MAX",
    "PREFERRED_DEPTH_MM",
    "MIN_OPENNESS",
    "OPENNESS_RAYS",
    "PEAK_TIE_MM",
    "RMS_TIE_MM",
    "DEPTH_TIE_MM",
    "SCREEN_STRETCH_SLACK",
    "REPORT_TILT_DEG",
    "SIDE_DEG",
    "Region",
    "find_region",
]

#: Candidate points sampled evenly over the surface (before those facing away from a fixed
#: direction are dropped). On the 150 mm bunny only about one in twelve is carvable.
DEFAULT_CANDIDATES = 800
#: Samples a module side of the batched screen (the final check uses the requested samples).
SCREEN_SAMPLES = 1
#: Rounds turning the view direction to minus the normal of the best-fit plane of the
#: region's points (without a fixed direction); each candidate keeps its best round.
REFINE_ROUNDS = 2
#: A refined direction replaces the previous one only if it lowers the peak by more than this
#: (mm): a flat face keeps its exact normal, without the rounding of an eigenvector.
REFINE_GAIN_MM = 1e-6
#: Best screened candidates refined.
REFINE_TOP = 32
#: Polish: the best POLISH_TOP regions move by these fractions of the code's width (quiet
#: zone included), POLISH_DIRECTIONS ways across the view, and are screened and refined again.
POLISH_STEPS = (0.16, 0.08, 0.04)
POLISH_TOP = 6
#: Polished regions lie at least this fraction of the code's width apart (else the best few
#: are often one cluster and the search sticks in one valley).
POLISH_SPREAD = 0.25
POLISH_DIRECTIONS = 8
#: Repair: a refused candidate whose grid missed the mesh or met surface farther than
#: REPAIR_FAR code widths from the point's depth, on less than REPAIR_MAX of its samples, is
#: moved once away from those samples by their share of the width (at most REPAIR_MAX).
REPAIR_FAR = 0.25
REPAIR_MAX = 0.35
#: Best refined candidates projected at the requested samples; the best of those accepted wins.
VERIFY_TOP = 4
#: A region whose thinnest allowed pocket depth (mm) is below this ranks after every region
#: that allows it: uniform 3 mm pockets were what path-traced decoders needed on a flat
#: plate (DESIGN.md), and depth optimization needs room above the depth it settles on.
PREFERRED_DEPTH_MM = 3.0
#: A region whose centre sees less than this share of the sky (ambient occlusion of the
#: uncarved surface: 1 on an open plane) ranks after every more open one, thin or not: its
#: white modules read dim and its pockets gain little contrast (the floor inside a vase,
#: a recess). The bench's bunny regions see 0.9 or more.
MIN_OPENNESS = 0.7
#: Ray directions of that check (one fixed set).
OPENNESS_RAYS = 64
#: Peak deviations (mm) within this of the best count as equal, and RMS breaks the tie.
PEAK_TIE_MM = 0.1
#: RMS deviations (mm) within this of the best among those count as equal; then the region
#: with the larger thinnest maximal depth wins.
RMS_TIE_MM = 0.05
#: The screen has one face normal a module where the final check averages ``samples**2``:
#: it lets modules stretch this much further so a bumpy facet does not refuse a good region.
SCREEN_STRETCH_SLACK = 1.15
#: Tilt (degrees) at which :meth:`Region.describe` reports the bend: where decoders fail
#: on regions 5-9 mm off plane (V4, 1.2 mm modules, the bunny).
REPORT_TILT_DEG = 20.0
#: Thinnest allowed depths (mm) within this of the deepest among the rest count as equal;
#: then the view most from above wins.
DEPTH_TIE_MM = 0.5
#: A view direction within this many degrees of a world axis names the side in describe().
SIDE_DEG = 10.0
#: Candidates screened per batch of rays (bounds memory: ~1,700 rays each for Version 4).
_BATCH = 256
#: ... and at least as many batches as ray threads where each keeps this many candidates: the
#: batches are screened side by side, each tracing on its own thread, so that one batch's
#: array work runs while another's rays are traced (the bench's bunny, Version 4: 1.45 -> 1.05 s
#: a search).
_MIN_BATCH = 16

# refusal reasons of the screen, in the order project_grid checks them
_MISS, _HIDDEN, _BACK, _JUMP, _STEEP, _THIN = (
    "leave the mesh",
    "are hidden by another part of the mesh",
    "see the surface from behind",
    "are not one continuous patch",
    "are too steep",
    "are too thin",
)


@dataclass(frozen=True, eq=False)
class Region:
    """The region :func:`find_region` chose.

    Attributes
    ----------
    placement : Placement
        At the requested module size, quiet zone and samples.
    surface : SurfaceSamples
        The grid projected there at those samples (``surface.problems`` is empty).
    deviation : PlaneDeviation
        Of ``surface``: how far the region strays from its best plane along ``d``.
    candidates : int
        Candidate points screened.
    carvable : int
        Of those, how many passed the screen.
    fixed_direction : bool
        The view direction was given, not searched.
    openness : float
        Ambient occlusion of the uncarved surface at the code's centre (1: open sky).
    seconds : float
        Wall time of the search.
    """

    placement: Placement
    surface: SurfaceSamples
    deviation: PlaneDeviation
    candidates: int
    carvable: int
    fixed_direction: bool
    openness: float
    seconds: float

    @property
    def max_depth_min(self) -> float:
        """Thinnest allowed pocket depth over the symbol (mm)."""
        return self.surface.max_depth_min

    @property
    def side(self) -> str | None:
        """The side of the mesh the code faces, ``'top (+Z)'``, ``'+X side'``, ..., or None.

        Named when the view direction lies within :data:`SIDE_DEG` of a world axis.
        """
        d = self.placement.d
        axis = int(np.argmax(np.abs(d)))
        if abs(d[axis]) < math.cos(math.radians(SIDE_DEG)):
            return None
        facing = "-+"[int(d[axis] < 0)] + "XYZ"[axis]  # the code faces against d
        return {"+Z": "top (+Z)", "-Z": "bottom (-Z)"}.get(facing, f"{facing} side")

    def describe(self) -> str:
        """One sentence naming the point, the direction, the deviation and the bend at 20 degrees."""
        p, d, dev = self.placement.point, self.placement.direction, self.deviation
        how = "along the given direction" if self.fixed_direction else "looking squarely at it"
        on = f" on the {self.side} of the mesh" if self.side else ""
        return (
            f"the flattest of {self.carvable} carvable regions ({self.candidates} tried, {how}){on}: "
            f"centre ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm, view direction "
            f"({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}); {dev.peak_mm:.2f} mm off its best plane "
            f"peak-to-peak (RMS {dev.rms_mm:.2f} mm), a {dev.bend_modules(REPORT_TILT_DEG):.1f}-module "
            f"bend seen {REPORT_TILT_DEG:g} degrees off axis; room for pockets {self.max_depth_min:.1f} mm "
            f"deep everywhere; its centre sees {100 * self.openness:.0f}% of the sky"
        )


@dataclass(frozen=True)
class _Screened:
    """Screen results of k candidates (arrays of length k)."""

    ok: np.ndarray  # (k,) bool
    reason: np.ndarray  # (k,) object: first refusal, or ""
    peak: np.ndarray  # (k,) float, mm (inf when refused)
    rms: np.ndarray  # (k,) float, mm
    max_depth_min: np.ndarray  # (k,) float, mm
    plane_dir: np.ndarray  # (k, 3): minus the normal of the best-fit plane of the symbol points
    shift: np.ndarray  # (k, 2) mm in (u, v): a move away from where the grid left the patch (0 if none)


def _frames(dirs: np.ndarray, up) -> tuple[np.ndarray, np.ndarray]:
    """Unit ``u``, ``v`` (k, 3) for view directions ``dirs`` (k, 3), as Placement builds them."""
    k = len(dirs)
    if up is None:
        ups = np.where(np.abs(dirs[:, 2:3]) > UP_SWITCH_COS, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    else:
        ups = np.broadcast_to(up, (k, 3)).copy()
        # a given up nearly along d cannot orient the grid: the default does there
        near = np.abs(np.einsum("ij,ij->i", ups, dirs)) > UP_SWITCH_COS
        ups[near] = np.where(np.abs(dirs[near, 2:3]) > UP_SWITCH_COS, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    v = ups - dirs * np.einsum("ij,ij->i", ups, dirs)[:, None]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.cross(dirs, v), v


def _patch_normals(mesh: trimesh.Trimesh, points: np.ndarray, faces: np.ndarray, radius: float) -> np.ndarray:
    """Mean outward normals near surface points, by the rule of carve.placement.surface_normal_near.

    Batched through a k-d tree of face centres (that function scans every face per point).
    """
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    weighted = normals * np.asarray(mesh.area_faces)[:, None]
    tree = cKDTree(np.asarray(mesh.triangles_center))
    out = np.empty((len(points), 3))
    for c, (near, face) in enumerate(zip(tree.query_ball_point(points, radius), faces)):
        near = np.asarray(near, dtype=np.int64)
        ref = normals[face]
        use = near[normals[near] @ ref >= _NORMAL_AGREEMENT_COS]
        mean = weighted[use].sum(axis=0) + (0.0 if np.any(use == face) else weighted[face])
        length = np.linalg.norm(mean)
        out[c] = mean / length if length > 1e-12 else ref
    return out


def _screen(
    engine,
    hull: np.ndarray,
    points: np.ndarray,
    dirs: np.ndarray,
    up,
    *,
    modules: int,
    module_size: float,
    quiet_zone: int,
    screen_samples: int,
    jump_limit: float,
    max_stretch: float,
    min_wall: float,
    min_depth: float,
) -> _Screened:
    """Project k candidate grids at ``screen_samples`` in one ray batch and check them.

    The checks are project_grid's, in its order; ``jump_limit`` (mm) is already scaled to
    the screen's sample pitch and ``max_stretch`` may include a slack.
    """
    k, n, q, s, m = len(points), modules, quiet_zone, screen_samples, module_size
    total = n + 2 * q
    probe = Placement(point=(0.0, 0.0, 0.0), direction=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0),
                      module_size=m, quiet_zone=q, samples=s)
    x, y = probe.sample_xy(n, quiet_zone=True)  # (total, total, s, s), the same in every frame
    gx = np.append(x.reshape(-1), 0.0)  # the last ray goes through the point itself
    gy = np.append(y.reshape(-1), 0.0)
    u, v = _frames(dirs, up)
    hit, depth, normals = _cast_screen(engine, hull, points, dirs, u, v, gx, gy)

    reason = np.full(k, "", dtype=object)

    def refuse(mask: np.ndarray, why: str) -> None:
        reason[(reason == "") & mask] = why

    refuse(~hit.all(axis=1), _MISS)
    refuse(depth[:, -1] < -POINT_TOLERANCE_MODULES * m, _HIDDEN)
    cos = -np.matmul(normals[:, :-1], dirs[:, :, None])[..., 0]
    refuse((hit[:, :-1] & ~(cos > 0)).any(axis=1), _BACK)
    refuse(_screen_jump(depth, total, s) > jump_limit, _JUMP)
    sym = (slice(None), slice(q, q + n), slice(q, q + n))
    refuse(_screen_steep(normals, dirs, sym, total, s, max_stretch), _STEEP)

    # symbol samples of the candidates still in: their 3D points and the thickness behind them
    depth_sym = depth[:, :-1].reshape(k, total, total, s, s)[sym].reshape(k, -1)
    xs = x[q:q + n, q:q + n].reshape(-1)
    ys = y[q:q + n, q:q + n].reshape(-1)
    pts_sym = points[:, None, :] + xs[None, :, None] * u[:, None] + ys[None, :, None] * v[:, None] \
        + np.nan_to_num(depth_sym)[..., None] * dirs[:, None, :]
    nrm_sym = normals[:, :-1].reshape(k, total, total, s, s, 3)[sym].reshape(k, -1, 3)
    max_depth_min, thin = _screen_thickness(engine, pts_sym, nrm_sym, dirs, np.flatnonzero(reason == ""),
                                            min_wall, min_depth)
    refuse(thin, _THIN)

    ok = reason == ""
    peak, rms, axis = _screen_planes(depth_sym, pts_sym, xs, ys, dirs, ok)
    shift = _repair_shift(hit, depth, cos, gx, gy, reason, total * m, max_stretch)
    return _Screened(ok=ok, reason=reason, peak=peak, rms=rms, max_depth_min=max_depth_min, plane_dir=axis,
                     shift=shift)


def _cast_screen(engine, hull: np.ndarray, points: np.ndarray, dirs: np.ndarray, u: np.ndarray, v: np.ndarray,
                 gx: np.ndarray, gy: np.ndarray):
    """First hits of every candidate's grid rays (offsets ``gx``, ``gy`` mm along its ``u``,
    ``v``) from a plane in front of the whole mesh: (hit (k, r), depth (k, r) mm behind the
    point's plane, nan where missed, normals (k, r, 3))."""
    # the grid plane starts in front of every vertex (the hull's vertices bound the same max)
    lead = np.einsum("ij,ij->i", points, dirs) - (hull @ dirs.T).min(axis=0)
    start = np.maximum(lead, 0.0) + GRID_CLEARANCE_MM
    # the rays as the engine takes them (its frame, float32), built once: k x r rays of 3.4 M a search
    k, r = len(points), len(gx)
    centre = points - start[:, None] * dirs - engine.center
    origins = (centre[:, None, :] + gx[None, :, None] * u[:, None, :] + gy[None, :, None] * v[:, None, :])
    triangle, far = engine.intersect_prepared(origins.astype(np.float32).reshape(-1, 3),
                                              np.repeat(dirs.astype(np.float32), r, axis=0))
    hit = (triangle >= 0).reshape(k, r)
    depth = np.where(hit, far.reshape(k, r) - start[:, None], np.nan)
    return hit, depth, engine.hit_normals(triangle).reshape(k, r, 3)


def _screen_jump(depth: np.ndarray, total: int, s: int) -> np.ndarray:
    """(k,) largest depth step (mm) between neighbouring grid samples of each candidate."""
    k = len(depth)
    grid = depth[:, :-1].reshape(k, total, total, s, s).transpose(0, 1, 3, 2, 4).reshape(k, total * s, total * s)
    with np.errstate(invalid="ignore"):
        return np.maximum(np.nanmax(np.abs(np.diff(grid, axis=1)), axis=(1, 2), initial=0.0),
                          np.nanmax(np.abs(np.diff(grid, axis=2)), axis=(1, 2), initial=0.0))


def _screen_steep(normals: np.ndarray, dirs: np.ndarray, sym, total: int, s: int, max_stretch: float) -> np.ndarray:
    """(k,) bool: a symbol module of the candidate stretches beyond ``max_stretch``."""
    k = len(normals)
    n_sym = normals[:, :-1].reshape(k, total, total, s, s, 3)[sym].sum(axis=(3, 4))
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_mod = -np.matmul(n_sym, dirs[:, None, :, None])[..., 0] / np.sqrt(np.sum(n_sym * n_sym, axis=-1))
        stretch = np.where(cos_mod > 0, 1.0 / cos_mod, np.inf)
    return (np.nan_to_num(stretch, nan=np.inf) > max_stretch).any(axis=(1, 2))


def _screen_thickness(engine, pts_sym: np.ndarray, nrm_sym: np.ndarray, dirs: np.ndarray, alive: np.ndarray,
                      min_wall: float, min_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """For the ``alive`` candidates, the thickness along d behind their symbol samples:
    ((k,) thinnest allowed pocket depth, mm, (k,) bool too thin or open)."""
    k = len(pts_sym)
    max_depth_min = np.zeros(k)
    thin = np.zeros(k, dtype=bool)
    if not len(alive):
        return max_depth_min, thin
    entry = pts_sym[alive].reshape(-1, 3)
    dd = np.repeat(dirs[alive], pts_sym.shape[1], axis=0)
    nrm = nrm_sym[alive].reshape(-1, 3)
    cos_e = np.clip(-np.einsum("ij,ij->i", nrm, dd), 0.05, 1.0)
    step = engine.ray_offset(entry) / cos_e
    out = engine.first_hit(entry + step[:, None] * dd, dd)
    thick = np.where(out.hit, out.distance + step, np.inf).reshape(len(alive), -1)
    closed = np.isfinite(thick).all(axis=1)
    md = np.clip(thick - min_wall, 0.0, None).min(axis=1)
    max_depth_min[alive] = np.where(closed, md, 0.0)
    thin[alive] = ~closed | (md < min_depth)
    return max_depth_min, thin


def _screen_planes(depth_sym: np.ndarray, pts_sym: np.ndarray, xs: np.ndarray, ys: np.ndarray, dirs: np.ndarray,
                   ok: np.ndarray):
    """Each candidate's deviation from its best plane, (k,) peak and RMS (mm, inf where
    refused), and the best-fit plane of its 3D points: (k, 3) its normal turned along d."""
    # least-squares plane of depth over (x, y): one pseudo-inverse serves every candidate
    a = np.column_stack([xs, ys, np.ones_like(xs)])
    resid = depth_sym - np.nan_to_num(depth_sym) @ np.linalg.pinv(a).T @ a.T
    peak = np.where(ok, np.ptp(np.nan_to_num(resid), axis=1), np.inf)
    rms = np.where(ok, np.sqrt(np.mean(np.nan_to_num(resid) ** 2, axis=1)), np.inf)
    # best-fit plane of the 3D points: its normal (smallest principal axis), turned along d
    centred = pts_sym - pts_sym.mean(axis=1, keepdims=True)
    _w, vecs = np.linalg.eigh(np.matmul(centred.transpose(0, 2, 1), centred))
    axis = vecs[:, :, 0]
    axis = np.where((np.einsum("ij,ij->i", axis, dirs) < 0)[:, None], -axis, axis)
    return peak, rms, axis


def _repair_shift(hit: np.ndarray, depth: np.ndarray, cos: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                  reason: np.ndarray, width: float, max_stretch: float) -> np.ndarray:
    """(k, 2) mm in (u, v): where a refused grid left its patch (missed, or met a surface far
    from the point's, or steep) on a small share of its samples, a move away from there; 0 else."""
    far = ~hit[:, :-1] | (np.abs(np.nan_to_num(depth[:, :-1], nan=np.inf) - depth[:, -1:]) > REPAIR_FAR * width) \
        | (np.nan_to_num(cos, nan=0.0) < 1.0 / max_stretch)
    frac = far.mean(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = np.where(far, gx[None, :-1], 0.0).sum(axis=1) / far.sum(axis=1)
        cy = np.where(far, gy[None, :-1], 0.0).sum(axis=1) / far.sum(axis=1)
    norm = np.hypot(cx, cy)
    size = np.minimum(frac * width, REPAIR_MAX * width)
    movable = (reason != "") & (frac > 0) & (frac < REPAIR_MAX) & (norm > 1e-9) & np.isin(reason, (_MISS, _JUMP, _STEEP))
    return np.where(movable[:, None], -np.column_stack([cx, cy]) / np.where(norm > 1e-9, norm, 1.0)[:, None]
                    * size[:, None], 0.0)


def _screen_all(engine, hull, points, dirs, up, **kw) -> _Screened:
    """:func:`_screen` in batches of at most :data:`_BATCH` candidates (of similar size, as many
    as the ray threads where :data:`_MIN_BATCH` fill each), screened side by side on the ray
    engine's threads; a candidate's screen is its own, however the batches fall."""
    n = len(points)
    batches = even_slices(n, max(-(-n // _BATCH), min(engine.threads, n // _MIN_BATCH)))
    parts = parallel_map(lambda b: _screen(engine, hull, points[b], dirs[b], up, **kw), batches, engine.threads)
    if not parts:
        empty = np.zeros(0)
        return _Screened(np.zeros(0, bool), np.zeros(0, object), empty, empty, empty, np.zeros((0, 3)),
                         np.zeros((0, 2)))
    return _Screened(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Screened.__dataclass_fields__))


def _spread(points: np.ndarray, order: np.ndarray, count: int, gap: float) -> np.ndarray:
    """The first ``count`` of ``order`` that lie at least ``gap`` (mm) from every one picked before."""
    picked: list[int] = []
    for c in order:
        if all(np.linalg.norm(points[c] - points[p]) >= gap for p in picked):
            picked.append(int(c))
            if len(picked) == count:
                break
    return np.asarray(picked, dtype=np.int64)


def _openness(mesh: trimesh.Trimesh, points: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(k,) ambient occlusion of the uncarved surface at each candidate's point, seen along its d."""
    if not len(points):
        return np.zeros(0)
    hits = engine_for(mesh).first_hit(points - GRID_CLEARANCE_MM * dirs, dirs)
    normals = np.where(hits.hit[:, None], hits.normals, -dirs)
    normals = np.where((np.einsum("ij,ij->i", normals, dirs) > 0)[:, None], -normals, normals)
    at = np.where(hits.hit[:, None], hits.points, points)
    return ambient_occlusion(mesh, at, normals, n_rays=OPENNESS_RAYS, seed=0)


def _rank(peak: np.ndarray, rms: np.ndarray, max_depth_min: np.ndarray, dirs: np.ndarray,
          preferred_depth: float, openness: np.ndarray | None = None, max_peak: float | None = None) -> np.ndarray:
    """Indices of the finite-peak candidates from best to worst.

    Open before dim (``openness`` below :data:`MIN_OPENNESS`), within ``max_peak`` (mm, the
    most bend the views of the viewing conditions read) before beyond it, roomy before thin
    (``max_depth_min`` below ``preferred_depth``), then least peak; peaks within
    :data:`PEAK_TIE_MM` of the best count as equal and the least RMS decides, RMS within
    :data:`RMS_TIE_MM` likewise and the deepest allowed pocket decides, depths within
    :data:`DEPTH_TIE_MM` likewise and the view most from above (the top of the part as it
    lies) decides.
    """
    dim = np.zeros(len(peak), dtype=bool) if openness is None else np.asarray(openness) < MIN_OPENNESS
    bent = np.zeros(len(peak), dtype=bool) if max_peak is None else np.asarray(peak) > max_peak
    tier = 4 * dim.astype(int) + 2 * bent.astype(int) + (np.asarray(max_depth_min) < preferred_depth).astype(int)
    order: list[int] = []
    left = np.flatnonzero(np.isfinite(peak))
    while len(left):
        pool = left[tier[left] == tier[left].min()]
        pool = pool[peak[pool] <= peak[pool].min() + PEAK_TIE_MM]
        pool = pool[rms[pool] <= rms[pool].min() + RMS_TIE_MM]
        pool = pool[max_depth_min[pool] >= max_depth_min[pool].max() - DEPTH_TIE_MM]
        best = int(pool[np.argmin(dirs[pool, 2])])
        order.append(best)
        left = left[left != best]
    return np.asarray(order, dtype=np.int64)


class _Search:
    """Screening and direction refinement of candidate regions with fixed settings."""

    def __init__(self, engine, hull, up, kw: dict, preferred_depth: float, rounds: int):
        self.engine, self.hull, self.up, self.kw = engine, hull, up, kw
        self.preferred_depth, self.rounds = preferred_depth, rounds

    def screen(self, points: np.ndarray, dirs: np.ndarray) -> _Screened:
        return _screen_all(self.engine, self.hull, points, dirs, self.up, **self.kw)

    def refine(self, points, dirs, plane_dir, scores):
        """Turn each candidate's d to its best-fit plane's normal ``rounds`` times; keep its best round.

        Returns the best directions (k, 3) and their (peak, rms, max_depth_min) arrays.
        """
        best_d = np.array(dirs, dtype=np.float64)
        best = tuple(np.array(a, dtype=np.float64) for a in scores)
        plane = np.asarray(plane_dir, dtype=np.float64)
        for _ in range(self.rounds):
            if not len(best_d):
                break
            again = self.screen(points, plane)
            better = again.ok & (again.peak < best[0] - REFINE_GAIN_MM)
            best_d[better] = plane[better]
            for arr, new in zip(best, (again.peak, again.rms, again.max_depth_min)):
                arr[better] = new[better]
            plane = np.where(again.ok[:, None], again.plane_dir, plane)
        return best_d, best

    def moved(self, points: np.ndarray, dirs: np.ndarray, radius: float):
        """Surface points :data:`POLISH_DIRECTIONS` ways ``radius`` (mm) across each view, with its d."""
        angles = 2.0 * np.pi * np.arange(POLISH_DIRECTIONS) / POLISH_DIRECTIONS
        ring = radius * np.column_stack([np.cos(angles), np.sin(angles)])
        return self.shifted(np.repeat(points, POLISH_DIRECTIONS, axis=0), np.repeat(dirs, POLISH_DIRECTIONS, axis=0),
                            np.tile(ring, (len(points), 1)))

    def shifted(self, points: np.ndarray, dirs: np.ndarray, shift: np.ndarray):
        """The surface points seen along each d at ``shift`` (k, 2) mm in (u, v) off each point."""
        u, v = _frames(dirs, self.up)
        d = dirs
        target = points + shift[:, :1] * u + shift[:, 1:] * v
        lead = np.einsum("ij,ij->i", target, d) - (self.hull @ d.T).min(axis=0)
        start = np.maximum(lead, 0.0) + GRID_CLEARANCE_MM
        hits = self.engine.first_hit(target - start[:, None] * d, d)
        return hits.points[hits.hit], d[hits.hit]


def find_region(
    mesh: trimesh.Trimesh,
    modules: int,
    *,
    module_size: float = DEFAULT_MODULE_SIZE,
    quiet_zone: int = DEFAULT_QUIET_ZONE,
    samples: int = DEFAULT_SAMPLES,
    direction=None,
    up=None,
    n_candidates: int = DEFAULT_CANDIDATES,
    seed: int = 0,
    min_wall: float = MIN_WALL_MM,
    min_depth: float = MIN_USEFUL_DEPTH_MM,
    max_stretch: float = MAX_STRETCH,
    max_jump_modules: float = MAX_DEPTH_JUMP_MODULES,
    preferred_depth: float = PREFERRED_DEPTH_MM,
    refine_rounds: int = REFINE_ROUNDS,
    max_peak: float | None = None,
) -> Region:
    """The flattest region of ``mesh`` that can carry a code of ``modules`` modules a side.

    Candidate points are sampled evenly over the surface (seeded). Each is looked at
    against the mean normal of the patch around it (or along ``direction``), and its
    module grid, quiet zone included, is screened at one sample a module with the checks
    of :func:`carve.surface.project_grid`: the largest depth step allowed between
    neighbouring samples is scaled by the ratio of sample pitches, so a smooth slope the
    final check accepts is not refused by the coarser screen. A refused candidate whose
    grid only just left its patch (missed the mesh, met far surface or steep faces on a
    small share of its samples) is moved once away from those samples and screened again.
    Candidates are ranked by the peak-to-peak deviation of their points from their best
    plane along ``d``, then its RMS, then the larger thinnest allowed pocket depth, then
    the view most from above (ties within :data:`PEAK_TIE_MM`, :data:`RMS_TIE_MM`,
    :data:`DEPTH_TIE_MM`); a region whose thinnest allowed depth is below
    ``preferred_depth`` ranks after every region that allows it. Without ``direction``,
    the best :data:`REFINE_TOP` turn their view direction to minus the normal of their
    points' best-fit plane, ``refine_rounds`` times (each keeps its best round). Then the
    best :data:`POLISH_TOP` regions, spread apart, move by each of :data:`POLISH_STEPS`
    of the code's width :data:`POLISH_DIRECTIONS` ways and are screened and refined
    again. The best :data:`VERIFY_TOP` are finally projected with
    :func:`~carve.surface.project_grid` at ``samples``; the best accepted one wins (the
    next ones are tried until one is accepted). About 1 s for a Version 4 code on the
    150 mm bunny (7k faces) on two cores.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed mesh with outward normals (:func:`carve.mesh.check_closed`).
    modules : int, >= 1
        Symbol side in modules (``17 + 4 * version``).
    module_size : float, mm, in :data:`carve.placement.MODULE_SIZE_RANGE_MM`
    quiet_zone : int, modules, >= 0
    samples : int, >= 1
        Samples a module side of the returned placement and surface.
    direction : (3,) float, optional
        Fixed view direction (into the surface); only candidates facing it are tried and
        it is not refined. Default: searched per candidate.
    up : (3,) float, optional
        Image up vector; default :func:`carve.placement.default_up` (also where the given
        one lies within acos(UP_SWITCH_COS) of a candidate's direction).
    n_candidates : int, >= 1
        Candidate points sampled (:data:`DEFAULT_CANDIDATES`).
    seed : int, >= 0
        Seed of the candidate sampling: the same inputs give the same region.
    min_wall, min_depth, max_stretch, max_jump_modules
        As for :func:`~carve.surface.project_grid`.
    preferred_depth : float, mm, >= 0
        See above (:data:`PREFERRED_DEPTH_MM`).
    refine_rounds : int, >= 0
    max_peak : float, mm, optional
        Peak-to-peak relief off the best plane beyond which a region ranks after every
        region within it (viewing conditions: :func:`carve.room.max_peak_for`).

    Returns
    -------
    Region

    Raises
    ------
    MeshError
        The mesh is not a closed volume with outward normals (the message says why).
    PlacementError
        No candidate region can be carved; the message says what refused most and what
        to change (a lower version, smaller modules, a point given with ``--at``). Also
        a bad module size, quiet zone, samples, direction or up vector.
    InputError
        ``n_candidates`` or ``seed`` is not a valid integer.

    Examples
    --------
    A 10 mm plate with a ball through one end: the code goes on a flat end, seen squarely.

    >>> import trimesh
    >>> plate = trimesh.creation.box(bounds=[(0, 0, 0), (80, 40, 10)])
    >>> ball = trimesh.creation.icosphere(subdivisions=3, radius=12).apply_translation((68, 20, 5))
    >>> mesh = trimesh.boolean.union([plate, ball], engine="manifold")
    >>> region = find_region(mesh, 21, module_size=0.8, samples=1, n_candidates=100)
    >>> abs(region.placement.direction[2]), region.placement.point[0] < 40, round(region.deviation.peak_mm, 3)
    (1.0, True, 0.0)
    """
    t0 = time.perf_counter()
    # a mesh wound inward hides every candidate behind its own faces: name that, not the hiding
    check_closed(mesh)
    n, n_candidates, seed, rounds, module_size = _check_search(
        modules, n_candidates, seed, refine_rounds, module_size, max_jump_modules, preferred_depth,
        quiet_zone, samples)
    fixed = None if direction is None else as_direction(direction, "direction", PlacementError)
    up_vec = None if up is None else as_direction(up, "up", PlacementError)
    points, dirs = _candidates(mesh, n_candidates, seed, fixed, max_stretch, module_size)
    hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64) if len(mesh.vertices) > 64 \
        else np.asarray(mesh.vertices, dtype=np.float64)
    # the depth-jump limit is per sample step: scaled by the pitch ratio, a smooth slope the
    # final check at `samples` accepts passes the coarser screen too
    kw = {"modules": n, "module_size": float(module_size), "quiet_zone": int(quiet_zone),
          "screen_samples": SCREEN_SAMPLES, "max_stretch": max_stretch * SCREEN_STRETCH_SLACK,
          "jump_limit": max_jump_modules * module_size * samples / SCREEN_SAMPLES,
          "min_wall": min_wall, "min_depth": min_depth}
    search = _Search(engine_for(mesh), hull, up_vec, kw, preferred_depth, rounds if fixed is None else 0)
    screened, points, dirs, tried, reasons = _screen_and_repair(search, points, dirs)
    if not screened.ok.any():
        raise _nothing_carvable(n, module_size, quiet_zone, tried, reasons, fixed is not None)
    pool = _Pool.of_screened(mesh, screened, points, dirs, tried)
    _refine_best(mesh, search, pool, screened.plane_dir[screened.ok], preferred_depth, max_peak)
    _polish(mesh, search, pool, (n + 2 * quiet_zone) * module_size, preferred_depth, max_peak)
    found = _verified(mesh, pool, pool.ranked(preferred_depth, max_peak), n, up_vec, module_size, quiet_zone,
                      samples, dict(min_wall=min_wall, min_depth=min_depth, max_stretch=max_stretch,
                                    max_jump_modules=max_jump_modules))
    if not found:
        raise _nothing_carvable(n, module_size, quiet_zone, pool.tried, reasons, fixed is not None,
                                screened_ok=pool.carvable)
    found_d = np.array([f[0].d for f in found])
    open_found = _openness(mesh, np.array([f[0].point for f in found]), found_d)  # the snapped points
    pick = _rank(np.array([f[2].peak_mm for f in found]), np.array([f[2].rms_mm for f in found]),
                 np.array([f[1].max_depth_min for f in found]), found_d, preferred_depth, open_found, max_peak)[0]
    placement, surface, deviation = found[pick]
    return Region(placement=placement, surface=surface, deviation=deviation, candidates=pool.tried,
                  carvable=pool.carvable, fixed_direction=fixed is not None, openness=float(open_found[pick]),
                  seconds=time.perf_counter() - t0)


def _check_search(modules, n_candidates, seed, refine_rounds, module_size, max_jump_modules, preferred_depth,
                  quiet_zone, samples) -> tuple[int, int, int, int, float]:
    """The arguments of :func:`find_region`, checked where they enter: (modules, n_candidates,
    seed, refine_rounds, module_size)."""
    if isinstance(modules, bool) or not isinstance(modules, (int, np.integer)) or modules < 1:
        raise PlacementError(f"modules must be an integer >= 1 (21 for QR Version 1), got {modules!r}")
    n_candidates = check_positive_int(n_candidates, "n_candidates")
    seed = check_seed(seed)
    rounds = int(refine_rounds)
    if rounds < 0:
        raise PlacementError(f"refine_rounds must be >= 0, got {refine_rounds!r}")
    module_size = check_module_size(module_size)
    if not (np.isfinite(max_jump_modules) and max_jump_modules > 0):
        raise PlacementError(f"max_jump_modules must be > 0, got {max_jump_modules!r}")
    if not (np.isfinite(preferred_depth) and preferred_depth >= 0):
        raise PlacementError(f"preferred_depth must be a number >= 0 mm, got {preferred_depth!r}")
    check_grid(quiet_zone, samples)
    return int(modules), n_candidates, seed, rounds, module_size


def _candidates(mesh: trimesh.Trimesh, n_candidates: int, seed: int, fixed, max_stretch: float,
                module_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Candidate points (k, 3) spread evenly over the surface and their view directions (k, 3):
    with a ``fixed`` direction, those on faces facing it; else minus their patch's mean normal."""
    count = n_candidates
    if fixed is not None:
        facing = -(np.asarray(mesh.face_normals) @ fixed) >= 1.0 / max_stretch
        frac = float(np.asarray(mesh.area_faces)[facing].sum() / mesh.area) if mesh.area > 0 else 0.0
        count = int(min(n_candidates / max(frac, 0.05), 20 * n_candidates))
    # the even sampler keeps fewer points than asked and logs a warning each time: expected
    # here (Region.candidates says how many were tried), so kept off the user's terminal
    sampler_log = logging.getLogger("trimesh.sample")
    level = sampler_log.level
    sampler_log.setLevel(logging.ERROR)
    try:
        points, faces = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    finally:
        sampler_log.setLevel(level)
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if fixed is None:
        return points, -_patch_normals(mesh, points, faces, NORMAL_RADIUS_MODULES * module_size)
    keep = np.flatnonzero(-(np.asarray(mesh.face_normals)[faces] @ fixed) >= 1.0 / max_stretch)
    if len(keep) > n_candidates:  # a seeded subset, in the sampler's order
        keep = np.sort(np.random.default_rng(seed).choice(keep, n_candidates, replace=False))
    points = points[keep]
    return points, np.broadcast_to(fixed, points.shape).copy()


def _screen_and_repair(search: "_Search", points: np.ndarray, dirs: np.ndarray):
    """Screen the candidates, then once more those refused that only just left their patch,
    moved away from its edge: (screened, points, dirs, candidates tried, refusal reasons)."""
    screened = search.screen(points, dirs)
    tried, reasons = len(points), list(screened.reason)
    move = np.flatnonzero(np.any(screened.shift != 0, axis=1))
    if len(move):
        new_p, new_d = search.shifted(points[move], dirs[move], screened.shift[move])
        again = search.screen(new_p, new_d)
        tried += len(new_p)
        reasons += list(again.reason)
        screened = _Screened(*(np.concatenate([getattr(screened, f), getattr(again, f)])
                               for f in _Screened.__dataclass_fields__))
        points, dirs = np.vstack([points, new_p]), np.vstack([dirs, new_d])
    return screened, points, dirs, tried, reasons


@dataclass(eq=False)
class _Pool:
    """The candidates that passed the screen, with their scores (one row each), as the search
    refines and grows them; ``tried`` and ``carvable`` count every candidate screened."""

    points: np.ndarray  # (k, 3) mm
    dirs: np.ndarray  # (k, 3) view directions
    peak: np.ndarray  # (k,) mm
    rms: np.ndarray  # (k,) mm
    max_depth_min: np.ndarray  # (k,) mm
    opened: np.ndarray  # (k,) openness at the point along its d
    tried: int
    carvable: int

    @classmethod
    def of_screened(cls, mesh, screened: _Screened, points: np.ndarray, dirs: np.ndarray, tried: int) -> "_Pool":
        ok = screened.ok
        points, dirs = points[ok], dirs[ok]
        # openness is cast once a candidate and again only where its view direction changes
        return cls(points=points, dirs=dirs, peak=screened.peak[ok], rms=screened.rms[ok],
                   max_depth_min=screened.max_depth_min[ok], opened=_openness(mesh, points, dirs),
                   tried=tried, carvable=int(ok.sum()))

    def ranked(self, preferred_depth: float, max_peak: float | None) -> np.ndarray:
        """Indices from best to worst (:func:`_rank`)."""
        return _rank(self.peak, self.rms, self.max_depth_min, self.dirs, preferred_depth, self.opened, max_peak)


def _refine_best(mesh, search: "_Search", pool: _Pool, plane_dir: np.ndarray, preferred_depth: float,
                 max_peak: float | None) -> None:
    """Turn the view direction of the :data:`REFINE_TOP` best towards their best-fit plane's
    normal (``plane_dir``, one row a pool member), in place."""
    top = pool.ranked(preferred_depth, max_peak)[:REFINE_TOP]
    d_top, scores = search.refine(pool.points[top], pool.dirs[top], plane_dir[top],
                                  (pool.peak[top], pool.rms[top], pool.max_depth_min[top]))
    turned = top[np.any(d_top != pool.dirs[top], axis=1)]
    pool.dirs[top] = d_top
    pool.peak[top], pool.rms[top], pool.max_depth_min[top] = scores
    pool.opened[turned] = _openness(mesh, pool.points[turned], pool.dirs[turned])


def _polish(mesh, search: "_Search", pool: _Pool, width: float, preferred_depth: float,
            max_peak: float | None) -> None:
    """The best few, spread apart, moved by each of :data:`POLISH_STEPS` of the code's
    ``width`` (mm) across their view, screened and refined: those that pass join the pool."""
    for step in POLISH_STEPS:
        order = pool.ranked(preferred_depth, max_peak)
        seeds = _spread(pool.points, order, POLISH_TOP, POLISH_SPREAD * width)
        new_p, new_d = search.moved(pool.points[seeds], pool.dirs[seeds], step * width)
        if not len(new_p):
            continue
        first = search.screen(new_p, new_d)
        ok = first.ok
        d_new, sc = search.refine(new_p[ok], new_d[ok], first.plane_dir[ok],
                                  (first.peak[ok], first.rms[ok], first.max_depth_min[ok]))
        pool.tried += len(new_p)
        pool.carvable += int(ok.sum())
        pool.points = np.vstack([pool.points, new_p[ok]])
        pool.dirs = np.vstack([pool.dirs, d_new])
        pool.peak, pool.rms, pool.max_depth_min = (
            np.concatenate([a, b]) for a, b in zip((pool.peak, pool.rms, pool.max_depth_min), sc))
        pool.opened = np.concatenate([pool.opened, _openness(mesh, new_p[ok], d_new)])


def _verified(mesh, pool: _Pool, order: np.ndarray, n: int, up, module_size: float, quiet_zone: int,
              samples: int, checks: dict) -> list[tuple[Placement, SurfaceSamples, PlaneDeviation]]:
    """The candidates in ``order`` that :func:`~carve.surface.project_grid` accepts at ``samples``
    (with ``checks``): those among the first :data:`VERIFY_TOP`, else the first one after them."""
    found: list[tuple[Placement, SurfaceSamples, PlaneDeviation]] = []
    for rank, c in enumerate(order):
        if found and rank >= VERIFY_TOP:
            break
        placement = placement_for(mesh, pool.points[c], direction=pool.dirs[c], up=_up_for(up, pool.dirs[c]),
                                  module_size=module_size, quiet_zone=quiet_zone, samples=samples)
        surface = project_grid(mesh, placement, n, check=False, **checks)
        if surface.ok:
            found.append((placement, surface, plane_deviation(surface)))
    return found

def _up_for(up, d: np.ndarray):
    """The given up vector, or None (the default) where it lies too close to ``d``."""
    if up is None or abs(float(np.dot(up, d))) > UP_SWITCH_COS:
        return None
    return up


def _nothing_carvable(n: int, module_size: float, quiet_zone: int, tried: int, reasons, fixed: bool,
                      screened_ok: int = 0) -> PlacementError:
    """The PlacementError for a mesh with no carvable region, naming what refused most."""
    width = (n + 2 * quiet_zone) * module_size
    version = (n - 17) // 4 if n >= 21 and (n - 17) % 4 == 0 else None
    code = f"a Version {version} code ({n} modules)" if version else f"a {n}-module code"
    counts = Counter(r for r in reasons if r)
    why = ", ".join(f"{c} {r}" for r, c in counts.most_common(3))
    if screened_ok:
        why = f"{screened_ok} passed the coarse screen but none the full check" + (f"; {why}" if why else "")
    return PlacementError(
        f"no region of this mesh can carry {code} with {module_size:g} mm modules and a {quiet_zone}-module "
        f"quiet zone ({width:.1f} mm wide): of {tried} candidate regions{' facing the given direction' if fixed else ''}, "
        f"{why or 'none faced it'}; use a lower version (less data or a lower error-correction level), "
        "smaller modules (--module-size), a larger mesh (--scale), "
        + ("another --direction, " if fixed else "")
        + "or give the point yourself with --at X,Y,Z"
    )
