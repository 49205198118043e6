"""Kernel unit tests: moments against quadrature, derivative against differences."""

import math

import numpy as np
import pytest

from parsph.kernels import dwdr, w, w_array


@pytest.mark.parametrize("l", [0.3, 1.0, 2.5])
def test_normalisation_and_second_moment_1d(l):
    r = np.linspace(-2 * l, 2 * l, 400001)
    wv = w_array(np.abs(r), l, 1)
    dr = r[1] - r[0]
    assert abs(np.sum(wv) * dr - 1.0) < 1e-8
    # second moment of the cubic spline: l^2 / 3 (exact integral, by hand)
    assert abs(np.sum(wv * r * r) * dr - l * l / 3.0) < 1e-7 * l * l


@pytest.mark.parametrize("l", [0.5, 1.7])
def test_normalisation_2d(l):
    r = np.linspace(0, 2 * l, 200001)
    dr = r[1] - r[0]
    integral = np.sum(w_array(r, l, 2) * 2 * math.pi * r) * dr
    assert abs(integral - 1.0) < 1e-8


@pytest.mark.parametrize("dim", [1, 2])
def test_derivative_matches_finite_difference(dim):
    l = 0.8
    for r in np.linspace(0.05, 1.95, 39) * l:
        eps = 1e-6
        fd = (w(r + eps, l, dim) - w(r - eps, l, dim)) / (2 * eps)
        assert abs(dwdr(r, l, dim) - fd) < 1e-6
        assert w(r, l, dim) == pytest.approx(float(w_array(r, l, dim)), rel=1e-14)
    assert w(2.0 * l, l, dim) == 0.0 and dwdr(2.5 * l, l, dim) == 0.0
