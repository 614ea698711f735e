"""The validator: read a QR code as a good scanner would, then grade it as a verifier would.

:func:`validate` takes one photo or render (8-bit sRGB, gray or **RGB**) and

1. decodes it with every decoder as given (:func:`carve.decoders.decode_all`);
2. if none read it (or none read the expected text), retries on transformed images, in
   the order of :data:`DEFAULT_RETRIES` (contrast stretch, CLAHE, sharpening, smoothing,
   Otsu and adaptive binarization, up- and downscaling, inversion, and rectification of
   the symbol found by a detector), each with every decoder, until one reads; every
   attempt is kept and :attr:`Validation.read_by` says which one read the code;
3. locates the symbol (the corners of a decoder that read it, else those of a detector:
   zxing-cpp's undecoded symbols, OpenCV's detectors, then our own finder-pattern search),
   finds its version from its finder and timing patterns (the best correlation over the
   versions the decoded text allows, in all four corner orders), refines the corners on
   every known function module, rectifies the symbol with a homography and samples the
   module grid (:func:`sim.measures.module_means_from_image`);
4. measures symbol contrast, per-module modulation and reflectance margin; reads format
   (nearest valid pattern; a mirror-image symbol is read through its transpose) and
   codewords from the sampled modules (global threshold, or a local one under uneven
   light, whichever gives fewer codeword errors); counts codeword errors against the
   expected symbol (the expected or decoded text re-encoded with :func:`carve.qr.encode`
   at the version, level and mask read from the symbol) or, where that re-encoding is
   not the symbol's own (another encoder's segments or padding), by a Reed-Solomon
   decode of each block; and gives ISO/IEC 15415-style grades (A-F,
   :data:`GRADE_THRESHOLDS`; the overall grade is the lowest) and the ISO/IEC 29158
   (direct part marking) cell contrast with its grade.

Grades (ISO/IEC 15415 as simplified here): symbol contrast from the 10 % tails of the
symbol's pixels; modulation and reflectance margin graded per codeword after ISO/IEC
15415 (a codeword takes the lowest grade of its modules; for each grade level the
codewords below it count as erasures against the blocks' error correction, and the
grade is the best level the remaining budget still allows), or from the lowest module
value when the codeword layout is unknown; unused error correction
UEC = 1 - 2 t / (n_ec - p) per block (t erroneous codewords, p misdecode protection),
the lowest over blocks; decode A when read, else F. Fixed-pattern damage, axial and grid
non-uniformity are not graded. Measures are on linear reflectance by default
(``gray="linear"``, as ISO/IEC 15415 measures); ``gray="encoded"`` measures the sRGB
values as stored (the paper's camera gray).

Expected outcomes are results: an image that does not decode gives a false-valued
:class:`Validation` with ``grade == "F"``; a symbol that cannot be found gives no
measures and says so in ``message``. Only unusable input raises (:class:`InputError`).

Examples
--------
>>> import numpy as np
>>> from carve.qr import encode, to_image
>>> v = validate(to_image(encode("HELLO", ecc="M").matrix, module_px=6), expected="HELLO")
>>> bool(v), v.read_by.method, v.version, v.ecc, v.grade
(True, 'original', 1, 'M', 'A')
"""

from __future__ import annotations

import itertools
import math
import os
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from carve.qr import (
    ECC_LEVELS,
    MAX_VERSION,
    MIN_VERSION,
    MISDECODE_PROTECTION,
    N_MASKS,
    QRSymbol,
    block_layout,
    codeword_map,
    encode,
    function_pattern_mask,
    read_codewords,
    with_codewords,
)
from carve.rs import rs_correct
from carve.decoders import (
    DECODERS,
    DecodeResult,
    as_decoder_image,
    decode_all,
    decoder_names,
)
from sim.color import from_uint8_srgb, luminance, to_uint8_srgb
from sim.errors import InputError, PayloadError, PhotoError
from sim.measures import (
    GRADE_TOLERANCE,
    MODULATION_GRADES,
    SC_GRADES,
    measure_symbol,
    module_means_from_image,
    symbol_pixels,
)
from sim.validation import validate_method

__all__ = [
    "Attempt",
    "Preprocessed",
    "Validation",
    "RETRY_METHODS",
    "DEFAULT_RETRIES",
    "GRAY_SPACES",
    "DEFAULT_GRAY",
    "UEC_GRADES",
    "CELL_CONTRAST_GRADES",
    "GRADE_THRESHOLDS",
    "GRADE_LETTERS",
    "RECTIFIED_MODULE_PX",
    "RECTIFIED_QUIET_ZONE",
    "preprocess",
    "detect_corners",
    "find_finder_patterns",
    "symbol_homography",
    "estimate_version",
    "refine_corners",
    "rectify_symbol",
    "read_format",
    "unused_error_correction",
    "grade_uec",
    "cell_contrast",
    "grade_cell_contrast",
    "codeword_grade",
    "validate",
    "annotate",
    "load_image",
    "check_image_file",
]

# ----------------------------------------------------------------------------- settings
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
#: Rectified image for decoding: side of the symbol (px) and quiet zone (fraction of it).
RECTIFIED_DECODE_SIDE_PX = 360
RECTIFIED_DECODE_MARGIN = 0.2
#: Rectified image for measuring: pixels per module and quiet zone (modules) kept around.
RECTIFIED_MODULE_PX = 8
RECTIFIED_QUIET_ZONE = 1
#: Outer / inner contour area of a finder pattern candidate (49 / 9 for a perfect one).
FINDER_AREA_RATIO = (3.0, 10.0)
#: Largest (side mismatch + |cos| of the corner angle) of an accepted finder triple.
FINDER_MAX_SHAPE_ERROR = 0.35
#: Smallest module (px) the version search considers on the located quadrilateral.
MIN_MODULE_PX = 1.0
#: Side (modules) of the window of the local threshold used to read codewords.
LOCAL_THRESHOLD_MODULES = 7
#: Corner refinement: first simplex step (modules) and the most objective evaluations.
REFINE_STEP_MODULES = 0.3
REFINE_MAX_EVALUATIONS = 800
#: A version whose finder/timing correlation is below this is not trusted (no measures).
MIN_PATTERN_CORRELATION = 0.5

