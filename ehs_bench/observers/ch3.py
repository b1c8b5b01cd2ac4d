"""Chapter 3 high-gain observer (3.5)-(3.10): all five states of (3.4) from the position alone.

The model (3.4), with sgn(x4) smoothed by tanh(r x4) (3.2, Remark 3.1), written as (3.5):

    x' = A x + phi(x) + B u,  y = C x = x1
    A: the chain x1' <- x2, x2' <- (Ap/m) x3, x3' <- h3 sqrt(Ps) x4, x4' <- x5
    phi = [0, (-k x1 - b x2)/m, -h1 x2 - h2 x3 + h3 (sqrt(Ps - tanh(r x4) x3) - sqrt(Ps)) x4,
           0, -wn^2 x4 - 2 zeta wn x5],   B = [0, 0, 0, 0, wn^2 kv]

and the observer (3.6) is x_hat' = A x_hat + phi(x_hat) + B u + L (y - x1_hat).

Observer gain. The scaled error eta_i = x~_i / eps^(5-i) (3.9) obeys eps eta' = A_eta eta + Delta
(3.10), where A_eta has first column -alpha_i and the chain entries c = (1, Ap/m, h3 sqrt(Ps), 1)
on its superdiagonal; L_i = alpha_i / eps^i. Because the chain entries are not 1, the
characteristic polynomial of A_eta is s^5 + alpha_1 s^4 + alpha_2 c1 s^3 + alpha_3 c1 c2 s^2 +
alpha_4 c1 c2 c3 s + alpha_5 c1 c2 c3 c4. Here the gain `alpha` is given in that normalised,
dimensionless form, p_i = alpha_i c1...c_(i-1): det(sI - A_eta) = s^5 + p1 s^4 + ... + p5, so
the poles of A - L C are the roots of p divided by eps. The dissertation prints l1 = 837.7153,
l2 = 3.5088e5, l3 = 8.5148e10, l4 = 0.3188 and no l5: l1 and l2 are, to five digits, the
5th-order Butterworth pattern (p = 3.2361, 5.2361, 5.2361, 3.2361, 1) at 1/eps = 258.87 rad/s;
l3 is 5 % below that pattern's value (8.98e10, with Ap/m = 1.0116e-3), and l4 = 0.3188 is 27 %
below its 0.437 (with Ps = 21 MPa, which chapter 3 does not print); l5 is missing. The
defaults are therefore Butterworth and eps = 1/258.87 s, which reproduce l1 and l2 exactly.
See `observer_gain` and `printed_gain_fit`.

At that bandwidth the observer is not "high gain" with respect to the terms (3.5) puts in phi:
the true error matrix F - L C (F: A plus phi's linear terms) has poles at -805, -475 +- 823j
(the valve's own, untouched) and -17 +- 5864j (the oil column, barely damped), not at the
Butterworth roots times 259 rad/s that A - L C has. It is Hurwitz, so the estimate converges,
the oil-column part of an error within ~0.3 s.

Discretisation (exact in the linear part). The observer's whole linear part, A plus the linear
terms of phi (the spring k, damping b, the oil column h1, leakage h2 and the valve wn, zeta)
minus L C, is integrated exactly by its matrix exponential (ehs_bench.core.numerics.expm,
balanced: the entries span 1e-3 .. 3e13), computed once in __init__: over a
(sub)period h the applied current u is held (it is: the DAC holds it), the measured position is
taken to move linearly between samples (first-order hold, exact for a ramp), and the only
nonlinear term, psi3 = h3 (sqrt(Ps - tanh(r x4) x3) - sqrt(Ps)) x4, is held at its value at the
start of the (sub)period. This matters: the linear part has the oil-column mode at
sqrt((h1 Ap + k)/m) = 5836 rad/s, lightly damped, which an explicit integrator cannot carry at
1 kHz (5.8 rad per sample; RK4 needs < 2.8); the exponential is stable at any period.
`substeps` splits the period to re-evaluate psi3 more often; stability does not need it, accuracy
does where the spool crosses zero at a high load pressure and the valve gain sqrt(Ps -/+ x3)
jumps (at 0.78 Ps, by 2.8x): the chapter-3 controllers use 4 substeps (0.25 ms at 1 kHz, as the
simulated plant's RK4 step), which halves the velocity estimate's error there.

Timing: `update(y_k, u_prev)` at sample k advances the estimate from t_(k-1) to t_k with the
current u_(k-1) that was applied over that interval and the samples y_(k-1), y_k, so the
estimate returned at t_k already uses this cycle's position. The first call initialises the
estimate at rest at the measured position (x_hat = [y_0, 0, 0, 0, 0]).

Pure block: explicit state, plain floats and `math` in `update`; numpy only in __init__ and the
analysis helpers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ehs_bench.core.model import PlantParams
from ehs_bench.core.numerics import expm

__all__ = [
    "BUTTERWORTH5",
    "HighGainObserver",
    "chain_coefficients",
    "linear_part",
    "observer_gain",
    "printed_gain_fit",
]

# s^5 + 3.2361 s^4 + 5.2361 s^3 + 5.2361 s^2 + 3.2361 s + 1: 5th-order Butterworth, wc = 1
BUTTERWORTH5: tuple[float, ...] = tuple(
    float(v) for v in np.real(np.poly(np.exp(1j * np.pi * (2 * np.arange(5) + 6) / 10)))[1:]
)
PRINTED_L = (837.7153, 3.5088e5, 8.5148e10, 0.3188)  # chapter 3, section 3.7 (no l5)


def chain_coefficients(p: PlantParams) -> tuple[float, float, float, float]:
    """The superdiagonal of A (3.5) and A_eta (3.10): (1, Ap/m, h3 sqrt(Ps), 1)."""
    return (1.0, p.Ap / p.m, p.h3 * math.sqrt(p.Ps), 1.0)


def observer_gain(p: PlantParams, eps_s: float, alpha: Sequence[float]) -> tuple[float, ...]:
    """L = [alpha_1/eps, ..., alpha_5/eps^5] (3.10) with alpha_i = p_i / (c1...c_(i-1)), so that
    det(sI - A_eta) = s^5 + p1 s^4 + ... + p5 for the normalised coefficients p = `alpha`."""
    c = chain_coefficients(p)
    out, prod = [], 1.0
    for i, p_i in enumerate(alpha):
        alpha_i = p_i / prod  # (3.10) first column of A_eta
        out.append(alpha_i / eps_s ** (i + 1))  # (3.10) L_i = alpha_i / eps^i
        if i < 4:
            prod *= c[i]
    return tuple(out)


def printed_gain_fit(p: PlantParams) -> dict[str, float]:
    """What the printed l1..l4 say about (alpha, eps): the Butterworth bandwidth each implies.

    l_i = p_i / (eps^i c1...c_(i-1)) gives 1/eps = (l_i c1...c_(i-1) / p_i)^(1/i) for the
    Butterworth p. Agreement across i would mean the printed gains are that pattern.
    """
    c = chain_coefficients(p)
    prods = (1.0, c[0], c[0] * c[1], c[0] * c[1] * c[2])
    return {
        f"w_l{i + 1}": (PRINTED_L[i] * prods[i] / BUTTERWORTH5[i]) ** (1.0 / (i + 1))
        for i in range(4)
    }


def linear_part(p: PlantParams) -> np.ndarray:
    """F: the linear part of (3.4)/(3.5), A plus the linear terms of phi (5x5)."""
    c = chain_coefficients(p)
    F = np.zeros((5, 5))
    F[0, 1] = c[0]  # (3.4) x1' = x2
    F[1, 0], F[1, 1], F[1, 2] = -p.k / p.m, -p.b / p.m, c[1]  # (3.4) x2'
    F[2, 1], F[2, 2], F[2, 3] = -p.h1, -p.h2, c[2]  # (3.4)/(3.5) x3', linear part
    F[3, 4] = c[3]  # (3.4) x4' = x5
    F[4, 3], F[4, 4] = -(p.wn**2), -2.0 * p.zeta * p.wn  # (3.4) x5'
    return F


class HighGainObserver:
    """High-gain observer (3.6) for the five states of (3.4) from the position and the applied
    current, discretised exactly in its linear part (see the module docstring)."""

    __slots__ = (
        "model",
        "dt_s",
        "eps_s",
        "alpha",
        "r",
        "substeps",
        "L",
        "_rows",
        "_h3",
        "_sqrtPs",
        "_Ps",
        "_y_prev",
        "x1",
        "x2",
        "x3",
        "x4",
        "x5",
    )

    def __init__(
        self,
        model: PlantParams,
        dt_s: float,
        eps_s: float,
        alpha: Sequence[float] = BUTTERWORTH5,
        r: float = 1.0e6,
        substeps: int = 1,
    ) -> None:
        if not (dt_s > 0.0 and eps_s > 0.0 and r > 0.0 and substeps >= 1 and len(alpha) == 5):
            raise ValueError(
                "HighGainObserver needs dt_s > 0, eps_s > 0, r > 0, substeps >= 1, 5 alphas; got "
                f"dt_s={dt_s}, eps_s={eps_s}, r={r}, substeps={substeps}, alpha={list(alpha)}"
            )
        self.model, self.dt_s, self.eps_s = model, dt_s, eps_s
        self.alpha, self.r, self.substeps = tuple(float(a) for a in alpha), r, substeps
        self.L = observer_gain(model, eps_s, self.alpha)
        Phi, G_u, G_psi, G_y0, G_y1 = self.discretisation()
        # one row per state: (Phi_i1..Phi_i5, G_u, G_psi, G_y0, G_y1), plain floats for step
        self._rows = tuple(
            tuple(float(v) for v in (*Phi[i], G_u[i], G_psi[i], G_y0[i], G_y1[i])) for i in range(5)
        )
        self._h3, self._Ps, self._sqrtPs = model.h3, model.Ps, math.sqrt(model.Ps)
        self.reset()

    def error_matrix(self) -> np.ndarray:
        """F - L C: the linearised estimation-error dynamics (3.8) at psi3 = 0 (5x5)."""
        M = linear_part(self.model)
        M[:, 0] -= np.asarray(self.L)
        return M

    def discretisation(self) -> tuple[np.ndarray, ...]:
        """(Phi, G_u, G_psi, G_y0, G_y1) over one substep h = dt/substeps:
        x_hat(h) = Phi x_hat(0) + G_u u + G_psi psi3 + G_y0 y(0) + G_y1 y(h), exact for u and
        psi3 held and y linear over the substep (augmented-matrix exponential)."""
        h = self.dt_s / self.substeps
        p = self.model
        Ao = self.error_matrix()  # (3.6): x_hat' = (F - L C) x_hat + B u + e3 psi3 + L y
        M = np.zeros((9, 9))
        M[:5, :5] = Ao
        M[4, 5] = p.wn**2 * p.kv  # (3.5) B, u in mA
        M[2, 6] = 1.0  # psi3 enters the x3 equation
        M[:5, 7] = self.L  # L y
        M[7, 8] = 1.0  # y' = (y(h) - y(0)) / h, held
        E = expm(M * h)
        Phi, G_u, G_psi = E[:5, :5], E[:5, 5], E[:5, 6]
        G_y, G_ydot = E[:5, 7], E[:5, 8] / h  # x(h) = ... + G_y y0 + G_ydot (y1 - y0)
        return Phi, G_u, G_psi, G_y - G_ydot, G_ydot

    def spectral_radius(self) -> float:
        """Largest |eigenvalue| of Phi over one control period: < 1 for a stable discrete
        observer (psi3 = 0)."""
        Phi = self.discretisation()[0]
        Phi_T = np.linalg.matrix_power(Phi, self.substeps)
        return float(np.max(np.abs(np.linalg.eigvals(Phi_T))))

    def reset(self, x0: Sequence[float] | None = None) -> None:
        """Forget the estimate; the next update starts it (at rest at y, or at x0 if given)."""
        self._y_prev: float | None = None
        x = (0.0, 0.0, 0.0, 0.0, 0.0) if x0 is None else tuple(float(v) for v in x0)
        self.x1, self.x2, self.x3, self.x4, self.x5 = x
        if x0 is not None:
            self._y_prev = x[0]

    def psi3(self, x3: float, x4: float) -> float:
        """The nonlinear part of the x3 equation, h3 (sqrt(Ps - tanh(r x4) x3) - sqrt(Ps)) x4
        (3.5); the root is signed (reverse flow) like the plant's, so it is defined for all x3."""
        dp = self._Ps - math.tanh(self.r * x4) * x3  # (3.2), Remark 3.1
        return self._h3 * (math.copysign(math.sqrt(abs(dp)), dp) - self._sqrtPs) * x4  # (3.5)

    def update(self, y: float, u_prev_ma: float) -> tuple[float, float, float, float, float]:
        """The estimate at this sample from the position y and the current applied since the
        previous sample; returns (x1_hat, ..., x5_hat)."""
        y0 = self._y_prev
        if y0 is None:  # first sample: start at rest at the measured position
            self._y_prev = y
            self.x1, self.x2, self.x3, self.x4, self.x5 = y, 0.0, 0.0, 0.0, 0.0
            return (y, 0.0, 0.0, 0.0, 0.0)
        x1, x2, x3, x4, x5 = self.x1, self.x2, self.x3, self.x4, self.x5
        r0, r1, r2, r3, r4 = self._rows
        n = self.substeps
        dy = (y - y0) / n
        for j in range(n):
            ya = y0 + j * dy  # FOH: y at the substep's ends
            yb = ya + dy
            psi = self.psi3(x3, x4)  # held over the substep
            u = u_prev_ma
            x1, x2, x3, x4, x5 = (  # (3.6), exact exponential of its linear part
                r0[0] * x1
                + r0[1] * x2
                + r0[2] * x3
                + r0[3] * x4
                + r0[4] * x5
                + r0[5] * u
                + r0[6] * psi
                + r0[7] * ya
                + r0[8] * yb,
                r1[0] * x1
                + r1[1] * x2
                + r1[2] * x3
                + r1[3] * x4
                + r1[4] * x5
                + r1[5] * u
                + r1[6] * psi
                + r1[7] * ya
                + r1[8] * yb,
                r2[0] * x1
                + r2[1] * x2
                + r2[2] * x3
                + r2[3] * x4
                + r2[4] * x5
                + r2[5] * u
                + r2[6] * psi
                + r2[7] * ya
                + r2[8] * yb,
                r3[0] * x1
                + r3[1] * x2
                + r3[2] * x3
                + r3[3] * x4
                + r3[4] * x5
                + r3[5] * u
                + r3[6] * psi
                + r3[7] * ya
                + r3[8] * yb,
                r4[0] * x1
                + r4[1] * x2
                + r4[2] * x3
                + r4[3] * x4
                + r4[4] * x5
                + r4[5] * u
                + r4[6] * psi
                + r4[7] * ya
                + r4[8] * yb,
            )
        self.x1, self.x2, self.x3, self.x4, self.x5 = x1, x2, x3, x4, x5
        self._y_prev = y
        return (x1, x2, x3, x4, x5)
