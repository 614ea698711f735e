"""The module grid projected onto the surface along the view direction (the paper's Sec. 5.1).

The square grid of a :class:`~carve.placement.Placement` lies in a plane perpendicular
to the view direction ``d``, in front of the whole mesh; every sample is a ray along
``d`` and its first hit is the sample's point on the surface. A camera looking along
``d`` then sees the code undistorted whatever the curvature. A second ray, from the
hit on along ``d``, finds where it leaves the solid: the local thickness along ``d``,
which less a minimum wall bounds how deep a pocket there may go.

:func:`project_grid` refuses (PlacementError, saying what to change) a region that
leaves the mesh, one that another part of the mesh hides or that is not one
continuous patch, one so steep that modules stretch past ``MAX_STRETCH``, and one too
thin to carve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from carve.placement import Placement
from carve.settings import MIN_WALL_MM  # defined with every carve setting
from sim.errors import PlacementError
from sim.rays import engine_for
from sim.checks import check_mesh

__all__ = [
    "MIN_WALL_MM",
    "MIN_USEFUL_DEPTH_MM",
    "MAX_STRETCH",
    "MAX_DEPTH_JUMP_MODULES",
    "POINT_TOLERANCE_MODULES",
    "GRID_CLEARANCE_MM",
    "SurfaceSamples",
    "PlaneDeviation",
    "plane_deviation",
    "project_grid",
]

#: Least maximal depth (mm) worth carving: at 1.2 mm modules a 0.6 mm pocket still has an
#: AO of about 0.55 at an isolated module's centre (view factor, DESIGN.md).
MIN_USEFUL_DEPTH_MM = 0.6
#: Largest stretch 1/cos(angle between n and -d) of a symbol module: 2.0 is 60 degrees.
MAX_STRETCH = 2.0
#: Depth steps between neighbouring samples above this many module sizes mean another
#: surface (an occluder or a step), not one continuous patch.
MAX_DEPTH_JUMP_MODULES = 2.0
#: The first hit on the ray through the placement point may lie this many module sizes
#: in front of the point before the point counts as hidden.
POINT_TOLERANCE_MODULES = 1.0
#: Gap (mm) between the grid plane and the nearest vertex of the mesh in front of it.
GRID_CLEARANCE_MM = 1.0


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """The symbol's module grid projected onto a mesh along the view direction.

    Arrays are indexed ``[i, j, a, b]``: module row ``i`` from the top of the image,
    column ``j`` from the left, sub-row ``a`` from the top, sub-column ``b`` from the
    left, for the ``modules x modules`` symbol modules (quiet zone excluded; it is
    checked, not stored). All arrays are read-only.

    Attributes
    ----------
    placement : Placement
    modules : int
        Symbol side in modules, ``n``.
    points : (n, n, s, s, 3) float, mm
        First hit of each sample ray (nan where it missed).
    normals : (n, n, s, s, 3) float, unit
        Outward face normal of the hit triangle (nan on a miss).
    triangles : (n, n, s, s) int
        Hit face index, -1 on a miss.
    hit : (n, n, s, s) bool
        The sample ray hit the mesh.
    depth : (n, n, s, s) float, mm
        Distance along ``d`` from the placement point to the hit (> 0: farther from the
        camera than the point).
    thickness : (n, n, s, s) float, mm
        Distance along ``d`` from the hit to where the ray leaves the solid (inf where it
        never does: an open mesh; nan on a miss).
    max_depth : (n, n, s, s) float, mm, >= 0
        ``thickness - min_wall`` clipped at 0: the deepest pocket floor allowed, along ``d``.
    stretch : (n, n) float, >= 1
        Per module, ``1 / cos`` of the angle between its mean sample normal and ``-d``:
        how much longer a module is on the surface than in the grid plane across the tilt
        (inf for a module seen edge-on or from behind, nan for one whose rays all miss).
    min_wall : float, mm
    problems : tuple of str
        Why the region cannot be carved; empty when it can.
    """

    placement: Placement
    modules: int
    points: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    hit: np.ndarray
    depth: np.ndarray
    thickness: np.ndarray
    max_depth: np.ndarray
    stretch: np.ndarray
    min_wall: float
    problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """True when the region can be carved (no problems)."""
        return not self.problems

    @property
    def samples(self) -> int:
        """Samples per module side, ``s``."""
        return self.placement.samples

    @property
    def module_points(self) -> np.ndarray:
        """(n, n, 3) float, mm: mean of each module's sample points."""
        return self.points.mean(axis=(2, 3))

    @property
    def cos_incidence(self) -> np.ndarray:
        """(n, n, s, s) float: ``n . (-d)`` at every sample (1 looking straight at it)."""
        return -(self.normals @ self.placement.d)

    @property
    def max_depth_min(self) -> float:
        """Smallest maximal depth over the symbol (mm): the shallowest place allowed."""
        return float(np.nanmin(self.max_depth))


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.flags.writeable = False
    return arr


