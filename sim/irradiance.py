"""Ambient occlusion and bounced irradiance at points of a mesh, relative to open sky.

The sky is uniform and white (radiance 1 in every direction), surfaces are
Lambertian with one albedo and two-sided. ``E`` is the irradiance relative to an
open flat surface under that sky: 1 there, less in pockets.

- :func:`ambient_occlusion`: cosine-weighted visibility of the sky,
  ``AO(p) = (1/pi) * integral over the hemisphere of (n . w) V(p, w) dw``.
- :func:`irradiance`: the same plus light reflected by the mesh itself (diffuse
  inter-reflection), traced as paths: each of the ``n_rays`` first-level directions
  of a point continues as one path; at each hit it leaves in a cosine-weighted
  direction about the face normal (normal + a fixed stratified uniform-sphere
  direction for that path and bounce); a path that reaches the sky after ``j``
  hits adds ``albedo ** j``. The paths of many points are traced together, one
  Embree batch per bounce for each block of ``RAYS_PER_TASK`` first-level rays,
  blocks spread over the threads.
- :func:`lamp_irradiance`: the same paths, plus the light of directional lamps: direct
  (a shadow ray a point and lamp) and, with inter-reflection, reflected at every path
  vertex that sees the lamp (next-event estimation).
- Both can continue fewer paths than they start (``bounce_rays``; the lamps on fewer
  again, ``lamp_rays``): every first ray still measures the sky's visibility, a window of
  the paths carries the bounced light, weighted to stand for all (:func:`_in_window`).

Both use fixed stratified direction sets per seed (see :mod:`sim.hemisphere`), so
the result is a smooth, repeatable function of the geometry. Embree works in
float32 (see :mod:`sim.rays`).

Normals given with the points must point out of the solid, towards the open side
(the caller's responsibility: a flipped normal sees the inside of the part, AO 0).
At hit points the face normal is flipped to face the incoming ray (two-sided).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from sim.errors import InputError
from sim.hemisphere import cosine_directions, sphere_directions, tangent_frames
from sim.rays import MIN_RAYS_PER_THREAD, RayEngine, engine_for, even_slices, parallel_map
from sim.checks import as_points, as_unit_vectors, check_mesh, check_positive_int, check_seed

__all__ = [
    "DEFAULT_N_RAYS",
    "DEFAULT_SEED",
    "CONVERGED_TOLERANCE",
    "CONVERGED_MAX_BOUNCES",
    "ROULETTE_FROM",
    "RAYS_PER_TASK",
    "TASKS_PER_THREAD",
    "ambient_occlusion",
    "irradiance",
    "lamp_irradiance",
    "converged_bounces",
]

#: First-level rays per point.
DEFAULT_N_RAYS = 256
#: Seed of the direction sets.
DEFAULT_SEED = 0
#: ``bounces=None`` traces until the light a path could still gather, ``albedo ** (j + 1)``,
#: is at most this (E units, absolute): the truncation bias is below it.
CONVERGED_TOLERANCE = 1e-3
#: Hard cap on the bounces of ``bounces=None`` (albedo near 1).
CONVERGED_MAX_BOUNCES = 1000
#: With ``roulette``, paths still inside the mesh after this many bounces go on with the
#: probability ``albedo`` and are no longer weakened by it (Russian roulette: the same mean,
#: some more noise); a path trapped in a deep pit then ends after ``1 / (1 - albedo)`` more
#: bounces on average (8 at 0.87) instead of all 49 of :func:`converged_bounces`.
ROULETTE_FROM = 3
#: Rays per work item handed to a thread (memory per item about 60 bytes a ray).
RAYS_PER_TASK = 1 << 18
#: A batch is split into at least this many work items a thread, of similar size, so that the
#: threads finish together (a point's paths bounce on for longer in a pocket than on the open
#: surface): the depth loop's traces of the bench's bunny (lambertian-0.87, 5,000-11,650 points
#: of 96 paths, 2 threads) take 3-12% less time than in items of ``RAYS_PER_TASK`` and a rest.
TASKS_PER_THREAD = 4


def _check_albedo(albedo) -> float:
    try:
        value = float(albedo)
    except (TypeError, ValueError):
        raise InputError(f"albedo must be a number in [0, 1], got {albedo!r}") from None
    if not 0.0 <= value <= 1.0:
        raise InputError(f"albedo must be in [0, 1] (fraction of light reflected), got {albedo!r}")
    return value


def _check_bounces(bounces) -> int | None:
    if bounces is None:
        return None
    if isinstance(bounces, bool) or not isinstance(bounces, (int, np.integer)) or bounces < 0:
        raise InputError(f"bounces must be None (converged) or an integer >= 0, got {bounces!r}")
    return int(bounces)


def _prepare(mesh, points, normals, n_rays, seed):
    check_mesh(mesh)
    pts = as_points(points, "points")
    nrm = as_unit_vectors(normals, len(pts), "normals")
    return pts, nrm, check_positive_int(n_rays, "n_rays"), check_seed(seed)


def _chunks(n_points: int, n_rays: int, threads: int = 1) -> list[slice]:
    """Work items of at most ``RAYS_PER_TASK`` first-level rays, of similar size, at least
    ``TASKS_PER_THREAD`` a thread where each still has ``MIN_RAYS_PER_THREAD`` rays."""
    parts = -(-n_points // max(1, RAYS_PER_TASK // n_rays))
    return even_slices(n_points, max(parts, min(TASKS_PER_THREAD * threads, n_points * n_rays // MIN_RAYS_PER_THREAD)))


def _first_rays(engine: RayEngine, pts, nrm, local32):
    """Origins (m*k, 3) float32 in the engine frame, directions (m*k, 3) float32."""
    k = len(local32)
    start = pts + engine.ray_offset(pts)[:, None] * nrm
    o32 = engine.local_origins(start)
    frames = tangent_frames(nrm).astype(np.float32)
    d32 = np.matmul(local32[None, :, :], frames).reshape(-1, 3)
    return np.repeat(o32, k, axis=0), np.ascontiguousarray(d32)


@lru_cache(maxsize=1024)
def _sphere_directions32(n_rays: int, seed: int, depth: int) -> np.ndarray:
    return np.ascontiguousarray(sphere_directions(n_rays, seed, depth), dtype=np.float32)


def converged_bounces(albedo: float, tolerance: float = CONVERGED_TOLERANCE) -> int:
    """Bounces that ``bounces=None`` traces at ``albedo``: least k with albedo**(k+1) <= tolerance.

    Capped at ``CONVERGED_MAX_BOUNCES``; 0 for albedo 0. At albedo 0.87: 49.
    """
    albedo = _check_albedo(albedo)
    if albedo <= tolerance:
        return 0
    if albedo >= 1.0:
        return CONVERGED_MAX_BOUNCES
    return int(min(CONVERGED_MAX_BOUNCES, max(0, math.ceil(math.log(tolerance) / math.log(albedo)) - 1)))


def ambient_occlusion(
    mesh,
    points,
    normals,
    n_rays: int = DEFAULT_N_RAYS,
    seed: int = DEFAULT_SEED,
    max_distance: float | None = None,
) -> np.ndarray:
    """Ambient occlusion: cosine-weighted sky visibility at each point.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The surface, mm.
    points : (n, 3) float, mm
        Points on the surface.
    normals : (n, 3) float
        Outward normals at the points (the caller orients them; normalised here).
    n_rays : int, >= 1
        Stratified directions per point; the Monte Carlo standard error is at most
        about ``0.5 / sqrt(n_rays)`` (stratification makes it smaller).
    seed : int, >= 0
        Chooses the fixed direction set.
    max_distance : float, mm, optional
        Only occluders nearer than this count (None: any distance).

    Returns
    -------
    (n,) float64 in [0, 1]
        1 on an open flat surface.
    """
    pts, nrm, n_rays, seed = _prepare(mesh, points, normals, n_rays, seed)
    if max_distance is not None and not (np.isfinite(max_distance) and max_distance > 0):
        raise InputError(f"max_distance must be > 0 mm or None, got {max_distance!r}")
    engine = engine_for(mesh)
    local32 = cosine_directions(n_rays, seed).astype(np.float32)

    def task(s: slice) -> np.ndarray:
        o32, d32 = _first_rays(engine, pts[s], nrm[s], local32)
        tmax = None if max_distance is None else np.full(len(o32), max_distance, dtype=np.float32)
        occ = engine.occluded_block(o32, d32, tmax)
        return 1.0 - occ.reshape(-1, n_rays).mean(axis=1)

    parts = parallel_map(task, _chunks(len(pts), n_rays, engine.threads), engine.threads)
    return np.concatenate(parts) if parts else np.zeros(0)


def irradiance(
    mesh,
    points,
    normals,
    *,
    albedo: float,
    bounces: int | None = None,
    n_rays: int = DEFAULT_N_RAYS,
    seed: int = DEFAULT_SEED,
    roulette: bool = False,
    point_ids: np.ndarray | None = None,
    bounce_rays: int | None = None,
) -> np.ndarray:
    """Irradiance relative to open sky, with diffuse inter-reflection on the mesh.

    Uniform white sky (radiance 1) all around; the mesh is Lambertian with ``albedo``
    and two-sided. ``bounces=0`` is :func:`ambient_occlusion` (identical values for the
    same ``n_rays`` and ``seed``); ``bounces=k`` follows up to k inter-reflections after
    the first hit (Mitsuba's path integrator with ``max_depth = k + 2``); ``None``
    follows :func:`converged_bounces` of them, which leaves a bias below
    ``CONVERGED_TOLERANCE`` (at albedo 0.87 eight bounces are still 0.02-0.06 short
    in deep pockets). More bounces never give less light.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The surface, mm.
    points : (n, 3) float, mm
    normals : (n, 3) float
        Outward normals at the points (the caller orients them).
    albedo : float in [0, 1]
        Diffuse reflectance of the surface.
    bounces : int >= 0 or None
    n_rays : int, >= 1
        Paths per point; the first segment of each is a fixed stratified direction.
    seed : int, >= 0
        Chooses the fixed direction sets of every bounce.
    roulette : bool
        End paths by Russian roulette after :data:`ROULETTE_FROM` bounces: the same mean,
        a little more noise, far fewer rays in deep pits.
    point_ids : (n,) int >= 0, optional
        Each point's id in the roulette's draws (default its index): a caller that traces
        a subset of its points passes their indices in the whole set, and gets the values
        a pass over the whole set would give them.
    bounce_rays : int >= 1, optional
        Paths a point that go on past their first hit, weighted ``n_rays / bounce_rays``:
        all ``n_rays`` first rays measure the sky's visibility, these paths the bounced
        light (:func:`_in_window`: the windows of successive points follow each other, so
        that a module's points together continue every direction). The same mean, more
        noise, far fewer rays in pockets. None: every path goes on.

    Returns
    -------
    (n,) float64, >= 0
        1 on an open flat surface; at most 1 anywhere for albedo < 1 (in the mean, with
        ``bounce_rays``).
    """
    pts, nrm, n_rays, seed = _prepare(mesh, points, normals, n_rays, seed)
    albedo = _check_albedo(albedo)
    bounces = _check_bounces(bounces)
    depth_max = converged_bounces(albedo) if bounces is None else bounces
    if depth_max == 0 or albedo == 0.0:
        return ambient_occlusion(mesh, pts, nrm, n_rays=n_rays, seed=seed)
    bounce_paths = None if bounce_rays is None else check_positive_int(bounce_rays, "bounce_rays")
    sky, _lamps = _trace(mesh, pts, nrm, albedo, depth_max, n_rays, seed, np.zeros((0, 3)), roulette, point_ids,
                         bounce_paths=bounce_paths)
    return sky


def _point_ids(point_ids, n: int) -> np.ndarray:
    ids = np.asarray(point_ids)
    if ids.shape != (n,) or not np.issubdtype(ids.dtype, np.integer) or (n and ids.min() < 0):
        raise InputError(f"point_ids must be {n} integers >= 0, one a point, got shape {ids.shape}")
    return ids.astype(np.int64)


def _in_window(ray: np.ndarray, point_id: np.ndarray, k: int, n_rays: int, within: int) -> np.ndarray:
    """Whether each path ``ray`` (of ``n_rays``) of its point is among the ``k`` that the point
    keeps of the ``within`` it continues (``within = n_rays``: of all of them).

    A window is a run of consecutive paths of the R2 set (itself stratified); the windows of
    successive points follow each other, so the points of a module, which share the direction
    set, together keep all of it and their mean averages out what one window misses."""
    outer = (ray - point_id * within) % n_rays  # place in the point's continued window
    # the inner window moves on once the outer ones have come round (n_rays // within points)
    return (outer < within) & ((outer - (point_id // max(1, n_rays // within)) * k) % within < k)


def _survives(path_id: np.ndarray, depth: int, seed: int, p: float) -> np.ndarray:
    """Which paths go on at ``depth`` under Russian roulette with survival ``p``: a hash of
    the path's id, the depth and the seed, so a result does not depend on how points are split."""
    with np.errstate(over="ignore"):
        x = path_id.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
        x ^= np.uint64((depth * 0xBF58476D1CE4E5B9 + seed * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF)
        x ^= x >> np.uint64(31)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(29)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53)) < p


def _trace(mesh, pts, nrm, albedo: float, depth_max: int, n_rays: int, seed: int, lamps: np.ndarray,
           roulette: bool = False, point_ids: np.ndarray | None = None, lamp_paths: int | None = None,
           bounce_paths: int | None = None):
    """Paths of :func:`irradiance` from every point; with ``lamps`` (m, 3) unit directions
    towards directional lights, also each lamp's light reflected at every path vertex
    (a shadow ray a vertex and lamp: next-event estimation). Only ``bounce_paths`` of a
    point's paths go on past the first hit, and the lamps are traced on ``lamp_paths`` of
    those (windows of :func:`_in_window`; default all). Returns (sky (n,), lamps (m, n)).
    With ``roulette``, Russian roulette from :data:`ROULETTE_FROM` bounces on, drawn by each
    path's id: its point's id (``point_ids``, default its index) times ``n_rays`` plus its ray.
    """
    ids = np.arange(len(pts), dtype=np.int64) if point_ids is None else _point_ids(point_ids, len(pts))
    engine = engine_for(mesh)
    local32 = cosine_directions(n_rays, seed).astype(np.float32)
    m = len(lamps)
    lamps32 = np.ascontiguousarray(lamps, dtype=np.float32)
    k_bounce = n_rays if bounce_paths is None else min(n_rays, int(bounce_paths))
    k_lamp = k_bounce if lamp_paths is None else min(k_bounce, int(lamp_paths))

    normals32 = engine.face_normals.astype(np.float32)
    offset = np.float32(engine.offset)  # hit points lie on the mesh: one offset fits all

    def task(s: slice) -> tuple[np.ndarray, np.ndarray]:
        # float32 in the engine's shifted frame throughout: what embree sees anyway
        point_of = np.repeat(ids[s], n_rays)
        path_base = point_of * n_rays  # a path's id is this plus its ray
        pos, dirs = _first_rays(engine, pts[s], nrm[s], local32)
        throughput = albedo
        if k_bounce < n_rays:
            # only the paths that go on need their first hit; the others whether they escape
            # (an occlusion query, a third cheaper: the same verdict on the same ray)
            goes_on = _in_window(np.arange(len(pos)) % n_rays, point_of, k_bounce, n_rays, n_rays)
            on = np.flatnonzero(goes_on)
            off = np.flatnonzero(~goes_on)
            tri = np.full(len(pos), -1, dtype=np.int32)
            tfar = np.zeros(len(pos), dtype=np.float32)
            tri[on], tfar[on] = engine.intersect_block(np.take(pos, on, axis=0), np.take(dirs, on, axis=0))
            blocked = engine.occluded_block(np.take(pos, off, axis=0), np.take(dirs, off, axis=0))
            value = (tri < 0).astype(np.float64)
            value[off] = ~blocked
            live = on[tri[on] >= 0]
            throughput = albedo * n_rays / k_bounce
        else:
            tri, tfar = engine.intersect_block(pos, dirs)
            value = (tri < 0).astype(np.float64)
            live = np.flatnonzero(tri >= 0)
        lamp_value = np.zeros((m, len(value)))
        ray = live % n_rays  # which of the point's paths: picks its direction at every bounce
        tri = np.take(tri, live)
        pos = np.take(pos, live, axis=0)
        dirs = np.take(dirs, live, axis=0)
        pos += np.take(tfar, live)[:, None] * dirs
        for depth in range(1, depth_max + 1):
            if len(live) == 0:
                break
            # two-sided: leave on the side the ray came from
            normal = np.take(normals32, tri, axis=0)
            np.negative(normal, out=normal, where=(np.einsum("ij,ij->i", normal, dirs) > 0.0)[:, None])
            pos += offset * normal
            if m:
                # each lamp's direct light on this vertex, reflected towards the point: one
                # shadow ray a vertex and lamp it faces, all lamps in one batch
                lamp_live = np.arange(len(live))
                if k_lamp < k_bounce:
                    lamp_live = np.flatnonzero(_in_window(ray, np.take(point_of, live), k_lamp, n_rays, k_bounce))
                cos = np.take(normal, lamp_live, axis=0) @ lamps32.T
                vertex, lamp = np.nonzero(cos > 0)
                if len(vertex):
                    o = np.take(pos, np.take(lamp_live, vertex), axis=0)
                    d = np.take(lamps32, lamp, axis=0)
                    seen = ~engine.occluded_block(o, d)
                    lamp_value[lamp[seen], live[lamp_live[vertex[seen]]]] += throughput * cos[vertex[seen], lamp[seen]]
            # normal + uniform sphere direction: cosine-weighted about the normal, not unit
            # (embree's distances are then in units of its length, which the update below keeps)
            dirs = np.take(_sphere_directions32(n_rays, seed, depth), ray, axis=0)
            dirs += normal
            tri, tfar = engine.intersect_block(pos, dirs)
            escaped = tri < 0
            # a path escapes once, and its value is still 0 then
            value[live[escaped]] = throughput
            stays = ~escaped
            roulette_now = roulette and depth >= ROULETTE_FROM
            if roulette_now:
                stays &= _survives(np.take(path_base, live) + ray, depth, seed, albedo)
            keep = np.flatnonzero(stays)
            live, ray, tri = np.take(live, keep), np.take(ray, keep), np.take(tri, keep)
            pos = np.take(pos, keep, axis=0)
            dirs = np.take(dirs, keep, axis=0)
            pos += np.take(tfar, keep)[:, None] * dirs
            if not roulette_now:
                throughput *= albedo
        # a continuing path carries its window's weight (n_rays / k_bounce) in its throughput, the
        # lamps' share of them (k_lamp of k_bounce) is weighted here
        lamp_mean = lamp_value.reshape(m, len(value) // n_rays, n_rays).sum(axis=2) * (k_bounce / (k_lamp * n_rays))
        return value.reshape(-1, n_rays).mean(axis=1), lamp_mean

    parts = parallel_map(task, _chunks(len(pts), n_rays, engine.threads), engine.threads)
    if not parts:
        return np.zeros(0), np.zeros((m, 0))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts], axis=1)


