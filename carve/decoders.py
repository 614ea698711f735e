"""Adapters over the real QR decoders, one result type for all of them.

Five decoders under fixed names, in this order (:data:`DECODERS`):

================  ==============================================================
``zxing-cpp``     ``zxingcpp.read_barcodes``, full-size QR codes only (Model 1, 2)
``zbar``          ``pyzbar.pyzbar.decode`` over Debian's ``libzbar0``
``opencv``        ``cv2.QRCodeDetector``
``opencv-aruco``  ``cv2.QRCodeDetectorAruco`` (OpenCV >= 4.8)
``wechat``        ``cv2.wechat_qrcode_WeChatQRCode()`` built without its CNN model
                  files, so it runs its classic (ZXing-derived) detector
================  ==============================================================

Every adapter takes the same image: an 8-bit sRGB-encoded photo or render, ``(H, W)``
gray or ``(H, W, 3)`` **RGB** (converted to BGR internally for OpenCV), and returns a
:class:`DecodeResult` that is false-valued when nothing was read. A code that does not
decode is a result, not an exception; a decoder that raises on an image gives a result
with ``error`` set. Exceptions are for input that cannot be processed
(:class:`~sim.errors.InputError`) and for a decoder that is not installed here
(:class:`~sim.errors.BackendUnavailable`).

Where an image holds several codes, the first one the decoder reports is returned, in
the decoder's own order (for two codes side by side, zxing-cpp and WeChat gave the left
one, zbar and opencv-aruco the right one); ``opencv`` then reads none.

Linear gray images from ``sim.render`` must be encoded first with
``sim.color.to_uint8_srgb``; float images are refused rather than guessed at.

Examples
--------
>>> import numpy as np
>>> from carve.decoders import decode
>>> result = decode(np.full((64, 64), 255, np.uint8))
>>> bool(result), result.text
(False, None)
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from sim.errors import BackendUnavailable, InputError
from sim.checks import validate_method

__all__ = [
    "DecodeResult",
    "Decoder",
    "ZXingCppDecoder",
    "ZBarDecoder",
    "OpenCVDecoder",
    "OpenCVArucoDecoder",
    "WeChatDecoder",
    "DECODERS",
    "decoder_names",
    "DEFAULT_DECODER",
    "CORNER_ORDER",
    "ZBAR_INSTALL_HINT",
    "OPENCV_INSTALL_HINT",
    "as_decoder_image",
    "available_decoders",
    "get_decoder",
    "decode",
    "decode_all",
]

#: Decoder used by :func:`decode` when none is named.
DEFAULT_DECODER = "zxing-cpp"

#: How to install the zbar shared library that pyzbar loads (Debian / Ubuntu).
ZBAR_INSTALL_HINT = "apt-get install --no-install-recommends libzbar0"

#: How to install the OpenCV build that has all three OpenCV decoders.
OPENCV_INSTALL_HINT = "pip install opencv-contrib-python-headless"

#: Order of the four corner points in :attr:`DecodeResult.points`.
CORNER_ORDER = ("top-left", "top-right", "bottom-right", "bottom-left")


@dataclass(frozen=True, eq=False)
class DecodeResult:
    """What one decoder read from one image; false-valued when nothing was read.

    Attributes
    ----------
    decoder : str
        Name of the decoder, a key of :data:`DECODERS`.
    text : str or None
        Decoded payload text, or None when no code was read.
    points : (4, 2) float64 array or None, pixels
        Corners of the decoded symbol (outer corners of its module grid, quiet zone
        excluded) in pixel coordinates, x to the right and y down, ordered top-left,
        top-right, bottom-right, bottom-left *in the symbol's own frame* (top-left is
        the outer corner of the finder pattern opposite the finder-less corner, which
        is bottom-right), so the order follows the code when the image is rotated.
        Accurate to about a pixel (zbar's corners sit about a pixel inside). Read-only;
        None when nothing was read.
    seconds : float, s
        Wall-clock time of the decoder call, channel conversion included, detector
        construction excluded.
    error : str or None
        ``"ExceptionType: message"`` when the decoder raised on this image; None for a
        plain miss and for a read.
    """

    decoder: str
    text: str | None
    points: np.ndarray | None
    seconds: float
    error: str | None = None

    def __bool__(self) -> bool:
        return self.text is not None


def as_decoder_image(image: Any, name: str = "image") -> np.ndarray:
    """Check an image for the decoders and return it as a C-contiguous uint8 array.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array, sRGB-encoded
        Gray, or colour in **RGB** channel order.
    name : str
        Argument name used in error messages.

    Returns
    -------
    (H, W) or (H, W, 3) uint8 ndarray, C-contiguous (a copy only where needed).

    Raises
    ------
    InputError
        Not uint8 (float images must be encoded with ``sim.color.to_uint8_srgb``),
        not 2-D gray or 3-channel RGB, or empty.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        if arr.dtype.kind == "f":
            hint = (
                "decoders read 8-bit sRGB-encoded images: convert linear gray in [0, 1] "
                "with sim.color.to_uint8_srgb(image)"
            )
        elif arr.dtype.kind == "b":
            hint = "render a module matrix as an 8-bit image first, e.g. np.where(matrix, 0, 255).astype(np.uint8)"
        else:
            hint = "pass 8-bit sRGB-encoded values (0-255) as np.uint8"
        raise InputError(f"{name} has dtype {arr.dtype}, expected uint8; {hint}")
    if arr.ndim == 3 and arr.shape[2] == 4:
        raise InputError(f"{name} has 4 channels (RGBA?); drop the alpha channel with {name}[..., :3]")
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise InputError(f"{name} must have shape (H, W) gray or (H, W, 3) RGB, got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InputError(f"{name} is empty (shape {arr.shape}); pass an image with pixels")
    return np.ascontiguousarray(arr)


def _as_quad(points: Any) -> np.ndarray | None:
    """Return four corner points as a read-only (4, 2) float64 array, or None if unusable."""
    if points is None:
        return None
    quad = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if quad.shape != (4, 2) or not np.all(np.isfinite(quad)):
        return None
    quad.setflags(write=False)
    return quad


class Decoder(ABC):
    """One real QR decoder behind the common interface.

    Subclasses set :attr:`name`, say in their docstring which channel order the
    backend needs, and implement ``_probe`` (why it is unavailable, or None),
    ``_make`` (build the backend object) and ``_read`` (one decode).

    The backend is imported on first use and built once per thread (OpenCV's detectors
    keep state between calls, so one instance must not be shared by threads); an
    adapter may therefore be used from several threads at once.
    """

    #: The decoder's fixed name, a key of :data:`DECODERS`.
    name: str = ""

    def __init__(self) -> None:
        self._reason: str | None = None
        self._probed = False
        self._local = threading.local()

    @property
    def reason(self) -> str | None:
        """Why the decoder is unavailable here and how to fix it; None when available."""
        if not self._probed:
            self._reason = self._probe()
            self._probed = True
        return self._reason

    @property
    def available(self) -> bool:
        """Whether the decoder's library is installed and usable here."""
        return self.reason is None

    def decode(self, image: Any) -> DecodeResult:
        """Decode the first QR code in ``image``.

        Parameters
        ----------
        image : (H, W) or (H, W, 3) uint8 array, sRGB-encoded
            Gray, or colour in **RGB** order.

        Returns
        -------
        DecodeResult
            False-valued when no code was read; ``error`` set when the decoder raised.

        Raises
        ------
        InputError
            The image is not an 8-bit gray or RGB image (see :func:`as_decoder_image`).
        BackendUnavailable
            The decoder is not installed here; the message says how to install it.
        """
        return self._decode_checked(as_decoder_image(image))

    def _decode_checked(self, image: np.ndarray) -> DecodeResult:
        if not self.available:
            raise BackendUnavailable(f"decoder {self.name!r} is unavailable: {self.reason}")
        backend = self._backend()
        start = time.perf_counter()
        try:
            text, points = self._read(backend, image)
        except Exception as exc:  # the decoder's own failure on this image is a result
            return DecodeResult(self.name, None, None, time.perf_counter() - start, f"{type(exc).__name__}: {exc}")
        seconds = time.perf_counter() - start
        if text is None:
            return DecodeResult(self.name, None, None, seconds)
        return DecodeResult(self.name, text, _as_quad(points), seconds)

    def _backend(self) -> Any:
        backend = getattr(self._local, "backend", None)
        if backend is None:
            backend = self._make()
            self._local.backend = backend
        return backend

    @abstractmethod
    def _probe(self) -> str | None:
        """Return why the backend cannot be used here, or None if it can."""

    @abstractmethod
    def _make(self) -> Any:
        """Build the backend object (a module or a detector); called once per thread."""

    @abstractmethod
    def _read(self, backend: Any, image: np.ndarray) -> tuple[str | None, Any]:
        """Decode a checked uint8 gray or RGB image: (text or None, corner points or None)."""

    def __repr__(self) -> str:
        state = "available" if self.available else f"unavailable: {self.reason}"
        return f"<{type(self).__name__} {self.name!r} {state}>"


class ZXingCppDecoder(Decoder):
    """zxing-cpp (``zxingcpp.read_barcodes``), restricted to full-size QR codes.

    Channel order: gray or **RGB** in; RGB is reversed to the BGR that zxing-cpp's numpy
    input expects. Library defaults otherwise (tries rotations, downscaling and inverted
    codes). Micro QR and rMQR are not read, like the other four decoders.
    Thread-safe (stateless calls).
    """

    name = "zxing-cpp"

    def _probe(self) -> str | None:
        try:
            import zxingcpp  # noqa: F401
        except ImportError as exc:
            return f"zxingcpp cannot be imported ({exc}); install it with `pip install zxing-cpp`"
        return None

    def _make(self) -> Any:
        import zxingcpp

        fmt = zxingcpp.BarcodeFormat
        if hasattr(fmt, "QRCodeModel2"):
            # zxing-cpp >= 3: QRCode names the family that also holds Micro QR and rMQR.
            return zxingcpp, (fmt.QRCodeModel1, fmt.QRCodeModel2)
        return zxingcpp, fmt.QRCode

    def _read(self, backend: Any, image: np.ndarray) -> tuple[str | None, Any]:
        zxingcpp, formats = backend
        if image.ndim == 3:
            image = np.ascontiguousarray(image[..., ::-1])
        found = zxingcpp.read_barcodes(image, formats=formats)
        if not found:
            return None, None
        pos = found[0].position
        corners = (pos.top_left, pos.top_right, pos.bottom_right, pos.bottom_left)
        return found[0].text, [(p.x, p.y) for p in corners]


class ZBarDecoder(Decoder):
    """zbar through pyzbar (``pyzbar.pyzbar.decode``), QR codes only.

    Channel order: gray or **RGB** in; zbar reads gray only, so RGB is converted with
    ``cv2.cvtColor(..., COLOR_RGB2GRAY)`` (Rec. 601 weights on the encoded values).
    Needs the zbar shared library (Debian: ``apt-get install --no-install-recommends
    libzbar0``). Text is zbar's UTF-8 output. pyzbar returns the corners as a convex
    hull in image order; they are reordered into the symbol's frame with zbar's
    reported orientation (a mirrored code comes out in mirrored order).
    Thread-safe (a new zbar scanner per call).
    """

    name = "zbar"

    def _probe(self) -> str | None:
        try:
            from pyzbar import pyzbar  # noqa: F401
        except ImportError as exc:
            if "zbar" in str(exc).lower() and "pyzbar" not in str(exc).lower():
                return f"pyzbar cannot load the zbar library ({exc}); install it with `{ZBAR_INSTALL_HINT}`"
            return (
                f"pyzbar cannot be imported ({exc}); install it with `pip install pyzbar` "
                f"and the zbar library with `{ZBAR_INSTALL_HINT}`"
            )
        except OSError as exc:
            return f"pyzbar cannot load the zbar library ({exc}); install it with `{ZBAR_INSTALL_HINT}`"
        return None

    def _make(self) -> Any:
        from pyzbar import pyzbar

        return pyzbar

    def _read(self, backend: Any, image: np.ndarray) -> tuple[str | None, Any]:
        if image.ndim == 3:
            import cv2

            image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        found = backend.decode(image, symbols=[backend.ZBarSymbol.QRCODE])
        if not found:
            return None, None
        first = found[0]
        return first.data.decode("utf-8", errors="replace"), _zbar_corners(first.polygon, first.orientation)


#: zbar orientation -> the image direction (x, y) of the symbol's top-left corner.
_ZBAR_TOP_LEFT = {"UP": (-1, -1), "LEFT": (-1, 1), "DOWN": (1, 1), "RIGHT": (1, -1), None: (-1, -1)}


def _zbar_corners(polygon: Any, orientation: str | None) -> np.ndarray | None:
    """Order zbar's hull points top-left, top-right, bottom-right, bottom-left of the symbol."""
    pts = np.array([(p.x, p.y) for p in polygon], dtype=np.float64)
    if pts.shape != (4, 2):
        return None
    centre = pts.mean(axis=0)
    # Increasing atan2 with y down runs clockwise on screen: TL -> TR -> BR -> BL.
    pts = pts[np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))]
    start = int(np.argmax(pts @ np.array(_ZBAR_TOP_LEFT.get(orientation, (-1, -1)), dtype=np.float64)))
    return np.roll(pts, -start, axis=0)


