"""Where a code sits on a mesh: a point, the view direction, an up vector, the module grid.

A :class:`Placement` fixes the orthographic view of the paper's Sec. 5.1: the camera
looks along the unit direction ``d``; the square module grid lies in a plane
perpendicular to ``d`` with its centre on the line through ``point`` along ``d``;
``u`` (image right) and ``v`` (image up) span that plane, with ``v`` the up vector made
perpendicular to ``d`` and ``u = d x v``: (u, v, -d) is right-handed, as an OpenGL
camera's (right, up, backward), and a camera looking along ``d`` sees ``u`` to the
right and ``v`` up.
Module ``(i, j)`` of a symbol of ``n`` modules is row ``i`` from the top of the
image and column ``j`` from the left, as a QR matrix is indexed.

The placement is written to and read from ``placement.json``: a versioned dict with
``"format": "shadowqr-placement"``, ``"schema_version"`` and ``"shadowqr_version"`` (the
tool that wrote it, :func:`sim.versions.stamp`; optional when read).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import trimesh

from carve.settings import (  # the placement's defaults and check, defined with every carve setting
    DEFAULT_MODULE_SIZE,
    DEFAULT_QUIET_ZONE,
    DEFAULT_SAMPLES,
    MODULE_SIZE_RANGE_MM,
    check_module_size,
)
from sim.errors import PlacementError
from sim.files import atomic_write_json, check_not_input, read_user_text
from sim.checks import UNIT_TOLERANCE, as_direction, as_vector, check_mesh
from sim.versions import stamp

__all__ = [
    "DEFAULT_MODULE_SIZE",
    "MODULE_SIZE_RANGE_MM",
    "DEFAULT_QUIET_ZONE",
    "DEFAULT_SAMPLES",
    "NORMAL_RADIUS_MODULES",
    "MAX_SNAP_MM",
    "UP_SWITCH_COS",
    "PLACEMENT_FORMAT",
    "PLACEMENT_SCHEMA_VERSION",
    "Placement",
    "check_module_size",
    "check_grid",
    "placement_for",
    "default_up",
    "closest_surface_point",
    "surface_normal_near",
    "write_placement",
    "read_placement",
]

#: Radius (in modules) of the patch whose mean face normal gives the default view direction.
NORMAL_RADIUS_MODULES = 4.0
#: Farthest a given point may lie from the surface (mm) before it is refused, not snapped.
MAX_SNAP_MM = 5.0
#: Above this |d . z| the default up vector is world +Y instead of world +Z.
UP_SWITCH_COS = 0.9
#: Faces whose normal is within acos(0.5) = 60 degrees of the nearest face's join the mean normal.
_NORMAL_AGREEMENT_COS = 0.5

#: Vectors within this of unit length (or of perpendicular) are taken as they are.
_UNIT_TOL = UNIT_TOLERANCE

PLACEMENT_FORMAT = "shadowqr-placement"
PLACEMENT_SCHEMA_VERSION = 1
_JSON_KEYS = (
    "format",
    "schema_version",
    "point_mm",
    "direction",
    "up",
    "module_size_mm",
    "quiet_zone_modules",
    "samples_per_module",
)
#: Keys a placement.json may hold beside :data:`_JSON_KEYS` (files of older versions lack them).
_OPTIONAL_JSON_KEYS = ("shadowqr_version",)


def _vector(value, name: str) -> tuple[float, float, float]:
    """``value`` as a finite 3-tuple of floats, or PlacementError naming ``name``."""
    return tuple(float(c) for c in as_vector(value, name, PlacementError))


def _unit(value, name: str) -> tuple[float, float, float]:
    """``value`` normalised (unit vectors kept exactly: JSON round trips), as a 3-tuple."""
    return tuple(float(c) for c in as_direction(value, name, PlacementError))


def check_grid(quiet_zone, samples) -> tuple[int, int]:
    """``quiet_zone`` (an integer >= 0) and ``samples`` (>= 1) as ints, or PlacementError naming them.

    The one check of a grid's quiet zone and samples a module, wherever they enter.
    """
    for name, value, low in (("quiet_zone", quiet_zone, 0), ("samples", samples, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise PlacementError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(quiet_zone), int(samples)


def default_up(direction) -> np.ndarray:
    """The default up vector for a view along ``direction``: world +Z, or +Y near the Z axis.

    Parameters
    ----------
    direction : (3,) float
        View direction (any length).

    Returns
    -------
    (3,) float
        World +Z when ``|d . z| <= UP_SWITCH_COS``, else world +Y (looking down on a
        plate gives image right = +X, image up = +Y).
    """
    d = np.array(_unit(direction, "direction"))
    return np.array([0.0, 1.0, 0.0]) if abs(d[2]) > UP_SWITCH_COS else np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Placement:
    """Where and how a code is laid onto a surface.

    Attributes
    ----------
    point : (3,) float, mm
        Centre of the symbol, on (or near) the surface.
    direction : (3,) float, unit
        View direction ``d``: the camera looks along it, so it points into the surface.
    up : (3,) float, unit
        Image up ``v``, perpendicular to ``d`` (a given up vector is orthogonalised).
    module_size : float, mm, in MODULE_SIZE_RANGE_MM
        Side of one module in the grid plane (the surface stretches it where it tilts).
    quiet_zone : int, modules, >= 0
        Uncarved margin around the symbol.
    samples : int, >= 1
        Samples per module along each side (``samples x samples`` per module).

    Vectors are stored as tuples so that placements compare and hash by value; the
    frame is available as arrays through :attr:`d`, :attr:`u`, :attr:`v`.
    """

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    up: tuple[float, float, float]
    module_size: float = DEFAULT_MODULE_SIZE
    quiet_zone: int = DEFAULT_QUIET_ZONE
    samples: int = DEFAULT_SAMPLES

    def __post_init__(self):
        point = _vector(self.point, "point")
        d = np.array(_unit(self.direction, "direction"))
        up = np.array(_unit(self.up, "up"))
        along = float(up @ d)
        if abs(along) > 1.0 - 1e-12 or np.linalg.norm(up - d * along) < 1e-6:
            raise PlacementError(
                "up is parallel to the view direction; give an up vector across it "
                "(or leave it out for the default)"
            )
        if abs(along) > _UNIT_TOL:
            v = up - d * along
            v = v / np.linalg.norm(v)
        else:
            v = up
        size = check_module_size(self.module_size)
        check_grid(self.quiet_zone, self.samples)
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "direction", tuple(float(x) for x in d))
        object.__setattr__(self, "up", tuple(float(x) for x in v))
        object.__setattr__(self, "module_size", float(size))
        object.__setattr__(self, "quiet_zone", int(self.quiet_zone))
        object.__setattr__(self, "samples", int(self.samples))

    # --- the frame ------------------------------------------------------------------------

    @property
    def center(self) -> np.ndarray:
        """(3,) float, mm: the placement point as an array."""
        return np.array(self.point)

    @property
    def d(self) -> np.ndarray:
        """(3,) float: unit view direction (into the surface)."""
        return np.array(self.direction)

    @property
    def v(self) -> np.ndarray:
        """(3,) float: unit image up, perpendicular to ``d``."""
        return np.array(self.up)

    @property
    def u(self) -> np.ndarray:
        """(3,) float: unit image right, ``d x v`` (right-handed with ``v`` and ``d``)."""
        return np.cross(self.d, self.v)

    @property
    def frame(self) -> np.ndarray:
        """(3, 3) float: rows ``u, v, d``; ``frame @ (p - point)`` gives (x, y, depth) in mm.

        Orthonormal with determinant -1 (it is (u, v, -d) that is right-handed).
        """
        return np.stack([self.u, self.v, self.d])

    @property
    def sample_pitch(self) -> float:
        """Spacing of samples in the grid plane (mm): ``module_size / samples``."""
        return self.module_size / self.samples

    def to_world(self, x, y, depth=0.0) -> np.ndarray:
        """World points (mm) at grid-plane coordinates ``x`` (right), ``y`` (up), ``depth`` (along d).

        Parameters
        ----------
        x, y, depth : array_like float, mm, broadcast together
            Offsets from :attr:`point` along ``u``, ``v`` and ``d``.

        Returns
        -------
        (..., 3) float, mm
        """
        x, y, depth = np.broadcast_arrays(
            np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), np.asarray(depth, dtype=np.float64)
        )
        return (
            self.center
            + x[..., None] * self.u
            + y[..., None] * self.v
            + depth[..., None] * self.d
        )

    def to_grid(self, points) -> np.ndarray:
        """Grid-plane coordinates (x, y, depth) in mm of world ``points`` (..., 3)."""
        pts = np.asarray(points, dtype=np.float64)
        return (pts - self.center) @ self.frame.T

    def sample_xy(self, modules: int, *, quiet_zone: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Grid-plane coordinates of every sample, indexed like the module matrix.

        Parameters
        ----------
        modules : int
            Symbol side in modules (21 for Version 1, 33 for Version 4).
        quiet_zone : bool
            Include the quiet zone: the grid then has ``modules + 2 * quiet_zone`` modules
            a side and symbol module (0, 0) sits at index ``(quiet_zone, quiet_zone)``.

        Returns
        -------
        x, y : (m, m, s, s) float, mm
            ``x[i, j, a, b]`` is the sample in sub-row ``a`` (from the top) and sub-column
            ``b`` (from the left) of module row ``i``, column ``j``; the symbol centre is 0.
        """
        n = int(modules)
        if n < 1:
            raise PlacementError(f"modules must be >= 1, got {modules!r}")
        q = self.quiet_zone if quiet_zone else 0
        total, s, m = n + 2 * q, self.samples, self.module_size
        idx = np.arange(total, dtype=np.float64) - q
        sub = (np.arange(s, dtype=np.float64) + 0.5) / s
        # column j, sub-column b: left edge at (j - n/2) modules; rows run down the image
        cols = (idx[:, None] + sub[None, :] - n / 2.0) * m  # (total, s)
        rows = (n / 2.0 - idx[:, None] - sub[None, :]) * m  # (total, s)
        x = np.broadcast_to(cols[None, :, None, :], (total, total, s, s))
        y = np.broadcast_to(rows[:, None, :, None], (total, total, s, s))
        return np.array(x), np.array(y)

    def symbol_width(self, modules: int) -> float:
        """Width (mm, grid plane) of the symbol with its quiet zone."""
        return (int(modules) + 2 * self.quiet_zone) * self.module_size

    # --- placement.json -------------------------------------------------------------------

    def to_json(self) -> dict:
        """A JSON-ready dict (the content of ``placement.json``)."""
        return {
            "format": PLACEMENT_FORMAT,
            **stamp({"schema_version": PLACEMENT_SCHEMA_VERSION}),
            "point_mm": list(self.point),
            "direction": list(self.direction),
            "up": list(self.up),
            "module_size_mm": self.module_size,
            "quiet_zone_modules": self.quiet_zone,
            "samples_per_module": self.samples,
        }

    @classmethod
    def from_json(cls, obj) -> "Placement":
        """A placement from the dict of :meth:`to_json`.

        Raises
        ------
        PlacementError
            Not a placement dict, a newer schema, an unknown or missing field, or a bad value;
            the message names the field.
        """
        if not isinstance(obj, dict):
            raise PlacementError(f"a placement must be a JSON object, got {type(obj).__name__}")
        if obj.get("format") != PLACEMENT_FORMAT:
            raise PlacementError(
                f"field 'format' must be {PLACEMENT_FORMAT!r}, got {obj.get('format')!r}: not a placement file"
            )
        version = obj.get("schema_version")
        if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= PLACEMENT_SCHEMA_VERSION:
            raise PlacementError(
                f"field 'schema_version' must be an integer 1..{PLACEMENT_SCHEMA_VERSION}, got {version!r}; "
                "a newer file needs a newer shadowqr"
            )
        unknown = sorted(set(obj) - set(_JSON_KEYS) - set(_OPTIONAL_JSON_KEYS))
        if unknown:
            raise PlacementError(f"unknown field(s) {', '.join(map(repr, unknown))} in placement; remove them")
        missing = [k for k in _JSON_KEYS if k not in obj]
        if missing:
            raise PlacementError(f"placement lacks field(s) {', '.join(map(repr, missing))}")
        fields = {
            "point": ("point_mm", obj["point_mm"]),
            "direction": ("direction", obj["direction"]),
            "up": ("up", obj["up"]),
            "module_size": ("module_size_mm", obj["module_size_mm"]),
            "quiet_zone": ("quiet_zone_modules", obj["quiet_zone_modules"]),
            "samples": ("samples_per_module", obj["samples_per_module"]),
        }
        for attr, (key, value) in fields.items():
            # JSON numbers only: a string "1.2" or a bool is malformed, not coerced
            if attr in ("point", "direction", "up"):
                ok = isinstance(value, list) and len(value) == 3 and all(
                    isinstance(c, (int, float)) and not isinstance(c, bool) for c in value
                )
            elif attr == "module_size":
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            else:
                ok = isinstance(value, int) and not isinstance(value, bool)
            if not ok:
                raise PlacementError(f"placement field {key!r} is malformed: {value!r}")
        try:
            return cls(**{attr: value for attr, (_key, value) in fields.items()})
        except PlacementError as exc:
            key_of = {attr: key for attr, (key, _v) in fields.items()}
            attr = next((a for a in key_of if str(exc).startswith(a)), None)
            raise PlacementError(
                f"placement field {key_of.get(attr, '?')!r}: {exc}" if attr else f"placement: {exc}"
            ) from None


