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

from sim.versions import SCHEMA_VERSION, stamp

__all__ = ["SCHEMA_VERSION", "RENDER_SPP", "RENDER_BLUR_PX", "TILT_AZIMUTHS_DEG", "final_render", "tilt_check", "build_report"]

#: Samples per pixel of the final path render.
RENDER_SPP = 64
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
        ``flipped_modules``, ``plane_deviation_mm``, ``mean_depth_mm`` (black modules'
        area), ``mean_depth_code_mm`` (whole code, white 0), ``max_depth_mm``,
        ``removed_volume_mm3``, ``sc_simulated``, ``sc_path``, ``rms_path``,
        ``grade_simulated``, ``meets_target``, failing modules and advice,
        ``decoded_by`` (decoder name -> bool), the render's settings, the mesh's
        watertightness, bodies and volume, ``timings_s``.
    """
    from protocols.validate import grade_module_samples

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
        "mean_depth_mm": result.mean_depth_mm,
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
                   "pixels": list(render.gray.shape), "blur_sigma_px": render.settings.get("blur_sigma_px")},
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
):
    """The render along ``d`` (optionally tilted towards ``azimuth_deg``, with sensor noise), its SC and RMS.

    ``engine`` 'path' (default: the material's physics, Mitsuba) or 'ao' (sim.render's
    own, faster); ``spp`` is its samples a pixel (rays a point for 'ao').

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
    from sim.render import render

    if blur_sigma_px is None:
        blur_sigma_px = CAMERA_BLUR_MODULES * px_per_module
    camera, origin = camera_along(result, px_per_module=px_per_module, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg)
    image = render(result.mesh, camera, engine=engine, material=result.material, spp=spp, n_rays=spp, seed=seed,
                   background=0.0, blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma)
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
