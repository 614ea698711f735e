"""The price of reading in a room: depth against views read, paper / iso-c / room, three shapes.

``python -m bench.bench_room --full`` carves the bench's Version-4 code (level M, 1.2 mm
modules, ``lambertian-0.87``: the physics of the path renders, as issue 12 measured) into

- ``bunny``: the Stanford bunny at 150 mm, the region ``shadowqr carve`` chooses without
  ``--at`` under the ``room`` conditions (:func:`protocols.commands.carve.auto_placement`);
- ``demo``: the demo's block with its gently curved top (:func:`protocols.commands.demo.demo_shape`),
  code at the top's apex;
- ``plate``: a flat 60 x 60 x 10 mm plate, code in its middle;

for each of the ``paper``, ``iso-c`` and ``room`` targets (``room`` with its sloped floors,
``room-flat`` the same target with the paper's flat floors), and checks every carve on path
renders of every view of the built-in ``room`` panel (:func:`protocols.report.conditions_check`;
the room carves also go through :func:`protocols.report.confirm_on_path`, as ``shadowqr
carve`` runs them). Printed per carve: black-area and code-area mean depth, views read
(the panel's requirement: 3 of 5 decoders, zxing-cpp among them), frames read (each view
also photographed from 3, 6 and 9% farther, :data:`protocols.report.FRAME_SCALES`: how firmly
it reads), views read by each decoder, and wall time (carve, and for room its path
confirmation). ``--plot FILE`` draws
black-area mean depth against views read, one curve per shape. ``--diagnose`` says, for each
view a room carve does not read, which part of the code the decoders miss
(:func:`diagnose`).

Without ``--full`` (``python -m bench``): the plate only, with a Version-1 code, 3 x 3
samples and 32 rays (a minute or two).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

__all__ = ["SHAPES", "TARGETS", "run", "plot"]

SHAPES = ("bunny", "demo", "plate")
TARGETS = ("paper", "iso-c", "room", "room-flat")
#: Bench rows that are a target carved with other floors than its own: (target, floors).
VARIANTS = {"room-flat": ("room", "flat")}
MATERIAL = "lambertian-0.87"
PLATE_MM = (60.0, 60.0, 10.0)
#: The fast default: the plate, a Version-1 code, small sampling.
QUICK = dict(version=1, n_rays=32, samples=3, payload="shadowqr")


def _shape(name: str, modules: int, module_mm: float, samples: int):
    """(mesh, placement, where) of a bench shape."""
    from bench.bench_carve import bunny
    from carve.conditions import ROOM
    from carve.pockets import pocketed_plate
    from carve.placement import placement_for
    from protocols.commands.carve import auto_placement
    from protocols.commands.demo import demo_shape

    if name == "bunny":
        mesh = bunny()
        placement, where = auto_placement(mesh, modules, module_size=module_mm, samples=samples, conditions=ROOM)
        return mesh, placement, where
    if name == "demo":
        mesh = demo_shape()
        top = float(np.asarray(mesh.bounds)[1, 2])
        return mesh, placement_for(mesh, (0.0, 0.0, top), module_size=module_mm, samples=samples), "apex of the top"
    w, h, t = PLATE_MM
    mesh = pocketed_plate(w, h, t)
    return mesh, placement_for(mesh, (w / 2, h / 2, t), module_size=module_mm, samples=samples), "middle"


#: ``--px-scan``: the raw camera of ``room`` at these pixels a module, sky alone, straight on,
#: photographed with this many noise seeds each.
SCAN_PX = tuple(np.arange(7.0, 14.01, 0.5))
SCAN_SEEDS = 3


#: ``--other``: lamps of ``room``'s kind at other elevations and azimuths (elevation, azimuth;
#: a third of the sky each), and cameras and a view of its kinds with other numbers.
OTHER_LAMPS = ((35.0, 20.0), (50.0, 170.0), (65.0, 280.0), (80.0, 60.0), (40.0, 225.0))


def other_panel(raw_px: float = 8.0):
    """A panel of ``room``'s kinds that the carve is not tuned to: the sky and
    :data:`OTHER_LAMPS`; a raw sensor at ``raw_px`` pixels a module (blur 0.45 px, noise 0.014)
    and a phone camera at 8 px (blur 0.9 px, noise 0.008, JPEG 80); straight on and 8 degrees
    off axis at azimuth 150; ``room``'s decoders."""
    from carve.conditions import DEFAULT_DECODERS, Conditions
    from sim.conditions import CameraModel, Lamp, Lighting, View

    lamps = tuple(Lighting(f"lamp-{e:g}-{a:g}", lamps=(Lamp(e, a, 0.3),)) for e, a in OTHER_LAMPS)
    return Conditions(
        name="other", description="lamps, cameras and a view of room's kinds, with other numbers",
        lightings=(Lighting("sky"),) + lamps,
        cameras=(CameraModel("raw", px_per_module=float(raw_px), blur_sigma_px=0.45, noise_sigma=0.014, jpeg_quality=None),
                 CameraModel("phone8", px_per_module=8.0, blur_sigma_px=0.9, noise_sigma=0.008, jpeg_quality=80)),
        views=(View(0.0, 0.0), View(8.0, 150.0)), decoders=DEFAULT_DECODERS)


