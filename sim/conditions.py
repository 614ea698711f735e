"""Viewing conditions as data: the light on a code and the camera that photographs it.

Frozen records, checked where they are made, in the vocabulary of decode-rate studies
(:data:`protocols.study.RENDER_FACTORS`: ``ambient``, ``light_irradiance``,
``light_elevation_deg``, ``light_azimuth_deg``, ``tilt_deg``, ``px_per_module``,
``noise_sigma``, ``blur_sigma_px``):

- :class:`Lamp`: a directional light, ``elevation_deg`` above the code's plane and
  ``azimuth_deg`` in it (0 towards the image right ``u``, 90 towards the image top ``v``),
  ``irradiance`` on a surface facing it relative to the open sky's.
- :class:`Lighting`: the uniform sky (``ambient``, 1 = the open sky of shadowqr's
  irradiance) plus zero or more lamps.
- :class:`CameraModel`: pixels a module, lens blur, sensor noise, response (``srgb``) and
  JPEG quality (None: stored losslessly, as a raw sensor's frame).
- :class:`View`: where the camera stands: ``tilt_deg`` off the view direction, towards
  ``azimuth_deg`` (:meth:`sim.camera.Camera.view_along`).

Exposure: a camera exposes for the scene. Every lighting is taken with the open flat
surface of the code's plane at the same gray as under the sky alone: irradiances are
divided by :attr:`Lighting.open_irradiance` (``ambient + sum of irradiance * sin(elevation)``)
before the response curve sees them (:func:`exposed_irradiance`). A lamp's irradiance so
enters every response curve as the sky's does.

:func:`photograph` turns a linear gray image into what a camera of the model stores:
resampled to its pixels a module, blurred, noisy, sRGB-encoded 8-bit, JPEG-compressed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.color import to_uint8_srgb
from sim.errors import InputError
from sim.checks import check_finite

__all__ = [
    "RESPONSES",
    "MAX_TILT_DEG",
    "MIN_PX_PER_MODULE",
    "NOISE_STREAM",
    "Lamp",
    "Lighting",
    "CameraModel",
    "View",
    "lamp_direction",
    "exposed_irradiance",
    "photograph",
]

#: Camera responses: how linear light becomes the stored 8-bit value.
RESPONSES = ("srgb",)
#: Largest view tilt off the view direction (degrees), as studies allow.
MAX_TILT_DEG = 60.0
#: Fewest pixels a module a camera may have (decoders need about 3).
MIN_PX_PER_MODULE = 3.0
#: Second seed word of the sensor noise of :func:`photograph` (independent of ray sets).
NOISE_STREAM = 0x5E46


_number = check_finite


def _name(value, what: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"{what} name must be a non-empty text, got {value!r}")
    return value.strip()


@dataclass(frozen=True)
class Lamp:
    """A directional lamp in the code's frame.

    Parameters
    ----------
    elevation_deg : float in (0, 90], degrees
        Above the code's plane (90: straight along the surface normal). A lamp at or
        below the horizon lights nothing of the code and is refused.
    azimuth_deg : float, degrees
        In the code's plane, 0 towards the image right, 90 towards the image top; kept
        in [0, 360).
    irradiance : float >= 0
        On a surface facing the lamp, relative to the open sky (1/3: a third of the sky).
    """

    elevation_deg: float
    azimuth_deg: float = 0.0
    irradiance: float = 1.0 / 3.0

    def __post_init__(self):
        el = _number(self.elevation_deg, "lamp elevation_deg")
        if not 0.0 < el <= 90.0:
            raise InputError(
                f"lamp elevation_deg must be above the horizon, 0 < elevation <= 90 degrees, got {self.elevation_deg!r}"
            )
        az = _number(self.azimuth_deg, "lamp azimuth_deg") % 360.0
        k = _number(self.irradiance, "lamp irradiance")
        if k < 0:
            raise InputError(f"lamp irradiance must be >= 0 (relative to the sky), got {self.irradiance!r}")
        object.__setattr__(self, "elevation_deg", el)
        object.__setattr__(self, "azimuth_deg", az)
        object.__setattr__(self, "irradiance", k)

    def local_direction(self) -> np.ndarray:
        """(3,) float: unit vector towards the lamp in the code's (u, v, n) frame."""
        el, az = math.radians(self.elevation_deg), math.radians(self.azimuth_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def lamp_direction(lamp: Lamp, u, v, n) -> np.ndarray:
    """(3,) float: the world direction towards ``lamp`` for a code with image right ``u``,
    image top ``v`` and outward normal ``n`` (unit vectors, mm frame)."""
    a, b, c = lamp.local_direction()
    d = a * np.asarray(u, dtype=np.float64) + b * np.asarray(v, dtype=np.float64) + c * np.asarray(n, dtype=np.float64)
    return d / np.linalg.norm(d)


@dataclass(frozen=True)
class Lighting:
    """The uniform sky plus zero or more lamps.

    Parameters
    ----------
    name : str
    ambient : float >= 0
        Radiance of the uniform sky; 1 gives an open flat surface irradiance 1.
    lamps : tuple of Lamp
    """

    name: str
    ambient: float = 1.0
    lamps: tuple[Lamp, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "name", _name(self.name, "lighting"))
        amb = _number(self.ambient, f"lighting {self.name!r} ambient")
        if amb < 0:
            raise InputError(f"lighting {self.name!r}: ambient must be >= 0, got {self.ambient!r}")
        lamps = tuple(self.lamps)
        if not all(isinstance(x, Lamp) for x in lamps):
            raise InputError(f"lighting {self.name!r}: lamps must be Lamp records")
        object.__setattr__(self, "ambient", amb)
        object.__setattr__(self, "lamps", lamps)
        if self.open_irradiance <= 0:
            raise InputError(f"lighting {self.name!r} gives the code no light: raise ambient or add a lamp")

    @property
    def open_irradiance(self) -> float:
        """Irradiance on an open flat surface of the code's plane: ambient + sum k sin(elevation)."""
        return self.ambient + sum(x.irradiance * math.sin(math.radians(x.elevation_deg)) for x in self.lamps)

    def describe(self) -> str:
        """``sky`` or ``sky + lamp 60 deg from 240 deg at 0.33``, for people."""
        parts = ["sky" if self.ambient == 1.0 else f"sky x{self.ambient:g}"]
        parts += [f"lamp {x.elevation_deg:g} deg from {x.azimuth_deg:g} deg at {x.irradiance:.2g}" for x in self.lamps]
        return " + ".join(parts)


def exposed_irradiance(sky, lamps, lighting: Lighting) -> np.ndarray:
    """The irradiance a camera exposed for ``lighting`` hands to the response curve.

    Parameters
    ----------
    sky : (...) float
        Irradiance under the unit sky (relative to open sky, with inter-reflection where
        the material has it).
    lamps : (m, ...) float
        Irradiance under each of the lighting's ``m`` lamps at unit irradiance, direct and
        bounced, in ``lighting.lamps`` order.
    lighting : Lighting

    Returns
    -------
    (...) float
        ``(ambient * sky + sum k_i lamp_i) / open_irradiance``: 1 on an open flat
        surface of the code's plane under every lighting.
    """
    E = lighting.ambient * np.asarray(sky, dtype=np.float64)
    lamps = np.asarray(lamps, dtype=np.float64)
    if len(lighting.lamps):
        if lamps.shape[0] != len(lighting.lamps):
            raise InputError(f"lamps must hold one irradiance field per lamp ({len(lighting.lamps)}), got {lamps.shape[0]}")
        for k, field in zip(lighting.lamps, lamps):
            E = E + k.irradiance * field
    return E / lighting.open_irradiance


@dataclass(frozen=True)
class CameraModel:
    """A camera: sampling, optics, sensor and how it stores the image.

    Parameters
    ----------
    name : str
    px_per_module : float >= 3
        Pixels a module side (the camera's distance and resolution).
    blur_sigma_px : float >= 0
        Gaussian sigma of the lens and demosaicing blur, in the camera's pixels.
    noise_sigma : float >= 0
        Additive Gaussian sensor noise, linear gray (0.01: 1 % of full scale).
    response : {'srgb'}
        How linear light becomes 8-bit values.
    jpeg_quality : int in [1, 100] or None
        JPEG quality of the stored image; None stores it losslessly (a raw sensor).
    """

    name: str
    px_per_module: float = 8.0
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0
    response: str = "srgb"
    jpeg_quality: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "name", _name(self.name, "camera"))
        where = f"camera {self.name!r}"
        px = _number(self.px_per_module, f"{where} px_per_module")
        if px < MIN_PX_PER_MODULE:
            raise InputError(f"{where}: px_per_module must be >= {MIN_PX_PER_MODULE:g}, got {self.px_per_module!r}")
        for field_name in ("blur_sigma_px", "noise_sigma"):
            value = _number(getattr(self, field_name), f"{where} {field_name}")
            if value < 0:
                raise InputError(f"{where}: {field_name} must be >= 0, got {getattr(self, field_name)!r}")
            object.__setattr__(self, field_name, value)
        if self.response not in RESPONSES:
            raise InputError(f"{where}: response must be one of {', '.join(RESPONSES)}, got {self.response!r}")
        q = self.jpeg_quality
        if q is not None:
            if isinstance(q, bool) or not isinstance(q, (int, np.integer)) or not 1 <= q <= 100:
                raise InputError(f"{where}: jpeg_quality must be an integer 1-100 or absent (lossless), got {q!r}")
            object.__setattr__(self, "jpeg_quality", int(q))
        object.__setattr__(self, "px_per_module", px)

    def describe(self) -> str:
        jpeg = "lossless" if self.jpeg_quality is None else f"JPEG {self.jpeg_quality}"
        return (f"{self.name}: {self.px_per_module:g} px a module, blur {self.blur_sigma_px:g} px, "
                f"noise {self.noise_sigma:g}, {self.response}, {jpeg}")


