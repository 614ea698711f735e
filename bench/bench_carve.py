"""The paper's comparison on the Stanford bunny: uniform, uniform after module optimization, optimized.

``python -m bench.bench_carve`` (or ``python -m bench carve``): the bunny
(../shared/meshes/bunny.off, scaled to 150 mm long), a Version-4 code of 1.2 mm modules
(level M), 5 x 5 samples a module, 64 ray directions (96 with
``lambertian-0.87``: :func:`carve.depth.default_rays`), on two regions (:data:`REGIONS`):
``centre``, where the ray along -Z through the bounding-box centre meets the bunny (its
back, as the paper's; 9.7 mm off its best plane), looking against the surface normal
there, and ``flattest``, where ``shadowqr carve`` puts a code without ``--at``
(:func:`carve.region.find_region`, seed 0: the bunny's base, 4.9 mm off plane). The
default runs ``centre``; ``--full`` both, ``--region`` picks.
For each material, three carves meeting the same target:

- ``uniform``: the code as encoded, every black module at one depth, the shallowest
  uniform depth that meets the target (``CarveSettings(depth="shallowest")``:
  :func:`carve.depth.shallowest_uniform_depths`, to 0.05 mm);
- ``uniform+modules``: the same after module optimization (mask, padding, flips);
- ``optimized``: module optimization, then per-module depths (:func:`carve.depth.optimize_depths`).

The paper's numbers (mean depth, bunny): 8.16, 5.44 and 1.86 mm. ``mean_depth_mm`` averages
over the black modules' area, ``mean_depth_code_mm`` over the whole code (white modules 0).
Times are wall seconds on this machine (uniform rows: the whole search); the optimized row
adds the final ``path`` render (8 px a module, 32 spp, sRGB) and its decoding, as
``shadowqr carve`` runs them.

The default runs ``pla-white-measured`` with the ``paper`` target; ``--full`` adds
``lambertian-0.87`` (the physics of the path renders), whose optimized carve is then seen
from ``TILTS_DEG`` off ``d`` towards four azimuths, path-traced with converged bounces and
sensor noise of ``NOISE_SEEDS``, and decoded. Beside each view, the control: the same
modules printed in ink on the uncarved bunny, seen by the same camera
(:func:`carve.carving.printed_image`). Seen tilted, a code on a curved surface bends by its
relief off the best plane (:class:`carve.surface.PlaneDeviation`); what the printed control
does not decode fails on the geometry, whatever the pockets. ``--full`` also carves the same
code with the same material on a flat plate (``FLAT_PLATE_MM``), seen likewise.

Cost (:mod:`bench.cost`): every optimized carve also prints its wall and CPU time, the
Embree rays it cast, the time raw Embree needs for those rays (measured in the same run)
and the ratio. ``--cli`` runs the command line's bunny case (:data:`CLI_ARGS`: region
search, carve, path render, decode, files), ``--profile`` the same under cProfile with the
functions where the time goes; ``--scaling`` carves Version 2, 4, 7 and 10 on a flat plate
(:data:`SCALING_VERSIONS`) and prints the cost against the number of modules.
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import numpy as np

from bench.cost import cost_line, measure, profile, raw_embree_seconds
from carve.carving import carve
from carve.mesh import load_mesh
from carve.placement import placement_for
from carve.settings import DEPTH_SHALLOWEST, CarveSettings, SymbolSettings, TargetSettings

__all__ = ["BUNNY", "BUNNY_LENGTH_MM", "CLI_ARGS", "SCALING_VERSIONS", "bunny", "bunny_placement", "cli_case", "run",
           "scaling"]

BUNNY = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "bunny.off"
BUNNY_LENGTH_MM = 150.0
PAYLOAD = "https://example.org/shadowqr/carved-not-printed/v4"  # 50 bytes: Version 4 at M
#: The bench's carve: a Version-4 code at level M, the default module size and samples; the
#: other settings are the defaults of carve.settings.
SETTINGS = CarveSettings(symbol=SymbolSettings(version=4, ecc="M"))
VERSION, ECC = SETTINGS.symbol.version, SETTINGS.symbol.ecc
MODULE_MM = SETTINGS.placement.module_size
#: The final check's render (carve.settings.RenderSettings defaults: 8 px a module, 32 spp).
RENDER = SETTINGS.render
MATERIALS_DEFAULT = (("pla-white-measured", "paper"),)
MATERIALS_FULL = (("pla-white-measured", "paper"), ("lambertian-0.87", "paper"))
#: --full: the ideal matte carve is also rendered tilted towards AZIMUTHS_DEG, with sensor
#: noise (linear gray sigma) of NOISE_SEEDS.
TILTS_DEG = (0.0, 10.0, 20.0)
AZIMUTHS_DEG = (0.0, 90.0, 180.0, 270.0)
NOISE_SEEDS = (0, 1, 2)
#: Region search seed (:func:`carve.region.find_region`).
REGION_SEED = 0
#: The bench's regions (:func:`bunny_placement`): the paper-like one first.
REGIONS = ("centre", "flattest")
NOISE_SIGMA = 0.01
PAPER = {"uniform": 8.16, "uniform+modules": 5.44, "optimized": 1.86}
PAPER_MATERIAL = "pla-white-measured"
#: --cli / --profile: the command line's bunny case (its scale makes the bunny 150 mm long);
#: ``--material lambertian-0.87`` is added for that material.
CLI_ARGS = ("carve", str(BUNNY), "--scale", "961.5", "--data", PAYLOAD, "--target", "paper",
            "--qr-version", str(VERSION), "--json")
#: --scaling: versions carved on a flat plate (pla-white-measured, paper target), their margin
#: around the quiet zone (modules) and the plate's thickness (mm; at 10 mm the flat curve of
#: pla-white-measured wants deeper finder pockets than the plate allows).
SCALING_VERSIONS = (2, 4, 7, 10)
SCALING_MARGIN_MODULES = 4
SCALING_THICKNESS_MM = 30.0
#: --full: the flat control, a plate (width, height, thickness in mm) with the code in its middle.
FLAT_PLATE_MM = (60.0, 60.0, 10.0)


def bunny(path: Path = BUNNY):
    """The Stanford bunny scaled so that its longest side is ``BUNNY_LENGTH_MM``."""
    mesh = load_mesh(path)
    mesh.apply_scale(BUNNY_LENGTH_MM / float(np.ptp(mesh.bounds, axis=0).max()))
    return mesh


def bunny_placement(mesh, samples: int = SETTINGS.placement.samples, region: str = "centre"):
    """The bench's placement: ``'centre'`` (where the ray along -Z through the bounding-box
    centre meets the bunny, facing the surface: its back, as the paper's) or ``'flattest'``
    (:func:`carve.region.find_region`, as ``shadowqr carve`` without ``--at``)."""
    if region == "flattest":
        from carve.region import find_region

        return find_region(mesh, 4 * VERSION + 17, module_size=MODULE_MM, samples=samples, seed=REGION_SEED).placement
    from sim.rays import engine_for

    centre = np.asarray(mesh.bounds).mean(axis=0)
    hit = engine_for(mesh).first_hit((centre + (0, 0, 1000.0))[None], np.array([[0.0, 0.0, -1.0]]))
    return placement_for(mesh, hit.points[0], module_size=MODULE_MM, samples=samples)


def _readers(image_u8) -> list[str]:
    from carve.decoders import decode_all

    return [name for name, r in decode_all(image_u8).items() if r.text == PAYLOAD]


def _final_check(result, *, tilt_deg: float = 0.0, azimuth_deg: float = 0.0, noise_sigma: float = 0.0,
                 seed: int = 0):
    from protocols.report import final_render

    t = time.perf_counter()
    image, sc_path, rms = final_render(result, px_per_module=RENDER.px_per_module, spp=RENDER.spp, seed=seed, tilt_deg=tilt_deg,
                                       azimuth_deg=azimuth_deg, noise_sigma=noise_sigma)
    readers = _readers(image.to_uint8())
    return time.perf_counter() - t, sc_path, rms, readers


def _robustness(mesh, result) -> list[dict]:
    """Decoders that read tilted, noisy path renders of ``result``, beside the ink control
    (:func:`protocols.report.tilt_check`)."""
    from protocols.report import tilt_check

    rows = []
    for tilt in TILTS_DEG:
        azimuths = AZIMUTHS_DEG[:1] if tilt == 0 else AZIMUTHS_DEG
        by_seed = [tilt_check(mesh, result, tilt, payload=PAYLOAD, px_per_module=RENDER.px_per_module,
                              spp=RENDER.spp, seed=noise_seed,
                              azimuths_deg=azimuths, noise_sigma=NOISE_SIGMA) for noise_seed in NOISE_SEEDS]
        for k, azimuth in enumerate(azimuths):
            printed = sum(by_seed[0][k]["printed_decoded_by"].values())
            counts = [sum(views[k]["decoded_by"].values()) for views in by_seed]
            rows.append(dict(tilt=tilt, azimuth=azimuth, printed=printed, carved=counts))
            print(f"    tilt {tilt:4.0f} deg towards {azimuth:3.0f}: printed control {printed} decoders; "
                  f"carved, noise {NOISE_SIGMA:g} seeds {list(NOISE_SEEDS)}: {counts} decoders", flush=True)
    return rows


def _flat_control(material, target):
    """The flat plate (:data:`FLAT_PLATE_MM`) and the bench's code carved in it, optimized."""
    from carve.pockets import pocketed_plate

    w, h, t = FLAT_PLATE_MM
    plate = pocketed_plate(w, h, t)
    placement = placement_for(plate, (w / 2.0, h / 2.0, t), module_size=MODULE_MM)
    return plate, carve(plate, PAYLOAD, placement, _settings(material, target))