def _module_label(i: int, j: int, quiet: int, n: int) -> str:
    """Name a module of the full grid (quiet zone included) for a message."""
    r, c = i - quiet, j - quiet
    where = "symbol module" if 0 <= r < n and 0 <= c < n else "quiet-zone module"
    return f"{where} (row {r}, column {c})"


def _sides(mask: np.ndarray) -> str:
    """Where in the grid, as the camera sees it, the True cells of an (m, m) mask lie.

    From the offset of their centroid from the grid centre: 'top-left', 'bottom', ...,
    or 'all over' when they surround the centre.
    """
    m = mask.shape[0]
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return "nowhere"
    half = max(m / 2.0, 1.0)
    dr = (rows.mean() - (m - 1) / 2.0) / half
    dc = (cols.mean() - (m - 1) / 2.0) / half
    vertical = "top" if dr < -0.15 else "bottom" if dr > 0.15 else ""
    horizontal = "left" if dc < -0.15 else "right" if dc > 0.15 else ""
    return "-".join(w for w in (vertical, horizontal) if w) or "all over"


def _at(mask: np.ndarray) -> str:
    """:func:`_sides` as a phrase: 'at the top-left', or 'all over'."""
    sides = _sides(mask)
    return sides if sides == "all over" else f"at the {sides}"


def project_grid(
    mesh: trimesh.Trimesh,
    placement: Placement,
    modules: int,
    *,
    min_wall: float = MIN_WALL_MM,
    min_depth: float = MIN_USEFUL_DEPTH_MM,
    max_stretch: float = MAX_STRETCH,
    max_jump_modules: float = MAX_DEPTH_JUMP_MODULES,
    check: bool = True,
) -> SurfaceSamples:
    """Project the symbol's module grid along the view direction onto the first surface hit.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed mesh with outward normals.
    placement : Placement
    modules : int
        Symbol side in modules (``17 + 4 * version`` for a QR code).
    min_wall : float, mm, >= 0
        Material to keep behind a pocket floor, along ``d``.
    min_depth : float, mm, >= 0
        Least maximal depth accepted at every symbol sample.
    max_stretch : float, >= 1
        Largest module stretch accepted (1/cos of the tilt).
    max_jump_modules : float, > 0
        Largest depth step between neighbouring samples, in module sizes.
    check : bool
        Raise on problems (default). With False, the problems are returned in
        ``SurfaceSamples.problems`` instead, e.g. to try several candidate regions.

    Returns
    -------
    SurfaceSamples

    Raises
    ------
    PlacementError
        With ``check``: the region (quiet zone included) leaves the mesh, is hidden by
        another part of the mesh or is not one continuous patch, faces away from the
        camera, is steeper than ``max_stretch``, or is thinner than ``min_depth + min_wall``;
        the message says what to change.
    """
    _check_projection(mesh, placement, modules, min_wall, min_depth, max_stretch, max_jump_modules)
    n, q = int(modules), placement.quiet_zone
    d = placement.d
    engine = engine_for(mesh)
    grid = _cast_grid(engine, mesh, placement, n)
    problems = [
        _off_mesh(grid.hit, placement, n),
        _point_hidden(grid.centre_depth, placement.module_size),
        _seen_from_behind(grid.hit, grid.normals, d, q, n),
        _depth_jump(grid.depth, placement, n, max_jump_modules),
    ]
    sym = (slice(q, q + n), slice(q, q + n))
    points, normals, hit = grid.points[sym], grid.normals[sym], grid.hit[sym]
    stretch = _module_stretch(hit, normals, d)
    problems.append(_too_steep(stretch, max_stretch))
    thickness = _thickness(engine, points, normals, hit, d)
    max_depth = np.clip(thickness - min_wall, 0.0, None)
    if hit.all():
        problems += [_never_leaves(thickness), _too_thin(thickness, max_depth, n, min_wall, min_depth)]
    problems = [p for p in problems if p is not None]
    result = SurfaceSamples(
        placement=placement,
        modules=n,
        points=_readonly(points),
        normals=_readonly(normals),
        triangles=_readonly(grid.triangles[sym]),
        hit=_readonly(hit),
        depth=_readonly(grid.depth[sym]),
        thickness=_readonly(thickness),
        max_depth=_readonly(max_depth),
        stretch=_readonly(stretch),
        min_wall=float(min_wall),
        problems=tuple(problems),
    )
    if check and problems:
        raise PlacementError("cannot place the code here: " + "; ".join(problems))
    return result


