"""Ray queries on a triangle mesh through Embree (embreex), batched and threaded.

Embree works in float32: vertices, ray origins and directions are converted to
float32 before every query, and distances come back in float32. To keep that
precision where the geometry is, the engine stores the mesh shifted by the centre
of its bounding box (kept in float64) and shifts the rays by the same amount.
Rays start at distance 0, so a ray leaving a surface must start a little off it:
``ray_offset(points, mesh)`` (or ``engine.ray_offset(points)``) gives an offset along
the normal that scales with the float32 spacing at the mesh's coordinates as Embree
sees them (a fixed 1e-6 mm is lost at 150 mm from the origin, while 1e-2 mm already
lets rays skip the walls of shallow pockets).

embreex releases the GIL while it traces, so a batch is split into contiguous
slices traced by a thread pool; slices are views, never fancy-indexed copies.
"""

from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from sim.errors import BackendUnavailable, InputError
from sim.checks import as_points, check_mesh

__all__ = [
    "RAY_OFFSET_ULPS",
    "RAY_OFFSET_MIN_MM",
    "MIN_RAYS_PER_THREAD",
    "RayHits",
    "RayEngine",
    "ray_offset",
    "engine_for",
    "default_threads",
    "even_slices",
    "RayTally",
    "ray_tally",
]

#: Offset of a ray origin off its surface, in float32 spacings (ulps) at the coordinates.
RAY_OFFSET_ULPS = 16.0
#: Smallest offset (mm), for points near the origin where the float32 spacing vanishes.
RAY_OFFSET_MIN_MM = 1e-6
#: Below this many rays per thread a batch is traced on one thread (pool overhead).
MIN_RAYS_PER_THREAD = 16384
#: Embree's "no hit" distance for intersection queries.
_EMBREE_FAR = np.float32(1e37)


def default_threads() -> int:
    """Number of threads used for ray batches: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


class RayTally:
    """Running count of the rays every :class:`RayEngine` of this process has traced.

    Counted where rays reach Embree (:meth:`RayEngine.occluded_block`,
    :meth:`RayEngine.intersect_block`), so every query of the library is in it, whatever
    called it; ``path_intersect`` and ``path_occluded``: the rays (camera and bounce rays,
    shadow rays) :func:`sim.path.path_light_fields` traced on Mitsuba's ray tracer (each camera
    sample counts its own); Mitsuba's own ``path`` integrator's are not counted. Read it
    before and after a piece of work (:meth:`snapshot`) to know what that work cast: ``bench
    carve`` compares the wall time of a carve with what raw Embree needs for the same rays.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.occluded = 0
        self.intersect = 0
        self.path_intersect = 0
        self.path_occluded = 0

    def add(self, query: str, n: int) -> None:
        with self._lock:
            setattr(self, query, getattr(self, query) + int(n))

    def snapshot(self) -> dict[str, int]:
        """Rays so far: ``{'occluded', 'intersect', 'path_intersect', 'path_occluded'}`` -> count."""
        with self._lock:
            return {"occluded": self.occluded, "intersect": self.intersect, "path_intersect": self.path_intersect,
                    "path_occluded": self.path_occluded}


#: The process-wide tally (:class:`RayTally`).
_TALLY = RayTally()


def ray_tally() -> RayTally:
    """The process-wide :class:`RayTally`."""
    return _TALLY


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_POOL_PREFIX = "shadowqr-rays"


