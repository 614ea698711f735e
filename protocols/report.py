"""The final check of a carve: the path render along ``d``, its measures, off-axis views, report.json.

What ``shadowqr carve`` adds to :func:`carve.carving.carve` (which reads and writes
nothing): :func:`final_render` renders the carved mesh as a photograph stands in for it
(the ``path`` engine by default, the camera of :func:`carve.carving.camera_along`, the
camera blur the optimizer predicted SC under, optional tilt and sensor noise) and measures
its SC and its per-module RMS against the prediction; :func:`tilt_check` decodes views from
off the axis beside an ink control (the same modules printed on the uncarved surface,
:func:`carve.carving.printed_image`), which tells a carve too shallow from a region too
curved to read tilted; :func:`build_report` gathers the
numbers of ``report.json``. Shared by ``shadowqr carve``, ``shadowqr batch`` and ``bench/``.
"""

from __future__ import annotations

import numpy as np

from carve.settings import RENDER_SPP  # defined with every carve setting
from sim.versions import SCHEMA_VERSION, stamp

__all__ = [
    "SCHEMA_VERSION", "RENDER_SPP", "RENDER_BLUR_PX", "TILT_AZIMUTHS_DEG", "final_render", "tilt_check", "build_report",
    "CONDITIONS_SKY_SPP", "CONDITIONS_LAMP_SPP", "PATH_ROUNDS", "FRAME_SCALES", "carved_margin", "path_view_fields",
    "conditions_check", "confirm_on_path", "straight_sky", "contact_sheet",
]

#: Gaussian blur (px, at 8 px a module) of the final render before decoding and measuring: a
#: camera's optics, and it evens out the Monte Carlo noise of a path render at a few dozen
#: samples a pixel. Other resolutions keep the blur on the object: carve.depth's
#: CAMERA_BLUR_MODULES (the blur the optimizer predicts SC under) times the pixels a module.
RENDER_BLUR_PX = 1.0
#: Directions of the camera's tilt in :func:`tilt_check` (degrees; 0: towards the image bottom).
TILT_AZIMUTHS_DEG = (0.0, 90.0, 180.0, 270.0)


def build_report(result, *, payload, profile, render, decoded, sc_path, rms_path, timings) -> dict:
    """The content of report.json.

    Parameters
    ----------
    result : carve.carving.CarveResult
    payload : str
    profile : str
        The profile as the user named it (built-in name or file).
    render : sim.render.Render
        The final render (:func:`final_render`).
    decoded : dict of str to carve.decoders.DecodeResult
        Every decoder's result on the render.
    sc_path, rms_path : float
        The render's SC (target units) and RMS against the prediction (:func:`final_render`).
    timings : dict of str to float
        Seconds per stage.

    Returns
    -------
    dict
        JSON-ready: ``schema_version`` (:data:`sim.versions.SCHEMA_VERSION`) and
        ``shadowqr_version`` (:func:`sim.versions.stamp`), the symbol (payload,
        version, ecc, mask, modules, module size), profile, material, target, method,
        ``flipped_modules``, ``plane_deviation_mm``, ``floors`` (flat or sloped),
        ``blob_inset_modules`` (how far inside its outline each finder centre opens, modules:
        :meth:`carve.pockets.SlopedFloors.insets`; empty with flat floors), ``mean_depth_mm``
        (mean pocket depth over the black modules' area),
        ``mean_rim_depth_mm`` (where the walls end: the floors' top, less than the mean with
        sloped floors), ``mean_depth_code_mm`` (whole code, white 0), ``max_depth_mm``,
        ``removed_volume_mm3``, ``sc_simulated``, ``sc_path``, ``rms_path``,
        ``grade_simulated``, ``meets_target``, failing modules and advice,
        ``decoded_by`` (decoder name -> bool), the render's settings, the mesh's
        watertightness, bodies and volume, ``timings_s``.
    """
    from protocols.validate import grade_module_samples

    floors = result.pocket_floors
    # the validator's own grading (local threshold, per codeword, the flips counted as errors)
    grades = grade_module_samples(np.asarray(result.predicted_gray), result.symbol, payload)
    dev = result.plane_deviation
    check = result.depth.check
    return stamp({
        "payload": payload,
        "version": result.symbol.version,
        "ecc": result.symbol.ecc,
        "mask": result.symbol.mask,
        "modules": result.symbol.size,
        "module_size_mm": result.placement.module_size,
        "profile": profile,
        "material": result.material.name,
        "target": result.target.name,
        "method": result.depth.method,
        "layer_height_mm": result.layer_height,
        "uniform_mm": result.uniform,
        "flipped_modules": result.flipped_modules,
        "carved_modules": int(result.carved.sum()),
        "plane_deviation_mm": {"rms": dev.rms_mm, "peak": dev.peak_mm,
                               "bend_modules_at_20_deg": dev.bend_modules(20.0)},
        "floors": result.floors,
        "blob_inset_modules": [] if floors is None else [
            round(min(ex, ey), 6) for _box, ex, ey in floors.insets(result.depths, result.placement.module_size)],
        "mean_depth_mm": result.mean_depth_mm,
        "mean_rim_depth_mm": float(result.depths[result.carved].mean()) if result.carved.any() else 0.0,
        "mean_depth_code_mm": result.mean_depth_code_mm,
        "max_depth_mm": result.max_depth_mm,
        "removed_volume_mm3": result.removed_volume_mm3,
        "sc_simulated": check.sc,
        "sc_simulated_linear": grades.sc,
        "sc_path": sc_path,
        "rms_path": rms_path,
        "grade_simulated": {
            "sc": grades.parameters["symbol_contrast"],
            "modulation": grades.parameters["modulation"],
            "min_modulation": grades.min_modulation,
            "grade": grades.grade,
            **grades.to_dict(),
        },
        "meets_target": bool(result.meets_target),
        "failing_modules": [[int(r), int(c)] for r, c in result.failing_modules],
        "advice": list(result.advice()),
        "iterations": len(result.depth.iterations),
        "converged": bool(result.depth.converged),
        "decoded_by": {name: bool(r.text == payload) for name, r in decoded.items()},
        "render": {"engine": render.engine, "spp": render.samples, "bounces": render.bounces,
                   "pixels": list(render.gray.shape), "blur_sigma_px": render.settings.get("blur_sigma_px"),
                   "denoise_px": render.settings.get("denoise_px"),
                   "mitsuba_variant": render.settings.get("mitsuba_variant")},
        "mesh": {"watertight": bool(result.mesh.is_watertight), "bodies": int(result.mesh.body_count),
                 "volume_mm3": float(result.mesh.volume)},
        "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
    })


