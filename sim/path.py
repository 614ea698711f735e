"""The ``path`` render engine: a Mitsuba 3 path trace of a diffuse mesh.

This is the physically based stand-in for a photograph: a matte (Lambertian) material of
the given albedo under a uniform environment of radiance ``ambient`` (the open sky), plus
an optional directional light, with light bouncing between the surfaces of the mesh.

Mitsuba is imported lazily (:func:`load_mitsuba`), in its vectorized ``llvm_ad_rgb`` variant
where an LLVM library Dr.Jit can compile with is installed (LLVM >= :data:`LLVM_MIN_MAJOR`:
Debian's ``libllvm19``, which ``scripts/setup.sh`` installs; 2.2 x faster than ``scalar_rgb``
on the bench's plate, the same noise), else in ``scalar_rgb``. Older LLVMs (Debian 12's
default, 15) abort the whole process inside Dr.Jit ("Cannot select: fmaximum"), so they are
never tried; ``SHADOWQR_MITSUBA_VARIANT=scalar_rgb`` forces the scalar one.
:class:`~sim.errors.BackendUnavailable` says how to install Mitsuba when it is missing.
Mitsuba works in float32.

Scene choices that matter (DESIGN.md):

- the mesh is built in memory with ``face_normals = True``: with smoothed vertex normals
  Mitsuba shades across the pocket edges and bounced light in pockets is off by 0.1 or more;
- the BSDF is ``twosided`` around ``diffuse``: ``diffuse`` is one-sided, and a mesh wound
  inward would render black;
- ``hide_emitters = True``, so a pixel that misses the mesh has radiance 0 and alpha 0:
  the alpha channel is the mesh's coverage of the pixel, the radiance is premultiplied by it;
- bounces = k is ``max_depth = k + 2`` (k = 0: direct light only, radiance = albedo x AO
  under the uniform environment); ``bounces = None`` is ``max_depth = -1`` with Russian
  roulette from depth :data:`RR_DEPTH`, unbiased and converged.

Several lights at once: :func:`path_light_fields` traces the sky's light and each directional
lamp's alone on one set of diffuse camera paths (a Python integrator Dr.Jit compiles: the sky
where a bounce escapes, a shadow ray a vertex and lamp, each lamp's radiance an image channel),
as a trace of each would give it, and faster.

Units: a constant environment of radiance ``ambient`` gives an open flat surface the
irradiance ``pi * ambient`` and the radiance ``albedo * ambient``. Irradiance relative to
the open sky, as everywhere in shadowqr, is therefore ``radiance / albedo``; a directional
light of relative irradiance ``I`` is a Mitsuba ``directional`` emitter of irradiance
``pi * I``.
"""

from __future__ import annotations

import glob
import math
import os
import re
import threading
import time
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim.camera import Camera
from sim.errors import BackendUnavailable, InputError
from sim.interrupts import watch_sigint
from sim.checks import check_mesh, check_positive_int, check_seed
from sim.rays import ray_tally

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = [
    "MITSUBA_VARIANT",
    "LLVM_MIN_MAJOR",
    "mitsuba_variant",
    "RR_DEPTH",
    "PATH_SAMPLER",
    "MAX_PATH_SEED",
    "PathRadiance",
    "load_mitsuba",
    "preload_mitsuba",
    "mitsuba_available",
    "max_depth_for",
    "mitsuba_scene",
    "path_radiance",
    "SKY_FIRST_RAYS",
    "LightFields",
    "path_light_fields",
]

#: The Mitsuba variant used where no usable LLVM library is installed.
MITSUBA_VARIANT = "scalar_rgb"
#: The vectorized variant used where one is (:func:`mitsuba_variant`).
LLVM_VARIANT = "llvm_ad_rgb"
#: Oldest LLVM major version Dr.Jit 1.5 compiles Mitsuba's kernels with here (15 aborts).
LLVM_MIN_MAJOR = 19
#: Where shared LLVM libraries are looked for (Debian's and LLVM's own layouts).
LLVM_GLOBS = ("/usr/lib/*/libLLVM-*.so*", "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*",
              "/usr/lib64/libLLVM*.so*")
