"""Run time of a decode-rate study: in this process, on a local process pool, on Dask.

Run ``python -m bench.bench_study [--full]`` (or ``run()`` from ``bench/__main__.py``).
Workload: a carved flat plate (Version 2, 1.2 mm modules, 3 mm pockets), ao engine,
tilt 0-50 degrees x ambient / directional light x trials, three decoders and the
validator. The same protocol runs three times into fresh folders: serially
(``workers=1``, the baseline), on a local pool of 2 processes, and through a Dask
``LocalCluster`` of 2 worker processes (``dask_address``); the table gives each run's
wall time, its ratio to the serial run, and whether its trial rows equal the serial
run's (seeded trials: they must). Pools pay their start-up (spawned interpreters
importing embree, OpenCV, Mitsuba's Python side) inside the timed run, as a user does.
"""

from __future__ import annotations

import csv
import sys
import tempfile
import time
from pathlib import Path

from protocols.study import parse_protocol, run_study

__all__ = ["protocol", "run"]

DECODERS = ["zxing-cpp", "zbar", "opencv"]
#: Trials per cell of the default run and of ``--full``.
TRIALS, FULL_TRIALS = 2, 10
POOL_WORKERS = 2


def protocol(trials: int = TRIALS):
    """The benchmark's protocol: 6 tilts x 2 lights x ``trials``."""
    return parse_protocol({
        "study": {"name": "bench-study", "trials": trials, "seed": 1, "decoders": DECODERS, "validator": True},
        "source": {"kind": "render", "engine": "ao", "n_rays": 16, "supersample": 1,
                   "plate": {"payload": "SHADOWQR-BENCH", "version": 2, "depth_mm": 3.0, "module_mm": 1.2}},
        "factors": {"tilt_deg": [0, 10, 20, 30, 40, 50], "light_irradiance": [0.0, 1.0], "light_elevation_deg": [35]},
    })


def _rows(path: str) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(fh)]


def run(full: bool = False) -> list[dict]:
    """Time the three runs and print the table; return its rows."""
    from distributed import LocalCluster

    proto = protocol(FULL_TRIALS if full else TRIALS)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        serial = run_study(proto, Path(tmp) / "serial", workers=1, progress=False)
        base = time.perf_counter() - t0
        reference = _rows(serial.trials_csv)
        out.append({"runner": "serial (workers=1)", "trials": serial.n_trials, "s": base, "ratio": 1.0, "same": True})

        t0 = time.perf_counter()
        pooled = run_study(proto, Path(tmp) / "pool", workers=POOL_WORKERS, progress=False)
        s = time.perf_counter() - t0
        out.append({"runner": f"process pool (workers={POOL_WORKERS})", "trials": pooled.n_trials, "s": s,
                    "ratio": s / base, "same": _rows(pooled.trials_csv) == reference})

        t0 = time.perf_counter()
        with LocalCluster(n_workers=POOL_WORKERS, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            dasked = run_study(proto, Path(tmp) / "dask", dask_address=cluster.scheduler_address, progress=False)
        s = time.perf_counter() - t0
        out.append({"runner": f"dask LocalCluster ({POOL_WORKERS} workers, cluster start included)",
                    "trials": dasked.n_trials, "s": s, "ratio": s / base, "same": _rows(dasked.trials_csv) == reference})
        rates = {r["decoder"]: r["rate"] for r in serial.summary if r["factor"] == "all"}
    print("| runner | trials | s | x serial | rows equal serial |")
    print("|---|---:|---:|---:|---|")
    for r in out:
        print(f"| {r['runner']} | {r['trials']} | {r['s']:.1f} | {r['ratio']:.2f} | {r['same']} |")
    print("success rates (serial run): " + ", ".join(f"{k} {v:.2f}" for k, v in rates.items()))
    return out


if __name__ == "__main__":  # pragma: no cover
    run(full="--full" in sys.argv[1:])