def _settings(material: str, target: str, **changes) -> CarveSettings:
    """:data:`SETTINGS` with ``material`` and ``target`` (and ``changes``)."""
    return SETTINGS.replace(material=material, target=TargetSettings(target), **changes)


def run(full: bool = False, regions: tuple[str, ...] | None = None) -> list[dict]:
    """Print the tables; return their rows (one dict a carve).

    ``regions``: of :data:`REGIONS`; default ``('centre',)``, with ``full`` both.
    """
    if not BUNNY.is_file():
        print(f"skipped: {BUNNY} is absent")
        return []
    from carve.surface import plane_deviation, project_grid

    mesh = bunny()
    regions = regions or (REGIONS if full else REGIONS[:1])
    rows = []

    def emit(row):
        rows.append(row)
        sp = "" if row["sc_path"] is None else f"{row['sc_path']:.3f}"
        rm = "" if row["rms"] is None else f"{row['rms']:.3f}"
        rd = "" if row["readers"] is None else (", ".join(row["readers"]) or "none")
        # the paper's numbers are for its white PLA
        paper = f"{PAPER[row['carve']]:.2f}" if row["material"] == PAPER_MATERIAL else ""
        print(f"{row['material']:20s} {row['carve']:16s} {str(row['meets']):>5s} {row['mean_depth_mm']:8.2f} "
              f"{row['mean_depth_code_mm']:8.2f} {paper:>6s} {row['sc']:7.3f} {sp:>7s} {rm:>6s} "
              f"{row['seconds']:6.1f}  {rd}", flush=True)

    for region in regions:
        placement = bunny_placement(mesh, region=region)
        dev = plane_deviation(project_grid(mesh, placement, 4 * VERSION + 17))
        print(f"\n{region} region: bunny {BUNNY_LENGTH_MM:g} mm long, {len(mesh.faces)} faces; code V{VERSION}-{ECC}, "
              f"{MODULE_MM} mm modules at {np.round(placement.point, 1).tolist()} looking along "
              f"{np.round(placement.d, 2).tolist()}; off its best plane along d: RMS {dev.rms_mm:.2f} mm, "
              f"peak-to-peak {dev.peak_mm:.2f} mm (bend seen {TILTS_DEG[-1]:g} deg off d: "
              f"{dev.bend_modules(TILTS_DEG[-1]):.1f} modules)")
        print(f"{'material':20s} {'carve':16s} {'met':>5s} {'mean mm':>8s} {'code mm':>8s} {'paper':>6s} "
              f"{'SC sim':>7s} {'SC path':>7s} {'RMS':>6s} {'s':>6s}  read by", flush=True)
        for material, target in MATERIALS_FULL if full else MATERIALS_DEFAULT:
            for name, optimize_modules in (("uniform", False), ("uniform+modules", True)):
                t = time.perf_counter()
                res = carve(mesh, PAYLOAD, placement, _settings(material, target, depth=DEPTH_SHALLOWEST,
                                                                optimize_modules=optimize_modules))
                emit(dict(region=region, material=material, target=target, carve=name, meets=res.meets_target,
                          mean_depth_mm=res.mean_depth_mm, mean_depth_code_mm=res.mean_depth_code_mm,
                          seconds=time.perf_counter() - t, sc=res.sc_simulated, readers=None, sc_path=None,
                          rms=None))
            res, cost = measure(lambda: carve(mesh, PAYLOAD, placement, _settings(material, target)))
            carve_s = cost.wall_s
            render_s, sc_path, rms, readers = _final_check(res)
            emit(dict(region=region, material=material, target=target, carve="optimized", meets=res.meets_target,
                      mean_depth_mm=res.mean_depth_mm, mean_depth_code_mm=res.mean_depth_code_mm,
                      seconds=carve_s + render_s, sc=res.sc_simulated, readers=readers, sc_path=sc_path, rms=rms))
            print(f"  optimized: depth loop {res.timings_s['depths']:.1f} s ({len(res.depth.iterations)} "
                  f"iterations), final render + decode {render_s:.1f} s", flush=True)
            if full and material == "lambertian-0.87":
                print("  robustness of the optimized carve (path renders, converged bounces):", flush=True)
                _robustness(mesh, res)
            print("  " + cost_line("optimized carve (no render)", cost, raw_embree_seconds(res.mesh, res.surface, cost)),
                  flush=True)
    if full:
        material, target = MATERIALS_FULL[-1]
        plate_mesh, plate = _flat_control(material, target)
        print(f"\nflat control, the same code with {material} on a {FLAT_PLATE_MM[0]:g} x {FLAT_PLATE_MM[1]:g} x "
              f"{FLAT_PLATE_MM[2]:g} mm plate: met {plate.meets_target}, mean {plate.mean_depth_mm:.2f} mm "
              f"(code area {plate.mean_depth_code_mm:.2f} mm), SC sim {plate.sc_simulated:.3f}", flush=True)
        _robustness(plate_mesh, plate)
    return rows