def final_render(
    result,
    *,
    px_per_module: int,
    spp: int,
    seed: int,
    blur_sigma_px: float | None = None,
    engine: str = "path",
    tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    noise_sigma: float = 0.0,
    traced: tuple | None = None,
):
    """The render along ``d`` (optionally tilted towards ``azimuth_deg``, with sensor noise), its SC and RMS.

    ``engine`` 'path' (default: the material's physics on Mitsuba's ray tracer, traced as the
    conditions check traces its views, :func:`sim.path.path_light_fields`, and denoised) or
    'ao' (sim.render's own, faster); ``spp`` is its samples a pixel (rays a point for 'ao').

    ``traced``: (camera, (alpha, E)), this very path render's trace made already, denoised as
    here (:func:`straight_sky` of a conditions check); it is finished as
    :func:`sim.render.render` would finish it (gray, blur, noise), not traced again. Its camera
    must be the one this render has.

    ``blur_sigma_px`` None: the camera blur the optimizer predicted SC under,
    ``carve.depth.CAMERA_BLUR_MODULES * px_per_module`` (:data:`RENDER_BLUR_PX` at 8 px a module).

    Returns
    -------
    image : sim.render.Render
    sc_path : float
        Symbol contrast of the render's symbol pixels, in the target's units.
    rms_path : float
        RMS of the render's module means against the predicted ones (linear gray); only
        meaningful untilted.
    """
    from carve.carving import camera_along
    from carve.depth import CAMERA_BLUR_MODULES
    from carve.targets import to_target_units
    from sim.measures import (
        module_means_from_image,
        module_means_from_samples,
        symbol_contrast,
        symbol_pixels,
    )
    from sim.denoise import PATH_DENOISE_PX
    from sim.render import path_render_of, render

    if blur_sigma_px is None:
        blur_sigma_px = CAMERA_BLUR_MODULES * px_per_module
    camera, origin = camera_along(result, px_per_module=px_per_module, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg)
    if engine != "path":
        if traced is not None:
            raise ValueError("final_render: a trace is given for the path engine only")
        image = render(result.mesh, camera, engine=engine, material=result.material, spp=spp, n_rays=spp, seed=seed,
                       background=0.0, blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma)
    else:
        if traced is None:
            # traced as the conditions check traces its views (the sky alone: no lamps)
            alpha, E, _lamps = _path_fields(result, camera, np.zeros((0, 3)), sky_spp=spp, lamp_spp=1, seed=seed)
            traced = (camera, (alpha, E))
        seen_by, (alpha, E) = traced
        if seen_by != camera:
            raise ValueError("final_render: the trace given was not made by this render's path camera")
        image = path_render_of(E, alpha, camera, material=result.material, spp=spp, seed=seed, background=0.0,
                               blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma, denoise_px=PATH_DENOISE_PX)
    n = result.symbol.size
    values = to_target_units(image.gray, result.target)
    sc_path = float(symbol_contrast(symbol_pixels(values, origin, px_per_module, (n, n))))
    means_path = module_means_from_image(image.gray, origin, px_per_module, (n, n),
                                         samples_per_module=result.placement.samples)
    means_pred = module_means_from_samples(np.asarray(result.predicted_gray))
    rms = float(np.sqrt(np.mean((means_path - means_pred) ** 2)))
    return image, sc_path, rms


