"""The bootstrap interval of scratch/PS (``jaxps.report.ratio_interval``)."""

import numpy as np
import pytest

from jaxps.report import ratio_interval


def test_a_constant_ratio_has_no_spread():
    den = np.array([900.0, 4_000.0, 7_500.0, 12_000.0, 25_000.0])
    low, high = ratio_interval(5.0 * den, den)
    assert low == pytest.approx(5.0) and high == pytest.approx(5.0)


def test_the_interval_covers_the_true_ratio_at_its_level():
    """Lognormal per-seed totals whose medians are known: scratch 43,000, PS 8,600
    (ratio 5); the 90 % interval from 16 seeds covers 5 in about 90 % of reruns."""
    rng = np.random.default_rng(1)
    covered = []
    for _ in range(300):
        scratch = 43_000.0 * np.exp(0.1 * rng.standard_normal(16))
        ps = 8_600.0 * np.exp(0.4 * rng.standard_normal(16))
        low, high = ratio_interval(scratch, ps, n_resamples=2_000, seed=int(rng.integers(99)))
        assert low <= np.median(scratch) / np.median(ps) <= high
        covered.append(low <= 5.0 <= high)
    assert 0.8 <= np.mean(covered) <= 0.97


def test_seeds_are_resampled_in_pairs():
    """Where a seed's two totals move together (a hard task sequence costs both), the
    paired interval is narrower than one that breaks the pairs."""
    rng = np.random.default_rng(2)
    hardness = np.exp(0.5 * rng.standard_normal(16))
    scratch, ps = 40_000.0 * hardness, 8_000.0 * hardness * np.exp(0.05 * rng.standard_normal(16))
    paired = np.subtract(*ratio_interval(scratch, ps)[::-1])
    broken = np.subtract(*ratio_interval(scratch, rng.permutation(ps))[::-1])
    assert paired < 0.5 * broken


@pytest.mark.parametrize("num, den, level, needle", [
    (np.ones(4), np.ones(5), 0.9, "per-seed totals"),
    (np.ones((2, 2)), np.ones((2, 2)), 0.9, "per-seed totals"),
    (np.ones(0), np.ones(0), 0.9, "per-seed totals"),
    (np.ones(4), np.ones(4), 1.0, "level"),
])
def test_bad_input_is_refused(num, den, level, needle):
    with pytest.raises(ValueError, match=needle):
        ratio_interval(num, den, level)