class _OpenCVBase(Decoder):
    """Shared probing and conversion of the three OpenCV decoders."""

    #: Attribute of ``cv2`` that builds the detector, and what provides it.
    _factory = ""
    _needs = ""

    def _probe(self) -> str | None:
        try:
            import cv2
        except ImportError as exc:
            return f"OpenCV cannot be imported ({exc}); install it with `{OPENCV_INSTALL_HINT}`"
        if not hasattr(cv2, self._factory):
            return f"cv2.{self._factory} is missing in OpenCV {cv2.__version__} ({self._needs}); install `{OPENCV_INSTALL_HINT}`"
        return None

    def _make(self) -> Any:
        import cv2

        return getattr(cv2, self._factory)()

    @staticmethod
    def _bgr(image: np.ndarray) -> np.ndarray:
        if image.ndim == 2:
            return image
        import cv2

        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR)


class OpenCVDecoder(_OpenCVBase):
    """OpenCV's ``cv2.QRCodeDetector`` (``detectAndDecode``).

    Channel order: gray or **RGB** in; RGB is converted to the BGR OpenCV expects.
    An empty string from OpenCV means "not read", so a code whose payload is empty
    reads as a miss. Its single-code detector reads nothing from an image that holds
    two codes (the extra finder patterns confuse it; OpenCV 5.1). One detector per
    thread (the detector keeps state).
    """

    name = "opencv"
    _factory = "QRCodeDetector"
    _needs = "OpenCV >= 4.3"

    def _read(self, backend: Any, image: np.ndarray) -> tuple[str | None, Any]:
        text, points, _straight = backend.detectAndDecode(self._bgr(image))
        return (text, points) if text else (None, None)