#: Path depth from which Russian roulette starts when bounces is None (Mitsuba's default).
RR_DEPTH = 5
#: Largest seed Mitsuba's sampler takes (an unsigned 32-bit integer).
MAX_PATH_SEED = 2**32 - 1
#: Mitsuba sampler: independent samples, so the per-pixel noise is that of a plain mean.
PATH_SAMPLER = "independent"


def _llvm_library() -> str | None:
    """The newest shared LLVM library of major version >= :data:`LLVM_MIN_MAJOR`, or None."""
    found = []
    for pattern in LLVM_GLOBS:
        for path in glob.glob(pattern):
            m = re.search(r"LLVM-?(\d+)", os.path.basename(path)) or re.search(r"llvm-(\d+)", path)
            if m and int(m.group(1)) >= LLVM_MIN_MAJOR and os.path.isfile(path):
                found.append((int(m.group(1)), path))
    return max(found)[1] if found else None


def mitsuba_variant() -> str:
    """The variant :func:`load_mitsuba` sets: ``SHADOWQR_MITSUBA_VARIANT`` if given, else
    :data:`LLVM_VARIANT` where ``DRJIT_LIBLLVM_PATH`` names a library or :func:`_llvm_library`
    finds one (it then sets ``DRJIT_LIBLLVM_PATH``, before Dr.Jit loads), else
    :data:`MITSUBA_VARIANT`."""
    asked = os.environ.get("SHADOWQR_MITSUBA_VARIANT")
    if asked:
        return asked
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return LLVM_VARIANT
    library = _llvm_library()
    if library is None:
        return MITSUBA_VARIANT
    os.environ["DRJIT_LIBLLVM_PATH"] = library
    return LLVM_VARIANT


# one import and variant choice at a time (preload_mitsuba's thread and a render's caller)
_LOAD_LOCK = threading.Lock()
_PRELOAD: list[threading.Thread] = []


def load_mitsuba():
    """Import Mitsuba 3 and set its variant (:func:`mitsuba_variant`); return the module.

    Raises
    ------
    BackendUnavailable
        Mitsuba is not installed or lacks the variant.
    """
    with _LOAD_LOCK:
        return _load_mitsuba()


def preload_mitsuba() -> None:
    """Start :func:`load_mitsuba` on a background thread (once a process), for a caller that
    will path-render after work that mostly waits on the ray engine: the import (about 0.4 s
    of one core here, Dr.Jit's and Mitsuba's libraries and Python modules) then runs while
    the ray threads leave a core to it, and the render's :func:`load_mitsuba` finds it done.
    A failure is left to that call, which raises it."""
    with _LOAD_LOCK:
        if _PRELOAD:
            return
        thread = threading.Thread(target=_preload, name="shadowqr-mitsuba-preload", daemon=True)
        _PRELOAD.append(thread)
    thread.start()


def _preload() -> None:
    try:
        load_mitsuba()
    except BackendUnavailable:
        pass  # the render's own load_mitsuba says what to do


def _load_mitsuba():
    variant = mitsuba_variant()
    try:
        import mitsuba as mi
    except ImportError as exc:
        raise BackendUnavailable(
            "the path engine needs Mitsuba 3: install it with `pip install mitsuba` "
            "(or render with engine='ao')"
        ) from exc
    try:
        if mi.variant() != variant:
            mi.set_variant(variant)
    except Exception as exc:  # mitsuba raises ImportError/AttributeError for missing variants
        raise BackendUnavailable(
            f"Mitsuba has no {variant!r} variant here ({exc}); reinstall it with "
            "`pip install --force-reinstall mitsuba` (or render with engine='ao')"
        ) from exc
    return mi


def mitsuba_available() -> bool:
    """True when :func:`load_mitsuba` works here."""
    try:
        load_mitsuba()
    except BackendUnavailable:
        return False
    return True


