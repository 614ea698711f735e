"""Plane-to-image mappings and sampling: homographies and bilinear samples of gray images.

One definition for every package that locates something in a photo (the validator's
symbol grid, the calibration plate). Pixel coordinates are pixel-edge coordinates, as
in :mod:`sim.measures`: pixel (row r, column c) covers [c, c + 1) x [r, r + 1) in (x, y),
so its centre is at (c + 0.5, r + 0.5).

Examples
--------
>>> import numpy as np
>>> h = homography_from_points([[0, 0], [1, 0], [1, 1], [0, 1]], [[10, 10], [30, 10], [30, 30], [10, 30]])
>>> apply_homography(h, np.array([[0.5, 0.5]])).round(6).tolist()
[[20.0, 20.0]]
>>> float(sample_bilinear(np.array([[0.0, 1.0]]), np.array([[1.0, 0.5]]))[0])  # between the two centres
0.5
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from sim.errors import InputError

__all__ = ["homography_from_points", "apply_homography", "sample_bilinear"]


def _points(xy: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"{name} must be an (n, 2) array of (x, y) points, got shape {arr.shape}")
    return arr


def homography_from_points(src: ArrayLike, dst: ArrayLike) -> np.ndarray:
    """The homography that maps four points ``src`` onto four points ``dst``.

    Parameters
    ----------
    src, dst : (4, 2) float
        Corresponding (x, y) points, no three of them on a line.

    Returns
    -------
    (3, 3) float64
        Maps homogeneous (x, y, 1) of ``src`` to those of ``dst``.
    """
    s, d = _points(src, "src"), _points(dst, "dst")
    if s.shape != (4, 2) or d.shape != (4, 2):
        raise InputError(f"src and dst must hold four points each, got {s.shape} and {d.shape}")
    # the eight equations of h33 = 1, solved in float64 (OpenCV's getPerspectiveTransform is float32-exact only)
    a = np.zeros((8, 8))
    b = d.reshape(-1)
    for i, ((x, y), (u, v)) in enumerate(zip(s, d)):
        a[2 * i] = (x, y, 1, 0, 0, 0, -u * x, -u * y)
        a[2 * i + 1] = (0, 0, 0, x, y, 1, -v * x, -v * y)
    try:
        h = np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        raise InputError("the four points are degenerate (three on a line); no homography maps them") from None
    return np.append(h, 1.0).reshape(3, 3)


def apply_homography(h: ArrayLike, xy: ArrayLike) -> np.ndarray:
    """Map (x, y) points through a homography.

    Parameters
    ----------
    h : (3, 3) float
    xy : (n, 2) float

    Returns
    -------
    (n, 2) float64
    """
    pts = _points(xy, "xy")
    p = np.column_stack([pts, np.ones(len(pts))]) @ np.asarray(h, dtype=np.float64).T
    return p[:, :2] / p[:, 2:3]


def sample_bilinear(image: ArrayLike, xy: ArrayLike) -> np.ndarray:
    """Bilinear samples of an (H, W) gray image at (x, y) pixel-edge coordinates.

    Points off the image take the value of the nearest edge pixel.

    Parameters
    ----------
    image : (H, W) float, gray
    xy : (n, 2) float, px (pixel-edge coordinates)

    Returns
    -------
    (n,) float64
    """
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise InputError(f"image must be a gray (H, W) array, got shape {img.shape}")
    pts = _points(xy, "xy")
    return map_coordinates(img, [pts[:, 1] - 0.5, pts[:, 0] - 0.5], order=1, mode="nearest")