class OpenCVArucoDecoder(OpenCVDecoder):
    """OpenCV's ``cv2.QRCodeDetectorAruco`` (finder patterns found by the ArUco detector).

    Channel order: gray or **RGB** in; RGB is converted to the BGR OpenCV expects.
    An empty payload reads as a miss, as for ``opencv``. One detector per thread.
    """

    name = "opencv-aruco"
    _factory = "QRCodeDetectorAruco"
    _needs = "OpenCV >= 4.8"


class WeChatDecoder(_OpenCVBase):
    """WeChat's decoder from opencv-contrib (``cv2.wechat_qrcode_WeChatQRCode``).

    Built without its CNN detector and super-resolution model files, so it runs the
    classic ZXing-derived detector. Channel order: gray or **RGB** in; RGB is converted
    to the BGR OpenCV expects. ``detectAndDecode`` returns (texts, points) for all codes
    found; the first is kept. One detector per thread.
    """

    name = "wechat"
    _factory = "wechat_qrcode_WeChatQRCode"
    _needs = "the wechat_qrcode module of opencv-contrib"

    def _read(self, backend: Any, image: np.ndarray) -> tuple[str | None, Any]:
        texts, points = backend.detectAndDecode(self._bgr(image))
        if not texts:
            return None, None
        return texts[0], points[0] if len(points) else None