def max_depth_for(bounces: int | None) -> int:
    """Mitsuba's ``max_depth`` for a number of inter-reflections: ``k + 2``, None -> -1."""
    if bounces is None:
        return -1
    if isinstance(bounces, bool) or not isinstance(bounces, (int, np.integer)) or bounces < 0:
        raise InputError(f"bounces must be None or an integer >= 0, got {bounces!r}")
    return int(bounces) + 2


@dataclass(frozen=True)
class PathRadiance:
    """What one Mitsuba path trace returns.

    Attributes
    ----------
    radiance : (H, W) float32
        Outgoing radiance towards the camera, premultiplied by ``alpha`` (misses count 0);
        an open flat surface under the environment alone has ``albedo * ambient``.
    alpha : (H, W) float32 in [0, 1]
        Fraction of the pixel's samples that hit the mesh.
    spp : int
        Samples per pixel.
    max_depth : int
        Mitsuba's path depth (``bounces + 2``, -1 for unbounded).
    seconds : float
        Wall time of the render (scene build included).
    """

    radiance: np.ndarray
    alpha: np.ndarray
    spp: int
    max_depth: int
    seconds: float


def _mitsuba_mesh(mi, mesh, albedo: float):
    """The trimesh as an in-memory Mitsuba mesh with face normals and a two-sided diffuse BSDF."""
    props = mi.Properties()
    props["face_normals"] = True
    props["bsdf"] = mi.load_dict(
        {"type": "twosided", "material": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [albedo] * 3}}}
    )
    shape = mi.Mesh("shadowqr_mesh", len(mesh.vertices), len(mesh.faces), props)
    params = mi.traverse(shape)
    params["vertex_positions"] = type(params["vertex_positions"])(
        np.ascontiguousarray(mesh.vertices, dtype=np.float32).ravel()
    )
    params["faces"] = type(params["faces"])(np.ascontiguousarray(mesh.faces, dtype=np.uint32).ravel())
    params.update()
    return shape


def _sensor(mi, camera: Camera, spp: int) -> dict:
    """A Mitsuba sensor that sees exactly what ``camera.rays()`` traces."""
    eye = np.asarray(camera.eye)
    to_world = mi.ScalarTransform4f().look_at(
        origin=eye.tolist(), target=(eye + np.asarray(camera.forward)).tolist(), up=list(camera.up)
    )
    sensor = {
        "film": {
            "type": "hdrfilm",
            "width": camera.width_px,
            "height": camera.height_px,
            "pixel_format": "luminance_alpha",
            "rfilter": {"type": "box"},
        },
        "sampler": {"type": PATH_SAMPLER, "sample_count": spp},
    }
    if camera.projection == "orthographic":
        # Mitsuba's orthographic sensor spans [-1, 1] in x and [-1/aspect, 1/aspect] in y
        half = camera.width_mm / 2
        sensor.update(type="orthographic", to_world=to_world @ mi.ScalarTransform4f().scale([half, half, 1.0]))
        # rays from the eye plane, as ours (the default near clip starts them 0.01 further)
        sensor.update(near_clip=1e-6, far_clip=1e7)
    else:
        sensor.update(type="perspective", to_world=to_world, fov=camera.fov_deg, fov_axis="y",
                      near_clip=1e-4, far_clip=1e7)
    return sensor


