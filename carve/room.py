"""Carving for viewing conditions: the worst lighting in the depth loop, decoders in the outer loop.

The ``room`` target (:data:`carve.targets.TARGETS`) is judged under a panel of viewing
conditions (:class:`carve.conditions.Conditions`):

1. :func:`carve.depth.optimize_depths` with the panel's lightings
   (:func:`conditions_illumination`): per-module gray under the sky and under every lamp
   (direct light with shadow rays, and its bounced light,
   :func:`sim.irradiance.lamp_irradiance`), the camera exposed for each lighting, the
   target's rules under the worst of them and the strongest camera blur.
2. Every case of the panel (lighting x camera x view) is photographed from the
   prediction (:func:`predicted_photo`: camera rays onto the carved mesh, the predicted
   gray of the samples there under the case's lighting, then the camera model:
   resampling, blur, noise, sRGB, JPEG) and decoded by the real decoders
   (:func:`read_case`). With :data:`DECODE_ROUNDS` (none by default: the prediction reads
   fewer views than path renders do), modules a failing case reads on the wrong side of its
   threshold, or near it (:func:`misread_modules`), deepen and the carve is simulated again
   (:func:`refine_for_conditions`).
3. The caller confirms on ``path`` renders of every case (:func:`protocols.report.conditions_check`),
   and may carve again with the modules those renders misread given more margin (``extra``;
   :data:`protocols.report.PATH_ROUNDS`, none by default).

A case that cannot be read is a result, not an exception.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from carve.conditions import Conditions, ViewCase
from carve.depth import CAMERA_BLUR_MODULES, DepthResult, Illumination, illumination_for
from sim.conditions import photograph
from sim.errors import InputError

__all__ = [
    "DECODE_ROUNDS",
    "EARLY_STOP_ORDER",
    "REPAIR_SHARE",
    "DECODE_STEP",
    "MISREAD_MARGIN",
    "DEEPEN",
    "CaseRead",
    "RoomRefinement",
    "MAX_BEND_MODULES",
    "ROOM_PREFERRED_DEPTH_MM",
    "max_peak_for",
    "conditions_illumination",
    "case_index",
    "ViewFields",
    "view_fields",
    "predicted_photo",
    "module_values",
    "misread_modules",
    "read_case",
    "module_centres",
    "render_px",
    "read_cases",
    "refine_for_conditions",
]

#: The depth loop under a panel's lightings (each iteration traces them all) deepens only
#: its failing modules once no more than this share of the black ones fails
#: (:func:`carve.depth.optimize_depths` ``repair_share``): the bunny's room carve took 16
#: iterations, the last 10 for the last 5% of its modules.
REPAIR_SHARE = 0.1
#: Rounds of decoding the predicted views and deepening what they misread, at most. None by
#: default: the prediction reads fewer views than the path renders do (the bunny's room
#: carve: 10 of 24 where path renders read 20; it misses none they read), so its rounds
#: deepened modules for views that read already (three rounds and a re-carve: 3.40 mm for 19
#: of 24 views, against 2.23 mm for 20 without). The views are still read once, and
#: reported as predicted.
DECODE_ROUNDS = 0
#: Margin (target units) below the goal asked for a module that a path render misread.
DECODE_STEP = 0.04
#: Factor by which a module the predicted views misread deepens each round.
DEEPEN = 1.2
#: A black module reads "near the threshold" within this share of the view's contrast.
MISREAD_MARGIN = 0.2
#: Paths a point for the irradiance of pocket walls seen in tilted predicted views.
WALL_RAYS = 8
#: Pixels (camera) a side of the window a module's value is read over.
READ_WINDOW_PX = 3
#: The order in which :func:`read_case` tries the decoders a panel does not require when it
#: may stop early: the likeliest to read for the least time first (ms a photograph of the
#: bench's bunny, room carve, 377 px, and views of 24 read: zbar 3.4 and 24, wechat 6.2 and 24,
#: opencv-aruco 4-6 and 13, opencv 9 and 21). The check's farther frames cost 10 ms each, not 13.
EARLY_STOP_ORDER = ("zbar", "wechat", "opencv-aruco", "opencv", "zxing-cpp")


@dataclass(frozen=True)
class CaseRead:
    """How one case of a panel read.

    Attributes
    ----------
    case : ViewCase
    decoded_by : dict of str to bool
        Decoder -> read the payload (decoders not tried, once the case was settled, absent).
    met : bool
        The panel's decoder requirement holds.
    misread : (n, n) bool
        Black modules read on the wrong side of the view's threshold or near it.
    """

    case: ViewCase
    decoded_by: dict
    met: bool
    misread: np.ndarray


@dataclass(frozen=True, eq=False)
class RoomRefinement:
    """What the decode loop did: the depths chosen and the reads of their predicted views."""

    depth: DepthResult
    reads: tuple[CaseRead, ...]
    goal_offset: np.ndarray
    rounds: int
    seconds: float

    @property
    def met(self) -> bool:
        return all(r.met for r in self.reads)


def conditions_illumination(placement, conditions: Conditions) -> Illumination:
    """The depth loop's :class:`carve.depth.Illumination` of a panel: its lightings, and SC
    judged under the strongest blur of its cameras (in modules, at least the final render's)."""
    blur = max([CAMERA_BLUR_MODULES] + [c.blur_sigma_px / c.px_per_module for c in conditions.cameras])
    return illumination_for(placement, conditions.lightings, blur_modules=blur)


#: Most bend (modules, peak to peak) of a code seen off axis that decoders still read: the
#: ink control of README "Where to put the code" reads a 0.7-module bow by 2-3 of 5 decoders.
MAX_BEND_MODULES = 0.5
#: Pocket depth (mm) a region should allow for a room carve (region choice).
ROOM_PREFERRED_DEPTH_MM = 4.0


def max_peak_for(conditions: Conditions, module_size: float) -> float | None:
    """Relief off the best plane (mm) that the conditions' most tilted view reads:
    :data:`MAX_BEND_MODULES` modules of bend, ``peak sin(tilt) / module``. None without tilt."""
    tilt = conditions.max_tilt_deg
    if tilt <= 0:
        return None
    return MAX_BEND_MODULES * float(module_size) / float(np.sin(np.radians(tilt)))


def case_index(conditions: Conditions, case: ViewCase) -> int:
    """Index of the case's lighting in ``conditions.lightings`` (and so in ``lit_gray``)."""
    return conditions.lightings.index(case.lighting)


def render_px(px: float) -> int:
    """Whole pixels a module at which a camera of ``px`` pixels a module is rendered: at least
    its own, so that the camera resamples the render down, never up."""
    return max(1, int(np.ceil(float(px) - 1e-9)))


def _camera(placement, modules: int, mesh, px: float, view):
    from carve.carving import view_camera

    return view_camera(placement, modules, mesh, px_per_module=render_px(px), tilt_deg=view.tilt_deg,
                       azimuth_deg=view.azimuth_deg)


#: A hit whose face normal is this close (|cos|) to perpendicular to ``d`` is on a pocket
#: wall, whose irradiance is traced. Anything less steep (a flat or sloped floor, the
#: surface) is a height field over the grid: its gray is read from the samples there.
WALL_COS = 0.05
#: Supersampling (rays a pixel side) of predicted photos.
PHOTO_SUPERSAMPLE = 1


@dataclass(frozen=True, eq=False)
class ViewFields:
    """What a camera sees of a carve, independent of the lighting.

    Attributes
    ----------
    camera : sim.camera.Camera
    hit : (N,) bool
        Which of the camera's ``supersample``-ed rays meet the mesh.
    row, col : (k,) float
        Sample-image coordinates of the hits (``k`` hits; outside ``[0, n s)`` off the symbol).
    wall : (k,) bool
        Hits on pocket walls (seen when the view is tilted): their irradiance is traced.
    wall_sky : (w,) float
    wall_lamps : (m, w) float
        Irradiance at the wall hits under the sky and each lamp of the illumination.
    supersample : int
    """

    camera: object
    hit: np.ndarray
    row: np.ndarray
    col: np.ndarray
    wall: np.ndarray
    wall_sky: np.ndarray
    wall_lamps: np.ndarray
    supersample: int


def view_fields(mesh, placement, modules: int, samples: int, px: float, view, material, directions, *,
                n_rays: int, seed: int, supersample: int = PHOTO_SUPERSAMPLE) -> ViewFields:
    """Trace a camera of ``px`` pixels a module and ``view`` onto the carved ``mesh``: where its
    rays land on the sample grid, and the irradiance on the pocket walls it sees."""
    from sim.irradiance import lamp_irradiance
    from sim.rays import engine_for

    n, s = int(modules), int(samples)
    camera, _origin = _camera(placement, n, mesh, px, view)
    k = int(supersample)
    origins, directions_px = camera.rays(k)
    hits = engine_for(mesh).first_hit(origins, directions_px)
    pts, nrm = hits.points[hits.hit], hits.normals[hits.hit]
    grid = placement.to_grid(pts)
    m = placement.module_size
    col = (grid[:, 0] / m + n / 2.0) * s - 0.5
    row = (n / 2.0 - grid[:, 1] / m) * s - 0.5
    d = placement.d
    wall = np.abs(nrm @ d) < WALL_COS
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    wall_sky, wall_lamps = np.zeros(0), np.zeros((len(dirs), 0))
    if wall.any():
        facing = np.where((nrm[wall] @ camera.forward)[:, None] > 0, -nrm[wall], nrm[wall])
        if len(dirs):
            wall_sky, wall_lamps = lamp_irradiance(mesh, pts[wall], facing, dirs, albedo=material.albedo,
                                                   bounces=material.bounces, n_rays=n_rays, seed=seed)
        else:
            from sim.irradiance import irradiance

            wall_sky = irradiance(mesh, pts[wall], facing, albedo=material.albedo, bounces=material.bounces,
                                  n_rays=n_rays, seed=seed)
    return ViewFields(camera=camera, hit=hits.hit, row=row, col=col, wall=wall, wall_sky=wall_sky,
                      wall_lamps=wall_lamps, supersample=k)


def predicted_photo(fields: ViewFields, gray, white: float, case: ViewCase, material, lamp_rows=(), *,
                    seed: int = 0) -> np.ndarray:
    """The photograph the case's camera would take of the predicted carve: (H, W) uint8, sRGB.

    Each camera ray that meets the carved mesh takes the predicted gray of the samples at
    its grid position (bilinear; ``white`` off the symbol), a pocket wall its own traced
    irradiance under the case's lighting (``lamp_rows``: its lamps' rows of the fields),
    misses are black; then :func:`sim.conditions.photograph` applies the camera model.

    Parameters
    ----------
    fields : ViewFields
        Of the case's camera and view on the carved mesh.
    gray : (n, n, s, s) float, linear gray under the case's lighting
    white : float, linear gray of the open surface (the camera is exposed for it)
    case : ViewCase
    material : Material
    lamp_rows : sequence of int
    seed : int
    """
    from scipy.ndimage import map_coordinates

    from sim.conditions import exposed_irradiance

    g = np.asarray(gray, dtype=np.float64)
    n, _, s, _ = g.shape
    cam, k = fields.camera, fields.supersample
    img = g.transpose(0, 2, 1, 3).reshape(n * s, n * s)
    vals = map_coordinates(img, [fields.row, fields.col], order=1, mode="nearest")
    off = (fields.row < -0.5) | (fields.row > n * s - 0.5) | (fields.col < -0.5) | (fields.col > n * s - 0.5)
    vals[off] = white
    if fields.wall.any():
        E = exposed_irradiance(fields.wall_sky, fields.wall_lamps[list(lamp_rows)], case.lighting)
        vals[fields.wall] = np.clip(material.gray(E), 0.0, 1.0)
    out = np.zeros(len(fields.hit))
    out[fields.hit] = vals
    linear = out.reshape(cam.height_px, k, cam.width_px, k).mean(axis=(1, 3))
    scale = case.camera.px_per_module / render_px(case.camera.px_per_module)
    return photograph(linear, case.camera, scale=scale, seed=seed)


def module_values(photo, camera, module_points, scale: float = 1.0) -> np.ndarray:
    """(n, n) float in [0, 1]: the photo's sRGB-encoded value around each module's centre.

    Parameters
    ----------
    photo : (H, W) uint8
    camera : sim.camera.Camera
        The camera the photo was rendered with (at ``photo``'s size divided by ``scale``).
    module_points : (n, n, 3) float, mm
        A point of each module on the surface (its centre sample).
    scale : float
        Photo pixels per camera pixel.
    """
    from scipy.ndimage import map_coordinates, uniform_filter

    pts = np.asarray(module_points, dtype=np.float64)
    n = pts.shape[0]
    xy = camera.project(pts.reshape(-1, 3)) * scale + 0.5 * (scale - 1.0)
    img = uniform_filter(np.asarray(photo, dtype=np.float64) / 255.0, READ_WINDOW_PX, mode="nearest")
    vals = map_coordinates(img, [np.nan_to_num(xy[:, 1]), np.nan_to_num(xy[:, 0])], order=1, mode="nearest")
    return vals.reshape(n, n)


def misread_modules(values, matrix, margin: float = MISREAD_MARGIN) -> np.ndarray:
    """(n, n) bool: black modules whose value is above ``threshold - margin * contrast``.

    The threshold is the midpoint of the mean of the lightest and of the darkest tenth of
    the module values (SC's tails), the contrast their difference.
    """
    v = np.asarray(values, dtype=np.float64)
    black = np.asarray(matrix, dtype=bool)
    flat = np.sort(v.ravel())
    k = max(1, int(round(0.1 * flat.size)))
    dark, light = flat[:k].mean(), flat[-k:].mean()
    gt, sc = 0.5 * (dark + light), light - dark
    return black & (v > gt - margin * sc)


def read_case(photo, payload: str, conditions: Conditions, *, all_decoders: bool = False) -> dict:
    """Decoder -> read ``payload``, for the panel's decoders on one photo.

    Unless ``all_decoders``, stops once the requirement is settled (a required decoder
    failed, or enough have read), trying the others in :data:`EARLY_STOP_ORDER`, so predicted
    views and the check's farther frames cost few decoder calls.
    """
    from carve.decoders import available_decoders, decode

    req = conditions.decoders
    here = set(available_decoders())
    optional = [x for x in req.decoders if x not in req.required and x in here]
    if not all_decoders:
        optional.sort(key=lambda x: EARLY_STOP_ORDER.index(x) if x in EARLY_STOP_ORDER else len(EARLY_STOP_ORDER))
    names = [x for x in req.required if x in here] + optional
    out: dict[str, bool] = {}
    for name in names:
        out[name] = decode(photo, name).text == payload
        if all_decoders:
            continue
        if name in req.required and not out[name]:
            break
        if req.met_by(x for x, ok in out.items() if ok):
            break
        left = len(names) - len(out)
        if sum(out.values()) + left < req.min_count:
            break
    return out


def module_centres(surface, depths) -> np.ndarray:
    """(n, n, 3) float, mm: the centre of each module as a camera sees it, on its pocket's floor
    (the surface's centre sample moved ``depth`` along ``d``), for :func:`module_values`."""
    s = surface.samples
    centre = np.asarray(surface.points)[:, :, s // 2, s // 2, :]
    return centre + np.asarray(depths, dtype=np.float64)[:, :, None] * surface.placement.d


def read_cases(
    mesh, surface, matrix, lit_gray, material, conditions: Conditions, illumination: Illumination, payload: str, *,
    n_rays: int, seed: int = 0, depths=None,
) -> tuple[CaseRead, ...]:
    """Photograph the prediction in every case of the panel (:func:`predicted_photo`) and decode it.

    The camera rays and the walls' irradiance are traced once a (pixels a module, view);
    lightings and cameras of the same geometry reuse them. ``depths`` (n, n) mm place each
    module's centre on its floor for reading misread modules (None: on the surface).
    """
    if depths is None:
        depths = np.zeros(np.asarray(matrix).shape)
    s = surface.samples
    placement = surface.placement
    centre = module_centres(surface, depths)
    white = float(np.clip(material.gray(1.0), 0.0, 1.0))
    cache: dict = {}
    reads = []
    for i, case in enumerate(conditions.cases()):
        key = (render_px(case.camera.px_per_module), case.view)
        if key not in cache:
            cache[key] = view_fields(mesh, placement, surface.modules, s, key[0], case.view, material,
                                     illumination.directions, n_rays=n_rays, seed=seed)
        fields = cache[key]
        j = case_index(conditions, case)
        photo = predicted_photo(fields, lit_gray[j], white, case, material, illumination.lamp_index[j], seed=seed + i)
        scale = photo.shape[1] / fields.camera.width_px
        decoded = read_case(photo, payload, conditions)
        met = conditions.decoders.met_by(x for x, ok in decoded.items() if ok)
        bad = misread_modules(module_values(photo, fields.camera, centre, scale), matrix)
        reads.append(CaseRead(case=case, decoded_by=decoded, met=met, misread=bad))
    return tuple(reads)


def refine_for_conditions(
    mesh,
    surface,
    matrix,
    function_mask,
    payload: str,
    conditions: Conditions,
    *,
    material,
    target,
    first: DepthResult,
    illumination: Illumination,
    layer_height=None,
    n_rays: int,
    seed: int,
    corner_depths=None,
    rounds: int = DECODE_ROUNDS,
    extra=None,
    progress: Callable | None = None,
    floors=None,
) -> RoomRefinement:
    """Decode the predicted views of ``first`` and deepen what they misread, until every case reads.

    Each round photographs every case from the prediction and decodes it
    (:func:`read_cases`); the black modules that failing cases misread
    (:func:`misread_modules`) deepen by :data:`DEEPEN` (never past their maximal depth),
    and the carve is simulated again under every lighting (one depth-loop evaluation).

    Parameters
    ----------
    first : DepthResult
        The depth loop's result under the panel's lightings.
    extra : (n, n) float, optional
        Margins (target units) the depths were asked for (reported back in ``goal_offset``).
    floors : carve.pockets.SlopedFloors, optional
        The floors ``first`` was carved with (None: flat).
    rounds : int >= 0
        Deepenings at most; 0 only reads the views of ``first``.

    Returns
    -------
    RoomRefinement
        The first depths whose views all read, else those with the most cases read.
    """
    from dataclasses import replace

    from carve.depth import evaluate_depths, snap_to_layers

    t0 = time.perf_counter()
    black = np.asarray(matrix, dtype=bool)
    offset = np.zeros(black.shape) if extra is None else np.asarray(extra, dtype=np.float64).copy()
    if offset.shape != black.shape:
        raise InputError(f"extra margins must be {black.shape}, got {offset.shape}")
    max_d = np.asarray(first.max_depths)
    state = first.state
    best: tuple[int, object, tuple] | None = None
    done = 0
    for round_ in range(rounds + 1):
        reads = read_cases(state.mesh, surface, black, state.lit_gray, material, conditions, illumination, payload,
                           n_rays=WALL_RAYS, seed=seed, depths=state.pocket_depths)
        n_met = sum(r.met for r in reads)
        if best is None or n_met > best[0]:
            best = (n_met, state, reads)
        if progress is not None:
            progress(round_, n_met, len(reads), time.perf_counter() - t0)
        if n_met == len(reads) or round_ == rounds:
            break
        bad = np.zeros(black.shape, dtype=bool)
        for r in reads:
            if not r.met:
                bad |= r.misread
        if floors is not None:  # a wide blob deepens whole, or its floor would step in terraces
            blobs = floors.blobs(black)
            bad |= np.isin(blobs, blobs[bad & (blobs > 0)])
        bad &= state.depths < max_d - 1e-9
        if not bad.any():
            break  # what the views misread is already as deep as it may go
        depths = np.where(bad, np.minimum(snap_to_layers(state.depths * DEEPEN, layer_height), max_d), state.depths)
        state = evaluate_depths(mesh, surface, depths, black, function_mask, material, target,
                                corner_depths=corner_depths, n_rays=n_rays, seed=seed, illumination=illumination,
                                goal_offset=offset, floors=floors)
        done += 1
    n_met, state, reads = best
    depth = replace(first, state=state, iterations=first.iterations, method=first.method)
    return RoomRefinement(depth=depth, reads=reads, goal_offset=offset, rounds=done,
                          seconds=time.perf_counter() - t0)