#: Decoder name -> adapter, in the fixed order tables and studies list them.
DECODERS: dict[str, Decoder] = {
    d.name: d for d in (ZXingCppDecoder(), ZBarDecoder(), OpenCVDecoder(), OpenCVArucoDecoder(), WeChatDecoder())
}


def available_decoders() -> tuple[str, ...]:
    """Names of the decoders usable here, in :data:`DECODERS` order.

    Returns
    -------
    tuple of str
        A subset of ``DECODERS``' keys; ``get_decoder(name).reason`` says why one is missing.
    """
    return tuple(name for name, adapter in DECODERS.items() if adapter.available)


def get_decoder(name: str) -> Decoder:
    """Return the adapter registered under ``name``.

    Raises
    ------
    InputError
        ``name`` is not a key of :data:`DECODERS` (the message lists the names).
    """
    if not isinstance(name, str):
        raise InputError(f"decoder must be a name (str), got {type(name).__name__}; choose one of: {', '.join(DECODERS)}")
    return DECODERS[validate_method(name, DECODERS, "decoder")]


def decode(image: Any, decoder: str = DEFAULT_DECODER) -> DecodeResult:
    """Decode the first QR code in ``image`` with one decoder.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array, sRGB-encoded
        Gray, or colour in **RGB** order.
    decoder : str
        A name in :data:`DECODERS`; default :data:`DEFAULT_DECODER`.

    Returns
    -------
    DecodeResult
        False-valued when nothing was read.

    Raises
    ------
    InputError
        Bad image or unknown decoder name.
    BackendUnavailable
        The named decoder is not installed here.
    """
    return get_decoder(decoder).decode(image)


