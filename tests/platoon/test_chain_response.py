"""Time-domain proof: the 'string' scenario's amplification per agent against |G(j w)|, for gains
on both sides of the string-stability boundary; the leader's sinusoidal command; the metrics."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.chain_response import measure_string_amplification
from platoon.config import ConfigError, load_scenario
from platoon.metrics import peak_deviation, string_amplification


@pytest.mark.parametrize("k_target", [2.0, 4.0])  # K_A - K_T = 2 (|G| < 1) and 0 (|G| > 1)
def test_amplification_matches_frequency_response(k_target):
    m = measure_string_amplification(k_target=k_target, k_attacker=4.0)
    assert m.peaks.shape == (20,)
    assert (m.predicted < 1) == (k_target == 2.0)
    assert_allclose(m.amplification, m.predicted, rtol=0.02, atol=0)
    assert m.peaks.max() < 1.5  # small amplitude: the linear regime


def test_sine_command_validated():
    with pytest.raises(ConfigError, match="omega_d_sine_period_s"):
        load_scenario("string", {"platoons.0.omega_d_sine_period_s": 0.0})
    with pytest.raises(ValueError, match="omega_d_sine_dps"):
        measure_string_amplification(overrides={"platoons.0.omega_d_sine_dps": 0.0})


def test_peak_deviation_and_ratios():
    t = np.linspace(0.0, 20.0, 4001)
    e = np.stack([1.0 + 2.0 * np.cos(t), -3.0 + 1.0 * np.cos(t + 1.0)], axis=1)
    e[:100] = 50.0  # a transient before the window
    assert_allclose(peak_deviation(e, t, t_from=5.0), [2.0, 1.0], rtol=1e-5, atol=1e-6)
    assert_allclose(string_amplification([2.0, 1.0, 0.5]), [0.5, 0.5], rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="t_from"):
        peak_deviation(e, t, t_from=30.0)
