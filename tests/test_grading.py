"""Known-answer tests of the ISO/IEC 15415 grading: values and images built to sit at the grade boundaries.

In the style of certified reference data: each case is made so that the parameter lands
exactly on a boundary (it earns the grade) or one quantum below it (the next grade), by
hand arithmetic written beside it. Module-level parameters are graded on module means
(arrays in, no sampling in between); image-level ones go through :func:`validate`
with 8-bit values whose quantisation is exact (``gray="encoded"``: value / 255).
"""

from __future__ import annotations

import numpy as np
import pytest

from carve.qr import block_layout, encode, to_image
from protocols.validate import (
    MeasurementConditions,
    ModuleGrid,
    axial_nonuniformity,
    fixed_pattern_damage,
    formal_notation,
    grade_symbol,
    grid_nonuniformity,
    validate,
)
from protocols.validate.grading import grade_lower_is_better, segment_grade, AXIAL_NONUNIFORMITY_GRADES, GRID_NONUNIFORMITY_GRADES
from sim.errors import InputError
from sim.measures import letter_grade, numeric_grade

PAYLOAD = "SHADOWQR 42"
MODULE_PX = 8
#: Symbol contrast of an 8-bit image in encoded gray is exact to float rounding.
EXACT = 1e-9


def _symbol(version=1, ecc="M"):
    return encode(PAYLOAD, version=version, ecc=ecc)


def _codeword_modules(sym, block: int, index: int) -> np.ndarray:
    cmap = sym.codeword_map
    return np.argwhere((cmap[..., 0] == block) & (cmap[..., 1] == index))


def _binary_means(sym, light=1.0, dark=0.0):
    return np.where(sym.matrix, dark, light).astype(np.float64)


# ----------------------------------------------------------------------------- symbol contrast (images)
@pytest.mark.parametrize("difference, letter", [(179, "A"), (178, "B"), (141, "B"), (140, "C"), (102, "C"),
                                                (101, "D"), (51, "D"), (50, "F")])
def test_symbol_contrast_at_its_boundaries(difference, letter):
    # (l - d) / 255: 179 -> 0.702 A, 178 -> 0.698 B, 141 -> 0.553 B, 140 -> 0.549 C,
    # 102 -> 0.400 exactly C, 101 -> 0.396 D, 51 -> 0.200 exactly D, 50 -> 0.196 F
    sym = _symbol()
    light = 230
    img = to_image(sym.matrix, module_px=MODULE_PX)
    img = np.where(img > 127, light, light - difference).astype(np.uint8)
    v = validate(img, expected=PAYLOAD, gray="encoded", retries=("stretch",))
    assert v, "the code must read for its contrast to be graded"
    assert v.sc == pytest.approx(difference / 255.0, abs=EXACT)
    assert v.sc_grade == letter


# ----------------------------------------------------------------------------- modulation, per codeword
@pytest.mark.parametrize("n_codewords, value, letter", [
    # V1-M: one block, 10 EC codewords less 2 of misdecode protection: budget 8.
    (4, 0.50, "A"),   # MOD exactly 0.50 is A: no codeword below A
    (4, 0.499, "B"),  # 4 codewords below A: notional UEC 1 - 4/8 = 0.50 (B) at level A; level B clean
    (3, 0.40, "A"),   # 3 below A: UEC 1 - 3/8 = 0.625 >= 0.62 -> level A scores A
    (5, 0.30, "C"),   # 5 below A and B: UEC 0.375 (C) -> min(A, C), min(B, C); level C clean -> C
    (7, 0.199, "F"),  # 7 codewords F: UEC 1 - 7/8 = 0.125 at every level -> F
])
def test_modulation_graded_per_codeword_with_notional_uec(n_codewords, value, letter):
    sym = _symbol()
    means = _binary_means(sym)
    for k in range(n_codewords):  # one light module of each codeword at GT + MOD / 2 (SC = 1, GT = 0.5)
        r, c = next((r, c) for r, c in _codeword_modules(sym, 0, k) if not sym.matrix[r, c])
        means[r, c] = 0.5 + value / 2
    g = grade_symbol(means, means, 1, "M", read=means < 0.5, reference=sym.matrix, block_errors=(0,),
                     threshold="global")
    assert g.parameters["modulation"] == letter
    assert g.parameters["reflectance_margin"] == letter


def test_known_errors_count_twice_in_the_notional_uec():
    # 2 erroneous codewords (UEC 1 - 4/8 = 0.50, B) and 1 more codeword at MOD 0.45 (below A):
    # level A: (1 + 2 * 2) / 8 -> UEC 0.375 (C); level B: 4 / 8 -> 0.50 (B) -> grade B
    sym = _symbol()
    means = _binary_means(sym)
    read = sym.matrix.copy()
    for k in (0, 1):
        r, c = _codeword_modules(sym, 0, k)[0]
        means[r, c] = 1.0 - means[r, c]
        read[r, c] = ~read[r, c]
    r, c = next((r, c) for r, c in _codeword_modules(sym, 0, 2) if not sym.matrix[r, c])
    means[r, c] = 0.5 + 0.45 / 2
    g = grade_symbol(means, means, 1, "M", read=read, reference=sym.matrix, block_errors=(2, ), threshold="global")
    assert g.parameters["unused_error_correction"] == "B"
    assert g.parameters["reflectance_margin"] == "B"


