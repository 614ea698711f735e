"""Locating a QR symbol without decoding it: other detectors, then our own finder-pattern search."""

from __future__ import annotations

import itertools
import math

import numpy as np

from carve.decoders import DECODERS, as_decoder_image
from protocols.validate.retries import to_gray8

__all__ = ["FINDER_AREA_RATIO", "FINDER_MAX_SHAPE_ERROR", "MIN_CORNER_TRIANGLE_SHARE", "quad_ok", "detect_corners", "find_finder_patterns"]

#: Outer / inner contour area of a finder pattern candidate (49 / 9 for a perfect one).
FINDER_AREA_RATIO = (3.0, 10.0)
#: Largest (side mismatch + |cos| of the corner angle) of an accepted finder triple.
FINDER_MAX_SHAPE_ERROR = 0.35


#: Smallest corner triangle of an accepted quadrilateral, as a share of its area (no three corners on a line).
MIN_CORNER_TRIANGLE_SHARE = 0.05


def quad_ok(quad: np.ndarray | None, shape: tuple[int, int]) -> bool:
    """Whether four corners can be a symbol: finite, convex, of some area, near the image."""
    if quad is None or quad.shape != (4, 2) or not np.all(np.isfinite(quad)):
        return False
    d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    prev, nxt = np.roll(quad, 1, axis=0) - quad, np.roll(quad, -1, axis=0) - quad
    turns = 0.5 * (prev[:, 0] * nxt[:, 1] - prev[:, 1] * nxt[:, 0])  # signed corner triangles
    convex = bool(np.all(turns > 0) or np.all(turns < 0))
    h, w = shape
    margin = max(h, w)
    return (area > 16.0 and convex and bool(np.min(np.abs(turns)) > MIN_CORNER_TRIANGLE_SHARE * area)
            and bool(np.all(quad > -margin)) and bool(np.all(quad < 2 * margin)))


def detect_corners(gray: np.ndarray) -> tuple[np.ndarray | None, str | None]:
    """Find a QR symbol without decoding it.

    Tries zxing-cpp with ``return_errors`` (symbols found but not decoded keep their
    position), then OpenCV's ``QRCodeDetector.detect`` and ``QRCodeDetectorAruco.detect``,
    then our own finder-pattern search (:func:`find_finder_patterns`).

    Parameters
    ----------
    gray : (H, W) uint8, sRGB-encoded gray

    Returns
    -------
    corners : (4, 2) float64 or None, px
        TL, TR, BR, BL as the detector orders them (its symbol frame where it knows it).
    source : str or None
        ``"zxing-cpp-detector"``, ``"opencv-detector"``, ``"opencv-aruco-detector"`` or
        ``"finder-search"``.
    """
    gray = as_decoder_image(gray, "gray")
    if DECODERS["zxing-cpp"].available:
        import zxingcpp

        fmt = zxingcpp.BarcodeFormat
        formats = (fmt.QRCodeModel1, fmt.QRCodeModel2) if hasattr(fmt, "QRCodeModel2") else fmt.QRCode
        try:
            found = zxingcpp.read_barcodes(gray, formats=formats, return_errors=True)
        except Exception:  # a detector failing is a miss here, not an error
            found = []
        for barcode in found:
            pos = barcode.position
            quad = np.array([(p.x, p.y) for p in (pos.top_left, pos.top_right, pos.bottom_right, pos.bottom_left)],
                            dtype=np.float64)
            if quad_ok(quad, gray.shape):
                return quad, "zxing-cpp-detector"
    import cv2

    for name, factory in (("opencv-detector", "QRCodeDetector"), ("opencv-aruco-detector", "QRCodeDetectorAruco")):
        if not hasattr(cv2, factory):
            continue
        try:
            ok, points = getattr(cv2, factory)().detect(gray)
        except cv2.error:
            continue
        if ok and points is not None:
            quad = np.asarray(points, dtype=np.float64).reshape(-1, 2)
            if quad_ok(quad, gray.shape):
                return quad, name
    quad = find_finder_patterns(gray)
    if quad_ok(quad, gray.shape):
        return quad, "finder-search"
    return None, None


def find_finder_patterns(gray: np.ndarray) -> np.ndarray | None:
    """Our own symbol search: three finder patterns (nested dark-light-dark squares).

    The image is binarized (Otsu); contours nested three deep whose outer and inner
    areas are in the finder's ratio (49 : 9, within :data:`FINDER_AREA_RATIO`) are
    finder candidates; the triple of similar size that best forms a right isosceles
    triangle gives the symbol's corners, its right-angle vertex the top-left. The
    corners are extrapolated from the finder centres (3.5 modules inside each corner)
    and only good to about a module: :func:`refine_corners` does the rest.

    Parameters
    ----------
    gray : (H, W) uint8, sRGB-encoded gray

    Returns
    -------
    (4, 2) float64 or None, px
        TL, TR, BR, BL in the symbol's frame; None when no triple is found.
    """
    import cv2

    gray = as_decoder_image(gray, "gray")
    if gray.ndim != 2:
        gray = to_gray8(gray)
    blurred = cv2.GaussianBlur(gray, (3, 3), 0)
    _, dark = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    contours, hierarchy = cv2.findContours(dark, cv2.RETR_TREE, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return None
    hier = hierarchy[0]
    cands = []
    for i, c in enumerate(contours):
        child = hier[i][2]
        grandchild = hier[child][2] if child >= 0 else -1
        if grandchild < 0:
            continue
        outer, inner = cv2.contourArea(c), cv2.contourArea(contours[grandchild])
        if inner < 4 or not (FINDER_AREA_RATIO[0] <= outer / inner <= FINDER_AREA_RATIO[1]):
            continue
        m = cv2.moments(contours[grandchild])
        if m["m00"] <= 0:
            continue
        cands.append((np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]), math.sqrt(outer) / 7.0))
    best, best_score = None, math.inf
    for a, b, c in itertools.combinations(range(len(cands)), 3):
        sizes = [cands[k][1] for k in (a, b, c)]
        if max(sizes) > 1.5 * min(sizes):
            continue
        for corner, p, q in ((a, b, c), (b, a, c), (c, a, b)):
            A, B, C = cands[corner][0], cands[p][0], cands[q][0]
            u, v = B - A, C - A
            lu, lv = np.linalg.norm(u), np.linalg.norm(v)
            if lu < 1e-6 or lv < 1e-6:
                continue
            score = abs(lu - lv) / max(lu, lv) + abs(float(u @ v)) / (lu * lv)
            if score < best_score:
                best_score, best = score, (A, B, C, float(np.mean(sizes)))
    if best is None or best_score > FINDER_MAX_SHAPE_ERROR:
        return None
    A, B, C, module = best
    if (B - A)[0] * (C - A)[1] - (B - A)[1] * (C - A)[0] < 0:  # y down: TR follows TL clockwise
        B, C = C, B
    steps = max(1.0, round(float(np.linalg.norm(B - A)) / module))  # finder centres are n - 7 modules apart
    eu, ev = (B - A) / steps, (C - A) / steps
    half = 3.5
    return np.array([A - half * (eu + ev), B + half * (eu - ev), B + (C - A) + half * (eu + ev), C + half * (ev - eu)])