def tilt_check(
    mesh,
    result,
    tilt_deg: float,
    *,
    payload: str,
    px_per_module: int,
    spp: int,
    seed: int,
    azimuths_deg=TILT_AZIMUTHS_DEG,
    noise_sigma: float = 0.0,
) -> list[dict]:
    """Decode the carve seen ``tilt_deg`` off ``d`` towards each azimuth, beside the ink control.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        The uncarved mesh (for the ink control).
    result : carve.carving.CarveResult
    tilt_deg : float, degrees
    payload : str
        The text the decoders must read.
    px_per_module, spp, seed, noise_sigma
        Of the renders, as :func:`final_render`.
    azimuths_deg : sequence of float, degrees
        Which ways the camera tilts (:data:`TILT_AZIMUTHS_DEG`).

    Returns
    -------
    list of dict
        One a view: ``tilt_deg``, ``azimuth_deg``, ``decoded_by`` (decoder -> bool on the
        carve's path render) and ``printed_decoded_by`` (the same for the ink control).
    """
    from carve.carving import camera_along, printed_image
    from carve.decoders import decode_all
    from sim.color import to_uint8_srgb

    views = []
    for azimuth in azimuths_deg:
        image, _sc, _rms = final_render(result, px_per_module=px_per_module, spp=spp, seed=seed, tilt_deg=tilt_deg,
                                        azimuth_deg=azimuth, noise_sigma=noise_sigma)
        camera, _origin = camera_along(result, px_per_module=px_per_module, tilt_deg=tilt_deg, azimuth_deg=azimuth)
        ink = to_uint8_srgb(printed_image(mesh, result, camera))
        views.append({
            "tilt_deg": float(tilt_deg),
            "azimuth_deg": float(azimuth),
            "decoded_by": {n: r.text == payload for n, r in decode_all(image.to_uint8()).items()},
            "printed_decoded_by": {n: r.text == payload for n, r in decode_all(ink).items()},
        })
    return views


#: Samples per pixel of the sky-only path render of each view in :func:`conditions_check`,
#: and of each lamp-only one (a lamp adds a third of the sky or less, so its noise is smaller).
#: Lamps at 8 instead of 16 spp read as firmly (the bench's bunny, room carve, check seeds 0-2:
#: 81 / 86 / 85 frames of 96 against 80 / 85 / 86; the demo block 84 against 82, the plate
#: 86 against 87) in 27% less time; the sky at 16 read 3-6 frames fewer on the bunny.
CONDITIONS_SKY_SPP = 32
CONDITIONS_LAMP_SPP = 8
#: Carves again, at most, with the modules that path renders misread given more margin. None
#: by default: on the bunny a re-carve cost 2-3 minutes and 1 mm of depth and read no more
#: views (:data:`carve.room.DECODE_ROUNDS`); ``bench_room --path-rounds`` tries more.
PATH_ROUNDS = 0
#: The same camera a little farther (pixels a module times these): extra frames of every case
#: that :func:`conditions_check` decodes (unless ``frames=False``). A single frame's verdict is a
#: knife edge for the raw sensor: in the bench's bunny (room carve) zxing-cpp missed the six
#: raw views 10 degrees off axis, whose 18 farther frames then met the requirement 15 times;
#: the six raw views straight on all met it, their farther frames 11 times in 18.
FRAME_SCALES = (0.97, 0.94, 0.91)
#: Side (px) of one view's tile on the contact sheet.
SHEET_TILE_PX = 240


