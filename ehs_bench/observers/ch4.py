"""Chapter 4 disturbance estimators: the second-order DOB (4.6)-(4.7) and Friedland's (4.34).

Both estimate the lumped disturbance d of the force balance m x2' = -k x1 - b x2 + Ap x3 - d
(4.3), (4.5) from the measured position, velocity and load pressure. The caller forms the
known part of the force, F = -k x1 - b x2 + Ap x3 [N], from its measurements and nominal model,
and passes F and the velocity x2; the estimators know only the mass m (and their own gains).

Pure blocks: explicit state, plain floats and `math` in `step`; no clock, no I/O.
"""

from __future__ import annotations

import math

from ehs_bench.core.numerics import expm

__all__ = ["DisturbanceObserver", "FriedlandObserver", "dob_error_gain", "dob_cutoff_rad_s"]


def dob_error_gain(kP: float, kI: float, w_rad_s: float) -> float:
    """|H(j w)| of the DOB's error transfer H(s) = s^2 / (s^2 + kP s + kI) (4.8)."""
    w2 = w_rad_s * w_rad_s
    return w2 / math.hypot(kI - w2, kP * w_rad_s)


def dob_cutoff_rad_s(kP: float, kI: float) -> float:
    """The -3 dB frequency of the high-pass H(s) (4.8): |H(j wc)|^2 = 1/2, i.e. wc^2 is the
    positive root of w^2 + (2 kI - kP^2) w - kI^2 = 0. Below wc the DOB estimates d (the error
    d~ = H d is attenuated); for kP = 10 pi, kI = (6 pi)^2 it is 22.8 rad/s (sqrt(kI) = 18.85)."""
    c = 2.0 * kI - kP * kP
    return math.sqrt(0.5 * (-c + math.sqrt(c * c + 4.0 * kI * kI)))


