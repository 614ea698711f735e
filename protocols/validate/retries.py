"""Retries: transformed images for the decoders when none reads the image as given.

Each retry takes an (H, W) uint8 sRGB-encoded gray image and returns a
:class:`~protocols.validate.results.Preprocessed` image with the homography back to the
original's pixels; :data:`DEFAULT_RETRIES` is the order the validator tries them in.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from carve.decoders import as_decoder_image
from protocols.validate.results import Preprocessed
from sim.errors import InputError
from sim.checks import validate_method
from sim.warp import homography_from_points

__all__ = [
    "RETRY_METHODS",
    "DEFAULT_RETRIES",
    "stretch_contrast",
    "equalize_clahe",
    "sharpen",
    "smooth",
    "binarize_otsu",
    "binarize_adaptive",
    "upscale",
    "downscale",
    "invert",
    "rectify_for_decoding",
    "rectify_and_binarize",
    "preprocess",
    "to_gray8",
    "RETRY_MAX_PIXELS",
    "reduce_for_retries",
]

#: Percentiles mapped to black and white by the ``stretch`` retry.
STRETCH_PERCENTILES = (1.0, 99.0)
#: CLAHE clip limit and tiles per image side (``clahe`` retry).
CLAHE_CLIP = 2.0
CLAHE_TILES = 8
#: Gaussian sigma (px) of the ``smooth`` retry and of the unsharp mask of ``sharpen``.
SMOOTH_SIGMA_PX = 1.0
SHARPEN_SIGMA_PX = 1.5
#: Weight of the unsharp mask (``sharpen``): image + amount * (image - blurred).
SHARPEN_AMOUNT = 1.5
#: Adaptive threshold block: this fraction of the shorter image side (odd, >= 11 px), offset C.
ADAPTIVE_BLOCK_FRACTION = 1.0 / 12.0
ADAPTIVE_MIN_BLOCK = 11
ADAPTIVE_C = 2
#: Factors of the ``upscale`` and ``downscale`` retries.
UPSCALE_FACTOR = 2.0
DOWNSCALE_FACTOR = 0.5
#: Images with more pixels are retried on a copy reduced (area resampling) to this many:
#: the retry work stays bounded (a blank 12-megapixel photo took 94 s through every retry),
#: and a code that fills so little of a large photo that it would not survive the
#: reduction is one the decoders read as given or not at all.
RETRY_MAX_PIXELS = 2_000_000
#: Rectified image for decoding: side of the symbol (px) and quiet zone (fraction of it).
RECTIFIED_DECODE_SIDE_PX = 360
RECTIFIED_DECODE_MARGIN = 0.2


def _identity() -> np.ndarray:
    return np.eye(3)


def _scale_matrix(factor_x: float, factor_y: float) -> np.ndarray:
    """Homography from scaled pixel coordinates back to the original's."""
    return np.diag([1.0 / factor_x, 1.0 / factor_y, 1.0])


def stretch_contrast(gray: np.ndarray) -> Preprocessed:
    """Map the :data:`STRETCH_PERCENTILES` of the gray values to 0 and 255."""
    lo, hi = np.percentile(gray, STRETCH_PERCENTILES)
    if hi - lo < 1:
        return Preprocessed(gray, _identity())
    out = np.clip((gray.astype(np.float64) - lo) * (255.0 / (hi - lo)), 0, 255)
    return Preprocessed(np.rint(out).astype(np.uint8), _identity())


def equalize_clahe(gray: np.ndarray) -> Preprocessed:
    """Contrast-limited adaptive histogram equalization (OpenCV CLAHE)."""
    import cv2

    clahe = cv2.createCLAHE(clipLimit=CLAHE_CLIP, tileGridSize=(CLAHE_TILES, CLAHE_TILES))
    return Preprocessed(clahe.apply(gray), _identity())


def sharpen(gray: np.ndarray) -> Preprocessed:
    """Unsharp mask: gray + :data:`SHARPEN_AMOUNT` (gray - Gaussian(gray))."""
    import cv2

    g = gray.astype(np.float32)
    blurred = cv2.GaussianBlur(g, (0, 0), SHARPEN_SIGMA_PX)
    out = np.clip(g + SHARPEN_AMOUNT * (g - blurred), 0, 255)
    return Preprocessed(np.rint(out).astype(np.uint8), _identity())


def smooth(gray: np.ndarray) -> Preprocessed:
    """Gaussian smoothing, sigma :data:`SMOOTH_SIGMA_PX` (sensor noise)."""
    import cv2

    return Preprocessed(cv2.GaussianBlur(gray, (0, 0), SMOOTH_SIGMA_PX), _identity())


def binarize_otsu(gray: np.ndarray) -> Preprocessed:
    """Otsu's global threshold after a 5 x 5 Gaussian smoothing."""
    import cv2

    blurred = cv2.GaussianBlur(gray, (5, 5), 0)
    _, out = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return Preprocessed(out, _identity())


def binarize_adaptive(gray: np.ndarray) -> Preprocessed:
    """Local (Gaussian-weighted mean) threshold over blocks of :data:`ADAPTIVE_BLOCK_FRACTION` of the image."""
    import cv2

    block = max(ADAPTIVE_MIN_BLOCK, int(min(gray.shape) * ADAPTIVE_BLOCK_FRACTION) | 1)
    out = cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY, block, ADAPTIVE_C)
    return Preprocessed(out, _identity())