def cli_case(material: str = PAPER_MATERIAL, with_profile: bool = False, target: str = "paper") -> dict:
    """``shadowqr carve`` on the bunny (:data:`CLI_ARGS`, with ``target``) in this process: its
    cost line (everything included) and, ``with_profile``, where the time went. Returns the report."""
    import contextlib
    import json
    import tempfile

    from carve.placement import read_placement
    from carve.surface import project_grid
    from protocols.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        argv = [*CLI_ARGS, "--out", str(Path(tmp) / "out")]
        argv[argv.index("--target") + 1] = target
        if material != PAPER_MATERIAL:
            argv += ["--material", material]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code, cost, *text = (profile if with_profile else measure)(lambda: main(argv))
        report = json.loads(buf.getvalue())
        carved = load_mesh(Path(tmp) / "out" / "carved.stl")
        placement = read_placement(Path(tmp) / "out" / "placement.json")
        uncarved = load_mesh(BUNNY)
        uncarved.apply_scale(float(CLI_ARGS[CLI_ARGS.index("--scale") + 1]))
        raw = raw_embree_seconds(carved, project_grid(uncarved, placement, report["modules"]), cost)
    stages = ", ".join(f"{k} {v:.1f}" for k, v in report["timings_s"].items() if k != "total")
    read = sum(report["decoded_by"].values())
    views = report.get("conditions") or {}
    room = f", {views['views_read']} of {views['views']} views of {views['name']}" if views.get("views") else ""
    print(cost_line(f"cli bunny {material} {target}", cost, raw,
                    f"  exit {code}, {report['iterations']} iterations, mean {report['mean_depth_mm']:.2f} mm, "
                    f"read by {read} decoders{room}\n    stages (s): {stages}"), flush=True)
    if text:
        print(text[0], flush=True)
    return report