def _lamp_directions(directions) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3 or not np.all(np.isfinite(d)):
        raise InputError(f"lamp directions must have shape (m, 3) of finite numbers, got {d.shape}")
    length = np.linalg.norm(d, axis=1)
    if np.any(length < 1e-12):
        raise InputError("a lamp direction is a zero vector; give the direction towards each lamp")
    return d / length[:, None]


def lamp_irradiance(
    mesh,
    points,
    normals,
    directions,
    *,
    albedo: float,
    bounces: int | None = None,
    n_rays: int = DEFAULT_N_RAYS,
    seed: int = DEFAULT_SEED,
    lamp_rays: int | None = None,
    roulette: bool = False,
    point_ids: np.ndarray | None = None,
    bounce_rays: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Irradiance under the sky and under each of ``m`` directional lamps, on one set of paths.

    A lamp of unit irradiance (relative to the sky) towards ``l`` gives a point
    ``max(0, n . l)`` where its shadow ray escapes (direct light), plus, for a material
    with inter-reflection, the lamp's light reflected by the mesh: along each of the
    point's paths of :func:`irradiance`, every vertex ``j`` adds ``albedo ** j * max(0, n_q . l)``
    where the vertex sees the lamp (a shadow ray a vertex and lamp). The sky's value is
    exactly :func:`irradiance`'s (same paths, same ``n_rays`` and ``seed``). Irradiance is
    linear in the lamps: a lighting of the sky and lamps of irradiance ``k_i`` gives
    ``sky + sum k_i lamps[i]``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    points : (n, 3) float, mm
    normals : (n, 3) float
        Outward normals at the points.
    directions : (m, 3) or (3,) float
        Directions towards the lamps (normalised here).
    albedo : float in [0, 1]
    bounces : int >= 0 or None
        As :func:`irradiance`: 0 is AO and direct lamp light only.
    n_rays : int >= 1
    seed : int >= 0
    lamp_rays : int >= 1, optional
        Paths a point for the lamps' bounced light, when fewer will do: the lamps' shadow
        rays leave the vertices of a window of ``lamp_rays`` of the paths that go on
        (:func:`_in_window`), weighted to stand for all of them; one trace for the sky and
        the lamps. None: every path that goes on.
    roulette : bool
        Russian roulette on the paths, as :func:`irradiance`.
    point_ids : (n,) int >= 0, optional
        As :func:`irradiance`.
    bounce_rays : int >= 1, optional
        As :func:`irradiance`: paths a point that go on past their first hit (the sky's
        and the lamps' bounced light are traced on these). None: all of them.

    Returns
    -------
    sky : (n,) float64
        :func:`irradiance` of the points, with the same ``bounce_rays``.
    lamps : (m, n) float64, >= 0
        Irradiance under each lamp at unit irradiance; ``sin(elevation)`` on an open flat
        surface, 0 on a floor the lamp cannot reach (nor any wall that sees it, with bounces).
    """
    pts, nrm, n_rays, seed = _prepare(mesh, points, normals, n_rays, seed)
    albedo = _check_albedo(albedo)
    bounces = _check_bounces(bounces)
    lamps = _lamp_directions(directions)
    depth_max = converged_bounces(albedo) if bounces is None else bounces
    engine = engine_for(mesh)
    # direct light: one shadow ray a point and lamp
    direct = np.zeros((len(lamps), len(pts)))
    start = pts + engine.ray_offset(pts)[:, None] * nrm
    for j, l in enumerate(lamps):
        cos = nrm @ l
        lit = np.flatnonzero(cos > 0)
        if len(lit):
            shadowed = engine.occluded(start[lit], np.broadcast_to(l, (len(lit), 3)))
            direct[j, lit] = np.where(shadowed, 0.0, cos[lit])
    if depth_max == 0 or albedo == 0.0:
        return ambient_occlusion(mesh, pts, nrm, n_rays=n_rays, seed=seed), direct
    lamp_paths = None if lamp_rays is None else check_positive_int(lamp_rays, "lamp_rays")
    bounce_paths = None if bounce_rays is None else check_positive_int(bounce_rays, "bounce_rays")
    sky, bounced = _trace(mesh, pts, nrm, albedo, depth_max, n_rays, seed, lamps, roulette, point_ids, lamp_paths,
                          bounce_paths)
    return sky, direct + bounced