def mitsuba_scene(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    *,
    albedo: float,
    ambient: float = 1.0,
    light=None,
    bounces: int | None = None,
    spp: int = 64,
):
    """Build the Mitsuba scene of a diffuse mesh seen by ``camera``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    camera : Camera
    albedo : float in (0, 1]
        Diffuse reflectance of the whole mesh.
    ambient : float >= 0
        Radiance of the uniform environment; 1 is the open sky of shadowqr's irradiance.
    light : DirectionalLight or None
        ``direction`` towards the light, ``irradiance`` relative to the open sky.
    bounces : int >= 0 or None
        Inter-reflections after the first hit; None converges (Russian roulette).
    spp : int >= 1
        Samples per pixel.

    Returns
    -------
    mitsuba.Scene
    """
    mi = load_mitsuba()
    check_mesh(mesh)
    if not (math.isfinite(albedo) and 0 < albedo <= 1):
        raise InputError(f"albedo must be in (0, 1] for the path engine, got {albedo!r}")
    if not (math.isfinite(ambient) and ambient >= 0):
        raise InputError(f"ambient must be >= 0, got {ambient!r}")
    spp = check_positive_int(spp, "spp")
    depth = max_depth_for(bounces)
    scene = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": depth, "rr_depth": RR_DEPTH, "hide_emitters": True},
        "sensor": _sensor(mi, camera, spp),
        "shape": _mitsuba_mesh(mi, mesh, float(albedo)),
    }
    if ambient > 0:
        scene["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": float(ambient)}}
    if light is not None and light.irradiance > 0:
        scene["sun"] = {
            "type": "directional",
            "direction": (-np.asarray(light.direction, dtype=np.float64)).tolist(),
            "irradiance": {"type": "rgb", "value": math.pi * float(light.irradiance)},
        }
    return mi.load_dict(scene)


def path_radiance(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    *,
    albedo: float,
    ambient: float = 1.0,
    light=None,
    bounces: int | None = None,
    spp: int = 64,
    seed: int = 0,
) -> PathRadiance:
    """Path-trace ``mesh`` as :func:`mitsuba_scene` describes and return radiance and coverage.

    The per-pixel noise is that of a mean of ``spp`` independent samples: for direct light
    only under the environment (``bounces = 0``) each sample is about ``albedo * ambient``
    times a visibility in {0, 1} (weighted by multiple importance sampling), so the
    standard deviation of a pixel is about ``albedo * ambient * sqrt(AO (1 - AO) / spp)``
    plus the MIS spread (measured: ~0.24 * albedo * ambient per sample on an open surface).

    Returns
    -------
    PathRadiance
    """
    start = time.perf_counter()
    mi = load_mitsuba()
    scene = mitsuba_scene(mesh, camera, albedo=albedo, ambient=ambient, light=light, bounces=bounces, spp=spp)
    seed = check_seed(seed)
    if seed > MAX_PATH_SEED:
        raise InputError(f"seed must be at most {MAX_PATH_SEED} (2^32 - 1) for the path engine, got {seed}")
    # Mitsuba catches SIGINT, winds down and returns a partly black image: an interruption, not a render
    with watch_sigint("the path render was interrupted"):
        image = np.array(mi.render(scene, spp=int(spp), seed=seed), dtype=np.float32)
    image = image.reshape(camera.height_px, camera.width_px, -1)
    return PathRadiance(
        radiance=np.ascontiguousarray(image[..., 0]),
        alpha=np.clip(np.ascontiguousarray(image[..., -1]), 0.0, 1.0),
        spp=int(spp),
        max_depth=max_depth_for(bounces),
        seconds=time.perf_counter() - start,
    )



#: Rays that estimate the sky's light at a path's first vertex in :func:`path_light_fields`
#: (the bounce ray and ``k - 1`` more, each weighted 1 / k), by whether the material has
#: inter-reflection: without (ambient occlusion, e.g. pla-white-measured) no path goes on and
#: a second ray halves the variance of a pocket's floor for 40% more time; with bounces the
#: bounce ray's escape-or-go-on is itself the better estimator (a second ray adds noise).
#: Measured on the bench's bunny, room carves, 377 x 377 px at 32 spp, E's pixel error
#: against 256 spp of Mitsuba's ``path`` (all pixels / pocket floors, E < 0.3), that
#: reference's own noise included: pla-white-measured Mitsuba 0.052 / 0.025 in 1.26 s, k = 2
#: 0.035 / 0.021 in 1.27 s; lambertian-0.87 Mitsuba 0.055 / 0.069 in 2.8 s, k = 1 0.042 /
#: 0.071 in 1.7 s.
SKY_FIRST_RAYS = {False: 2, True: 1}