def scaling(versions=SCALING_VERSIONS) -> list[dict]:
    """Carve each version on a flat plate and print its cost against its number of modules."""
    from carve.pockets import pocketed_plate

    rows = []
    for version in versions:
        n = 4 * version + 17
        side = (n + 2 * 4 + 2 * SCALING_MARGIN_MODULES) * MODULE_MM
        plate = pocketed_plate(side, side, SCALING_THICKNESS_MM)
        placement = placement_for(plate, (side / 2.0, side / 2.0, SCALING_THICKNESS_MM), module_size=MODULE_MM)
        scaled = _settings(PAPER_MATERIAL, "paper", symbol=SymbolSettings(version=version, ecc=ECC))
        res, cost = measure(lambda: carve(plate, "shadowqr", placement, scaled))
        raw = raw_embree_seconds(res.mesh, res.surface, cost)
        rows.append(dict(version=version, modules=n * n, cost=cost, raw=raw, meets=res.meets_target))
        base = rows[0]
        per = (cost.wall_s / (n * n)) / (base["cost"].wall_s / base["modules"])
        print(cost_line(f"plate V{version} ({n}x{n})", cost, raw,
                        f"  met {res.meets_target}, {len(res.depth.iterations)} iterations, "
                        f"wall a module x{per:.2f} of V{versions[0]}'s"), flush=True)
    return rows


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also the ideal matte material (minutes)")
    parser.add_argument("--region", choices=(*REGIONS, "both"), default=None,
                        help="where the code goes (default: centre; with --full both)")
    parser.add_argument("--cli", action="store_true", help="only the command line's bunny case, its cost")
    parser.add_argument("--profile", action="store_true", help="the command line's bunny case under cProfile")
    parser.add_argument("--material", default=PAPER_MATERIAL, help="material of --cli / --profile")
    parser.add_argument("--target", default="paper", help="target of --cli / --profile (room: its path check too)")
    parser.add_argument("--scaling", action="store_true", help="only the cost of V2, V4, V7, V10 on a flat plate")
    parser.add_argument("--compare", action="store_true",
                        help="with --cli / --scaling: each case also without the loop's reuse of uncarved "
                             "samples (carve.depth.REUSE_UNCARVED), first, as the baseline of the same run")
    args = parser.parse_args()
    if args.cli or args.profile or args.scaling:
        import carve.depth as depth_module

        for reuse in ((False, True) if args.compare else (depth_module.REUSE_UNCARVED,)):
            depth_module.REUSE_UNCARVED = reuse
            if args.compare:
                print(f"-- carve.depth.REUSE_UNCARVED = {reuse}", flush=True)
            if args.cli or args.profile:
                cli_case(args.material, with_profile=args.profile, target=args.target)
            if args.scaling:
                scaling()
        raise SystemExit(0)
    run(full=args.full, regions={None: None, "both": REGIONS}.get(args.region, (args.region,)))