def px_scan(result, payload: str, px=SCAN_PX, seeds: int = SCAN_SEEDS) -> dict:
    """How many of ``seeds`` photographs zxing-cpp reads at each of ``px`` pixels a module: the
    carve's one path render under the sky, straight on, at the largest ``px``, photographed by
    ``room``'s raw camera moved nearer or farther (``{px: reads}``)."""
    import dataclasses

    from carve.carving import view_camera
    from carve.conditions import ROOM
    from carve.decoders import decode_all
    from carve.room import render_px
    from protocols.report import _path_fields
    from sim.conditions import photograph

    raw = next(c for c in ROOM.cameras if c.name == "raw")
    top = render_px(max(px))
    camera, _ = view_camera(result.placement, result.symbol.size, result.mesh, px_per_module=top)
    alpha, sky, _lamps = _path_fields(result, camera, np.zeros((0, 3)), sky_spp=32, lamp_spp=8, seed=0)
    gray = alpha * np.clip(result.material.gray(sky), 0.0, 1.0)
    reads = {}
    for p in px:
        cam = dataclasses.replace(raw, px_per_module=float(p))
        photos = (photograph(gray, cam, scale=p / top, seed=s) for s in range(seeds))
        reads[float(p)] = sum(decode_all(photo, ["zxing-cpp"])["zxing-cpp"].text == payload for photo in photos)
    return reads


#: ``--diagnose``: photographs a failing view is taken again in, at each of the check's scales
#: (:data:`protocols.report.FRAME_SCALES` and its own), with this many noise seeds each.
DIAGNOSE_SEEDS = 3
#: The parts of the code :func:`diagnose` makes uniform, one at a time.
DIAGNOSE_PARTS = ("finders", "timing", "alignment", "data", "all")


def _part_masks(version: int) -> dict:
    """(n, n) bool masks of :data:`DIAGNOSE_PARTS` (the finders with their separators)."""
    from carve.qr import function_pattern_mask
    from protocols.validate.grading import fixed_pattern_segments

    seg = fixed_pattern_segments(version)
    n = 4 * version + 17
    finders = np.zeros((n, n), dtype=bool)
    for name, mask in seg.items():
        if name.startswith("finder"):
            finders |= mask
    return {"finders": finders, "timing": seg["timing"], "alignment": seg.get("alignment", np.zeros((n, n), bool)),
            "data": ~function_pattern_mask(version), "all": np.ones((n, n), dtype=bool)}