def _path_fields(result, camera, directions, *, sky_spp: int, lamp_spp: int, seed: int):
    """Per-pixel irradiance of a path render under the unit sky and under each lamp alone.

    A path trace is linear in its lights, so every lighting of a panel is a weighted sum
    of these fields (:func:`sim.conditions.exposed_irradiance`). They are traced as
    :func:`sim.path.path_light_fields` traces a diffuse mesh (the sky where a bounce escapes,
    every lamp on one set of paths), as Mitsuba's ``path`` traces of each light would be, faster.

    Returns
    -------
    alpha : (H, W) float, coverage
    sky : (H, W) float, E under the sky
    lamps : (m, H, W) float, E under each lamp at unit irradiance
    """
    from sim.denoise import PATH_DENOISE_PX, smooth_on_surfaces, surface_guide
    from sim.path import path_light_fields
    from sim.render import path_irradiance

    albedo = result.material.albedo
    bounces = result.material.bounces
    under_sky = path_light_fields(result.mesh, camera, albedo=albedo, ambient=1.0, bounces=bounces, spp=sky_spp,
                                  seed=seed)
    alpha = under_sky.alpha.astype(np.float64)
    sky = path_irradiance(under_sky.sky, alpha, albedo)
    # every lamp on one set of paths, at fewer samples (a lamp adds a third of the sky or less)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    lamps = np.zeros((0, *sky.shape))
    if len(directions):
        lit = path_light_fields(result.mesh, camera, directions, albedo=albedo, bounces=bounces, spp=lamp_spp,
                                seed=seed + 1)
        lamps = np.array([path_irradiance(radiance, lit.alpha, albedo) for radiance in lit.lamps])
    guide = surface_guide(result.mesh, camera)
    # one pass for all the fields: the filter's weights are the same for every light
    smooth = smooth_on_surfaces(np.concatenate([sky[None], lamps]), guide, sigma_px=PATH_DENOISE_PX, weight=alpha)
    return alpha, smooth[0], smooth[1:]


def path_view_fields(result, *, seed: int = 0, sky_spp: int = CONDITIONS_SKY_SPP,
                     lamp_spp: int = CONDITIONS_LAMP_SPP) -> dict:
    """The path renders of every view of a conditioned carve's panel, as :func:`conditions_check`
    makes them: view -> (camera, (alpha, sky, lamps)) of :func:`_path_fields`, at the panel's
    largest pixels a module (:func:`carve.room.render_px`), view ``i`` seeded ``seed + 101 i``."""
    from carve.carving import view_camera
    from carve.room import conditions_illumination, render_px

    panel = result.conditions
    if panel is None:
        raise ValueError("conditions_check needs a carve made under viewing conditions (the room target)")
    directions = conditions_illumination(result.placement, panel).directions
    px = render_px(panel.max_px_per_module)
    fields = {}
    for v_index, view in enumerate(panel.views):
        camera, _origin = view_camera(result.placement, result.symbol.size, result.mesh, px_per_module=px,
                                      tilt_deg=view.tilt_deg, azimuth_deg=view.azimuth_deg)
        fields[view] = (camera, _path_fields(result, camera, directions, sky_spp=sky_spp, lamp_spp=lamp_spp,
                                             seed=seed + 101 * v_index))
    return fields


def carved_margin(validation, carved) -> tuple[float | None, int | None]:
    """The validator's least reflectance margin of a carve's modules as carved, and how many of
    them read on the wrong side of its threshold; (None, None) where it measured no symbol.

    The validator grades against the symbol as encoded, so the black modules that module
    optimization left uncarved on purpose (within the error-correction budget: report.json's
    ``flipped_modules``) count as misread there and set its least margin, which then says
    nothing of the carve (-0.8 to -0.94 in every view of the bench's bunny, room target, whose
    43 flipped modules read white as carved; +0.17 to +0.41 for the modules carved as encoded).
    They are left out here, with the remainder bits no decoder reads.

    Parameters
    ----------
    validation : protocols.validate.Validation
    carved : (n, n) bool
        The modules carved black (``CarveResult.matrix``).
    """
    from protocols.validate.grading import meaningful_modules

    grades, reference = validation.grades, validation.matrix_reference
    if grades is None or grades.reflectance_margin is None or reference is None:
        return None, None
    carved = np.asarray(carved, dtype=bool)
    reference = np.asarray(reference, dtype=bool)
    if carved.shape != reference.shape:
        return None, None
    keep = meaningful_modules(validation.version, validation.ecc) & (reference == carved)
    margin = np.asarray(grades.reflectance_margin, dtype=np.float64)[keep]
    margin = margin[np.isfinite(margin)]
    if margin.size == 0:
        return None, None
    return float(margin.min()), int(np.count_nonzero(margin < 0))


