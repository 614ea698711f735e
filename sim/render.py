"""Renders that stand in for photographs of a mesh: gray images from a camera.

Two engines (:data:`RENDER_ENGINES`), one result type (:class:`Render`):

- ``ao`` (ours, embree): camera rays -> first hits -> irradiance at the hit points from
  :func:`sim.irradiance` (AO, or diffuse inter-reflection when the material's model has
  bounces) times ``ambient``, plus an optional directional light (shadow rays,
  ``irradiance * max(0, n . l)``, and its light reflected by the mesh where the
  material's model has bounces: :func:`sim.irradiance.lamp_irradiance`) ->
  ``material.gray(E)`` -> box average of the ``supersample x supersample`` samples of
  each pixel.
- ``path`` (Mitsuba 3, :mod:`sim.path`): a path trace of a diffuse mesh of the material's
  albedo under a uniform environment of radiance ``ambient`` (plus the light), with the
  material's bounces; ``E = radiance / albedo`` per pixel, then ``material.gray(E)``. For
  ``lambertian-0.87`` (gray = 0.87 E) the gray is the radiance itself.

Then, for both: optional Gaussian blur (``blur_sigma_px``), optional Gaussian sensor noise
(``noise_sigma``, seeded) and clipping to [0, 1]. Pixels that miss the mesh take the
``background`` gray; a pixel partly covered mixes the two by its coverage.

Irradiance is relative to an open sky (1 on an open flat surface under ``ambient = 1``);
gray is linear in [0, 1]. Only :meth:`Render.to_uint8` is sRGB-encoded, as a camera
stores a photo.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from sim.camera import Camera
from sim.color import to_uint8_srgb
from sim.errors import InputError
from sim.irradiance import irradiance, lamp_irradiance
from sim.material import DEFAULT_MATERIAL, Material, get_material
from sim.path import load_mitsuba, path_radiance
from sim.rays import engine_for
from sim.checks import check_mesh, check_positive_int, check_seed, validate_method

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = [
    "DirectionalLight",
    "Render",
    "ShadedImage",
    "RENDER_ENGINES",
    "DEFAULT_ENGINE",
    "DEFAULT_SUPERSAMPLE",
    "RENDER_N_RAYS",
    "DEFAULT_SPP",
    "BOUNCES_FROM_MATERIAL",
    "NOISE_STREAM",
    "render",
    "path_render_of",
    "path_irradiance",
    "shade_ao",
    "shade_path",
    "resolve_material",
]

#: Engine used when none is named.
DEFAULT_ENGINE = "ao"
#: Camera samples per pixel along each axis (ao engine).
DEFAULT_SUPERSAMPLE = 2
#: Hemisphere rays per camera sample (ao engine).
RENDER_N_RAYS = 64
#: Samples per pixel (path engine).
DEFAULT_SPP = 64
#: Value of ``bounces`` meaning "the material's own irradiance model".
BOUNCES_FROM_MATERIAL = "material"
#: Second seed word of the sensor-noise generator, so noise is independent of the ray sets.
NOISE_STREAM = 0x5E45


@dataclass(frozen=True)
class DirectionalLight:
    """A distant light (the sun, a far lamp).

    Parameters
    ----------
    direction : (3,) float, non-zero
        Direction from the scene *towards* the light; normalised here.
    irradiance : float >= 0
        Irradiance on a surface facing the light, relative to the open sky (the uniform
        environment of radiance 1 gives an open flat surface 1): 0.5 adds half the sky.
    """

    direction: tuple[float, float, float]
    irradiance: float = 1.0

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise InputError(f"light direction must be three finite numbers, got {self.direction!r}")
        length = float(np.linalg.norm(d))
        if length < 1e-12:
            raise InputError("light direction is a zero vector; give the direction towards the light")
        if not (math.isfinite(self.irradiance) and self.irradiance >= 0):
            raise InputError(f"light irradiance must be >= 0 (relative to the sky), got {self.irradiance!r}")
        object.__setattr__(self, "direction", tuple(float(c) for c in d / length))
        object.__setattr__(self, "irradiance", float(self.irradiance))


@dataclass(frozen=True)
class ShadedImage:
    """What an engine returns before blur, noise and clipping.

    Attributes
    ----------
    gray : (H, W) float64, linear (not clipped)
        Pixel gray, background mixed in by coverage.
    coverage : (H, W) float64 in [0, 1]
        Fraction of the pixel's samples that hit the mesh.
    """

    gray: np.ndarray
    coverage: np.ndarray


@dataclass(frozen=True, eq=False)
class Render:
    """A rendered gray image and how it was made.

    Attributes
    ----------
    gray : (H, W) float64, linear in [0, 1]
        Reflected light relative to a perfect white under the open sky (row 0 = top).
    hit : (H, W) bool
        Pixels at least half covered by the mesh.
    coverage : (H, W) float64 in [0, 1]
        Fraction of each pixel covered by the mesh.
    engine : str
        ``"ao"`` or ``"path"``.
    camera : Camera
    material : Material
    bounces : int or None
        Irradiance model used (inter-reflections after the first hit; None converged).
    samples : int
        Hemisphere rays per camera sample (ao) or samples per pixel (path).
    seconds : float
        Wall time.
    settings : dict
        The remaining settings (ambient, light, supersample, noise, blur, denoise, background, seed,
        and for the path engine the Mitsuba variant that rendered it).
    """

    gray: np.ndarray
    hit: np.ndarray
    coverage: np.ndarray
    engine: str
    camera: Camera
    material: Material
    bounces: int | None
    samples: int
    seconds: float
    settings: dict = field(default_factory=dict)

    def to_uint8(self) -> np.ndarray:
        """The image as a camera stores a photo: sRGB-encoded 8-bit gray, (H, W) uint8."""
        return to_uint8_srgb(self.gray)


def resolve_material(material) -> Material:
    """A Material from a Material, a built-in material's name, or None (the default)."""
    if material is None:
        return get_material(DEFAULT_MATERIAL)
    if isinstance(material, str):
        return get_material(material)
    if not isinstance(material, Material):
        raise InputError(f"material must be a Material or a built-in name, got {type(material).__name__}")
    return material


