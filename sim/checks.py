"""Input checks shared by the numerical core: name the argument and what is allowed."""

from __future__ import annotations

from typing import Iterable

import numpy as np

from sim.errors import InputError, MeshError

__all__ = [
    "as_points",
    "as_unit_vectors",
    "as_vector",
    "as_direction",
    "check_mesh",
    "validate_method",
    "check_positive_int",
    "check_nonnegative_int",
    "check_seed",
    "check_finite",
]

#: A direction whose length is within this of 1 is kept as given (exact round trips).
UNIT_TOLERANCE = 1e-12


def as_points(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as a C-contiguous (n, 3) float64 array of finite values."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains nan or inf values; pass finite coordinates")
    return np.ascontiguousarray(arr)


def as_unit_vectors(vectors, n: int | None = None, name: str = "normals") -> np.ndarray:
    """Return ``vectors`` normalised to unit length, shape (n, 3); reject zero vectors."""
    arr = as_points(vectors, name)
    if n is not None and arr.shape[0] != n:
        raise InputError(f"{name} must have one row per point: {arr.shape[0]} rows for {n} points")
    length = np.linalg.norm(arr, axis=1)
    if np.any(length < 1e-12):
        bad = int(np.argmin(length))
        raise InputError(f"{name}[{bad}] is a zero vector; every {name[:-1]} needs a direction")
    return arr / length[:, None]


def as_vector(value, name: str, error: type[InputError] = InputError) -> np.ndarray:
    """``value`` as a finite (3,) float64 array, or ``error`` naming the argument."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{name} must be three numbers (x, y, z), got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise error(f"{name} must be three finite numbers (x, y, z), got {value!r}")
    return arr


def as_direction(value, name: str, error: type[InputError] = InputError) -> np.ndarray:
    """``value`` as a unit (3,) float64 vector; a zero vector is ``error`` naming the argument.

    A vector already of unit length (within ``UNIT_TOLERANCE``) is returned unchanged, so
    that normalising is idempotent.
    """
    arr = as_vector(value, name, error)
    length = float(np.linalg.norm(arr))
    if length < 1e-12:
        raise error(f"{name} is a zero vector; give a direction such as (0, 0, -1)")
    return arr if abs(length - 1.0) <= UNIT_TOLERANCE else arr / length


def check_mesh(mesh):
    """Check that ``mesh`` is a non-empty trimesh.Trimesh of triangles and return it."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(
            f"expected a triangle mesh (trimesh.Trimesh), got {type(mesh).__name__}; "
            "load files with carve.mesh.load_mesh"
        )
    if len(mesh.faces) == 0:
        raise MeshError("the mesh has no triangles")
    if mesh.faces.ndim != 2 or mesh.faces.shape[1] != 3:
        raise MeshError("the mesh must be made of triangles")
    return mesh


def validate_method(method: str, methods: Iterable[str], what: str = "method") -> str:
    """Return ``method`` if it is one of ``methods``, else raise naming the allowed ones."""
    allowed = list(methods)
    if method not in allowed:
        raise InputError(f"unknown {what} {method!r}; choose one of: {', '.join(map(str, allowed))}")
    return method


def check_positive_int(value, name: str) -> int:
    """Return ``value`` as an int >= 1, or raise naming the argument."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_nonnegative_int(value, name: str) -> int:
    """Return ``value`` as an int >= 0, or raise naming the argument."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def check_seed(seed, name: str = "seed") -> int:
    """Return a random seed as an int >= 0, or raise naming the argument."""
    return check_nonnegative_int(seed, name)


def check_finite(value, name: str) -> float:
    """``value`` as a finite float, or InputError naming ``name``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a finite number, got {value!r}") from None
    if not np.isfinite(number):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return number
