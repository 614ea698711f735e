"""sim.measures: module means (samples and pixels), SC, threshold, modulation, grades."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.errors import InputError
from sim.measures import (
    GRADE_TOLERANCE,
    MODULATION_GRADES,
    SC_FRACTION,
    SC_GRADES,
    SymbolMeasures,
    gaussian_module_weights,
    global_threshold,
    grade_modulation,
    grade_symbol_contrast,
    measure_image,
    measure_samples,
    measure_symbol,
    modulation,
    module_means_from_image,
    module_means_from_samples,
    symbol_contrast,
    symbol_pixels,
)

#: Float agreement of two computations of the same weighted mean.
MEAN_TOL = 1e-12

RNG_SEED = 7


def _samples(h=3, w=4, s=5, seed=RNG_SEED):
    return np.random.default_rng(seed).random((h, w, s, s))


def _image_from_samples(samples, quiet=2):
    """One pixel a sample, ``quiet`` modules of white around the symbol."""
    h, w, s, _ = samples.shape
    symbol = samples.transpose(0, 2, 1, 3).reshape(h * s, w * s)
    return np.pad(symbol, quiet * s, constant_values=1.0)


class TestWeights:
    def test_normalised_symmetric(self):
        w = gaussian_module_weights(5)
        assert w.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(w, w[::-1, ::-1])
        np.testing.assert_allclose(w, w.T)

    def test_sigma_one_pitch(self):
        w = gaussian_module_weights(5)
        assert w[2, 2] / w[2, 3] == pytest.approx(np.exp(0.5))
        assert w[2, 2] / w[0, 0] == pytest.approx(np.exp(4.0))  # (2^2 + 2^2) / 2
        assert gaussian_module_weights(5, sigma_samples=2.0)[2, 2] / gaussian_module_weights(
            5, sigma_samples=2.0
        )[2, 3] == pytest.approx(np.exp(0.125))

    def test_single_sample_and_rectangular(self):
        assert gaussian_module_weights(1).tolist() == [[1.0]]
        assert gaussian_module_weights(2, 3).shape == (2, 3)

    @pytest.mark.parametrize("bad", [dict(rows=0), dict(rows=2.5), dict(rows=3, sigma_samples=0.0)])
    def test_rejected(self, bad):
        with pytest.raises(InputError):
            gaussian_module_weights(**bad)


class TestModuleMeansFromSamples:
    def test_hand_value(self):
        # 3 x 3 samples, only the centre lit: R = centre weight = 1 / (1 + 2e^-1/2)^2.
        samples = np.zeros((1, 1, 3, 3))
        samples[0, 0, 1, 1] = 1.0
        expected = 1.0 / (1.0 + 2.0 * np.exp(-0.5)) ** 2
        assert module_means_from_samples(samples)[0, 0] == pytest.approx(expected)

    def test_constant_modules(self):
        values = np.arange(6.0).reshape(2, 3) / 6
        samples = np.broadcast_to(values[:, :, None, None], (2, 3, 5, 5))
        np.testing.assert_allclose(module_means_from_samples(samples), values, atol=MEAN_TOL)

    def test_stacked_shapes(self):
        samples = _samples()
        stacked = np.stack([samples, samples[::-1]])
        out = module_means_from_samples(stacked)
        assert out.shape == (2, 3, 4)
        np.testing.assert_allclose(out[1], module_means_from_samples(samples)[::-1])
        assert module_means_from_samples(samples.reshape(12, 5, 5)).shape == (12,)

    @pytest.mark.parametrize(
        "bad, match",
        [
            (np.zeros((5, 5)), "at least 3"),
            (np.zeros((0, 4, 5, 5)), "empty"),
            (np.full((1, 1, 5, 5), np.nan), "nan"),
            (np.zeros((1, 1, 5, 5), dtype=np.uint8), "from_uint8_srgb"),
        ],
    )
    def test_rejected(self, bad, match):
        with pytest.raises(InputError, match=match):
            module_means_from_samples(bad)


class TestModuleMeansFromImage:
    def test_pixels_as_samples_give_the_sample_means(self):
        samples = _samples()
        image = _image_from_samples(samples, quiet=2)
        means = module_means_from_image(image, (10.0, 10.0), 5.0, (3, 4))
        np.testing.assert_allclose(means, module_means_from_samples(samples), atol=MEAN_TOL)

    def test_samples_per_module_sets_sigma(self):
        # 10 px modules measured as 5 x 5 samples: sigma 2 px = one pitch of 2 px pixels.
        samples = _samples(2, 2)
        image = np.kron(_image_from_samples(samples, quiet=0), np.ones((2, 2)))
        means = module_means_from_image(image, (0, 0), 10.0, (2, 2), samples_per_module=5)
        direct = module_means_from_image(image, (0, 0), 10.0, (2, 2), samples_per_module=10)
        weights = gaussian_module_weights(10, sigma_samples=2.0)
        expected = np.einsum("hwij,ij->hw", np.kron(samples, np.ones((2, 2))), weights)
        np.testing.assert_allclose(means, expected, atol=MEAN_TOL)
        assert not np.allclose(means, direct)

    def test_fractional_module_size(self):
        values = np.array([[0.1, 0.9, 0.5], [0.7, 0.2, 0.3]])
        module, origin = 6.4, (3.2, 2.6)  # no pixel centre on a module edge
        cy, cx = np.mgrid[0:20, 0:26] + 0.5
        row = np.floor((cy - origin[1]) / module).astype(int)
        col = np.floor((cx - origin[0]) / module).astype(int)
        inside = (row >= 0) & (row < 2) & (col >= 0) & (col < 3)
        image = np.where(inside, values[row.clip(0, 1), col.clip(0, 2)], 1.0)
        means = module_means_from_image(image, origin, module, (2, 3))
        np.testing.assert_allclose(means, values, atol=MEAN_TOL)

    def test_symbol_pixels_exclude_quiet_zone(self):
        samples = _samples()
        image = _image_from_samples(samples, quiet=2)
        pixels = symbol_pixels(image, (10, 10), 5.0, (3, 4))
        assert pixels.size == 3 * 4 * 25
        np.testing.assert_allclose(np.sort(pixels), np.sort(samples.ravel()))

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(origin_px=(31, 10)), "leaves"),  # 31 + 4 * 5 > 50 px
            (dict(origin_px=(-1, 0)), "leaves"),
            (dict(module_px=0.5), "no pixel"),
            (dict(module_px=-5.0), "module_px"),
            (dict(shape=(3,)), "shape"),
            (dict(shape=(0, 4)), "shape"),
            (dict(origin_px=(np.nan, 0)), "origin_px"),
            (dict(image=np.ones((40, 50, 3))), r"\(H, W\)"),
            (dict(image=np.full((40, 50), np.nan)), "nan"),
            (dict(image=np.zeros((40, 50), dtype=np.uint8)), "from_uint8_srgb"),
            (dict(image=np.zeros((0, 0))), "empty"),
        ],
    )
    def test_rejected(self, kwargs, match):
        args = dict(image=np.ones((40, 50)), origin_px=(10, 10), module_px=5.0, shape=(3, 4))
        with pytest.raises(InputError, match=match):
            module_means_from_image(**(args | kwargs))


class TestSymbolContrast:
    def test_hand_value(self):
        # 20 values 0..19: two a tail, (18 + 19) / 2 - (0 + 1) / 2 = 18.
        values = np.random.default_rng(RNG_SEED).permutation(np.arange(20.0))
        assert symbol_contrast(values) == pytest.approx(18.0)

    def test_fraction(self):
        values = np.arange(20.0)
        assert SC_FRACTION == 0.10
        assert symbol_contrast(values, fraction=0.25) == pytest.approx(17.0 - 2.0)
        assert symbol_contrast(values, fraction=0.5) == pytest.approx(14.5 - 4.5)

    def test_tail_rounding(self):
        # 0.1 * 30 is 3.0000000000000004 in floats: still three a tail.
        assert symbol_contrast(np.arange(30.0)) == pytest.approx(28.0 - 1.0)
        assert symbol_contrast([0.2, 0.8]) == pytest.approx(0.6)  # at least one a tail

    def test_stacked_shapes_flatten(self):
        values = np.random.default_rng(RNG_SEED).random((4, 5, 5, 5))
        assert symbol_contrast(values) == symbol_contrast(values.ravel())

    def test_uniform_is_zero(self):
        assert symbol_contrast(np.full((10, 10), 0.4)) == 0.0

    @pytest.mark.parametrize(
        "values, kwargs",
        [
            ([], {}),
            ([0.1, np.nan], {}),
            ([0.1, 0.2], {"fraction": 0.0}),
            ([0.1, 0.2], {"fraction": 0.6}),
            (np.array([10, 200], dtype=np.uint8), {}),
        ],
    )
    def test_rejected(self, values, kwargs):
        with pytest.raises(InputError):
            symbol_contrast(values, **kwargs)


class TestThresholdModulation:
    MEANS = np.array([[0.1, 0.9], [0.9, 0.35]])

    def test_threshold(self):
        assert global_threshold(self.MEANS) == pytest.approx(0.5)
        assert global_threshold([0.3]) == pytest.approx(0.3)

    def test_modulation_hand_values(self):
        # GT 0.5; with SC 0.8: 2 * 0.4 / 0.8 = 1, 2 * 0.15 / 0.8 = 0.375.
        np.testing.assert_allclose(modulation(self.MEANS, sc=0.8), [[1.0, 1.0], [1.0, 0.375]])
        np.testing.assert_allclose(modulation(self.MEANS), modulation(self.MEANS, sc=0.8))
        np.testing.assert_allclose(
            modulation(self.MEANS, sc=0.5, threshold=0.4), [[1.2, 2.0], [2.0, 0.2]]
        )

    def test_no_contrast_no_modulation(self):
        np.testing.assert_array_equal(modulation(np.full((2, 2), 0.5)), np.zeros((2, 2)))

    def test_stacked_shapes(self):
        assert modulation(np.random.default_rng(RNG_SEED).random((2, 3, 4))).shape == (2, 3, 4)

    @pytest.mark.parametrize(
        "kwargs", [{"sc": -0.1}, {"sc": np.nan}, {"threshold": np.inf}]
    )
    def test_rejected(self, kwargs):
        with pytest.raises(InputError):
            modulation(self.MEANS, **kwargs)

    @pytest.mark.parametrize("bad", [[], [0.1, np.nan]])
    def test_bad_means(self, bad):
        with pytest.raises(InputError):
            global_threshold(bad)
        with pytest.raises(InputError):
            modulation(bad)


class TestGrades:
    @pytest.mark.parametrize("letter, lowest", SC_GRADES)
    def test_sc_boundaries(self, letter, lowest):
        assert grade_symbol_contrast(lowest) == letter
        assert grade_symbol_contrast(lowest - GRADE_TOLERANCE / 2) == letter
        assert grade_symbol_contrast(lowest - 1e-6) != letter

    @pytest.mark.parametrize("letter, lowest", MODULATION_GRADES)
    def test_modulation_boundaries(self, letter, lowest):
        assert grade_modulation(lowest) == letter
        assert grade_modulation(lowest - 1e-6) != letter

    def test_tables(self):
        assert SC_GRADES == (("A", 0.70), ("B", 0.55), ("C", 0.40), ("D", 0.20))
        assert MODULATION_GRADES == (("A", 0.50), ("B", 0.40), ("C", 0.30), ("D", 0.20))

    def test_arrays(self):
        sc = np.array([[0.9, 0.6], [0.45, 0.1]])
        assert grade_symbol_contrast(sc).tolist() == [["A", "B"], ["C", "F"]]
        assert grade_modulation([0.55, 0.45, 0.35, 0.25, 0.15]).tolist() == list("ABCDF")
        assert isinstance(grade_modulation(0.35), str)

    def test_nan(self):
        with pytest.raises(InputError):
            grade_symbol_contrast(np.nan)
        with pytest.raises(InputError):
            grade_modulation([0.3, np.nan])


class TestMeasureSymbol:
    def test_hand_case(self):
        means = TestThresholdModulation.MEANS
        m = measure_symbol(means, means)
        assert isinstance(m, SymbolMeasures)
        assert (m.sc, m.threshold, m.min_modulation) == pytest.approx((0.8, 0.5, 0.375))
        assert (m.sc_grade, m.modulation_grade, m.grade) == ("A", "C", "C")

    def test_sc_from_values_not_means(self):
        means = TestThresholdModulation.MEANS
        values = np.concatenate([means.ravel(), [0.0, 1.0]])  # 6 values: one a tail
        m = measure_symbol(means, values)
        assert m.sc == pytest.approx(1.0)
        np.testing.assert_allclose(m.modulation, modulation(means, sc=1.0))

    def test_frozen_and_read_only(self):
        m = measure_symbol(TestThresholdModulation.MEANS, TestThresholdModulation.MEANS)
        with pytest.raises(dataclasses.FrozenInstanceError):
            m.sc = 1.0
        with pytest.raises(ValueError):
            m.modulation[0, 0] = 0.0

    def test_samples_and_pixels_agree(self):
        samples = _samples()
        image = _image_from_samples(samples, quiet=2)
        from_samples = measure_samples(samples)
        from_pixels = measure_image(image, (10, 10), 5.0, (3, 4))
        assert from_pixels.sc == pytest.approx(from_samples.sc)
        np.testing.assert_allclose(from_pixels.modulation, from_samples.modulation, atol=MEAN_TOL)
        assert from_pixels.grade == from_samples.grade

    def test_measure_samples_needs_4d(self):
        with pytest.raises(InputError, match=r"\(h, w, s, t\)"):
            measure_samples(np.zeros((12, 5, 5)))
