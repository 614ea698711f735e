"""Run a decode-rate study from a TOML protocol: trials, CSV, plots and an HTML report.

Runs every trial of PROTOCOL not yet in DIR/trials.csv (re-running resumes the same
protocol), on a local process pool (--workers, default the CPU count) or on a Dask cluster
(--dask tcp://host:port), and writes DIR/trials.csv, DIR/summary.csv, DIR/plots/FACTOR.png,
DIR/study.json (the protocol as run, software versions, machine, times) and DIR/report.html.
PROTOCOL is a file, or the name of a shipped protocol: quick.toml (a first study in under a
minute) or paper_fig11.toml. Exit 0 when the study ran (success rates are results, not
failures).
"""

from __future__ import annotations

import argparse
import json
import sys

from protocols.commands.options import positive_int
from protocols.study import load_protocol, run_study, with_trials

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("protocol", metavar="PROTOCOL.toml",
                        help="study protocol (TOML): a file, or a shipped one by name (quick.toml, paper_fig11.toml)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed when it holds trials.csv)")
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help="Dask scheduler address, e.g. tcp://host:8786 (default: local processes)")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="local worker processes (default: the CPU count; 1 runs in this process)")
    parser.add_argument("--trials", type=positive_int, default=None, metavar="N",
                        help="trials per cell instead of the protocol's (rendered studies; default: the protocol's)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print a machine-readable summary")


def run(args: argparse.Namespace) -> int:
    protocol = load_protocol(args.protocol)
    if args.trials is not None:
        protocol = with_trials(protocol, args.trials)
    result = run_study(protocol, args.out, workers=args.workers, dask_address=args.dask,
                       progress=not args.no_progress)
    overall = [r for r in result.summary if r["factor"] == "all"]
    if args.json:
        sys.stdout.write(json.dumps({"out": result.out, "trials": result.n_trials, "run": result.n_run,
                                     "skipped": result.n_skipped, "seconds": round(result.seconds, 3),
                                     "report": result.report_html, "rates": overall}, indent=2) + "\n")
    else:
        sys.stdout.write(f"{protocol.name}: {result.n_trials} trials ({result.n_run} run, {result.n_skipped} "
                         f"already done) in {result.seconds:.1f} s; report {result.report_html}\n")
        for r in overall:
            sys.stdout.write(f"  {r['decoder']:<14} {r['correct']:>5}/{r['n']:<5} {r['rate']:.3f} "
                             f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]\n")
    return 0