#: ISO/IEC 15415 unused error correction grades: (grade, lowest UEC), best first; else F.
UEC_GRADES = (("A", 0.62), ("B", 0.50), ("C", 0.37), ("D", 0.25))
#: ISO/IEC 29158 (AIM DPM) cell contrast grades: (grade, lowest CC), best first; else F.
CELL_CONTRAST_GRADES = (("A", 0.30), ("B", 0.25), ("C", 0.20), ("D", 0.15))
#: Every grade table, by the measure it grades.
GRADE_THRESHOLDS = {
    "symbol_contrast": SC_GRADES,
    "modulation": MODULATION_GRADES,
    "reflectance_margin": MODULATION_GRADES,
    "unused_error_correction": UEC_GRADES,
    "cell_contrast": CELL_CONTRAST_GRADES,
}
#: Grade letters best first; their index from the end is the ISO numeric grade (A = 4).
GRADE_LETTERS = ("A", "B", "C", "D", "F")
#: Gray the measures are taken on: linear reflectance (ISO) or the stored sRGB values.
GRAY_SPACES = ("linear", "encoded")
DEFAULT_GRAY = "linear"


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Attempt:
    """One decoder on one (possibly transformed) image.

    Attributes
    ----------
    method : str
        ``"original"`` or a key of :data:`RETRY_METHODS`.
    decoder : str
        A key of :data:`carve.decoders.DECODERS`.
    text : str or None
        What it read; None for a miss.
    matches : bool or None
        Whether ``text`` is the expected text; None when none was expected.
    seconds : float, s
        Decoder time on this image (the transform excluded).
    error : str or None
        The decoder's own exception on this image, if it raised.
    """

    method: str
    decoder: str
    text: str | None
    matches: bool | None
    seconds: float
    error: str | None = None

    @property
    def success(self) -> bool:
        """Read, and to the expected text when one was given."""
        return self.text is not None and self.matches is not False


@dataclass(frozen=True, eq=False)
class Preprocessed:
    """A transformed image for the decoders and how its pixels map back.

    Attributes
    ----------
    image : (H', W') uint8, sRGB-encoded gray
    to_original : (3, 3) float64
        Homography from this image's pixel coordinates (x, y) to the original's.
    """

    image: np.ndarray
    to_original: np.ndarray


