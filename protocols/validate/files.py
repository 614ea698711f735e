"""Image files in: the validator's edge to the file system.

Every image becomes what the decoders read, 8-bit sRGB gray or **RGB**, by one rule a
bit depth: 8-bit values as stored; 16-bit values sRGB-encoded at full scale 65535 (the
same rule as :func:`calib.photo.photo_from_array`, whatever the largest value: a dark
16-bit photo stays dark); floating-point values (a 32-bit TIFF) linear at full scale 1,
sRGB-encoded here. Images over :data:`MAX_IMAGE_PIXELS` are refused before their pixels
are decoded.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from sim.color import to_uint8_srgb
from sim.errors import InputError, PhotoError
from sim.files import RAW_SUFFIXES

__all__ = ["MAX_IMAGE_PIXELS", "check_image_file", "load_image", "image_from_array"]

#: Largest image the validator reads (pixels): 64 megapixels, above every phone and
#: most camera sensors; larger images take minutes to decode and retry.
MAX_IMAGE_PIXELS = 64_000_000


def _too_large(path: Path, width: int, height: int, max_pixels: int) -> PhotoError:
    return PhotoError(
        f"{path} is {width} x {height} px, {width * height / 1e6:.6g} megapixels, over the limit of "
        f"{max_pixels / 1e6:.6g} megapixels; downscale it (a module of 4-10 px is plenty) or raise --max-pixels"
    )


def _open(path: Path, max_pixels: int):
    """Open with Pillow (header only), its own decompression-bomb guard replaced by ours."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            im = Image.open(path)
        except Image.DecompressionBombError:
            raise PhotoError(f"{path} is over {max_pixels / 1e6:.0f} megapixels; downscale it "
                             "(a module of 4-10 px is plenty) or raise --max-pixels") from None
    width, height = im.size
    if width * height > max_pixels:
        im.close()
        raise _too_large(path, width, height, max_pixels)
    return im


def _refuse_raw(path: Path) -> None:
    """A camera RAW file is not an image the decoders read: say so, and what to do."""
    if path.suffix.lower() in RAW_SUFFIXES:
        raise PhotoError(f"{path} is a camera RAW file ({path.suffix}), which is read only by 'shadowqr calibrate'; "
                         "develop it to a PNG, JPEG or TIFF first")


def check_image_file(path: str | os.PathLike, *, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """Check that ``path`` is an image file of at most ``max_pixels`` without decoding its pixels.

    Raises
    ------
    InputError
        The file does not exist.
    PhotoError
        The file is not an image Pillow recognises, or has too many pixels.
    """
    from PIL import UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path} does not exist; pass the path of a photo or render")
    _refuse_raw(path)
    try:
        _open(path, max_pixels).close()
    except PhotoError:
        raise
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        import cv2

        if path.suffix.lower() in (".tif", ".tiff") and cv2.haveImageReader(str(path)):
            return  # a float or 16-bit RGB TIFF: OpenCV reads it (load_image falls back to it)
        raise PhotoError(f"cannot read {path} as an image ({exc}); pass a PNG, JPEG or TIFF file") from None


def image_from_array(values: np.ndarray) -> np.ndarray:
    """The decoders' 8-bit sRGB image of a decoded file's pixel array (the rule of the module docstring).

    Parameters
    ----------
    values : (H, W) or (H, W, 3) uint8, uint16, int32 (16-bit stored wide) or float
        Channels R, G, B.

    Returns
    -------
    (H, W) or (H, W, 3) uint8, sRGB-encoded
    """
    arr = np.asarray(values)
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    if np.issubdtype(arr.dtype, np.integer):
        # 16-bit (Pillow's "I;16" and "I" modes): sRGB-encoded at full scale 65535
        return np.clip(np.rint(arr.astype(np.float64) * (255.0 / 65535.0)), 0, 255).astype(np.uint8)
    if np.issubdtype(arr.dtype, np.floating):
        linear = arr.astype(np.float64)
        if not np.all(np.isfinite(linear)):
            raise PhotoError("the image holds nan or inf values; a float image must be linear gray in [0, 1]")
        return to_uint8_srgb(np.clip(linear, 0.0, 1.0))
    raise PhotoError(f"unsupported pixel type {arr.dtype}; pass an 8- or 16-bit or float image")


def load_image(path: str | os.PathLike, *, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an image file as 8-bit sRGB gray or **RGB** (the decoders' input).

    Parameters
    ----------
    path : str or path-like
        PNG, JPEG, TIFF, BMP... anything Pillow reads (float RGB TIFFs through OpenCV).
        Bit depths as the module docstring says; palette images are converted to RGB,
        and transparent pixels are composited on white (a code with a transparent
        background reads as it shows on a page).
    max_pixels : int
        Larger images are refused before their pixels are decoded.

    Returns
    -------
    (H, W) or (H, W, 3) uint8, sRGB-encoded

    Raises
    ------
    InputError
        The file does not exist.
    PhotoError
        The file is not a readable image, or has too many pixels.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path} does not exist; pass the path of a photo or render")
    _refuse_raw(path)
    try:
        with _open(path, max_pixels) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                return image_from_array(np.asarray(im))
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                # transparent pixels show the page behind them: white, as a viewer or printer shows them
                white = Image.new("RGBA", im.size, (255, 255, 255, 255))
                return np.asarray(Image.alpha_composite(white, im.convert("RGBA")).convert("RGB"), dtype=np.uint8).copy()
            if im.mode == "L":
                return np.asarray(im, dtype=np.uint8).copy()
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except PhotoError:
        raise
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        fallback = _load_with_opencv(path)
        if fallback is not None:
            return fallback
        raise PhotoError(f"cannot read {path} as an image ({exc}); pass a PNG, JPEG or TIFF file") from None


def _load_with_opencv(path: Path) -> np.ndarray | None:
    """Float or 16-bit RGB TIFFs Pillow cannot open."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.ndim == 3:
        image = np.ascontiguousarray(image[:, :, :3][:, :, ::-1])  # OpenCV's BGR(A) to RGB
    return image_from_array(image)
