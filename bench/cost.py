"""What a carve costs against the rays it casts: wall and CPU time, rays, raw Embree's time for them.

``measure(func)`` runs ``func`` and reads the process-wide :func:`sim.rays.ray_tally`
before and after; :func:`raw_embree_seconds` then times raw embreex on rays of the
same kind on the carved mesh (AO rays from the code's samples, split over the same
thread pool), in the same run, and extrapolates to the rays the carve cast. The ratio
``wall / raw`` says how far a carve is from the cost of its rays; it is robust to the
load of other work on the machine, which slows both alike.

``profile(func)`` does the same under cProfile and prints the functions where the
time went.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from dataclasses import dataclass

import numpy as np

from carve.depth import _hit_samples
from sim.hemisphere import cosine_directions
from sim.irradiance import _first_rays
from sim.rays import _slices, engine_for, parallel_map, ray_tally

__all__ = ["Cost", "measure", "profile", "raw_embree_seconds", "RAW_RAYS_PER_POINT", "RAW_REPEATS"]

#: AO directions a sample point in the raw-Embree reference pass.
RAW_RAYS_PER_POINT = 64
#: The raw reference is the best of this many passes.
RAW_REPEATS = 3
#: Functions listed by :func:`profile`.
PROFILE_TOP = 25


@dataclass(frozen=True)
class Cost:
    """Wall and CPU seconds of one piece of work and the Embree rays it cast (``path_*``: those of
    :func:`sim.path.path_light_fields` on Mitsuba's ray tracer; Mitsuba's own ``path`` renders
    are not counted)."""

    wall_s: float
    cpu_s: float
    occluded: int
    intersect: int
    path_intersect: int = 0
    path_occluded: int = 0

    @property
    def path(self) -> int:
        return self.path_intersect + self.path_occluded

    @property
    def rays(self) -> int:
        return self.occluded + self.intersect + self.path


def measure(func):
    """``(func(), Cost)``: ``func`` run once, timed, its rays counted."""
    before = ray_tally().snapshot()
    t, c = time.perf_counter(), time.process_time()
    out = func()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    after = ray_tally().snapshot()
    return out, Cost(wall, cpu, *(after[k] - before[k] for k in ("occluded", "intersect", "path_intersect",
                                                                 "path_occluded")))


def profile(func, top: int = PROFILE_TOP):
    """:func:`measure` under cProfile: ``(func(), Cost, text)``, ``text`` the ``top``
    functions by cumulative and by own time (printed by the caller: ``func`` may own stdout)."""
    prof = cProfile.Profile()
    out, cost = measure(lambda: prof.runcall(func))
    text = []
    for key in ("cumulative", "tottime"):
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).strip_dirs().sort_stats(key).print_stats(top)
        lines = buf.getvalue().splitlines()
        start = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls")), 0)
        text.append(f"  top {top} by {key} time:")
        text.extend("    " + ln for ln in lines[start:] if ln.strip())
    return out, cost, "\n".join(text)


def raw_embree_seconds(mesh, surface, cost: Cost) -> float:
    """Seconds raw embreex needs for ``cost``'s rays on ``mesh``, measured now.

    The reference rays are AO rays (:data:`RAW_RAYS_PER_POINT` a sample) from the
    samples of ``surface`` where they meet ``mesh`` (the carved one), prepared in
    advance and traced by ``scene.run`` over contiguous slices on the library's thread
    pool: once as OCCLUDED queries and once as intersections, each the best of
    :data:`RAW_REPEATS`; the carve's occlusion and intersection rays are priced at
    those rates, and so are its path renders' (their shadow rays as occlusion queries, their
    camera and bounce rays as intersections).
    """
    engine = engine_for(mesh)
    points, normals = _hit_samples(mesh, surface)
    o32, d32 = _first_rays(engine, points, normals, cosine_directions(RAW_RAYS_PER_POINT, 0).astype(np.float32))
    parts = _slices(len(o32), engine.threads)

    def best(call) -> float:
        times = []
        for _ in range(RAW_REPEATS):
            t = time.perf_counter()
            parallel_map(lambda s: call(o32[s], d32[s]), parts, engine.threads)
            times.append(time.perf_counter() - t)
        return min(times) / len(o32)

    per_occluded = best(lambda o, d: engine.scene.run(o, d, query="OCCLUDED"))
    per_intersect = best(lambda o, d: engine.scene.run(o, d, output=1))
    occluded, intersect = cost.occluded + cost.path_occluded, cost.intersect + cost.path_intersect
    return occluded * per_occluded + intersect * per_intersect


def cost_line(label: str, cost: Cost, raw_s: float, extra: str = "") -> str:
    """One printed row: wall, CPU, rays, raw Embree seconds and wall / raw."""
    ratio = cost.wall_s / raw_s if raw_s > 0 else float("inf")
    return (f"{label:28s} wall {cost.wall_s:6.1f} s  cpu {cost.cpu_s:6.1f} s  rays {cost.rays / 1e6:7.2f} M "
            f"(occluded {cost.occluded / 1e6:.2f} M, intersect {cost.intersect / 1e6:.2f} M, "
            f"path {cost.path / 1e6:.2f} M)  "
            f"raw embree {raw_s:5.2f} s  wall/raw {ratio:5.1f}{extra}")
