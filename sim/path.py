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
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim.camera import Camera
from sim.errors import BackendUnavailable, InputError
from sim.interrupts import watch_sigint
from sim.checks import check_mesh, check_positive_int, check_seed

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
    "mitsuba_available",
    "max_depth_for",
    "mitsuba_scene",
    "path_radiance",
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


def load_mitsuba():
    """Import Mitsuba 3 and set its variant (:func:`mitsuba_variant`); return the module.

    Raises
    ------
    BackendUnavailable
        Mitsuba is not installed or lacks the variant.
    """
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