@dataclass(frozen=True, eq=False)
class Validation:
    """Decodes, retries, measures and grades of one image; true when read as expected.

    Attributes
    ----------
    source : str or None
        Where the image came from (a path), for reports.
    expected : str or None
        The text it should decode to.
    text : str or None
        The text read (the first successful attempt, else the first read).
    read_by : Attempt or None
        The attempt that read the code (expected text, when one was given).
    decodes : dict of str to DecodeResult
        Every decoder on the image as given, in DECODERS order.
    attempts : tuple of Attempt
        Every attempt, in the order tried (the originals first).
    lighting : str or None
        The lighting the image was taken or rendered under, when known.
    gray : {'linear', 'encoded'}
        What the measures were taken on.
    corners : (4, 2) float64 or None, px
        Symbol corners TL, TR, BR, BL (symbol frame) in the original image.
    corners_from : str or None
        Which decoder or detector gave them.
    version : int or None
    ecc, mask : str or None, int or None
        Read from the symbol's format information (nearest valid pattern).
    mirrored : bool or None
        True for a mirror-image symbol (read through its transpose); ``corners`` are
        then in the mirrored order TL, BL, BR, TR of the image's quadrilateral.
    pattern_correlation : float or None
        Correlation of the sampled finder and timing modules with their pattern, [-1, 1].
    module_means : (n, n) float64 or None
        Gaussian-weighted module means R on the rectified symbol.
    matrix_read : (n, n) bool or None
        Modules read dark (R below the global threshold).
    matrix_reference : (n, n) bool or None
        The symbol the modules should show (re-encoded expected symbol, or the
        Reed-Solomon-corrected one).
    wrong_modules : (n, n) bool or None
        Function and codeword modules read on the wrong side of the threshold
        (remainder bits, which decoders ignore, are not counted).
    sc, sc_grade : float or None, str
        Symbol contrast and its grade.
    min_modulation, modulation_grade : float or None, str
    min_reflectance_margin, reflectance_margin_grade : float or None, str or None
        Signed margin 2 (R - GT) / SC towards the module's intended side; needs the
        reference symbol.
    uec, uec_grade : float or None, str or None
        Unused error correction and its grade.
    uec_method : str or None
        ``"expected"`` (codewords compared with the re-encoded expected or decoded text)
        or ``"rs-decode"`` (errors found by Reed-Solomon decoding of each block).
    codeword_threshold : {'global', 'local'} or None
        Which binarization of the module means gave the codewords counted: the global
        threshold GT, or the mean over :data:`LOCAL_THRESHOLD_MODULES` modules around
        each module (uneven light); the one with fewer codeword errors.
    block_errors : tuple of int or None
        Erroneous codewords per block (-1 for a block beyond correction).
    cell_contrast, cell_contrast_grade : float or None, str or None
        ISO/IEC 29158 CC = (mean light - mean dark) / mean light of the module means.
    decode_grade : str
        A when read (to the expected text, if given), else F.
    grade : str
        Overall ISO/IEC 15415-style grade: the lowest of decode, SC, modulation,
        reflectance margin and UEC (those measured).
    rectified : (H, W) float64 or None
        The rectified symbol with :data:`RECTIFIED_QUIET_ZONE` modules of surround at
        :data:`RECTIFIED_MODULE_PX` px a module, in the ``gray`` space.
    seconds : float, s
    message : str or None
        Why something was not measured.
    """

    source: str | None
    expected: str | None
    text: str | None
    read_by: Attempt | None
    decodes: dict
    attempts: tuple
    lighting: str | None = None
    gray: str = DEFAULT_GRAY
    corners: np.ndarray | None = field(default=None, repr=False)
    corners_from: str | None = None
    version: int | None = None
    ecc: str | None = None
    mask: int | None = None
    mirrored: bool | None = None
    pattern_correlation: float | None = None
    module_means: np.ndarray | None = field(default=None, repr=False)
    matrix_read: np.ndarray | None = field(default=None, repr=False)
    matrix_reference: np.ndarray | None = field(default=None, repr=False)
    wrong_modules: np.ndarray | None = field(default=None, repr=False)
    sc: float | None = None
    sc_grade: str = "F"
    min_modulation: float | None = None
    modulation_grade: str = "F"
    min_reflectance_margin: float | None = None
    reflectance_margin_grade: str | None = None
    uec: float | None = None
    uec_grade: str | None = None
    uec_method: str | None = None
    codeword_threshold: str | None = None
    block_errors: tuple | None = None
    cell_contrast: float | None = None
    cell_contrast_grade: str | None = None
    decode_grade: str = "F"
    grade: str = "F"
    rectified: np.ndarray | None = field(default=None, repr=False)
    seconds: float = 0.0
    message: str | None = None

    def __bool__(self) -> bool:
        return self.read_by is not None

    @property
    def matches(self) -> bool | None:
        """True / False when an expected text was given and read / not read; else None."""
        return None if self.expected is None else self.read_by is not None

    @property
    def n_wrong_modules(self) -> int | None:
        """Modules read on the wrong side of the threshold, or None without a reference."""
        return None if self.wrong_modules is None else int(self.wrong_modules.sum())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (no per-module arrays)."""

        def num(x):
            return None if x is None else round(float(x), 4)

        return {
            "source": self.source,
            "expected": self.expected,
            "text": self.text,
            "read": self.read_by is not None,
            "matches": self.matches,
            "read_by": None if self.read_by is None else {"method": self.read_by.method, "decoder": self.read_by.decoder},
            "decoders": {name: r.text is not None and (self.expected is None or r.text == self.expected)
                         for name, r in self.decodes.items()},
            "attempts": len(self.attempts),
            "lighting": self.lighting,
            "gray": self.gray,
            "corners": None if self.corners is None else np.round(self.corners, 2).tolist(),
            "corners_from": self.corners_from,
            "version": self.version,
            "ecc": self.ecc,
            "mask": self.mask,
            "mirrored": self.mirrored,
            "pattern_correlation": num(self.pattern_correlation),
            "grades": {
                "overall": self.grade,
                "decode": self.decode_grade,
                "symbol_contrast": self.sc_grade,
                "modulation": self.modulation_grade,
                "reflectance_margin": self.reflectance_margin_grade,
                "unused_error_correction": self.uec_grade,
                "cell_contrast_29158": self.cell_contrast_grade,
            },
            "symbol_contrast": num(self.sc),
            "min_modulation": num(self.min_modulation),
            "min_reflectance_margin": num(self.min_reflectance_margin),
            "unused_error_correction": num(self.uec),
            "uec_method": self.uec_method,
            "codeword_threshold": self.codeword_threshold,
            "block_errors": None if self.block_errors is None else list(self.block_errors),
            "wrong_modules": self.n_wrong_modules,
            "cell_contrast_29158": num(self.cell_contrast),
            "seconds": round(self.seconds, 4),
            "message": self.message,
        }


# ----------------------------------------------------------------------------- retries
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


def upscale(gray: np.ndarray) -> Preprocessed:
    """Bicubic upscaling by :data:`UPSCALE_FACTOR` (modules of 1-2 px)."""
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
    forward = cv2.getPerspectiveTransform(corners.astype(np.float32), dst.astype(np.float32))
    out = cv2.warpPerspective(gray, forward, (total, total), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return Preprocessed(out, np.linalg.inv(forward))


def rectify_for_decoding(gray: np.ndarray, corners: np.ndarray | None) -> Preprocessed | None:
    """``rectified`` retry: the symbol found by a detector, warped to a square (None if none found)."""
    if corners is None:
        return None
    return _rectified_for_decoding(gray, corners)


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
        None where the method needs corners and none were given.
    """
    func, needs_corners = RETRY_METHODS[validate_method(method, RETRY_METHODS, "retry method")]
    gray = as_decoder_image(gray, "gray")
    if gray.ndim != 2:
        raise InputError(f"gray must be an (H, W) gray image, got shape {gray.shape}")
    return func(gray, corners) if needs_corners else func(gray)