@dataclass(frozen=True)
class LightFields:
    """What :func:`path_light_fields` returns.

    Attributes
    ----------
    sky : (H, W) float32
        Radiance under the sky of radiance ``ambient`` alone, premultiplied by coverage, as
        :class:`PathRadiance`'s (0 for ``ambient = 0``).
    lamps : (m, H, W) float32
        Each lamp's radiance alone (unit irradiance relative to the sky), likewise.
    alpha : (H, W) float32 in [0, 1]
    spp, max_depth : int
    integrator : str
        ``"diffuse-paths"`` (this module's, compiled by Dr.Jit) or ``"path"`` (Mitsuba's own,
        one trace a light, where Mitsuba runs scalar).
    rays : (int, int) or None
        (camera and bounce rays, shadow rays) traced, counted by ``"diffuse-paths"`` (added to
        :func:`sim.rays.ray_tally`'s ``path_intersect`` and ``path_occluded``); None for
        Mitsuba's own.
    seconds : float
    """

    sky: np.ndarray
    lamps: np.ndarray
    alpha: np.ndarray
    spp: int
    max_depth: int
    integrator: str
    rays: tuple[int, int] | None
    seconds: float


def path_light_fields(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    directions=(),
    *,
    albedo: float,
    ambient: float = 0.0,
    bounces: int | None = None,
    spp: int = 64,
    seed: int = 0,
) -> LightFields:
    """A diffuse mesh's radiance under the uniform sky and, apart, under each of ``m`` directional
    lamps, on one set of camera paths: what a :func:`path_radiance` trace of each light gives.

    The paths are a diffuse material's: cosine-weighted bounces (whose weight is the albedo),
    Russian roulette from :data:`RR_DEPTH` as in Mitsuba's ``path`` integrator, the mesh
    two-sided. The sky's light is the bounce that escapes (cosine sampling is the ideal
    importance sampling of a uniform sky on a diffuse surface; Mitsuba's ``path`` adds a
    shadow ray towards a direction drawn on the whole sphere), at the first vertex
    averaged over :data:`SKY_FIRST_RAYS` cosine rays; a lamp's is a shadow ray towards it
    from every vertex that faces it, so one path serves every lamp. Each light's estimate is
    unbiased, as its own trace's (``tests/test_path.py``: against Mitsuba's ``path``, floor
    by floor; exact on an open flat surface); the lights' noise is correlated, which no
    single lighting sees. On the bench's bunny (room carve, 377 x 377 px): the sky at 32 spp
    in 1.7 s against 2.8 s for Mitsuba's ``path``, with less noise; five lamps at 8 spp in
    1.0 s against 3.6 s for five traces. A Python integrator Dr.Jit compiles; in
    ``scalar_rgb``, where it would run in Python sample by sample, every light is a
    :func:`path_radiance` trace of its own (lamp ``j`` seeded ``seed + 1 + j``).

    Parameters
    ----------
    directions : (m, 3) float
        Towards each lamp (normalised here); () for none.
    albedo, bounces, spp, seed
        As :func:`path_radiance`.
    ambient : float >= 0
        The sky's radiance (1: the open sky); 0 traces the lamps alone.
    """
    start = time.perf_counter()
    mi = load_mitsuba()
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    length = np.linalg.norm(dirs, axis=1)
    if not (np.all(np.isfinite(dirs)) and np.all(length > 1e-12)):
        raise InputError("lamp directions must be finite, non-zero vectors (towards each lamp)")
    dirs = dirs / length[:, None]
    if not (math.isfinite(ambient) and ambient >= 0):
        raise InputError(f"ambient must be >= 0, got {ambient!r}")
    spp = check_positive_int(spp, "spp")
    seed = check_seed(seed)
    if seed > MAX_PATH_SEED:
        raise InputError(f"seed must be at most {MAX_PATH_SEED} (2^32 - 1) for the path engine, got {seed}")
    if not mi.variant().startswith(("llvm", "cuda")):
        return _fields_one_by_one(mesh, camera, dirs, albedo=albedo, ambient=float(ambient), bounces=bounces, spp=spp,
                                  seed=seed, start=start)
    scene = _scene_of(mi, mesh, camera, albedo=albedo, bounces=bounces, spp=spp)
    sensor = mi.load_dict(_sensor(mi, camera, spp))
    sky_rays = SKY_FIRST_RAYS[bounces is None or bounces > 0] if ambient > 0 else 1
    integrator = _diffuse_paths(mi)(float(ambient), dirs, float(albedo), max_depth_for(bounces), sky_rays)
    with watch_sigint("the path render was interrupted"):
        image = np.array(mi.render(scene, integrator=integrator, sensor=sensor, spp=spp, seed=seed), dtype=np.float32)
    image = image.reshape(camera.height_px, camera.width_px, -1)
    # channels: luminance (the sky), alpha, one a lamp, then the camera and bounce rays and the
    # shadow rays a sample cast: a pixel holds the mean of its samples (box filter), so spp
    # times their sum is every ray
    rays = tuple(int(round(float(image[..., c].astype(np.float64).sum()) * spp))
                 for c in (2 + len(dirs), 3 + len(dirs)))
    ray_tally().add("path_intersect", rays[0])
    ray_tally().add("path_occluded", rays[1])
    return LightFields(
        sky=np.ascontiguousarray(image[..., 0]),
        lamps=np.ascontiguousarray(np.moveaxis(image[..., 2:2 + len(dirs)], -1, 0)),
        alpha=np.clip(np.ascontiguousarray(image[..., 1]), 0.0, 1.0),
        spp=spp,
        max_depth=max_depth_for(bounces),
        integrator="diffuse-paths",
        rays=rays,
        seconds=time.perf_counter() - start,
    )