# ----------------------------------------------------------------------------- unused error correction (images)
@pytest.mark.parametrize("n_errors, uec, letter", [(0, 1.0, "A"), (1, 0.75, "A"), (2, 0.50, "B"), (3, 0.25, "D"),
                                                   (4, 0.0, "F")])
def test_unused_error_correction_of_codewords_made_wrong(n_errors, uec, letter):
    # V1-M budget 8: UEC = 1 - 2 t / 8; 0.50 is exactly B, 0.25 exactly D
    sym = _symbol()
    matrix = sym.matrix.copy()
    for k in range(n_errors):
        r, c = _codeword_modules(sym, 0, 3 + k)[0]
        matrix[r, c] = ~matrix[r, c]
    v = validate(to_image(matrix, module_px=MODULE_PX), expected=PAYLOAD if n_errors < 4 else None)
    if n_errors == 4:  # beyond correction: no decoder reads it; the symbol is still graded
        assert v.uec == 0.0 and v.uec_grade == "F" and v.grade == "F"
        return
    assert v.block_errors == (n_errors,)
    assert v.uec == pytest.approx(uec) and v.uec_grade == letter
    assert v.n_wrong_modules == n_errors


# ----------------------------------------------------------------------------- fixed pattern damage
@pytest.mark.parametrize("damaged, letter", [(0, "A"), (1, "B"), (2, "C"), (3, "D"), (4, "F")])
def test_finder_segment_graded_by_its_modules_in_error(damaged, letter):
    sym = _symbol()
    margins = np.ones(sym.matrix.shape)
    margins[0, :damaged] = -0.5  # modules of the top-left finder on the wrong side
    grades = fixed_pattern_damage(margins, 1)
    assert grades["finder-top-left"] == letter
    assert grades["finder-top-right"] == grades["finder-bottom-left"] == grades["timing"] == "A"


def test_segment_modulation_levels_are_integrated():
    # two modules at margin 0.35 (C) and none in error: level A and B see 2 damaged
    # (C by count), level C sees none -> C
    assert segment_grade(np.r_[np.ones(62), 0.35, 0.35], by_count=True) == "C"
    # share: 1 of 15 (0.067 <= 0.07) damaged at every level -> B; 2 of 15 (0.133) -> D
    assert segment_grade(np.r_[np.ones(14), -1.0], by_count=False) == "B"
    assert segment_grade(np.r_[np.ones(13), -1.0, -1.0], by_count=False) == "D"


def test_damaged_finder_in_an_image_is_graded():
    sym = _symbol(version=2)
    matrix = sym.matrix.copy()
    matrix[0, 0] = matrix[0, 1] = False  # two modules of the top-left finder's outer ring
    v = validate(to_image(matrix, module_px=MODULE_PX), expected=PAYLOAD)
    assert v
    assert v.grades.fixed_pattern["finder-top-left"] == "C"
    assert v.fixed_pattern_damage_grade == "C" and v.grade == "C"
    assert any("fixed pattern" in r for r in v.reasons)


# ----------------------------------------------------------------------------- quiet zone (images)
def test_quiet_zone_clear_cropped_and_marked():
    sym = _symbol()
    clear = validate(to_image(sym.matrix, module_px=MODULE_PX, quiet_zone=4), expected=PAYLOAD)
    assert clear.quiet_zone_grade == "A" and clear.grades.quiet_zone_visible == 4
    cropped = validate(to_image(sym.matrix, module_px=MODULE_PX, quiet_zone=2), expected=PAYLOAD)
    assert cropped.grades.quiet_zone_visible == 2
    assert cropped.quiet_zone_grade == "D"  # graded on what is visible, capped one below each missing module
    assert any("quiet zone" in r and "2 of 4" in r for r in cropped.reasons)
    img = to_image(sym.matrix, module_px=MODULE_PX, quiet_zone=4)
    img[:, 2 * MODULE_PX : 3 * MODULE_PX] = 0  # a dark bar two modules left of the symbol
    marked = validate(img, expected=PAYLOAD)
    assert marked.quiet_zone_grade == "F" and marked.grade == "F"
    assert any("quiet zone" in r for r in marked.reasons)


# ----------------------------------------------------------------------------- non-uniformity
@pytest.mark.parametrize("an, letter", [(0.06, "A"), (0.0601, "B"), (0.08, "B"), (0.10, "C"), (0.12, "D"), (0.1201, "F")])
def test_axial_nonuniformity_of_a_stretched_grid(an, letter):
    # X / Y = (2 + an) / (2 - an) gives |X - Y| / ((X + Y) / 2) = an exactly
    n, y_pitch = 21, 8.0
    x_pitch = y_pitch * (2 + an) / (2 - an)
    grid = ModuleGrid.from_corners(np.array([[0, 0], [n * x_pitch, 0], [n * x_pitch, n * y_pitch], [0, n * y_pitch]]), n)
    measured = axial_nonuniformity(grid)
    assert measured == pytest.approx(an, abs=1e-9)
    assert grade_lower_is_better(measured, AXIAL_NONUNIFORMITY_GRADES) == letter