def _check_projection(mesh, placement, modules, min_wall, min_depth, max_stretch, max_jump_modules) -> None:
    """The arguments of :func:`project_grid`, checked where they enter."""
    check_mesh(mesh)
    if not isinstance(placement, Placement):
        raise PlacementError(f"expected a Placement, got {type(placement).__name__}")
    if isinstance(modules, bool) or not isinstance(modules, (int, np.integer)) or modules < 1:
        raise PlacementError(f"modules must be an integer >= 1 (21 for QR Version 1), got {modules!r}")
    for name, value, low in (("min_wall", min_wall, 0.0), ("min_depth", min_depth, 0.0), ("max_stretch", max_stretch, 1.0)):
        if not (np.isfinite(value) and value >= low):
            raise PlacementError(f"{name} must be a number >= {low}, got {value!r}")
    if not (np.isfinite(max_jump_modules) and max_jump_modules > 0):
        raise PlacementError(f"max_jump_modules must be > 0, got {max_jump_modules!r}")


@dataclass(frozen=True)
class _GridHits:
    """First hits of the grid's rays along ``d``, quiet zone included: arrays of shape
    (total, total, s, s) (points and normals with a last axis of 3)."""

    hit: np.ndarray  # bool
    points: np.ndarray  # float64 mm, nan where missed
    normals: np.ndarray
    triangles: np.ndarray
    depth: np.ndarray  # mm along d behind the grid plane's start, nan where missed
    centre_depth: float  # the same for the ray through the placement point (nan if it missed)


def _cast_grid(engine, mesh: trimesh.Trimesh, placement: Placement, n: int) -> _GridHits:
    """Cast the grid's rays, and one through the placement point, from a plane in front of the mesh."""
    d = placement.d
    # grid plane in front of every vertex: rays start outside the mesh's extent along d
    lead = float(np.max((placement.center - np.asarray(mesh.vertices)) @ d))
    start = max(lead, 0.0) + GRID_CLEARANCE_MM
    x, y = placement.sample_xy(n, quiet_zone=True)  # (total, total, s, s)
    grid_shape = x.shape
    origins = placement.to_world(x, y, -start).reshape(-1, 3)
    # one more ray through the placement point itself
    origins = np.vstack([origins, placement.to_world(0.0, 0.0, -start)[None]])
    dirs = np.broadcast_to(d, origins.shape)
    first = engine.first_hit(origins, dirs)
    hit_all = first.hit[:-1].reshape(grid_shape)
    # recompute points in float64 from the distances (embree's directions are float32)
    dist = first.distance
    points_all = np.where(first.hit[:, None], origins + np.where(first.hit, dist, 0.0)[:, None] * d, np.nan)
    return _GridHits(
        hit=hit_all,
        points=points_all[:-1].reshape(grid_shape + (3,)),
        normals=first.normals[:-1].reshape(grid_shape + (3,)),
        triangles=first.triangle[:-1].reshape(grid_shape),
        depth=np.where(hit_all, dist[:-1].reshape(grid_shape) - start, np.nan),
        centre_depth=float(dist[-1] - start) if first.hit[-1] else np.nan,
    )


def _off_mesh(hit_all: np.ndarray, placement: Placement, n: int) -> str | None:
    """The problem of grid rays (quiet zone included) that miss the mesh, or None."""
    missed = ~hit_all
    if not missed.any():
        return None
    per_module = missed.any(axis=(2, 3))
    width = f"the region is {placement.symbol_width(n):.1f} mm wide with its {placement.quiet_zone}-module quiet zone"
    if missed.all():  # no edge to move away from: the code is not in front of the mesh at all
        return (
            f"the code's region misses the mesh: all {missed.size} sample rays miss it; {width}: give a point on "
            "the mesh seen along the view direction, and check that the mesh is in mm (--scale)"
        )
    return (
        f"the code's region leaves the mesh: {int(missed.sum())} of {missed.size} sample rays "
        f"({int(per_module.sum())} modules, quiet zone included) miss it {_at(per_module)} of the code as the "
        f"camera sees it; {width}: move the point away from that edge of the surface, "
        "or use smaller modules or a lower version"
    )