def _pool() -> ThreadPoolExecutor:
    """The process-wide thread pool the ray engines share (created on first use)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=default_threads(), thread_name_prefix=_POOL_PREFIX)
        return _POOL


def parallel_map(func: Callable, items: Sequence, threads: int | None = None) -> list:
    """``[func(item) for item in items]`` on the shared thread pool, in order.

    Only worth it for functions that release the GIL (embree queries, large numpy ops).
    Called from one of the pool's own threads it runs serially (no nested waits).
    """
    threads = default_threads() if threads is None else threads
    nested = threading.current_thread().name.startswith(_POOL_PREFIX)
    if threads <= 1 or len(items) <= 1 or nested:
        return [func(item) for item in items]
    return list(_pool().map(func, items))


def even_slices(n: int, parts: int) -> list[slice]:
    """``range(n)`` in ``parts`` contiguous slices whose sizes differ by at most one (empty ones left out)."""
    edges = np.linspace(0, n, max(1, int(parts)) + 1).astype(np.int64)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _slices(n: int, threads: int, min_per_thread: int = MIN_RAYS_PER_THREAD) -> list[slice]:
    """Split ``range(n)`` into at most ``threads`` contiguous slices of similar size."""
    return even_slices(n, int(max(1, min(threads, n // max(1, min_per_thread)))))


def ray_offset(points, mesh=None) -> np.ndarray:
    """Distance (mm) to move a ray origin off its surface, per point.

    ``RAY_OFFSET_ULPS`` float32 spacings at the largest absolute coordinate of each
    point, and at least ``RAY_OFFSET_MIN_MM``: about 2e-6 mm at 1 mm from the origin,
    2.4e-4 mm at 150 mm, 1e-3 mm at 1000 mm (1e-6 to 1e-3 mm give the same AO; 1e-2 mm
    already brightens pockets). Embree works in float32, so a fixed offset that is
    right near the origin is lost far from it.

    Pass the ``mesh`` the rays start on: then this is
    ``engine_for(mesh).ray_offset(points)``, which also covers the float32 rounding
    of the mesh's own triangles. Without it only the points' coordinates count, which
    is not enough where a large triangle reaches far beyond the points (a ray from
    near the origin of a tilted 400 mm plate hits its own face).

    Parameters
    ----------
    points : (n, 3) float, mm
    mesh : trimesh.Trimesh, optional

    Returns
    -------
    (n,) float64, mm, > 0
    """
    if mesh is not None:
        return engine_for(mesh).ray_offset(points)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    scale = np.abs(pts).max(axis=1).astype(np.float32)
    return np.maximum(np.spacing(scale).astype(np.float64) * RAY_OFFSET_ULPS, RAY_OFFSET_MIN_MM)


@dataclass(frozen=True)
class RayHits:
    """First hits of a batch of rays.

    Attributes
    ----------
    triangle : (n,) int64
        Index of the hit face of the mesh, -1 for a miss.
    distance : (n,) float64, mm
        Distance along the (unit) ray to the hit, ``inf`` for a miss (float32 precision).
    points : (n, 3) float64, mm
        Hit points ``origin + distance * direction``; nan for a miss.
    normals : (n, 3) float64
        Unit face normals of the hit triangles as stored in the mesh (not flipped
        towards the ray); nan for a miss.
    """

    triangle: np.ndarray
    distance: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(n,) bool, True where the ray hit the mesh."""
        return self.triangle >= 0


