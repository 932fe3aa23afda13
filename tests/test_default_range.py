"""The default visible range leaves out the histogram's background peak (air in CT, noise around an
MR head), and only where the histogram has one."""

import numpy as np
import pytest

from mida_paint.volume import stats


def test_ct_air_peak_is_left_out():
    rng = np.random.default_rng(7)
    air = rng.normal(-1000, 30, 600_000)
    tissue = rng.normal(40, 25, 300_000)
    fat = rng.normal(-100, 20, 60_000)
    bone = rng.normal(900, 200, 40_000)
    lo, hi = stats.default_range(np.concatenate([air, tissue, fat, bone]).astype(np.float32))
    assert -1000 + 3 * 30 < lo < -100 - 3 * 20         # above the air, below fat
    assert hi == pytest.approx(np.percentile(np.concatenate([air, tissue, fat, bone]), 99.5), abs=2.0)


def test_mr_background_noise_is_left_out():
    rng = np.random.default_rng(8)
    noise = np.abs(rng.normal(0, 6, 500_000))             # Rayleigh-like magnitude noise
    head = np.concatenate([rng.normal(110, 20, 250_000), rng.normal(190, 12, 100_000)])
    lo, hi = stats.default_range(np.concatenate([noise, head]).astype(np.float32))
    assert 3 * 6 < lo < 110 - 2 * 20


@pytest.mark.parametrize("seed", range(3))
def test_a_unimodal_histogram_keeps_the_percentiles(seed):
    """Tissue alone (or noise alone) has no background peak: the 2nd to 99.5th percentile."""
    values = np.random.default_rng(seed).gamma(2.0, 100.0, (16, 14, 12)).astype(np.float32)
    assert stats.default_range(values) == pytest.approx(tuple(np.percentile(values, (2.0, 99.5))), rel=1e-4)
    ramp = np.linspace(0, 1, 5000).astype(np.float32)
    assert stats.default_range(ramp) == pytest.approx(tuple(np.percentile(ramp, (2.0, 99.5))), rel=1e-4)
