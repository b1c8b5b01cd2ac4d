"""The linear algebra the observers and controllers are designed with: one matrix exponential
(discretisations) and one continuous Lyapunov solve (the dissertation's quadratic-Lyapunov
conditions and the VSC surface of Theorem 4.2).

Both are hand-written rather than scipy's, for reasons measured on this project's matrices:

- `expm` computes the coefficients the hot path multiplies by every cycle (the DOB (4.6)-(4.7),
  the high-gain observer (3.6)), so its bits are part of a run's behaviour. It is pure Python
  (no BLAS), so those bits do not depend on the machine's BLAS, thread count or FMA use, and it
  reproduces the DOB's coefficients bit for bit as they were; scipy.linalg.expm differs from
  them in the last bit of 6 of the 12 (up to 4.5e-16 relative) for chapter 4 case 4, which
  changes that run's log. Against scipy it agrees to ~1e-13 of each entry's row/column
  scale on the stiff 9x9 observer matrix (entries 1e-3 .. 3e13) and to rounding on the small
  ones (tests/test_numerics.py).
- `lyapunov` (Kronecker vectorisation, an LU solve of the n^2 system) leaves a residual
  |A^T P + P A + Q| of 3e-17 |Q| on chapter 4's Am, where scipy's Bartels-Stewart
  solve_continuous_lyapunov leaves 1e-15 |Q| and moves the surface p0 by 7e-12 relative. The
  n^2 x n^2 system is fine for the n <= 5 used here.

Not for the per-cycle path: both allocate; callers compute once (in __init__/reset or checks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["balance", "expm", "lyapunov"]

Matrix = list[list[float]]


def _matmul(a: Matrix, b: Matrix) -> Matrix:
    n, k, m = len(a), len(b), len(b[0])
    return [[sum(a[i][p] * b[p][j] for p in range(k)) for j in range(m)] for i in range(n)]


def balance(a: Sequence[Sequence[float]]) -> list[float]:
    """Powers of two d with diag(d)^-1 A diag(d) balanced in row and column norms (the
    Parlett-Reinsch iteration of LAPACK's gebal, without permutations).

    Scaling by powers of two is exact, so it changes no product or sum of the exponential's
    series; it only lowers the norm that sets how often the result is squared, which is where
    a badly scaled matrix (the observer's) loses accuracy."""
    n = len(a)
    m = [[float(v) for v in row] for row in a]
    d = [1.0] * n
    for _ in range(100):
        converged = True
        for i in range(n):
            col = sum(abs(m[r][i]) for r in range(n) if r != i)
            row = sum(abs(m[i][c]) for c in range(n) if c != i)
            if col == 0.0 or row == 0.0:
                continue
            f, s = 1.0, col + row
            while col < row / 2.0:
                col, row, f = col * 2.0, row / 2.0, f * 2.0
            while col >= row * 2.0:
                col, row, f = col / 2.0, row * 2.0, f / 2.0
            if col + row < 0.95 * s:
                converged = False
                d[i] *= f
                for c in range(n):
                    m[i][c] /= f
                for r in range(n):
                    m[r][i] *= f
        if converged:
            break
    return d


def expm(a: Sequence[Sequence[float]] | np.ndarray, *, balanced: bool = True) -> np.ndarray:
    """e^A for a small square matrix: balancing, scaling and squaring, an 18-term Taylor series
    (after scaling ||A||_inf <= 1/2 the truncation error is below 1e-21 relative), pure Python
    arithmetic in a fixed order (see the module docstring).

    `balanced=False` skips the balancing: for a well-scaled matrix it only changes how often the
    result is squared, and the DOB's coefficients (4.6)-(4.7) are kept as they were computed
    before balancing was shared here (same bits in the chapter-4 runs)."""
    rows = np.asarray(a, dtype=float).tolist()
    n = len(rows)
    d = balance(rows) if balanced else [1.0] * n
    b = [[rows[i][j] * d[j] / d[i] for j in range(n)] for i in range(n)]  # D^-1 A D, exact
    norm = max(sum(abs(v) for v in row) for row in b)
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    scale = 2.0**-squarings
    s = [[v * scale for v in row] for row in b]
    out = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    term = [row[:] for row in out]
    for k in range(1, 19):
        term = [[v / k for v in row] for row in _matmul(term, s)]
        out = [[out[i][j] + term[i][j] for j in range(n)] for i in range(n)]
    for _ in range(squarings):
        out = _matmul(out, out)
    return np.array([[out[i][j] * d[i] / d[j] for j in range(n)] for i in range(n)])


def lyapunov(a: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
    """P with A^T P + P A = -Q (Q = I by default) for a Hurwitz A, by Kronecker vectorisation;
    returned symmetrised. P depends on the coordinates: pass a well-scaled A."""
    n = a.shape[0]
    eye = np.eye(n)
    rhs = eye if q is None else np.asarray(q, dtype=float)
    lhs = np.kron(eye, a.T) + np.kron(a.T, eye)
    p = np.linalg.solve(lhs, -rhs.reshape(-1, order="F")).reshape((n, n), order="F")
    return 0.5 * (p + p.T)
