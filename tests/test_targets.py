"""carve.targets: the named readability targets on per-sample grays."""

from __future__ import annotations

import numpy as np
import pytest

from carve.targets import (
    TARGETS,
    Target,
    blurred_samples,
    evaluate_target,
    get_target,
    to_target_units,
)
from sim.color import srgb_decode, srgb_encode
from sim.errors import InputError
from sim.measures import symbol_contrast

N, S = 4, 3
#: Values built to sit this far (target units) on either side of a rule.
STEP = 0.01
#: Float slack when a value is reconstructed through sRGB encode/decode.
ENC_TOL = 1e-9


def _grid(white_linear: float) -> np.ndarray:
    return np.full((N, N, S, S), white_linear)


def _masks():
    matrix = np.zeros((N, N), bool)
    func = np.zeros((N, N), bool)
    matrix[0, 0] = matrix[1, 1] = matrix[2, 2] = True
    func[0, 0] = True  # (0, 0) a function module, (1, 1) and (2, 2) data modules
    return matrix, func


def _set_encoded(gray, module, encoded):
    gray[module] = float(srgb_decode(encoded))


def test_builtin_targets_have_the_design_numbers():
    paper, iso = TARGETS["paper"], TARGETS["iso-c"]
    assert (paper.encoding, paper.function_drop, paper.data_drop, paper.min_sc) == ("srgb", 0.20, 0.12, 0.20)
    assert (iso.encoding, iso.min_sc, iso.min_modulation) == ("linear", 0.40, 0.30)
    assert get_target("paper") is paper and get_target(paper) is paper


def test_paper_function_and_data_thresholds_below_white():
    matrix, func = _masks()
    white_enc = 0.9
    gray = _grid(float(srgb_decode(white_enc)))
    _set_encoded(gray, (0, 0), white_enc - 0.2 - STEP)  # function: passes
    _set_encoded(gray, (1, 1), white_enc - 0.12 - STEP)  # data: passes
    _set_encoded(gray, (2, 2), white_enc - 0.12 + STEP)  # data: fails by STEP
    check = evaluate_target(gray, matrix, func, "paper")
    assert check.white == pytest.approx(white_enc, abs=ENC_TOL)
    assert check.module_ok[0, 0] and check.module_ok[1, 1] and not check.module_ok[2, 2]
    assert check.failing.tolist() == [[2, 2]]
    assert check.margin[2, 2] == pytest.approx(-STEP, abs=1e-6)
    assert not check.meets and not bool(check)
    # a function module needs the larger drop: at white - 0.12 - STEP it fails
    _set_encoded(gray, (0, 0), white_enc - 0.12 - STEP)
    _set_encoded(gray, (2, 2), white_enc - 0.12 - STEP)
    check = evaluate_target(gray, matrix, func, "paper")
    assert check.failing.tolist() == [[0, 0]]


def test_paper_needs_symbol_contrast():
    matrix, func = _masks()
    gray = _grid(float(srgb_decode(0.9)))
    for m in ((0, 0), (1, 1), (2, 2)):
        _set_encoded(gray, m, 0.9 - 0.21)
    check = evaluate_target(gray, matrix, func, "paper")
    # SC is taken on the samples: the 10 % darkest are these modules' samples, 0.21 down
    assert check.module_ok.all()
    assert check.sc == pytest.approx(0.21, abs=1e-6) and check.sc_ok
    strict = Target("strict", "srgb", 0.2, 0.12, min_sc=0.3, min_modulation=None)
    assert not evaluate_target(gray, matrix, func, strict).sc_ok


def test_iso_c_modulation_on_both_sides_of_the_threshold():
    matrix, func = _masks()
    gray = _grid(0.8)
    for m in ((0, 0), (1, 1), (2, 2)):
        gray[m] = 0.2
    check = evaluate_target(gray, matrix, func, "iso-c")
    assert check.meets and check.sc == pytest.approx(0.6)
    assert check.threshold == pytest.approx(0.5)
    # a black module just above GT - 0.15 SC fails; a white module just below GT + 0.15 SC fails
    gray[2, 2] = 0.5 - 0.15 * 0.6 + STEP
    gray[3, 3] = 0.5 + 0.15 * 0.6 - STEP
    check = evaluate_target(gray, matrix, func, "iso-c")
    assert sorted(check.failing.tolist()) == [[2, 2], [3, 3]]


def test_iso_c_is_on_linear_gray_paper_on_encoded():
    gray = np.array([0.0, 0.18, 1.0])
    assert np.allclose(to_target_units(gray, "iso-c"), gray)
    assert np.allclose(to_target_units(gray, "paper"), srgb_encode(gray))


@pytest.mark.parametrize(
    "gray, matrix",
    [
        (np.zeros((4, 4, 3)), np.zeros((4, 4), bool)),  # not 4-D
        (np.zeros((4, 4, 3, 3)), np.zeros((3, 3), bool)),  # matrix shape
        (np.full((4, 4, 3, 3), np.nan), np.zeros((4, 4), bool)),  # nan
    ],
)
def test_bad_input_is_refused(gray, matrix):
    with pytest.raises(InputError):
        evaluate_target(gray, matrix, np.zeros(matrix.shape, bool), "paper")