def conditions_check(result, payload: str, *, seed: int = 0, sky_spp: int = CONDITIONS_SKY_SPP,
                     lamp_spp: int = CONDITIONS_LAMP_SPP, measure: bool = True, frames: bool = True,
                     fields: dict | None = None):
    """Confirm a conditioned carve on ``path`` renders of every case of its conditions.

    Per view of the panel, one path render under the sky and one of every lamp alone (one set
    of paths for all the lamps: :func:`sim.path.path_light_fields`),
    at the panel's largest pixels a module; every lighting is their sum, exposed for the
    open surface; every camera takes its photograph of it (resampled to its pixels a
    module, blur, noise, sRGB, JPEG: :func:`sim.conditions.photograph`), which every
    decoder of the panel reads and the validator measures. With ``frames`` (the default)
    every camera also photographs each case from a little farther (:data:`FRAME_SCALES`), and
    the row counts the frames, its own included, whose decoders meet the panel's requirement:
    how firmly the view reads, where the single frame's ``met`` can flip with a pixel's worth
    of distance. ``fields``: the views' path renders (:func:`path_view_fields` of the same
    ``seed`` and spp), when the caller made them already.

    Returns
    -------
    rows : list of dict
        One a case: ``lighting``, ``lighting_text``, ``camera``, ``tilt_deg``,
        ``view_azimuth_deg``, ``decoded_by`` (decoder -> bool), ``met`` (the panel's
        requirement), ``validator_margin`` (least signed reflectance margin of the modules
        as carved, 2 (R - GT) / SC towards their side: :func:`carved_margin`) and
        ``wrong_modules`` (how many of them read on the wrong side; both None when not
        measured or not located);
        with ``frames`` also ``frames`` and ``frames_met`` (how many of them meet the requirement).
    photos : list of (H, W) uint8
        The photographs, in ``rows`` order.
    misread : (n, n) bool
        Black modules that a failing case's photograph reads on the wrong side of its
        threshold or near it (:func:`carve.room.misread_modules`): where deeper pockets help.
    """
    from carve.room import (
        case_index,
        conditions_illumination,
        misread_modules,
        module_centres,
        module_values,
        read_case,
        render_px,
    )
    from sim.conditions import exposed_irradiance, photograph

    if fields is None:
        fields = path_view_fields(result, seed=seed, sky_spp=sky_spp, lamp_spp=lamp_spp)
    panel = result.conditions
    illumination = conditions_illumination(result.placement, panel)
    px = render_px(panel.max_px_per_module)
    centre = module_centres(result.surface, result.pocket_depths)
    black = np.asarray(result.matrix, dtype=bool)
    rows, photos = [], []
    misread = np.zeros(black.shape, dtype=bool)
    located = {}  # (view, camera) -> where the modules lie in that camera's photographs
    for i, case in enumerate(panel.cases()):
        camera, (alpha, sky, lamps) = fields[case.view]
        j = case_index(panel, case)
        E = exposed_irradiance(sky, lamps[list(illumination.lamp_index[j])], case.lighting)
        gray = alpha * np.clip(result.material.gray(E), 0.0, 1.0)
        scale = case.camera.px_per_module / px
        photo = photograph(gray, case.camera, scale=scale, seed=seed + 7 * i + 3)
        decoded = read_case(photo, payload, panel, all_decoders=True)
        met = panel.decoders.met_by(x for x, ok in decoded.items() if ok)
        margin = wrong = None
        if measure:
            from protocols.validate import validate

            where = (case.view, case.camera.name)
            v = validate(photo, expected=payload, decoders=[x for x, ok in decoded.items() if ok][:1] or None,
                         retries=(), located=located.get(where))
            margin, wrong = carved_margin(v, result.matrix)
            if where not in located and v.grid is not None:
                # the same camera in the same place photographs every lighting of the view:
                # its modules are located once
                located[where] = v.grid
        if not met:
            misread |= misread_modules(module_values(photo, camera, centre, photo.shape[1] / camera.width_px), black)
        row_frames = {}
        if frames:
            met_in = [met] + [
                panel.decoders.met_by(x for x, ok in read_case(
                    photograph(gray, case.camera, scale=scale * f, seed=seed + 7 * i + 3), payload, panel).items() if ok)
                for f in FRAME_SCALES]
            row_frames = {"frames": len(met_in), "frames_met": int(sum(met_in))}
        rows.append({
            "lighting": case.lighting.name,
            "lighting_text": case.lighting.describe(),
            "camera": case.camera.name,
            "tilt_deg": case.view.tilt_deg,
            "view_azimuth_deg": case.view.azimuth_deg,
            "decoded_by": decoded,
            "met": bool(met),
            "validator_margin": margin,
            "wrong_modules": wrong,
            **row_frames,
        })
        photos.append(photo)
    return rows, photos, misread


