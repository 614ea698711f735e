"""The whole carve, in memory: payload + mesh + placement + material -> carved mesh and its numbers.

:func:`carve` runs the stages of DESIGN.md's flow and reads or writes no file:

1. ``qr``: :func:`carve.qr.encode` the payload (version, level, mask as asked);
2. ``surface``: :func:`carve.surface.project_grid` the module grid onto the mesh along ``d``
   (refuses a region off the mesh, hidden, too steep or too thin);
3. ``modules``: :func:`carve.modules.optimize` with the neighbourhood proxy of per-module
   darkness (mask, padding, then flips of black data/EC modules within the error budget);
4. ``depths``: :func:`carve.depth.optimize_depths` (or one uniform depth), the material's
   irradiance model in the loop, judged by the named target (:mod:`carve.targets`);
5. the carved mesh from :func:`carve.pockets.surface_pockets` (watertight, one body).

The result is a :class:`CarveResult`, met or not: a target that cannot be met is a result
with ``meets_target`` False, the failing modules and advice, not an exception. Exceptions
(:class:`sim.errors.ShadowQRError` subclasses) are for input that cannot be processed: an
open mesh, a region off the mesh, a payload too long, a shape too thin.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from carve.depth import (
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_SEED,
    MIN_DEPTH_MM,
    DepthIteration,
    DepthResult,
    default_rays,
    optimize_depths,
    shallowest_uniform_depths,
    uniform_depths,
)
from carve.mesh import check_closed
from carve.modules import DEFAULT_RESERVE, ModuleResult, NeighbourhoodModel, optimize
from carve.placement import Placement
from carve.pockets import floors_for, grid_corner_depths
from carve.qr import QRSymbol, encode
from carve.surface import (
    MIN_WALL_MM,
    PlaneDeviation,
    SurfaceSamples,
    plane_deviation,
    project_grid,
)
from carve.targets import CONDITIONED_TARGETS, DEFAULT_TARGET, Target, get_target
from sim.camera import Camera
from sim.errors import InputError
from sim.material import DEFAULT_MATERIAL, Material, get_material
from sim.checks import check_mesh

__all__ = [
    "DEFAULT_ECC",
    "MODULE_LAM",
    "UNIFORM_SHALLOWEST",
    "CARVE_STAGES",
    "RENDER_PX_PER_MODULE",
    "CAMERA_STANDOFF_MM",
    "CAMERA_MARGIN_MODULES",
    "CarveResult",
    "PlaneDeviation",
    "plane_deviation",
    "check_closed",
    "carve",
    "camera_along",
    "view_camera",
    "predicted_image",
    "printed_image",
]

DEFAULT_ECC = "M"
#: Weight of the error-budget term in module optimization (:func:`carve.modules.optimize`'s
#: ``lam``; the paper's 0.1). A carve pays for every black module in depth, so flips that save
#: depth are worth more budget than the paper spends; the ``reserve`` (1 correctable codeword
#: a block, :data:`carve.modules.DEFAULT_RESERVE`) stays the safety margin. Measured on the
#: bench's bunny (V4-M, pla-white-measured, paper target; 16 codewords of budget): lam 0.1
#: spends 6, code-area mean 1.89 mm; 0.05 spends 12, 1.77 mm, still 5 decoders on the path
#: render and 4 with sensor noise 0.01 on 7 of 8 seeds (3 on one; 0.1: 4 on all 8); 0.02 (and
#: 0.03) spends all 16, 1.73 mm, but 4 decoders clean and 2-4 with noise (zxing-cpp and zbar
#: drop out). With lambertian-0.87 0.05 saves 0.05 mm (black mean 1.87 -> 1.82 mm) at about
#: the same noisy decodes (8 seeds: mean 4.1 decoders, min 2; 0.1: mean 4.0, min 3).
MODULE_LAM = 0.05
#: ``carve(uniform=...)``: search the shallowest uniform depth that meets the target
#: (:func:`carve.depth.shallowest_uniform_depths`) instead of giving one.
UNIFORM_SHALLOWEST = "shallowest"
#: The stages :func:`carve` reports to its ``stage`` callback, in order (also its timings' keys).
CARVE_STAGES = ("qr", "surface", "modules", "depths")
#: Pixels a module in the final render (the issue asks at least 8).
RENDER_PX_PER_MODULE = 8
#: The orthographic camera stands this far (mm) in front of the nearest vertex along -d.
CAMERA_STANDOFF_MM = 10.0
#: Extra margin (modules) on each side of the quiet zone in the render: at 8 px a module the
#: module edges then fall mid-way between multiples of 8 px. A camera's pixels never line up
#: with the modules, and exactly aligned ones defeat zxing-cpp's 8 x 8 px block binarizer
#: (every block inside one module is uniform): it read none of the bunny's renders so.
CAMERA_MARGIN_MODULES = 0.5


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
        The uniform depth carved, if any (the one found for ``uniform='shallowest'``).
    timings_s : dict of str to float
        Seconds per stage ('qr', 'surface', 'modules', 'depths', 'total').
    conditions : carve.conditions.Conditions or None
        The viewing conditions the target was judged under (``room``), else None.
    predicted_reads : tuple of carve.room.CaseRead
        How each case of the conditions read on photographs of the prediction.
    floors : {'flat', 'sloped'}
        The pocket floors carved (:data:`carve.pockets.FLOOR_SHAPES`).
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
    *,
    material: Material | str = DEFAULT_MATERIAL,
    target: str | Target = DEFAULT_TARGET,
    version: int | None = None,
    ecc: str = DEFAULT_ECC,
    mask: int | None = None,
    layer_height: float | None = None,
    uniform: float | str | None = None,
    optimize_modules: bool = True,
    module_lam: float = MODULE_LAM,
    min_wall: float = MIN_WALL_MM,
    min_depth: float = MIN_DEPTH_MM,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    n_rays: int | None = None,
    seed: int = DEFAULT_SEED,
    progress: Callable[[DepthIteration], None] | None = None,
    stage: Callable[[str], None] | None = None,
    conditions=None,
    extra_margins: np.ndarray | None = None,
    initial_depths: np.ndarray | None = None,
    floors: str | None = None,
) -> CarveResult:
    """Carve a QR code of ``payload`` into ``mesh`` at ``placement``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed volume (watertight, consistently wound, outward normals). Not modified.
    payload : str or bytes
    placement : Placement
        Where the code goes and the view direction ``d`` (:func:`carve.placement.placement_for`).
    material : Material or str
        Its irradiance model and response curve predict the gray (default
        ``pla-white-measured``).
    target : str or Target
        ``'paper'`` (default) or ``'iso-c'``.
    version : int, optional
        QR version (smallest that fits if None).
    ecc : {'L', 'M', 'Q', 'H'}
    mask : int, optional
        Data mask (module optimization picks the best one unless it is off).
    layer_height : float, mm, optional
        Depths on whole layers.
    uniform : float (mm) or 'shallowest', optional
        Carve every black module at this depth instead of optimizing; ``'shallowest'``
        (:data:`UNIFORM_SHALLOWEST`) searches the shallowest one that meets the target.
    optimize_modules : bool
        Run module optimization (mask, padding, flips) first.
    module_lam : float in [0, 1]
        Its weight of the error budget (:data:`MODULE_LAM`; lower spends more on flips).
    min_wall : float, mm
        Material kept behind every pocket floor along ``d``.
    min_depth : float, mm
        Shallowest pocket.
    max_iterations, n_rays, seed
        Of the depth loop (:func:`carve.depth.optimize_depths`); ``n_rays`` None:
        :func:`carve.depth.default_rays` of the material.
    progress : callable, optional
        Called with each iteration of the depth loop.
    stage : callable, optional
        Called with the name of each stage as it starts, one of :data:`CARVE_STAGES`
        ('modules' only when ``optimize_modules``); a caller draws progress with it.
    conditions : carve.conditions.Conditions or str, optional
        Viewing conditions of a conditioned target (``room``; default the built-in
        ``room`` panel): the depths meet the target under the worst lighting and camera,
        and the predicted views are decoded in the loop (:mod:`carve.room`).
    extra_margins : (n, n) float, optional
        Margins below the goal (target units) asked for modules that path renders
        misread (:func:`protocols.report.conditions_check`); conditioned targets only.
    initial_depths : (n, n) float, mm, optional
        Where the depth loop starts (e.g. the depths of an earlier carve of the same code).
    floors : {'flat', 'sloped'}, optional
        Pocket floors (:data:`carve.pockets.FLOOR_SHAPES`; default the target's: ``sloped``
        for ``room``, ``flat`` for ``paper`` and ``iso-c``). Sloped floors
        (:class:`carve.pockets.SlopedFloors`) sink steeply below each module's depth.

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
    check_closed(mesh)
    if not isinstance(placement, Placement):
        raise InputError(f"placement must be a carve.placement.Placement, got {type(placement).__name__}")
    mat = get_material(material) if isinstance(material, str) else material
    if not isinstance(mat, Material):
        raise InputError(f"material must be a Material or a built-in name, got {type(material).__name__}")
    tgt = get_target(target)
    n_rays = default_rays(mat) if n_rays is None else n_rays

    def starts(name: str) -> float:
        if stage is not None:
            stage(name)
        return time.perf_counter()

    t = starts("qr")
    symbol = encode(payload, version=version, ecc=ecc, mask=mask)
    timings["qr"] = time.perf_counter() - t

    t = starts("surface")
    surface = project_grid(mesh, placement, symbol.size, min_wall=min_wall)
    corners = grid_corner_depths(mesh, placement, symbol.size)
    timings["surface"] = time.perf_counter() - t

    t = time.perf_counter()
    modules = None
    matrix = np.asarray(symbol.matrix, dtype=bool)
    if optimize_modules:
        t = starts("modules")
        modules = optimize(symbol, NeighbourhoodModel(), lam=module_lam, reserve=DEFAULT_RESERVE, seed=seed)
        symbol = modules.symbol
        matrix = np.asarray(modules.matrix, dtype=bool)
    timings["modules"] = time.perf_counter() - t

    t = starts("depths")
    floor_shape = tgt.floors if floors is None else floors
    sloped = floors_for(floor_shape, symbol.function_mask)
    if sloped is not None and isinstance(uniform, str):
        raise InputError("sloped floors go with optimized or uniform depths, not the shallowest-uniform search; "
                         "use --floors flat")
    panel = None
    reads: tuple = ()
    if tgt.name in CONDITIONED_TARGETS:
        from carve.conditions import DEFAULT_CONDITIONS, get_conditions

        panel = get_conditions(DEFAULT_CONDITIONS if conditions is None else conditions)
        if uniform is not None:
            raise InputError(f"the {tgt.name} target optimizes depths under its conditions; leave out uniform "
                             "(or use the paper or iso-c target with a uniform depth)")
    elif conditions is not None or extra_margins is not None:
        raise InputError(f"viewing conditions go with the {', '.join(CONDITIONED_TARGETS)} target, not {tgt.name}")
    if panel is not None:
        from carve.room import conditions_illumination, refine_for_conditions

        illumination = conditions_illumination(placement, panel)
        offset = None if extra_margins is None else np.asarray(extra_margins, dtype=np.float64)
        depth = optimize_depths(
            mesh, surface, matrix, symbol.function_mask, material=mat, target=tgt,
            layer_height=layer_height, min_depth=min_depth, max_iterations=max_iterations,
            n_rays=n_rays, seed=seed, corner_depths=corners, progress=progress, illumination=illumination,
            goal_offset=offset, initial=initial_depths, floors=sloped,
        )
        timings["depths"] = time.perf_counter() - t
        t = time.perf_counter()
        refined = refine_for_conditions(
            mesh, surface, matrix, symbol.function_mask, payload if isinstance(payload, str) else payload.decode(),
            panel, material=mat, target=tgt, first=depth, illumination=illumination, layer_height=layer_height,
            n_rays=n_rays, seed=seed, corner_depths=corners, extra=offset,
            progress=None if progress is None else getattr(progress, "decode_round", None), floors=sloped,
        )
        depth, reads = refined.depth, refined.reads
        timings["decode_loop"] = time.perf_counter() - t
    elif isinstance(uniform, str):
        if uniform != UNIFORM_SHALLOWEST:
            raise InputError(f"uniform must be a depth in mm or {UNIFORM_SHALLOWEST!r}, got {uniform!r}")
        depth = shallowest_uniform_depths(
            mesh, surface, matrix, symbol.function_mask, material=mat, target=tgt,
            layer_height=layer_height, n_rays=n_rays, seed=seed, corner_depths=corners, progress=progress,
        )
    elif uniform is not None:
        depth = uniform_depths(
            mesh, surface, matrix, symbol.function_mask, uniform, material=mat, target=tgt,
            layer_height=layer_height, n_rays=n_rays, seed=seed, corner_depths=corners, floors=sloped,
        )
    else:
        depth = optimize_depths(
            mesh, surface, matrix, symbol.function_mask, material=mat, target=tgt,
            layer_height=layer_height, min_depth=min_depth, max_iterations=max_iterations,
            n_rays=n_rays, seed=seed, corner_depths=corners, progress=progress, floors=sloped,
        )
    timings.setdefault("depths", time.perf_counter() - t)
    carved = depth.mesh
    removed = float(mesh.volume - carved.volume)
    timings["total"] = time.perf_counter() - t0
    return CarveResult(
        symbol=symbol,
        modules=modules,
        matrix=matrix,
        placement=placement,
        surface=surface,
        material=mat,
        target=tgt,
        depth=depth,
        mesh=carved,
        removed_volume_mm3=removed,
        layer_height=None if layer_height is None else float(layer_height),
        uniform=None if uniform is None else float(depth.depths[matrix].max()) if isinstance(uniform, str) else float(uniform),
        timings_s=timings,
        conditions=panel,
        predicted_reads=reads,
        floors=floor_shape,
    )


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

    from sim.rays import engine_for
    from sim.checks import check_positive_int

    k = check_positive_int(supersample, "supersample")
    p = result.placement
    n = result.symbol.size
    check_mesh(mesh)
    uncarved = mesh
    origins, directions = camera.rays(k)
    hits = engine_for(uncarved).first_hit(origins, directions)
    white = float(np.clip(result.material.gray(1.0), 0.0, 1.0))
    gray = np.where(hits.hit, white, 0.0)
    grid = p.to_grid(hits.points[hits.hit])
    col = np.floor(grid[:, 0] / p.module_size + n / 2.0).astype(np.int64)
    row = np.floor(n / 2.0 - grid[:, 1] / p.module_size).astype(np.int64)
    inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
    black = np.zeros(len(col), dtype=bool)
    black[inside] = np.asarray(result.matrix, dtype=bool)[row[inside], col[inside]]
    values = gray[hits.hit]
    values[black] = 0.0
    gray[hits.hit] = values
    return downscale_local_mean(gray.reshape(camera.height_px * k, camera.width_px * k), (k, k))