def _faces_camera(normals: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Face normals flipped, where needed, to face against the ray (towards the camera)."""
    flip = np.einsum("ij,ij->i", normals, directions) > 0
    return np.where(flip[:, None], -normals, normals)


def _onto_planes(mesh, triangles: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Hit points moved exactly onto their triangles' planes (embree's distances are float32)."""
    v0 = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)[triangles, 0]]
    return points - np.einsum("ij,ij->i", points - v0, normals)[:, None] * normals


def shade_ao(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    *,
    material: Material,
    ambient: float,
    light: DirectionalLight | None,
    bounces: int | None,
    supersample: int,
    n_rays: int,
    spp: int,
    background: float,
    seed: int,
    denoise_px: float = 0.0,
) -> ShadedImage:
    """The ``ao`` engine (see the module docstring); ``spp`` and ``denoise_px`` are not used
    (its supersamples average gray over each pixel)."""
    from skimage.transform import downscale_local_mean  # scikit-image costs 0.5 s to import

    s = supersample
    origins, directions = camera.rays(s)
    engine = engine_for(mesh)
    hits = engine.first_hit(origins, directions)
    hit = hits.hit
    gray = np.full(len(origins), float(background))
    if np.any(hit):
        d = directions[hit]
        normals = _faces_camera(hits.normals[hit], d)
        points = _onto_planes(mesh, hits.triangle[hit], hits.points[hit], normals)
        E = np.zeros(len(points))
        lit = light is not None and light.irradiance > 0
        if lit:
            sky, lamp = lamp_irradiance(
                mesh, points, normals, light.direction, albedo=material.albedo, bounces=bounces, n_rays=n_rays,
                seed=seed,
            )
            E += ambient * sky + light.irradiance * lamp[0]
        elif ambient > 0:
            E += ambient * irradiance(
                mesh, points, normals, albedo=material.albedo, bounces=bounces, n_rays=n_rays, seed=seed
            )
        gray[hit] = material.gray(E)
    H, W = camera.shape

    def box(a: np.ndarray) -> np.ndarray:  # the supersampled image to pixels
        return downscale_local_mean(a.reshape(H * s, W * s), (s, s))

    return ShadedImage(gray=box(gray), coverage=box(hit.astype(np.float64)))


def shade_path(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    *,
    material: Material,
    ambient: float,
    light: DirectionalLight | None,
    bounces: int | None,
    supersample: int,
    n_rays: int,
    spp: int,
    background: float,
    seed: int,
    denoise_px: float = 0.0,
) -> ShadedImage:
    """The ``path`` engine (see the module docstring); ``supersample`` and ``n_rays`` are not
    used (Mitsuba's ``spp`` samples spread over each pixel's area)."""
    result = path_radiance(
        mesh, camera, albedo=material.albedo, ambient=ambient, light=light, bounces=bounces, spp=spp, seed=seed
    )
    alpha = result.alpha.astype(np.float64)
    E = path_irradiance(result.radiance, alpha, material.albedo)
    if denoise_px > 0:
        from sim.denoise import smooth_on_surfaces, surface_guide

        E = smooth_on_surfaces(E, surface_guide(mesh, camera), sigma_px=denoise_px, weight=alpha)
    return _shaded_path(E, alpha, material, background)