def confirm_on_path(result, recarve, payload: str, *, seed: int = 0, rounds: int = PATH_ROUNDS):
    """Path renders of every view of the carve's conditions; when some do not read, carve
    again with the modules they misread given more margin (``recarve(extra, start)``),
    up to ``rounds`` times, and keep the carve that reads in the most views.

    Returns
    -------
    result, rows, photos, fields
        The carve chosen, its :func:`protocols.report.conditions_check` rows and photos, and
        the path renders of its views (:func:`path_view_fields`).
    """
    from carve.room import DECODE_STEP

    fields = path_view_fields(result, seed=seed)
    rows, photos, misread = conditions_check(result, payload, seed=seed, fields=fields)
    best = (sum(r["met"] for r in rows), result, rows, photos, fields)
    extra = np.zeros(result.matrix.shape)
    for _ in range(rounds):
        if best[0] == len(rows) or not misread.any():
            break
        extra = extra + np.where(misread, 2 * DECODE_STEP, 0.0)
        again = recarve(extra, result.depths)
        fields = path_view_fields(again, seed=seed)
        rows2, photos2, misread = conditions_check(again, payload, seed=seed, fields=fields)
        n = sum(r["met"] for r in rows2)
        if n > best[0]:  # a tie keeps the shallower, earlier carve
            best = (n, again, rows2, photos2, fields)
        result = again
    return best[1:]


def straight_sky(fields: dict):
    """Of :func:`path_view_fields`, the view straight along ``d`` under the sky alone: (camera,
    (alpha, E)) for :func:`final_render`'s ``traced``, or None where the panel has no such view."""
    for view, (camera, (alpha, sky, _lamps)) in fields.items():
        if view.tilt_deg == 0.0:
            return camera, (alpha, sky)
    return None


def contact_sheet(photos, rows, *, tile: int = SHEET_TILE_PX, columns: int | None = None) -> np.ndarray:
    """Every view of a conditions check side by side, each marked read or not.

    Parameters
    ----------
    photos : list of (H, W) uint8, sRGB
    rows : list of dict, as :func:`conditions_check` returns (``lighting``, ``camera``,
        ``tilt_deg``, ``decoded_by``, ``met``)
    tile : int, px
    columns : int, optional (default: two cameras x views a row, at most 8)

    Returns
    -------
    (H, W, 3) uint8, **RGB**
    """
    import cv2

    n = len(photos)
    cols = columns or max(1, min(8, n))
    label_h = 34
    grid_rows = (n + cols - 1) // cols
    sheet = np.full((grid_rows * (tile + label_h), cols * tile, 3), 255, np.uint8)
    for i, (photo, row) in enumerate(zip(photos, rows)):
        r, c = divmod(i, cols)
        y0, x0 = r * (tile + label_h), c * tile
        img = cv2.resize(np.asarray(photo, np.uint8), (tile, tile), interpolation=cv2.INTER_AREA)
        sheet[y0 + label_h:y0 + label_h + tile, x0:x0 + tile] = img[:, :, None]
        ok = bool(row["met"])
        colour = (0, 140, 0) if ok else (200, 0, 0)
        sheet[y0:y0 + label_h, x0:x0 + tile] = (230, 245, 230) if ok else (250, 225, 225)
        readers = sum(bool(x) for x in row["decoded_by"].values())
        tilt = "" if not row["tilt_deg"] else f" {row['tilt_deg']:g}deg"
        cv2.putText(sheet, f"{row['lighting']} {row['camera']}{tilt}", (x0 + 4, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(sheet, f"{'READ' if ok else 'NOT READ'} {readers}/{len(row['decoded_by'])}", (x0 + 4, y0 + 29),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
        cv2.rectangle(sheet, (x0, y0), (x0 + tile - 1, y0 + label_h + tile - 1), colour, 2)
    return sheet
