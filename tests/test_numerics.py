"""ehs_bench.core.numerics: the one matrix exponential and Lyapunov solve, against scipy, and
the bits the hot path's coefficients are built from (chapter 4's DOB and VSC surface)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from ehs_bench.controllers.ch4 import FlatnessDOBGains, error_matrix, vsc_surface
from ehs_bench.core.numerics import balance, expm, lyapunov
from ehs_bench.estimators import TustinDifferentiator, tustin_coefficients
from ehs_bench.observers.ch3 import HighGainObserver
from ehs_bench.observers.ch4 import DisturbanceObserver
from sim_target.plant import rig_a_params

P = rig_a_params(valve_dynamics=True)
EPS = 1.0 / 258.87


def _observer_matrix(dt: float) -> np.ndarray:
    ob = HighGainObserver(P, dt, EPS)
    M = np.zeros((9, 9))
    M[:5, :5] = ob.error_matrix()
    M[4, 5], M[2, 6], M[:5, 7], M[7, 8] = P.wn**2 * P.kv, 1.0, ob.L, 1.0
    return M


def test_expm_matches_scipy_on_the_stiff_observer_matrix():
    for dt in (1e-3, 2.5e-4, 2e-4):
        M = _observer_matrix(1e-3) * dt
        ref, got = scipy.linalg.expm(M), expm(M)
        # entries span ~1e-12..1e9: compare each against its row's and column's scale
        scale = np.sqrt(np.outer(np.abs(ref).max(axis=1), np.abs(ref).max(axis=0))) + 1e-300
        assert np.max(np.abs(got - ref) / scale) < 1e-10


def test_balancing_is_what_makes_the_stiff_matrix_accurate():
    M = _observer_matrix(1e-3) * 2.5e-4
    ref = scipy.linalg.expm(M)
    scale = np.sqrt(np.outer(np.abs(ref).max(axis=1), np.abs(ref).max(axis=0))) + 1e-300
    raw = np.max(np.abs(expm(M, balanced=False) - ref) / scale)
    bal = np.max(np.abs(expm(M) - ref) / scale)
    assert bal < 1e-3 * raw


def test_balance_gives_powers_of_two_that_lower_the_norm():
    M = _observer_matrix(1e-3)
    d = balance(M.tolist())
    assert all(math.frexp(v)[0] == 0.5 for v in d)  # exact powers of two
    B = M / np.asarray(d)[:, None] * np.asarray(d)[None, :]
    assert np.abs(B).sum(axis=1).max() < 1e-3 * np.abs(M).sum(axis=1).max()


def test_expm_unbalanced_matches_scipy_on_the_dob_matrix():
    aug = np.array([[-31.4, 355.3, 2.0, 31.4], [-1.0, 0.0, 0.0, 1.0], [0, 0, 0, 0], [0, 0, 0, 0]])
    for T in (1e-4, 1e-3, 0.05):
        np.testing.assert_allclose(
            expm(aug * T, balanced=False), scipy.linalg.expm(aug * T), atol=1e-13
        )
    assert np.array_equal(expm(np.zeros((3, 3))), np.eye(3))


def test_dob_coefficients_keep_their_bits():
    """The DOB's discretisation (4.6)-(4.7) as computed before numerics was shared: a change of
    the exponential here changes every chapter-4 DOB run's log."""
    d = DisturbanceObserver(0.5, 10 * math.pi, (6 * math.pi) ** 2, 1e-3)
    got = [
        d._p11,
        d._p12,
        d._a11,
        d._a12,
        d._b11,
        d._b12,
        d._p21,
        d._p22,
        d._a21,
        d._a22,
        d._b21,
        d._b22,
    ]
    assert got == [
        0.9688984558714444, 0.3497619053432756, 0.0019687939023544437, 0.031101544128555324,
        0.000989580517817042, 0.015603048822778035, -0.0009843969511772219, 0.9998241981717902,
        -9.89580517817042e-07, 0.000984396951177222, -3.3072584293662664e-07, 0.000494790258908521,
    ]  # fmt: skip
    assert all(type(v) is float for v in got)  # plain floats on the hot path, not numpy scalars


def test_lyapunov_solves_the_equation_and_agrees_with_scipy():
    am = error_matrix(FlatnessDOBGains(), "4.26")
    q = np.diag([1.0, 1.0e4, 1.0])
    p = lyapunov(am, q)
    assert np.array_equal(p, p.T)
    assert np.abs(am.T @ p + p @ am + q).max() < 1e-14 * np.abs(q).max()
    np.testing.assert_allclose(p, scipy.linalg.solve_continuous_lyapunov(am.T, -q), rtol=1e-9)
    a = np.array([[-1.0, 2.0], [0.0, -3.0]])
    assert np.array_equal(lyapunov(a), lyapunov(a, np.eye(2)))  # Q = I by default


def test_vsc_surface_keeps_its_value():
    # the value a refactor must keep; to 1e-11, not to the bit: the Lyapunov solve goes
    # through LAPACK, whose last bits depend on the CPU's kernels (another machine of this
    # kind gave 2.4893458036186145, this one 2.4893458036192913)
    s = vsc_surface(FlatnessDOBGains())[1]
    assert s == pytest.approx((2.4893458036186145, 10.654196381041295, 1.0), rel=1e-11, abs=0)


def test_tustin_coefficients_are_the_differentiators():
    a, b = tustin_coefficients(1e-3, 250.0)
    tau = 1.0 / (2.0 * math.pi * 250.0)
    assert (a, b) == ((1e-3 - 2 * tau) / (1e-3 + 2 * tau), 2.0 / (1e-3 + 2 * tau))
    d = TustinDifferentiator(1e-3, 250.0)
    d.step(0.0)
    assert d.step(1.0) == b  # y_1 = b (x_1 - x_0) from rest
    assert d.step(1.0) == -a * b
    with pytest.raises(ValueError):
        tustin_coefficients(1e-3, 0.0)
