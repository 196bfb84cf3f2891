"""Paths: figure-8 extent, arclength parametrization, curvature, projection vs brute force."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.paths import Circle, Figure8, Polyline, Straight


def _brute_project(path, p, m=200001):
    s = np.linspace(0, path.length, m)
    pts = path.point(s)
    d = np.linalg.norm(pts[None, :, :] - p[:, None, :], axis=-1)
    j = d.argmin(axis=1)
    return s[j], d[np.arange(len(p)), j]


def test_figure8_extent_and_closure():
    f = Figure8()
    xy = f.point(np.linspace(0, f.length, 20001))
    assert_allclose(np.ptp(xy[:, 0]), 1200.0, rtol=1e-6, atol=1e-3)
    assert_allclose(np.ptp(xy[:, 1]), 400.0, rtol=1e-6, atol=1e-3)
    assert_allclose(f.point(0.0), f.point(f.length), rtol=0, atol=1e-6)


def test_figure8_is_arclength_parametrized():
    f = Figure8()
    s = np.linspace(0, f.length, 50001)
    steps = np.linalg.norm(np.diff(f.point(s), axis=0), axis=1)
    assert_allclose(steps, s[1] - s[0], rtol=1e-4, atol=1e-6)


def test_heading_and_curvature_match_finite_differences():
    f = Figure8()
    s = np.linspace(10, f.length - 10, 37)
    h = 1e-2
    d = (f.point(s + h) - f.point(s - h)) / (2 * h)
    assert_allclose(np.cos(f.heading(s)), d[:, 0], rtol=1e-4, atol=1e-5)
    assert_allclose(np.sin(f.heading(s)), d[:, 1], rtol=1e-4, atol=1e-5)
    dpsi = np.angle(np.exp(1j * (f.heading(s + 0.5) - f.heading(s - 0.5))))
    assert_allclose(f.curvature(s), dpsi / 1.0, rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("clockwise", [False, True])
def test_circle_curvature_and_projection(clockwise):
    c = Circle((10.0, -5.0), 80.0, clockwise=clockwise)
    s = np.linspace(0, c.length, 9)
    assert_allclose(c.curvature(s), (-1 if clockwise else 1) / 80.0, rtol=1e-12, atol=0)
    pts = c.point(s[:-1])
    # A point 3 m inside the circle is to the left of a counter-clockwise circle.
    inside = c.center + (pts - c.center) * (77.0 / 80.0)
    s_p, e = c.project(inside)
    assert_allclose(s_p, s[:-1], rtol=1e-9, atol=1e-6)
    assert_allclose(e, 3.0 if not clockwise else -3.0, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("path", [Figure8(), Circle((0, 0), 150.0), Polyline([(0, 0), (300, 0), (300, 200), (-50, 120)], closed=True),
                                  Polyline([(0, 0), (100, 50), (250, -20)])])
def test_project_matches_brute_force(path, rng):
    lo, hi = np.array([-700, -300]), np.array([700, 300])
    p = lo + (hi - lo) * rng.random((60, 2))
    s, e = path.project(p)
    s_b, d_b = _brute_project(path, p)
    assert_allclose(np.abs(e), d_b, rtol=1e-5, atol=5e-3)
    # the projected point is at the reported distance
    assert_allclose(np.linalg.norm(path.point(s) - p, axis=1), np.abs(e), rtol=1e-5, atol=5e-3)


def test_project_sign_left_positive_and_straight():
    line = Straight((0.0, 0.0), math.radians(90.0), 100.0)
    s, e = line.project(np.array([[-2.0, 10.0], [3.0, 5.0]]))
    assert_allclose(s, [10.0, 5.0], rtol=1e-12, atol=1e-12)
    assert_allclose(e, [2.0, -3.0], rtol=1e-12, atol=1e-12)
    assert_allclose(line.point(150.0), [[0.0, 150.0]], rtol=0, atol=1e-9)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="radius"):
        Circle((0, 0), -1.0)
    with pytest.raises(ValueError, match="at least two distinct"):
        Polyline([(1, 1), (1, 1)])
    with pytest.raises(ValueError, match=r"shape \(k, 2\)"):
        Figure8().project(np.zeros((3, 3)))
