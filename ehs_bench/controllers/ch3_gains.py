"""Chapter 3: the gains of the output-feedback laws (3.28)/(3.35) and (3.30) and the
dissertation's conditions on them: Lemma 3.1, the observer design (3.10), Theorem 3.1 (3.11),
Theorem 3.3 (3.41), and the sampled closed loop (the laws are in ehs_bench.controllers.ch3)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from pydantic import Field

from drivers.schema import Strict
from ehs_bench.controllers.base import Check, ControlContext
from ehs_bench.core.model import PlantParams
from ehs_bench.core.numerics import lyapunov
from ehs_bench.observers.ch3 import (
    BUTTERWORTH5,
    HighGainObserver,
    chain_coefficients,
    observer_gain,
    printed_gain_fit,
)

__all__ = [
    "BacksteppingHGOGains",
    "HGOGains",
    "PassivityHGOGains",
    "hgo_checks",
]

_EPS_PRINTED = 1.0 / 258.87  # 1/eps from the printed l1 and l2 (Butterworth pattern), [s]


class HGOGains(Strict):
    """What (3.28)/(3.35) and (3.30) share: the k_i, the observer (3.6) and the derivatives."""

    k1: float = Field(default=3000.0, description="e1 gain k1 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k2: float = Field(default=2500.0, description="e2 gain k2 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k3: float = Field(default=2300.0, description="e3 gain k3 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k4: float = Field(default=50.0, description="e4 gain k4 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k5: float = Field(default=100.0, description="e5 gain k5 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    eps_s: float = Field(
        default=_EPS_PRINTED,
        gt=0,
        description="high-gain observer eps (3.9)-(3.10) [s]; default 1/258.87 s reproduces "
        "the printed l1, l2 with the Butterworth alpha",
    )
    alpha: list[float] = Field(
        default_factory=lambda: list(BUTTERWORTH5),
        min_length=5,
        max_length=5,
        description="observer polynomial det(sI - A_eta) = s^5 + alpha1 s^4 + ... + alpha5 "
        "(3.10), normalised by the chain entries (1, Ap/m, h3 sqrt(Ps), 1) [-]; default: "
        "5th-order Butterworth",
    )
    r: float = Field(
        default=1.0e6, gt=0, description="tanh(r x4) in place of sgn(x4) (3.2, Remark 3.1) [1/m]"
    )
    observer_substeps: int = Field(
        default=4,
        ge=1,
        le=50,
        description="observer substeps per control period: psi3 is re-evaluated and y "
        "interpolated at each [-]",
    )
    deriv_cutoff_hz: float = Field(
        default=250.0,
        gt=0,
        description="roll-off of the filtered Tustin derivatives of the virtual controls "
        "xd2, xd3, xd4, xd5 (section 3.7.2: Tustin) [Hz]",
    )
    g3_floor_frac: float = Field(
        default=0.05,
        gt=0,
        lt=1,
        description="Remark 3.2: Ps - tanh(r x4) x3 is floored at this fraction of Ps in g3, "
        "so g3 >= g3min = h3 sqrt(frac Ps); the checks use |x3| <= (1 - frac) Ps [-]",
    )


class PassivityHGOGains(HGOGains):
    x5d_as_printed: bool = Field(
        default=False,
        description="xd5 = x5 + xd4' - k4 e4 as printed in (3.28)/(3.35); false: "
        "xd5 = xd4' - k4 e4 from the general law (3.22), which (3.23) and (3.29) need",
    )


class BacksteppingHGOGains(HGOGains):
    coupling_weights: list[float] = Field(
        default_factory=lambda: [1.0, 1.0, 1.0, 1.0],
        min_length=4,
        max_length=4,
        description="weights rho on the backstepping terms -rho g1 e1 (xd3), -rho g2 e2 (xd4), "
        "-rho g3 e3 (xd5), -rho g4 e4 (u) of (3.30)/(3.31) [SI unit ratios]; 1 = as in (3.31), "
        "the printed u of (3.30) has the last at 0",
    )


# ------------------------------------------------------------------------------- checks
# The conditions of Lemma 3.1, Theorem 3.1 (3.11) and Theorem 3.3 (3.41) are quadratic-Lyapunov
# bounds whose numbers depend on the coordinates: in the dissertation's SI coordinates the
# chain entries of A_e's coupling and of A_eta span 1e-3 .. 3e13, so they are evaluated in
# stated scaled coordinates (and the SI figure is quoted). The compact set of Assumption 3.1 is
# |x3| <= (1 - g3_floor_frac) Ps (where the g3 floor of Remark 3.2 starts) and |x4| <= the spool
# travel at the current limit with the valve's step overshoot.

_X4T_MAX = 0.4477  # max over u of u sech(u)^2: bounds x4 d/dx4 tanh(r x4), independent of r


def _compact_set(p: PlantParams, gains: HGOGains, limit_ma: float) -> tuple[float, float]:
    """(X3, X4): bounds on |x3| [Pa] and |x4| [m] (Assumption 3.1)."""
    X3 = (1.0 - gains.g3_floor_frac) * p.Ps
    overshoot = math.exp(-math.pi * p.zeta / math.sqrt(1.0 - p.zeta**2)) if p.zeta < 1 else 0.0
    return X3, p.kv * limit_ma * (1.0 + overshoot)


def _psi3_lipschitz(p: PlantParams, X3: float, X4: float) -> tuple[float, float]:
    """Bounds on |d psi3/d x3| and |d psi3/d x4| over the compact set (psi3 of (3.5))."""
    sPs, lo = math.sqrt(p.Ps), math.sqrt(p.Ps - X3)
    d3 = p.h3 * X4 / (2.0 * lo)
    d4 = p.h3 * max(sPs - lo, math.sqrt(p.Ps + X3) - sPs) + p.h3 * _X4T_MAX * X3 / (2.0 * lo)
    return d3, d4


def _gamma_delta(p: PlantParams, eps: float, d3: float, d4: float) -> float:
    """gamma_Delta(eps) of (3.15) in the balanced coordinates eta_bar = D^-1 eta, in which A_eta
    is the companion matrix of alpha: || |D^-1 M(eps) D| ||_2 with eps eta' = A_eta eta + M eta.

    With eta_i = x~_i / eps^(5-i) (3.9), Delta_i = eps^(i-4) delta_i: the printed Delta of
    (3.10) has these powers garbled; this is the scaling (3.9) gives.
    """
    c = chain_coefficients(p)
    d = np.array([1.0, 1 / c[0], 1 / (c[0] * c[1]), 1 / (c[0] * c[1] * c[2]), 1 / np.prod(c)])
    M = np.zeros((5, 5))
    M[1, 0], M[1, 1] = p.k / p.m * eps**2, p.b / p.m * eps  # delta2 = -(k x~1 + b x~2)/m
    M[2, 1], M[2, 2] = p.h1 * eps**2, (p.h2 + d3) * eps  # delta3, linear part and psi3 in x3
    M[2, 3] = d4  # psi3 in x4: eps^-1 delta3 with x~4 = eps eta4 is O(1), not O(eps)
    M[4, 3], M[4, 4] = p.wn**2 * eps**2, 2.0 * p.zeta * p.wn * eps  # delta5
    Mb = M / d[:, None] * d[None, :]
    return float(np.linalg.norm(Mb, 2))


def _eps_star(p: PlantParams, lam: float, d3: float, d4: float) -> float:
    """Largest eps with 2 lam gamma_Delta(eps) < 1 (0 if none): gamma_Delta grows with eps."""
    if 2.0 * lam * _gamma_delta(p, 1e-12, d3, d4) >= 1.0:
        return 0.0
    lo, hi = 1e-12, 1.0
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if 2.0 * lam * _gamma_delta(p, mid, d3, d4) < 1.0 else (lo, mid)
    return lo


def _companion(alpha: Sequence[float]) -> np.ndarray:
    A = np.zeros((5, 5))
    A[:, 0] = -np.asarray(alpha, dtype=float)
    A[:4, 1:] = np.eye(4)
    return A


def hgo_checks(
    gains: HGOGains, ctx: ControlContext, closed_loop: Callable[[], np.ndarray]
) -> list[Check]:
    """The conditions in order; `closed_loop` gives the sampled loop's matrix (the law's own
    linearisation, computed only once the observer design holds)."""
    p = ctx.model
    if p is None or not p.valve_dynamics:
        return [Check("model", False, "needs the nominal five-state model (3.4)", True)]
    X3, X4 = _compact_set(p, gains, ctx.current_limit_ma)
    out = [_lemma_3_1(p, gains, X3)]
    design = _observer_design(p, gains)
    out.append(design)
    if not design.holds:
        return out
    d3, d4 = _psi3_lipschitz(p, X3, X4)
    out.append(_observer_stable(p, gains, ctx.dt_s, X3, X4))
    lam_eta = float(np.max(np.linalg.eigvalsh(lyapunov(_companion(gains.alpha)))))
    gam = _gamma_delta(p, gains.eps_s, d3, d4)
    out.append(_theorem_3_1(p, gains, lam_eta, gam, d3, d4))
    out.append(_theorem_3_3(gains, lam_eta, gam))
    out.append(_sampled_loop(closed_loop(), ctx.dt_s))
    return out


def _lemma_3_1(p: PlantParams, gains: HGOGains, X3: float) -> Check:
    """Lemma 3.1: Pe Ae + Ae^T Pe = -I (3.33), ||Be|| <= gamma ||e|| (3.29), gamma < 1/(2 lmax)."""
    c = chain_coefficients(p)
    ks = np.array([gains.k1, gains.k2, gains.k3, gains.k4, gains.k5])
    g3_max = p.h3 * math.sqrt(p.Ps + X3)
    g = np.array([c[0], c[1], g3_max, c[3]])  # g1, g2, g3 (bounded, Remark 3.2), g4 of (3.18)
    if np.all(ks > 0):
        lam_e = float(np.max(np.linalg.eigvalsh(lyapunov(np.diag(-ks)))))  # = 1/(2 min k)
        bound = 1.0 / (2.0 * lam_e)
        # scaled errors e_bar_i = e_i / s_i, s_(i+1)/s_i = min(k) / (2 g_i): gamma_s = min(k)/2
        ratios = ks.min() / (2.0 * g)
        gamma_s = float(np.max(g * ratios))
        return Check(
            "Lemma 3.1: gamma < 1/(2 lambda_max(Pe))",
            gamma_s < bound,
            f"Pe = diag(1/(2 k_i)), 1/(2 lambda_max) = min k = {bound:g}; in SI units gamma = "
            f"max g_i = g3max = {float(np.max(g)):.3g} (fails by {float(np.max(g)) / bound:.1g}"
            f"x); the cascade (3.29) is triangular, so with e_bar_i = e_i/s_i, s_(i+1)/s_i = "
            f"{', '.join(f'{v:.3g}' for v in ratios)}, gamma = {gamma_s:g} < {bound:g}",
            True,
        )
    return Check(
        "Lemma 3.1: gamma < 1/(2 lambda_max(Pe))",
        False,
        f"A_e = diag(-k) is not Hurwitz: k = {ks.tolist()}; (3.33) has no Pe > 0",
        True,
    )


def _observer_design(p: PlantParams, gains: HGOGains) -> Check:
    """A_eta Hurwitz (3.10): the observer design itself."""
    alpha = np.asarray(gains.alpha, dtype=float)
    roots = np.roots(np.r_[1.0, alpha])
    L = observer_gain(p, gains.eps_s, gains.alpha)
    fit = printed_gain_fit(p)
    return Check(
        "(3.10): A_eta Hurwitz",
        bool(np.all(roots.real < 0)),
        f"roots of s^5 + alpha: max Re = {roots.real.max():.3g}; L = "
        f"[{', '.join(f'{v:.5g}' for v in L)}] at eps = {gains.eps_s:.4g} s (printed l1..l4 "
        f"= 837.7153, 3.5088e5, 8.5148e10, 0.3188: Butterworth 1/eps = "
        f"{', '.join(f'{v:.1f}' for v in fit.values())} rad/s)",
        True,
    )


def _observer_stable(p: PlantParams, gains: HGOGains, dt_s: float, X3: float, X4: float) -> Check:
    """The observer as implemented: F - L C Hurwitz and its exact discretisation stable at dt,
    also with psi3 linearised over the compact set."""
    obs = HighGainObserver(p, dt_s, gains.eps_s, gains.alpha, gains.r, gains.observer_substeps)
    ev = np.linalg.eigvals(obs.error_matrix())
    rho_obs = obs.spectral_radius()
    worst = -math.inf
    for x3 in (-X3, 0.0, X3):
        for x4 in (-X4, -1.0 / gains.r, 0.0, 1.0 / gains.r, X4):
            J = obs.error_matrix()
            t = math.tanh(gains.r * x4)
            dp = p.Ps - t * x3
            sq = math.sqrt(dp)
            dt_dx4 = gains.r / math.cosh(gains.r * x4) ** 2
            J[2, 2] += -p.h3 * t * x4 / (2 * sq)  # d psi3 / d x3
            J[2, 3] += p.h3 * (sq - math.sqrt(p.Ps)) - p.h3 * x4 * dt_dx4 * x3 / (2 * sq)
            worst = max(worst, float(np.max(np.linalg.eigvals(J).real)))
    return Check(
        "observer (3.6) stable: F - L C Hurwitz, discrete at dt",
        bool(np.all(ev.real < 0) and rho_obs < 1.0),
        f"F - L C (linear part of (3.8) with k, b, h1, h2, wn, zeta): max Re = "
        f"{ev.real.max():.4g} 1/s, slowest |Re| {np.min(np.abs(ev.real)):.4g} 1/s at "
        f"{abs(ev[np.argmin(np.abs(ev.real))].imag):.0f} rad/s (the oil column); exact "
        f"discretisation at dt = {dt_s:g} s: spectral radius {rho_obs:.6f}; with psi3 "
        f"linearised over |x3| <= {X3:.3g}, |x4| <= {X4:.3g}: max Re = {worst:.4g} 1/s",
        True,
    )


def _theorem_3_1(
    p: PlantParams, gains: HGOGains, lam_eta: float, gam: float, d3: float, d4: float
) -> Check:
    """Theorem 3.1 (3.11) in balanced coordinates (sufficient only)."""
    c = chain_coefficients(p)
    eps_star = _eps_star(p, lam_eta, d3, d4)
    return Check(
        "Theorem 3.1 (3.11): eps < 1/(2 lambda_max(P_eta) gamma_Delta)",
        2.0 * lam_eta * gam < 1.0,
        f"in the SI coordinates of (3.9) P_eta is too ill-conditioned to mean anything; in "
        f"balanced ones (A_eta = companion of alpha) lambda_max(P_eta) = {lam_eta:.4g}, "
        f"gamma_Delta(eps = {gains.eps_s:.4g}) = {gam:.4g}, 2 lambda gamma = "
        f"{2 * lam_eta * gam:.4g} (< 1 needed); "
        + (
            f"holds for eps < {eps_star:.3g} s"
            if eps_star > 0.0
            else f"no eps satisfies it: the x4-dependence of psi3, |d psi3/dx4| / "
            f"(h3 sqrt(Ps)) <= {d4 / c[2]:.3g} over the compact set, is O(1) in eps"
        )
        + "; sufficient only",
        False,
    )


def _theorem_3_3(gains: HGOGains, lam_eta: float, gam: float) -> Check:
    """Theorem 3.3 (3.41): eps_bar = min(T1/(2 T1 T3 + T2^2), 1/(2 T3)) (existence only)."""
    T3 = lam_eta * gam / gains.eps_s
    return Check(
        "Theorem 3.3 (3.41): eps < eps_bar",
        False,
        f"T1 = 1 - 2 lambda_max(Pe) gamma -> 1 in the scaled coordinates of Lemma 3.1; T3 = "
        f"lambda_max(P_eta) gamma_Delta / eps = {T3:.4g} 1/s; T2 = 2 ||Pe|| gamma_xi needs "
        f"gamma_xi of (3.50), which the text shows only to exist, so eps_bar <= 1/(2 T3) = "
        f"{1 / (2 * T3):.3g} s vs eps = {gains.eps_s:.4g} s: "
        + ("not established" if gains.eps_s < 1 / (2 * T3) else "the bound already excludes eps")
        + " (existence-only; sufficient only)",
        False,
    )


def _sampled_loop(matrix: np.ndarray, dt_s: float) -> Check:
    """The sampled loop, linearised at rest on the nominal plant (not a dissertation condition)."""
    ev_cl = np.linalg.eigvals(matrix)
    i = int(np.argmax(np.abs(ev_cl)))
    rho_cl = float(abs(ev_cl[i]))
    s_cl = complex(np.log(complex(ev_cl[i]))) / dt_s
    return Check(
        "sampled closed loop at dt, linearised at rest: spectral radius < 1",
        rho_cl < 1.0,
        f"nominal plant (ZOH) + observer + Tustin derivatives + control law at dt = "
        f"{dt_s:g} s: spectral radius {rho_cl:.6g} (mode at {abs(s_cl.imag):.0f} rad/s "
        f"as sampled, growth {s_cl.real:.3g} 1/s); not a condition of the dissertation, whose "
        f"analysis ignores sampling",
        False,
    )
