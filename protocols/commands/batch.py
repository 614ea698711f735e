"""Carve a production batch: one code per row of a payload CSV, resumable, on a pool or Dask.

``shadowqr batch PAYLOADS.csv --mesh MESH --placement placement.json --out DIR`` carves
every row's payload (CSV columns ``payload`` and optional ``id``) into MESH at the
placement, renders and validates each carve, and writes DIR/ID/{carved.stl, render.png,
validation.json, report.json} and DIR/summary.csv. Rows already done (their report.json
exists) are skipped. Exit 0 when every row met its target and decoded, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys

from carve.settings import DEPTH_SHALLOWEST
from protocols.batch import BATCH_FILES, RENDER_ENGINES, BatchSettings, read_payloads, run_batch
from protocols.commands.options import (
    add_check_render,
    add_profile,
    add_rays,
    add_seed,
    add_symbol,
    add_target,
    positive_int,
    positive_mm,
    scale_factor,
)

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("payloads", metavar="PAYLOADS.csv", help="CSV with a payload column (and an optional id)")
    parser.add_argument("--mesh", required=True, help="mesh to carve (STL, 3MF, OBJ, PLY, OFF), mm")
    parser.add_argument("--placement", required=True, help="placement.json (as `shadowqr carve` writes it)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed)")
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help="Dask scheduler address, e.g. tcp://host:8786 (default: local processes)")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="local worker processes (default: CPUs)")
    parser.add_argument("--scale", type=scale_factor, default=1.0, help="file units to mm (default 1)")
    add_profile(parser)
    add_target(parser)
    add_symbol(parser)
    parser.add_argument("--uniform", type=positive_mm(DEPTH_SHALLOWEST), default=None, metavar="MM|shallowest",
                        help="carve every black module this deep (mm), or the shallowest one depth that meets the "
                             "target (default: per-module depths)")
    add_rays(parser)
    parser.add_argument("--engine", choices=RENDER_ENGINES, default="path",
                        help="engine of the check render (default path)")
    add_check_render(parser)
    add_seed(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sim.files import check_not_input

    payloads = read_payloads(args.payloads)
    for name in BATCH_FILES:  # the payload list is never overwritten
        check_not_input(Path(args.out) / name, [args.payloads])
    settings = BatchSettings(mesh=args.mesh, placement=args.placement, scale=args.scale, profile=args.profile,
                             target=args.target, version=args.version, ecc=args.ecc, uniform=args.uniform,
                             n_rays=args.rays, engine=args.engine, spp=args.spp, px_per_module=args.px_per_module,
                             seed=args.seed)
    result = run_batch(payloads, settings, args.out, workers=args.workers, dask_address=args.dask,
                       progress=not args.no_progress)
    if args.json:
        sys.stdout.write(json.dumps({"out": result.out, "run": result.n_run, "skipped": result.n_skipped,
                                     "all_met": result.all_met, "rows": list(result.rows)}, indent=2) + "\n")
    else:
        for r in result.rows:
            state = r["status"] if r["status"] != "done" else (
                ("met" if str(r["meets_target"]).lower() == "true" else "target NOT met") + ", "
                + ("decoded" if str(r["decoded"]).lower() == "true" else "NOT decoded"))
            sys.stdout.write(f"{r['id']}: {state}" + (f" ({r['message']})" if r["message"] else "") + "\n")
        errors = sum(r["status"] == "error" for r in result.rows)
        failed = f", {errors} could not be carved (status error in the summary)" if errors else ""
        sys.stdout.write(f"{len(result.rows)} rows ({result.n_run} run now, {result.n_skipped} already done{failed}); "
                         f"summary {result.summary_csv}\n")
    return 0 if result.all_met else 1