def path_irradiance(radiance: np.ndarray, alpha: np.ndarray, albedo: float) -> np.ndarray:
    """Irradiance relative to the open sky per pixel of a path trace (:func:`sim.path.path_radiance`):
    its radiance is premultiplied by coverage, so E = radiance / (albedo * alpha); 0 off the mesh."""
    alpha = np.asarray(alpha, dtype=np.float64)
    covered = alpha > 0
    E = np.zeros_like(alpha)
    E[covered] = np.maximum(np.asarray(radiance)[covered], 0.0) / (albedo * alpha[covered])
    return E


def _shaded_path(E: np.ndarray, alpha: np.ndarray, material: Material, background: float) -> ShadedImage:
    """The material's gray of irradiance ``E``, the background mixed in by coverage ``alpha``."""
    covered = alpha > 0
    gray = np.full_like(alpha, float(background))
    gray[covered] = alpha[covered] * material.gray(E[covered]) + (1.0 - alpha[covered]) * background
    return ShadedImage(gray=gray, coverage=alpha)


#: Render engines by name: functions (mesh, camera, **settings) -> ShadedImage.
RENDER_ENGINES: dict[str, Callable[..., ShadedImage]] = {"ao": shade_ao, "path": shade_path}


def _nonneg(value, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number >= 0, got {value!r}") from None
    if not (math.isfinite(number) and number >= 0):
        raise InputError(f"{name} must be a finite number >= 0, got {value!r}")
    return number


def render(
    mesh: "trimesh.Trimesh",
    camera: Camera,
    *,
    engine: str = DEFAULT_ENGINE,
    material=None,
    ambient: float = 1.0,
    light: DirectionalLight | None = None,
    supersample: int = DEFAULT_SUPERSAMPLE,
    n_rays: int = RENDER_N_RAYS,
    bounces=BOUNCES_FROM_MATERIAL,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    background: float = 0.0,
    seed: int = 0,
    spp: int = DEFAULT_SPP,
    denoise_px: float = 0.0,
) -> Render:
    """Render a gray image of ``mesh`` seen by ``camera``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    camera : Camera
    engine : {"ao", "path"}
        Our embree engine or the Mitsuba path tracer (see the module docstring).
    material : Material, str or None
        A Material, a built-in material's name, or None for ``DEFAULT_MATERIAL``.
    ambient : float >= 0
        Radiance of the uniform sky; 1 gives an open flat surface E = 1.
    light : DirectionalLight or None
        Optional distant light, irradiance relative to the sky.
    supersample : int >= 1
        Camera samples per pixel along each axis (ao engine).
    n_rays : int >= 1
        Hemisphere rays per camera sample (ao engine); the sampling error of a sample's
        AO is at most about ``0.5 / sqrt(n_rays)``.
    bounces : "material", int >= 0 or None
        Inter-reflections after the first hit: ``"material"`` (default) uses
        ``material.bounces``; 0 is AO (Mitsuba ``max_depth = 2``); None converges.
    noise_sigma : float >= 0
        Standard deviation of additive Gaussian sensor noise (linear gray), seeded.
    blur_sigma_px : float >= 0
        Standard deviation of a Gaussian blur (pixels), before the noise.
    background : float in [0, 1]
        Gray of pixels that miss the mesh.
    seed : int >= 0
        Seed of the direction sets (ao), of Mitsuba's sampler (path) and of the noise.
    spp : int >= 1
        Samples per pixel (path engine).
    denoise_px : float >= 0
        Path engine: the irradiance smoothed over this many pixels (sigma) within each
        surface the pixels see, before the material's curve (:func:`sim.denoise.smooth_on_surfaces`;
        :data:`sim.denoise.PATH_DENOISE_PX` evens out the Monte Carlo noise of a few dozen
        samples); 0: none. Not a camera's blur.

    Returns
    -------
    Render
        ``gray`` (H, W) linear in [0, 1]; ``to_uint8()`` gives the sRGB 8-bit image.
    """
    start = time.perf_counter()
    validate_method(engine, RENDER_ENGINES, "render engine")
    check_mesh(mesh)
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a sim.camera.Camera, got {type(camera).__name__}")
    mat = resolve_material(material)
    if isinstance(bounces, str):
        if bounces != BOUNCES_FROM_MATERIAL:
            raise InputError(f"bounces must be {BOUNCES_FROM_MATERIAL!r}, None or an integer >= 0, got {bounces!r}")
        bounces = mat.bounces
    elif bounces is not None and (isinstance(bounces, bool) or not isinstance(bounces, (int, np.integer)) or bounces < 0):
        raise InputError(f"bounces must be {BOUNCES_FROM_MATERIAL!r}, None or an integer >= 0, got {bounces!r}")
    bounces = None if bounces is None else int(bounces)
    if light is not None and not isinstance(light, DirectionalLight):
        raise InputError(f"light must be a DirectionalLight or None, got {type(light).__name__}")
    ambient = _nonneg(ambient, "ambient")
    noise_sigma = _nonneg(noise_sigma, "noise_sigma")
    blur_sigma_px = _nonneg(blur_sigma_px, "blur_sigma_px")
    denoise_px = _nonneg(denoise_px, "denoise_px")
    background = _nonneg(background, "background")
    if background > 1:
        raise InputError(f"background must be a gray in [0, 1], got {background!r}")
    supersample = check_positive_int(supersample, "supersample")
    n_rays = check_positive_int(n_rays, "n_rays")
    spp = check_positive_int(spp, "spp")
    seed = check_seed(seed)

    shaded = RENDER_ENGINES[engine](
        mesh, camera, material=mat, ambient=ambient, light=light, bounces=bounces,
        supersample=supersample, n_rays=n_rays, spp=spp, background=background, seed=seed, denoise_px=denoise_px,
    )
    return _finished(shaded, start, engine=engine, camera=camera, material=mat, ambient=ambient, light=light,
                     bounces=bounces, supersample=supersample, samples=n_rays if engine == "ao" else spp,
                     noise_sigma=noise_sigma, blur_sigma_px=blur_sigma_px, background=background, seed=seed,
                     denoise_px=denoise_px)


def path_render_of(
    irradiance: np.ndarray,
    coverage: np.ndarray,
    camera: Camera,
    *,
    material,
    spp: int,
    seed: int = 0,
    ambient: float = 1.0,
    light: DirectionalLight | None = None,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    background: float = 0.0,
    denoise_px: float = 0.0,
) -> Render:
    """The :class:`Render` that :func:`render` with ``engine="path"`` makes, of a path trace made already.

    ``irradiance`` (H, W) is the trace's E per pixel (:func:`path_irradiance`), smoothed by
    ``denoise_px`` already if that is given; ``coverage`` its alpha; ``camera``, ``spp``,
    ``seed``, ``ambient`` and ``light`` what it was traced with (reported in the settings).
    Then as :func:`render`: the material's gray, blur, noise, clipping. For a caller that
    traced the fields of several lights at once (:func:`protocols.report.conditions_check`)
    and wants the render under one of them without tracing it again.
    """
    start = time.perf_counter()
    mat = resolve_material(material)
    E = np.asarray(irradiance, dtype=np.float64)
    alpha = np.asarray(coverage, dtype=np.float64)
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a sim.camera.Camera, got {type(camera).__name__}")
    if E.shape != alpha.shape or E.shape != camera.shape:
        raise InputError(f"irradiance and coverage must have the camera's {camera.shape} pixels, "
                         f"got {E.shape} and {alpha.shape}")
    background = _nonneg(background, "background")
    if background > 1:
        raise InputError(f"background must be a gray in [0, 1], got {background!r}")
    shaded = _shaded_path(E, alpha, mat, background)
    return _finished(shaded, start, engine="path", camera=camera, material=mat, ambient=_nonneg(ambient, "ambient"),
                     light=light, bounces=mat.bounces, supersample=1, samples=check_positive_int(spp, "spp"),
                     noise_sigma=_nonneg(noise_sigma, "noise_sigma"),
                     blur_sigma_px=_nonneg(blur_sigma_px, "blur_sigma_px"), background=background,
                     seed=check_seed(seed), denoise_px=_nonneg(denoise_px, "denoise_px"))


def _finished(shaded: ShadedImage, start: float, *, engine: str, camera: Camera, material: Material, ambient: float,
              light, bounces, supersample: int, samples: int, noise_sigma: float, blur_sigma_px: float,
              background: float, seed: int, denoise_px: float) -> Render:
    """An engine's shaded image blurred, with sensor noise, clipped, and its settings: the :class:`Render`."""
    gray = shaded.gray
    if blur_sigma_px > 0:
        from scipy.ndimage import gaussian_filter

        gray = gaussian_filter(gray, blur_sigma_px, mode="nearest")
    if noise_sigma > 0:
        rng = np.random.default_rng([seed, NOISE_STREAM])
        gray = gray + rng.normal(0.0, noise_sigma, gray.shape)
    gray = np.clip(gray, 0.0, 1.0)
    settings = {
        "ambient": ambient,
        "light": None if light is None else {"direction": list(light.direction), "irradiance": light.irradiance},
        "supersample": supersample if engine == "ao" else None,
        "noise_sigma": noise_sigma,
        "blur_sigma_px": blur_sigma_px,
        "denoise_px": denoise_px if engine == "path" else None,
        "mitsuba_variant": load_mitsuba().variant() if engine == "path" else None,
        "background": background,
        "seed": seed,
    }
    return Render(
        gray=gray,
        hit=shaded.coverage >= 0.5,
        coverage=shaded.coverage,
        engine=engine,
        camera=camera,
        material=material,
        bounces=bounces,
        samples=samples,
        seconds=time.perf_counter() - start,
        settings=settings,
    )
