"""Depth optimization: per-module pocket depths, as shallow as the named target allows.

Each carved (black) module gets one depth along the view direction ``d``; its pocket
floor is the surface moved by that depth along ``d`` (:func:`carve.pockets.surface_pockets`),
so the floor follows the surface. Per-module depths rather than the paper's per-sample
ones: a module's gray is judged by its (Gaussian-weighted) mean, so one depth a module
is the variable the target sees, a pocket with a flat floor prints cleanly, and the walls
between neighbouring pockets stay vertical steps on the integer module grid.

The loop (:func:`optimize_depths`) simulates the carved geometry itself: every iteration
cuts the pockets (manifold3d, tens of ms), casts the ``s x s`` sample rays of every symbol
module along ``d`` onto the carved mesh, and computes the irradiance there through the
material's own model (:func:`sim.irradiance` with the material's bounces: AO for
``pla-white-measured``, converged inter-reflection for ``lambertian-0.87``) with one fixed
set of ray directions (``seed``), so the predicted gray is a deterministic function of the
depths and the loop converges instead of chasing noise. Each module keeps a bracket: the
deepest depth at which it failed and the shallowest at which it passed; it moves by a
secant step on its own depth-vs-gray relation (multiplicative steps until it has a bracket),
failing modules deeper, passing ones shallower, never past the module's maximal depth
(thickness along ``d`` less the wall), and, with a layer height, on whole layers only. With
sloped floors, the modules of a wide blob (a finder's centre) share one depth, the one its
neediest module asks for. The cheapest state that met the target is the answer.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
import trimesh

from carve.pockets import SlopedFloors, grid_corner_depths, surface_pockets
from carve.surface import SurfaceSamples
from carve.settings import (  # the loop's defaults, defined with every carve setting
    BOUNCE_N_RAYS,
    DEFAULT_MAX_ITERATIONS,
    AO_N_RAYS,
    DEFAULT_SEED,
    MIN_DEPTH_MM,
    default_rays,
)
from carve.targets import (
    DEFAULT_TARGET,
    Target,
    TargetCheck,
    evaluate_target,
    get_target,
    to_target_units,
    worst_check,
)
from sim.color import srgb_decode
from sim.conditions import Lighting, exposed_irradiance, lamp_direction
from sim.errors import InputError, PlacementError
from sim.irradiance import irradiance, lamp_irradiance
from sim.material import Material
from sim.measures import module_means_from_samples
from sim.rays import engine_for

__all__ = [
    "AO_N_RAYS",
    "REUSE_UNCARVED",
    "uncarved_irradiance",
    "REUSE_RADIUS_MODULES",
    "REUSE_RADIUS_SKY_MODULES",
    "CLOSE_SHORT",
    "QUANTILE_FUNCTION_START",
    "reusable_irradiance",
    "BOUNCE_N_RAYS",
    "BOUNCE_RAY_SHARE",
    "LAMP_RAY_SHARE",
    "MIN_BOUNCE_RAYS",
    "MIN_LAMP_RAYS",
    "default_rays",
    "DEFAULT_SEED",
    "DEFAULT_MAX_ITERATIONS",
    "MIN_DEPTH_MM",
    "DEPTH_TOLERANCE_MM",
    "GOAL_MARGIN",
    "GROWTH",
    "SHRINK",
    "MAX_STEP_UP",
    "MAX_STEP_DOWN",
    "LAYER_EPS_MM",
    "CAMERA_BLUR_MODULES",
    "REPAIR_ITERATIONS",
    "REPAIR_FROM",
    "REPAIR_GROWTH",
    "SC_DARK_SHARE",
    "DARK_RECAST_FACTOR",
    "DARK_RECAST_GRAY",
    "Illumination",
    "illumination_for",
    "simulate_irradiance",
    "DepthState",
    "DepthIteration",
    "DepthResult",
    "snap_to_layers",
    "pocket_view_factor",
    "isolated_module_depth",
    "module_max_depths",
    "simulate_gray",
    "evaluate_depths",
    "optimize_depths",
    "uniform_depths",
    "worst_margin",
    "shallowest_uniform_depths",
]

#: :func:`optimize_depths` traces the samples of uncarved modules in its first iteration
#: only (:func:`uncarved_irradiance`), under the sky alone: for ambient occlusion on the
#: bench's bunny (pla-white-measured, paper, flattest region) the depths come out identical
#: and the loop casts half the rays (14.2 M against 29.1 M). With bounced light a pocket
#: changes an uncarved sample's light only where its paths reach into the pocket, which a
#: flat or convex surface never lets them: on the Version-1 plate and spherical cap
#: (tests/test_speed.py) the same depths to the last digit for a fifth fewer rays; on the
#: bunny (lambertian-0.87, paper) the same mean depth (1.87 mm through the command line,
#: 1.853 mm on the bench's centre region, where 4 of 466 modules moved by over 3%) for 17%
#: fewer rays. (An earlier loop, which crept on where :data:`CLOSE_SHORT` closes, moved
#: depths by up to 2 mm so, following small changes of the white level.)
REUSE_UNCARVED = True
#: Under lamps, :func:`optimize_depths` traces again only the samples of modules within this many
#: modules (chessboard distance) of one whose depth changed since the last iteration, and keeps
#: the others' irradiance (:func:`reusable_irradiance`); None traces every sample every iteration.
#: The bench's bunny room carve (lambertian-0.87, bounced light): at 4 the same depths to the
#: last digit as tracing all, depth loop 63 s -> 47 s; at 2, the same mean but 43 of 466
#: modules moved by over 3% (a later loop: 266, by up to 36%).
REUSE_RADIUS_MODULES: int | None = 4
#: ... and under the sky alone (no lamps), within this many. A sample's light changes where its
#: paths reach: from a pocket's floor they stay in the cavity its carved neighbours open onto and
#: leave it upwards, and a cosine-weighted path seldom runs low along it, where a low lamp's
#: shadow rays do (at 15 degrees one leaving a floor 2 mm down crosses 6 modules under the
#: surface). At 2, the same depths as at 4 to 3e-15 mm on the bench's bunny (paper target, the
#: command line's region) for lambertian-0.87 (13% fewer loop rays: 33.9 M against 38.8 M) and
#: for pla-white-measured, and as tracing all on tests/test_speed.py's Version-1 plate and cap;
#: at 1, lambertian-0.87 moved 7 of the plate's 201 modules by over 3% (up to 13%).
REUSE_RADIUS_SKY_MODULES: int | None = 2
#: :func:`optimize_depths` closes a module's bracket once its passing end passes by less than
#: :data:`GOAL_MARGIN` (its ``close_short``), for a material with bounced light, whose every
#: iteration traces bounced paths: the bench's bunny under ``paper`` (lambertian-0.87, the
#: command line's region) in 11 iterations instead of 16 at 1.87 mm (1.88), the carve 13.1 s
#: instead of 18.6; under ``room`` in 9 instead of 11 at 2.23 mm (2.21). Not for ambient
#: occlusion, whose iterations reuse the uncarved samples and cost little: under ``paper``
#: (pla-white-measured) it saved 0.7 s of a 7 s carve for 2.3% more depth.
CLOSE_SHORT = True
#: The loop's sample rays start this far (modules, along u and v) off the points of the
#: sample grid. A grid of 5 x 5 a module puts 9 samples on a module's diagonals and middle
#: lines, where a sloped floor's faces meet (a pit's creases, its floor grid's edges): a ray
#: that meets an edge exactly takes whichever face the ray engine's tree gives it first, so
#: the loop followed the triangle order of the carved mesh (the bench's bunny, room target:
#: building the same solid as other triangles moved 12 of 466 depths by over 3%; with the
#: samples off the edges, 1). 1e-3 modules is 1.2 um at 1.2 mm modules, far above float32's
#: resolution there and far below anything the irradiance resolves.
SAMPLE_NUDGE_MODULES = (1e-3, 0.61e-3)
#: The loop's bounced light ends its paths by Russian roulette (:data:`sim.irradiance.ROULETTE_FROM`):
#: the same mean irradiance, and paths trapped in the pits of sloped floors no longer run all
#: their 49 bounces (one evaluation of a V4 code with sloped floors under the room panel, loaded
#: machine: 23.4 s -> 8.5 s; flat floors 6.0 s -> 4.0 s).
LOOP_ROULETTE = True
#: Under lamps, the loop's paths go on past their first hit on this many times fewer of a
#: sample's paths (:func:`sim.irradiance.lamp_irradiance` ``bounce_rays``: every first ray
#: counts for the sky's visibility, the bounced light comes from windows of the paths that
#: follow each other across a module's samples), and the lamps' bounced light on this many
#: times fewer again of all of them (``lamp_rays``, windows within those); a lamp's direct
#: light (a shadow ray from the sample) is exact. The bench's bunny, room target, one
#: evaluation: module-mean error against 1024 paths, sky 0.0087 -> 0.0101 (black modules),
#: lamps 0.025 -> 0.019 (they had 24 paths of another set, the same at every sample), 3.15 s ->
#: 1.8 s; the depth loop 34.7 s -> 22.6 s, its mean depths within the spread a change of the
#: direction sets' seed gives (bench/README "Fewer bounced paths").
BOUNCE_RAY_SHARE = 2
LAMP_RAY_SHARE = 6
#: ... but never fewer than these (or all the rays, when fewer): noisier estimates deepen pockets
#: (the target holds under the worst lighting), a V1 code at 32 rays by 9-12% with 16 and 5 paths,
#: by 0.7-1.4% with all 32 going on and 16 for the lamps (within a seed change's 3%).
MIN_BOUNCE_RAYS = 32
MIN_LAMP_RAYS = 16
#: A sample none of whose rays escaped is traced again with this many times the rays. Deep
#: in a narrow pocket a floor sees 1-2 % of the sky (AO 0.012-0.023 at the demo's finder
#: edges, 12 mm deep), so 64 rays often all hit a wall; a flat response curve maps that 0
#: to black where 1/64 already gives 8-bit 133 (pla-white-measured): black specks in the
#: prediction, and modules judged darker than they are.
DARK_RECAST_FACTOR = 16
#: ... but only where one ray's worth of sky would change the gray by more than this (linear):
#: a flat response curve (pla-white-measured: 1/64 of the sky is 8-bit 133) needs the recast,
#: a linear one (lambertian-0.87: 1/96 of the sky is 0.009) does not, and sloped floors' pits,
#: where many samples see no sky through 96 rays, would pay 16 times their rays for nothing.
DARK_RECAST_GRAY = 0.02
#: Sloped floors start the loop at this share of the flat pocket's depth (they sink below it).
SLOPED_START_SHARE = 0.4
#: ... and, under a target that judges function patterns by their lighter samples
#: (``function_quantile``, the ``room`` target), its function-pattern modules at this many times
#: that share: the bench's bunny room carve ended its function modules' rims at 9.8 times their
#: start (data modules 2.5), climbing for 9 iterations. Started 8 times deeper, the bunny carved
#: 2.21 mm in 41.5 s, not 48 s, and the demo's block 2.19 mm in 44.5 s, not 53.5 s (views read:
#: 22 and 18 of 24 against 20-21 and 17).
QUANTILE_FUNCTION_START = 8.0
#: A module's bracket this narrow (mm) is converged (or one layer, if larger).
DEPTH_TOLERANCE_MM = 0.05
#: Aim this far (target units) inside the module's goal, against the coupling of neighbours.
GOAL_MARGIN = 0.006
#: Multiplicative step of a failing module before it has a slope, and of a passing one.
GROWTH = 1.6
SHRINK = 0.75
#: Largest and smallest factor of one secant step (deeper / shallower).
MAX_STEP_UP = 3.0
MAX_STEP_DOWN = 0.5
#: SC is the mean of the lightest less the darkest tenth of the symbol's samples: when SC
#: falls short, only the goals of the darkest black modules, this share of the symbol's
#: modules, tighten (deepening them raises SC about one for one), once they meet them.
SC_DARK_SHARE = 0.10
#: The last iterations of the loop only deepen failing modules (no shrinking).
REPAIR_ITERATIONS = 4
#: With ``repair_share`` (the loop under viewing conditions), so do all iterations from
#: this one on once no more than that share of the black modules fails.
REPAIR_FROM = 3
#: Least factor by which a failing module deepens in those iterations.
REPAIR_GROWTH = 1.15
#: Depths within this of a whole layer count as on it.
LAYER_EPS_MM = 1e-6
#: Blur (Gaussian sigma, modules) of the camera the prediction stands for: the final check's
#: path render is blurred 1 px at 8 px a module. SC is predicted after it, as the render's
#: is measured; without it the predicted SC ran 0.02 above the render's on the bunny.
CAMERA_BLUR_MODULES = 0.125


def uncarved_irradiance(irradiance, carved) -> np.ndarray:
    """``irradiance`` (n, n, s, s) at the samples of uncarved modules, nan at carved ones.

    The samples of a module left uncarved lie on the original surface, and their rays
    leave it above its tangent plane: a pocket, all below the surface, changes whether
    such a ray is blocked only where it dips into an opening and out again, a grazing
    few. So their ambient occlusion does not change with the depths, and
    :func:`optimize_depths` traces them once (:data:`REUSE_UNCARVED`). Not so with
    bounced light, which pockets also send up onto the surface around them.
    """
    E = np.array(irradiance, dtype=np.float64)
    E[np.asarray(carved, dtype=bool)] = np.nan
    return E


def reusable_irradiance(traced, depths, new_depths, radius: int | None) -> tuple[np.ndarray, np.ndarray]:
    """What of ``traced`` (a :class:`DepthState`'s (sky, lamps)) the next carve keeps: nan at the
    samples of every module within ``radius`` modules (chessboard distance) of one whose depth
    changes from ``depths`` to ``new_depths``; None: nan everywhere (trace all again).

    A pocket's depth shapes the floors and corners of its neighbours (sloped floors) and
    the light they bounce to each other; beyond :data:`REUSE_RADIUS_MODULES` (under the sky
    alone :data:`REUSE_RADIUS_SKY_MODULES`) the change reaches a sample only as light sent up
    onto the surface and back, well under the loop's sampling noise.
    """
    sky, lamps = (np.array(a, dtype=np.float64) for a in traced)
    if radius is None:
        return np.full_like(sky, np.nan), np.full_like(lamps, np.nan)
    from scipy.ndimage import maximum_filter

    changed = ~np.isclose(np.asarray(new_depths, dtype=np.float64), np.asarray(depths, dtype=np.float64),
                          rtol=0.0, atol=1e-9)
    stale = maximum_filter(changed.astype(np.uint8), size=2 * int(radius) + 1, mode="constant") > 0
    sky[stale] = np.nan
    lamps[:, stale] = np.nan
    return sky, lamps


def snap_to_layers(depths, layer_height: float | None) -> np.ndarray:
    """Depths rounded up to whole layers (0 stays 0): 1.37 mm at 0.2 mm layers is 1.4 mm.

    Parameters
    ----------
    depths : (...) float, mm, >= 0
    layer_height : float > 0 or None (no snapping)

    Returns
    -------
    (...) float64, mm
    """
    d = np.asarray(depths, dtype=np.float64)
    if layer_height is None:
        return d.copy()
    h = _check_layer(layer_height)
    return np.where(d > 0, np.ceil(d / h - LAYER_EPS_MM / h) * h, 0.0)


def _check_layer(layer_height) -> float:
    try:
        h = float(layer_height)
    except (TypeError, ValueError):
        raise InputError(f"layer_height must be a number of mm > 0, got {layer_height!r}") from None
    if not (math.isfinite(h) and h > 0):
        raise InputError(f"layer_height must be a number of mm > 0 (e.g. 0.2), got {layer_height!r}")
    return h


def pocket_view_factor(width: float, depth) -> np.ndarray:
    """AO at the centre of the floor of a square pocket (DESIGN.md's view factor).

    ``F = (2/pi) * 2 * [X / sqrt(1 + X^2)] * atan(X / sqrt(1 + X^2))``, ``X = width / (2 depth)``.

    Parameters
    ----------
    width : float, mm, > 0
    depth : (...) float, mm, > 0

    Returns
    -------
    (...) float in (0, 1)
    """
    x = width / (2.0 * np.asarray(depth, dtype=np.float64))
    r = x / np.sqrt(1.0 + x * x)
    return (4.0 / np.pi) * r * np.arctan(r)


def isolated_module_depth(ao, width: float) -> np.ndarray:
    """Depth (mm) whose floor-centre AO in an isolated square pocket of ``width`` is ``ao``.

    The inverse of :func:`pocket_view_factor` in the depth (bisection in log depth).

    Parameters
    ----------
    ao : (...) float in (0, 1)
    width : float, mm, > 0

    Returns
    -------
    (...) float64, mm
    """
    target = np.clip(np.asarray(ao, dtype=np.float64), 1e-6, 1.0 - 1e-6)
    lo = np.full(target.shape, 1e-4 * width)
    hi = np.full(target.shape, 1e4 * width)
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        darker = pocket_view_factor(width, mid) < target  # too deep
        hi = np.where(darker, mid, hi)
        lo = np.where(darker, lo, mid)
    return np.sqrt(lo * hi)


def module_max_depths(surface: SurfaceSamples, layer_height: float | None = None) -> np.ndarray:
    """(n, n) float, mm: deepest pocket allowed per module (its shallowest sample's max depth),
    rounded down to whole layers when ``layer_height`` is given."""
    md = np.nanmin(np.asarray(surface.max_depth, dtype=np.float64), axis=(2, 3))
    md = np.nan_to_num(md, nan=0.0)
    if layer_height is not None:
        h = _check_layer(layer_height)
        md = np.floor(md / h + LAYER_EPS_MM / h) * h
    return md


@dataclass(frozen=True, eq=False)
class DepthState:
    """One evaluated set of depths.

    Attributes
    ----------
    depths : (n, n) float, mm
        Pocket depth per symbol module along ``d`` (0 = uncarved).
    mesh : trimesh.Trimesh
        The carved mesh.
    gray : (n, n, s, s) float, linear gray
        Predicted gray at every sample of the carved geometry.
    irradiance : (n, n, s, s) float
        Predicted irradiance there, relative to open sky.
    check : TargetCheck
    seconds : float
    lit_gray : tuple of (n, n, s, s) float
        Predicted gray under each lighting of the :class:`Illumination` judged (empty: sky only).
    relief : (n, n) float, mm, optional
        Mean depth of each module's floor below its rim (sloped floors); None: flat floors.
    deepest : (n, n) float, mm, optional
        The deepest point of each module's pocket (sloped floors); None: ``depths``.
    traced : (sky, lamps), optional
        The irradiance traced: (n, n, s, s) under the sky and (m, n, n, s, s) under each lamp
        of the illumination at unit irradiance (m = 0 under the sky alone).
    """

    depths: np.ndarray
    mesh: trimesh.Trimesh
    gray: np.ndarray
    irradiance: np.ndarray
    check: TargetCheck
    seconds: float
    lit_gray: tuple = ()
    relief: np.ndarray | None = None
    deepest: np.ndarray | None = None
    traced: tuple = ()

    @property
    def pocket_depths(self) -> np.ndarray:
        """(n, n) float, mm: mean depth of each module's pocket below the surface (its floor's mean)."""
        return self.depths if self.relief is None else self.depths + self.relief


@dataclass(frozen=True)
class DepthIteration:
    """One step of the loop, for reports and progress bars.

    Attributes
    ----------
    index : int
    mean_depth_mm : float
        Mean over the carved modules.
    n_failing : int
        Modules that miss their rule.
    sc : float
        Symbol contrast, target units.
    meets : bool
    seconds : float
    """

    index: int
    mean_depth_mm: float
    n_failing: int
    sc: float
    meets: bool
    seconds: float


@dataclass(frozen=True, eq=False)
class DepthResult:
    """What the depth stage made (the best state found).

    Attributes
    ----------
    state : DepthState
        The chosen depths, carved mesh, predicted gray and their check.
    max_depths : (n, n) float, mm
        The deepest each module was allowed.
    at_max : (n, n) bool
        Modules that fail at their maximal depth: deeper pockets cannot help them.
    iterations : tuple of DepthIteration
    converged : bool
        The loop stopped because nothing changed (not at the iteration cap).
    method : {'optimized', 'uniform'}
    clipped : int
        Modules whose uniform depth had to be cut to their maximal depth.
    """

    state: DepthState
    max_depths: np.ndarray
    at_max: np.ndarray
    iterations: tuple[DepthIteration, ...]
    converged: bool
    method: str
    clipped: int = 0

    @property
    def depths(self) -> np.ndarray:
        return self.state.depths

    @property
    def mesh(self) -> trimesh.Trimesh:
        return self.state.mesh

    @property
    def check(self) -> TargetCheck:
        return self.state.check

    @property
    def meets_target(self) -> bool:
        return self.state.check.meets


def _frozen(arr) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def _sample_origins(surface: SurfaceSamples, mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Origins (N, 3) on a plane in front of ``mesh`` and the direction ``d`` of the sample rays,
    moved :data:`SAMPLE_NUDGE_MODULES` off the sample grid's points."""
    p = surface.placement
    d = p.d
    lead = float(np.max((p.center - np.asarray(mesh.vertices)) @ d))
    start = max(lead, 0.0) + 1.0
    x, y = p.sample_xy(surface.modules)
    du, dv = SAMPLE_NUDGE_MODULES
    return p.to_world(x + du * p.module_size, y + dv * p.module_size, -start).reshape(-1, 3), d


@dataclass(frozen=True, eq=False)
class Illumination:
    """The lightings a carve is judged under, with their lamps' world directions.

    Attributes
    ----------
    lightings : tuple of sim.conditions.Lighting
    directions : (m, 3) float
        Unit directions towards every distinct lamp of the lightings (world frame).
    lamp_index : tuple of tuple of int
        Per lighting, the rows of ``directions`` of its lamps (in its ``lamps`` order).
    blur_modules : float >= 0
        The strongest camera blur (sigma, modules) SC is judged under.
    """

    lightings: tuple[Lighting, ...]
    directions: np.ndarray
    lamp_index: tuple[tuple[int, ...], ...]
    blur_modules: float = CAMERA_BLUR_MODULES


def illumination_for(placement, lightings, blur_modules: float = CAMERA_BLUR_MODULES) -> Illumination:
    """An :class:`Illumination` of ``lightings`` for a code at ``placement``: lamp elevations
    above the code's plane (normal ``-d``), azimuths from the image right ``u`` towards ``v``."""
    lightings = tuple(lightings)
    if not lightings or not all(isinstance(L, Lighting) for L in lightings):
        raise InputError("lightings must be one or more sim.conditions.Lighting records")
    keys: list[tuple[float, float]] = []
    index = []
    for L in lightings:
        rows = []
        for lamp in L.lamps:
            key = (lamp.elevation_deg, lamp.azimuth_deg)
            if key not in keys:
                keys.append(key)
            rows.append(keys.index(key))
        index.append(tuple(rows))
    lamps = {(x.elevation_deg, x.azimuth_deg): x for L in lightings for x in L.lamps}
    dirs = np.array([lamp_direction(lamps[k], placement.u, placement.v, -placement.d) for k in keys]).reshape(-1, 3)
    return Illumination(lightings=lightings, directions=dirs, lamp_index=tuple(index), blur_modules=float(blur_modules))


def _hit_samples(carved: trimesh.Trimesh, surface: SurfaceSamples, which: np.ndarray | None = None):
    """Points (N, 3) where the sample rays along ``d`` meet ``carved`` and normals facing back;
    with ``which`` (indices into the flattened samples), those samples' only."""
    origins, d = _sample_origins(surface, carved)
    if which is not None:
        origins = origins[which]
    hits = engine_for(carved).first_hit(origins, np.broadcast_to(d, origins.shape))
    if not hits.hit.all():
        raise PlacementError(
            f"{int((~hits.hit).sum())} sample rays miss the carved mesh: the pockets cut through it; "
            "use a thicker region or a larger minimum wall"
        )
    normals = hits.normals
    return hits.points, np.where((normals @ d)[:, None] > 0, -normals, normals)


def _fewer_paths(n_rays: int, share: int, least: int) -> int:
    """``n_rays // share`` paths, but at least ``least`` (at most ``n_rays``)."""
    return max(n_rays // share, min(n_rays, least))


def simulate_irradiance(
    carved: trimesh.Trimesh,
    surface: SurfaceSamples,
    material: Material,
    directions,
    *,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    known: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Irradiance at the symbol's samples under the sky and under each lamp (unit irradiance).

    As :func:`simulate_gray`, with :func:`sim.irradiance.lamp_irradiance` on the same paths.
    ``known``: (sky, lamps) as returned here, nan at the samples to trace; the others are
    taken as given (:func:`optimize_depths` passes those no change of depth can reach:
    :data:`REUSE_RADIUS_MODULES`, :data:`REUSE_RADIUS_SKY_MODULES`). A traced sample gets the
    value a full pass would give it.

    Returns
    -------
    sky : (n, n, s, s) float
    lamps : (m, n, n, s, s) float
    """
    n, s = surface.modules, surface.samples
    count = n * n * s * s
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    sky = np.full(count, np.nan)
    lamps = np.full((len(dirs), count), np.nan)
    if known is not None:
        sky, lamps = (np.array(a, dtype=np.float64) for a in known)
        if sky.size != count or lamps.size != len(dirs) * count:
            raise InputError(f"known irradiance must be ({n}, {n}, {s}, {s}) and ({len(dirs)}, {n}, {n}, {s}, {s}), "
                             f"got {sky.shape} and {lamps.shape}")
        sky, lamps = sky.reshape(-1), lamps.reshape(len(dirs), count)
    todo = np.flatnonzero(~np.isfinite(sky))
    # only the samples traced need their points (the others' carve around them is as it was)
    points, normals = _hit_samples(carved, surface, todo) if len(todo) else (np.zeros((0, 3)), np.zeros((0, 3)))
    if len(dirs) == 0:
        sky[todo] = _resolved_irradiance(carved, points, normals, material, n_rays=n_rays, seed=seed,
                                         point_ids=todo)
        return sky.reshape(n, n, s, s), np.zeros((0, n, n, s, s))
    if len(todo):
        E, L = lamp_irradiance(carved, points, normals, dirs, albedo=material.albedo,
                               bounces=material.bounces, n_rays=n_rays, seed=seed,
                               bounce_rays=_fewer_paths(n_rays, BOUNCE_RAY_SHARE, MIN_BOUNCE_RAYS),
                               lamp_rays=_fewer_paths(n_rays, LAMP_RAY_SHARE, MIN_LAMP_RAYS),
                               roulette=LOOP_ROULETTE, point_ids=todo)
        sky[todo] = _resolved_irradiance(carved, points, normals, material, n_rays=n_rays, seed=seed, estimate=E,
                                         point_ids=todo)
        lamps[:, todo] = L
    return sky.reshape(n, n, s, s), lamps.reshape(len(dirs), n, n, s, s)


def simulate_gray(
    carved: trimesh.Trimesh,
    surface: SurfaceSamples,
    material: Material,
    *,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    known_irradiance: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted gray at the symbol's samples on a carved mesh, looking along ``d``.

    Every sample ray of the placement's grid is cast along ``d`` onto ``carved`` (pocket
    floors where a module is carved, the surface elsewhere) and the irradiance there
    follows the material's model (:func:`sim.irradiance` with ``material.bounces``).

    Parameters
    ----------
    carved : trimesh.Trimesh, mm
    surface : SurfaceSamples
        The projection of the grid onto the uncarved mesh (gives the placement and ``n``).
    material : Material
    n_rays : int >= 1
    seed : int >= 0
    known_irradiance : (n, n, s, s) float, optional
        Irradiance already known at some samples (nan where not): those are taken as
        given and not traced (:func:`optimize_depths` passes its uncarved modules').

    Returns
    -------
    gray : (n, n, s, s) float, linear in [0, 1]
    irradiance : (n, n, s, s) float, relative to open sky (a sample whose rays all met the
        mesh is traced again with more rays: :data:`DARK_RECAST_FACTOR`)
    """
    # every sample's rays are its own (a fixed direction set turned into its frame, roulette
    # drawn by the sample's index), so tracing a subset gives those samples the values a full pass would
    n, s = surface.modules, surface.samples
    known = None if known_irradiance is None else (known_irradiance, np.zeros((0, n, n, s, s)))
    E, _lamps = simulate_irradiance(carved, surface, material, np.zeros((0, 3)), n_rays=n_rays, seed=seed,
                                    known=known)
    return np.clip(material.gray(E), 0.0, 1.0), E


def _resolved_irradiance(carved, points, normals, material: Material, *, n_rays: int, seed: int,
                         estimate: np.ndarray | None = None, point_ids: np.ndarray | None = None) -> np.ndarray:
    """:func:`sim.irradiance` at ``points`` (or the sky's ``estimate`` made there already); where
    no ray escaped, again with :data:`DARK_RECAST_FACTOR` times the rays (an estimate of 0 from
    a few rays is no measure) and the material's curve tells one ray from none
    (:data:`DARK_RECAST_GRAY`)."""
    kw = {"albedo": material.albedo, "bounces": material.bounces, "seed": seed, "roulette": LOOP_ROULETTE}
    ids = np.arange(len(points)) if point_ids is None else np.asarray(point_ids)
    E = irradiance(carved, points, normals, n_rays=n_rays, point_ids=ids, **kw) if estimate is None else np.array(estimate)
    dark = np.flatnonzero(E <= 0.0)
    one_ray = float(np.clip(material.gray(1.0 / n_rays), 0.0, 1.0) - np.clip(material.gray(0.0), 0.0, 1.0))
    if len(dark) and one_ray > DARK_RECAST_GRAY:
        E[dark] = irradiance(carved, points[dark], normals[dark], n_rays=n_rays * DARK_RECAST_FACTOR,
                             point_ids=ids[dark], **kw)
    return E


def evaluate_depths(
    mesh: trimesh.Trimesh,
    surface: SurfaceSamples,
    depths,
    matrix,
    function_mask,
    material: Material,
    target: str | Target = DEFAULT_TARGET,
    *,
    corner_depths: np.ndarray | None = None,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    camera_blur_modules: float = CAMERA_BLUR_MODULES,
    illumination: Illumination | None = None,
    goal_offset: np.ndarray | None = None,
    known_irradiance: np.ndarray | None = None,
    floors: SlopedFloors | None = None,
    connectors: bool = True,
) -> DepthState:
    """Carve ``depths`` into ``mesh``, simulate the samples and judge them against ``target``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm (uncarved, closed)
    surface : SurfaceSamples
    depths : (n, n) float, mm
    matrix, function_mask : (n, n) bool
        Modules meant black; function-pattern modules.
    material : Material
    target : str or Target
    corner_depths : (n + 1, n + 1) float, optional
        :func:`carve.pockets.grid_corner_depths` of ``mesh`` (computed when missing).
    n_rays, seed : as :func:`simulate_gray`
    camera_blur_modules : float >= 0
        Camera blur (sigma, modules) under which SC is judged (:func:`carve.targets.evaluate_target`).
    illumination : Illumination, optional
        Judge under each of its lightings (the camera exposed for each, its strongest
        blur) and keep the worst (:func:`carve.targets.worst_check`); None: the sky alone.
    goal_offset : (n, n) float, optional
        Extra margin below the target's goal per black module (target units).
    known_irradiance : (n, n, s, s) float, or (sky, lamps) with ``illumination``, optional
        Irradiance known at some samples (nan elsewhere), not traced again: the sky's
        (:func:`simulate_gray`), or, with ``illumination``, the sky's and each lamp's as
        :func:`simulate_irradiance` takes them (a :class:`DepthState`'s ``traced``).
    floors : carve.pockets.SlopedFloors, optional
        Sloped pocket floors below each module's depth (None: flat), down to the module's
        maximal depth (:func:`module_max_depths`).
    connectors : bool
        As :func:`carve.pockets.surface_pockets`: False for a mesh that is only traced.

    Returns
    -------
    DepthState
        ``gray`` and the report's prediction are under the sky alone; ``lit_gray`` under
        each lighting; ``irradiance`` under the lighting where each module fares worst.
    """
    start = time.perf_counter()
    depths = np.asarray(depths, dtype=np.float64)
    max_depths = None if floors is None else module_max_depths(surface)
    carved = surface_pockets(mesh, surface.placement, depths, corner_depths=corner_depths, floors=floors,
                             max_depths=max_depths, connectors=connectors)
    relief = deepest = judged = None
    if floors is not None:
        mean, most = floors.mean_relief(depths, surface.placement.module_size, max_depths)
        relief, deepest = _frozen(np.where(depths > 0, mean, 0.0)), _frozen(np.where(depths > 0, depths + most, 0.0))
        judged = floors.pocket_samples(depths, surface.placement.module_size, surface.samples)
    if illumination is None:
        gray, E = simulate_gray(carved, surface, material, n_rays=n_rays, seed=seed, known_irradiance=known_irradiance)
        traced = (_frozen(E), np.zeros((0, *E.shape)))
        check = evaluate_target(
            gray, matrix, function_mask, target, sc_blur_samples=float(camera_blur_modules) * surface.samples,
            goal_offset=goal_offset, judged_samples=judged,
        )
        lit: tuple = ()
    else:
        sky, lamps = simulate_irradiance(carved, surface, material, illumination.directions, n_rays=n_rays, seed=seed,
                                         known=known_irradiance)
        traced = (_frozen(sky), _frozen(lamps))
        gray = np.clip(material.gray(sky), 0.0, 1.0)
        fields, lit, checks = [], [], []
        for L, rows in zip(illumination.lightings, illumination.lamp_index):
            E_L = exposed_irradiance(sky, lamps[list(rows)], L)
            g_L = np.clip(material.gray(E_L), 0.0, 1.0)
            fields.append(E_L)
            lit.append(_frozen(g_L))
            checks.append(evaluate_target(
                g_L, matrix, function_mask, target, sc_blur_samples=illumination.blur_modules * surface.samples,
                goal_offset=goal_offset, judged_samples=judged,
            ))
        check = worst_check(checks)
        margins = np.stack([np.where(np.isfinite(c.margin), c.margin, np.inf) for c in checks])
        pick = np.argmin(margins, axis=0)
        E = np.take_along_axis(np.stack(fields), pick[None, :, :, None, None], axis=0)[0]
        lit = tuple(lit)
    return DepthState(
        depths=_frozen(depths.copy()),
        mesh=carved,
        gray=_frozen(gray),
        irradiance=_frozen(E),
        check=check,
        seconds=time.perf_counter() - start,
        lit_gray=lit,
        relief=relief,
        deepest=deepest,
        traced=traced,
    )


def _iteration(index: int, state: DepthState, black: np.ndarray) -> DepthIteration:
    carved = black & (state.depths > 0)
    return DepthIteration(
        index=index,
        mean_depth_mm=float(state.pocket_depths[carved].mean()) if carved.any() else 0.0,
        n_failing=int((~state.check.module_ok).sum()),
        sc=state.check.sc,
        meets=state.check.meets,
        seconds=state.seconds,
    )


def _initial_depths(
    material: Material, target: Target, function_mask: np.ndarray, module_size: float
) -> np.ndarray:
    """Per-module starting depth: the isolated square pocket that meets the module's goal."""
    white = float(to_target_units(material.gray(1.0), target))
    out = np.full(function_mask.shape, 1.0)
    for kind, drop in ((True, target.function_drop), (False, target.data_drop)):
        if drop is None:
            # iso-c: a black module must reach about GT - 0.15 SC with SC >= 0.4
            goal = white - 0.5 * target.min_sc - 0.5 * (target.min_modulation or 0.0) * target.min_sc
        else:
            goal = white - drop
        goal = min(max(goal, 1e-3), white)
        linear = float(srgb_decode(goal)) if target.encoding == "srgb" else goal
        E = float(material.irradiance(linear, clip=True))
        out[function_mask == kind] = float(isolated_module_depth(max(E, 1e-4), module_size))
    return out


def _design_goal(check: TargetCheck, black: np.ndarray) -> np.ndarray:
    """(n, n) float: the goal each black module is steered to (inf for white modules).

    For targets with per-module drops below white (``paper``) it is the target's own goal.
    A modulation target (``iso-c``) moves every goal with the global threshold, which the
    darkest module sets, and the loop would chase it; there the goal is the stable
    ``white - min_sc``: every black module that dark gives SC >= min_sc and, with all of
    them near it, modulations near 1. The target itself still judges the result.
    """
    t = check.target
    goal = np.where(black, check.goal, np.inf)
    if t.min_modulation is not None:
        goal = np.where(black, check.white - t.min_sc, np.inf)
        if t.function_drop is not None or t.data_drop is not None:
            goal = np.minimum(goal, np.where(black, check.goal, np.inf))
    return goal


def _model_step(
    state: DepthState, aim: np.ndarray, black: np.ndarray, material: Material, target: Target, module_size: float
) -> np.ndarray:
    """Depths from the view-factor model scaled to what the simulation shows.

    A module whose mean irradiance is ``E`` at depth ``t`` is taken as an isolated square
    pocket with its view factor scaled by ``k = E / F(t)`` (neighbours, bounced light); the
    step is the depth where ``k F`` reaches the irradiance of the aimed gray. nan where no
    step can be had.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        E = module_means_from_samples(np.asarray(state.irradiance))
        depth = np.where(black, state.depths, np.nan)
        k = E / pocket_view_factor(module_size, np.where(depth > 0, depth, np.nan))
        aim_c = np.clip(np.where(black, aim, np.nan), 1e-4, 1.0)
        if target.encoding == "srgb":
            lin = srgb_decode(np.nan_to_num(aim_c, nan=1.0))
        else:
            lin = np.nan_to_num(aim_c, nan=1.0)
        E_aim = np.asarray(material.irradiance(lin, clip=True), dtype=np.float64)
        want = E_aim / k
        ok = black & np.isfinite(want) & (want > 1e-6) & (want < 1.0 - 1e-6)
    out = np.full(depth.shape, np.nan)
    if ok.any():
        out[ok] = isolated_module_depth(want[ok], module_size)
    return out


def optimize_depths(
    mesh: trimesh.Trimesh,
    surface: SurfaceSamples,
    matrix,
    function_mask,
    *,
    material: Material,
    target: str | Target = DEFAULT_TARGET,
    layer_height: float | None = None,
    min_depth: float = MIN_DEPTH_MM,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    initial=None,
    corner_depths: np.ndarray | None = None,
    progress: Callable[[DepthIteration], None] | None = None,
    illumination: Illumination | None = None,
    goal_offset: np.ndarray | None = None,
    reuse_uncarved: bool | None = None,
    floors: SlopedFloors | None = None,
    repair_share: float = 0.0,
    close_short: bool | None = None,
) -> DepthResult:
    """The shallowest per-module depths that make the carved code meet ``target``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        The uncarved, closed mesh.
    surface : SurfaceSamples
        :func:`carve.surface.project_grid` of the placement on ``mesh``.
    matrix : (n, n) bool
        Modules to carve (after module optimization).
    function_mask : (n, n) bool
    material : Material
        Its irradiance model and curve predict the gray.
    target : str or Target
    layer_height : float, mm, optional
        Depths on whole layers only (rounded up; maximal depths rounded down).
    min_depth : float, mm, >= 0
        Shallowest pocket (rounded up to a layer).
    max_iterations : int >= 1
        Simulations at most.
    n_rays, seed : ray directions of the fixed set.
    initial : (n, n) float, mm, optional
        Starting depths (default: per module, the isolated square pocket meeting its goal).
    corner_depths : (n + 1, n + 1) float, optional
        :func:`carve.pockets.grid_corner_depths` (computed when missing).
    progress : callable, optional
        Called with each :class:`DepthIteration`.
    illumination, goal_offset
        As :func:`evaluate_depths`: the target holds under the worst lighting.
    floors : carve.pockets.SlopedFloors, optional
        Sloped floors below the depths found (:func:`evaluate_depths`); None: flat.
    reuse_uncarved : bool, optional
        Trace the samples of uncarved modules once, in the first iteration, and reuse
        their irradiance after (default :data:`REUSE_UNCARVED`); under the sky alone only
        (a lamp's light reaches an uncarved sample past carved ridges).
    repair_share : float in [0, 1]
        From iteration :data:`REPAIR_FROM` on, once no more than this share of the black
        modules fails, only failing modules move, deeper (0: only in the last
        :data:`REPAIR_ITERATIONS`). Trades a little depth for the loop's tail, where it
        fixed a module or two an iteration long after the mean depth settled.
    close_short : bool, optional
        Close a module's bracket once its passing end passes by less than :data:`GOAL_MARGIN`
        (short of the aim: a shallower depth would pass by less still), not only once it is
        narrower than the tolerance. Regula falsi otherwise creeps from that end towards the
        failing one, 15% of the bracket an iteration, each time passing on a margin the loop
        does not aim for, and every move keeps the samples around it traced. Default: for a
        material with bounced light (:data:`CLOSE_SHORT`).

    Returns
    -------
    DepthResult
        The cheapest state that met the target, or, if none did, the one with the fewest
        failing modules (``meets_target`` False, ``at_max`` says which cannot be helped).
    """
    t = get_target(target)
    material = _check_material(material)
    black = np.asarray(matrix, dtype=bool)
    func = np.asarray(function_mask, dtype=bool)
    n = surface.modules
    _check_loop(black, func, n, max_iterations, min_depth)
    if not (np.isfinite(repair_share) and 0.0 <= repair_share <= 1.0):
        raise InputError(f"repair_share must be in [0, 1], got {repair_share!r}")
    if close_short is None:
        close_short = CLOSE_SHORT and material.bounces != 0
    if corner_depths is None:
        corner_depths = grid_corner_depths(mesh, surface.placement, n)
    limits = _DepthLimits.of(surface, black, layer_height, min_depth)
    module_size = surface.placement.module_size
    if initial is None:
        depth = _initial_depths(material, t, func, module_size)
        if floors is not None:
            deeper = func & (t.function_quantile is not None)
            depth = depth * np.where(deeper, SLOPED_START_SHARE * QUANTILE_FUNCTION_START, SLOPED_START_SHARE)
    else:
        depth = np.asarray(initial, dtype=np.float64)
        if depth.shape != (n, n):
            raise InputError(f"initial depths must be ({n}, {n}), got {depth.shape}")
    blobs = None if floors is None else floors.blobs(black)
    depth = _one_depth_a_blob(depth, blobs, limits, black)

    br = _Brackets.empty(n)
    n_dark = max(1, int(math.ceil(SC_DARK_SHARE * n * n)))
    n_black = int(black.sum())
    best: DepthState | None = None
    fallback: DepthState | None = None
    history: list[DepthIteration] = []
    converged = False
    known = uncarved = None
    reuse = REUSE_UNCARVED if reuse_uncarved is None else bool(reuse_uncarved)
    for index in range(max_iterations):
        state = evaluate_depths(
            mesh, surface, depth, black, func, material, t, corner_depths=corner_depths, n_rays=n_rays, seed=seed,
            illumination=illumination, goal_offset=goal_offset, known_irradiance=known, floors=floors,
            connectors=False,
        )
        if uncarved is None and reuse and illumination is None:
            uncarved = uncarved_irradiance(state.irradiance, black)
        it = _iteration(index, state, black)
        history.append(it)
        if progress is not None:
            progress(it)
        best, fallback = _keep_best(best, fallback, state, it, black)
        repair = index >= max_iterations - REPAIR_ITERATIONS - 1 or (
            index >= REPAIR_FROM and it.n_failing <= repair_share * n_black)
        new, passing, failing, closed = _step(state, depth, br, black, material, t, module_size, limits, n_dark,
                                              repair, close_short)
        new = _one_depth_a_blob(new, blobs, limits, black)
        settled = passing & (closed | (depth <= limits.lowest + 1e-9))
        stuck = failing & (depth >= limits.max_d - 1e-9)
        if np.allclose(new, depth, atol=1e-9, rtol=0.0) or (state.check.meets and np.all((settled | stuck)[black])):
            converged = True
            break
        known = reusable_irradiance(state.traced, depth, new,
                                    REUSE_RADIUS_SKY_MODULES if illumination is None else REUSE_RADIUS_MODULES)
        if uncarved is not None:
            known = np.where(np.isfinite(known[0]), known[0], uncarved)
        elif illumination is None:
            known = known[0]
        depth = new

    chosen = best if best is not None else fallback
    # the loop traced its meshes without the connectors; the one kept gets them
    chosen = replace(chosen, mesh=surface_pockets(
        mesh, surface.placement, chosen.depths, corner_depths=corner_depths, floors=floors,
        max_depths=None if floors is None else module_max_depths(surface)))
    # failing at the maximal depth: only a larger module, more ECC or thicker material helps
    chosen_fail = black & ~chosen.check.module_ok
    at_max = chosen_fail & (chosen.depths >= limits.max_d - 1e-9)
    return DepthResult(
        state=chosen,
        max_depths=_frozen(limits.max_d),
        at_max=_frozen(at_max),
        iterations=tuple(history),
        converged=converged,
        method="optimized",
    )


def _one_depth_a_blob(depth: np.ndarray, blobs: np.ndarray | None, limits: "_DepthLimits",
                      black: np.ndarray) -> np.ndarray:
    """``depth`` with every module of a wide blob (:meth:`carve.pockets.SlopedFloors.blobs`)
    at the depth its neediest module asks for, within each module's limits (a thinner part
    under one of them keeps its wall), snapped as :meth:`_DepthLimits.snap` does."""
    if blobs is not None and blobs.any():
        deepest = np.zeros(int(blobs.max()) + 1)
        np.maximum.at(deepest, blobs.ravel(), depth.ravel())
        depth = np.where(blobs > 0, deepest[blobs], depth)
    return limits.snap(depth, black)


def _check_loop(black: np.ndarray, func: np.ndarray, n: int, max_iterations, min_depth) -> None:
    """The arguments of :func:`optimize_depths`, checked where they enter."""
    if black.shape != (n, n) or func.shape != (n, n):
        raise InputError(f"matrix and function_mask must be ({n}, {n}) for this surface, got {black.shape}, {func.shape}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise InputError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    if not (np.isfinite(min_depth) and min_depth >= 0):
        raise InputError(f"min_depth must be a number of mm >= 0, got {min_depth!r}")


@dataclass(frozen=True)
class _DepthLimits:
    """The depths the loop may carve: per module at most ``max_d`` (n, n), at least ``lowest``,
    on whole layers of ``layer`` mm (None: any depth); brackets narrower than ``tol`` are closed."""

    max_d: np.ndarray
    lowest: float
    layer: float | None
    tol: float

    @classmethod
    def of(cls, surface: SurfaceSamples, black: np.ndarray, layer_height, min_depth: float) -> "_DepthLimits":
        """The limits of ``surface``; PlacementError where a black module has no room for the shallowest pocket."""
        layer = None if layer_height is None else _check_layer(layer_height)
        max_d = module_max_depths(surface, layer)
        lowest = float(snap_to_layers(max(min_depth, layer or 0.0, 1e-3), layer))
        if np.any(black & (max_d < lowest)):
            bad = np.argwhere(black & (max_d < lowest))[0]
            raise PlacementError(
                f"too thin here: module (row {bad[0]}, column {bad[1]}) allows only {max_d[tuple(bad)]:.2f} mm "
                f"of pocket (at least {lowest:g} mm needed): pick a thicker region or a thinner wall"
            )
        return cls(max_d=max_d, lowest=lowest, layer=layer, tol=max(DEPTH_TOLERANCE_MM, layer or 0.0))

    def snap(self, depths: np.ndarray, black: np.ndarray) -> np.ndarray:
        """``depths`` on whole layers within the limits for black modules, 0 for white ones."""
        return np.where(black, np.clip(snap_to_layers(depths, self.layer), self.lowest, self.max_d), 0.0)


@dataclass(eq=False)
class _Brackets:
    """What the loop knows per module, (n, n) arrays: the deepest failing depth ``lo`` and the
    shallowest passing ``hi`` with their means ``g_lo``, ``g_hi``; the previous depth and mean
    (for the secant); ``extra``, how much the goals are tightened while SC falls short."""

    lo: np.ndarray
    g_lo: np.ndarray
    hi: np.ndarray
    g_hi: np.ndarray
    prev_d: np.ndarray
    prev_g: np.ndarray
    extra: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "_Brackets":
        return cls(lo=np.zeros((n, n)), g_lo=np.full((n, n), np.nan), hi=np.full((n, n), np.inf),
                   g_hi=np.full((n, n), np.nan), prev_d=np.full((n, n), np.nan), prev_g=np.full((n, n), np.nan),
                   extra=np.zeros((n, n)))

    def tighten_for_sc(self, check: TargetCheck, design: np.ndarray, black: np.ndarray, n_dark: int,
                       min_sc: float) -> None:
        """SC falls short: once the darkest black modules (those that make the dark tenth of
        SC) meet their goals, tighten those goals by the shortfall and reopen their brackets."""
        means = check.module_means
        dark = np.zeros(black.shape, dtype=bool)
        idx = np.flatnonzero(black)
        dark.flat[idx[np.argsort(means.flat[idx], kind="stable")[:n_dark]]] = True
        if np.all(means[dark] <= (design - self.extra)[dark]):
            self.extra = np.where(dark, self.extra + (min_sc - check.sc) + GOAL_MARGIN, self.extra)
            self.hi = np.where(dark, np.inf, self.hi)
            self.g_hi = np.where(dark, np.nan, self.g_hi)

    def update(self, depth: np.ndarray, means: np.ndarray, passing: np.ndarray, failing: np.ndarray) -> None:
        """Deepest failing, shallowest passing depth; reset an end the new verdict contradicts."""
        upd = failing & (depth > self.lo)
        self.lo = np.where(upd, depth, self.lo)
        self.g_lo = np.where(upd, means, self.g_lo)
        bad_hi = failing & (self.hi <= depth)
        self.hi = np.where(bad_hi, np.inf, self.hi)
        upd = passing & (depth < self.hi)
        self.hi = np.where(upd, depth, self.hi)
        self.g_hi = np.where(upd, means, self.g_hi)
        bad_lo = passing & (self.lo >= depth)
        self.lo = np.where(bad_lo, 0.0, self.lo)


def _keep_best(best: DepthState | None, fallback: DepthState | None, state: DepthState, it: DepthIteration,
               black: np.ndarray) -> tuple[DepthState | None, DepthState]:
    """(cheapest state that met the target, state with the fewest failing modules), ``state`` counted."""
    check = state.check
    if check.meets and (best is None or state.depths.sum() < best.depths.sum() - 1e-9):
        best = state
    if fallback is None or it.n_failing < _iteration(0, fallback, black).n_failing or (
        it.n_failing == _iteration(0, fallback, black).n_failing and check.sc > fallback.check.sc
    ):
        fallback = state
    return best, fallback


def _step(state: DepthState, depth: np.ndarray, br: _Brackets, black: np.ndarray, material: Material,
          t: Target, module_size: float, limits: _DepthLimits, n_dark: int, repair: bool, close_short: bool = False):
    """One step of the loop from ``state``, simulated at ``depth``: the verdict per module
    against the design goal, the brackets updated, the next depths on whole layers.
    Returns (new depths, passing, failing, closed), (n, n) arrays."""
    check, means = state.check, state.check.module_means
    design = _design_goal(check, black)
    if not check.sc_ok:
        br.tighten_for_sc(check, design, black, n_dark, t.min_sc)
    goal = design - br.extra
    passing = black & (means <= goal)
    failing = black & ~passing
    br.update(depth, means, passing, failing)
    aim = goal - GOAL_MARGIN
    model = _model_step(state, aim, black, material, t, module_size)
    new, bracket, closed = _next_depths(br, depth, means, aim, model, passing, failing, limits.tol, repair,
                                        close_short)
    new = limits.snap(new, black)
    # snapped onto the passing end of a bracket: done
    new = np.where(bracket & (new >= br.hi), br.hi, new)
    br.prev_d, br.prev_g = depth, means
    return new, passing, failing, closed


def _next_depths(br: _Brackets, depth: np.ndarray, means: np.ndarray, aim: np.ndarray, model: np.ndarray,
                 passing: np.ndarray, failing: np.ndarray, tol: float, repair: bool, close_short: bool = False):
    """The next depths before snapping, and the (n, n) masks of bracketed and closed modules.

    Unbracketed modules step by the secant through the last two means, else the model step,
    else a fixed growth or shrink; bracketed ones by regula falsi inside the bracket until it
    is narrower than ``tol`` (or, ``close_short``, its passing end misses ``aim``). In the
    ``repair`` iterations only failing modules move, deeper, so that the loop ends on a met target.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (means - br.prev_g) / (depth - br.prev_d)
        secant = depth + (aim - means) / slope
        usable = np.isfinite(secant) & (slope < 0)
        bracket = np.isfinite(br.hi) & (br.lo > 0)
        frac = np.clip((br.g_lo - aim) / (br.g_lo - br.g_hi), 0.15, 0.85)
        frac = np.where(np.isfinite(frac), frac, 0.5)
    new = depth.copy()
    # failing without a passing depth yet: deeper
    grow = failing & ~bracket
    up = np.where(usable, secant, np.where(np.isfinite(model), model, depth * GROWTH))
    new = np.where(grow, np.clip(up, depth * 1.1, depth * MAX_STEP_UP), new)
    # passing without a failing depth yet: shallower
    shrink = passing & ~bracket
    down = np.where(usable, secant, np.where(np.isfinite(model), model, depth * SHRINK))
    new = np.where(shrink, np.clip(down, depth * MAX_STEP_DOWN, depth * 0.92), new)
    # bracketed: regula falsi inside the bracket, or done (closed at its passing end)
    closed = bracket & (br.hi - br.lo <= tol + 1e-9)
    if close_short:
        closed |= bracket & (br.g_hi >= aim)
    inside = br.lo + frac * (br.hi - br.lo)
    new = np.where(bracket & ~closed, inside, new)
    new = np.where(closed, br.hi, new)
    if repair:
        new = np.where(passing, depth, np.maximum(new, depth * REPAIR_GROWTH))
    return new, bracket, closed

def _check_material(material: Material) -> Material:
    """``material``, checked to be a :class:`sim.material.Material`."""
    if not isinstance(material, Material):
        raise InputError(f"material must be a sim.material.Material, got {type(material).__name__}")
    return material


def uniform_depths(
    mesh: trimesh.Trimesh,
    surface: SurfaceSamples,
    matrix,
    function_mask,
    depth: float,
    *,
    material: Material,
    target: str | Target = DEFAULT_TARGET,
    layer_height: float | None = None,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    corner_depths: np.ndarray | None = None,
    floors: SlopedFloors | None = None,
) -> DepthResult:
    """Every carved module at one depth (for comparisons), judged like an optimized carve.

    A module whose maximal depth is smaller is cut at its maximal depth (counted in
    ``clipped``). Parameters as :func:`optimize_depths`; ``depth`` in mm, > 0 (with
    ``floors``, the rim's: the floors sink below it).
    """
    if not (isinstance(depth, (int, float, np.floating)) and math.isfinite(depth) and depth > 0):
        raise InputError(f"uniform depth must be a number of mm > 0, got {depth!r}")
    black = np.asarray(matrix, dtype=bool)
    layer = None if layer_height is None else _check_layer(layer_height)
    max_d = module_max_depths(surface, layer)
    want = float(snap_to_layers(float(depth), layer))
    depths = np.where(black, np.minimum(want, max_d), 0.0)
    if np.any(black & (depths <= 0)):
        raise PlacementError(
            "too thin here: some modules allow no pocket at all; pick a thicker region or a thinner wall"
        )
    state = evaluate_depths(
        mesh, surface, depths, black, function_mask, _check_material(material), target,
        corner_depths=corner_depths, n_rays=n_rays, seed=seed, floors=floors,
    )
    fail = black & ~state.check.module_ok
    return DepthResult(
        state=state,
        max_depths=_frozen(max_d),
        at_max=_frozen(fail & (depths >= max_d - 1e-9)),
        iterations=(_iteration(0, state, black),),
        converged=True,
        method="uniform",
        clipped=int((black & (max_d < want)).sum()),
    )


def worst_margin(check: TargetCheck) -> float:
    """The target's tightest rule, in target units: >= 0 exactly when ``check`` meets it.

    The least of every module's :attr:`~carve.targets.TargetCheck.margin` and of
    ``SC - min_sc``; a continuous function of the depths, for root finding.
    """
    margins = np.asarray(check.margin, dtype=np.float64)
    worst = float(np.nanmin(margins)) if margins.size else math.inf
    return min(worst, float(check.sc - check.target.min_sc))


def shallowest_uniform_depths(
    mesh: trimesh.Trimesh,
    surface: SurfaceSamples,
    matrix,
    function_mask,
    *,
    material: Material,
    target: str | Target = DEFAULT_TARGET,
    layer_height: float | None = None,
    tolerance: float = DEPTH_TOLERANCE_MM,
    n_rays: int = AO_N_RAYS,
    seed: int = DEFAULT_SEED,
    corner_depths: np.ndarray | None = None,
    progress: Callable[[DepthIteration], None] | None = None,
) -> DepthResult:
    """The shallowest single depth for every carved module that meets the target.

    The baseline that per-module depths are compared against (the paper's "uniform
    carving"). Each trial is a whole :func:`uniform_depths` evaluation (pockets cut,
    samples simulated with the material's own model), so the search spends few of them:

    1. A starting bracket from the material without inter-reflection (``bounces=0``):
       ambient occlusion only is darker than any bounced light in the same pockets, so
       its shallowest depth is a cheap estimate from below. Those trials are ten times
       faster than converged bounces in deep pockets.
    2. On the material's own model, steps of :data:`GROWTH` up (or :data:`SHRINK` down)
       from there until the target's verdict changes.
    3. Regula falsi with the Illinois correction on :func:`worst_margin` inside the
       bracket, until it is narrower than ``tolerance`` (or one layer).

    Parameters
    ----------
    mesh, surface, matrix, function_mask, material, target, layer_height, n_rays, seed, corner_depths
        As :func:`uniform_depths`.
    tolerance : float, mm, > 0
        Width of the final bracket: the answer is at most this much deeper than needed.
    progress : callable, optional
        Called with a :class:`DepthIteration` after every trial on the material's own model.

    Returns
    -------
    DepthResult
        The shallowest passing trial (``method`` 'uniform'; ``iterations`` every trial on
        the material's model, ``converged`` True when the bracket closed). When even the
        deepest allowed depth misses the target, that trial, not meeting it.
    """
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance must be a number of mm > 0, got {tolerance!r}")
    mat = _check_material(material)
    tgt = get_target(target)
    black = np.asarray(matrix, dtype=bool)
    layer = None if layer_height is None else _check_layer(layer_height)
    width = max(float(tolerance), layer or 0.0)
    deepest = float(module_max_depths(surface, layer)[black].max())
    lowest = min(float(snap_to_layers(MIN_DEPTH_MM, layer)), deepest)
    if corner_depths is None:
        corner_depths = grid_corner_depths(mesh, surface.placement, surface.modules)

    def trials_on(model: Material, on_trial=None) -> _UniformTrials:
        run = partial(uniform_depths, mesh, surface, black, function_mask, material=model, target=tgt,
                      layer_height=layer, n_rays=n_rays, seed=seed, corner_depths=corner_depths)
        return _UniformTrials(run, layer, lowest, deepest, on_trial)

    history: list[DepthIteration] = []

    def record(result: DepthResult) -> None:
        it = _iteration(len(history), result.state, black)
        history.append(it)
        if progress is not None:
            progress(it)

    # start: the deepest isolated pocket that meets its module's goal, refined without bounces
    guess = _initial_depths(mat, tgt, np.asarray(function_mask, dtype=bool), surface.placement.module_size)
    start = float(np.clip(guess[black].max(), lowest, deepest))
    if mat.bounces != 0:
        estimate, _last, _closed = _shallowest_passing(trials_on(replace(mat, bounces=0)), start, black, width)
        if estimate is not None:
            start = float(estimate.depths[black].max())
    best, last, closed = _shallowest_passing(trials_on(mat, record), start, black, width)
    chosen = best if best is not None else last
    return DepthResult(
        state=chosen.state,
        max_depths=chosen.max_depths,
        at_max=chosen.at_max,
        iterations=tuple(history),
        converged=bool(closed and best is not None),
        method="uniform",
        clipped=chosen.clipped,
    )


@dataclass(eq=False)
class _UniformTrials:
    """Uniform-depth trials on one material model (``run(depth)``), each depth on whole layers
    within [``lowest``, ``deepest``] and run once; ``on_trial`` sees every new trial."""

    run: Callable[[float], DepthResult]
    layer: float | None
    lowest: float
    deepest: float
    on_trial: Callable[[DepthResult], None] | None = None
    tried: dict = field(default_factory=dict)

    def snap(self, depth: float) -> float:
        return float(np.clip(snap_to_layers(depth, self.layer), self.lowest, self.deepest))

    def at(self, depth: float) -> DepthResult:
        depth = self.snap(depth)
        if depth not in self.tried:
            self.tried[depth] = self.run(depth)
            if self.on_trial is not None:
                self.on_trial(self.tried[depth])
        return self.tried[depth]


def _shallowest_passing(trials: _UniformTrials, start: float, black: np.ndarray,
                        width: float) -> tuple[DepthResult | None, DepthResult, bool]:
    """(shallowest passing trial or None, last trial, bracket closed), searched from ``start``:
    steps until the verdict changes, then regula falsi inside the bracket."""
    first = trials.at(start)
    if first.meets_target:
        lo, hi = _bracket_below(trials, first, black)
        if lo is None:
            return trials.at(hi[0]), first, True  # passes down to the lowest depth allowed
    else:
        lo, hi = _bracket_above(trials, first, start)
        if hi is None:
            return None, trials.at(trials.deepest), False
    hi_d = _illinois(trials, lo, hi, width)
    return trials.at(hi_d), trials.at(hi_d), True


def _bracket_below(trials: _UniformTrials, first: DepthResult, black: np.ndarray):
    """From a passing ``first``, steps of :data:`SHRINK` down until a trial fails:
    ((depth, margin) failing or None, (depth, margin) passing)."""
    lo = None
    hi = (float(first.depths[black].max()), worst_margin(first.check))
    d = hi[0]
    while d > trials.lowest + 1e-9:
        d = max(d * SHRINK, trials.lowest)
        r = trials.at(d)
        if not r.meets_target:
            lo = (d, worst_margin(r.check))
            break
        hi = (d, worst_margin(r.check))
    return lo, hi


def _bracket_above(trials: _UniformTrials, first: DepthResult, start: float):
    """From a failing ``first`` at ``start``, steps of :data:`GROWTH` up until a trial passes:
    ((depth, margin) failing, (depth, margin) passing or None)."""
    hi = None
    lo = (start, worst_margin(first.check))
    d = start
    while d < trials.deepest - 1e-9:
        d = min(d * GROWTH, trials.deepest)
        r = trials.at(d)
        if r.meets_target:
            hi = (d, worst_margin(r.check))
            break
        lo = (d, worst_margin(r.check))
    return lo, hi


def _illinois(trials: _UniformTrials, lo: tuple[float, float], hi: tuple[float, float], width: float) -> float:
    """Regula falsi with the Illinois correction on the margins of the bracket (``lo`` failing,
    ``hi`` passing) until it is narrower than ``width``: the passing end's depth."""
    side = 0  # Illinois: which end was kept last (-1 lo, +1 hi)
    (lo_d, f_lo), (hi_d, f_hi) = lo, hi
    while hi_d - lo_d > width + 1e-9:
        span = hi_d - lo_d
        x = hi_d - f_hi * span / (f_hi - f_lo) if f_hi != f_lo else lo_d + 0.5 * span
        # inside the bracket, at least a quarter of the tolerance from its ends, on a layer
        x = float(np.clip(x, lo_d + 0.25 * width, hi_d - 0.25 * width))
        x = trials.snap(x)
        if x >= hi_d - 1e-9 or x <= lo_d + 1e-9:  # snapped onto an end: one layer apart
            break
        r = trials.at(x)
        if r.meets_target:
            hi_d, f_hi = x, worst_margin(r.check)
            f_lo = f_lo * 0.5 if side == 1 else f_lo
            side = 1
        else:
            lo_d, f_lo = x, worst_margin(r.check)
            f_hi = f_hi * 0.5 if side == -1 else f_hi
            side = -1
    return hi_d