@dataclass(frozen=True)
class View:
    """Where the camera stands: ``tilt_deg`` in [0, 60] off the view direction, towards
    ``azimuth_deg`` (0: the camera moves towards the image bottom; :meth:`sim.camera.Camera.view_along`)."""

    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0

    def __post_init__(self):
        tilt = _number(self.tilt_deg, "view tilt_deg")
        if not 0.0 <= tilt <= MAX_TILT_DEG:
            raise InputError(f"view tilt_deg must be in [0, {MAX_TILT_DEG:g}] degrees, got {self.tilt_deg!r}")
        object.__setattr__(self, "tilt_deg", tilt)
        object.__setattr__(self, "azimuth_deg", _number(self.azimuth_deg, "view azimuth_deg") % 360.0)

    def describe(self) -> str:
        return "straight on" if self.tilt_deg == 0 else f"{self.tilt_deg:g} deg off axis towards {self.azimuth_deg:g} deg"


def photograph(gray, camera: CameraModel, *, scale: float = 1.0, seed: int = 0) -> np.ndarray:
    """What ``camera`` stores of a linear gray image: (H', W') uint8, sRGB-encoded.

    Parameters
    ----------
    gray : (H, W) float, linear gray in [0, 1]
        The light reaching the camera, e.g. a render at ``px_per_module / scale`` pixels a module.
    camera : CameraModel
    scale : float in (0, 1]
        Resampling factor to the camera's pixels (area average: a sensor integrates
        over its pixels); 1 keeps the size.
    seed : int >= 0
        Seed of the sensor noise.

    Returns
    -------
    (H', W') uint8
        Resampled, blurred (``blur_sigma_px``, camera pixels), noisy, clipped,
        sRGB-encoded, then JPEG-compressed and decoded back when ``jpeg_quality`` is set.
    """
    import cv2
    from scipy.ndimage import gaussian_filter

    g = np.asarray(gray, dtype=np.float64)
    if g.ndim != 2 or g.size == 0:
        raise InputError(f"gray must be a (H, W) image, got shape {g.shape}")
    scale = _number(scale, "scale")
    if not 0.0 < scale <= 1.0:
        raise InputError(f"scale must be in (0, 1] (the camera's pixels per rendered pixel), got {scale!r}")
    if scale < 1.0:
        h, w = g.shape
        size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
    if camera.blur_sigma_px > 0:
        g = gaussian_filter(g, camera.blur_sigma_px, mode="nearest")
    if camera.noise_sigma > 0:
        g = g + np.random.default_rng([int(seed), NOISE_STREAM]).normal(0.0, camera.noise_sigma, g.shape)
    out = to_uint8_srgb(np.clip(g, 0.0, 1.0))
    if camera.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [int(cv2.IMWRITE_JPEG_QUALITY), camera.jpeg_quality])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out
