"""The validator's steps in order: decode with retries, locate, fit the grid, read, grade."""

from __future__ import annotations

import time
from typing import Any, Iterable, Sequence

import numpy as np

from carve.decoders import DECODERS, DecodeResult, as_decoder_image, decode_all, decoder_names
from carve.qr import MAX_VERSION, MIN_VERSION, encode
from protocols.validate.codewords import (
    classify_modules,
    read_format,
    symbol_reference,
    symbology_identifier,
)
from protocols.validate.detection import detect_corners, quad_ok
from protocols.validate.geometry import (
    MIN_MODULE_PX,
    MIN_PATTERN_CORRELATION,
    RECTIFIED_MODULE_PX,
    RECTIFIED_QUIET_ZONE,
    ModuleGrid,
    axial_nonuniformity,
    estimate_version,
    fit_module_grid,
    grid_nonuniformity,
    pattern_correlation,
    rectify_symbol,
    refine_corners,
)
from protocols.validate.grading import (
    DEFAULT_THRESHOLD,
    QUIET_ZONE_MODULES,
    THRESHOLDS,
    MeasurementConditions,
    SymbolGrades,
    grade_symbol,
    meaningful_modules,
)
from protocols.validate.results import DEFAULT_GRAY, GRAY_SPACES, Attempt, Validation
from protocols.validate.retries import DEFAULT_RETRIES, RETRY_METHODS, reduce_for_retries, to_gray8
from sim.color import from_uint8_srgb, luminance
from sim.checks import validate_method
from sim.errors import InputError, PayloadError
from sim.measures import module_means_from_image, module_means_from_samples, symbol_pixels
from sim.warp import apply_homography

__all__ = ["validate", "grade_module_samples"]


def _gray_for_measures(image: np.ndarray, space: str) -> np.ndarray:
    if space == "encoded":
        g = image.astype(np.float64) / 255.0
        return g if g.ndim == 2 else g @ np.array([0.2126, 0.7152, 0.0722])
    linear = from_uint8_srgb(image)
    return linear if linear.ndim == 2 else luminance(linear)


def _decode_with_retries(img, names, retries, expected):
    """Every decoder on the image, then the retries in order until one reads (to ``expected``)."""

    def attempt(method: str, name: str, result: DecodeResult) -> Attempt:
        matches = None if expected is None or result.text is None else result.text == expected
        return Attempt(method, name, result.text, matches, result.seconds, result.error)

    decodes = decode_all(img, names)
    attempts = [attempt("original", name, r) for name, r in decodes.items()]
    success = next((a for a in attempts if a.success), None)
    found: list[tuple[np.ndarray, str]] = [
        (r.points, name) for name, r in decodes.items() if r.points is not None and r.text is not None
    ]
    gray8 = to_gray8(img)
    detected: list = []

    def detection():
        if not detected:
            detected.append(detect_corners(gray8))
        return detected[0]

    if success is None and retries:
        # a large image is retried on a reduced copy: the retry work is bounded by RETRY_MAX_PIXELS
        small = reduce_for_retries(gray8)
        small_corners: list = []

        def corners_small():
            if not small_corners:
                corners = detection()[0]
                small_corners.append(None if corners is None else apply_homography(np.linalg.inv(small.to_original), corners))
            return small_corners[0]

        for method in retries:
            func, needs_corners = RETRY_METHODS[method]
            pre = func(small.image, corners_small()) if needs_corners else func(small.image)
            if pre is None:
                continue
            back = small.to_original @ pre.to_original
            for name in names:
                result = DECODERS[name].decode(pre.image)
                a = attempt(method, name, result)
                attempts.append(a)
                if result.text is not None and result.points is not None:
                    found.append((apply_homography(back, result.points), name))
                if a.success:
                    success = a
                    break
            if success is not None:
                break
    return decodes, attempts, success, found, gray8, detection


def _locate(success, found, shape, detection):
    """Corners of a reading decoder (the successful one first), else of a detector."""
    if success is not None:
        for pts, name in found:
            if name == success.decoder and quad_ok(pts, shape):
                return pts, name
    for pts, name in found:
        if quad_ok(pts, shape):
            return pts, name
    return detection()


def _candidate_versions(text: str | None, corners: np.ndarray) -> list[int] | None:
    if text is None:
        return None
    try:
        # one below segno's smallest version at level L: another encoder's mixed-mode
        # segments may fit the text into one version less
        smallest = max(MIN_VERSION, encode(text, ecc="L").version - 1)
    except PayloadError:
        smallest = MIN_VERSION
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    return [v for v in range(smallest, MAX_VERSION + 1) if (4 * v + 17) * MIN_MODULE_PX <= side] or [smallest]