class RayEngine:
    """Occlusion and first-hit queries on one triangle mesh through Embree.

    Embree works in float32: the mesh is stored in float32 after shifting it by the
    centre of its bounding box (``self.center``, float64), and rays are shifted alike,
    so precision follows the size of the mesh, not its distance from the origin.
    The engine is a snapshot: build a new one (or use :func:`engine_for`) after the
    mesh changes.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Triangle mesh, mm.
    threads : int, optional
        Threads per batch; default :func:`default_threads`.
    """

    def __init__(self, mesh, threads: int | None = None):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # pragma: no cover - embreex is a dependency
            raise BackendUnavailable("the ray engine needs embreex: pip install embreex") from exc
        check_mesh(mesh)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.center = (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
        self.face_normals = np.ascontiguousarray(mesh.face_normals, dtype=np.float64)
        self.n_faces = len(mesh.faces)
        #: largest |coordinate| (mm) Embree sees, and the ray offset (mm) it needs on this mesh
        self.reach = float(np.abs(vertices - self.center).max())
        self.offset = float(ray_offset(np.full((1, 3), self.reach))[0])
        self.threads = default_threads() if threads is None else max(1, int(threads))
        self.scene = rtcore_scene.EmbreeScene()
        # the geometry lives as long as the engine holds it
        self._mesh = TriangleMesh(
            scene=self.scene,
            vertices=np.ascontiguousarray(vertices - self.center, dtype=np.float32),
            indices=np.ascontiguousarray(mesh.faces, dtype=np.int32),
        )

    # --- offsets ------------------------------------------------------------------------

    def ray_offset(self, points) -> np.ndarray:
        """Offset (mm) off the surface for rays leaving ``points`` on this mesh.

        Embree rounds the mesh to float32 in its frame (shifted by ``center``), so a
        plane through large triangles is only known to the float32 spacing at their
        corners, wherever on them a ray starts: ``RAY_OFFSET_ULPS`` spacings at the
        mesh's largest coordinate in that frame (``self.offset``, one number: 6e-5 mm
        for a 50 mm plate, 5e-4 mm for a 400 mm one), or at the point's if larger.

        Parameters
        ----------
        points : (n, 3) float, mm

        Returns
        -------
        (n,) float64, mm
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.maximum(self.offset, ray_offset(pts - self.center))

    # --- preparation -------------------------------------------------------------------

    def local_origins(self, origins) -> np.ndarray:
        """Origins (n, 3) mm as C-contiguous float32 in the engine's shifted frame."""
        return np.ascontiguousarray(np.asarray(origins, dtype=np.float64) - self.center, dtype=np.float32)

    @staticmethod
    def _directions(directions, n: int) -> np.ndarray:
        d = np.asarray(directions, dtype=np.float64)
        if d.shape != (n, 3):
            raise InputError(f"directions must have shape ({n}, 3) like origins, got {d.shape}")
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        if not (np.isfinite(length).all() and (length >= 1e-12).all()):
            raise InputError("directions must be finite, non-zero vectors")
        return np.ascontiguousarray(d / length[:, None], dtype=np.float32)

    @staticmethod
    def _tmax(tmax, n: int) -> np.ndarray | None:
        if tmax is None:
            return None
        t = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        if np.any(~(t > 0)):
            raise InputError("tmax (maximum ray distance, mm) must be > 0 (or None for unlimited)")
        return np.ascontiguousarray(np.minimum(t, float(_EMBREE_FAR)), dtype=np.float32)

    # --- raw queries on prepared float32 arrays (single thread, GIL released) ----------

    def occluded_block(self, origins32: np.ndarray, directions32: np.ndarray, tmax32=None) -> np.ndarray:
        """Occlusion of prepared rays on the calling thread: (n,) bool.

        ``origins32`` must be in the engine's frame (:meth:`local_origins`), all three
        arrays C-contiguous float32, directions unit. For use inside worker threads.
        """
        if len(origins32) == 0:
            return np.zeros(0, dtype=bool)
        _TALLY.add("occluded", len(origins32))
        # OCCLUDED returns a geometry id per ray: 0 (our only geometry) for a hit, -1 for a miss
        geom = self.scene.run(origins32, directions32, dists=tmax32, query="OCCLUDED")
        return np.asarray(geom) >= 0

    def intersect_block(self, origins32: np.ndarray, directions32: np.ndarray, tmax32=None):
        """First hits of prepared rays on the calling thread: (triangle (n,) int32, tfar (n,) float32).

        Same preparation as :meth:`occluded_block`; ``triangle`` is -1 on a miss.
        """
        if len(origins32) == 0:
            return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.float32)
        _TALLY.add("intersect", len(origins32))
        out = self.scene.run(origins32, directions32, dists=tmax32, output=1)
        return out["primID"], out["tfar"]

    def intersect_prepared(self, origins32: np.ndarray, directions32: np.ndarray, tmax32=None):
        """First hits of prepared rays (as :meth:`intersect_block`), split over the threads:
        (triangle (n,) int32, -1 on a miss, tfar (n,) float32 in units of each direction's length)."""
        parts = _slices(len(origins32), self.threads)
        res = parallel_map(
            lambda s: self.intersect_block(origins32[s], directions32[s], None if tmax32 is None else tmax32[s]),
            parts, self.threads,
        )
        if not res:
            return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.float32)
        return np.concatenate([r[0] for r in res]), np.concatenate([r[1] for r in res])

    def hit_normals(self, triangle: np.ndarray) -> np.ndarray:
        """(n, 3) float64: the stored unit normals of the ``triangle`` indices, nan where -1 (a miss)."""
        triangle = np.asarray(triangle)
        hit = triangle >= 0
        normals = self.face_normals[np.where(hit, triangle, 0)] if self.n_faces else np.full((len(triangle), 3), np.nan)
        normals[~hit] = np.nan
        return normals

    # --- public batch queries -----------------------------------------------------------

    def occluded(self, origins, directions, tmax=None) -> np.ndarray:
        """Whether each ray hits the mesh before ``tmax`` ("any hit" query).

        Parameters
        ----------
        origins : (n, 3) float, mm
            Already offset off their surface (see :func:`ray_offset`).
        directions : (n, 3) float
            Any non-zero length; normalised here.
        tmax : float or (n,) float, mm, optional
            Maximum distance; None for unlimited.

        Returns
        -------
        (n,) bool
        """
        o64 = as_points(origins, "origins")
        n = len(o64)
        o = self.local_origins(o64)
        d = self._directions(directions, n)
        t = self._tmax(tmax, n)
        parts = _slices(n, self.threads)
        res = parallel_map(
            lambda s: self.occluded_block(o[s], d[s], None if t is None else t[s]), parts, self.threads
        )
        return np.concatenate(res) if res else np.zeros(0, dtype=bool)

    def first_hit(self, origins, directions, tmax=None) -> RayHits:
        """The first triangle each ray hits before ``tmax`` (intersection query).

        Parameters are as for :meth:`occluded`.

        Returns
        -------
        RayHits
        """
        o64 = as_points(origins, "origins")
        n = len(o64)
        o = self.local_origins(o64)
        d = self._directions(directions, n)
        t = self._tmax(tmax, n)
        tri32, far32 = self.intersect_prepared(o, d, t)
        tri, far = tri32.astype(np.int64), far32.astype(np.float64)
        hit = tri >= 0
        distance = np.where(hit, far, np.inf)
        # whole-array arithmetic (nan where missed), no fancy-indexed copies: the same values
        points = o64 + np.where(hit, far, np.nan)[:, None] * d
        return RayHits(triangle=tri, distance=distance, points=points, normals=self.hit_normals(tri))


# one engine per live mesh object, rebuilt when the mesh's data change (its hash)
_ENGINES: dict[int, tuple[weakref.ref, int, RayEngine]] = {}
_ENGINES_LOCK = threading.Lock()


def engine_for(mesh) -> RayEngine:
    """The cached :class:`RayEngine` of ``mesh``, built on first use.

    One engine is kept per mesh object while the object lives; a change to its
    vertices or faces (trimesh's content hash) builds a new one.
    """
    check_mesh(mesh)
    key, state = id(mesh), hash(mesh)
    with _ENGINES_LOCK:
        entry = _ENGINES.get(key)
        if entry is not None and entry[0]() is mesh and entry[1] == state:
            return entry[2]
    engine = RayEngine(mesh)
    with _ENGINES_LOCK:
        _ENGINES[key] = (weakref.ref(mesh, lambda _ref, k=key: _ENGINES.pop(k, None)), state, engine)
    return engine
