"""Carve a QR code into a mesh as self-shadowing pockets, as shallow as the target allows.

'shadowqr carve MESH --data TEXT --out DIR' loads the mesh (STL/3MF/OBJ/PLY/OFF, mm; use
--scale for other units), places the code (--at X,Y,Z on the surface, or else the
flattest carvable region, which it names), encodes and optimizes the modules, optimizes the
pocket depths to the target with the profile's irradiance model in the loop, cuts the
pockets (manifold3d), then renders the carve with the path engine looking along the view
direction and decodes the render with every available decoder.

DIR gets carved.stl, carved.3mf, placement.json, report.json, simulated.png (the
optimizer's predicted image) and render.png (the path render, sRGB 8-bit), as one set:
report.json comes last, and an interrupted run leaves the previous set as it was. The
input is never overwritten. On a terminal the stages show as a progress line (not with
--json).

Exit 0 when the target is met and the render decodes; 1 when the carve was written but
the target was not met or no decoder read the render (marked in report.json); 2 when the
input cannot be processed; 130/143 when interrupted (SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from carve.pockets import FLOOR_SHAPES
from protocols.commands.options import (
    add_check_render,
    add_data,
    add_json,
    add_profile,
    add_seed,
    add_symbol,
    add_target,
    add_view,
    positive_mm,
    vector3,
)
from protocols.report import RENDER_SPP, build_report, confirm_on_path, final_render, tilt_check
from sim.conditions import MAX_TILT_DEG  # largest --tilt-check: beyond it the surface is seen too obliquely

__all__ = [
    "add_arguments",
    "add_carve_options",
    "run",
    "prepare",
    "carve_into",
    "progress_stages",
    "auto_placement",
    "MAX_TILT_DEG",
    "OUTPUTS",
    "MARKER",
    "CarveJob",
    "conditions_input",
]

#: The files of one carve, written as a set; the marker (report.json) last (views.png: the
#: room target's contact sheet of its path-rendered views).
OUTPUTS = ("carved.stl", "carved.3mf", "placement.json", "simulated.png", "render.png", "views.png", "report.json")
MARKER = "report.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", type=Path, help="mesh file to carve (STL, 3MF, OBJ, PLY, OFF), mm")
    add_data(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (required)")
    parser.add_argument("--at", type=vector3, default=None, metavar="X,Y,Z",
                        help="code centre on the surface, mm (default: the flattest carvable region, named)")
    add_view(parser,
             direction_help="view direction into the surface (default: against the surface normal; "
                            "without --at the region search keeps it fixed)",
             up_help="image up vector (default: world +Z, or +Y when viewing along Z)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="factor from the file's units to mm, e.g. 1000 for metres (default 1)")
    add_carve_options(parser)


def add_carve_options(parser: argparse.ArgumentParser) -> None:
    """The options of the carve itself, shared by ``carve`` and ``demo``."""
    from carve.carving import UNIFORM_SHALLOWEST
    from carve.conditions import DEFAULT_CONDITIONS
    from carve.placement import DEFAULT_MODULE_SIZE, DEFAULT_SAMPLES
    from carve.targets import DEFAULT_TARGET, READ_TARGET

    parser.add_argument("--module-size", type=positive_mm(), default=DEFAULT_MODULE_SIZE, metavar="MM",
                        help=f"module size, mm (default {DEFAULT_MODULE_SIZE:g})")
    add_symbol(parser)
    add_profile(parser)
    add_target(parser, default=None,
               help_default=f"{READ_TARGET}: decoded under every view of --conditions, confirmed on path renders; "
                            f"with --uniform, the paper comparison {DEFAULT_TARGET}; paper and iso-c assume a "
                            "uniform sky")
    parser.add_argument("--conditions", default=None, metavar="NAME|FILE",
                        help=f"viewing conditions of the room target: built-in name or .toml file (default "
                             f"{DEFAULT_CONDITIONS}; 'shadowqr conditions show {DEFAULT_CONDITIONS} --toml' prints one)")
    parser.add_argument("--layer-height", type=positive_mm(), default=None, metavar="MM",
                        help="snap depths up to whole layers, mm (default: no snapping)")
    parser.add_argument("--uniform", type=positive_mm(UNIFORM_SHALLOWEST), default=None, metavar="MM|shallowest",
                        help="carve every black module this deep (mm), or at the shallowest one depth that "
                             "meets the target ('shallowest', a search) (default: per-module depths)")
    parser.add_argument("--floors", choices=FLOOR_SHAPES, default=None,
                        help="pocket floors: 'sloped' (steep pits and V grooves below each module's depth, which "
                             "lamps barely reach) or 'flat' (the paper's square pockets) (default: sloped for the "
                             "room target, flat for paper and iso-c)")
    parser.add_argument("--no-module-optimization", action="store_true", help="carve the code as encoded")
    parser.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, metavar="N",
                        help=f"samples a module side in the depth loop (default {DEFAULT_SAMPLES})")
    parser.add_argument("--rays", type=int, default=None, metavar="N",
                        help="ray directions a sample in the depth loop (default 64; 96 for materials with "
                             "inter-reflection)")
    add_check_render(parser, spp_default=RENDER_SPP)
    parser.add_argument("--tilt-check", type=_tilt, default=None, metavar="DEG",
                        help="also decode path renders seen DEG degrees off the view direction, towards four "
                             "azimuths, beside the same code printed in ink (report.json 'tilt_check') "
                             "(default: off)")
    add_seed(parser)
    add_json(parser, "the report", progress=True)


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


@dataclass(frozen=True)
class CarveJob:
    """A carve's checked inputs: everything is validated before anything is computed or written.

    Attributes
    ----------
    material : sim.material.Material
        The resolved --profile.
    modules : int
        Modules a side of the encoded symbol (the payload fits).
    samples, rays, px, spp : int
        Checked counts (``rays`` None: the material's default).
    target : str
        The readability target (--target, else room; paper with --uniform).
    conditions : carve.conditions.Conditions or None
        The viewing conditions of a conditioned target (room), else None.
    """

    material: object
    modules: int
    samples: int
    rays: int | None
    px: int
    spp: int
    target: str
    conditions: object = None


def prepare(args: argparse.Namespace, *, inputs=()) -> CarveJob:
    """Check every input of a carve (not the mesh) before any work; raise ShadowQRError."""
    from calib.profile import resolve_profile
    from carve.conditions import DEFAULT_CONDITIONS, load_conditions
    from carve.placement import check_module_size
    from carve.qr import encode
    from carve.targets import CONDITIONED_TARGETS, DEFAULT_TARGET, READ_TARGET
    from sim.errors import InputError
    from sim.checks import check_positive_int

    check_module_size(args.module_size, "--module-size")
    samples = check_positive_int(args.samples, "--samples")
    rays = None if args.rays is None else check_positive_int(args.rays, "--rays")
    material = resolve_profile(args.profile)
    modules = encode(args.data, version=args.version, ecc=args.ecc).size  # PayloadError if it does not fit
    target = args.target
    if target is None:
        # a uniform depth is the paper's comparison (carve.depth.shallowest_uniform_depths)
        target = DEFAULT_TARGET if args.uniform is not None else READ_TARGET
    conditions = None
    if target in CONDITIONED_TARGETS:
        conditions = load_conditions(args.conditions or DEFAULT_CONDITIONS)
    elif args.conditions is not None:
        raise InputError(f"--conditions goes with --target {'/'.join(CONDITIONED_TARGETS)}, not {target}")
    return CarveJob(material=material, modules=modules, samples=samples, rays=rays, px=int(args.px_per_module),
                    spp=int(args.spp), target=target, conditions=conditions)


def conditions_input(args: argparse.Namespace) -> list[Path]:
    """The --conditions file, when one was given (an input no output may replace)."""
    return [Path(args.conditions)] if args.conditions is not None and Path(args.conditions).is_file() else []


def progress_stages(args, *, at_given: bool, extra=(), job: CarveJob | None = None) -> list[str]:
    """The labels of a carve's stages in the order they run (for :class:`protocols.progress.StageBar`)."""
    from protocols.progress import CARVE_STAGE_LABELS

    stages = [*extra, "load"]
    if not at_given:
        stages.append("region search")
    lib = [k for k in CARVE_STAGE_LABELS if k != "modules" or not args.no_module_optimization]
    stages += [CARVE_STAGE_LABELS[k] for k in lib]
    if job is not None and job.conditions is not None:
        stages.append("path views")
    stages += ["path render", "decode"]
    if args.tilt_check is not None:
        stages.append("tilt check")
    return stages + ["write"]


def carve_into(files, mesh, args: argparse.Namespace, job: CarveJob, bar, *, t0: float, timings: dict) -> int:
    """Carve ``mesh``, render, decode and write the set into ``files`` (an OutputSet); the exit code.

    ``timings`` holds the seconds of the stages before (loading the mesh); ``t0`` is when
    the command started (``perf_counter``), for the total.
    """
    import cv2

    from carve.carving import carve, predicted_image
    from carve.decoders import decode_all
    from carve.export import export_mesh
    from sim.files import atomic_write_bytes, atomic_write_json
    from carve.mesh import mesh_repairs
    from carve.placement import placement_for, write_placement
    from sim.color import to_uint8_srgb

    timings = dict(timings)
    where = None
    if args.at is not None:
        placement = placement_for(mesh, args.at, direction=args.direction, up=args.up,
                                  module_size=args.module_size, samples=job.samples)
    else:
        bar.stage("region search")
        t = time.perf_counter()
        placement, where = auto_placement(mesh, job.modules, module_size=args.module_size, samples=job.samples,
                                          direction=args.direction, up=args.up, seed=args.seed,
                                          conditions=job.conditions)
        timings["region_search"] = time.perf_counter() - t

    def do(placement, **more):
        return carve(
            mesh, args.data, placement, material=job.material, target=job.target, version=args.version,
            ecc=args.ecc, layer_height=args.layer_height, uniform=args.uniform, floors=args.floors,
            optimize_modules=not args.no_module_optimization, n_rays=job.rays, seed=args.seed,
            progress=bar.iteration, stage=bar.library_stage, conditions=job.conditions, **more,
        )

    result = do(placement)
    room_rows = room_photos = None
    if result.conditions is not None:
        # "met" means read on path renders of every view: modules they misread are carved again
        bar.stage("path views")
        t = time.perf_counter()
        result, room_rows, room_photos = confirm_on_path(result, lambda extra, start: do(
            result.placement, extra_margins=extra, initial_depths=start), args.data, seed=args.seed)
        timings["path_views"] = time.perf_counter() - t

    bar.stage("path render")
    t = time.perf_counter()
    image, sc_path, rms = final_render(result, px_per_module=job.px, spp=job.spp, seed=args.seed)
    render_s = time.perf_counter() - t
    photo = image.to_uint8()
    bar.stage("decode")
    t = time.perf_counter()
    decoded = decode_all(photo)
    decode_s = time.perf_counter() - t
    read = {name: r.text == args.data for name, r in decoded.items()}
    views = None
    if args.tilt_check is not None:
        bar.stage("tilt check")
        t = time.perf_counter()
        views = tilt_check(mesh, result, args.tilt_check, payload=args.data, px_per_module=job.px, spp=job.spp,
                           seed=args.seed)
        tilt_s = time.perf_counter() - t

    bar.stage("write")
    inputs = [args.mesh, *conditions_input(args)]
    export_mesh(result.mesh, files.path("carved.stl"), inputs=inputs)
    export_mesh(result.mesh, files.path("carved.3mf"), inputs=inputs)
    write_placement(result.placement, files.path("placement.json"), inputs=inputs)
    ok, png = cv2.imencode(".png", photo)
    atomic_write_bytes(files.path("render.png"), png.tobytes())
    ok, png = cv2.imencode(".png", to_uint8_srgb(predicted_image(result)))
    atomic_write_bytes(files.path("simulated.png"), png.tobytes())
    timings.update(result.timings_s)
    timings.update({"render": render_s, "decode": decode_s})
    if views is not None:
        timings["tilt_check"] = tilt_s
    n_read = None
    if room_rows is not None:
        from protocols.report import contact_sheet

        ok, png = cv2.imencode(".png", cv2.cvtColor(contact_sheet(room_photos, room_rows), cv2.COLOR_RGB2BGR))
        atomic_write_bytes(files.path("views.png"), png.tobytes())
        n_read = sum(r["met"] for r in room_rows)
    timings["total"] = time.perf_counter() - t0
    report = build_report(result, payload=args.data, profile=str(args.profile), render=image, decoded=decoded,
                          sc_path=sc_path, rms_path=rms, timings=timings)
    if where is not None:
        report["placement_chosen"] = where
    report["mesh_repairs"] = list(mesh_repairs(mesh))
    if views is not None:
        report["tilt_check"] = views
    if room_rows is not None:
        report["conditions"] = {"name": result.conditions.name, "requirement": result.conditions.decoders.describe(),
                                "views_read": n_read, "views": len(room_rows), "met": n_read == len(room_rows)}
        report["views"] = room_rows
        # met means confirmed on path renders, whatever the prediction said
        report["meets_target"] = bool(n_read == len(room_rows))
    atomic_write_json(files.path(MARKER), report)
    files.commit()
    bar.close()

    out = files.folder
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
        names = " ".join(x for x in files.names if x != "views.png" or room_rows is not None)
        print(f"wrote {out}/: {names} ({timings['total']:.1f} s)")
    command = f"shadowqr {getattr(args, 'command', 'carve')}"  # demo runs this too
    if room_rows is not None and n_read < len(room_rows):
        failing = [f"{r['lighting']}/{r['camera']}" + (f" tilt {r['tilt_deg']:g}" if r["tilt_deg"] else "")
                   for r in room_rows if not r["met"]]
        sys.stderr.write(
            f"{command}: the {result.target.name} target was not met: {len(failing)} of {len(room_rows)} views of "
            f"{result.conditions.name} do not read on path renders ({'; '.join(failing[:6])}"
            f"{' ...' if len(failing) > 6 else ''}); what helps: smaller modules (--module-size) or a lower "
            "version, a flatter or thicker region, fewer or lower lamps in --conditions\n")
    elif room_rows is None and not result.meets_target:
        sys.stderr.write(f"{command}: the target was not met: " + "; ".join(result.advice()) + "\n")
    elif room_rows is None and not any(read.values()):
        sys.stderr.write(f"{command}: no decoder read the path render\n")
    return 0 if met else 1


def run(args: argparse.Namespace) -> int:
    from sim.files import OutputSet
    from carve.mesh import load_mesh, mesh_repairs
    from protocols.progress import StageBar

    t0 = time.perf_counter()
    # refuses an input as an output
    files = OutputSet(args.out, OUTPUTS, marker=MARKER, inputs=[args.mesh, *conditions_input(args)])
    job = prepare(args)
    with StageBar(progress_stages(args, at_given=args.at is not None, job=job), enabled=not args.json) as bar:
        bar.stage("load")
        t = time.perf_counter()
        mesh = load_mesh(args.mesh, scale=args.scale)
        timings = {"load": time.perf_counter() - t}
        for note in mesh_repairs(mesh):
            sys.stderr.write(f"shadowqr carve: note: {Path(args.mesh).name}: {note}\n")
        with files:
            return carve_into(files, mesh, args, job, bar, t0=t0, timings=timings)