def diagnose(mesh, result, views, payload: str, seed: int = 0) -> list[dict]:
    """What decides each view of a room carve's path check that did not read.

    The view is photographed again from the same path renders (the check's own, same seeds)
    in every frame of the check (its scales, :data:`DIAGNOSE_SEEDS` noise seeds each), as
    it is and with the black modules of one part of the code (:data:`DIAGNOSE_PARTS`: the
    finder patterns, the timing patterns, the alignment patterns, the data modules, all) at
    one gray, the median of the black modules' in that photograph: a part whose uniform
    copy reads where the view as carved does not is what the decoders miss. ``mesh`` is the
    uncarved mesh (which module each pixel looks into); ``views`` the check's rows.

    Returns
    -------
    list of dict
        One a failing view: ``view`` (lighting/camera/tilt), ``frames`` (of each), ``as_is``
        and one count per part of the frames that meet the panel's requirement.
    """
    from carve.carving import modules_seen
    from carve.room import case_index, conditions_illumination, read_case, render_px
    from protocols.report import FRAME_SCALES, path_view_fields
    from sim.conditions import exposed_irradiance, photograph

    panel = result.conditions
    cases = panel.cases()
    failing = [i for i, v in enumerate(views) if not v["met"]]
    illumination = conditions_illumination(result.placement, panel)
    px = render_px(panel.max_px_per_module)
    n = result.symbol.size
    black = np.asarray(result.matrix, dtype=bool)
    parts = _part_masks(result.symbol.version)
    # the views as conditions_check renders them, with its seeds
    fields = path_view_fields(result, seed=seed) if failing else {}
    seen = {}  # view -> (row, column) of the module each pixel sees on the uncarved mesh
    out = []
    for i in failing:
        case = cases[i]
        camera, (alpha, sky, lamps) = fields[case.view]
        if case.view not in seen:
            seen[case.view] = modules_seen(mesh, result.placement, camera, n)[1].reshape(*camera.shape, 2)
        rc = seen[case.view]
        j = case_index(panel, case)
        E = exposed_irradiance(sky, lamps[list(illumination.lamp_index[j])], case.lighting)
        gray = alpha * np.clip(result.material.gray(E), 0.0, 1.0)
        on = rc[..., 0] >= 0
        module_black = on & black[np.clip(rc[..., 0], 0, n - 1), np.clip(rc[..., 1], 0, n - 1)]
        level = float(np.median(gray[module_black]))
        scale = case.camera.px_per_module / px

        def frames(image):
            return sum(panel.decoders.met_by(name for name, ok in read_case(
                photograph(image, case.camera, scale=scale * f, seed=seed + 7 * i + 3 + 1000 * s), payload,
                panel).items() if ok) for f in (1.0, *FRAME_SCALES) for s in range(DIAGNOSE_SEEDS))

        row = {"view": f"{case.lighting.name}/{case.camera.name}/{case.view.tilt_deg:g}",
               "frames": (1 + len(FRAME_SCALES)) * DIAGNOSE_SEEDS, "as_is": frames(gray)}
        for name, part in parts.items():
            mask = module_black & part[np.clip(rc[..., 0], 0, n - 1), np.clip(rc[..., 1], 0, n - 1)]
            row[name] = frames(np.where(mask, level, gray))
        out.append(row)
    return out