def test_grid_nonuniformity_of_a_homography_is_zero_and_of_a_bow_its_amplitude():
    n = 21
    corners = np.array([[10.0, 12.0], [180.0, 20.0], [175.0, 190.0], [5.0, 170.0]])
    flat = ModuleGrid.from_corners(corners, n)
    assert grid_nonuniformity(flat) == pytest.approx(0.0, abs=1e-6)
    # a quartic bow of the rows, 0.8 modules peak to peak: no homography takes it out
    square = ModuleGrid.from_corners(np.array([[0, 0], [8.0 * n, 0], [8.0 * n, 8.0 * n], [0, 8.0 * n]]), n)
    coef = np.zeros((15, 2))
    terms = [(i, j) for i in range(5) for j in range(5 - i)]
    coef[terms.index((4, 0)), 1] = 0.8 * 16  # dy = 0.8 * (2 s)^4 with s in [-0.5, 0.5]
    bowed = square.with_displacement(4, coef, 0)
    gn = grid_nonuniformity(bowed)
    assert 0.2 < gn < 0.8
    assert grade_lower_is_better(0.38, GRID_NONUNIFORMITY_GRADES) == "A"
    assert grade_lower_is_better(0.7501, GRID_NONUNIFORMITY_GRADES) == "F"


def test_a_perspective_view_keeps_grid_nonuniformity_low():
    import cv2

    sym = _symbol(version=2)
    img = to_image(sym.matrix, module_px=MODULE_PX)
    h, w = img.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[20, 10], [w - 10, 30], [w - 30, h - 20], [10, h - 5]])
    view = cv2.warpPerspective(img, cv2.getPerspectiveTransform(src, dst), (w, h), borderValue=255)
    v = validate(view, expected=PAYLOAD)
    assert v and v.n_wrong_modules == 0
    assert v.grades.grid_nonuniformity < 0.1


# ----------------------------------------------------------------------------- overall, notation
def test_overall_grade_is_the_lowest_numeric_grade():
    assert [letter_grade(x) for x in (4, 3.5, 3.49, 2.5, 1.5, 0.5, 0.49)] == ["A", "A", "B", "B", "C", "D", "F"]
    assert [numeric_grade(x) for x in "ABCDF"] == [4, 3, 2, 1, 0]
    sym = _symbol()
    v = validate(to_image(sym.matrix, module_px=MODULE_PX), expected=PAYLOAD)
    assert v.grade == "A" and v.numeric_grade == 4.0 and v.reasons == ()
    unread = validate(np.full((80, 80), 255, np.uint8), retries=())
    assert unread.grade == "F" and unread.numeric_grade == 0.0 and unread.reasons


def test_formal_notation_with_supplied_and_unknown_conditions():
    assert formal_notation(2.0, MeasurementConditions(aperture=5, wavelength="660", angle_deg=45)) == "2.0/05/660/45"
    assert formal_notation(3.0, MeasurementConditions(aperture=10, wavelength="w")) == "3.0/10/W/unknown"
    assert formal_notation(0.0) == "0.0/unknown/unknown/unknown"
    sym = _symbol()
    v = validate(to_image(sym.matrix, module_px=MODULE_PX), conditions=MeasurementConditions(5, "W", 30))
    assert v.notation == "4.0/05/W/30"
    for bad in (dict(aperture=0), dict(wavelength="red"), dict(angle_deg=100)):
        with pytest.raises(InputError):
            MeasurementConditions(**bad)


def test_cell_modulation_and_contrast_of_iso_29158_beside_the_grade():
    sym = _symbol()
    means = _binary_means(sym, light=0.8, dark=0.2)
    g = grade_symbol(means, means, 1, "M", read=sym.matrix, reference=sym.matrix, block_errors=(0,))
    assert g.cell_contrast == pytest.approx(0.75) and g.cell_contrast_grade == "A"
    assert g.cell_modulation_grade == "A"
    assert "cell_contrast" not in g.parameters  # reported beside the ISO/IEC 15415 grade, not in it


def test_symbology_identifier_of_plain_and_eci_symbols():
    import segno

    v = validate(to_image(_symbol().matrix, module_px=MODULE_PX), expected=PAYLOAD)
    assert v.symbology_identifier == "]Q1"
    qr = segno.make("héllo wörld", encoding="utf-8", eci=True, micro=False)
    eci = validate(to_image(np.array(qr.matrix, dtype=bool), module_px=MODULE_PX))
    assert eci and eci.symbology_identifier == "]Q2"


def test_block_layout_assumption_of_these_cases():
    # the arithmetic above assumes V1-M is one block of 16 codewords with 10 for EC
    (blk,) = block_layout(1, "M")
    assert (blk.n_total, blk.n_ec) == (26, 10)