def _rescale(gray: np.ndarray, factor: float) -> Preprocessed:
    import cv2

    h, w = gray.shape
    new_w, new_h = max(1, int(round(w * factor))), max(1, int(round(h * factor)))
    interp = cv2.INTER_CUBIC if factor > 1 else cv2.INTER_AREA
    out = cv2.resize(gray, (new_w, new_h), interpolation=interp)
    return Preprocessed(out, _scale_matrix(new_w / w, new_h / h))


def upscale(gray: np.ndarray) -> Preprocessed | None:
    """Bicubic upscaling by :data:`UPSCALE_FACTOR` (modules of 1-2 px); None past :data:`RETRY_MAX_PIXELS`."""
    if gray.size * UPSCALE_FACTOR**2 > RETRY_MAX_PIXELS:
        return None  # a large image's modules are not 1-2 px; and the retry work stays bounded
    return _rescale(gray, UPSCALE_FACTOR)


def downscale(gray: np.ndarray) -> Preprocessed:
    """Area downscaling by :data:`DOWNSCALE_FACTOR` (noise, large images)."""
    return _rescale(gray, DOWNSCALE_FACTOR)


def invert(gray: np.ndarray) -> Preprocessed:
    """Light modules on dark ground: 255 - gray."""
    return Preprocessed(255 - gray, _identity())


def _rectified_for_decoding(gray: np.ndarray, corners: np.ndarray) -> Preprocessed:
    """The located quadrilateral warped to a square with a white quiet zone."""
    import cv2

    side = RECTIFIED_DECODE_SIDE_PX
    margin = side * RECTIFIED_DECODE_MARGIN
    total = int(round(side + 2 * margin))
    dst = np.array([[margin, margin], [margin + side, margin], [margin + side, margin + side], [margin, margin + side]])
    forward = homography_from_points(corners, dst)
    out = cv2.warpPerspective(gray, forward, (total, total), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return Preprocessed(out, np.linalg.inv(forward))


def rectify_for_decoding(gray: np.ndarray, corners: np.ndarray | None) -> Preprocessed | None:
    """``rectified`` retry: the symbol found by a detector, warped to a square (None if none found)."""
    if corners is None:
        return None
    try:
        return _rectified_for_decoding(gray, corners)
    except InputError:  # three corners on a line: nothing to rectify
        return None


def rectify_and_binarize(gray: np.ndarray, corners: np.ndarray | None) -> Preprocessed | None:
    """``rectified-otsu`` retry: the rectified symbol binarized with Otsu's threshold."""
    rect = rectify_for_decoding(gray, corners)
    if rect is None:
        return None
    return Preprocessed(binarize_otsu(rect.image).image, rect.to_original)


#: Retry name -> (function, needs located corners). Functions take (H, W) uint8 gray.
RETRY_METHODS: dict[str, tuple[Callable[..., Preprocessed | None], bool]] = {
    "stretch": (stretch_contrast, False),
    "clahe": (equalize_clahe, False),
    "sharpen": (sharpen, False),
    "smooth": (smooth, False),
    "otsu": (binarize_otsu, False),
    "adaptive": (binarize_adaptive, False),
    "upscale": (upscale, False),
    "downscale": (downscale, False),
    "inverted": (invert, False),
    "rectified": (rectify_for_decoding, True),
    "rectified-otsu": (rectify_and_binarize, True),
}
#: Retries tried, in order, when no decoder reads the image as given.
DEFAULT_RETRIES = tuple(RETRY_METHODS)


def preprocess(gray: np.ndarray, method: str, corners: np.ndarray | None = None) -> Preprocessed | None:
    """Apply one retry transform to a gray image.

    Parameters
    ----------
    gray : (H, W) uint8, sRGB-encoded gray
    method : str
        A key of :data:`RETRY_METHODS`.
    corners : (4, 2) float or None, px
        The located symbol, for the ``rectified`` methods.

    Returns
    -------
    Preprocessed or None
        None where the method needs corners and none were given, or does not apply
        (``upscale`` of an image already past :data:`RETRY_MAX_PIXELS`).
    """
    func, needs_corners = RETRY_METHODS[validate_method(method, RETRY_METHODS, "retry method")]
    gray = as_decoder_image(gray, "gray")
    if gray.ndim != 2:
        raise InputError(f"gray must be an (H, W) gray image, got shape {gray.shape}")
    return func(gray, corners) if needs_corners else func(gray)


def reduce_for_retries(gray: np.ndarray, max_pixels: int = RETRY_MAX_PIXELS) -> Preprocessed:
    """The image the retries work on: ``gray`` itself, or a copy area-reduced to ``max_pixels``."""
    import cv2

    h, w = gray.shape
    if h * w <= max_pixels:
        return Preprocessed(gray, _identity())
    factor = (max_pixels / float(h * w)) ** 0.5
    new_w, new_h = max(1, int(w * factor)), max(1, int(h * factor))  # rounded down: within the bound
    out = cv2.resize(gray, (new_w, new_h), interpolation=cv2.INTER_AREA)
    return Preprocessed(out, _scale_matrix(new_w / w, new_h / h))


def to_gray8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 gray of an RGB or gray uint8 image (Rec. 601 weights on encoded values)."""
    if image.ndim == 2:
        return image
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