def write_placement(placement: Placement, path: str | Path, *, inputs: Iterable[str | Path] = ()) -> Path:
    """Write ``placement.json`` atomically; refuse to overwrite any of ``inputs``.

    Returns
    -------
    Path of the written file.
    """
    if not isinstance(placement, Placement):
        raise PlacementError(f"expected a Placement, got {type(placement).__name__}")
    path = Path(path)
    check_not_input(path, inputs)
    return atomic_write_json(path, placement.to_json())


def read_placement(path: str | Path) -> Placement:
    """Read a placement written by :func:`write_placement`.

    Raises
    ------
    PlacementError
        The file is missing, not JSON, or malformed (the message names the field).
    """
    path = Path(path)
    text = read_user_text(path, "placement file", PlacementError)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlacementError(f"{path.name} is not valid JSON ({exc}); rewrite it or remove it") from None
    try:
        return Placement.from_json(obj)
    except PlacementError as exc:
        raise PlacementError(f"{path.name}: {exc}") from None


# --- resolving defaults on a mesh ---------------------------------------------------------


def closest_surface_point(mesh: trimesh.Trimesh, point) -> tuple[np.ndarray, float, int]:
    """The point of the mesh surface nearest to ``point``.

    Exact, over all triangles (one query point; no spatial index needed).

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    point : (3,) float, mm

    Returns
    -------
    closest : (3,) float, mm
    distance : float, mm
    triangle : int
        Index of the face the closest point lies on.
    """
    check_mesh(mesh)
    p = np.array(_vector(point, "point"))
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    closest = trimesh.triangles.closest_point(triangles, np.broadcast_to(p, (len(triangles), 3)))
    dist2 = np.einsum("ij,ij->i", closest - p, closest - p)
    face = int(np.argmin(dist2))
    return closest[face].copy(), float(math.sqrt(dist2[face])), face


