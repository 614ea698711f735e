"""Ray throughput of ambient occlusion and bounced irradiance against raw Embree.

A Version-4-sized plate (33 x 33 modules of 1.2 mm, 4-module quiet zone) with a
seeded random black pattern carved 1 mm deep; 5 x 5 samples a module (27,225
points). Each row times the library call and raw embreex on the *same* rays in the
same run, and prints rays per second and their ratio:

- ``ao``: :func:`sim.ambient_occlusion` (ray generation included) against one
  single-threaded ``scene.run(..., query="OCCLUDED")`` over its prepared rays;
- ``bounces``: :func:`sim.irradiance` (all its bounces) against single-threaded
  ``scene.run(..., output=1)`` intersection calls over the batches it traced
  (recorded in an untimed pass).

Each figure is the best of ``REPEATS`` passes. A second ratio, against the same
raw calls split over the thread pool by hand, shows the library's own overhead.

Run ``python -m bench.bench_rays`` (``--full`` for 256 paths a point in the bounce
row) or ``python -m bench``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from carve.pockets import Pocket, pocketed_plate
from sim import ambient_occlusion, irradiance
from sim.hemisphere import cosine_directions
from sim.irradiance import _first_rays
from sim.rays import _slices, default_threads, engine_for, parallel_map

__all__ = ["BenchRow", "run", "carved_plate"]

MODULES = 33  # Version 4
QUIET = 4
MODULE_MM = 1.2
SAMPLES = 5  # per module and axis: 33 * 33 * 25 = 27,225 points
DEPTH_MM = 1.0
THICKNESS_MM = 3.0
BLACK_FRACTION = 0.5
SEED = 0
AO_RAYS = 256
BOUNCE_RAYS_FAST = 64
BOUNCE_RAYS_FULL = 256
ALBEDO = 0.87
REPEATS = 3


@dataclass(frozen=True)
class BenchRow:
    """One workload: rays traced and throughput of the library and of raw Embree."""

    name: str
    points: int
    rays: int
    seconds: float
    rays_per_s: float
    raw_rays_per_s: float  # embreex, one thread, one call per batch
    ratio: float  # rays_per_s / raw_rays_per_s
    raw_threaded_rays_per_s: float  # embreex over the same thread pool, same slices
    ratio_threaded: float


def carved_plate(seed: int = SEED):
    """The bench plate and its sample points (up normals): (mesh, (n, 3) points, (n, 3) normals)."""
    rng = np.random.default_rng(seed)
    black = rng.random((MODULES, MODULES)) < BLACK_FRACTION
    size = (MODULES + 2 * QUIET) * MODULE_MM
    pockets = []
    for r in range(MODULES):
        # merge runs of black modules in a row into one pocket: fewer boxes, same geometry
        c = 0
        while c < MODULES:
            if black[r, c]:
                start = c
                while c < MODULES and black[r, c]:
                    c += 1
                pockets.append(
                    Pocket((QUIET + start) * MODULE_MM, (QUIET + r) * MODULE_MM, (c - start) * MODULE_MM, MODULE_MM, DEPTH_MM)
                )
            c += 1
    mesh = pocketed_plate(size, size, THICKNESS_MM, pockets)
    offsets = (np.arange(SAMPLES) + 0.5) / SAMPLES
    u = (QUIET + np.arange(MODULES)[:, None] + offsets[None, :]).ravel() * MODULE_MM
    x, y = np.meshgrid(u, u)
    rows, cols = (y / MODULE_MM - QUIET).astype(int), (x / MODULE_MM - QUIET).astype(int)
    z = np.where(black[rows, cols], THICKNESS_MM - DEPTH_MM, THICKNESS_MM)
    points = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    return mesh, points, normals


def _best(funcs, repeats: int) -> list[float]:
    """Best time of each function over ``repeats`` rounds, run interleaved.

    Interleaving keeps a burst of load from other processes on a shared machine
    from landing on one side of a ratio only.
    """
    best = [np.inf] * len(funcs)
    for _ in range(repeats):
        for i, func in enumerate(funcs):
            t0 = time.perf_counter()
            func()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def _raw_threaded(run_one, batches, threads):
    """Raw calls on contiguous slices of each batch, over the shared pool."""
    for o, d in batches:
        parallel_map(lambda s: run_one(o[s], d[s]), _slices(len(o), threads), threads)


def _ao_row(mesh, points, normals, repeats: int) -> BenchRow:
    engine = engine_for(mesh)
    local32 = cosine_directions(AO_RAYS, SEED).astype(np.float32)
    o, d = _first_rays(engine, points, normals, local32)
    scene = engine.scene
    ambient_occlusion(mesh, points, normals, n_rays=AO_RAYS)  # warm caches
    occ = lambda a, b: scene.run(a, b, query="OCCLUDED")  # noqa: E731
    t_lib, t_raw, t_thr = _best(
        [
            lambda: ambient_occlusion(mesh, points, normals, n_rays=AO_RAYS),
            lambda: scene.run(o, d, query="OCCLUDED"),
            lambda: _raw_threaded(occ, [(o, d)], engine.threads),
        ],
        repeats,
    )
    return _row("ao", len(points), len(o), t_lib, t_raw, t_thr)


def _bounce_row(mesh, points, normals, n_rays: int, repeats: int) -> BenchRow:
    engine = engine_for(mesh)
    batches: list[tuple[np.ndarray, np.ndarray]] = []
    original = engine.intersect_block

    def recording(o32, d32, tmax32=None):
        batches.append((o32.copy(), d32.copy()))
        return original(o32, d32, tmax32)

    engine.intersect_block = recording  # one untimed pass records the rays traced
    try:
        irradiance(mesh, points, normals, albedo=ALBEDO, bounces=None, n_rays=n_rays)
    finally:
        del engine.intersect_block
    scene = engine.scene
    rays = sum(len(o) for o, _ in batches)
    hit = lambda a, b: scene.run(a, b, output=1)  # noqa: E731
    t_lib, t_raw, t_thr = _best(
        [
            lambda: irradiance(mesh, points, normals, albedo=ALBEDO, bounces=None, n_rays=n_rays),
            lambda: [scene.run(o, d, output=1) for o, d in batches],
            lambda: _raw_threaded(hit, batches, engine.threads),
        ],
        repeats,
    )
    return _row(f"bounces=None a={ALBEDO} ({n_rays}/pt)", len(points), rays, t_lib, t_raw, t_thr)


def _row(name, points, rays, t_lib, t_raw, t_thr) -> BenchRow:
    return BenchRow(
        name=name,
        points=points,
        rays=rays,
        seconds=t_lib,
        rays_per_s=rays / t_lib,
        raw_rays_per_s=rays / t_raw,
        ratio=t_raw / t_lib,
        raw_threaded_rays_per_s=rays / t_thr,
        ratio_threaded=t_thr / t_lib,
    )


def run(full: bool = False, repeats: int = REPEATS) -> list[BenchRow]:
    """Time AO and converged bounces on the bench plate and print a table.

    Parameters
    ----------
    full : bool
        256 paths a point in the bounce row (default 64, to stay fast).
    repeats : int
        Passes per timing; the best is kept.

    Returns
    -------
    list of BenchRow
    """
    mesh, points, normals = carved_plate()
    rows = [
        _ao_row(mesh, points, normals, repeats),
        _bounce_row(mesh, points, normals, BOUNCE_RAYS_FULL if full else BOUNCE_RAYS_FAST, repeats),
    ]
    _print(rows, len(mesh.faces))
    return rows


def _print(rows: list[BenchRow], faces: int) -> None:
    print(f"bench_rays: {rows[0].points} points on a V4 plate ({faces} triangles), {default_threads()} threads")
    header = (
        f"{'workload':<30} {'rays':>10} {'s':>7} {'Mrays/s':>8} {'raw 1t':>8} {'x raw':>6} "
        f"{'raw pool':>9} {'x pool':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r.name:<30} {r.rays:>10,} {r.seconds:>7.3f} {r.rays_per_s / 1e6:>8.2f} "
            f"{r.raw_rays_per_s / 1e6:>8.2f} {r.ratio:>6.2f} {r.raw_threaded_rays_per_s / 1e6:>9.2f} "
            f"{r.ratio_threaded:>7.2f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_rays", description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="256 paths a point in the bounce row")
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args(argv)
    run(full=args.full, repeats=args.repeats)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