def _point_hidden(centre_depth: float, module_size: float) -> str | None:
    """The problem of a placement point hidden behind another part of the mesh, or None."""
    tolerance = POINT_TOLERANCE_MODULES * module_size
    if not (np.isfinite(centre_depth) and centre_depth < -tolerance):
        return None
    return (
        f"another part of the mesh lies {-centre_depth:.1f} mm in front of the point, between it "
        "and the camera (self-occlusion): choose a view direction from which the point is "
        "visible, or another point"
    )


def _seen_from_behind(hit_all: np.ndarray, normals_all: np.ndarray, d: np.ndarray, q: int, n: int) -> str | None:
    """The problem of back faces seen first (inward winding, or a grid plane inside the mesh), or None."""
    cos_all = -np.einsum("...k,k->...", normals_all, d)
    away = hit_all & ~(cos_all > 0)
    if not away.any():
        return None
    i, j = np.argwhere(away.any(axis=(2, 3)))[0]
    return (
        f"{int(away.sum())} samples see the surface from behind (first at "
        f"{_module_label(i, j, q, n)}): the mesh's normals point inward there, or it is "
        "not closed; fix the winding (trimesh.repair.fix_normals) and close the mesh"
    )


def _depth_jump(depth_all: np.ndarray, placement: Placement, n: int, max_jump_modules: float) -> str | None:
    """The problem of a region that is not one continuous patch (depth steps between
    neighbouring samples), or None."""
    q, s = placement.quiet_zone, placement.samples
    total = n + 2 * q
    full_depth = depth_all.transpose(0, 2, 1, 3).reshape(total * s, total * s)
    jump_limit = max_jump_modules * placement.module_size
    with np.errstate(invalid="ignore"):
        jump_r = np.abs(np.diff(full_depth, axis=1))
        jump_c = np.abs(np.diff(full_depth, axis=0))
    worst = max(np.nanmax(jump_r, initial=0.0), np.nanmax(jump_c, initial=0.0))
    if not worst > jump_limit:
        return None
    big = np.zeros_like(full_depth, dtype=bool)
    big[:, :-1] |= np.nan_to_num(jump_r) > jump_limit
    big[:-1, :] |= np.nan_to_num(jump_c) > jump_limit
    si, sj = np.argwhere(big)[0]
    return (
        f"the region is not one continuous patch: the surface depth jumps by {worst:.1f} mm "
        f"between neighbouring samples (limit {jump_limit:.1f} mm), first near "
        f"{_module_label(si // s, sj // s, q, n)}; another part of the mesh is in front "
        "(self-occlusion) or the region spans a step: move the code or change the view direction"
    )


