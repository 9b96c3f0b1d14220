"""Fuzzy systems of the paper: the 25-rule basis xi(x) of Eq. 16-17/39 and psi(s) of Eq. 40.

Both are singleton-fuzzifier, product-inference, centre-average systems, so the
regressors are normalised: sum(xi) = sum(psi) = 1. No ROS; compiled with numba.
"""
from __future__ import annotations

import math

import numpy as np
from stage_contract.kernels import njit

MEMBERSHIP_COUNT = 5           # NM, NS, ZO, PS, PM per input (Eq. 39)
RULE_COUNT = MEMBERSHIP_COUNT * MEMBERSHIP_COUNT
PSI_COUNT = 3                  # NM, ZO, PM of Eq. 40


@njit(cache=True)
def gaussian_memberships(z, universe, width, clip):
    """Eq. 39: five Gaussians with centres -a, -a/2, 0, a/2, a (a = ``universe``)
    and width sigma = ``width``, mu(z) = exp(-((z - m)/sigma)^2).

    With ``clip`` the input is first clipped to [-a, a] (design.md §5.6).
    """
    if clip:
        if z > universe:
            z = universe
        elif z < -universe:
            z = -universe
    mu = np.empty(MEMBERSHIP_COUNT)
    for j in range(MEMBERSHIP_COUNT):
        centre = universe * (j - 2) / 2.0
        d = (z - centre) / width
        mu[j] = math.exp(-d * d)
    return mu


@njit(cache=True)
def fuzzy_basis(z1, z2, universe1, width1, universe2, width2, clip):
    """Normalised regressor xi(x) of Eq. 16-17: 25 product rules over (z1, z2).

    Rule l = 5 i + j fires with mu_i(z1) mu_j(z2); xi_l = that / sum over all rules.
    """
    mu1 = gaussian_memberships(z1, universe1, width1, clip)
    mu2 = gaussian_memberships(z2, universe2, width2, clip)
    xi = np.empty(RULE_COUNT)
    total = 0.0
    for i in range(MEMBERSHIP_COUNT):
        for j in range(MEMBERSHIP_COUNT):
            w = mu1[i] * mu2[j]
            xi[MEMBERSHIP_COUNT * i + j] = w
            total += w
    if total > 0.0:
        for l in range(RULE_COUNT):
            xi[l] /= total
    else:  # every membership underflowed (only possible without clipping)
        for l in range(RULE_COUNT):
            xi[l] = 1.0 / RULE_COUNT
    return xi


@njit(cache=True)
def logistic(a):
    """1 / (1 + e^a), written so that it neither overflows nor loses precision."""
    if a > 0.0:
        e = math.exp(-a)
        return e / (1.0 + e)
    return 1.0 / (1.0 + math.exp(a))


@njit(cache=True)
def switching_basis(s, slope, breakpoint, zero_width, pm_printed):
    """Normalised regressor psi(s) of Eq. 40 (fuzzy switch), s in controller units.

    NM(s) = [1 + e^{slope (s + b)}]^-1, ZO(s) = e^{-(s/w)^2},
    PM(s) = [1 + e^{-slope (s - b)}]^-1 (the mirror of NM; design.md §5.6), with the
    paper's slope 5, breakpoint b = 3 and w = 1. ``pm_printed`` uses the PM set as
    Eq. 40 prints it, [1 + e^{slope (s - b)}]^-1, which is not a positive set.
    """
    nm = logistic(slope * (s + breakpoint))
    d = s / zero_width
    zo = math.exp(-d * d)
    if pm_printed:
        pm = logistic(slope * (s - breakpoint))
    else:
        pm = logistic(-slope * (s - breakpoint))
    total = nm + zo + pm
    psi = np.empty(PSI_COUNT)
    psi[0] = nm / total
    psi[1] = zo / total
    psi[2] = pm / total
    return psi
