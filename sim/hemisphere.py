"""Fixed, stratified, cosine-weighted hemisphere directions and tangent frames.

A direction set depends only on ``(n_rays, seed)``: every point uses the same set
(rotated into its own tangent frame), so ambient occlusion is a smooth, repeatable
function of the geometry that an optimizer can work with. Sets are cached, since
building ray directions in numpy costs about as much as tracing them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sim.checks import as_unit_vectors, check_positive_int, check_seed
from sim.errors import InputError

__all__ = ["cosine_directions", "sphere_directions", "tangent_frames", "to_world", "R2_GENERATOR"]

#: Plastic number: the R2 low-discrepancy sequence steps by (1/g, 1/g^2) in the unit square.
R2_GENERATOR = 1.32471795724474602596


@lru_cache(maxsize=64)
def _cosine_directions(n_rays: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, n_rays])
    alpha = np.array([1.0 / R2_GENERATOR, 1.0 / R2_GENERATOR**2])
    # R2 sequence with a seeded random shift (Cranley-Patterson rotation): stratified for any n
    u = np.mod(rng.random(2) + np.arange(1, n_rays + 1)[:, None] * alpha, 1.0)
    # Shirley-Chiu concentric map of the square to the disk keeps the stratification
    a, b = 2.0 * u[:, 0] - 1.0, 2.0 * u[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(first, a, b)
        phi = np.where(first, (np.pi / 4) * (b / a), np.pi / 2 - (np.pi / 4) * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    x, y = r * np.cos(phi), r * np.sin(phi)
    # Malley's method: lift the uniform disk to the hemisphere -> cosine-weighted
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    d = np.stack([x, y, z], axis=1)
    d /= np.linalg.norm(d, axis=1)[:, None]
    d.setflags(write=False)
    return d


def cosine_directions(n_rays: int, seed: int = 0) -> np.ndarray:
    """Stratified cosine-weighted directions on the hemisphere z > 0 (local frame, z up).

    The same ``(n_rays, seed)`` always gives the same set (cached, read-only).
    The mean of any f over the set estimates (1/pi) * integral of f(w) (n . w) dw.

    Parameters
    ----------
    n_rays : int, >= 1
    seed : int, >= 0

    Returns
    -------
    (n_rays, 3) float64, unit vectors, z >= 0

    Examples
    --------
    >>> d = cosine_directions(256, seed=0)
    >>> d.shape, bool(abs(d[:, 2].mean() - 2 / 3) < 0.01)
    ((256, 3), True)
    """
    return _cosine_directions(check_positive_int(n_rays, "n_rays"), check_seed(seed))


@lru_cache(maxsize=1024)
def _sphere_directions(n_rays: int, seed: int, stream: int) -> np.ndarray:
    rng = np.random.default_rng([seed, n_rays, stream, 1])
    alpha = np.array([1.0 / R2_GENERATOR, 1.0 / R2_GENERATOR**2])
    u = np.mod(rng.random(2) + np.arange(1, n_rays + 1)[:, None] * alpha, 1.0)
    # Archimedes: z uniform in [-1, 1] and phi uniform give uniform directions (area-preserving)
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    # a seeded shuffle pairs ray k of one bounce with an unrelated stratum of the next
    d = d[rng.permutation(n_rays)]
    d.setflags(write=False)
    return d


def sphere_directions(n_rays: int, seed: int = 0, stream: int = 1) -> np.ndarray:
    """Stratified uniform directions on the whole unit sphere, fixed per ``(n_rays, seed, stream)``.

    ``normal + u`` (not normalised) for ``u`` uniform on the sphere points in a
    cosine-weighted direction about the unit ``normal`` (the sphere tangent to the
    surface at the point, seen from the point, is cosine-distributed): that needs
    no tangent frame. The paths of :func:`sim.irradiance.irradiance` use stream
    ``j`` at bounce ``j``, in a seeded order so that successive bounces of a path are
    unrelated strata. Cached, read-only.

    Parameters
    ----------
    n_rays : int, >= 1
    seed : int, >= 0
    stream : int, >= 1
        Which of the independent sets (one per bounce).

    Returns
    -------
    (n_rays, 3) float64, unit vectors
    """
    if isinstance(stream, bool) or not isinstance(stream, (int, np.integer)) or stream < 1:
        raise InputError(f"stream must be an integer >= 1, got {stream!r}")
    return _sphere_directions(check_positive_int(n_rays, "n_rays"), check_seed(seed), int(stream))


def tangent_frames(normals) -> np.ndarray:
    """Orthonormal frames whose third row is the normal, for every normal.

    Branchless construction of Duff et al. (2017, "Building an orthonormal basis,
    revisited"): no degenerate normal direction, right-handed frames.

    Parameters
    ----------
    normals : (n, 3) float
        Non-zero; normalised here.

    Returns
    -------
    (n, 3, 3) float64
        ``frames[i]`` has rows (tangent, bitangent, normal); a local direction ``w``
        maps to the world as ``w @ frames[i]`` (see :func:`to_world`).
    """
    n = as_unit_vectors(normals)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    frames = np.empty((len(n), 3, 3))
    frames[:, 0] = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    frames[:, 1] = np.stack([b, sign + y * y * a, -y], axis=1)
    frames[:, 2] = n
    return frames


def to_world(local, frames, dtype=np.float64) -> np.ndarray:
    """Rotate local directions into every frame.

    Parameters
    ----------
    local : (k, 3) float
        Directions in the local frame (z along the normal).
    frames : (m, 3, 3) float
        From :func:`tangent_frames`.
    dtype : numpy dtype
        Output dtype (float32 for Embree).

    Returns
    -------
    (m, k, 3) ``dtype``, C-contiguous
    """
    local = np.asarray(local, dtype=dtype)
    frames = np.asarray(frames, dtype=dtype)
    return np.ascontiguousarray(np.matmul(local[None, :, :], frames))
