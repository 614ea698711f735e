"""What the validator returns: attempts, transformed images and the validation of one image."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols.validate.grading import MeasurementConditions, SymbolGrades, formal_notation

__all__ = ["Attempt", "Preprocessed", "Validation", "GRAY_SPACES", "DEFAULT_GRAY"]

#: Gray the measures are taken on: linear reflectance (ISO) or the stored sRGB values.
GRAY_SPACES = ("linear", "encoded")
DEFAULT_GRAY = "linear"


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
    conditions : MeasurementConditions
        Aperture, wavelength and lighting angle for the formal grade notation.
    gray : {'linear', 'encoded'}
        What the measures were taken on.
    corners : (4, 2) float64 or None, px
        Symbol corners TL, TR, BR, BL (symbol frame) in the original image, of the
        homography the local grid starts from.
    corners_from : str or None
        Which decoder or detector gave them; 'given' when the caller did (``validate(located=)``).
    grid : ModuleGrid or None
        Where every module was sampled (:func:`protocols.validate.geometry.fit_module_grid`).
    version : int or None
    ecc, mask : str or None, int or None
        Read from the symbol's format information (nearest valid pattern).
    mirrored : bool or None
        True for a mirror-image symbol (read through its transpose); ``corners`` are
        then in the mirrored order TL, BL, BR, TR of the image's quadrilateral.
    pattern_correlation : float or None
        Correlation of the sampled known function modules with their pattern, [-1, 1].
    module_means : (n, n) float64 or None
        Gaussian-weighted module means R on the rectified symbol.
    matrix_read : (n, n) bool or None
        Modules read dark: R below the module's local threshold
        (:func:`sim.measures.local_threshold`), as the decoders binarize.
    matrix_reference : (n, n) bool or None
        The symbol the modules should show (Reed-Solomon-corrected, or the re-encoded
        expected text).
    wrong_modules : (n, n) bool or None
        Function and codeword modules read on the wrong side of their threshold
        (remainder bits, which decoders ignore, are not counted). On a carve, the modules
        module optimization flipped white.
    grades : SymbolGrades or None
        Every graded parameter (:func:`protocols.validate.grading.grade_symbol`).
    uec_method : str or None
        ``"rs-decode"`` (errors found by Reed-Solomon decoding of each block) or
        ``"expected"`` (codewords compared with the re-encoded expected or decoded text).
    codeword_threshold : {'local'} or None
        The binarization the codewords were read with.
    block_errors : tuple of int or None
        Erroneous codewords per block (-1 for a block beyond correction).
    symbology_identifier : str or None
        AIM identifier (``]Q1`` ...) from the corrected data's mode indicators.
    decode_grade : str
        A when read (to the expected text, if given), else F.
    grade : str
        Overall ISO/IEC 15415 grade: the lowest of the graded parameters.
    rectified : (H, W) float64 or None
        The symbol resampled on its grid with :data:`~protocols.validate.geometry.RECTIFIED_QUIET_ZONE`
        modules of surround at :data:`~protocols.validate.geometry.RECTIFIED_MODULE_PX` px a
        module, in the ``gray`` space.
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
    conditions: MeasurementConditions = field(default_factory=MeasurementConditions)
    gray: str = "linear"
    corners: np.ndarray | None = field(default=None, repr=False)
    corners_from: str | None = None
    grid: Any = field(default=None, repr=False)
    version: int | None = None
    ecc: str | None = None
    mask: int | None = None
    mirrored: bool | None = None
    pattern_correlation: float | None = None
    module_means: np.ndarray | None = field(default=None, repr=False)
    matrix_read: np.ndarray | None = field(default=None, repr=False)
    matrix_reference: np.ndarray | None = field(default=None, repr=False)
    wrong_modules: np.ndarray | None = field(default=None, repr=False)
    grades: SymbolGrades | None = None
    uec_method: str | None = None
    codeword_threshold: str | None = None
    block_errors: tuple | None = None
    symbology_identifier: str | None = None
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

    # --- the grades, by parameter (None where not measured) -------------------------------
    def _param(self, name: str) -> str | None:
        return None if self.grades is None else self.grades.parameters.get(name)

    @property
    def numeric_grade(self) -> float:
        """Overall numeric grade 4.0-0.0 (0.0 when not measured)."""
        return 0.0 if self.grades is None else self.grades.numeric

    @property
    def notation(self) -> str:
        """ISO/IEC 15415 formal notation ``grade/aperture/wavelength/angle``."""
        return formal_notation(self.numeric_grade, self.conditions)

    @property
    def sc(self) -> float | None:
        return None if self.grades is None else self.grades.sc

    @property
    def sc_grade(self) -> str:
        return self._param("symbol_contrast") or "F"

    @property
    def min_modulation(self) -> float | None:
        return None if self.grades is None else self.grades.min_modulation

    @property
    def modulation_grade(self) -> str:
        return self._param("modulation") or "F"

    @property
    def min_reflectance_margin(self) -> float | None:
        return None if self.grades is None else self.grades.min_reflectance_margin

    @property
    def reflectance_margin_grade(self) -> str | None:
        return self._param("reflectance_margin")

    @property
    def uec(self) -> float | None:
        return None if self.grades is None else self.grades.uec

    @property
    def uec_grade(self) -> str | None:
        return self._param("unused_error_correction")

    @property
    def fixed_pattern_damage_grade(self) -> str | None:
        return self._param("fixed_pattern_damage")

    @property
    def quiet_zone_grade(self) -> str | None:
        return self._param("quiet_zone")

    @property
    def cell_contrast(self) -> float | None:
        return None if self.grades is None else self.grades.cell_contrast

    @property
    def cell_contrast_grade(self) -> str | None:
        return None if self.grades is None else self.grades.cell_contrast_grade

    @property
    def cell_modulation_grade(self) -> str | None:
        return None if self.grades is None else self.grades.cell_modulation_grade

    @property
    def reasons(self) -> tuple:
        """What lowers the grade and what would help (empty for an A)."""
        if self.grades is None:
            return () if self.message is None else (self.message,)
        return self.grades.reasons

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (no per-module arrays)."""

        def num(x):
            return None if x is None else round(float(x), 4)

        grades = None if self.grades is None else self.grades.to_dict()
        return {
            "source": self.source,
            "expected": self.expected,
            "text": self.text,
            "read": self.read_by is not None,
            "matches": self.matches,
            "read_by": None if self.read_by is None else {"method": self.read_by.method, "decoder": self.read_by.decoder},
            "decoders": {name: r.text is not None and (self.expected is None or r.text == self.expected)
                         for name, r in self.decodes.items()},
            "decoder_errors": {name: r.error for name, r in self.decodes.items() if r.error is not None},
            "attempts": len(self.attempts),
            "symbology_identifier": self.symbology_identifier,
            "lighting": self.lighting,
            "conditions": {"aperture": self.conditions.aperture, "wavelength": self.conditions.wavelength,
                           "angle_deg": self.conditions.angle_deg},
            "gray": self.gray,
            "corners": None if self.corners is None else np.round(self.corners, 2).tolist(),
            "corners_from": self.corners_from,
            "grid_patches": None if self.grid is None else self.grid.patches,
            "version": self.version,
            "ecc": self.ecc,
            "mask": self.mask,
            "mirrored": self.mirrored,
            "pattern_correlation": num(self.pattern_correlation),
            "grade": self.grade,
            "numeric_grade": round(self.numeric_grade, 1),
            "notation": self.notation,
            "reasons": list(self.reasons),
            "grades": {
                "overall": self.grade,
                "decode": self.decode_grade,
                "symbol_contrast": self.sc_grade if self.grades is not None else None,
                "modulation": self.modulation_grade if self.grades is not None else None,
                "reflectance_margin": self.reflectance_margin_grade,
                "fixed_pattern_damage": self.fixed_pattern_damage_grade,
                "quiet_zone": self.quiet_zone_grade,
                "axial_nonuniformity": self._param("axial_nonuniformity"),
                "grid_nonuniformity": self._param("grid_nonuniformity"),
                "unused_error_correction": self.uec_grade,
                "cell_contrast_29158": self.cell_contrast_grade,
                "cell_modulation_29158": self.cell_modulation_grade,
            },
            "measures": grades,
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
