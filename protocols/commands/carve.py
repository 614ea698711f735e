"""Carve a QR code into a mesh as self-shadowing pockets, as shallow as the target allows.

``shadowqr carve MESH --data TEXT --out DIR`` loads the mesh (STL/3MF/OBJ/PLY/OFF, mm; use
``--scale`` for other units), places the code (``--at X,Y,Z`` on the surface, or else the
flattest carvable region, which it names), encodes and optimizes the modules, optimizes the
pocket depths to the target with the profile's irradiance model in the loop, cuts the
pockets (manifold3d),
then renders the carve with the ``path`` engine looking along the view direction and
decodes the render with every available decoder.

DIR gets ``carved.stl``, ``carved.3mf``, ``placement.json``, ``report.json``,
``simulated.png`` (the optimizer's predicted image) and ``render.png`` (the path render,
sRGB 8-bit). The input is never overwritten; outputs are written atomically.

Exit 0 when the target is met and the render decodes; 1 when the carve was written but
the target was not met or no decoder read the render (marked in report.json); 2 when the
input cannot be processed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from protocols.commands.options import positive_mm, vector3
from protocols.report import RENDER_SPP, build_report, confirm_on_path, final_render, tilt_check

__all__ = ["add_arguments", "run", "auto_placement", "MAX_TILT_DEG", "OUTPUTS"]

#: Largest --tilt-check (degrees): beyond it the surface is seen too obliquely to judge.
MAX_TILT_DEG = 60.0
#: Everything a carve writes (views.png: the room target's contact sheet of its path-rendered views).
OUTPUTS = ("carved.stl", "carved.3mf", "placement.json", "report.json", "simulated.png", "render.png", "views.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from carve.carving import UNIFORM_SHALLOWEST
    from carve.placement import DEFAULT_MODULE_SIZE
    from carve.conditions import DEFAULT_CONDITIONS
    from carve.targets import DEFAULT_TARGET, READ_TARGET, TARGETS
    from sim.material import DEFAULT_MATERIAL

    parser.add_argument("mesh", type=Path, help="mesh file to carve (STL, 3MF, OBJ, PLY, OFF), mm")
    parser.add_argument("--data", required=True, help="text to encode")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--at", type=vector3, default=None, metavar="X,Y,Z", help="code centre on the surface (mm)")
    parser.add_argument("--direction", type=vector3, default=None, metavar="DX,DY,DZ",
                        help="view direction into the surface (default: against the surface normal; "
                             "without --at the region search keeps it fixed)")
    parser.add_argument("--up", type=vector3, default=None, metavar="UX,UY,UZ", help="image up vector")
    parser.add_argument("--scale", type=float, default=1.0, help="factor from the file's units to mm (1000 for metres)")
    parser.add_argument("--module-size", type=float, default=DEFAULT_MODULE_SIZE, help="module size, mm (default 1.2)")
    parser.add_argument("--version", type=int, default=None, help="QR version 1-40 (default: smallest that fits)")
    parser.add_argument("--ecc", default="M", choices=("L", "M", "Q", "H"), help="error correction (default M)")
    parser.add_argument("--profile", default=DEFAULT_MATERIAL,
                        help=f"material profile: built-in name or .toml file (default {DEFAULT_MATERIAL})")
    parser.add_argument("--target", default=None, choices=tuple(TARGETS),
                        help=f"readability target (default {READ_TARGET}: decoded under every view of --conditions, "
                             f"confirmed on path renders; with --uniform, the paper comparison {DEFAULT_TARGET}; "
                             "paper and iso-c assume a uniform sky)")
    parser.add_argument("--conditions", default=None, metavar="NAME|FILE",
                        help=f"viewing conditions of the room target: built-in name or .toml file (default "
                             f"{DEFAULT_CONDITIONS}; `shadowqr conditions show {DEFAULT_CONDITIONS} --toml` prints one)")
    parser.add_argument("--layer-height", type=float, default=None, help="snap depths up to whole layers (mm)")
    parser.add_argument("--uniform", type=positive_mm(UNIFORM_SHALLOWEST), default=None, metavar="MM|shallowest",
                        help="carve every black module this deep (mm), or at the shallowest one depth that "
                             "meets the target ('shallowest', a search)")
    parser.add_argument("--no-module-optimization", action="store_true", help="carve the code as encoded")
    parser.add_argument("--samples", type=int, default=5, help="samples a module side in the depth loop (default 5)")
    parser.add_argument("--rays", type=int, default=None,
                        help="ray directions a sample in the depth loop (default 64; 96 for materials with "
                             "inter-reflection)")
    parser.add_argument("--px-per-module", type=int, default=8, help="pixels a module of render.png (>= 8)")
    parser.add_argument("--spp", type=int, default=RENDER_SPP, help="samples per pixel of the path render")
    parser.add_argument("--tilt-check", type=_tilt, default=None, metavar="DEG",
                        help="also decode path renders seen DEG off the view direction, towards four azimuths, "
                             "beside the same code printed in ink (report.json 'tilt_check')")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def _tilt(text: str) -> float:
    """argparse type: a tilt in degrees, 0 < DEG <= MAX_TILT_DEG."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 < value <= MAX_TILT_DEG:
        raise argparse.ArgumentTypeError(f"expected a tilt in degrees, 0 < DEG <= {MAX_TILT_DEG:g}, got {text!r}")
    return value