def _to_gray8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 gray of an RGB or gray uint8 image (Rec. 601 weights on encoded values)."""
    if image.ndim == 2:
        return image
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _quad_ok(quad: np.ndarray | None, shape: tuple[int, int]) -> bool:
    if quad is None or quad.shape != (4, 2) or not np.all(np.isfinite(quad)):
        return False
    d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    h, w = shape
    margin = max(h, w)
    return area > 16.0 and bool(np.all(quad > -margin)) and bool(np.all(quad < 2 * margin))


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
            if _quad_ok(quad, gray.shape):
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
            if _quad_ok(quad, gray.shape):
                return quad, name
    quad = find_finder_patterns(gray)
    if _quad_ok(quad, gray.shape):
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
        gray = _to_gray8(gray)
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


# ----------------------------------------------------------------------------- geometry
def symbol_homography(corners: np.ndarray, size: int) -> np.ndarray:
    """Homography from symbol module coordinates to image pixels.

    Parameters
    ----------
    corners : (4, 2) float, px
        Outer corners of the module grid TL, TR, BR, BL (symbol frame).
    size : int
        Modules per side n; symbol coordinates (x = column, y = row) span [0, n].

    Returns
    -------
    (3, 3) float64
        Maps (x, y, 1) in modules to homogeneous pixel coordinates.
    """
    import cv2

    n = float(size)
    src = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
    return cv2.getPerspectiveTransform(src, np.asarray(corners, dtype=np.float32)).astype(np.float64)


def _apply(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    pts = np.c_[xy, np.ones(len(xy))] @ h.T
    return pts[:, :2] / pts[:, 2:3]


@lru_cache(maxsize=None)
def _pattern_modules(version: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, light) of the finder, separator and timing modules of a version."""
    n = 4 * version + 17
    light = np.full((n, n), -1, dtype=np.int8)
    finder = np.ones((7, 7), dtype=np.int8)
    finder[1:6, 1:6] = 0
    finder[2:5, 2:5] = 1
    finder = 1 - finder  # 1 = light
    for r0, c0 in ((0, 0), (0, n - 7), (n - 7, 0)):
        light[r0 : r0 + 7, c0 : c0 + 7] = finder
    light[7, :8] = light[:8, 7] = 1
    light[7, n - 8 :] = light[:8, n - 8] = 1
    light[n - 8, :8] = light[n - 8 :, 7] = 1
    idx = np.arange(8, n - 8)
    light[6, idx] = idx % 2
    light[idx, 6] = idx % 2
    rows, cols = np.nonzero(light >= 0)
    return rows, cols, light[rows, cols].astype(np.float64)


def _sample(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (H, W) float image at pixel coordinates (x, y)."""
    from scipy.ndimage import map_coordinates

    return map_coordinates(image, [xy[:, 1] - 0.5, xy[:, 0] - 0.5], order=1, mode="nearest")


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = a.std(), b.std()
    if sa < 1e-12 or sb < 1e-12:
        return 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def estimate_version(
    gray: np.ndarray, corners: np.ndarray, versions: Iterable[int] | None = None
) -> tuple[int | None, np.ndarray, float]:
    """The version and corner order that best fit the finder and timing patterns.

    Every version in ``versions`` and every cyclic order of the corners is tried: the
    finder, separator and timing modules are sampled at their centres through the
    homography and correlated with their known light/dark pattern.

    Parameters
    ----------
    gray : (H, W) float, gray (any encoding)
    corners : (4, 2) float, px
        The located symbol, TL, TR, BR, BL up to a cyclic shift.
    versions : iterable of int, optional
        Candidates; default those with modules of at least :data:`MIN_MODULE_PX` px.

    Returns
    -------
    version : int or None
        None when no candidate reaches :data:`MIN_PATTERN_CORRELATION`.
    corners : (4, 2) float64
        Reordered so the finder-less corner is BR.
    correlation : float
        The best correlation found, in [-1, 1].
    """
    corners = np.asarray(corners, dtype=np.float64)
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    if versions is None:
        versions = [v for v in range(MIN_VERSION, MAX_VERSION + 1) if (4 * v + 17) * MIN_MODULE_PX <= side]
    best = (None, corners, -1.0)
    for v in versions:
        rows, cols, light = _pattern_modules(v)
        centres = np.c_[cols + 0.5, rows + 0.5]
        for shift in range(4):
            quad = np.roll(corners, -shift, axis=0)
            values = _sample(gray, _apply(symbol_homography(quad, 4 * v + 17), centres))
            score = _correlation(values, light)
            if score > best[2]:
                best = (v, quad, score)
    version, quad, score = best
    if score < MIN_PATTERN_CORRELATION:
        return None, corners, score
    return version, quad, score


@lru_cache(maxsize=None)
def _known_modules(version: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, light) of every function module whose value does not depend on level and mask."""
    known = function_pattern_mask(version).copy()
    known[8, :] = False  # format information (and the dark module) depend on level and mask
    known[:, 8] = False
    rows, cols = np.nonzero(known)
    light = ~_format_reference(version, "L", 0)[rows, cols]
    return rows, cols, light.astype(np.float64)


def refine_corners(gray: np.ndarray, corners: np.ndarray, version: int) -> tuple[np.ndarray, float]:
    """Move the four corners to best fit every known function module of the version.

    The finder, separator, timing, alignment and version-information modules are sampled
    at their centres through the homography; the corners (8 numbers) are moved, within
    about a module, to maximise the correlation with their known values (Nelder-Mead).
    Decoders give corners to a pixel or two, which is not enough for small modules or
    large versions.

    Parameters
    ----------
    gray : (H, W) float, gray
    corners : (4, 2) float, px
        TL, TR, BR, BL (symbol frame).
    version : int

    Returns
    -------
    corners : (4, 2) float64
    correlation : float
        Correlation at the refined corners (never below that at the given ones).
    """
    from scipy.optimize import minimize

    n = 4 * version + 17
    rows, cols, light = _known_modules(version)
    centres = np.c_[cols + 0.5, rows + 0.5]
    corners = np.asarray(corners, dtype=np.float64)
    module = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1))) / n

    def score(delta: np.ndarray) -> float:
        quad = corners + module * delta.reshape(4, 2)
        return -_correlation(_sample(gray, _apply(symbol_homography(quad, n), centres)), light)

    start = score(np.zeros(8))
    simplex = np.vstack([np.zeros(8), REFINE_STEP_MODULES * np.eye(8)])
    res = minimize(score, np.zeros(8), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxfev": REFINE_MAX_EVALUATIONS, "xatol": 1e-3, "fatol": 1e-5})
    if res.fun >= start:
        return corners, -start
    return corners + module * res.x.reshape(4, 2), -float(res.fun)


def rectify_symbol(
    gray: np.ndarray, corners: np.ndarray, size: int, *, module_px: int = RECTIFIED_MODULE_PX,
    quiet_zone: int = RECTIFIED_QUIET_ZONE,
) -> np.ndarray:
    """Warp a located symbol to an axis-aligned grid of ``module_px`` px a module.

    Parameters
    ----------
    gray : (H, W) float, gray
    corners : (4, 2) float, px
        TL, TR, BR, BL of the module grid (symbol frame).
    size : int
        Modules per side.
    module_px : int
        Pixels per module of the output.
    quiet_zone : int
        Modules of surround kept on every side (edge pixels repeated outside the image).

    Returns
    -------
    ((size + 2 q) module_px, same) float64
        The symbol's top-left module corner at (q module_px, q module_px).
    """
    import cv2

    k, q, n = float(module_px), float(quiet_zone), float(size)
    total = int(round((n + 2 * q) * k))
    # output pixel index (u, v) -> symbol module coordinates -> input pixel coordinates
    to_modules = np.array([[1 / k, 0, 0.5 / k - q], [0, 1 / k, 0.5 / k - q], [0, 0, 1]])
    to_pixels = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])  # pixel-edge -> index coordinates
    m = to_pixels @ symbol_homography(corners, size) @ to_modules
    out = cv2.warpPerspective(gray.astype(np.float32), m, (total, total),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float64)