def decoder_names(decoders: Iterable[str] | None = None) -> tuple[str, ...]:
    """The decoder names to run, in registry order: the available ones for None.

    Raises
    ------
    InputError
        An unknown name, or a single string where a list of names is needed.
    """
    if decoders is None:
        return available_decoders()
    if isinstance(decoders, str):
        raise InputError(f"decoders must be a list of names, e.g. [{decoders!r}], not a single string")
    chosen = {get_decoder(name).name for name in decoders}
    return tuple(name for name in DECODERS if name in chosen)


def decode_all(image: Any, decoders: Iterable[str] | None = None) -> dict[str, DecodeResult]:
    """Decode ``image`` with several decoders.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array, sRGB-encoded
        Gray, or colour in **RGB** order; checked once.
    decoders : iterable of str, optional
        Decoder names; default every available decoder (:func:`available_decoders`).

    Returns
    -------
    dict of str to DecodeResult
        One result per decoder, in :data:`DECODERS` order.

    Raises
    ------
    InputError
        Bad image, unknown name, or a single string where a list of names is needed.
    BackendUnavailable
        A decoder named explicitly is not installed here.
    """
    names = decoder_names(decoders)
    checked = as_decoder_image(image)
    return {name: DECODERS[name]._decode_checked(checked) for name in names}
