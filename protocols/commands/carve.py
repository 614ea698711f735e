"""Carve a QR code into a mesh as self-shadowing pockets, as shallow as the target allows.

'shadowqr carve MESH --data TEXT --out DIR' loads the mesh (STL/3MF/OBJ/PLY/OFF, mm; use
--scale for other units), places the code (--at X,Y,Z on the surface, or else the
flattest carvable region, which it names), encodes and optimizes the modules, optimizes the
pocket depths to the target with the profile's irradiance model in the loop, cuts the
pockets (manifold3d), then renders the carve with the path engine looking along the view
direction and decodes the render with every available decoder.

DIR gets carved.stl, carved.3mf, placement.json, report.json, simulated.png (the
optimizer's predicted image) and render.png (the path render, sRGB 8-bit; for the room
target the path check's view straight along the view direction under the sky, traced once
for both), as one set:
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

from carve.qr import QRSymbol
from carve.settings import (
    DEFAULT_DEPTH,
    DEFAULT_QUIET_ZONE,
    DEFAULT_SAMPLES,
    DEFAULT_SEED,
    DEPTH_SHALLOWEST,
    FLOOR_SHAPES,
    MAX_TILT_DEG,
    MIN_WALL_MM,
    CarveSettings,
    PlacementSettings,
    RenderSettings,
    SymbolSettings,
    TargetSettings,
)
from protocols.commands.options import (
    CARVE_DEFAULTS,
    add_check_render,
    add_data,
    add_json,
    add_profile,
    add_rays,
    add_seed,
    add_symbol,
    add_target,
    add_view,
    flag_names,
    positive_mm,
    scale_factor,
    vector3,
)
from protocols.report import (
    CONDITIONS_SKY_SPP,
    build_report,
    confirm_on_path,
    final_render,
    straight_sky,
    tilt_check,
)
from sim.files import atomic_write_bytes, atomic_write_json, png_bytes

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
    "carve_settings",
    "input_files",
]

#: The files of one carve, written as a set; the marker (report.json) last (views.png: the
#: room target's contact sheet of its path-rendered views).
OUTPUTS = ("carved.stl", "carved.3mf", "placement.json", "simulated.png", "render.png", "views.png", "report.json")
MARKER = "report.json"
#: The flag of each setting whose check names it (:func:`carve_settings`).
SETTING_FLAGS = {"module_size": "--module-size", "samples": "--samples", "n_rays": "--rays", "version": "--qr-version",
                 "layer_height": "--layer-height", "depth": "--uniform", "px_per_module": "--px-per-module",
                 "spp": "--spp", "tilt_check": "--tilt-check", "seed": "--seed"}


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
    parser.add_argument("--scale", type=scale_factor, default=1.0,
                        help="factor from the file's units to mm, e.g. 1000 for metres (default 1)")
    add_carve_options(parser)


def add_carve_options(parser: argparse.ArgumentParser) -> None:
    """The options of the carve itself, shared by ``carve`` and ``demo``: defaults, choices and
    help from :class:`carve.settings.CarveSettings` (:func:`carve_settings` builds it back)."""
    from carve.conditions import DEFAULT_CONDITIONS
    from carve.targets import DEFAULT_TARGET, READ_TARGET

    d = CARVE_DEFAULTS
    parser.add_argument("--module-size", type=positive_mm(), default=d.placement.module_size, metavar="MM",
                        help=f"module size, mm (default {d.placement.module_size:g})")
    add_symbol(parser)
    add_profile(parser)
    add_target(parser, default=None,
               help_default=f"{READ_TARGET}: decoded under every view of --conditions, confirmed on path renders; "
                            f"with --uniform, the paper comparison {DEFAULT_TARGET}; paper and iso-c assume a "
                            "uniform sky")
    parser.add_argument("--conditions", default=None, metavar="NAME|FILE",
                        help=f"viewing conditions of the room target: built-in name or .toml file (default "
                             f"{DEFAULT_CONDITIONS}; 'shadowqr conditions show {DEFAULT_CONDITIONS} --toml' prints one)")
    parser.add_argument("--layer-height", type=positive_mm(), default=d.layer_height, metavar="MM",
                        help="snap depths up to whole layers, mm (default: no snapping)")
    parser.add_argument("--uniform", type=positive_mm(DEPTH_SHALLOWEST), default=None, metavar="MM|shallowest",
                        help="carve every black module this deep (mm), or at the shallowest one depth that "
                             f"meets the target ('{DEPTH_SHALLOWEST}', a search) (default: per-module depths)")
    parser.add_argument("--floors", choices=FLOOR_SHAPES, default=None,
                        help="pocket floors: 'sloped' (steep pits and V grooves below each module's depth, which "
                             "lamps barely reach) or 'flat' (the paper's square pockets) (default: sloped for the "
                             "room target, flat for paper and iso-c)")
    parser.add_argument("--no-module-optimization", action="store_true", help="carve the code as encoded")
    parser.add_argument("--samples", type=int, default=d.placement.samples, metavar="N",
                        help=f"samples a module side in the depth loop (default {d.placement.samples})")
    add_rays(parser)
    add_check_render(parser)
    parser.add_argument("--tilt-check", type=_tilt, default=d.render.tilt_check, metavar="DEG",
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


def auto_placement(mesh, modules: int, *, module_size: float, samples: int = DEFAULT_SAMPLES,
                   quiet_zone: int = DEFAULT_QUIET_ZONE, direction=None, up=None, seed: int = DEFAULT_SEED,
                   conditions=None, min_wall: float = MIN_WALL_MM):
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
    region = find_region(mesh, modules, module_size=module_size, samples=samples, quiet_zone=quiet_zone,
                         direction=direction, up=up, seed=seed, min_wall=min_wall, **kw)
    return region.placement, "no --at given: the code goes on " + region.describe()


@dataclass(frozen=True)
class CarveJob:
    """A carve's checked inputs: everything is validated before anything is computed or written.

    Attributes
    ----------
    settings : carve.settings.CarveSettings
        The carve asked for (the resolved --profile and --conditions in it).
    symbol : carve.qr.QRSymbol
        The payload encoded (it fits): its size places the code, and the carve takes it as it is.
    payload : str
    mesh : Path
        The mesh file (an input no output may replace).
    profile : str
        --profile as given (the report names it).
    at, direction, up : (3,) float or None
        --at, --direction, --up.
    inputs : tuple of Path
        Every input file (the mesh, a --conditions file): never an output.
    json : bool
        --json: the report on stdout, no progress line.
    command : str
        The command that runs the carve (``carve``, ``demo``), for its messages.
    """

    settings: CarveSettings
    symbol: QRSymbol
    payload: str
    mesh: Path
    profile: str
    at: tuple | None = None
    direction: tuple | None = None
    up: tuple | None = None
    inputs: tuple = ()
    json: bool = False
    command: str = "carve"

    @property
    def modules(self) -> int:
        """Modules a side of the encoded symbol."""
        return self.symbol.size

    @property
    def conditions(self):
        """The viewing conditions of a conditioned target (room), else None."""
        return self.settings.target.conditions


def carve_settings(args: argparse.Namespace, *, material) -> CarveSettings:
    """The :class:`carve.settings.CarveSettings` of the carve options (:func:`add_carve_options`).

    ``material`` is the resolved --profile; --conditions, a name or a file, is loaded here.
    Without --target the target is room, or paper with --uniform (the paper's comparison).

    Raises
    ------
    ShadowQRError
        A setting out of range, a --conditions file that cannot be read, --conditions with a
        target that takes none.
    """
    from carve.conditions import load_conditions
    from carve.targets import CONDITIONED_TARGETS, DEFAULT_TARGET, READ_TARGET
    from sim.errors import InputError

    target = args.target
    if target is None:
        # a uniform depth is the paper's comparison (carve.depth.shallowest_uniform_depths)
        target = DEFAULT_TARGET if args.uniform is not None else READ_TARGET
    conditions = None
    if target in CONDITIONED_TARGETS:
        if args.conditions is not None:
            conditions = load_conditions(args.conditions)
    elif args.conditions is not None:
        raise InputError(f"--conditions goes with --target {'/'.join(CONDITIONED_TARGETS)}, not {target}")
    with flag_names(SETTING_FLAGS):  # the settings' one check, its message naming the flag
        return CarveSettings(
            symbol=SymbolSettings(version=args.version, ecc=args.ecc),
            placement=PlacementSettings(module_size=args.module_size, samples=args.samples),
            target=TargetSettings(target, conditions),
            render=RenderSettings(px_per_module=args.px_per_module, spp=args.spp, tilt_check=args.tilt_check),
            material=material,
            depth=DEFAULT_DEPTH if args.uniform is None else args.uniform,
            layer_height=args.layer_height,
            optimize_modules=not args.no_module_optimization,
            n_rays=args.rays,
            seed=args.seed,
            floors=args.floors,
        )


def prepare(args: argparse.Namespace, *, mesh: Path, at=None, direction=None, up=None) -> CarveJob:
    """Check every input of a carve (not the mesh's content) before any work; raise ShadowQRError.

    ``args`` holds the carve options (:func:`add_carve_options`) and ``--data``; the mesh
    file and the view are given apart (the demo makes its own).
    """
    from calib.profile import resolve_profile
    from carve.qr import encode

    settings = carve_settings(args, material=resolve_profile(args.profile))
    sym = settings.symbol
    symbol = encode(args.data, version=sym.version, ecc=sym.ecc, mask=sym.mask)  # PayloadError if it does not fit
    return CarveJob(settings=settings, symbol=symbol, payload=args.data, mesh=Path(mesh), profile=str(args.profile),
                    at=at, direction=direction, up=up, inputs=input_files(mesh, args.conditions), json=bool(args.json),
                    command=getattr(args, "command", None) or "carve")


def input_files(mesh, conditions=None) -> tuple[Path, ...]:
    """The input files of a carve, which no output may replace: the mesh, a --conditions file."""
    given = [] if conditions is None or not Path(conditions).is_file() else [Path(conditions)]
    return (Path(mesh), *given)


def progress_stages(job: CarveJob, *, extra=()) -> list[str]:
    """The labels of a carve's stages in the order they run (for :class:`protocols.progress.StageBar`)."""
    from protocols.progress import CARVE_STAGE_LABELS

    stages = [*extra, "load"]
    if job.at is None:
        stages.append("region search")
    lib = [k for k in CARVE_STAGE_LABELS if k != "modules" or job.settings.optimize_modules]
    stages += [CARVE_STAGE_LABELS[k] for k in lib]
    if job.conditions is not None:
        stages.append("path views")
    stages += ["path render", "decode"]
    if job.settings.render.tilt_check is not None:
        stages.append("tilt check")
    return stages + ["write"]


def carve_into(files, mesh, job: CarveJob, bar, *, t0: float, timings: dict) -> int:
    """Carve ``mesh``, render, decode and write the set into ``files`` (an OutputSet); the exit code.

    ``timings`` holds the seconds of the stages before (loading the mesh); ``t0`` is when
    the command started (``perf_counter``), for the total.
    """
    timings = dict(timings)
    placement, where = _place(mesh, job, bar, timings)
    result, rooms = _carve_confirmed(mesh, placement, job, bar, timings)
    check = _final_check(mesh, result, job, bar, rooms)
    bar.stage("write")
    _write_files(files, result, job, check, rooms)
    timings.update(result.timings_s)
    timings.update(check.seconds)
    timings["total"] = time.perf_counter() - t0
    report = _report(mesh, result, job, check, rooms, where, timings)
    atomic_write_json(files.path(MARKER), report)
    files.commit()
    bar.close()
    met = report["meets_target"] if rooms is not None else result.meets_target and any(check.read.values())
    if job.json:
        print(json.dumps(report, indent=2))
    else:
        _print_summary(files, result, check, rooms, where, timings)
    _explain_not_met(f"shadowqr {job.command}", result, check, rooms)  # demo runs this too
    return 0 if met else 1


@dataclass(frozen=True, eq=False)
class _RoomCheck:
    """The path-rendered views of a conditioned carve: one row and photo a case, and the renders
    of its views (:func:`protocols.report.path_view_fields`)."""

    rows: list
    photos: list
    fields: dict

    @property
    def n_read(self) -> int:
        return sum(r["met"] for r in self.rows)

    @property
    def met(self) -> bool:
        return self.n_read == len(self.rows)

    @property
    def frames(self) -> tuple[int, int]:
        """Frames read and frames taken (each view also from a little farther)."""
        return sum(r["frames_met"] for r in self.rows), sum(r["frames"] for r in self.rows)


@dataclass(frozen=True, eq=False)
class _FinalCheck:
    """The final path render, its decodes and (with --tilt-check) the off-axis views."""

    image: object
    photo: object
    sc_path: float
    rms: float
    decoded: dict
    read: dict
    views: list | None
    tilt: float | None
    seconds: dict


def _place(mesh, job: CarveJob, bar, timings: dict):
    """The placement (``--at``, else the region search, named) and its description (None with ``--at``)."""
    from carve.placement import placement_for

    s = job.settings
    if job.at is not None:
        return placement_for(mesh, job.at, direction=job.direction, up=job.up, **s.placement.keywords()), None
    bar.stage("region search")
    t = time.perf_counter()
    placement, where = auto_placement(mesh, job.modules, **s.placement.keywords(), direction=job.direction,
                                      up=job.up, seed=s.seed, conditions=job.conditions, min_wall=s.min_wall)
    timings["region_search"] = time.perf_counter() - t
    return placement, where


def _carve_confirmed(mesh, placement, job: CarveJob, bar, timings: dict):
    """The carve; under viewing conditions confirmed on path renders of every view (modules they
    misread carved again): (result, :class:`_RoomCheck` or None)."""
    from carve.carving import carve
    from sim.path import preload_mitsuba

    s, payload = job.settings, job.payload

    def stage(name: str) -> None:
        bar.library_stage(name)
        if name == "depths":
            # the final check is a path render: Mitsuba loads while the depth loop waits on its
            # rays (earlier it would hold up the stages that work in Python)
            preload_mitsuba()

    def do(placement, **more):
        # a conditioned carve is confirmed on path renders of every view below: the decoding of
        # its predicted views would only be reported
        return carve(mesh, payload, placement, s, symbol=job.symbol, progress=bar.iteration,
                     stage=stage, predicted_views=job.conditions is None, **more)

    result = do(placement)
    if result.conditions is None:
        return result, None
    # "met" means read on path renders of every view
    bar.stage("path views")
    t = time.perf_counter()
    result, rows, photos, fields = confirm_on_path(result, lambda extra, start: do(
        result.placement, extra_margins=extra, initial_depths=start), payload, seed=s.seed)
    timings["path_views"] = time.perf_counter() - t
    return result, _RoomCheck(rows=rows, photos=photos, fields=fields)


def _final_check(mesh, result, job: CarveJob, bar, rooms: _RoomCheck | None) -> _FinalCheck:
    """Path-render the carve along ``d``, decode it with every decoder, and the tilt check if asked.

    A conditioned carve's render is its check's straight view under the sky where that one is
    at least as fine (pixels a module, samples a pixel) as the render asked for: the same
    trace, finished as the render, not traced again."""
    from carve.decoders import decode_all
    from carve.room import render_px

    s, payload = job.settings, job.payload
    seconds = {}
    bar.stage("path render")
    t = time.perf_counter()
    px, spp, traced = s.render.px_per_module, s.render.spp, None
    straight = None if rooms is None else straight_sky(rooms.fields)
    if straight is not None:
        check_px = render_px(result.conditions.max_px_per_module)
        if check_px >= px and CONDITIONS_SKY_SPP >= spp:
            px, spp, traced = check_px, CONDITIONS_SKY_SPP, straight
    image, sc_path, rms = final_render(result, px_per_module=px, spp=spp, seed=s.seed, traced=traced)
    seconds["render"] = time.perf_counter() - t
    photo = image.to_uint8()
    bar.stage("decode")
    t = time.perf_counter()
    decoded = decode_all(photo)
    seconds["decode"] = time.perf_counter() - t
    views = None
    if s.render.tilt_check is not None:
        bar.stage("tilt check")
        t = time.perf_counter()
        views = tilt_check(mesh, result, s.render.tilt_check, payload=payload, px_per_module=s.render.px_per_module,
                           spp=s.render.spp, seed=s.seed)
        seconds["tilt_check"] = time.perf_counter() - t
    return _FinalCheck(image=image, photo=photo, sc_path=sc_path, rms=rms, decoded=decoded,
                       read={name: r.text == payload for name, r in decoded.items()}, views=views,
                       tilt=s.render.tilt_check, seconds=seconds)


def _write_files(files, result, job: CarveJob, check: _FinalCheck, rooms: _RoomCheck | None) -> None:
    """The meshes, the placement and the images of the set (report.json is written last, apart)."""
    from carve.carving import predicted_image
    from carve.export import export_mesh
    from carve.placement import write_placement
    from sim.color import to_uint8_srgb

    inputs = list(job.inputs)
    export_mesh(result.mesh, files.path("carved.stl"), inputs=inputs)
    export_mesh(result.mesh, files.path("carved.3mf"), inputs=inputs)
    write_placement(result.placement, files.path("placement.json"), inputs=inputs)
    atomic_write_bytes(files.path("render.png"), png_bytes(check.photo))
    atomic_write_bytes(files.path("simulated.png"), png_bytes(to_uint8_srgb(predicted_image(result))))
    if rooms is not None:
        from protocols.report import contact_sheet

        atomic_write_bytes(files.path("views.png"), png_bytes(contact_sheet(rooms.photos, rooms.rows)))


def _report(mesh, result, job: CarveJob, check: _FinalCheck, rooms: _RoomCheck | None, where, timings) -> dict:
    """report.json's content."""
    from carve.mesh import mesh_repairs

    report = build_report(result, payload=job.payload, profile=job.profile, render=check.image,
                          decoded=check.decoded, sc_path=check.sc_path, rms_path=check.rms, timings=timings)
    if where is not None:
        report["placement_chosen"] = where
    report["mesh_repairs"] = list(mesh_repairs(mesh))
    if check.views is not None:
        report["tilt_check"] = check.views
    if rooms is not None:
        panel = result.conditions
        report["conditions"] = {"name": panel.name, "requirement": panel.decoders.describe(),
                                "views_read": rooms.n_read, "views": len(rooms.rows), "met": rooms.met,
                                "frames_read": rooms.frames[0], "frames": rooms.frames[1]}
        report["views"] = rooms.rows
        # met means confirmed on path renders, whatever the prediction said
        report["meets_target"] = bool(rooms.met)
    return report


def _print_summary(files, result, check: _FinalCheck, rooms: _RoomCheck | None, where, timings) -> None:
    """The summary lines on stdout."""
    if where:
        print(where)
    readers = ", ".join(n for n, ok_ in check.read.items() if ok_) or "none"
    verdict = result.meets_target if rooms is None else rooms.met
    floors = "" if result.floors == "flat" else f", {result.floors} floors"
    print(f"carved a {result.symbol.version}-{result.symbol.ecc} code ({result.depth.method} depths{floors}, "
          f"target {result.target.name} {'met' if verdict else 'NOT met'}): "
          f"mean depth {result.mean_depth_mm:.2f} mm (code area {result.mean_depth_code_mm:.2f} mm), "
          f"max {result.max_depth_mm:.2f} mm, {result.flipped_modules} modules flipped")
    print(f"SC simulated {result.sc_simulated:.3f}, path {check.sc_path:.3f}; read by: {readers}")
    if check.views is not None:
        tilt = check.tilt
        towards = "/".join(f"{v['azimuth_deg']:g}" for v in check.views)
        carved = "/".join(str(sum(v["decoded_by"].values())) for v in check.views)
        ink = "/".join(str(sum(v["printed_decoded_by"].values())) for v in check.views)
        bend = result.plane_deviation.bend_modules(tilt)
        print(f"seen {tilt:g} deg off axis towards {towards} deg: read by {carved} decoders; "
              f"the same code in ink by {ink} (bend {bend:.1f} modules)")
    if rooms is not None:
        print(f"read in {rooms.n_read} of {len(rooms.rows)} views of {result.conditions.name} (path renders; "
              f"{result.conditions.decoders.describe()}; {rooms.frames[0]} of {rooms.frames[1]} frames with the "
              "camera up to 9% farther)")
    names = " ".join(x for x in files.names if x != "views.png" or rooms is not None)
    print(f"wrote {files.folder}/: {names} ({timings['total']:.1f} s)")


def views_advice(rows, plane_deviation) -> str:
    """What helps the views of ``rows`` (a path check's, :func:`protocols.report.conditions_check`)
    that do not read, from what they have in common: all off axis (the code's bend, which
    ``plane_deviation`` gives), or some straight on (the lamps, the pockets' depth)."""
    from carve.room import MAX_BEND_MODULES

    failing = [r for r in rows if not r["met"]]
    lit = any(r["lighting"] != "sky" for r in failing)
    lamps = "fewer or lower lamps in --conditions" if lit else ""
    if failing and all(r["tilt_deg"] for r in failing):
        tilt = max(float(r["tilt_deg"]) for r in failing)
        bend = plane_deviation.bend_modules(tilt)
        why = (f"every failing view is off axis, where the code bends {bend:.1f} modules seen {tilt:g} degrees "
               f"off axis (decoders read about {MAX_BEND_MODULES:g})")
        helps = ["a smaller code (--module-size, or a lower version)", "a flatter region (--at)"]
        return f"{why}; what helps: {', '.join(helps + ([lamps] if lamps else []))}"
    helps = ["deeper pockets: a thicker region", "smaller modules (--module-size) or a lower version"]
    return "what helps: " + ", ".join(([lamps] if lamps else []) + helps)


def _explain_not_met(command: str, result, check: _FinalCheck, rooms: _RoomCheck | None) -> None:
    """One line on stderr when the target was not met: which views fail and what helps."""
    if rooms is not None and not rooms.met:
        failing = [f"{r['lighting']}/{r['camera']}" + (f" tilt {r['tilt_deg']:g}" if r["tilt_deg"] else "")
                   for r in rooms.rows if not r["met"]]
        sys.stderr.write(
            f"{command}: the {result.target.name} target was not met: {len(failing)} of {len(rooms.rows)} views of "
            f"{result.conditions.name} do not read on path renders ({'; '.join(failing[:6])}"
            f"{' ...' if len(failing) > 6 else ''}); {views_advice(rooms.rows, result.plane_deviation)}\n")
    elif rooms is None and not result.meets_target:
        sys.stderr.write(f"{command}: the target was not met: " + "; ".join(result.advice()) + "\n")
    elif rooms is None and not any(check.read.values()):
        sys.stderr.write(f"{command}: no decoder read the path render\n")


def run(args: argparse.Namespace) -> int:
    from sim.errors import ShadowQRError
    from sim.files import OutputSet
    from carve.mesh import load_mesh, mesh_repairs, units_note
    from protocols.progress import StageBar

    t0 = time.perf_counter()
    # refuses an input as an output
    files = OutputSet(args.out, OUTPUTS, marker=MARKER, inputs=input_files(args.mesh, args.conditions))
    job = prepare(args, mesh=args.mesh, at=args.at, direction=args.direction, up=args.up)
    with StageBar(progress_stages(job), enabled=not job.json) as bar:
        bar.stage("load")
        t = time.perf_counter()
        mesh = load_mesh(args.mesh, scale=args.scale)
        timings = {"load": time.perf_counter() - t}
        for note in mesh_repairs(mesh):
            sys.stderr.write(f"shadowqr carve: note: {Path(args.mesh).name}: {note}\n")
        units = units_note(mesh, Path(args.mesh).name)  # a file not in mm is said with what it causes
        try:
            with files:
                code = carve_into(files, mesh, job, bar, t0=t0, timings=timings)
        except ShadowQRError as exc:
            if units is None:
                raise
            raise type(exc)(f"{exc} (note: {units})") from None
    if units is not None:
        sys.stderr.write(f"shadowqr carve: note: {units}\n")
    return code