# ----------------------------------------------------------------------------- codewords
@lru_cache(maxsize=None)
def _format_reference(version: int, ecc: str, mask: int) -> np.ndarray:
    """The function-module values (format information included) of a version, level and mask."""
    return encode("0", version=version, ecc=ecc, mask=mask).matrix


def read_format(matrix: np.ndarray, version: int) -> tuple[str, int, int]:
    """Error-correction level and mask from the function modules of a read matrix.

    The read function modules (format information included) are compared with those of
    every level and mask; the nearest wins, as a decoder picks the nearest valid format
    pattern.

    Parameters
    ----------
    matrix : (n, n) bool
        Modules read dark.
    version : int

    Returns
    -------
    ecc : str
    mask : int
    distance : int
        Function modules that differ from the chosen pattern.
    """
    fmask = function_pattern_mask(version)
    matrix = np.asarray(matrix, dtype=bool)
    best = None
    for ecc in ECC_LEVELS:
        for mask in range(N_MASKS):
            dist = int(np.count_nonzero((matrix != _format_reference(version, ecc, mask)) & fmask))
            if best is None or dist < best[2]:
                best = (ecc, mask, dist)
    return best


def unused_error_correction(block_errors: Sequence[int], version: int, ecc: str) -> float:
    """ISO/IEC 15415 unused error correction: min over blocks of 1 - 2 t / (n_ec - p).

    Parameters
    ----------
    block_errors : sequence of int
        Erroneous codewords t per block (-1 or more than the block corrects: UEC 0).
    version : int
    ecc : str

    Returns
    -------
    float in [0, 1]

    Examples
    --------
    >>> unused_error_correction([1], 1, "M")  # 10 EC codewords, p = 2: 1 - 2/8
    0.75
    """
    blocks = block_layout(version, ecc)
    if len(block_errors) != len(blocks):
        raise InputError(f"need one error count per block ({len(blocks)}), got {len(block_errors)}")
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    worst = 1.0
    for t, blk in zip(block_errors, blocks):
        budget = blk.n_ec - p
        value = 0.0 if t < 0 else max(0.0, 1.0 - 2.0 * t / budget)
        worst = min(worst, value)
    return worst


def _grade(value: float, grades) -> str:
    for letter, lowest in grades:
        if value >= lowest - GRADE_TOLERANCE:
            return letter
    return "F"


def grade_uec(uec: float) -> str:
    """ISO/IEC 15415 grade of unused error correction: A >= 0.62, B >= 0.50, C >= 0.37, D >= 0.25, else F."""
    if not math.isfinite(uec):
        raise InputError(f"uec must be finite, got {uec!r}")
    return _grade(float(uec), UEC_GRADES)


def cell_contrast(module_means: np.ndarray, dark: np.ndarray) -> float:
    """ISO/IEC 29158 cell contrast CC = (ML - MD) / ML.

    Parameters
    ----------
    module_means : (n, n) float, reflectance
        Module means.
    dark : (n, n) bool
        Which modules are dark (the reference symbol, or the modules as read).

    Returns
    -------
    float
        0 when there are no light or no dark modules, or ML <= 0.

    Examples
    --------
    >>> round(cell_contrast(np.array([[0.2, 0.8]]), np.array([[True, False]])), 6)
    0.75
    """
    means = np.asarray(module_means, dtype=np.float64)
    dark = np.asarray(dark, dtype=bool)
    if means.shape != dark.shape:
        raise InputError(f"module_means {means.shape} and dark {dark.shape} must have the same shape")
    if not dark.any() or dark.all():
        return 0.0
    ml, md = means[~dark].mean(), means[dark].mean()
    return 0.0 if ml <= 0 else float((ml - md) / ml)


