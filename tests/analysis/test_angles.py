"""The one angle convention, (-pi, pi], at its boundaries (``analysis.angles.wrap_angle``)."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.angles import wrap_angle


@pytest.mark.parametrize("a, expected", [
    (math.pi, math.pi),
    (-math.pi, math.pi),
    (3 * math.pi, math.pi),
    (-3 * math.pi, math.pi),
    (0.0, 0.0),
    (2 * math.pi, 0.0),
    (-0.5, -0.5),
    (0.5 - 4 * math.pi, 0.5),
    (math.pi + 0.1, -math.pi + 0.1),
])
def test_boundaries(a, expected):
    got = wrap_angle(a)
    assert isinstance(got, float)
    assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_half_open_next_to_the_boundary():
    above = np.nextafter(math.pi, 4.0)    # just above pi
    below = np.nextafter(-math.pi, -4.0)  # just below -pi
    inside = np.nextafter(-math.pi, 0.0)  # the smallest angle inside the interval
    a = np.array([above, below, -math.pi, inside])
    out = wrap_angle(a)
    assert (out > -math.pi).all() and (out <= math.pi).all()
    # The same direction (to rounding), and an angle inside is returned bit for bit.
    assert_allclose(np.cos(out), np.cos(a), rtol=0, atol=1e-15)
    assert_allclose(np.sin(out), np.sin(a), rtol=0, atol=1e-15)
    assert out[3] == inside and out[2] == math.pi
    assert_allclose(out[1], math.pi, rtol=0, atol=1e-15)


def test_arrays_keep_their_shape_and_match_the_complex_oracle(rng):
    a = rng.uniform(-50.0, 50.0, (7, 3, 2))
    out = wrap_angle(a)
    assert out.shape == a.shape
    # Oracle: the argument of exp(i a) is the same direction; the difference is 0 mod 2 pi.
    assert_allclose(np.cos(out), np.cos(a), rtol=0, atol=1e-12)
    assert_allclose(np.sin(out), np.sin(a), rtol=0, atol=1e-12)
    assert_allclose(out, np.angle(np.exp(1j * a)), rtol=0, atol=1e-12)
    assert ((out > -np.pi) & (out <= np.pi)).all()
    k = (a - out) / (2 * np.pi)
    assert_allclose(k, np.round(k), rtol=0, atol=1e-9)


def test_nan_and_inf_give_nan():
    out = wrap_angle([np.nan, np.inf, -np.inf, 1.0])
    assert np.isnan(out[:3]).all() and out[3] == 1.0


def test_every_numeric_wrap_is_this_one():
    # The helpers that wrapped angles elsewhere are this function, not copies.
    import analysis.portrait
    import analysis.relative
    import platoon.airspace
    import platoon.sensors

    assert platoon.sensors.wrap_angle is wrap_angle
    for mod in (analysis.relative, analysis.portrait, platoon.airspace):
        assert mod.wrap_angle is wrap_angle
        assert not hasattr(mod, "_wrap")