def _quiet_zone(measured: np.ndarray, grid: ModuleGrid) -> tuple[np.ndarray, int]:
    """Module means of the symbol and its quiet zone (nan outside the image), and the quiet zone's width inside it."""
    n, k, q = grid.size, RECTIFIED_MODULE_PX, QUIET_ZONE_MODULES
    wide = rectify_symbol(measured, grid, module_px=k, quiet_zone=q)
    means = module_means_from_image(wide, (0, 0), k, (n + 2 * q, n + 2 * q))
    c = np.arange(n + 2 * q) + 0.5 - q
    uu, vv = np.meshgrid(c, c)
    xy = grid.to_image(np.column_stack([uu.ravel(), vv.ravel()])).reshape(n + 2 * q, n + 2 * q, 2)
    h, w = measured.shape
    inside = (xy[..., 0] >= 0) & (xy[..., 0] <= w) & (xy[..., 1] >= 0) & (xy[..., 1] <= h)
    visible = 0
    for width in range(1, q + 1):  # the widest band of quiet zone wholly in the image
        band = np.zeros((n + 2 * q, n + 2 * q), dtype=bool)
        band[q - width : q + n + width, q - width : q + n + width] = True
        band[q : q + n, q : q + n] = False
        if not inside[band].all():
            break
        visible = width
    return np.where(inside, means, np.nan), visible


def validate(
    image: Any,
    *,
    expected: str | None = None,
    decoders: Iterable[str] | None = None,
    retries: Sequence[str] | None = DEFAULT_RETRIES,
    gray: str = DEFAULT_GRAY,
    lighting: str | None = None,
    conditions: MeasurementConditions | None = None,
    threshold: str = DEFAULT_THRESHOLD,
    source: str | None = None,
    measure: bool = True,
    located: ModuleGrid | None = None,
) -> Validation:
    """Decode (with retries), locate, fit the module grid, read, measure and grade one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8, sRGB-encoded
        A photo or render, gray or **RGB**.
    expected : str, optional
        The text the code should hold; an attempt reading another text is not a success
        and the retries go on.
    decoders : iterable of str, optional
        Decoders to use; default every available one.
    retries : sequence of str or None
        Keys of :data:`~protocols.validate.retries.RETRY_METHODS`, tried in order when the
        image as given is not read; None or () for no retries. Images over
        :data:`~protocols.validate.retries.RETRY_MAX_PIXELS` are retried on a reduced copy.
    gray : {'linear', 'encoded'}
        Measure linear reflectance (ISO) or the stored sRGB values.
    lighting : str, optional
        The lighting the image was taken under, kept in the result for reports.
    conditions : MeasurementConditions, optional
        Aperture, wavelength and lighting angle for the formal grade notation.
    threshold : {'local', 'global'}
        What modulation and reflectance margin are graded against (both are reported).
    source : str, optional
        Where the image came from, kept in the result.
    measure : bool
        False skips locating and measuring (decode rates only).
    located : ModuleGrid, optional
        Where the modules lie, known already: the ``grid`` of another photograph's
        :class:`Validation`, taken with the same camera from the same place (another
        lighting). The symbol is then measured there, not searched for, refined and fitted
        again (``corners_from`` 'given'); a photograph no decoder reads is measured too.

    Returns
    -------
    Validation
        True-valued when read (to ``expected`` when given).

    Raises
    ------
    InputError
        Bad image, unknown decoder or retry name, unknown gray space or threshold.
    BackendUnavailable
        A decoder named explicitly is not installed here.
    """
    start = time.perf_counter()
    img = as_decoder_image(image)
    validate_method(gray, GRAY_SPACES, "gray space")
    validate_method(threshold, THRESHOLDS, "threshold")
    if expected is not None and not isinstance(expected, str):
        raise InputError(f"expected must be text (str), got {type(expected).__name__}")
    if conditions is not None and not isinstance(conditions, MeasurementConditions):
        raise InputError(f"conditions must be a MeasurementConditions, got {type(conditions).__name__}")
    version = None if located is None else _located_version(located)
    names = decoder_names(decoders)
    retries = tuple(retries or ())
    for method in retries:
        validate_method(method, RETRY_METHODS, "retry method")

    decodes, attempts, success, found, gray8, detection = _decode_with_retries(img, names, retries, expected)
    text = success.text if success else next((a.text for a in attempts if a.text is not None), None)
    base = dict(source=source, expected=expected, text=text, read_by=success, decodes=decodes,
                attempts=tuple(attempts), lighting=lighting, conditions=conditions or MeasurementConditions(),
                gray=gray, decode_grade="A" if success else "F")
    if not measure:
        return Validation(**base, seconds=time.perf_counter() - start, message="not measured (measure=False)")

    if located is not None:
        measured = _gray_for_measures(img, gray)
        return Validation(**base, **_measure(measured, located.corners, version, expected, text, threshold,
                                             success is not None, grid=located),
                          corners_from="given", pattern_correlation=pattern_correlation(measured, located.corners, version),
                          seconds=time.perf_counter() - start)
    corners, corners_from = _locate(success, found, gray8.shape, detection)
    if corners is None:
        return Validation(**base, seconds=time.perf_counter() - start,
                          message="no symbol found: no decoder or detector located a QR code")

    measured = _gray_for_measures(img, gray)
    version, corners, corr = estimate_version(measured, corners, _candidate_versions(text, corners))
    if version is None:
        return Validation(**base, corners=corners, corners_from=corners_from, pattern_correlation=corr,
                          seconds=time.perf_counter() - start,
                          message=f"the finder and timing patterns fit no version (correlation {corr:.2f} "
                                  f"< {MIN_PATTERN_CORRELATION}); the located corners may be off")
    corners, corr = refine_corners(measured, corners, version)
    return Validation(**base, **_measure(measured, corners, version, expected, text, threshold, success is not None),
                      corners_from=corners_from, pattern_correlation=corr, seconds=time.perf_counter() - start)