def grade_cell_contrast(cc: float) -> str:
    """ISO/IEC 29158 grade of cell contrast: A >= 0.30, B >= 0.25, C >= 0.20, D >= 0.15, else F."""
    if not math.isfinite(cc):
        raise InputError(f"cc must be finite, got {cc!r}")
    return _grade(float(cc), CELL_CONTRAST_GRADES)


def _numeric(letter: str) -> int:
    return 4 - GRADE_LETTERS.index(letter) if letter != "F" else 0


def _letter(numeric: int) -> str:
    return GRADE_LETTERS[4 - numeric] if numeric > 0 else "F"


def codeword_grade(module_values: np.ndarray, version: int, ecc: str, grades=MODULATION_GRADES) -> str:
    """ISO/IEC 15415 grade of per-module values (modulation, reflectance margin) by codeword.

    Each codeword takes the lowest grade of its modules. For each grade level g from A
    to D, the codewords graded below g count as erasures in their blocks, which gives a
    notional UEC = 1 - e / (n_ec - p); the level scores min(g, grade of that UEC). The
    result is the best score over the levels (F when none reaches D).

    Parameters
    ----------
    module_values : (n, n) float
        Per-module values (negative = wrong side, grade F).
    version : int
    ecc : str
    grades : tuple of (letter, lowest value)
        Thresholds of the values (default the modulation grades).

    Returns
    -------
    str
    """
    values = np.asarray(module_values, dtype=np.float64)
    cmap = codeword_map(version, ecc)
    if values.shape != cmap.shape[:2]:
        raise InputError(f"module_values must have shape {cmap.shape[:2]} for version {version}, got {values.shape}")
    region = cmap[..., 0] >= 0
    letters = np.vectorize(lambda v: _numeric(_grade(v, grades)))(values[region])
    blocks = block_layout(version, ecc)
    offsets = np.cumsum([0] + [b.n_total for b in blocks])
    flat_index = offsets[cmap[region][:, 0]] + cmap[region][:, 1]
    cw_grade = np.full(offsets[-1], 4, dtype=np.int64)
    np.minimum.at(cw_grade, flat_index, letters)
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    best = 0
    for level in (4, 3, 2, 1):
        uec = 1.0
        for k, blk in enumerate(blocks):
            erasures = int(np.count_nonzero(cw_grade[offsets[k] : offsets[k + 1]] < level))
            uec = min(uec, max(0.0, 1.0 - erasures / (blk.n_ec - p)))
        best = max(best, min(level, _numeric(grade_uec(uec))))
    return _letter(best)


# ----------------------------------------------------------------------------- validate
def _symbol_reference(
    text: str | None, matrix_read: np.ndarray, version: int, ecc: str, mask: int
) -> tuple[np.ndarray | None, tuple[int, ...], str]:
    """Reference matrix, errors per block and the method that gave them.

    Reed-Solomon decoding of the codewords read comes first: it recovers the symbol as it
    was made, padding and deliberate flips included (a carved code's padding is chosen by
    the module optimizer, so re-encoding its text would count those codewords as errors).
    The re-encoded expected text is the reference only where a block does not decode.
    """
    blocks = block_layout(version, ecc)
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    read = read_codewords(matrix_read, version, ecc, mask)
    corrected, errors = [], []
    for word, blk in zip(read, blocks):
        fixed, t = rs_correct(word, blk.n_ec, p)
        corrected.append(fixed)
        errors.append(t)
    if all(c is not None for c in corrected):
        base = encode("0", version=version, ecc=ecc, mask=mask)
        ref = with_codewords(base, [c[: blk.n_data] for c, blk in zip(corrected, blocks)])
        return ref.matrix, tuple(errors), "rs-decode"
    if text is not None:
        try:
            expected: QRSymbol | None = encode(text, version=version, ecc=ecc, mask=mask)
        except PayloadError:
            expected = None
        if expected is not None:
            errors_expected = tuple(int(np.count_nonzero(a != b)) for a, b in zip(read, expected.codewords))
            return expected.matrix, errors_expected, "expected"
    return None, tuple(errors), "rs-decode"


def _gray_for_measures(image: np.ndarray, space: str) -> np.ndarray:
    if space == "encoded":
        g = image.astype(np.float64) / 255.0
        return g if g.ndim == 2 else g @ np.array([0.2126, 0.7152, 0.0722])
    linear = from_uint8_srgb(image)
    return linear if linear.ndim == 2 else luminance(linear)