def _module_stretch(hit: np.ndarray, normals: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(n, n) stretch 1/cos of each symbol module, from the samples that hit; nan for a module with none."""
    hit_count = hit.sum(axis=(2, 3))
    sum_n = np.where(hit[..., None], normals, 0.0).sum(axis=(2, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_n = sum_n / np.linalg.norm(sum_n, axis=-1, keepdims=True)
        cos_mod = -(mean_n @ d)
        stretch = np.where(cos_mod > 0, 1.0 / cos_mod, np.inf)
    return np.where(hit_count > 0, stretch, np.nan)


def _too_steep(stretch: np.ndarray, max_stretch: float) -> str | None:
    """The problem of symbol modules stretched beyond ``max_stretch``, or None."""
    steep = np.nan_to_num(stretch, nan=0.0) > max_stretch
    if not steep.any():
        return None
    worst_s = float(np.max(stretch[steep]))
    angle = float(np.degrees(np.arccos(min(1.0, 1.0 / worst_s)))) if np.isfinite(worst_s) else 90.0
    limit_deg = float(np.degrees(np.arccos(1.0 / max_stretch)))
    return (
        f"the surface is too steep against the view direction: {int(steep.sum())} symbol modules "
        f"stretch beyond {max_stretch:g}x (worst {worst_s:.2f}x, {angle:.0f} degrees from facing "
        f"the camera; limit {limit_deg:.0f} degrees), {_at(steep)}: look more squarely "
        "at the surface (a direction closer to -normal), pick a flatter region, or use smaller "
        "modules or a lower version"
    )


def _thickness(engine, points: np.ndarray, normals: np.ndarray, hit: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Thickness along ``d`` (mm) from each symbol hit on to where the ray leaves the solid:
    inf where it never leaves, nan where the sample missed."""
    thickness = np.full(hit.shape, np.nan)
    flat_hit = hit.reshape(-1)
    if flat_hit.any():
        entry = points.reshape(-1, 3)[flat_hit]
        # the offset is along the normal: divide by cos so that it clears the surface along d
        cos_e = np.clip(-(normals.reshape(-1, 3)[flat_hit] @ d), 0.05, 1.0)
        step = engine.ray_offset(entry) / cos_e
        exit_hits = engine.first_hit(entry + step[:, None] * d, np.broadcast_to(d, entry.shape))
        through = np.where(exit_hits.hit, exit_hits.distance + step, np.inf)
        thickness.reshape(-1)[flat_hit] = through
    return thickness


def _never_leaves(thickness: np.ndarray) -> str | None:
    """The problem of rays that enter the mesh and never leave it (an open mesh), or None."""
    open_rays = ~np.isfinite(thickness)
    if not open_rays.any():
        return None
    return (
        f"{int(open_rays.sum())} sample rays enter the mesh and never leave it: the mesh is "
        "not closed; repair it (merge vertices, fill holes) before carving"
    )


def _too_thin(thickness: np.ndarray, max_depth: np.ndarray, n: int, min_wall: float, min_depth: float) -> str | None:
    """The problem of symbol samples with less than ``min_depth`` room for pockets, or None."""
    thin = max_depth < min_depth
    if not thin.any():
        return None
    thin_mod = thin.any(axis=(2, 3))
    t_min = float(np.min(thickness))
    return (
        f"too thin here: the material behind the surface is only {t_min:.2f} mm thick along "
        f"the view direction; less the {min_wall:g} mm wall that leaves "
        f"{max(t_min - min_wall, 0.0):.2f} mm for pockets (at least {min_depth:g} mm needed), "
        f"at {int(thin_mod.sum())} of {n * n} symbol modules ({_sides(thin_mod)}): "
        "pick a thicker region, a view direction across more material, or a thinner wall"
    )

@dataclass(frozen=True)
class PlaneDeviation:
    """How far the code's surface strays from a plane, seen along ``d``.

    A camera looking along ``d`` sees the code undistorted whatever the curvature; one
    tilted by ``t`` off ``d`` sees every point shifted across the image by its depth along
    ``d`` times ``sin t``. A plane only shears the code (decoders undo that); what is left
    after the best plane bends its rows and columns, which decoders that fit a homography
    to the finder patterns do not undo. Measured at 20 degrees with the same optimized
    V4 code (1.2 mm modules, ``lambertian-0.87``): a flat plate, no bend, all five decoders;
    the demo's block (cap of radius 150 mm), a 0.7-module bend, one to three; the bench's
    bunny region, 2.8 modules, none, nor even with uniform 3 mm pockets under AO alone.

    Attributes
    ----------
    rms_mm : float
        RMS distance along ``d`` of the sample points from their least-squares plane.
    peak_mm : float
        Peak-to-peak of those distances.
    module_size : float, mm
    """

    rms_mm: float
    peak_mm: float
    module_size: float

    def bend_modules(self, tilt_deg: float) -> float:
        """Peak-to-peak bend (modules) of the code seen ``tilt_deg`` off ``d``."""
        return float(self.peak_mm * abs(np.sin(np.radians(tilt_deg))) / self.module_size)


def plane_deviation(surface: SurfaceSamples) -> PlaneDeviation:
    """:class:`PlaneDeviation` of the symbol's sample points (uncarved surface) along ``d``.

    Parameters
    ----------
    surface : SurfaceSamples

    Returns
    -------
    PlaneDeviation
    """
    p = surface.placement
    x, y = p.sample_xy(surface.modules)
    z = np.asarray(surface.depth, dtype=np.float64)
    ok = np.isfinite(z)
    if ok.sum() < 3:
        return PlaneDeviation(rms_mm=float("nan"), peak_mm=float("nan"), module_size=p.module_size)
    a = np.column_stack([x[ok], y[ok], np.ones(int(ok.sum()))])
    coef, *_ = np.linalg.lstsq(a, z[ok], rcond=None)
    r = z[ok] - a @ coef
    return PlaneDeviation(rms_mm=float(np.sqrt(np.mean(r * r))), peak_mm=float(np.ptp(r)), module_size=p.module_size)