class DisturbanceObserver:
    """The DOB (4.6)-(4.7): d_hat = -m kP (x2 - x2_hat) - m kI int(x2 - x2_hat) dt, with
    x2_hat' = (F - d_hat)/m. Its error obeys d~ = H(s) d, H = s^2/(s^2 + kP s + kI) (4.8):
    a constant or slow d is estimated exactly, d below the cut-off of H nearly so.

    State z = (x2_hat, sigma), sigma = int(x2 - x2_hat) dt; inputs w = (F, x2):
        z' = A z + B w,  A = [[-kP, kI], [-1, 0]],  B = [[1/m, kP], [0, 1]]   (4.6), (4.7)
        d_hat = -m kP (x2 - x2_hat) - m kI sigma                               (4.7)
    Discretisation: exact for inputs that move linearly between samples (first-order hold,
    ramp-invariant): z_k = Phi z_k-1 + Gamma0 w_k-1 + Gamma1 (w_k - w_k-1), Phi = e^(A T),
    Gamma0 = int_0^T e^(A s) ds B, Gamma1 = (1/T) int_0^T e^(A (T - s)) s ds B, all from one
    exponential of the augmented matrix [[A T, B T, 0], [0, 0, I], [0, 0, 0]] (computed once).
    Why not a zero-order hold of (F, x2): d_hat feeds x2 through directly (m kP x2), while a
    held x2 reaches the state half a sample late, so a ZOH DOB errs by about kP T/2 of d
    (1.6 % at 1 kHz, more than H leaves at 1 Hz); the ramp-invariant update has no such term
    and is still exact for constant inputs. It is causal: the step at sample k uses the
    samples k-1 and k. Order within `step`: z_k from z_k-1 and w_k-1, w_k; then d_hat_k from
    z_k and x2_k. Initial state x2_hat(0) = 0, sigma(0) = 0, so d_hat(0) = 0 for a piston at
    rest, as the text says under (4.7).
    """

    def __init__(self, m: float, kP: float, kI: float, dt_s: float) -> None:
        if not (m > 0 and kP > 0 and kI > 0 and dt_s > 0):
            raise ValueError("DisturbanceObserver needs m, kP, kI, dt_s > 0")
        self.m, self.kP, self.kI, self.dt_s = m, kP, kI, dt_s
        T = dt_s
        aug = [
            [-kP * T, kI * T, T / m, kP * T, 0.0, 0.0],
            [-T, 0.0, 0.0, T, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]
        e = expm(aug, balanced=False).tolist()  # well scaled; as computed before (same bits)
        # rows 0, 1: [Phi | Gamma0 | Gamma1]
        self._p11, self._p12, self._a11, self._a12, self._b11, self._b12 = e[0]
        self._p21, self._p22, self._a21, self._a22, self._b21, self._b22 = e[1]
        self._mkP = m * kP
        self._mkI = m * kI
        self.reset()

    def reset(self) -> None:
        self.x2_hat = 0.0  # (4.6) x2_hat(0) = 0
        self.sigma = 0.0  # int_0^t (x2 - x2_hat) dt
        self.d_hat = 0.0
        self._w: tuple[float, float] | None = None  # (F, x2) of the previous sample

    def step(self, F: float, x2: float) -> float:
        """d_hat at this sample from F = -k x1 - b x2 + Ap x3 [N] and the velocity x2 [m/s],
        after advancing the state from the previous sample (inputs ramping between them)."""
        w = self._w
        if w is not None:
            F0, v0 = w
            dF, dv = F - F0, x2 - v0
            z1, z2 = self.x2_hat, self.sigma
            self.x2_hat = (self._p11 * z1 + self._p12 * z2 + self._a11 * F0 + self._a12 * v0) + (
                self._b11 * dF + self._b12 * dv
            )  # (4.6)
            self.sigma = (self._p21 * z1 + self._p22 * z2 + self._a21 * F0 + self._a22 * v0) + (
                self._b21 * dF + self._b22 * dv
            )  # (4.7): sigma' = x2 - x2_hat
        self._w = (F, x2)
        d_hat = -self._mkP * (x2 - self.x2_hat) - self._mkI * self.sigma  # (4.7)
        self.d_hat = d_hat
        return d_hat


class FriedlandObserver:
    """Friedland-Park friction adaptation (4.34), the chapter's comparison estimator:

        d_hat = a_hat sgn(x2),  a_hat = z - ka |x2|^mu,
        z' = ka mu |x2|^(mu-1) [(F - a_hat sgn(x2)) / m] sgn(x2),  F = -k x1 - b x2 + Ap x3.

    The printed (4.34) puts 1/m before (-k x1 - b x2 + Ap x3) only, as extraction shows it;
    the bracket must be (F - a_hat sgn(x2))/m: then a_hat' = (ka mu/m) |x2|^(mu-1) (a - a_hat)
    for a plant m x2' = F - a sgn(x2), and a_hat -> a; with 1/m on F alone a_hat would converge
    to a/m instead. For a time-varying d, a_hat follows d sgn(x2) with that first-order rate,
    and z' = 0 at x2 = 0 (the text under Case 3), so the estimate is poor near reversals.

    sgn(x2) is smoothed as tanh(x2/v_s) (v_s = 0: the exact sign), as the chapter does for
    its own sgn terms (Remark 4.6). ka and mu are not printed (see the controller's gains).
    Discretisation: with x2 and F held over the period, z' = -alpha z + beta is linear in z,
    alpha = ka mu |x2|^(mu-1) s^2/m, beta = ka mu |x2|^(mu-1) s (F + ka |x2|^mu s)/m, s the
    smoothed sign, and is integrated exactly: z_k+1 = e^(-alpha T) z_k + (1 - e^(-alpha T))
    beta/alpha (z_k + beta T when alpha T is negligible). Order: d_hat_k from z_k and x2_k,
    then z_k+1. Initial z = 0.
    """

    def __init__(self, m: float, ka: float, mu: float, dt_s: float, sgn_width_mps: float) -> None:
        if not (m > 0 and ka > 0 and mu >= 1.0 and dt_s > 0 and sgn_width_mps >= 0):
            raise ValueError("FriedlandObserver needs m, ka, dt_s > 0, mu >= 1, sgn_width >= 0")
        self.m, self.ka, self.mu, self.dt_s = m, ka, mu, dt_s
        self.sgn_width_mps = sgn_width_mps
        self.reset()

    def reset(self) -> None:
        self.z = 0.0
        self.a_hat = 0.0
        self.d_hat = 0.0

    def sign(self, x2: float) -> float:
        """sgn(x2), smoothed as tanh(x2/v_s) unless v_s = 0."""
        if self.sgn_width_mps > 0.0:
            return math.tanh(x2 / self.sgn_width_mps)
        return (x2 > 0.0) - (x2 < 0.0)

    def step(self, F: float, x2: float) -> float:
        """d_hat at this sample from F = -k x1 - b x2 + Ap x3 [N] and x2 [m/s]; then advance z."""
        ka, mu, m, T = self.ka, self.mu, self.m, self.dt_s
        s = self.sign(x2)
        v = abs(x2)
        v_mu = v**mu
        z = self.z
        a_hat = z - ka * v_mu  # (4.34)
        d_hat = a_hat * s  # (4.34)
        c = ka * mu * v ** (mu - 1.0)  # ka mu |x2|^(mu-1); 1 for mu = 1, also at x2 = 0
        alpha = c * s * s / m  # z' = -alpha z + beta, from (4.34) with a_hat = z - ka|x2|^mu
        beta = c * s * (F + ka * v_mu * s) / m
        aT = alpha * T
        if aT > 1e-9:
            decay = math.exp(-aT)
            self.z = decay * z + (1.0 - decay) * beta / alpha
        else:
            self.z = z + beta * T
        self.a_hat = a_hat
        self.d_hat = d_hat
        return d_hat