def _fields_one_by_one(mesh, camera, dirs, *, albedo, ambient, bounces, spp, seed, start) -> LightFields:
    """:func:`path_light_fields` as one :func:`path_radiance` trace a light (lamp ``j`` seeded ``seed + 1 + j``)."""
    from sim.render import DirectionalLight

    sky = path_radiance(mesh, camera, albedo=albedo, ambient=ambient, bounces=bounces, spp=spp, seed=seed)
    lamps = [path_radiance(mesh, camera, albedo=albedo, ambient=0.0, light=DirectionalLight(tuple(d), irradiance=1.0),
                           bounces=bounces, spp=spp, seed=seed + 1 + j).radiance for j, d in enumerate(dirs)]
    return LightFields(
        sky=sky.radiance,
        lamps=np.array(lamps, dtype=np.float32).reshape(len(dirs), *camera.shape),
        alpha=sky.alpha,
        spp=spp,
        max_depth=max_depth_for(bounces),
        integrator="path",
        rays=None,
        seconds=time.perf_counter() - start,
    )


#: The last scene :func:`path_light_fields` traced: its mesh (a weak reference), a key of the
#: mesh's content, albedo, depth and variant, and the scene. The check traces one mesh's sky and
#: lamps in every view; its acceleration structure is built once (0.06 s a build on the bench's
#: bunny) and each view's camera is a sensor of its own.
_LAST_SCENE: dict = {}


def _scene_of(mi, mesh, camera: Camera, *, albedo: float, bounces: int | None, spp: int):
    """:func:`mitsuba_scene` of ``mesh`` (without lights), the last one again where the mesh,
    albedo and depth are the same."""
    key = (hash(mesh), float(albedo), max_depth_for(bounces), mi.variant())
    ref = _LAST_SCENE.get("mesh")
    if ref is not None and ref() is mesh and _LAST_SCENE.get("key") == key:
        return _LAST_SCENE["scene"]
    scene = mitsuba_scene(mesh, camera, albedo=albedo, ambient=0.0, bounces=bounces, spp=spp)
    _LAST_SCENE.clear()
    _LAST_SCENE.update(mesh=weakref.ref(mesh), key=key, scene=scene)
    return scene


_DIFFUSE_PATHS = {}


