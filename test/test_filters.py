from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_ros.core.filters import FilteredDerivative
from flexjoint_ros.errors import ParameterError

TS = 1e-3


@pytest.mark.parametrize("cutoffs", [(50.0, 25.0), (100.0, 50.0), (400.0, 450.0)])
def test_a_ramp_gives_its_slope_at_any_cutoff(cutoffs):
    f = FilteredDerivative(cutoffs, sample_time=TS)
    f.reset([0.0, 1.0])
    v = None
    for k in range(1, 2000):
        v = f.step([0.7 * k * TS, 1.0 - 0.3 * k * TS])
    np.testing.assert_allclose(v, [0.7, -0.3], rtol=1e-9)


def test_starting_at_rest_gives_no_velocity_transient():
    f = FilteredDerivative((50.0, 25.0), sample_time=TS)
    f.reset([1.2, -0.4])
    for _ in range(10):
        np.testing.assert_allclose(f.step([1.2, -0.4]), 0.0, atol=1e-12)


def test_sine_response_matches_the_continuous_filter_in_the_passband():
    wc, zeta = 2 * math.pi * 50, 0.9
    w = 2 * math.pi * 2.0  # 2 Hz, well inside the passband
    f = FilteredDerivative((50.0, 50.0), sample_time=TS, damping=zeta)
    t = np.arange(4000) * TS
    out = np.array([f.step([math.sin(w * tt), 0.0])[0] for tt in t])
    h = wc**2 * 1j * w / ((1j * w) ** 2 + 2 * zeta * wc * 1j * w + wc**2)
    expected = abs(h) * np.sin(w * t + np.angle(h))
    np.testing.assert_allclose(out[2000:], expected[2000:], atol=2e-3 * abs(h))


def test_cutoff_at_or_above_nyquist_is_refused():
    with pytest.raises(ParameterError, match=r"below the Nyquist frequency 500 Hz"):
        FilteredDerivative((600.0, 25.0), sample_time=TS)


def test_wrong_channel_count_is_refused():
    f = FilteredDerivative((50.0, 25.0), sample_time=TS)
    with pytest.raises(ParameterError, match="expected 2 positions"):
        f.step([1.0, 2.0, 3.0])


@pytest.mark.slow
@pytest.mark.parametrize("cutoff_hz", [25.0, 100.0, 400.0])
def test_the_biquad_is_scipys_bilinear_discretisation(cutoff_hz):
    from scipy.signal import cont2discrete

    w = 2 * math.pi * cutoff_hz
    num, den, _ = cont2discrete(([w**2, 0.0], [1.0, 1.8 * w, w**2]), 1e-3, method="bilinear")
    f = FilteredDerivative([cutoff_hz], sample_time=1e-3, damping=0.9)
    np.testing.assert_allclose(f._b[0], np.ravel(num), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(f._a[0], den, rtol=1e-12, atol=1e-15)
