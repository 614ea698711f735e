"""Render times of both engines on a carved plate at 320 x 320 pixels.

Run ``python -m bench.bench_render`` (or ``run()`` from ``bench/__main__.py``). The plate
carries a 33 x 33 grid of 1.2 mm modules (a Version-4 code's size), about half of them
carved as pockets 1.0-2.0 mm deep (seeded), merged into blobs where they touch. Prints one
row per render setting: seconds (best of :data:`REPEATS`) and the ratio to the baseline,
the default ``ao`` render (pla-white-measured, AO, 2 x 2 supersampling, 64 rays) measured
in the same run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from carve.pockets import Pocket, pocketed_plate
from sim.camera import Camera
from sim.path import mitsuba_available
from sim.render import render

__all__ = ["BenchRow", "SETTINGS", "carved_plate", "run"]

#: Image size (pixels).
SIZE = (320, 320)
#: Module pitch (mm) and modules per side.
MODULE_MM, MODULES = 1.2, 33
#: Quiet zone around the modules, in modules.
QUIET = 2
#: Runs per setting; the best time counts (1: the converged ao render alone takes ~15 s on 2 cores).
REPEATS = 1
#: name -> render() keyword arguments; the first is the baseline.
SETTINGS = {
    "ao pla-white (AO) ss2 64 rays": dict(engine="ao"),
    "ao lambertian-0.87 3 bounces ss2 64 rays": dict(engine="ao", material="lambertian-0.87", bounces=3),
    "ao lambertian-0.87 converged ss2 64 rays": dict(engine="ao", material="lambertian-0.87"),
    "path lambertian-0.87 direct (max_depth 2) 64 spp": dict(engine="path", material="lambertian-0.87", bounces=0),
    "path lambertian-0.87 converged 32 spp": dict(engine="path", material="lambertian-0.87", spp=32),
    "path lambertian-0.87 converged 64 spp": dict(engine="path", material="lambertian-0.87", spp=64),
}


@dataclass(frozen=True)
class BenchRow:
    """One render setting."""

    name: str
    seconds: float
    ratio: float  # seconds / the baseline's
    mean_gray: float


def carved_plate(seed: int = 0):
    """A plate with a seeded 33 x 33 module pattern carved 1.0-2.0 mm deep.

    Built on the integer module grid and scaled to mm afterwards (float positions leave
    slivers in the boolean).
    """
    rng = np.random.default_rng(seed)
    side = MODULES + 2 * QUIET
    thickness = 3.0 / MODULE_MM
    pockets = [
        Pocket(QUIET + c, QUIET + r, 1, 1, float(rng.uniform(1.0, 2.0)) / MODULE_MM)
        for r in range(MODULES)
        for c in range(MODULES)
        if rng.random() < 0.5
    ]
    mesh = pocketed_plate(side, side, thickness, pockets)
    mesh.apply_scale(MODULE_MM)
    return mesh


def run(print_rows: bool = True) -> list[BenchRow]:
    """Time every setting of :data:`SETTINGS`; print and return the rows."""
    mesh = carved_plate()
    side = (MODULES + 2 * QUIET) * MODULE_MM
    camera = Camera.look_at((side / 2, side / 2, 10.0), (side / 2, side / 2, 3.0), width_mm=side, resolution=SIZE)
    have_path = mitsuba_available()
    render(mesh, camera, supersample=1, n_rays=1)  # build the ray engine outside the timings
    rows: list[BenchRow] = []
    base = None
    for name, kwargs in SETTINGS.items():
        if kwargs["engine"] == "path" and not have_path:
            if print_rows:
                print(f"{name:52s} skipped: Mitsuba is not installed")
            continue
        best, out = float("inf"), None
        for _ in range(REPEATS):
            t = time.perf_counter()
            out = render(mesh, camera, **kwargs)
            best = min(best, time.perf_counter() - t)
        base = best if base is None else base
        rows.append(BenchRow(name, best, best / base, float(out.gray.mean())))
    if print_rows:
        print(f"render of a carved plate ({len(mesh.faces)} triangles) at {SIZE[0]}x{SIZE[1]} px")
        print(f"{'setting':52s} {'s':>7s} {'ratio':>7s} {'mean gray':>9s}")
        for row in rows:
            print(f"{row.name:52s} {row.seconds:7.2f} {row.ratio:7.2f} {row.mean_gray:9.3f}")
    return rows


if __name__ == "__main__":  # pragma: no cover
    run()
