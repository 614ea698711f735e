"""sRGB transfer functions and luminance (IEC 61966-2-1, ITU-R BT.709).

Inside shadowqr gray is linear in [0, 1] (reflected light relative to a perfect white);
only 8-bit images written for people or decoders are sRGB-encoded, as a camera stores
a photo. This module is the one place that converts between the two (photo loading in
:mod:`calib.photo` and the encoded-gamma response curves use it too). It is written out
rather than calling colour-science's ``cctf_encoding``/``cctf_decoding``, which give
the same values to the last bit (``tests/test_color.py`` holds them to it): importing
colour-science costs 1.5-2 s a process and each call 3-5 times ours on the small arrays
of the depth loop.

Domain and range
----------------
``srgb_encode`` takes linear values in [0, 1] and ``srgb_decode`` encoded values in
[0, 1]; both return floats in [0, 1] of the input's shape (a numpy scalar for a scalar).
Values outside [0, 1] by more than :data:`RANGE_TOLERANCE` are an error: clip first, or
use :func:`to_uint8_srgb`, which clips. Colour images are RGB, channels last.

Examples
--------
>>> round(float(srgb_encode(0.5)), 6)
0.735357
>>> int(to_uint8_srgb(srgb_decode(128 / 255)))
128
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from sim.errors import InputError

__all__ = [
    "SRGB_LINEAR_THRESHOLD",
    "SRGB_ENCODED_THRESHOLD",
    "SRGB_LINEAR_SLOPE",
    "SRGB_GAMMA",
    "SRGB_OFFSET",
    "REC709_LUMINANCE_WEIGHTS",
    "RANGE_TOLERANCE",
    "srgb_encode",
    "srgb_decode",
    "srgb_encode_unbounded",
    "srgb_decode_unbounded",
    "to_uint8_srgb",
    "from_uint8_srgb",
    "luminance",
]

#: Linear value below which the sRGB encoding is the straight segment (IEC 61966-2-1).
SRGB_LINEAR_THRESHOLD = 0.0031308
#: Slope of the straight segment near black.
SRGB_LINEAR_SLOPE = 12.92
#: Encoded value below which the decoding is the straight segment. The standard prints
#: 0.04045, where the two segments miss each other by 3e-8; the encoding's own break
#: point (0.0404499, as colour-science uses) makes decode the exact inverse of encode.
SRGB_ENCODED_THRESHOLD = SRGB_LINEAR_THRESHOLD * SRGB_LINEAR_SLOPE
#: Exponent of the power segment.
SRGB_GAMMA = 2.4
#: Offset of the power segment.
SRGB_OFFSET = 0.055
#: Luminance Y of linear RGB with Rec. 709 / sRGB primaries and D65 white, order R, G, B.
REC709_LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
#: How far outside [0, 1] a value may stray (float rounding) before it is an error.
RANGE_TOLERANCE = 1e-9


def _as_unit_range(values: ArrayLike, name: str) -> np.ndarray:
    """Return ``values`` as float64, finite and in [0, 1] (small rounding clipped)."""
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains nan or inf values; pass finite values in [0, 1]")
    if arr.size and (arr.min() < -RANGE_TOLERANCE or arr.max() > 1.0 + RANGE_TOLERANCE):
        raise InputError(
            f"{name} must lie in [0, 1], got values in [{arr.min():.6g}, {arr.max():.6g}]; "
            "clip first (np.clip(x, 0, 1)) or use to_uint8_srgb, which clips"
        )
    return np.clip(arr, 0.0, 1.0)


def srgb_encode_unbounded(linear: np.ndarray) -> np.ndarray:
    """sRGB encoding of float64 values, no checks; the formula continued outside [0, 1]
    (for response curves whose gray exceeds 1 under direct light)."""
    power = (1.0 + SRGB_OFFSET) * np.abs(linear) ** (1.0 / SRGB_GAMMA) - SRGB_OFFSET
    return np.where(linear <= SRGB_LINEAR_THRESHOLD, linear * SRGB_LINEAR_SLOPE, power)


def srgb_decode_unbounded(encoded: np.ndarray) -> np.ndarray:
    """sRGB decoding of float64 values, no checks; the formula continued outside [0, 1]."""
    power = ((np.abs(encoded) + SRGB_OFFSET) / (1.0 + SRGB_OFFSET)) ** SRGB_GAMMA
    return np.where(encoded <= SRGB_ENCODED_THRESHOLD, encoded / SRGB_LINEAR_SLOPE, power)


def srgb_encode(linear: ArrayLike) -> np.ndarray:
    """Encode linear values with the sRGB transfer function (the inverse EOTF).

    Parameters
    ----------
    linear : (...) float, linear in [0, 1]
        Gray or linear RGB values (RGB order, channels last, if colour); any shape.

    Returns
    -------
    (...) float64, sRGB-encoded in [0, 1]
        Same shape as ``linear``; a numpy scalar for a scalar.

    Raises
    ------
    InputError
        If a value is nan, inf or outside [0, 1].

    Examples
    --------
    >>> [round(v, 12) for v in srgb_encode([0.0, 0.18, 1.0]).tolist()]
    [0.0, 0.4613561295, 1.0]
    """
    arr = _as_unit_range(linear, "linear")
    return srgb_encode_unbounded(arr)[()]


def srgb_decode(encoded: ArrayLike) -> np.ndarray:
    """Decode sRGB-encoded values to linear (the sRGB EOTF).

    Parameters
    ----------
    encoded : (...) float, sRGB-encoded in [0, 1]
        Encoded gray or RGB values (RGB order, channels last, if colour); any shape.
        8-bit values must be divided by 255 first, or use :func:`from_uint8_srgb`.

    Returns
    -------
    (...) float64, linear in [0, 1]
        Same shape as ``encoded``; a numpy scalar for a scalar.

    Raises
    ------
    InputError
        If a value is nan, inf or outside [0, 1].

    Examples
    --------
    >>> round(float(srgb_decode(0.5)), 6)
    0.214041
    """
    arr = _as_unit_range(encoded, "encoded")
    return srgb_decode_unbounded(arr)[()]


def to_uint8_srgb(linear: ArrayLike) -> np.ndarray:
    """Turn a linear image into the 8-bit sRGB image a camera would store.

    Values are clipped to [0, 1], encoded with :func:`srgb_encode`, scaled by 255 and
    rounded to the nearest integer.

    Parameters
    ----------
    linear : (...) float, linear
        Gray image (H, W) or RGB image (H, W, 3) (RGB order), or any shape; values
        outside [0, 1] (over-exposure, noise) are clipped.

    Returns
    -------
    (...) uint8, sRGB-encoded in [0, 255]
        Same shape as ``linear``.

    Raises
    ------
    InputError
        If a value is nan or inf.
    """
    arr = np.asarray(linear, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise InputError("linear contains nan or inf values; an image needs finite values")
    encoded = srgb_encode_unbounded(np.clip(arr, 0.0, 1.0))
    return np.rint(encoded * 255.0).astype(np.uint8)


def from_uint8_srgb(encoded: ArrayLike) -> np.ndarray:
    """Turn an 8-bit sRGB image into linear float values.

    Parameters
    ----------
    encoded : (...) uint8 (or any integer dtype with values in [0, 255]), sRGB-encoded
        Gray image (H, W) or RGB image (H, W, 3) (RGB order), or any shape.

    Returns
    -------
    (...) float64, linear in [0, 1]
        Same shape as ``encoded``.

    Raises
    ------
    InputError
        If ``encoded`` is not of an integer dtype (floats in [0, 1] go to
        :func:`srgb_decode`) or has values outside [0, 255].
    """
    arr = np.asarray(encoded)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise InputError(
            f"encoded must be an 8-bit integer image (uint8), got dtype {arr.dtype}; "
            "decode float values in [0, 1] with srgb_decode"
        )
    if arr.size and (arr.min() < 0 or arr.max() > 255):
        raise InputError(
            f"encoded must lie in [0, 255], got values in [{arr.min()}, {arr.max()}]"
        )
    return srgb_decode_unbounded(arr.astype(np.float64) / 255.0)[()]


def luminance(rgb: ArrayLike) -> np.ndarray:
    """Luminance Y of linear RGB with the Rec. 709 weights.

    Parameters
    ----------
    rgb : (..., 3) float, linear RGB (R, G, B order, channels last)
        Linear values, for example an (H, W, 3) image; not sRGB-encoded values.

    Returns
    -------
    (...) float64, linear
        ``0.2126 R + 0.7152 G + 0.0722 B``; a numpy scalar for a single colour.

    Raises
    ------
    InputError
        If the last axis is not of length 3 or a value is nan or inf.

    Examples
    --------
    >>> float(luminance([1.0, 1.0, 1.0]))
    1.0
    """
    arr = np.asarray(rgb, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise InputError(f"rgb must have shape (..., 3) in R, G, B order, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError("rgb contains nan or inf values; pass finite linear RGB")
    return (arr @ np.asarray(REC709_LUMINANCE_WEIGHTS))[()]
