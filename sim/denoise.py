"""Edge-aware smoothing of path-traced irradiance, guided by the geometry each pixel sees.

A path trace's per-pixel irradiance is a mean of a few dozen samples. A camera pixel
integrates far more light, so before a response curve turns irradiance into gray the
Monte Carlo noise must be evened out: a flat curve such as ``pla-white-measured``
(gray ~ E^0.09) turns every pixel whose few paths found no light into a black speck, and
decoders' finder searches miss the speckled patterns.

A plain blur would also mix the lit surface around a pocket into its dark floor. Here a
pixel is averaged only with the pixels that lie on its own tangent plane (a cross-bilateral
filter in the manner of the G-buffer guided denoisers of real-time rendering): neighbours
on the same flat floor or the same sloped face count, the rim, a wall or the other face of
a groove do not.

Examples
--------
>>> import numpy as np
>>> points = np.zeros((1, 4, 3)); points[0, :, 0] = np.arange(4.0); points[0, 2:, 2] = -1.0
>>> normals = np.zeros((1, 4, 3)); normals[..., 2] = 1.0
>>> guide = SurfaceGuide(points, normals, np.ones((1, 4), bool))
>>> E = np.array([[1.0, 0.8, 0.1, 0.3]])
>>> np.round(smooth_on_surfaces(E, guide, sigma_px=10.0, plane_mm=0.05), 3).tolist()
[[0.9, 0.9, 0.2, 0.2]]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim.camera import Camera
from sim.errors import InputError
from sim.rays import _slices, default_threads, parallel_map

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["SurfaceGuide", "surface_guide", "smooth_on_surfaces", "PLANE_MM", "PATH_DENOISE_PX"]

#: Smoothing (sigma, render pixels) of the path renders that stand in for photographs
#: (:func:`protocols.report.final_render`, :func:`protocols.report.conditions_check`). Their
#: 16-64 samples a pixel against 256-128 (the bench's bunny and demo carves under the room
#: panel, 24 views each): per-pixel curves read 18 and 11 views where the truth reads 21 and
#: 22; smoothing at 1.2 px, 21 and 16; at 2 px, 20 and 21.
PATH_DENOISE_PX = 2.0

#: Distance (mm) off a pixel's tangent plane at which a neighbour's weight falls to
#: exp(-1/2): a few hundredths of a millimetre, well under any pocket's depth or a print layer.
PLANE_MM = 0.05


@dataclass(frozen=True)
class SurfaceGuide:
    """What each pixel of a camera sees first: its hit point and face normal.

    Attributes
    ----------
    points : (H, W, 3) float, mm (anything where ``hit`` is False)
    normals : (H, W, 3) float, unit
    hit : (H, W) bool
    """

    points: np.ndarray
    normals: np.ndarray
    hit: np.ndarray


def surface_guide(mesh: "trimesh.Trimesh", camera: Camera) -> SurfaceGuide:
    """The :class:`SurfaceGuide` of ``mesh`` seen by ``camera`` (one ray a pixel centre)."""
    from sim.rays import engine_for

    origins, directions = camera.rays(1)
    hits = engine_for(mesh).first_hit(origins, directions)
    shape = (camera.height_px, camera.width_px)
    hit = hits.hit.reshape(shape)
    points = np.where(hit[..., None], np.nan_to_num(hits.points.reshape(*shape, 3)), 0.0)
    normals = np.where(hit[..., None], np.nan_to_num(hits.normals.reshape(*shape, 3)), 0.0)
    return SurfaceGuide(points=points, normals=normals, hit=hit)


def smooth_on_surfaces(
    fields: np.ndarray,
    guide: SurfaceGuide,
    *,
    sigma_px: float,
    plane_mm: float = PLANE_MM,
    weight: np.ndarray | None = None,
) -> np.ndarray:
    """Each pixel of ``fields`` averaged with the neighbours on its own tangent plane.

    The weight of neighbour ``j`` for pixel ``i`` is ``exp(-r^2 / (2 sigma_px^2))`` (``r`` its
    distance in pixels, within ``ceil(2.5 sigma_px)``) times
    ``exp(-(n_i . (p_j - p_i))^2 / (2 plane_mm^2))`` times ``weight[j]``; pixels that see
    nothing take and give no weight and come back as they were. The filter is linear in
    ``fields``, so a sum of smoothed lights is the smoothed sum.

    Parameters
    ----------
    fields : (..., H, W) float
    guide : SurfaceGuide of the same camera
    sigma_px : float >= 0 (0: ``fields`` unchanged)
    plane_mm : float > 0
    weight : (H, W) float >= 0, optional
        Each pixel's own weight (e.g. its coverage); default 1 where hit.

    Returns
    -------
    (..., H, W) float64
    """
    values = np.asarray(fields, dtype=np.float64)
    hit = np.asarray(guide.hit, dtype=bool)
    if values.shape[-2:] != hit.shape:
        raise InputError(f"fields of shape {values.shape} do not match the guide's {hit.shape} pixels")
    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise InputError(f"sigma_px must be a number >= 0, got {sigma_px!r}")
    if not (np.isfinite(plane_mm) and plane_mm > 0):
        raise InputError(f"plane_mm must be a number > 0, got {plane_mm!r}")
    if sigma_px == 0:
        return values.copy()
    own = hit.astype(np.float64) if weight is None else np.where(hit, np.asarray(weight, dtype=np.float64), 0.0)
    H, W = hit.shape
    r = int(np.ceil(2.5 * sigma_px))
    pad = ((r, r), (r, r))
    p = np.pad(guide.points, (*pad, (0, 0)), mode="edge")
    padded = [np.ascontiguousarray(p[..., k]) for k in range(3)]
    w_own = np.pad(own, pad)
    v = np.pad(values, [(0, 0)] * (values.ndim - 2) + list(pad))
    # a neighbour's distance off pixel i's plane is n_i . p_j - n_i . p_i: per component and in
    # place, so that the window's offsets allocate nothing, on bands of rows that the shared
    # thread pool smooths side by side (numpy lets go of the GIL): 0.45 -> 0.2 s a call for six
    # fields of 377 x 377 pixels at sigma 2 on 2 cores, the same values
    normals = [np.ascontiguousarray(guide.normals[..., k]) for k in range(3)]
    level = np.einsum("ijk,ijk->ij", guide.normals, guide.points)
    offsets = [(dy, dx, float(np.exp(-(dx * dx + dy * dy) / (2.0 * sigma_px**2))))
               for dy in range(-r, r + 1) for dx in range(-r, r + 1)]
    offsets = [o for o in offsets if o[2] >= 1e-3]

    def band(rows_of: slice) -> tuple[np.ndarray, np.ndarray]:
        """(total, norm) of the output rows ``rows_of``."""
        a, b = rows_of.start, rows_of.stop
        total = np.zeros(values.shape[:-2] + (b - a, W))
        norm = np.zeros((b - a, W))
        off, tmp, scaled = np.empty((b - a, W)), np.empty((b - a, W)), np.empty(total.shape)
        n = [x[a:b] for x in normals]
        for dy, dx, spatial in offsets:
            rows, cols = slice(r + dy + a, r + dy + b), slice(r + dx, r + dx + W)
            np.multiply(n[0], padded[0][rows, cols], out=off)
            for k in (1, 2):
                off += np.multiply(n[k], padded[k][rows, cols], out=tmp)
            off -= level[a:b]
            off *= off
            off *= -0.5 / plane_mm**2
            w = np.exp(off, out=off)
            w *= w_own[rows, cols]
            w *= spatial
            total += np.multiply(v[..., rows, cols], w, out=scaled)
            norm += w
        return total, norm

    parts = parallel_map(band, _slices(H, default_threads(), min_per_thread=1))
    total = np.concatenate([t for t, _ in parts], axis=-2)
    norm = np.concatenate([w for _, w in parts], axis=0)
    out = np.where(norm > 0, total / np.maximum(norm, 1e-300), values)
    return np.where(hit, out, values)
