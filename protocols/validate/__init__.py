"""The validator: read a QR code as a good scanner would, then grade it as a verifier would.

:func:`validate` takes one photo or render (8-bit sRGB, gray or **RGB**) and

1. decodes it with every decoder as given (:func:`carve.decoders.decode_all`); if none
   read it (or none read the expected text), retries on transformed images
   (:mod:`~protocols.validate.retries`: contrast stretch, CLAHE, sharpening, smoothing,
   Otsu and adaptive binarization, up- and downscaling, inversion, rectification of the
   symbol found by a detector), each with every decoder, until one reads;
2. locates the symbol (:mod:`~protocols.validate.detection`: the corners of a decoder
   that read it, else those of a detector), finds its version and refines the corners on
   every known function module, then fits a local module grid that follows the symbol
   piece by piece (:mod:`~protocols.validate.geometry`);
3. reads the modules against their local threshold, as decoders binarize, the format
   information and the codewords; recovers the symbol as it was made by a Reed-Solomon
   decode of each block (:mod:`~protocols.validate.codewords`);
4. grades it after ISO/IEC 15415, with ISO/IEC 29158 (DPM) cell contrast and cell
   modulation beside it (:mod:`~protocols.validate.grading`: one place for every grade,
   shared with a carve's ``report.json``).

Files in (:mod:`~protocols.validate.files`) and the annotated image
(:mod:`~protocols.validate.drawing`) are at the edges.

Expected outcomes are results: an image that does not decode gives a false-valued
:class:`Validation` with ``grade == "F"``; a symbol that cannot be found gives no
measures and says so in ``message``. Only unusable input raises (:class:`InputError`).

Examples
--------
>>> import numpy as np
>>> from carve.qr import encode, to_image
>>> v = validate(to_image(encode("HELLO", ecc="M").matrix, module_px=6), expected="HELLO")
>>> bool(v), v.read_by.method, v.version, v.ecc, v.grade, v.symbology_identifier
(True, 'original', 1, 'M', 'A', ']Q1')
"""

from __future__ import annotations

from sim.measures import GRADE_LETTERS

from protocols.validate.codewords import classify_modules, read_format, symbol_reference, symbology_identifier
from protocols.validate.detection import detect_corners, find_finder_patterns
from protocols.validate.drawing import annotate
from protocols.validate.files import MAX_IMAGE_PIXELS, check_image_file, image_from_array, load_image
from protocols.validate.geometry import (
    RECTIFIED_MODULE_PX,
    RECTIFIED_QUIET_ZONE,
    ModuleGrid,
    axial_nonuniformity,
    estimate_version,
    fit_module_grid,
    grid_nonuniformity,
    rectify_symbol,
    refine_corners,
    symbol_homography,
)
from protocols.validate.grading import (
    CELL_CONTRAST_GRADES,
    DEFAULT_THRESHOLD,
    GRADE_THRESHOLDS,
    THRESHOLDS,
    UEC_GRADES,
    MeasurementConditions,
    SymbolGrades,
    cell_contrast,
    codeword_grade,
    fixed_pattern_damage,
    formal_notation,
    grade_cell_contrast,
    grade_symbol,
    grade_uec,
    unused_error_correction,
)
from protocols.validate.results import DEFAULT_GRAY, GRAY_SPACES, Attempt, Preprocessed, Validation
from protocols.validate.retries import DEFAULT_RETRIES, RETRY_MAX_PIXELS, RETRY_METHODS, preprocess
from protocols.validate.validator import grade_module_samples, validate

__all__ = [
    "Attempt",
    "Preprocessed",
    "Validation",
    "ModuleGrid",
    "MeasurementConditions",
    "SymbolGrades",
    "RETRY_METHODS",
    "DEFAULT_RETRIES",
    "RETRY_MAX_PIXELS",
    "GRAY_SPACES",
    "DEFAULT_GRAY",
    "THRESHOLDS",
    "DEFAULT_THRESHOLD",
    "UEC_GRADES",
    "CELL_CONTRAST_GRADES",
    "GRADE_THRESHOLDS",
    "GRADE_LETTERS",
    "RECTIFIED_MODULE_PX",
    "RECTIFIED_QUIET_ZONE",
    "MAX_IMAGE_PIXELS",
    "preprocess",
    "detect_corners",
    "find_finder_patterns",
    "symbol_homography",
    "estimate_version",
    "refine_corners",
    "fit_module_grid",
    "rectify_symbol",
    "axial_nonuniformity",
    "grid_nonuniformity",
    "classify_modules",
    "read_format",
    "symbol_reference",
    "symbology_identifier",
    "unused_error_correction",
    "grade_uec",
    "cell_contrast",
    "grade_cell_contrast",
    "codeword_grade",
    "fixed_pattern_damage",
    "formal_notation",
    "grade_symbol",
    "validate",
    "grade_module_samples",
    "annotate",
    "load_image",
    "image_from_array",
    "check_image_file",
]
