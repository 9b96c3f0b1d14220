"""Fuzzy systems of Eq. 16-17/39 and Eq. 40."""
import math

import numpy as np
import pytest

from afsmc_controller.fuzzy import (RULE_COUNT, fuzzy_basis, gaussian_memberships, logistic,
                                    switching_basis)

A, W = math.pi / 6, math.pi / 24


def test_memberships_are_the_gaussians_of_eq_39():
    z = 0.1
    mu = gaussian_memberships(z, A, W, True)
    centres = [-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6]
    expected = [math.exp(-((z - m) / W) ** 2) for m in centres]
    np.testing.assert_allclose(mu, expected, rtol=1e-14)


def test_inputs_are_clipped_to_the_universe():
    np.testing.assert_array_equal(gaussian_memberships(25.0, A, W, True),
                                  gaussian_memberships(A, A, W, True))
    assert gaussian_memberships(25.0, A, W, False).max() == 0.0   # underflows unclipped


@pytest.mark.parametrize("z1,z2", [(0.0, 0.0), (0.3, -0.2), (-7.0, 12.0), (1e3, -1e3)])
def test_xi_is_normalised_product_inference(z1, z2):
    xi = fuzzy_basis(z1, z2, A, W, A, W, True)
    assert xi.shape == (RULE_COUNT,)
    assert xi.sum() == pytest.approx(1.0, abs=1e-14)
    mu1 = gaussian_memberships(z1, A, W, True)
    mu2 = gaussian_memberships(z2, A, W, True)
    product = np.outer(mu1, mu2).ravel()
    np.testing.assert_allclose(xi, product / product.sum(), rtol=1e-13)


def test_xi_without_clipping_never_divides_by_zero():
    xi = fuzzy_basis(1e3, 0.0, A, W, A, W, False)
    assert np.all(np.isfinite(xi)) and xi.sum() == pytest.approx(1.0)


def test_logistic_is_stable_for_large_arguments():
    assert logistic(1000.0) == 0.0 and logistic(-1000.0) == 1.0
    assert logistic(0.3) == pytest.approx(1.0 / (1.0 + math.exp(0.3)), rel=1e-15)


@pytest.mark.parametrize("s", [-20.0, -3.0, -0.5, 0.0, 0.5, 3.0, 20.0])
def test_psi_is_normalised_and_mirrors(s):
    psi = switching_basis(s, 5.0, 3.0, 1.0, False)
    assert psi.sum() == pytest.approx(1.0, abs=1e-15)
    nm = 1.0 / (1.0 + math.exp(5.0 * (s + 3.0)))
    zo = math.exp(-s * s)
    pm = 1.0 / (1.0 + math.exp(-5.0 * (s - 3.0)))
    np.testing.assert_allclose(psi, np.array([nm, zo, pm]) / (nm + zo + pm), rtol=1e-12)
    mirrored = switching_basis(-s, 5.0, 3.0, 1.0, False)
    np.testing.assert_allclose(psi, mirrored[::-1], rtol=1e-12)


def test_psi_selects_the_right_set_far_from_zero():
    assert switching_basis(10.0, 5.0, 3.0, 1.0, False)[2] > 0.999
    assert switching_basis(-10.0, 5.0, 3.0, 1.0, False)[0] > 0.999
    assert switching_basis(0.0, 5.0, 3.0, 1.0, False)[1] > 0.999
    # as printed, the PM set is large for negative s: it is no positive set
    assert switching_basis(-10.0, 5.0, 3.0, 1.0, True)[2] > 0.4
