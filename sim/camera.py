"""Cameras: orthographic and perspective pinhole models that make rays and project points.

A :class:`Camera` is a value: its pose (eye, forward, up), its projection and its
resolution. Images are row-major with row 0 at the top; pixel ``(row i, col j)`` covers
the continuous square ``[j, j + 1) x [i, i + 1)`` of image coordinates ``(x, y)``, so its
centre is at ``(j + 0.5, i + 0.5)``; :meth:`Camera.project` returns coordinates with pixel
centres at integers, ``(x, y) = (j, i)``, as OpenCV and scikit-image index them.

The camera frame: ``forward`` is the viewing direction, ``up`` points to the top of the
image, ``right = forward x up`` to its right. Units are mm.

Examples
--------
>>> cam = Camera.look_at((0, 0, 10), (0, 0, 0), width_mm=8.0, resolution=(4, 4))
>>> origins, directions = cam.rays()
>>> origins.shape, directions[0].tolist()
((16, 3), [0.0, 0.0, -1.0])
>>> cam.project([[0.0, 0.0, 0.0]]).tolist()
[[1.5, 1.5]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.errors import InputError
from sim.checks import as_direction, as_points, as_vector, check_positive_int, validate_method

__all__ = [
    "Camera",
    "PROJECTIONS",
    "DEFAULT_RESOLUTION",
    "DEFAULT_UP",
    "FALLBACK_UP",
    "rotate_about_axis",
]

#: The projections a camera can have.
PROJECTIONS = ("orthographic", "perspective")
#: Default image size (width_px, height_px).
DEFAULT_RESOLUTION = (320, 320)
#: Default world "up" hint: +Z (the top of the image points as close to +Z as it can).
DEFAULT_UP = (0.0, 0.0, 1.0)
#: Up hint used when the view direction is (anti)parallel to the given up hint: +Y, so a
#: view straight down -Z shows +X to the right and +Y to the top.
FALLBACK_UP = (0.0, 1.0, 0.0)
#: An up hint closer than this (|cos|) to the view direction is replaced by FALLBACK_UP.
_PARALLEL_COS = 1.0 - 1e-9


def _resolution(resolution) -> tuple[int, int]:
    try:
        width_px, height_px = resolution
    except (TypeError, ValueError):
        raise InputError(f"resolution must be (width_px, height_px), got {resolution!r}") from None
    return (check_positive_int(width_px, "resolution width_px"), check_positive_int(height_px, "resolution height_px"))


def _frame(forward: np.ndarray, up_hint) -> tuple[np.ndarray, np.ndarray]:
    """Return (forward, up) orthonormal, with ``up`` the hint made perpendicular to forward."""
    hint = as_direction(DEFAULT_UP if up_hint is None else up_hint, "up")
    if abs(float(hint @ forward)) > _PARALLEL_COS:
        if up_hint is not None:
            raise InputError("up is parallel to the view direction; give an up that is not")
        hint = np.asarray(FALLBACK_UP)
    up = hint - (hint @ forward) * forward
    return forward, up / np.linalg.norm(up)


def rotate_about_axis(vectors, axis, angle_deg: float) -> np.ndarray:
    """Rotate vectors about a unit axis by an angle, right-hand rule (Rodrigues).

    Parameters
    ----------
    vectors : (3,) or (n, 3) float
    axis : (3,) float, any non-zero length
    angle_deg : float, degrees

    Returns
    -------
    (3,) or (n, 3) float, the rotated vectors.
    """
    k = as_direction(axis, "axis")
    v = np.asarray(vectors, dtype=np.float64)
    a = math.radians(angle_deg)
    return v * math.cos(a) + np.cross(k, v) * math.sin(a) + np.outer(v @ k, k).reshape(v.shape) * (1 - math.cos(a))


@dataclass(frozen=True)
class Camera:
    """A pinhole (perspective) or orthographic camera.

    Build one with :meth:`look_at` or :meth:`view_along`; the constructor checks and
    orthonormalises what it is given.

    Attributes
    ----------
    eye : (3,) float tuple, mm
        Centre of projection (perspective) or centre of the image plane (orthographic);
        orthographic rays start on the plane through ``eye`` perpendicular to ``forward``.
    forward : (3,) float tuple, unit
        Viewing direction.
    up : (3,) float tuple, unit, perpendicular to ``forward``
        Direction to the top of the image (row 0).
    width_px, height_px : int >= 1
        Image size in pixels.
    projection : {"orthographic", "perspective"}
    width_mm : float > 0 or None
        Width of the orthographic view (mm); its height is ``width_mm * height_px / width_px``
        (square pixels).
    fov_deg : float in (0, 180) or None
        Vertical field of view of the perspective camera (degrees), as Mitsuba's
        ``fov_axis = "y"``.
    """

    eye: tuple[float, float, float]
    forward: tuple[float, float, float]
    up: tuple[float, float, float]
    width_px: int
    height_px: int
    projection: str = "orthographic"
    width_mm: float | None = None
    fov_deg: float | None = None

    def __post_init__(self):
        validate_method(self.projection, PROJECTIONS, "projection")
        width_px, height_px = _resolution((self.width_px, self.height_px))
        eye = as_vector(self.eye, "eye")
        forward = as_direction(self.forward, "forward")
        up_in = as_direction(self.up, "up")
        if abs(float(up_in @ forward)) > _PARALLEL_COS:
            raise InputError("up is parallel to forward; give an up that is not")
        forward, up = _frame(forward, up_in)
        if self.projection == "orthographic":
            if self.fov_deg is not None:
                raise InputError("an orthographic camera takes width_mm, not fov_deg")
            if self.width_mm is None or not (math.isfinite(self.width_mm) and self.width_mm > 0):
                raise InputError(f"an orthographic camera needs width_mm > 0, got {self.width_mm!r}")
            object.__setattr__(self, "width_mm", float(self.width_mm))
        else:
            if self.width_mm is not None:
                raise InputError("a perspective camera takes fov_deg, not width_mm")
            if self.fov_deg is None or not (math.isfinite(self.fov_deg) and 0 < self.fov_deg < 180):
                raise InputError(f"a perspective camera needs 0 < fov_deg < 180, got {self.fov_deg!r}")
            object.__setattr__(self, "fov_deg", float(self.fov_deg))
        object.__setattr__(self, "eye", tuple(float(c) for c in eye))
        object.__setattr__(self, "forward", tuple(float(c) for c in forward))
        object.__setattr__(self, "up", tuple(float(c) for c in up))
        object.__setattr__(self, "width_px", width_px)
        object.__setattr__(self, "height_px", height_px)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=None,
        *,
        resolution=DEFAULT_RESOLUTION,
        width_mm: float | None = None,
        fov_deg: float | None = None,
    ) -> "Camera":
        """A camera at ``eye`` looking at ``target``.

        Parameters
        ----------
        eye, target : (3,) float, mm
        up : (3,) float or None
            Hint for the top of the image; None uses +Z, or +Y when looking along Z.
        resolution : (width_px, height_px)
        width_mm : float, mm
            Orthographic view width. Give exactly one of ``width_mm`` and ``fov_deg``.
        fov_deg : float, degrees
            Vertical field of view of a perspective camera.
        """
        eye = as_vector(eye, "eye")
        target = as_vector(target, "target")
        if np.linalg.norm(target - eye) < 1e-12:
            raise InputError("eye and target coincide; place the eye away from the target")
        forward, up_vec = _frame(as_direction(target - eye, "target - eye"), up)
        return cls._make(eye, forward, up_vec, resolution, width_mm, fov_deg)

    @classmethod
    def view_along(
        cls,
        target,
        direction,
        *,
        distance: float,
        tilt_deg: float = 0.0,
        azimuth_deg: float = 0.0,
        tilt_axis=None,
        up=None,
        resolution=DEFAULT_RESOLUTION,
        width_mm: float | None = None,
        fov_deg: float | None = None,
    ) -> "Camera":
        """View ``target`` along ``direction``, tilted by ``tilt_deg``.

        The untilted camera looks along ``direction`` at ``target`` from ``distance``
        away, with the top of its image towards ``up``. The tilted camera is that camera
        rotated about ``target`` by ``tilt_deg`` (right-hand rule) around an axis
        perpendicular to ``direction``: by default the untilted camera's ``right`` axis
        turned by ``azimuth_deg`` towards its ``up`` axis. With ``azimuth_deg = 0`` a
        positive tilt lowers the camera towards the bottom of the image (the subject is
        seen from its image-bottom side, as a photographer stepping back and down would).

        Parameters
        ----------
        target : (3,) float, mm
            Point the camera looks at (it stays at the image centre under tilt).
        direction : (3,) float, non-zero
            Viewing direction before tilt (e.g. (0, 0, -1) to look down on a plate).
        distance : float > 0, mm
            Distance from the eye to the target.
        tilt_deg : float, degrees
        azimuth_deg : float, degrees
            Which way the tilt goes, as above; ignored when ``tilt_axis`` is given.
        tilt_axis : (3,) float or None
            Explicit rotation axis; its part along ``direction`` is removed.
        up : (3,) float or None
            Hint for the image top; None uses +Z, or +Y when looking along Z.
        resolution, width_mm, fov_deg
            As :meth:`look_at`.
        """
        target = as_vector(target, "target")
        forward, up_vec = _frame(as_direction(direction, "direction"), up)
        if not (math.isfinite(distance) and distance > 0):
            raise InputError(f"distance must be > 0 mm, got {distance!r}")
        for name, value in (("tilt_deg", tilt_deg), ("azimuth_deg", azimuth_deg)):
            if not math.isfinite(value):
                raise InputError(f"{name} must be a finite angle in degrees, got {value!r}")
        right = np.cross(forward, up_vec)
        if tilt_axis is None:
            a = math.radians(azimuth_deg)
            axis = math.cos(a) * right + math.sin(a) * up_vec
        else:
            axis = as_vector(tilt_axis, "tilt_axis")
            axis = axis - (axis @ forward) * forward
            if np.linalg.norm(axis) < 1e-9:
                raise InputError("tilt_axis is parallel to the view direction; give one perpendicular to it")
        if tilt_deg != 0.0:
            forward = rotate_about_axis(forward, axis, tilt_deg)
            up_vec = rotate_about_axis(up_vec, axis, tilt_deg)
        eye = target - distance * forward
        return cls._make(eye, forward, up_vec, resolution, width_mm, fov_deg)

    @classmethod
    def _make(cls, eye, forward, up, resolution, width_mm, fov_deg) -> "Camera":
        width_px, height_px = _resolution(resolution)
        if (width_mm is None) == (fov_deg is None):
            raise InputError("give exactly one of width_mm (orthographic) and fov_deg (perspective)")
        projection = "orthographic" if fov_deg is None else "perspective"
        return cls(
            eye=tuple(eye), forward=tuple(forward), up=tuple(up), width_px=width_px, height_px=height_px,
            projection=projection, width_mm=width_mm, fov_deg=fov_deg,
        )

    # ------------------------------------------------------------------ geometry
    @property
    def right(self) -> tuple[float, float, float]:
        """Unit vector to the right of the image, ``forward x up``."""
        return tuple(float(c) for c in np.cross(self.forward, self.up))

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height_px, width_px)``, as numpy arrays of it have."""
        return (self.height_px, self.width_px)

    @property
    def height_mm(self) -> float | None:
        """Height of the orthographic view (mm); None for perspective."""
        return None if self.width_mm is None else self.width_mm * self.height_px / self.width_px

    @property
    def pixel_mm(self) -> float | None:
        """Pixel pitch of the orthographic view (mm); None for perspective."""
        return None if self.width_mm is None else self.width_mm / self.width_px

    def _half_extents(self) -> tuple[float, float]:
        """Half width and half height of the view: in mm (orthographic) or tan (perspective)."""
        aspect = self.width_px / self.height_px
        if self.projection == "orthographic":
            return self.width_mm / 2, self.width_mm / 2 / aspect
        t = math.tan(math.radians(self.fov_deg) / 2)
        return t * aspect, t

    def rays(self, supersample: int = 1, *, jitter: bool = False, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Camera rays through a grid of ``supersample x supersample`` samples per pixel.

        Parameters
        ----------
        supersample : int >= 1
            Samples per pixel along each axis.
        jitter : bool
            Place each sample uniformly at random inside its sub-pixel cell (seeded)
            instead of at the cell centre.
        seed : int
            Seed of the jitter.

        Returns
        -------
        origins : (n, 3) float, mm
        directions : (n, 3) float, unit
            ``n = height_px * s * width_px * s``, row-major over the supersampled image of
            shape ``(height_px * s, width_px * s)`` (row 0 at the top), so
            ``skimage.transform.downscale_local_mean(values.reshape(H * s, W * s), (s, s))``
            box-averages to pixels.
        """
        s = check_positive_int(supersample, "supersample")
        rows, cols = self.height_px * s, self.width_px * s
        v, u = np.mgrid[0:rows, 0:cols].astype(np.float64)
        if jitter:
            rng = np.random.default_rng(seed)
            u += rng.random(u.shape)
            v += rng.random(v.shape)
        else:
            u += 0.5
            v += 0.5
        # normalised device coordinates in [-1, 1], y up
        x = (2.0 * u / cols - 1.0).ravel()
        y = (1.0 - 2.0 * v / rows).ravel()
        hx, hy = self._half_extents()
        eye, fwd, up, right = (np.asarray(a) for a in (self.eye, self.forward, self.up, self.right))
        offsets = np.outer(x * hx, right) + np.outer(y * hy, up)
        n = x.size
        if self.projection == "orthographic":
            origins = eye + offsets
            directions = np.broadcast_to(fwd, (n, 3)).copy()
        else:
            origins = np.broadcast_to(eye, (n, 3)).copy()
            directions = fwd + offsets
            directions /= np.linalg.norm(directions, axis=1)[:, None]
        return np.ascontiguousarray(origins), np.ascontiguousarray(directions)

    def depth(self, points) -> np.ndarray:
        """Distance of points in front of the eye along ``forward`` (mm), shape (n,)."""
        p = as_points(points, "points")
        return (p - np.asarray(self.eye)) @ np.asarray(self.forward)

    def project(self, points) -> np.ndarray:
        """Image coordinates of world points.

        Parameters
        ----------
        points : (n, 3) float, mm

        Returns
        -------
        (n, 2) float
            ``(x, y)`` = (column, row) with pixel centres at integers: the centre of pixel
            ``(row i, col j)`` is ``(j, i)``. Points behind a perspective camera's eye (or
            on its plane) give nan. Points outside the view give coordinates outside
            ``[-0.5, width_px - 0.5] x [-0.5, height_px - 0.5]``.
        """
        p = as_points(points, "points") - np.asarray(self.eye)
        xr = p @ np.asarray(self.right)
        yu = p @ np.asarray(self.up)
        hx, hy = self._half_extents()
        if self.projection == "orthographic":
            x, y = xr / hx, yu / hy
        else:
            z = p @ np.asarray(self.forward)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(z > 0, z, np.nan)
                x, y = xr / (z * hx), yu / (z * hy)
        u = (x + 1.0) / 2.0 * self.width_px - 0.5
        v = (1.0 - y) / 2.0 * self.height_px - 0.5
        return np.column_stack([u, v])
