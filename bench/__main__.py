"""Run every benchmark module of this package and print their tables.

``python -m bench`` runs each ``bench/bench_*.py`` in name order by calling its
``run()`` with no arguments (fast defaults); ``python -m bench rays decoders`` runs
only the named ones (``bench_`` prefix optional); options after one name go to that
module's own command line (``python -m bench carve --profile``). A module that fails is reported
and the others still run; the exit code is 1 if any failed.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path

PREFIX = "bench_"


def bench_modules() -> list[str]:
    """Names of the benchmark modules in this package (``bench_*``), sorted."""
    here = Path(__file__).resolve().parent
    return sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith(PREFIX))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description="Run the shadowqr benchmarks.")
    parser.add_argument("names", nargs="*", help="modules to run (default: all), e.g. rays decoders")
    args, extra = parser.parse_known_args(argv)
    if extra:
        # options go to one module's own command line: python -m bench carve --profile
        if len(args.names) != 1:
            parser.error(f"options {' '.join(extra)} need exactly one benchmark name")
        import runpy

        name = args.names[0] if args.names[0].startswith(PREFIX) else PREFIX + args.names[0]
        if name not in bench_modules():
            parser.error(f"no benchmark {args.names[0]!r}; have {', '.join(bench_modules())}")
        sys.argv = [f"bench.{name}", *extra]
        try:
            runpy.run_module(f"bench.{name}", run_name="__main__")
        except SystemExit as done:
            return int(done.code or 0)
        return 0
    available = bench_modules()
    wanted = [n if n.startswith(PREFIX) else PREFIX + n for n in args.names] or available
    unknown = [n for n in wanted if n not in available]
    if unknown:
        print(f"unknown benchmark(s) {', '.join(unknown)}; choose from: {', '.join(available)}", file=sys.stderr)
        return 2
    failed = []
    for name in wanted:
        print(f"== {name}")
        t0 = time.perf_counter()
        try:
            importlib.import_module(f"bench.{name}").run()
        except Exception:  # a broken benchmark must not hide the others' figures
            traceback.print_exc()
            failed.append(name)
        print(f"== {name}: {time.perf_counter() - t0:.1f} s\n")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