def validate(
    image: Any,
    *,
    expected: str | None = None,
    decoders: Iterable[str] | None = None,
    retries: Sequence[str] | None = DEFAULT_RETRIES,
    gray: str = DEFAULT_GRAY,
    lighting: str | None = None,
    source: str | None = None,
    measure: bool = True,
) -> Validation:
    """Decode (with retries), locate, rectify, measure and grade one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8, sRGB-encoded
        A photo or render, gray or **RGB**.
    expected : str, optional
        The text the code should hold; an attempt reading another text is not a success
        and the retries go on.
    decoders : iterable of str, optional
        Decoders to use; default every available one (:func:`available_decoders`).
    retries : sequence of str or None
        Keys of :data:`RETRY_METHODS`, tried in order when the image as given is not
        read; None or () for no retries.
    gray : {'linear', 'encoded'}
        Measure linear reflectance (ISO) or the stored sRGB values.
    lighting : str, optional
        The lighting the image was taken under, kept in the result for reports.
    source : str, optional
        Where the image came from, kept in the result.
    measure : bool
        False skips locating and measuring (decode rates only).

    Returns
    -------
    Validation
        True-valued when read (to ``expected`` when given).

    Raises
    ------
    InputError
        Bad image, unknown decoder or retry name, unknown gray space.
    BackendUnavailable
        A decoder named explicitly is not installed here.
    """
    start = time.perf_counter()
    img = as_decoder_image(image)
    validate_method(gray, GRAY_SPACES, "gray space")
    if expected is not None and not isinstance(expected, str):
        raise InputError(f"expected must be text (str), got {type(expected).__name__}")
    names = decoder_names(decoders)
    retries = tuple(retries or ())
    for method in retries:
        validate_method(method, RETRY_METHODS, "retry method")

    def attempt(method: str, name: str, result: DecodeResult) -> Attempt:
        matches = None if expected is None or result.text is None else result.text == expected
        return Attempt(method, name, result.text, matches, result.seconds, result.error)

    decodes = decode_all(img, names)
    attempts = [attempt("original", name, r) for name, r in decodes.items()]
    success = next((a for a in attempts if a.success), None)
    found_points: list[tuple[np.ndarray, str]] = [
        (r.points, name) for name, r in decodes.items() if r.points is not None and r.text is not None
    ]
    gray8 = _to_gray8(img)
    detected: tuple[np.ndarray | None, str | None] | None = None

    def detection() -> tuple[np.ndarray | None, str | None]:
        nonlocal detected
        if detected is None:
            detected = detect_corners(gray8)
        return detected

    if success is None:
        for method in retries:
            func, needs_corners = RETRY_METHODS[method]
            pre = func(gray8, detection()[0]) if needs_corners else func(gray8)
            if pre is None:
                continue
            for name in names:
                result = DECODERS[name].decode(pre.image)
                a = attempt(method, name, result)
                attempts.append(a)
                if result.text is not None and result.points is not None:
                    found_points.append((_apply(pre.to_original, result.points), name))
                if a.success:
                    success = a
                    break
            if success is not None:
                break
    text = success.text if success else next((a.text for a in attempts if a.text is not None), None)
    base = dict(source=source, expected=expected, text=text, read_by=success, decodes=decodes,
                attempts=tuple(attempts), lighting=lighting, gray=gray,
                decode_grade="A" if success else "F")
    if not measure:
        return Validation(**base, seconds=time.perf_counter() - start, message="not measured (measure=False)")

    # Locate: a reading decoder's corners (the successful one first), else a detector's.
    corners, corners_from = None, None
    if success is not None:
        for pts, name in found_points:
            if name == success.decoder and _quad_ok(pts, gray8.shape):
                corners, corners_from = pts, name
                break
    if corners is None:
        for pts, name in found_points:
            if _quad_ok(pts, gray8.shape):
                corners, corners_from = pts, name
                break
    if corners is None:
        corners, corners_from = detection()
    if corners is None:
        return Validation(**base, seconds=time.perf_counter() - start,
                          message="no symbol found: no decoder or detector located a QR code")

    measured = _gray_for_measures(img, gray)
    versions = None
    if text is not None:
        try:
            # one below segno's smallest version at level L: another encoder's mixed-mode
            # segments may fit the text into one version less
            smallest = max(MIN_VERSION, encode(text, ecc="L").version - 1)
        except PayloadError:
            smallest = MIN_VERSION
        side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
        versions = [v for v in range(smallest, MAX_VERSION + 1) if (4 * v + 17) * MIN_MODULE_PX <= side] or [smallest]
    version, corners, corr = estimate_version(measured, corners, versions)
    if version is None:
        return Validation(**base, corners=corners, corners_from=corners_from, pattern_correlation=corr,
                          seconds=time.perf_counter() - start,
                          message=f"the finder and timing patterns fit no version (correlation {corr:.2f} "
                                  f"< {MIN_PATTERN_CORRELATION}); the located corners may be off")
    corners, corr = refine_corners(measured, corners, version)
    n = 4 * version + 17
    k, q = RECTIFIED_MODULE_PX, RECTIFIED_QUIET_ZONE
    rect = rectify_symbol(measured, corners, n)
    origin = (q * k, q * k)
    means = module_means_from_image(rect, origin, k, (n, n))
    sm = measure_symbol(means, symbol_pixels(rect, origin, k, (n, n)))
    matrix_read = means < sm.threshold
    ecc, mask, dist = read_format(matrix_read, version)
    m_ecc, m_mask, m_dist = read_format(matrix_read.T, version)
    mirrored = m_dist < dist
    if mirrored:  # a mirror-image code (printed through, seen from behind): its transpose reads
        ecc, mask = m_ecc, m_mask
        corners = corners[[0, 3, 2, 1]]
        rect = np.ascontiguousarray(rect.T)
        sm = measure_symbol(means.T, symbol_pixels(rect, origin, k, (n, n)))
        means = sm.module_means
        matrix_read = np.ascontiguousarray(matrix_read.T)
    # Codewords as a decoder would read the sampled modules: with the global threshold,
    # and with a local one (uneven light); the read with fewer codeword errors counts.
    from scipy.ndimage import uniform_filter

    local = means < uniform_filter(means, LOCAL_THRESHOLD_MODULES, mode="nearest")
    best = None
    for name, matrix in (("global", matrix_read), ("local", local)):
        c_ecc, c_mask, _ = read_format(matrix, version)
        ref_m, errs, how = _symbol_reference(expected if expected is not None else text, matrix, version, c_ecc, c_mask)
        key = (ref_m is None, sum(e if e >= 0 else 10**6 for e in errs))
        if best is None or key < best[0]:
            best = (key, name, c_ecc, c_mask, ref_m, errs, how)
    _, codeword_threshold, ecc, mask, reference, block_errors, uec_method = best
    uec = unused_error_correction(block_errors, version, ecc)
    mod_grade = codeword_grade(sm.modulation, version, ecc)
    fields: dict[str, Any] = dict(
        corners=corners, corners_from=corners_from, version=version, ecc=ecc, mask=mask, mirrored=mirrored,
        pattern_correlation=corr, module_means=sm.module_means, matrix_read=matrix_read,
        sc=sm.sc, sc_grade=sm.sc_grade, min_modulation=sm.min_modulation, modulation_grade=mod_grade,
        uec=uec, uec_grade=grade_uec(uec), uec_method=uec_method, codeword_threshold=codeword_threshold,
        block_errors=block_errors, rectified=rect,
    )
    parts = [base["decode_grade"], sm.sc_grade, mod_grade, fields["uec_grade"]]
    dark = matrix_read
    if reference is not None:
        sign = np.where(reference, -1.0, 1.0)
        margin = sign * (means - sm.threshold) * (2.0 / sm.sc if sm.sc > 0 else 0.0)
        rm_grade = codeword_grade(margin, version, ecc)
        meaningful = function_pattern_mask(version) | (codeword_map(version, ecc)[..., 0] >= 0)
        fields.update(matrix_reference=reference, wrong_modules=(matrix_read != reference) & meaningful,
                      min_reflectance_margin=float(margin.min()), reflectance_margin_grade=rm_grade)
        parts.append(rm_grade)
        dark = reference
    cc = cell_contrast(means, dark)
    fields.update(cell_contrast=cc, cell_contrast_grade=grade_cell_contrast(cc))
    overall = _letter(min(_numeric(p) for p in parts))
    return Validation(**base, **fields, grade=overall, seconds=time.perf_counter() - start)