def _located_version(located) -> int:
    """The version of a given module grid (InputError if it is no grid of a QR symbol)."""
    if not isinstance(located, ModuleGrid):
        raise InputError(f"located must be a ModuleGrid (a Validation's grid), got {type(located).__name__}")
    version, rest = divmod(located.size - 17, 4)
    if rest or not MIN_VERSION <= version <= MAX_VERSION:
        raise InputError(f"located grid has {located.size} modules a side: no QR version has that")
    return version


def _measure(measured, corners, version, expected, text, threshold, decoded, grid: ModuleGrid | None = None) -> dict:
    """Grid (fitted unless given), modules read, reference and grades of a located symbol of known version."""
    n = 4 * version + 17
    k, q = RECTIFIED_MODULE_PX, RECTIFIED_QUIET_ZONE
    origin = (q * k, q * k)
    if grid is None:
        grid = fit_module_grid(measured, corners, version, classify_modules)
    rect = rectify_symbol(measured, grid, module_px=k, quiet_zone=q)
    means = module_means_from_image(rect, origin, k, (n, n))
    read = classify_modules(means)
    ecc, mask, dist = read_format(read, version)
    m_ecc, m_mask, m_dist = read_format(read.T, version)
    mirrored = m_dist < dist
    qz_means, qz_visible = _quiet_zone(measured, grid)
    if mirrored:  # a mirror-image code (printed through, seen from behind): its transpose reads
        ecc, mask = m_ecc, m_mask
        corners = corners[[0, 3, 2, 1]]
        rect = np.ascontiguousarray(rect.T)
        means = np.ascontiguousarray(means.T)
        read = np.ascontiguousarray(read.T)
    ref = symbol_reference(expected if expected is not None else text, read, version, ecc, mask)
    meaningful = meaningful_modules(version, ecc)
    grades = grade_symbol(
        means, symbol_pixels(rect, origin, k, (n, n)), version, ecc, read=read, reference=ref.matrix,
        block_errors=ref.block_errors, decoded=decoded, threshold=threshold,
        quiet_zone_means=qz_means, quiet_zone_visible=qz_visible,
        axial=axial_nonuniformity(grid), grid=grid_nonuniformity(grid),
    )
    return dict(
        corners=corners, grid=grid, version=version, ecc=ecc, mask=mask, mirrored=mirrored,
        module_means=means, matrix_read=read, matrix_reference=ref.matrix,
        wrong_modules=None if ref.matrix is None else (read != ref.matrix) & meaningful,
        grades=grades, uec_method=ref.method, codeword_threshold="local", block_errors=ref.block_errors,
        symbology_identifier=None if ref.data_codewords is None else symbology_identifier(ref.data_codewords, version),
        grade=grades.grade, rectified=rect,
    )


def grade_module_samples(samples: np.ndarray, symbol, text: str | bytes | None = None) -> "SymbolGrades":
    """The validator's grades of a carve's predicted samples (``report.json``'s simulated grade).

    The same steps as :func:`validate` after sampling: module means, the local-threshold
    read, the Reed-Solomon reference with its block errors, :func:`grade_symbol`.

    Parameters
    ----------
    samples : (n, n, s, s) float, linear gray
        Predicted gray at the samples of each module.
    symbol : carve.qr.QRSymbol
        The symbol carved (version, level, mask; its matrix is the reference).
    text : str or bytes, optional
        Its payload, the reference where a block does not decode.

    Returns
    -------
    SymbolGrades
    """
    values = np.asarray(samples, dtype=np.float64)
    means = module_means_from_samples(values)
    read = classify_modules(means)
    payload = text.decode("utf-8", "replace") if isinstance(text, bytes) else text
    ref = symbol_reference(payload, read, symbol.version, symbol.ecc, symbol.mask)
    reference = np.asarray(symbol.matrix, dtype=bool)
    return grade_symbol(means, values, symbol.version, symbol.ecc, read=read, reference=reference,
                        block_errors=ref.block_errors)
