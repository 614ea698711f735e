"""ISO/IEC 15415 grades of a QR symbol, with ISO/IEC 29158 (DPM) cell contrast and modulation beside them.

One place for every grade the toolkit gives: the validator grades images through
:func:`grade_symbol`, and a carve's ``report.json`` grades its predicted module means
through the same function (:mod:`protocols.report`).

Parameters (each a letter A-F and its numeric grade 4-0; the symbol grade is the lowest
numeric grade, written with one decimal, ISO's overall grade of a single scan):

- decode: A when read (to the expected text), else F;
- symbol contrast SC (:data:`sim.measures.SC_GRADES`);
- modulation MOD = 2 |R - T| / SC and reflectance margin RM = 2 (R - T) / SC towards
  the module's intended side, each graded per codeword with the error correction left
  (:func:`codeword_grade`: for every grade level the codewords below it count as
  erasures beside the blocks' known errors; the notional UEC grades the level);
  T is the local threshold (:func:`sim.measures.local_threshold`) by default, as the
  decoders binarize; the global threshold GT of ISO/IEC 15415's reference decode is
  graded beside it (``*_global`` fields) and named as the reason where it is lower;
- unused error correction UEC = min over blocks of 1 - 2 t / (n_ec - p);
- fixed pattern damage (:func:`fixed_pattern_damage`): the three finder patterns with
  their separators, the timing patterns and the alignment patterns, each a segment
  graded on its modules in error, modulation levels integrated as for codewords;
- quiet zone: the :data:`QUIET_ZONE_MODULES` modules around the symbol, each side a
  segment graded by the share of its modules that fall below the light side of GT
  (:func:`quiet_zone_grade`); where only w < 4 modules of it lie in the image, what is
  visible is graded and the grade is capped at numeric w - 1 (3 modules: C, 2: D, 1: F);
- axial and grid non-uniformity of the fitted module grid
  (:func:`protocols.validate.geometry.axial_nonuniformity`, ``grid_nonuniformity``);
- ISO/IEC 29158 cell contrast CC = (ML - MD) / ML and cell modulation
  CM = 2 (R - T) / (ML - MD) graded per codeword as modulation (reported, not part of
  the ISO/IEC 15415 symbol grade).

The formal notation (:func:`formal_notation`) is ``grade/aperture/wavelength/angle`` as
ISO/IEC 15415 writes it, each condition as the user supplied it (aperture as its
reference number in thousandths of an inch, wavelength in nm or ``W`` for white light,
angle in degrees) or ``unknown``.

The damage tables of the fixed patterns are :data:`SEGMENT_DAMAGE_GRADES` (modules in
error of a finder segment) and :data:`SHARE_DAMAGE_GRADES` (share of the modules in
error of the timing, alignment and quiet-zone segments), as this module applies ISO/IEC
18004's fixed-pattern grading; check them against your copy of the standard before
quoting a grade as certified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Sequence

import numpy as np

from carve.qr import MISDECODE_PROTECTION, alignment_positions, block_layout, codeword_map, function_pattern_mask
from sim.errors import InputError
from sim.measures import (
    MODULATION_GRADES,
    SC_GRADES,
    global_threshold,
    grade_value,
    letter_grade,
    local_threshold,
    numeric_grade,
    symbol_contrast,
)

__all__ = [
    "UEC_GRADES",
    "CELL_CONTRAST_GRADES",
    "AXIAL_NONUNIFORMITY_GRADES",
    "GRID_NONUNIFORMITY_GRADES",
    "SEGMENT_DAMAGE_GRADES",
    "SHARE_DAMAGE_GRADES",
    "GRADE_THRESHOLDS",
    "QUIET_ZONE_MODULES",
    "THRESHOLDS",
    "DEFAULT_THRESHOLD",
    "meaningful_modules",
    "MeasurementConditions",
    "SymbolGrades",
    "unused_error_correction",
    "grade_uec",
    "cell_contrast",
    "grade_cell_contrast",
    "grade_lower_is_better",
    "codeword_grade",
    "segment_grade",
    "quiet_zone_grade",
    "fixed_pattern_segments",
    "fixed_pattern_damage",
    "formal_notation",
    "grade_symbol",
]

#: ISO/IEC 15415 unused error correction grades: (grade, lowest UEC), best first; else F.
UEC_GRADES = (("A", 0.62), ("B", 0.50), ("C", 0.37), ("D", 0.25))
#: ISO/IEC 29158 (DPM) cell contrast grades: (grade, lowest CC), best first; else F.
CELL_CONTRAST_GRADES = (("A", 0.30), ("B", 0.25), ("C", 0.20), ("D", 0.15))
#: ISO/IEC 15415 axial non-uniformity: (grade, highest AN), best first; else F.
AXIAL_NONUNIFORMITY_GRADES = (("A", 0.06), ("B", 0.08), ("C", 0.10), ("D", 0.12))
#: ISO/IEC 15415 grid non-uniformity: (grade, highest GN in modules), best first; else F.
GRID_NONUNIFORMITY_GRADES = (("A", 0.38), ("B", 0.50), ("C", 0.63), ("D", 0.75))
#: Finder segment (finder pattern and separator): (grade, most modules in error); else F.
SEGMENT_DAMAGE_GRADES = (("A", 0), ("B", 1), ("C", 2), ("D", 3))
#: Timing, alignment and quiet-zone segments: (grade, highest share of modules in error); else F.
SHARE_DAMAGE_GRADES = (("A", 0.0), ("B", 0.07), ("C", 0.11), ("D", 0.14))
#: Every grade table, by the measure it grades.
GRADE_THRESHOLDS = {
    "symbol_contrast": SC_GRADES,
    "modulation": MODULATION_GRADES,
    "reflectance_margin": MODULATION_GRADES,
    "unused_error_correction": UEC_GRADES,
    "axial_nonuniformity": AXIAL_NONUNIFORMITY_GRADES,
    "grid_nonuniformity": GRID_NONUNIFORMITY_GRADES,
    "cell_contrast": CELL_CONTRAST_GRADES,
    "cell_modulation": MODULATION_GRADES,
}
#: Quiet zone a QR Code needs on every side (modules).
QUIET_ZONE_MODULES = 4
#: Which threshold modulation and reflectance margin are taken against.
THRESHOLDS = ("local", "global")
DEFAULT_THRESHOLD = "local"


# ----------------------------------------------------------------------------- conditions
@dataclass(frozen=True)
class MeasurementConditions:
    """How the image was taken, for the formal grade notation; None where unknown.

    Attributes
    ----------
    aperture : int or None
        Synthetic aperture reference number (diameter in thousandths of an inch, e.g. 5
        for 0.125 mm, 10 for 0.250 mm).
    wavelength : str or None
        Peak wavelength in nm (``"660"``) or ``"W"`` for white light.
    angle_deg : float or None
        Angle of incidence of the light, degrees from the symbol plane (45 standard).
    """

    aperture: int | None = None
    wavelength: str | None = None
    angle_deg: float | None = None

    def __post_init__(self):
        if self.aperture is not None and (int(self.aperture) != self.aperture or self.aperture <= 0):
            raise InputError(f"aperture must be a positive whole number (thousandths of an inch), got {self.aperture!r}")
        if self.wavelength is not None:
            w = str(self.wavelength).strip()
            if not (w.upper() == "W" or (w.isdigit() and 200 <= int(w) <= 2000)):
                raise InputError(f"wavelength must be nm (200-2000) or W for white light, got {self.wavelength!r}")
        if self.angle_deg is not None and not (0 < float(self.angle_deg) <= 90):
            raise InputError(f"lighting angle must be in (0, 90] degrees from the symbol plane, got {self.angle_deg!r}")


def formal_notation(numeric: float, conditions: MeasurementConditions | None = None) -> str:
    """ISO/IEC 15415 grade notation ``grade/aperture/wavelength/angle``.

    Examples
    --------
    >>> formal_notation(2.0, MeasurementConditions(5, "660", 45))
    '2.0/05/660/45'
    >>> formal_notation(3.0)
    '3.0/unknown/unknown/unknown'
    """
    c = conditions or MeasurementConditions()
    aperture = "unknown" if c.aperture is None else f"{int(c.aperture):02d}"
    wavelength = "unknown" if c.wavelength is None else str(c.wavelength).strip().upper()
    angle = "unknown" if c.angle_deg is None else f"{float(c.angle_deg):g}"
    return f"{float(numeric):.1f}/{aperture}/{wavelength}/{angle}"


# ----------------------------------------------------------------------------- single measures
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


def grade_uec(uec: float) -> str:
    """ISO/IEC 15415 grade of unused error correction: A >= 0.62, B >= 0.50, C >= 0.37, D >= 0.25, else F."""
    if not math.isfinite(uec):
        raise InputError(f"uec must be finite, got {uec!r}")
    return grade_value(float(uec), UEC_GRADES)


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
    return grade_value(float(cc), CELL_CONTRAST_GRADES)


def grade_lower_is_better(value: float, grades: Sequence[tuple[str, float]]) -> str:
    """Letter of a value graded by its highest allowed value (non-uniformity, damage), best first.

    Examples
    --------
    >>> grade_lower_is_better(0.06, AXIAL_NONUNIFORMITY_GRADES), grade_lower_is_better(0.13, AXIAL_NONUNIFORMITY_GRADES)
    ('A', 'F')
    """
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"value must be finite, got {value!r}")
    for letter, highest in grades:
        if v <= highest + 1e-9:
            return letter
    return "F"


def _module_levels(values: np.ndarray, grades) -> np.ndarray:
    """Numeric grade 4-0 of each module value (negative: the wrong side, 0)."""
    out = np.zeros(values.shape, dtype=np.int64)
    for letter, lowest in reversed(grades):
        out[values >= lowest - 1e-9] = numeric_grade(letter)
    return out


# ----------------------------------------------------------------------------- codewords
def codeword_grade(
    module_values: np.ndarray, version: int, ecc: str, grades=MODULATION_GRADES,
    block_errors: Sequence[int] | None = None,
) -> str:
    """ISO/IEC 15415 grade of per-module values (modulation, reflectance margin) by codeword.

    Each codeword takes the lowest grade of its modules. For each grade level g from A
    to D, the codewords graded below g count as erasures in their blocks beside the
    block's known erroneous codewords t (an erasure costs one codeword of the budget, an
    error two), which gives a notional UEC = 1 - (e + 2 t) / (n_ec - p); the level scores
    min(g, grade of that UEC). The result is the best score over the levels (F when none
    reaches D).

    Parameters
    ----------
    module_values : (n, n) float
        Per-module values (negative = wrong side, grade F).
    version : int
    ecc : str
    grades : tuple of (letter, lowest value)
        Thresholds of the values (default the modulation grades).
    block_errors : sequence of int, optional
        Known erroneous codewords per block (their codewords are not erasures twice: an
        erroneous codeword already counts as two).

    Returns
    -------
    str
    """
    values = np.asarray(module_values, dtype=np.float64)
    cmap = codeword_map(version, ecc)
    if values.shape != cmap.shape[:2]:
        raise InputError(f"module_values must have shape {cmap.shape[:2]} for version {version}, got {values.shape}")
    region = cmap[..., 0] >= 0
    levels = _module_levels(values[region], grades)
    blocks = block_layout(version, ecc)
    offsets = np.cumsum([0] + [b.n_total for b in blocks])
    flat_index = offsets[cmap[region][:, 0]] + cmap[region][:, 1]
    cw_grade = np.full(offsets[-1], 4, dtype=np.int64)
    np.minimum.at(cw_grade, flat_index, levels)
    errors = [0] * len(blocks) if block_errors is None else [max(0, int(t)) for t in block_errors]
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    best = 0
    for level in (4, 3, 2, 1):
        uec = 1.0
        for k, blk in enumerate(blocks):
            below = int(np.count_nonzero(cw_grade[offsets[k] : offsets[k + 1]] < level))
            # known errors are among the codewords below every level: count them twice, not thrice
            erasures = max(0, below - errors[k])
            uec = min(uec, max(0.0, 1.0 - (erasures + 2 * errors[k]) / (blk.n_ec - p)))
        best = max(best, min(level, numeric_grade(grade_uec(uec))))
    return letter_grade(best)


# ----------------------------------------------------------------------------- fixed patterns
def fixed_pattern_segments(version: int) -> dict[str, np.ndarray]:
    """(n, n) bool masks of the fixed-pattern segments of a version, by name.

    ``finder-top-left``, ``finder-top-right``, ``finder-bottom-left`` (7 x 7 finder and
    its separator), ``timing`` (row and column 6 between the separators) and, from
    version 2, ``alignment`` (every 5 x 5 alignment pattern).
    """
    n = 4 * version + 17
    seg: dict[str, np.ndarray] = {}
    for name, (r0, c0) in (("finder-top-left", (0, 0)), ("finder-top-right", (0, n - 8)),
                           ("finder-bottom-left", (n - 8, 0))):
        m = np.zeros((n, n), dtype=bool)
        m[r0 : r0 + 8, c0 : c0 + 8] = True
        seg[name] = m
    timing = np.zeros((n, n), dtype=bool)
    timing[6, 8 : n - 8] = True
    timing[8 : n - 8, 6] = True
    seg["timing"] = timing
    centres = alignment_positions(version)
    if centres:
        align = np.zeros((n, n), dtype=bool)
        for r in centres:
            for c in centres:
                if (r < 9 and c < 9) or (r < 9 and c > n - 10) or (r > n - 10 and c < 9):
                    continue  # no alignment pattern over a finder
                align[r - 2 : r + 3, c - 2 : c + 3] = True
        seg["alignment"] = align
    return seg


def segment_grade(margins: np.ndarray, by_count: bool) -> str:
    """Grade of one fixed-pattern segment from its modules' reflectance margins.

    For every level g (A to D), the modules whose margin grades below g are damaged;
    the level scores min(g, damage grade), the damage graded by the count of damaged
    modules (:data:`SEGMENT_DAMAGE_GRADES`, ``by_count``) or by their share
    (:data:`SHARE_DAMAGE_GRADES`); the best score is the segment's grade.

    Parameters
    ----------
    margins : (m,) float
        Reflectance margin of each module of the segment (negative: in error).
    by_count : bool
    """
    values = np.asarray(margins, dtype=np.float64).ravel()
    if values.size == 0:
        return "A"
    levels = _module_levels(values, MODULATION_GRADES)
    best = 0
    for level in (4, 3, 2, 1):
        damaged = int(np.count_nonzero(levels < level))
        damage = grade_lower_is_better(damaged, SEGMENT_DAMAGE_GRADES) if by_count else \
            grade_lower_is_better(damaged / values.size, SHARE_DAMAGE_GRADES)
        best = max(best, min(level, numeric_grade(damage)))
    return letter_grade(best)


def quiet_zone_grade(means: np.ndarray, threshold: float, sc: float) -> str:
    """Grade of the quiet zone: each side's band a segment graded by share, on the light side of GT.

    Parameters
    ----------
    means : (n + 2 q, n + 2 q) float
        Module means of the symbol and its quiet zone of q = :data:`QUIET_ZONE_MODULES`
        modules, nan where outside the image; the symbol's own modules are not used.
    threshold : float
        The global threshold GT.
    sc : float
        Symbol contrast (margins 2 (R - GT) / SC).

    Returns
    -------
    str
        The lowest grade of the four sides (top, bottom, left, right; corners with top
        and bottom), A where no side has a module in the image.
    """
    m = np.asarray(means, dtype=np.float64)
    q = QUIET_ZONE_MODULES
    n = m.shape[0] - 2 * q
    margin = (m - threshold) * (2.0 / sc if sc > 0 else 0.0)
    sides = (margin[:q, :], margin[q + n :, :], margin[q : q + n, :q], margin[q : q + n, q + n :])
    grades = [segment_grade(s[np.isfinite(s)], by_count=False) for s in sides if np.isfinite(s).any()]
    return letter_grade(min(numeric_grade(g) for g in grades)) if grades else "A"


def fixed_pattern_damage(margins: np.ndarray, version: int) -> dict[str, str]:
    """Grade of every fixed-pattern segment (:func:`fixed_pattern_segments`) from the module margins.

    Parameters
    ----------
    margins : (n, n) float
        Reflectance margin of every module towards its intended side.
    version : int

    Returns
    -------
    dict of segment name to letter
    """
    values = np.asarray(margins, dtype=np.float64)
    return {name: segment_grade(values[mask], by_count=name.startswith("finder"))
            for name, mask in fixed_pattern_segments(version).items()}


# ----------------------------------------------------------------------------- the symbol
@dataclass(frozen=True, eq=False)
class SymbolGrades:
    """Every graded parameter of one symbol (see the module docstring).

    Attributes
    ----------
    parameters : dict of str to str
        Letter of each parameter graded, in report order (``decode``, ``symbol_contrast``,
        ``modulation``, ``reflectance_margin``, ``fixed_pattern_damage``, ``quiet_zone``,
        ``axial_nonuniformity``, ``grid_nonuniformity``, ``unused_error_correction``).
    numeric : float
        The lowest numeric grade of the parameters, 4.0-0.0.
    grade : str
        Its letter.
    limited_by : tuple of str
        The parameters at that lowest grade.
    reasons : tuple of str
        For every parameter below A, what lowers it and what would help.
    threshold : {'local', 'global'}
    sc : float
    modulation : (n, n) float64
    min_modulation : float
    reflectance_margin : (n, n) float64 or None
    min_reflectance_margin : float or None
    uec : float or None
    fixed_pattern : dict of str to str
        Grade of each fixed-pattern segment.
    quiet_zone_visible : int or None
        Modules of quiet zone inside the image (up to :data:`QUIET_ZONE_MODULES`).
    axial_nonuniformity, grid_nonuniformity : float or None
    wrong_modules_global : int or None
        Modules on the wrong side of the global threshold GT (ISO/IEC 15415's reference decode).
    modulation_grade_global, reflectance_margin_grade_global : str or None
        Those grades against GT.
    cell_contrast, cell_contrast_grade, cell_modulation_grade : ISO/IEC 29158
    """

    parameters: dict
    numeric: float
    grade: str
    limited_by: tuple
    reasons: tuple
    threshold: str
    sc: float
    modulation: np.ndarray = field(repr=False)
    min_modulation: float
    reflectance_margin: np.ndarray | None = field(default=None, repr=False)
    min_reflectance_margin: float | None = None
    uec: float | None = None
    fixed_pattern: dict = field(default_factory=dict)
    quiet_zone_visible: int | None = None
    axial_nonuniformity: float | None = None
    grid_nonuniformity: float | None = None
    wrong_modules_global: int | None = None
    modulation_grade_global: str | None = None
    reflectance_margin_grade_global: str | None = None
    cell_contrast: float | None = None
    cell_contrast_grade: str | None = None
    cell_modulation_grade: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: letters with numeric grades beside them, values rounded."""

        def num(x):
            return None if x is None else round(float(x), 4)

        return {
            "grade": self.grade,
            "numeric": round(self.numeric, 1),
            "limited_by": list(self.limited_by),
            "reasons": list(self.reasons),
            "parameters": {k: {"grade": v, "numeric": numeric_grade(v)} for k, v in self.parameters.items()},
            "threshold": self.threshold,
            "symbol_contrast": num(self.sc),
            "min_modulation": num(self.min_modulation),
            "min_reflectance_margin": num(self.min_reflectance_margin),
            "unused_error_correction": num(self.uec),
            "fixed_pattern_segments": dict(self.fixed_pattern),
            "quiet_zone_visible_modules": self.quiet_zone_visible,
            "axial_nonuniformity": num(self.axial_nonuniformity),
            "grid_nonuniformity_modules": num(self.grid_nonuniformity),
            "global_threshold": {
                "wrong_modules": self.wrong_modules_global,
                "modulation": self.modulation_grade_global,
                "reflectance_margin": self.reflectance_margin_grade_global,
            },
            "iso_29158": {
                "cell_contrast": num(self.cell_contrast),
                "cell_contrast_grade": self.cell_contrast_grade,
                "cell_modulation_grade": self.cell_modulation_grade,
            },
        }


def _reason(name: str, letter: str, g: dict) -> str:
    """What lowers one parameter and what would help."""
    if name == "decode":
        return "decode F: no decoder read the symbol (to the expected text)"
    if name == "symbol_contrast":
        return (f"symbol contrast {g['sc']:.3f} ({letter}): deeper pockets, a material that shows shadow "
                "darker, or more diffuse light raise it (a file of linear raw values is read as sRGB and looks "
                "dark: measure it with --gray encoded, which takes the values as stored)")
    if name in ("modulation", "reflectance_margin"):
        where = g.get(name + "_where")
        at = f", weakest module at row {where[0]}, column {where[1]}" if where is not None else ""
        return (f"{name.replace('_', ' ')} {letter} against the {g['threshold']} threshold{at}: modules "
                "close to the threshold (shallow pockets, pockets in large blobs, blur or noise) use up "
                "error correction; deeper pockets there or a sharper image help")
    if name == "unused_error_correction":
        return (f"unused error correction {g['uec']:.2f} ({letter}): codewords in error "
                f"{list(g['block_errors'])} per block; on a carve, module optimization flips modules "
                "white on purpose (a higher ECC level leaves more margin)")
    if name == "fixed_pattern_damage":
        bad = ", ".join(f"{k} {v}" for k, v in g["fixed_pattern"].items() if v != "A")
        return f"fixed pattern damage {letter} ({bad}): finder, timing or alignment modules read weak or wrong"
    if name == "quiet_zone":
        vis = g["quiet_zone_visible"]
        if vis is not None and vis < QUIET_ZONE_MODULES:
            return (f"quiet zone {letter}: only {vis} of {QUIET_ZONE_MODULES} modules of it are in the image; "
                    "frame the code with its whole quiet zone")
        return f"quiet zone {letter}: dark marks within {QUIET_ZONE_MODULES} modules of the symbol; keep it clear"
    if name == "axial_nonuniformity":
        return (f"axial non-uniformity {g['an']:.3f} ({letter}): the module pitch differs along the two axes; "
                "photograph the code square on (a tilted view foreshortens one axis)")
    if name == "grid_nonuniformity":
        return (f"grid non-uniformity {g['gn']:.2f} modules ({letter}): the grid bends off one homography "
                "(curved surface or lens distortion); a flatter region or a view along the code's normal")
    return f"{name} {letter}"


def _weakest(values: np.ndarray, region: np.ndarray) -> tuple[int, int] | None:
    """(row, column) of the lowest value of ``region`` read on its right side (errors are counted apart)."""
    region = region & (values >= 0)
    if not region.any():
        return None
    masked = np.where(region, values, np.inf)
    r, c = np.unravel_index(int(np.argmin(masked)), masked.shape)
    return int(r), int(c)


def meaningful_modules(version: int, ecc: str) -> np.ndarray:
    """(n, n) bool: the modules a grade judges, the function patterns and the codewords' modules
    (not the remainder bits, which no decoder reads)."""
    return function_pattern_mask(version) | (codeword_map(version, ecc)[..., 0] >= 0)


def grade_symbol(
    module_means: np.ndarray,
    symbol_values: np.ndarray,
    version: int,
    ecc: str,
    *,
    read: np.ndarray,
    reference: np.ndarray | None = None,
    block_errors: Sequence[int] | None = None,
    decoded: bool | None = None,
    threshold: str = DEFAULT_THRESHOLD,
    quiet_zone_means: np.ndarray | None = None,
    quiet_zone_visible: int | None = None,
    axial: float | None = None,
    grid: float | None = None,
) -> SymbolGrades:
    """Grade one symbol from its module means.

    Parameters
    ----------
    module_means : (n, n) float, gray (linear reflectance for ISO grades)
    symbol_values : (...) float
        The samples or pixels of the symbol area, for symbol contrast.
    version : int
    ecc : str
    read : (n, n) bool
        Modules read dark.
    reference : (n, n) bool, optional
        The symbol the modules should show (reflectance margin, fixed patterns, cell
        contrast); without it those are taken against ``read``.
    block_errors : sequence of int, optional
        Erroneous codewords per block (UEC); None leaves UEC ungraded.
    decoded : bool, optional
        Whether a decoder read it (the decode parameter); None leaves it ungraded.
    threshold : {'local', 'global'}
        What modulation and reflectance margin are taken against (both are reported).
    quiet_zone_means : (n + 8, n + 8) float, optional
        Module means of the symbol and its quiet zone (:data:`QUIET_ZONE_MODULES` a side),
        nan outside the image (the symbol's own modules are ignored).
    quiet_zone_visible : int, optional
        Its width inside the image, modules.
    axial, grid : float, optional
        Axial and grid non-uniformity of the module grid.

    Returns
    -------
    SymbolGrades
    """
    if threshold not in THRESHOLDS:
        raise InputError(f"threshold must be one of {', '.join(THRESHOLDS)}, got {threshold!r}")
    means = np.asarray(module_means, dtype=np.float64)
    read = np.asarray(read, dtype=bool)
    intended = read if reference is None else np.asarray(reference, dtype=bool)
    sc = symbol_contrast(symbol_values)
    gt = global_threshold(means)
    thresholds = {"local": local_threshold(means), "global": np.full(means.shape, gt)}
    scale = 2.0 / sc if sc > 0 else 0.0
    sign = np.where(intended, -1.0, 1.0)
    meaningful = meaningful_modules(version, ecc)
    graded = partial(_graded, means, intended, sign, scale, version, ecc, block_errors)
    mod, margin, mod_grade, rm_grade = graded(thresholds[threshold])
    _, _, mod_other, rm_other = graded(thresholds["global" if threshold == "local" else "local"])
    fixed = fixed_pattern_damage(margin, version)
    uec = None if block_errors is None else unused_error_correction(block_errors, version, ecc)
    params = _parameters(decoded, sc, mod_grade, rm_grade if reference is not None else None, fixed,
                         _quiet_zone_letter(quiet_zone_means, quiet_zone_visible, gt, sc), axial, grid, uec)
    numeric = float(min(numeric_grade(v) for v in params.values()))
    limited = tuple(k for k, v in params.items() if numeric_grade(v) == numeric)
    wrong_global = int(np.count_nonzero(((means < gt) != intended) & meaningful))
    ml_md = means[~intended].mean() - means[intended].mean() if intended.any() and (~intended).any() else 0.0
    cm = sign * (means - thresholds[threshold]) * (2.0 / ml_md if ml_md > 0 else 0.0)
    cc = cell_contrast(means, intended)
    info = dict(sc=sc, threshold=threshold, uec=uec, block_errors=block_errors or (), fixed_pattern=fixed,
                quiet_zone_visible=quiet_zone_visible, an=axial, gn=grid,
                modulation_where=_weakest(np.where(margin >= 0, mod, -1.0), meaningful),
                reflectance_margin_where=_weakest(margin, meaningful))
    reasons = [_reason(k, v, info) for k, v in params.items() if v != "A"]
    if reference is not None and threshold == "local" and numeric_grade(rm_other) < numeric_grade(rm_grade):
        wrong_local = int(np.count_nonzero((read != intended) & meaningful))
        reasons.append(_global_threshold_reason(gt, wrong_global - wrong_local, rm_other))
    return SymbolGrades(
        parameters=params, numeric=numeric, grade=letter_grade(numeric), limited_by=limited, reasons=tuple(reasons),
        threshold=threshold, sc=sc, modulation=mod, min_modulation=float(mod[meaningful].min()),
        reflectance_margin=margin if reference is not None else None,
        min_reflectance_margin=float(margin[meaningful].min()) if reference is not None else None,
        uec=uec, fixed_pattern=fixed, quiet_zone_visible=quiet_zone_visible, axial_nonuniformity=axial,
        grid_nonuniformity=grid, wrong_modules_global=wrong_global if reference is not None else None,
        modulation_grade_global=mod_other if threshold == "local" else mod_grade,
        reflectance_margin_grade_global=(rm_other if threshold == "local" else rm_grade) if reference is not None else None,
        cell_contrast=cc, cell_contrast_grade=grade_cell_contrast(cc),
        cell_modulation_grade=codeword_grade(cm, version, ecc, block_errors=block_errors),
    )


def _graded(means: np.ndarray, intended: np.ndarray, sign: np.ndarray, scale: float, version: int, ecc: str,
            block_errors, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, str, str]:
    """Against thresholds ``t`` (n, n): (modulation, reflectance margin, their codeword grades)."""
    mod = np.abs(means - t) * scale
    margin = sign * (means - t) * scale
    mod_codeword = np.where((means < t) == intended, mod, -1.0)  # a module in error grades F
    return mod, margin, codeword_grade(mod_codeword, version, ecc, block_errors=block_errors), \
        codeword_grade(margin, version, ecc, block_errors=block_errors)


def _quiet_zone_letter(quiet_zone_means, quiet_zone_visible: int | None, gt: float, sc: float) -> str | None:
    """The quiet zone's grade, capped by how much of it the image shows; None where it is not in the image."""
    if quiet_zone_means is None or not np.isfinite(quiet_zone_means).any():
        return None
    qz = quiet_zone_grade(quiet_zone_means, gt, sc)
    if quiet_zone_visible is not None and quiet_zone_visible < QUIET_ZONE_MODULES:
        qz = "F" if quiet_zone_visible < 1 else letter_grade(min(numeric_grade(qz), quiet_zone_visible - 1))
    return qz


def _parameters(decoded: bool | None, sc: float, mod_grade: str, rm_grade: str | None, fixed: dict,
                quiet_zone: str | None, axial: float | None, grid: float | None, uec: float | None) -> dict[str, str]:
    """The graded parameters, in the order reports list them; those not measured are left out."""
    params: dict[str, str] = {}
    if decoded is not None:
        params["decode"] = "A" if decoded else "F"
    params["symbol_contrast"] = grade_value(sc, SC_GRADES)
    params["modulation"] = mod_grade
    if rm_grade is not None:
        params["reflectance_margin"] = rm_grade
    params["fixed_pattern_damage"] = letter_grade(min(numeric_grade(v) for v in fixed.values()))
    if quiet_zone is not None:
        params["quiet_zone"] = quiet_zone
    if axial is not None:
        params["axial_nonuniformity"] = grade_lower_is_better(axial, AXIAL_NONUNIFORMITY_GRADES)
    if grid is not None:
        params["grid_nonuniformity"] = grade_lower_is_better(grid, GRID_NONUNIFORMITY_GRADES)
    if uec is not None:
        params["unused_error_correction"] = grade_uec(uec)
    return params


def _global_threshold_reason(gt: float, more: int, rm_global: str) -> str:
    """Why a verifier with one global threshold grades the reflectance margin lower (``rm_global``)."""
    what = (f"{more} more modules read wrong than against the local threshold" if more > 0
            else "modules lie closer to it")
    return (
        f"against one global threshold (GT {gt:.3f}, ISO/IEC 15415's reference decode) {what} and "
        f"reflectance margin grades {rm_global}: a shadow's black depends on its pocket's blob (large blobs "
        "and finder centres read lighter), which decoders absorb with a local threshold; deeper pockets in "
        "large blobs would satisfy a global-threshold verifier too")