def test_unknown_target_names_the_choices():
    with pytest.raises(InputError, match="paper"):
        get_target("iso-a")


def test_blur_zero_leaves_sc_as_it_is_and_a_uniform_field_unchanged():
    matrix, func = _masks()
    gray = _grid(0.6)
    gray[1, 1] = 0.1
    plain = evaluate_target(gray, matrix, func, "iso-c")
    assert evaluate_target(gray, matrix, func, "iso-c", sc_blur_samples=0.0).sc == plain.sc
    flat = _grid(0.6)
    assert np.allclose(blurred_samples(flat, 0.8, border=0.6), flat, atol=ENC_TOL)


def test_blur_lowers_sc_of_an_isolated_dark_module_more_as_it_widens():
    # one dark module in a light field: a camera's blur spreads it, its darkest samples lighten
    matrix, func = _masks()
    gray = _grid(0.6)
    gray[1, 1] = 0.1
    scs = [evaluate_target(gray, matrix, func, "iso-c", sc_blur_samples=s).sc for s in (0.0, 0.5, 1.0, 2.0)]
    assert np.all(np.diff(scs) < 0)
    # blur on linear light, then encoding: the paper target's SC follows the encoded blurred image
    blurred = blurred_samples(gray, 1.0, border=0.6)
    expected = symbol_contrast(srgb_encode(blurred))
    assert evaluate_target(gray, matrix, func, "paper", sc_blur_samples=1.0).sc == pytest.approx(expected, abs=ENC_TOL)


def test_negative_blur_is_refused():
    matrix, func = _masks()
    with pytest.raises(InputError, match="sc_blur_samples"):
        evaluate_target(_grid(0.5), matrix, func, "paper", sc_blur_samples=-1.0)


def test_room_judges_a_black_module_by_its_lighter_samples_not_its_centre():
    """A pocket dark at its centre whose edges glow meets the paper's mean rule but not room's:
    a binarizer sees it as a dot. Uniformly dark at the same mean, it meets both."""
    matrix, func = _masks()
    white_enc = 0.9
    glow = _grid(float(srgb_decode(white_enc)))
    even = glow.copy()
    module = (1, 1)  # a data module
    ring = np.ones((S, S), bool)
    ring[S // 2, S // 2] = False
    block = np.full((S, S), float(srgb_decode(0.2)))
    block[ring] = float(srgb_decode(white_enc - 0.05))  # edges 0.05 below white
    glow[module] = block
    for m in ((0, 0), (2, 2)):
        glow[m] = even[m] = float(srgb_decode(0.2))
    weights_mean = evaluate_target(glow, matrix, func, "paper").module_means[module]
    even[module] = float(srgb_decode(weights_mean))
    room = TARGETS["room"]
    assert room.data_quantile is not None and room.function_quantile == 1.0
    for target in ("paper", Target("mean", "srgb", room.function_drop, room.data_drop, room.min_sc, None)):
        assert evaluate_target(glow, matrix, func, target).module_ok[module]
    glowing = evaluate_target(glow, matrix, func, "room")
    assert not glowing.module_ok[module]
    assert glowing.module_means[module] == pytest.approx(white_enc - 0.05, abs=1e-9)
    assert evaluate_target(even, matrix, func, "room").module_ok[module]
    # the threshold and the modulation stay those of the Gaussian-weighted module means
    paper = evaluate_target(glow, matrix, func, "paper")
    assert glowing.threshold == pytest.approx(paper.threshold)
    np.testing.assert_allclose(glowing.modulation * glowing.sc, paper.modulation * paper.sc)


def test_room_judges_a_module_over_the_samples_of_its_pocket():
    """A function module whose edge samples lie on the surface beside an inset opening
    (white) fails room's lightest-sample rule over all its samples and meets it over the
    samples it is judged on; the modules' means, and so the threshold, are those of all."""
    matrix, func = _masks()
    gray = _grid(float(srgb_decode(0.9)))
    for m in ((0, 0), (1, 1), (2, 2)):
        gray[m] = float(srgb_decode(0.2))
    gray[0, 0, 0, :] = float(srgb_decode(0.9))  # its top row of samples: the uncarved band
    judged = np.ones(gray.shape, bool)
    judged[0, 0, 0, :] = False
    assert not evaluate_target(gray, matrix, func, "room").module_ok[0, 0]
    inset = evaluate_target(gray, matrix, func, "room", judged_samples=judged)
    assert inset.module_ok[0, 0] and inset.module_means[0, 0] == pytest.approx(0.2, abs=1e-9)
    assert inset.threshold == pytest.approx(evaluate_target(gray, matrix, func, "room").threshold)
    # a module none of whose samples is judged is judged on all of them
    judged[0, 0] = False
    assert not evaluate_target(gray, matrix, func, "room", judged_samples=judged).module_ok[0, 0]
    with pytest.raises(InputError, match="judged_samples"):
        evaluate_target(gray, matrix, func, "room", judged_samples=judged[:2])


@pytest.mark.parametrize("field", ["data_quantile", "function_quantile"])
@pytest.mark.parametrize("q", [0.0, 1.5, float("nan")])
def test_a_quantile_outside_0_1_is_refused(field, q):
    with pytest.raises(InputError, match=field):
        Target("x", "srgb", 0.2, 0.1, 0.2, None, **{field: q})
