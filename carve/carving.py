"""The whole carve, in memory: payload + mesh + placement + material -> carved mesh and its numbers.

:func:`carve` runs the stages of DESIGN.md's flow, as one :class:`carve.settings.CarveSettings`
asks, and reads or writes no file:

1. ``qr``: :func:`carve.qr.encode` the payload (version, level, mask as asked), unless the
   caller passes the symbol it encoded already;
2. ``surface``: :func:`carve.surface.project_grid` the module grid onto the mesh along ``d``
   (refuses a region off the mesh, hidden, too steep or too thin);
3. ``modules``: :func:`carve.modules.optimize` with the neighbourhood proxy of per-module
   darkness (mask, padding, then flips of black data/EC modules within the error budget);
4. ``depths``: the settings' depth method (:data:`DEPTH_METHODS`: ``optimized``,
   :func:`carve.depth.optimize_depths`; ``shallowest``, the shallowest uniform depth that
   meets the target; or one uniform depth in mm), the material's irradiance model in the
   loop, judged by the named target (:mod:`carve.targets`);
5. the carved mesh from :func:`carve.pockets.surface_pockets` (watertight, one body).

The result is a :class:`CarveResult`, met or not: a target that cannot be met is a result
with ``meets_target`` False, the failing modules and advice, not an exception. Exceptions
(:class:`sim.errors.ShadowQRError` subclasses) are for input that cannot be processed: an
open mesh, a region off the mesh, a payload too long, a shape too thin.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import trimesh

from carve.depth import (
    DepthIteration,
    DepthResult,
    optimize_depths,
    shallowest_uniform_depths,
    uniform_depths,
)
from carve.mesh import check_closed
from carve.modules import DEFAULT_RESERVE, ModuleResult, NeighbourhoodModel, optimize
from carve.placement import Placement
from carve.pockets import SlopedFloors, floors_for, grid_corner_depths
from carve.qr import QRSymbol, encode
from carve.room import REPAIR_SHARE, conditions_illumination, refine_for_conditions
from carve.settings import (
    DEFAULT_ECC,
    DEPTH_OPTIMIZED,
    DEPTH_SHALLOWEST,
    DEPTH_UNIFORM,
    MODULE_LAM,
    RENDER_PX_PER_MODULE,
    CarveSettings,
    SymbolSettings,
    settings_from_keywords,
)
from carve.surface import (
    PlaneDeviation,
    SurfaceSamples,
    plane_deviation,
    project_grid,
)
from carve.targets import CONDITIONED_TARGETS, Target
from sim.camera import Camera
from sim.errors import InputError
from sim.checks import check_mesh
from sim.material import Material

__all__ = [
    "DEFAULT_ECC",
    "MODULE_LAM",
    "UNIFORM_SHALLOWEST",
    "DEPTH_METHODS",
    "CarveSettings",
    "CARVE_STAGES",
    "RENDER_PX_PER_MODULE",
    "CAMERA_STANDOFF_MM",
    "CAMERA_MARGIN_MODULES",
    "CarveResult",
    "carve_floors",
    "PlaneDeviation",
    "plane_deviation",
    "check_closed",
    "carve",
    "camera_along",
    "view_camera",
    "predicted_image",
    "printed_image",
    "modules_seen",
]

#: ``carve(uniform=...)`` of earlier versions: now ``CarveSettings(depth="shallowest")``.
UNIFORM_SHALLOWEST = DEPTH_SHALLOWEST
#: The stages :func:`carve` reports to its ``stage`` callback, in order (also its timings' keys).
CARVE_STAGES = ("qr", "surface", "modules", "depths")
#: The orthographic camera stands this far (mm) in front of the nearest vertex along -d.
CAMERA_STANDOFF_MM = 10.0
#: Extra margin (modules) on each side of the quiet zone in the render: at 8 px a module the
#: module edges then fall mid-way between multiples of 8 px. A camera's pixels never line up
#: with the modules, and exactly aligned ones defeat zxing-cpp's 8 x 8 px block binarizer
#: (every block inside one module is uniform): it read none of the bunny's renders so.
CAMERA_MARGIN_MODULES = 0.5


def carve_floors(shape: str, function_mask, conditions=None) -> SlopedFloors | None:
    """The pocket floors of a carve: :func:`carve.pockets.floors_for` for the cameras of its
    viewing conditions (their largest tilt off axis; none without conditions)."""
    return floors_for(shape, function_mask, tilt_deg=0.0 if conditions is None else conditions.max_tilt_deg)


@dataclass(frozen=True, eq=False)
class CarveResult:
    """A carve and what it predicts.

    Attributes
    ----------
    symbol : QRSymbol
        The error-free symbol carved (after the mask and padding steps of module
        optimization): what decoders should read, its ``matrix`` before flips.
    modules : ModuleResult or None
        Module optimization (None when it was turned off).
    matrix : (n, n) bool
        The modules carved (True = pocket): ``symbol.matrix`` less the flipped modules.
    placement : Placement
    surface : SurfaceSamples
        The grid projected on the uncarved mesh.
    material : Material
    target : Target
    depth : DepthResult
        Depths, carved mesh, predicted gray and its check.
    mesh : trimesh.Trimesh
        The carved mesh (watertight, one body).
    removed_volume_mm3 : float
        Volume of the input less that of the carved mesh.
    layer_height : float or None, mm
    uniform : float or None, mm
        The uniform depth carved, if any (the one found for ``depth='shallowest'``).
    timings_s : dict of str to float
        Seconds per stage ('qr', 'surface', 'modules', 'depths', 'total').
    conditions : carve.conditions.Conditions or None
        The viewing conditions the target was judged under (``room``), else None.
    predicted_reads : tuple of carve.room.CaseRead
        How each case of the conditions read on photographs of the prediction.
    floors : {'flat', 'sloped'}
        The pocket floors carved (:data:`carve.targets.FLOOR_SHAPES`).
    """

    symbol: QRSymbol
    modules: ModuleResult | None
    matrix: np.ndarray = field(repr=False)
    placement: Placement
    surface: SurfaceSamples = field(repr=False)
    material: Material
    target: Target
    depth: DepthResult = field(repr=False)
    mesh: trimesh.Trimesh = field(repr=False)
    removed_volume_mm3: float
    layer_height: float | None
    uniform: float | None
    timings_s: dict = field(default_factory=dict)
    conditions: object | None = None
    predicted_reads: tuple = ()
    floors: str = "flat"

    @property
    def pocket_floors(self) -> SlopedFloors | None:
        """The floors carved, as :func:`carve_floors` made them (None: flat)."""
        return carve_floors(self.floors, self.symbol.function_mask, self.conditions)

    # --- numbers of the report -----------------------------------------------------------

    @property
    def depths(self) -> np.ndarray:
        """(n, n) float, mm: pocket depth along ``d`` per symbol module (0 = uncarved)."""
        return self.depth.depths

    @property
    def carved(self) -> np.ndarray:
        """(n, n) bool: modules with a pocket."""
        return self.depths > 0

    @property
    def pocket_depths(self) -> np.ndarray:
        """(n, n) float, mm: mean depth of each module's pocket below the surface: its floor's
        mean (``depths`` with flat floors, more with sloped ones)."""
        return self.depth.state.pocket_depths

    @property
    def mean_depth_mm(self) -> float:
        """Mean pocket depth along ``d`` over the area of the black (carved) modules (the
        removed volume over that area, on a flat surface)."""
        c = self.carved
        return float(self.pocket_depths[c].mean()) if c.any() else 0.0

    @property
    def mean_depth_code_mm(self) -> float:
        """Mean depth over the whole code area, white modules counting 0."""
        return float(self.pocket_depths.mean())

    @property
    def max_depth_mm(self) -> float:
        """Deepest point of any pocket (a sloped floor's lowest corner)."""
        st = self.depth.state
        return float((self.depths if st.deepest is None else st.deepest).max())

    @property
    def flipped_modules(self) -> int:
        """Black data/EC modules module optimization turned white."""
        return 0 if self.modules is None else int(len(self.modules.flipped))

    @property
    def meets_target(self) -> bool:
        """The depths meet the target; under conditions, every predicted view reads too."""
        return self.depth.meets_target and all(r.met for r in self.predicted_reads)

    @property
    def failing_views(self) -> tuple:
        """Labels of the cases of the conditions whose predicted photo did not read."""
        return tuple(r.case.label for r in self.predicted_reads if not r.met)

    @property
    def sc_simulated(self) -> float:
        """Symbol contrast of the predicted samples, in the target's units."""
        return self.depth.check.sc

    @property
    def predicted_gray(self) -> np.ndarray:
        """(n, n, s, s) float: the optimizer's predicted linear gray at the samples."""
        return self.depth.state.gray

    @property
    def plane_deviation(self) -> PlaneDeviation:
        """How far the code's surface strays from a plane (limits reading off ``d``)."""
        return plane_deviation(self.surface)

    @property
    def failing_modules(self) -> np.ndarray:
        """(k, 2) int: (row, column) of the modules that miss the target."""
        return self.depth.check.failing

    def advice(self) -> tuple[str, ...]:
        """What would help when the target is not met (empty when it is)."""
        if self.meets_target:
            return ()
        out = []
        if self.failing_views:
            out.append(f"{len(self.failing_views)} of {len(self.predicted_reads)} views of {self.conditions.name} do not "
                       f"read in the prediction ({'; '.join(self.failing_views[:4])}"
                       f"{' ...' if len(self.failing_views) > 4 else ''}): smaller modules (--module-size) or a lower "
                       "version, a flatter or thicker region, fewer or lower lamps")
        check = self.depth.check
        fails = self.failing_modules
        func = self.symbol.function_mask
        if len(fails):
            n_func = int(sum(func[r, c] for r, c in fails))
            listed = ", ".join(f"({r}, {c})" for r, c in fails[:8]) + (" ..." if len(fails) > 8 else "")
            out.append(
                f"{len(fails)} modules miss the {self.target.name} target ({n_func} in function patterns): "
                f"row, column {listed}"
            )
        n_max = int(self.depth.at_max.sum())
        if n_max:
            out.append(
                f"{n_max} of them are already at their maximal depth (material thickness along the view "
                f"direction less the {self.surface.min_wall:g} mm wall): use larger modules (--module-size), "
                "a higher ECC level (--ecc, lets module optimization flip more modules white), a thicker "
                "region or a thinner wall"
            )
        if self.uniform is not None:
            out.append("uniform depth: a deeper --uniform, or leave it out to optimize the depths")
        if not check.sc_ok:
            out.append(
                f"symbol contrast {check.sc:.3f} is below {self.target.min_sc:g}: deeper pockets or "
                "larger modules"
            )
        if len(out) == (1 if len(fails) else 0) and not n_max:
            out.append("more iterations of the depth loop, or larger modules, may help")
        return tuple(out)


def carve(
    mesh: trimesh.Trimesh,
    payload: str | bytes,
    placement: Placement,
    settings: CarveSettings | None = None,
    *,
    symbol: QRSymbol | None = None,
    progress: Callable[[DepthIteration], None] | None = None,
    stage: Callable[[str], None] | None = None,
    extra_margins: np.ndarray | None = None,
    initial_depths: np.ndarray | None = None,
    predicted_views: bool = True,
    **keywords,
) -> CarveResult:
    """Carve a QR code of ``payload`` into ``mesh`` at ``placement``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed volume (watertight, consistently wound, outward normals). Not modified.
    payload : str or bytes
    placement : Placement
        Where the code goes and the view direction ``d`` (:func:`carve.placement.placement_for`,
        made with ``settings.placement``).
    settings : CarveSettings, optional
        What to carve and how (:mod:`carve.settings`: symbol, target and conditions,
        material, depth method, the loop's counts); default ``CarveSettings()``.
    symbol : QRSymbol, optional
        ``payload`` as :func:`carve.qr.encode` gave it with ``settings.symbol`` (a caller
        that encoded it already, to learn its size, passes it on instead of encoding twice).
    progress : callable, optional
        Called with each iteration of the depth loop.
    stage : callable, optional
        Called with the name of each stage as it starts, one of :data:`CARVE_STAGES`
        ('modules' only when ``settings.optimize_modules``); a caller draws progress with it.
    extra_margins : (n, n) float, optional
        Margins below the goal (target units) asked for modules that path renders
        misread (:func:`protocols.report.conditions_check`); conditioned targets only.
    initial_depths : (n, n) float, mm, optional
        Where the depth loop starts (e.g. the depths of an earlier carve of the same code).
    predicted_views : bool
        Conditioned targets: decode every case of the panel photographed from the prediction
        (:func:`carve.room.refine_for_conditions`; ``predicted_reads``, and ``meets_target``
        asks them all to read). False leaves them out (1.5 s on the bench's bunny), for a caller
        that confirms the carve on path renders of every case anyway, as ``shadowqr carve`` does.
    **keywords
        Deprecated: the settings as the keyword arguments of earlier versions (``material``,
        ``target``, ``version``, ``ecc``, ``mask``, ``layer_height``, ``uniform``,
        ``optimize_modules``, ``module_lam``, ``min_wall``, ``min_depth``,
        ``max_iterations``, ``n_rays``, ``seed``, ``conditions``), applied on ``settings``
        (:func:`carve.settings.settings_from_keywords`).

    Returns
    -------
    CarveResult

    Raises
    ------
    MeshError
        Not a closed volume (the message offers the repair).
    PlacementError
        The region leaves the mesh, is hidden or too steep, or the shape is too thin there.
    PayloadError
        The payload does not fit the version and level.
    InputError
        Other bad arguments.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if settings is not None and not isinstance(settings, CarveSettings):
        raise InputError(f"settings must be a carve.settings.CarveSettings, got {type(settings).__name__}")
    if keywords:
        warnings.warn("carve(): pass a carve.settings.CarveSettings instead of keyword arguments "
                      f"({', '.join(sorted(keywords))})", DeprecationWarning, stacklevel=2)
        settings = settings_from_keywords(settings, **keywords)
    s = CarveSettings() if settings is None else settings
    check_closed(mesh)
    if not isinstance(placement, Placement):
        raise InputError(f"placement must be a carve.placement.Placement, got {type(placement).__name__}")
    if not s.target.conditioned and extra_margins is not None:
        raise InputError(f"viewing conditions go with the {', '.join(CONDITIONED_TARGETS)} target, "
                         f"not {s.target.target.name}")

    def starts(name: str) -> float:
        if stage is not None:
            stage(name)
        return time.perf_counter()

    t = starts("qr")
    symbol = _symbol_of(payload, s.symbol, symbol)
    timings["qr"] = time.perf_counter() - t

    t = starts("surface")
    surface = project_grid(mesh, placement, symbol.size, min_wall=s.min_wall)
    corners = grid_corner_depths(mesh, placement, symbol.size)
    timings["surface"] = time.perf_counter() - t

    t = time.perf_counter()
    modules = None
    matrix = np.asarray(symbol.matrix, dtype=bool)
    if s.optimize_modules:
        t = starts("modules")
        modules = optimize(symbol, NeighbourhoodModel(), lam=s.module_lam, reserve=DEFAULT_RESERVE, seed=s.seed)
        symbol = modules.symbol
        matrix = np.asarray(modules.matrix, dtype=bool)
    timings["modules"] = time.perf_counter() - t

    t = starts("depths")
    job = _DepthJob(mesh=mesh, payload=payload, placement=placement, surface=surface, matrix=matrix,
                    function_mask=symbol.function_mask, corners=corners, settings=s, progress=progress,
                    extra_margins=extra_margins, initial_depths=initial_depths,
                    floors=carve_floors(s.floor_shape, symbol.function_mask, s.target.conditions),
                    predicted_views=bool(predicted_views))
    depth, reads, more = DEPTH_METHODS[s.depth_method](job)
    timings["depths"] = time.perf_counter() - t
    timings.update(more)
    carved = depth.mesh
    removed = float(mesh.volume - carved.volume)
    timings["total"] = time.perf_counter() - t0
    uniform = None
    if s.depth_method == DEPTH_SHALLOWEST:
        uniform = float(depth.depths[matrix].max())
    elif s.depth_method == DEPTH_UNIFORM:
        uniform = float(s.depth)
    return CarveResult(
        symbol=symbol,
        modules=modules,
        matrix=matrix,
        placement=placement,
        surface=surface,
        material=s.material,
        target=s.target.target,
        depth=depth,
        mesh=carved,
        removed_volume_mm3=removed,
        layer_height=s.layer_height,
        uniform=uniform,
        timings_s=timings,
        conditions=s.target.conditions,
        predicted_reads=reads,
        floors=s.floor_shape,
    )


def _symbol_of(payload: str | bytes, settings: SymbolSettings, symbol: QRSymbol | None) -> QRSymbol:
    """The symbol of ``payload``: ``symbol`` if it is the one ``settings`` encode, else encoded."""
    if symbol is None:
        return encode(payload, version=settings.version, ecc=settings.ecc, mask=settings.mask)
    if not isinstance(symbol, QRSymbol) or symbol.payload != payload or symbol.ecc != settings.ecc or any(
        want is not None and got != want for got, want in ((symbol.version, settings.version),
                                                           (symbol.mask, settings.mask))
    ):
        raise InputError("symbol must be the QRSymbol of the payload encoded with the settings' version, ecc and "
                         "mask (carve.qr.encode); leave it out to encode here")
    return symbol


@dataclass(frozen=True, eq=False)
class _DepthJob:
    """What a depth method works on: the projected grid, the modules to carve, the settings."""

    mesh: trimesh.Trimesh
    payload: str | bytes
    placement: Placement
    surface: SurfaceSamples
    matrix: np.ndarray
    function_mask: np.ndarray
    corners: np.ndarray
    settings: CarveSettings
    progress: Callable | None
    extra_margins: np.ndarray | None
    initial_depths: np.ndarray | None
    floors: SlopedFloors | None = None
    predicted_views: bool = True

    def common(self) -> dict:
        """Keyword arguments every depth function of :mod:`carve.depth` takes."""
        s = self.settings
        return dict(material=s.material, target=s.target.target, layer_height=s.layer_height, n_rays=s.rays,
                    seed=s.seed, corner_depths=self.corners)


def _optimized_depths(job: _DepthJob) -> tuple[DepthResult, tuple, dict]:
    """Per-module depths (:func:`carve.depth.optimize_depths`); under viewing conditions the
    worst lighting in the loop, then the predicted views decoded (:mod:`carve.room`)."""
    s = job.settings
    args = (job.mesh, job.surface, job.matrix, job.function_mask)
    loop = dict(min_depth=s.min_depth, max_iterations=s.max_iterations, progress=job.progress, floors=job.floors)
    if not s.target.conditioned:
        return optimize_depths(*args, **job.common(), **loop), (), {}
    panel = s.target.conditions
    t = time.perf_counter()
    illumination = conditions_illumination(job.placement, panel)
    offset = None if job.extra_margins is None else np.asarray(job.extra_margins, dtype=np.float64)
    first = optimize_depths(*args, **job.common(), **loop, illumination=illumination, goal_offset=offset,
                            initial=job.initial_depths, repair_share=REPAIR_SHARE)
    depths_s = time.perf_counter() - t
    if not job.predicted_views:
        return first, (), {"depths": depths_s}
    t = time.perf_counter()
    payload = job.payload if isinstance(job.payload, str) else job.payload.decode()
    refined = refine_for_conditions(
        *args, payload, panel, **job.common(), first=first, illumination=illumination, extra=offset,
        progress=None if job.progress is None else getattr(job.progress, "decode_round", None), floors=job.floors,
    )
    # the loop's own seconds under "depths", the decoding rounds beside
    return refined.depth, refined.reads, {"depths": depths_s, "decode_loop": time.perf_counter() - t}


def _shallowest_depths(job: _DepthJob) -> tuple[DepthResult, tuple, dict]:
    """The shallowest uniform depth that meets the target (:func:`carve.depth.shallowest_uniform_depths`)."""
    depth = shallowest_uniform_depths(job.mesh, job.surface, job.matrix, job.function_mask, **job.common(),
                                      progress=job.progress)
    return depth, (), {}


def _uniform_depths(job: _DepthJob) -> tuple[DepthResult, tuple, dict]:
    """Every black module at the settings' depth (:func:`carve.depth.uniform_depths`)."""
    depth = uniform_depths(job.mesh, job.surface, job.matrix, job.function_mask, job.settings.depth, **job.common(),
                           floors=job.floors)
    return depth, (), {}


#: The depth methods of :data:`carve.settings.DEPTH_METHODS`, by name: (depths, predicted
#: reads, extra timings) of a :class:`_DepthJob`.
DEPTH_METHODS: Mapping[str, Callable[[_DepthJob], tuple]] = {
    DEPTH_OPTIMIZED: _optimized_depths,
    DEPTH_SHALLOWEST: _shallowest_depths,
    DEPTH_UNIFORM: _uniform_depths,
}


def camera_along(
    result: CarveResult, *, px_per_module: int = RENDER_PX_PER_MODULE, tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
) -> tuple[Camera, tuple[float, float]]:
    """The orthographic camera that looks along ``d`` at the code, image up = placement up.

    Parameters
    ----------
    result : CarveResult
    px_per_module : int >= 1
    tilt_deg, azimuth_deg : float, degrees
        Tilt off ``d`` and its direction, as :meth:`sim.camera.Camera.view_along`
        (azimuth 0: the camera moves towards the image bottom).

    Returns
    -------
    camera : Camera
        Square image of the symbol, its quiet zone and :data:`CAMERA_MARGIN_MODULES` more on
        each side, ``px_per_module`` pixels a module.
    origin_px : (float, float)
        (x, y) pixel of the symbol's top-left corner (quiet zone excluded), for
        :func:`sim.measures.measure_image`.
    """
    return view_camera(result.placement, result.symbol.size, result.mesh, px_per_module=px_per_module,
                       tilt_deg=tilt_deg, azimuth_deg=azimuth_deg)


def view_camera(
    placement: Placement, modules: int, mesh: trimesh.Trimesh, *, px_per_module: int = RENDER_PX_PER_MODULE,
    tilt_deg: float = 0.0, azimuth_deg: float = 0.0,
) -> tuple[Camera, tuple[float, float]]:
    """:func:`camera_along` from its parts: the placement, the symbol's side in modules and
    the (carved) mesh the camera must stand clear of."""
    p = placement
    n, q = int(modules), p.quiet_zone
    px = int(px_per_module)
    margin_px = int(round(CAMERA_MARGIN_MODULES * px))
    side_px = (n + 2 * q) * px + 2 * margin_px
    lead = float(np.max((p.center - np.asarray(mesh.vertices)) @ p.d))
    camera = Camera.view_along(
        p.center, p.d, distance=max(lead, 0.0) + CAMERA_STANDOFF_MM, up=p.v, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg,
        resolution=(side_px, side_px), width_mm=side_px * p.module_size / px,
    )
    origin = float(q * px + margin_px)
    return camera, (origin, origin)


def predicted_image(result: CarveResult, *, px_per_sample: int = 2) -> np.ndarray:
    """The optimizer's predicted image: one block of pixels per sample, linear gray.

    The quiet zone is drawn at the material's gray of an open surface (E = 1).

    Parameters
    ----------
    result : CarveResult
    px_per_sample : int >= 1

    Returns
    -------
    (H, W) float, linear gray in [0, 1], row 0 at the top (as the camera along ``d`` sees it)
    """
    gray = np.asarray(result.predicted_gray)
    n, _, s, _ = gray.shape
    q = result.placement.quiet_zone
    img = gray.transpose(0, 2, 1, 3).reshape(n * s, n * s)
    white = float(np.clip(result.material.gray(1.0), 0.0, 1.0))
    full = np.full(((n + 2 * q) * s, (n + 2 * q) * s), white)
    full[q * s : (q + n) * s, q * s : (q + n) * s] = img
    k = int(px_per_sample)
    return np.kron(full, np.ones((k, k)))


def printed_image(mesh: trimesh.Trimesh, result: CarveResult, camera: Camera, *, supersample: int = 2) -> np.ndarray:
    """The same code printed in ink on the uncarved surface, as ``camera`` sees it.

    The control for a carve seen off ``d``: every camera ray meets the uncarved mesh and
    the module its hit projects to along ``d`` gives the gray (black: 0, white: the
    material's open-surface gray; the quiet zone and the rest of the mesh white, rays
    that miss the mesh 0, as the final render's background). What no decoder reads here
    fails on the geometry alone (the code's surface bends off its plane, seen tilted:
    :class:`carve.surface.PlaneDeviation`), whatever the pockets.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        The uncarved mesh the carve was made in.
    result : CarveResult
        Gives the placement, the modules carved (:attr:`CarveResult.matrix`) and
        the material.
    camera : Camera
        E.g. :func:`camera_along` with a tilt.
    supersample : int >= 1
        Rays a pixel side (box-averaged).

    Returns
    -------
    (H, W) float, linear gray in [0, 1], row 0 at the top
    """
    from skimage.transform import downscale_local_mean

    from sim.checks import check_positive_int

    k = check_positive_int(supersample, "supersample")
    n = result.symbol.size
    check_mesh(mesh)
    hit, rc = modules_seen(mesh, result.placement, camera, n, supersample=k)
    white = float(np.clip(result.material.gray(1.0), 0.0, 1.0))
    gray = np.where(hit, white, 0.0)
    inside = rc[:, 0] >= 0
    black = np.zeros(len(gray), dtype=bool)
    black[inside] = np.asarray(result.matrix, dtype=bool)[rc[inside, 0], rc[inside, 1]]
    gray[black] = 0.0
    return downscale_local_mean(gray.reshape(camera.height_px * k, camera.width_px * k), (k, k))


def modules_seen(mesh: trimesh.Trimesh, placement, camera: Camera, n: int, *, supersample: int = 1):
    """Which module of an ``n`` x ``n`` symbol each of ``camera``'s rays meets on ``mesh`` (the
    uncarved one: a pocket's opening, whatever floor or wall the carved mesh shows there).

    Returns
    -------
    hit : (r,) bool
        The ray meets the mesh (``camera.rays(supersample)`` order).
    rc : (r, 2) int
        (row, column) of the module there; -1 off the symbol or off the mesh.
    """
    from sim.rays import engine_for

    origins, directions = camera.rays(supersample)
    hits = engine_for(mesh).first_hit(origins, directions)
    grid = placement.to_grid(hits.points[hits.hit])
    m = placement.module_size
    rc = np.stack([np.floor(n / 2.0 - grid[:, 1] / m), np.floor(grid[:, 0] / m + n / 2.0)], axis=1).astype(np.int64)
    inside = np.all((rc >= 0) & (rc < n), axis=1)
    out = np.full((len(origins), 2), -1, dtype=np.int64)
    out[np.flatnonzero(hits.hit)[inside]] = rc[inside]
    return np.asarray(hits.hit, dtype=bool), out