def run(full: bool = False, shapes=None, targets=TARGETS, seed: int = 0, path_rounds: int | None = None,
        scan: bool = False, other: bool = False, other_px: float = 8.0, diagnosis: bool = False) -> list[dict]:
    """Print the table; return its rows (one dict a shape and target). ``path_rounds``: re-carves
    of the room target after its path check (default :data:`protocols.report.PATH_ROUNDS`);
    ``scan``: also :func:`px_scan` of every carve (its row's ``px_scan``); ``other``: also the
    path check under :func:`other_panel` with its raw camera at ``other_px`` (its row's
    ``other_views``, ``other_frames``); ``diagnosis``: also :func:`diagnose` of the room
    carves' failing views (its row's ``diagnosis``)."""
    import dataclasses

    from bench.bench_carve import ECC, MODULE_MM, PAYLOAD, VERSION
    from carve.carving import carve
    from carve.conditions import ROOM
    from carve.decoders import DECODERS
    from carve.settings import CarveSettings, SymbolSettings, TargetSettings
    from carve.qr import encode
    from protocols.report import PATH_ROUNDS, conditions_check, confirm_on_path

    cfg = dict(version=VERSION, n_rays=None, samples=5, payload=PAYLOAD) if full else QUICK
    shapes = shapes or (SHAPES if full else ("plate",))
    payload = cfg["payload"]
    modules = encode(payload, version=cfg["version"], ecc=ECC).size
    rows = []
    names = tuple(DECODERS)
    print(f"V{cfg['version']}-{ECC}, {MODULE_MM} mm modules, {MATERIAL}; views of {ROOM.name}: "
          f"{len(ROOM.cases())} ({ROOM.decoders.describe()})")
    print(f"{'shape':6s} {'target':9s} {'mean mm':>8s} {'code mm':>8s} {'views':>7s} {'frames':>7s} "
          + " ".join(f"{n[:8]:>8s}" for n in names) + f" {'carve s':>8s} {'check s':>8s}", flush=True)
    for shape in shapes:
        mesh, placement, where = _shape(shape, modules, MODULE_MM, cfg["samples"])
        print(f"  {shape}: {where}", flush=True)
        for label in targets:
            target, floors = VARIANTS.get(label, (label, None))
            settings = CarveSettings(symbol=SymbolSettings(version=cfg["version"], ecc=ECC),
                                     target=TargetSettings(target), material=MATERIAL, n_rays=cfg["n_rays"],
                                     seed=seed, floors=floors)
            t = time.perf_counter()
            result = carve(mesh, payload, placement, settings)
            carve_s = time.perf_counter() - t
            t = time.perf_counter()
            if target == "room":
                result, views, _photos, _fields = confirm_on_path(result, lambda extra, start: carve(
                    mesh, payload, placement, settings, extra_margins=extra, initial_depths=start), payload, seed=seed,
                    rounds=PATH_ROUNDS if path_rounds is None else path_rounds)
            else:
                views, _photos, _ = conditions_check(dataclasses.replace(result, conditions=ROOM), payload,
                                                     seed=seed, measure=False)
            check_s = time.perf_counter() - t
            read = sum(v["met"] for v in views)
            frames = f"{sum(v['frames_met'] for v in views)}/{sum(v['frames'] for v in views)}"
            if target == "room":
                print(f"    room: depth loop {result.timings_s.get('depths', 0):.1f} s, decode loop "
                      f"{result.timings_s.get('decode_loop', 0):.1f} s, predicted views read "
                      f"{sum(r.met for r in result.predicted_reads)}/{len(result.predicted_reads)}", flush=True)
            per = {n: sum(bool(v["decoded_by"].get(n)) for v in views) for n in names}
            row = dict(shape=shape, target=label, floors=result.floors, mean_depth_mm=result.mean_depth_mm,
                       mean_depth_code_mm=result.mean_depth_code_mm, views_read=read, views=len(views), frames_met=frames,
                       by_decoder=per, carve_s=carve_s, check_s=check_s, meets=result.meets_target)
            rows.append(row)
            print(f"{shape:6s} {label:9s} {row['mean_depth_mm']:8.2f} {row['mean_depth_code_mm']:8.2f} "
                  f"{read:3d}/{len(views):<3d} {frames:>7s} " + " ".join(f"{per[n]:8d}" for n in names)
                  + f" {carve_s:8.1f} {check_s:8.1f}", flush=True)
            if diagnosis and target == "room":
                row["diagnosis"] = diagnose(mesh, result, views, payload, seed=seed)
                for d in row["diagnosis"]:
                    print(f"    not read: {d['view']}: frames read of {d['frames']}, as carved {d['as_is']}; with uniform "
                          + ", ".join(f"{name} {d[name]}" for name in DIAGNOSE_PARTS), flush=True)
            if other:
                panel = other_panel(other_px)
                seen, _photos, _ = conditions_check(dataclasses.replace(result, conditions=panel), payload,
                                                    seed=seed, measure=False)
                row["other_views"] = f"{sum(v['met'] for v in seen)}/{len(seen)}"
                row["other_frames"] = f"{sum(v['frames_met'] for v in seen)}/{sum(v['frames'] for v in seen)}"
                failing = [f"{v['lighting']}/{v['camera']}/{v['tilt_deg']:g}" for v in seen if not v["met"]]
                print(f"    other panel: {row['other_views']} views, {row['other_frames']} frames"
                      + (f"; not read: {', '.join(failing)}" if failing else ""), flush=True)
            if scan:
                row["px_scan"] = px_scan(result, payload)
                print("    zxing-cpp, raw camera, sky, straight on (px a module: reads of "
                      f"{SCAN_SEEDS}): " + " ".join(f"{p:g}:{k}" for p, k in row["px_scan"].items()), flush=True)
    return rows