# ----------------------------------------------------------------------------- files
def check_image_file(path: str | os.PathLike) -> None:
    """Check that ``path`` is an image file without decoding its pixels (its header only).

    Raises
    ------
    InputError
        The file does not exist.
    PhotoError
        The file is not an image Pillow recognises.
    """
    from pathlib import Path

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path} does not exist; pass the path of a photo or render")
    try:
        with Image.open(path):
            pass
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise PhotoError(f"cannot read {path} as an image ({exc}); pass a PNG, JPEG or TIFF file") from None


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as 8-bit sRGB gray or **RGB** (the decoders' input).

    Parameters
    ----------
    path : str or path-like
        PNG, JPEG, TIFF, BMP... anything Pillow reads. 16-bit gray is scaled to 8 bits,
        palette images are converted to RGB, and transparent pixels are composited on
        white (a code with a transparent background reads as it shows on a page).

    Returns
    -------
    (H, W) or (H, W, 3) uint8, sRGB-encoded

    Raises
    ------
    InputError
        The file does not exist.
    PhotoError
        The file is not a readable image.
    """
    from pathlib import Path

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path} does not exist; pass the path of a photo or render")
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im, dtype=np.float64)
                scale = 255.0 / 65535.0 if arr.max() > 255 else 1.0
                return np.clip(np.rint(arr * scale), 0, 255).astype(np.uint8)
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                # transparent pixels show the page behind them: white, as a viewer or printer shows them
                white = Image.new("RGBA", im.size, (255, 255, 255, 255))
                return np.asarray(Image.alpha_composite(white, im.convert("RGBA")).convert("RGB"), dtype=np.uint8).copy()
            if im.mode == "L":
                return np.asarray(im, dtype=np.uint8).copy()
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise PhotoError(f"cannot read {path} as an image ({exc}); pass a PNG, JPEG or TIFF file") from None



# ----------------------------------------------------------------------------- annotation
#: Annotation colours (RGB): modules read dark, read light, read wrong.
ANNOTATE_DARK = (40, 110, 255)
ANNOTATE_LIGHT = (255, 190, 0)
ANNOTATE_WRONG = (230, 20, 20)


def annotate(validation: Validation) -> np.ndarray | None:
    """An image of the rectified symbol with its modules classified.

    Each module gets a dot at its centre (blue read dark, amber read light); modules
    read on the wrong side of the threshold against the reference symbol are framed in
    red.

    Parameters
    ----------
    validation : Validation

    Returns
    -------
    (H, W, 3) uint8, **RGB**, sRGB-encoded, or None when the symbol was not measured.
    """
    import cv2

    if validation.rectified is None or validation.matrix_read is None:
        return None
    rect = validation.rectified
    if validation.gray == "linear":
        base = to_uint8_srgb(np.clip(rect, 0, 1))
    else:
        base = np.rint(np.clip(rect, 0, 1) * 255).astype(np.uint8)
    out = np.ascontiguousarray(np.repeat(base[..., None], 3, axis=2))
    k, q = RECTIFIED_MODULE_PX, RECTIFIED_QUIET_ZONE
    n = validation.matrix_read.shape[0]
    wrong = validation.wrong_modules if validation.wrong_modules is not None else np.zeros((n, n), bool)
    radius = max(1, k // 5)
    for r in range(n):
        for c in range(n):
            cx, cy = (c + q) * k + k // 2, (r + q) * k + k // 2
            colour = ANNOTATE_DARK if validation.matrix_read[r, c] else ANNOTATE_LIGHT
            cv2.circle(out, (cx, cy), radius, colour, -1)
            if wrong[r, c]:
                x0, y0 = (c + q) * k, (r + q) * k
                cv2.rectangle(out, (x0, y0), (x0 + k - 1, y0 + k - 1), ANNOTATE_WRONG, 1)
    return out