def _diffuse_paths(mi):
    """The integrator class of :func:`path_light_fields` for ``mi``'s variant (made once)."""
    variant = mi.variant()
    if variant in _DIFFUSE_PATHS:
        return _DIFFUSE_PATHS[variant]
    import drjit as dr

    class DiffusePaths(mi.SamplingIntegrator):
        """Diffuse paths: the sky where a bounce escapes (at the first vertex the mean of
        ``sky_rays`` cosine rays), a shadow ray a vertex and lamp; each lamp's radiance an AOV."""

        def __init__(self, ambient: float, directions, albedo: float, max_depth: int, sky_rays: int):
            super().__init__(mi.Properties())
            self.ambient = float(ambient)
            self.directions = [mi.Vector3f(*(float(c) for c in d)) for d in directions]
            self.albedo = float(albedo)
            self.max_depth = int(max_depth) if max_depth >= 0 else 2**31  # -1: unbounded, as Mitsuba's
            self.sky_rays = int(sky_rays)
            self.modules = (mi, dr)  # dr.syntax compiles sample() anew, without this closure

        def aov_names(self):
            return [f"lamp{j}" for j in range(len(self.directions))] + ["rays", "shadow_rays"]

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            mi, dr = self.modules
            ray = mi.Ray3f(ray)
            weight = mi.Float(1.0)  # throughput: albedo ** vertices, over roulette's survival
            sky = mi.Float(0.0)
            lamps = [mi.Float(0.0) for _ in self.directions]
            depth = mi.UInt32(0)
            si = scene.ray_intersect(ray, active)
            rays = mi.Float(1.0)  # the camera ray, then the bounces
            shadow_rays = mi.Float(0.0)
            valid = si.is_valid()
            active = mi.Bool(active) & valid
            while active:
                # two-sided: the normal on the side the ray came from
                n = dr.select(dr.dot(si.n, ray.d) > 0, -si.n, si.n)
                frame = mi.Frame3f(n)
                more = active & (depth + 1 < self.max_depth)
                for j in range(len(self.directions)):
                    cos = dr.dot(n, self.directions[j])
                    faces = more & (cos > 0)
                    seen = faces & ~scene.ray_test(si.spawn_ray(self.directions[j]), faces)
                    shadow_rays = dr.select(faces, shadow_rays + 1.0, shadow_rays)
                    # a lamp of unit relative irradiance is pi, the diffuse BSDF albedo / pi
                    lamps[j] = dr.select(seen, lamps[j] + weight * self.albedo * cos, lamps[j])
                # the first vertex's sky: the bounce and sky_rays - 1 more cosine rays, each 1 / sky_rays
                first = more & (depth == 0)
                share = dr.select(first, 1.0 / self.sky_rays, 1.0)
                for _ in range(self.sky_rays - 1):
                    d = frame.to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d()))
                    free = first & ~scene.ray_test(si.spawn_ray(d), first)
                    shadow_rays = dr.select(first, shadow_rays + 1.0, shadow_rays)
                    sky = dr.select(free, sky + weight * self.albedo * self.ambient * share, sky)
                # the next vertex: a cosine-weighted bounce, whose weight is the albedo
                wo = frame.to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d()))
                weight = weight * self.albedo
                ray = si.spawn_ray(wo)
                si = scene.ray_intersect(ray, more)
                rays = dr.select(more, rays + 1.0, rays)
                sky = dr.select(more & ~si.is_valid(), sky + weight * self.ambient * share, sky)
                depth += 1
                # Russian roulette as Mitsuba's path integrator: from RR_DEPTH, survival min(weight, 0.95)
                roulette = depth >= RR_DEPTH
                survive = dr.minimum(weight, 0.95)
                lives = sampler.next_1d() < survive
                weight = dr.select(roulette, weight / survive, weight)
                active = more & si.is_valid() & (~roulette | lives)
            return mi.Spectrum(sky), valid, [*lamps, rays, shadow_rays]

    _DIFFUSE_PATHS[variant] = DiffusePaths
    return DiffusePaths