def plot(rows, path) -> Path:
    """Black-area mean depth against views read, one curve per shape (targets marked); PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the last row of a shape and target wins (a JSON-lines file may hold reruns)
    rows = list({(r["shape"], r["target"]): r for r in rows}.values())
    fig, ax = plt.subplots(figsize=(6, 4))
    for shape in dict.fromkeys(r["shape"] for r in rows):
        pts = sorted((r["mean_depth_mm"], r["views_read"], r["target"]) for r in rows if r["shape"] == shape)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=shape)
        for x, y, name in pts:
            ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    total = max(r["views"] for r in rows)
    ax.set_xlabel("mean depth of the black modules (mm)")
    ax.set_ylabel(f"views of room read (of {total})")
    ax.set_ylim(-0.5, total + 0.5)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("the price of robustness: depth against views read")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="Version 4 on the bunny, demo block and plate (long)")
    parser.add_argument("--shape", action="append", choices=SHAPES, help="shapes to run (repeatable)")
    parser.add_argument("--target", action="append", choices=TARGETS, help="targets to run (repeatable)")
    parser.add_argument("--plot", type=Path, default=None, help="write the depth-vs-views plot here (PNG)")
    parser.add_argument("--path-rounds", type=int, default=None, help="re-carves of room after its path check")
    parser.add_argument("--px-scan", action="store_true",
                        help="also zxing-cpp on the raw camera at 7-14 px a module (sky alone, straight on)")
    parser.add_argument("--other", action="store_true",
                        help="also check every carve under a panel of room's kinds with other numbers (other_panel)")
    parser.add_argument("--other-px", type=float, default=8.0,
                        help="pixels a module of the other panel's raw camera (default 8)")
    parser.add_argument("--diagnose", action="store_true",
                        help="also say what decides each view a room carve does not read: its photographs with "
                             "one part of the code (finders, timing, alignment, data) made uniform (diagnose)")
    parser.add_argument("--rows", type=Path, default=None,
                        help="append the rows to this JSON-lines file; the plot then draws every row in it "
                             "(so shapes and targets can run as separate commands)")
    args = parser.parse_args()
    table = run(full=args.full, shapes=args.shape, targets=tuple(args.target or TARGETS), path_rounds=args.path_rounds,
                scan=args.px_scan, other=args.other, other_px=args.other_px, diagnosis=args.diagnose)
    if args.rows is not None:
        import json

        with open(args.rows, "a", encoding="utf-8") as f:
            for row in table:
                f.write(json.dumps(row) + "\n")
        table = [json.loads(line) for line in args.rows.read_text(encoding="utf-8").splitlines() if line.strip()]
    if args.plot is not None and table:
        print(f"plot: {plot(table, args.plot)}")