def auto_placement(mesh, modules: int, *, module_size: float, samples: int = 5, direction=None, up=None,
                   seed: int = 0, conditions=None):
    """A placement without --at: the flattest carvable region (:func:`carve.region.find_region`).

    With ``direction`` (--direction) the view direction is fixed and only the point is
    searched; ``up`` (--up) orients the grid. With viewing ``conditions`` a region their
    most tilted view sees bent beyond what decoders read ranks last, and regions allowing
    :data:`carve.room.ROOM_PREFERRED_DEPTH_MM` of pocket first.

    Returns
    -------
    placement : Placement
    where : str
        A sentence naming the region chosen (:meth:`carve.region.Region.describe`).
    """
    from carve.region import find_region

    kw = {}
    if conditions is not None:
        # the views of the conditions: a region they see bent too much loses, and room carves need depth
        from carve.room import ROOM_PREFERRED_DEPTH_MM, max_peak_for

        kw = {"max_peak": max_peak_for(conditions, module_size), "preferred_depth": ROOM_PREFERRED_DEPTH_MM}
    region = find_region(mesh, modules, module_size=module_size, samples=samples, direction=direction, up=up,
                         seed=seed, **kw)
    return region.placement, "no --at given: the code goes on " + region.describe()


def run(args: argparse.Namespace) -> int:
    import cv2

    from calib.profile import resolve_profile
    from carve.carving import carve, predicted_image
    from carve.export import export_mesh
    from carve.files import atomic_write_bytes, atomic_write_json, check_not_input
    from carve.mesh import load_mesh
    from carve.placement import placement_for, write_placement
    from carve.decoders import decode_all
    from sim.color import to_uint8_srgb
    from sim.errors import InputError
    from sim.validation import check_positive_int

    t0 = time.perf_counter()
    px = check_positive_int(args.px_per_module, "--px-per-module")
    if px < 8:
        raise InputError(f"--px-per-module must be at least 8 (the final render needs it), got {px}")
    spp = check_positive_int(args.spp, "--spp")
    samples = check_positive_int(args.samples, "--samples")
    rays = None if args.rays is None else check_positive_int(args.rays, "--rays")
    if not (np.isfinite(args.module_size) and args.module_size > 0):
        raise InputError(f"--module-size must be > 0 mm, got {args.module_size}")
    out = Path(args.out)
    inputs = [args.mesh]
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder")
    from carve.conditions import DEFAULT_CONDITIONS, load_conditions
    from carve.targets import CONDITIONED_TARGETS, DEFAULT_TARGET, READ_TARGET

    if args.target is None:
        # a uniform depth is the paper's comparison (carve.depth.shallowest_uniform_depths)
        args.target = DEFAULT_TARGET if args.uniform is not None else READ_TARGET
    conditions = None
    if args.target in CONDITIONED_TARGETS:
        conditions = load_conditions(args.conditions or DEFAULT_CONDITIONS)
        if args.conditions is not None and Path(args.conditions).is_file():
            inputs.append(Path(args.conditions))
    elif args.conditions is not None:
        raise InputError(f"--conditions goes with --target {'/'.join(CONDITIONED_TARGETS)}, not {args.target}")
    for name in OUTPUTS:
        check_not_input(out / name, inputs)
    material = resolve_profile(args.profile)
    t = time.perf_counter()
    mesh = load_mesh(args.mesh, scale=args.scale)
    load_s = time.perf_counter() - t

    progress = None
    if not args.json and sys.stderr.isatty():
        def progress(it):
            sys.stderr.write(f"\r  depth loop {it.index + 1}: mean {it.mean_depth_mm:.2f} mm, "
                             f"{it.n_failing} failing, SC {it.sc:.3f}   ")
            sys.stderr.flush()

    def do(placement, **more):
        return carve(
            mesh, args.data, placement, material=material, target=args.target, version=args.version,
            ecc=args.ecc, layer_height=args.layer_height, uniform=args.uniform,
            optimize_modules=not args.no_module_optimization, n_rays=rays, seed=args.seed, progress=progress,
            conditions=conditions, **more,
        )

    where = None
    if args.at is not None:
        placement = placement_for(mesh, args.at, direction=args.direction, up=args.up,
                                  module_size=args.module_size, samples=samples)
        result = do(placement)
    else:
        from carve.qr import encode

        modules = encode(args.data, version=args.version, ecc=args.ecc).size
        placement, where = auto_placement(mesh, modules, module_size=args.module_size, samples=samples,
                                          direction=args.direction, up=args.up, seed=args.seed, conditions=conditions)
        result = do(placement)
    if progress is not None:
        sys.stderr.write("\n")
    room_rows = room_photos = None
    if result.conditions is not None:
        t = time.perf_counter()
        result, room_rows, room_photos = confirm_on_path(result, lambda extra, start: do(
            result.placement, extra_margins=extra, initial_depths=start), args.data, seed=args.seed)
        room_s = time.perf_counter() - t

    t = time.perf_counter()
    image, sc_path, rms = final_render(result, px_per_module=px, spp=spp, seed=args.seed)
    render_s = time.perf_counter() - t
    photo = image.to_uint8()
    t = time.perf_counter()
    decoded = decode_all(photo)
    decode_s = time.perf_counter() - t
    read = {name: r.text == args.data for name, r in decoded.items()}
    views = None
    if args.tilt_check is not None:
        t = time.perf_counter()
        views = tilt_check(mesh, result, args.tilt_check, payload=args.data, px_per_module=px, spp=spp,
                           seed=args.seed)
        tilt_s = time.perf_counter() - t

    out.mkdir(parents=True, exist_ok=True)
    if room_rows is None and (out / "views.png").is_file():
        (out / "views.png").unlink()  # one run's outputs form a set: no contact sheet of an earlier carve
    export_mesh(result.mesh, out / "carved.stl", inputs=inputs)
    export_mesh(result.mesh, out / "carved.3mf", inputs=inputs)
    write_placement(result.placement, out / "placement.json", inputs=inputs)
    ok, png = cv2.imencode(".png", photo)
    atomic_write_bytes(out / "render.png", png.tobytes())
    ok, png = cv2.imencode(".png", to_uint8_srgb(predicted_image(result)))
    atomic_write_bytes(out / "simulated.png", png.tobytes())
    timings = dict(result.timings_s)
    timings.update({"load": load_s, "render": render_s, "decode": decode_s})
    if views is not None:
        timings["tilt_check"] = tilt_s
    n_read = None
    if room_rows is not None:
        from protocols.report import contact_sheet

        timings["path_views"] = room_s
        ok, png = cv2.imencode(".png", cv2.cvtColor(contact_sheet(room_photos, room_rows), cv2.COLOR_RGB2BGR))
        atomic_write_bytes(out / "views.png", png.tobytes())
        n_read = sum(r["met"] for r in room_rows)
    timings["total"] = time.perf_counter() - t0
    report = build_report(result, payload=args.data, profile=str(args.profile), render=image, decoded=decoded,
                          sc_path=sc_path, rms_path=rms, timings=timings)
    if where is not None:
        report["placement_chosen"] = where
    if views is not None:
        report["tilt_check"] = views
    if room_rows is not None:
        report["conditions"] = {"name": result.conditions.name, "requirement": result.conditions.decoders.describe(),
                                "views_read": n_read, "views": len(room_rows), "met": n_read == len(room_rows)}
        report["views"] = room_rows
        # met means confirmed on path renders, whatever the prediction said
        report["meets_target"] = bool(n_read == len(room_rows))
    atomic_write_json(out / "report.json", report)

    met = result.meets_target and any(read.values())
    if room_rows is not None:
        met = n_read == len(room_rows)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        if where:
            print(where)
        readers = ", ".join(n for n, ok_ in read.items() if ok_) or "none"
        verdict = result.meets_target if room_rows is None else n_read == len(room_rows)
        print(f"carved a {result.symbol.version}-{result.symbol.ecc} code ({result.depth.method} depths, "
              f"target {result.target.name} {'met' if verdict else 'NOT met'}): "
              f"mean depth {result.mean_depth_mm:.2f} mm (code area {result.mean_depth_code_mm:.2f} mm), "
              f"max {result.max_depth_mm:.2f} mm, {result.flipped_modules} modules flipped")
        print(f"SC simulated {result.sc_simulated:.3f}, path {sc_path:.3f}; read by: {readers}")
        if views is not None:
            towards = "/".join(f"{v['azimuth_deg']:g}" for v in views)
            carved = "/".join(str(sum(v["decoded_by"].values())) for v in views)
            ink = "/".join(str(sum(v["printed_decoded_by"].values())) for v in views)
            print(f"seen {args.tilt_check:g} deg off axis towards {towards} deg: read by {carved} decoders; "
                  f"the same code in ink by {ink} (bend {result.plane_deviation.bend_modules(args.tilt_check):.1f} "
                  f"modules)")
        if room_rows is not None:
            print(f"read in {n_read} of {len(room_rows)} views of {result.conditions.name} (path renders; "
                  f"{result.conditions.decoders.describe()})")
        names = " ".join(x for x in OUTPUTS if x != "views.png" or room_rows is not None)
        print(f"wrote {out}/: {names} ({timings['total']:.1f} s)")
    if room_rows is not None and n_read < len(room_rows):
        failing = [f"{r['lighting']}/{r['camera']}" + (f" tilt {r['tilt_deg']:g}" if r["tilt_deg"] else "")
                   for r in room_rows if not r["met"]]
        sys.stderr.write(
            f"shadowqr carve: the {result.target.name} target was not met: {len(failing)} of {len(room_rows)} views of "
            f"{result.conditions.name} do not read on path renders ({'; '.join(failing[:6])}"
            f"{' ...' if len(failing) > 6 else ''}); what helps: larger modules (--module-size), a lower version "
            "or level, a flatter or thicker region, fewer or lower lamps in --conditions\n")
    elif room_rows is None and not result.meets_target:
        sys.stderr.write("shadowqr carve: the target was not met: " + "; ".join(result.advice()) + "\n")
    elif room_rows is None and not any(read.values()):
        sys.stderr.write("shadowqr carve: no decoder read the path render\n")
    return 0 if met else 1