def surface_normal_near(mesh: trimesh.Trimesh, point, face: int, radius: float) -> np.ndarray:
    """Area-weighted mean outward normal of the faces near a surface point.

    Faces whose centroid lies within ``radius`` of ``point`` and whose normal is within
    60 degrees of face ``face``'s join the mean, so one small facet of a scanned mesh
    does not set the view direction, and the other side of an edge or of a thin wall
    does not bend it.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    point : (3,) float, mm, on face ``face``
    face : int
    radius : float, mm, >= 0

    Returns
    -------
    (3,) float, unit
    """
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    ref = normals[face]
    near = np.linalg.norm(np.asarray(mesh.triangles_center) - np.asarray(point, dtype=np.float64), axis=1) <= radius
    use = near & (normals @ ref >= _NORMAL_AGREEMENT_COS)
    use[face] = True
    mean = (normals[use] * np.asarray(mesh.area_faces)[use, None]).sum(axis=0)
    length = np.linalg.norm(mean)
    return mean / length if length > 1e-12 else ref


def placement_for(
    mesh: trimesh.Trimesh,
    point,
    *,
    direction=None,
    up=None,
    module_size: float = DEFAULT_MODULE_SIZE,
    quiet_zone: int = DEFAULT_QUIET_ZONE,
    samples: int = DEFAULT_SAMPLES,
    normal_radius: float | None = None,
    max_snap: float = MAX_SNAP_MM,
) -> Placement:
    """A placement at ``point`` on ``mesh``, with defaults resolved on the surface.

    The point is moved to the nearest surface point. The default view direction looks
    straight at the surface there: ``d = -n`` with ``n`` the area-weighted mean face
    normal within ``normal_radius`` (see :func:`surface_normal_near`). The default up
    vector is :func:`default_up`.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    point : (3,) float, mm
        On or within ``max_snap`` of the surface.
    direction : (3,) float, optional
        View direction (into the surface); default ``-n``.
    up : (3,) float, optional
        Image up; default :func:`default_up` of the direction.
    module_size : float, mm
    quiet_zone : int, modules
    samples : int, per module side
    normal_radius : float, mm, optional
        Default ``NORMAL_RADIUS_MODULES * module_size``.
    max_snap : float, mm
        Farthest the point may be from the surface.

    Returns
    -------
    Placement

    Raises
    ------
    PlacementError
        The point is farther than ``max_snap`` from the surface, or a vector is bad.

    Examples
    --------
    >>> from carve.pockets import pocketed_plate
    >>> p = placement_for(pocketed_plate(40, 40, 5), (20, 20, 5))
    >>> p.direction, p.up
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
    """
    check_mesh(mesh)
    closest, distance, face = closest_surface_point(mesh, point)
    if not distance <= max_snap:
        raise PlacementError(
            f"point {tuple(round(c, 3) for c in _vector(point, 'point'))} is {distance:.2f} mm from the "
            f"surface (at most {max_snap} mm); give a point on the surface, e.g. "
            f"{tuple(round(float(c), 3) for c in closest)}, or check the mesh's scale (--scale)"
        )
    module_size = check_module_size(module_size)
    if direction is None:
        radius = NORMAL_RADIUS_MODULES * module_size if normal_radius is None else float(normal_radius)
        d = -surface_normal_near(mesh, closest, face, radius)
    else:
        d = np.array(_unit(direction, "direction"))
    up_vec = default_up(d) if up is None else np.array(_unit(up, "up"))
    # a clean +-1 for axis-aligned views (no -0.0 or 1e-17 noise in placement.json)
    d = np.where(np.abs(d) < 1e-15, 0.0, d) + 0.0
    return Placement(
        point=tuple(closest),
        direction=tuple(d),
        up=tuple(up_vec),
        module_size=module_size,
        quiet_zone=quiet_zone,
        samples=samples,
    )
