"""Extended-precision reference values of ``d`` and ``sigma`` (mpmath).

The degree-5 card error at the paper's smallest scale ``h = 0.021`` is ``O(h^6) ~ 1e-13`` or
below, under the round-off floor of a double-precision evaluation of eq:d_exact. The
convergence campaign therefore measures card errors against the exact formulas evaluated
with 40 significant digits: closed-form SE(3) exponential and logarithm written directly in
mpmath, independent of :mod:`pinflex.lie` (and checked against mpmath's general
``expm``/``logm`` in the tests).
"""

from __future__ import annotations

import mpmath as mp
import numpy as np

__all__ = ["DIGITS", "mp_exp", "mp_log", "exact_values", "exact_parity_parts"]

DIGITS = 40


def _skew(w):
    return mp.matrix([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _coef(theta):
    """``sin t/t, (1-cos t)/t^2, (t - sin t)/t^3`` in working precision (series at tiny t)."""
    if theta < mp.mpf(10) ** (-DIGITS // 4):
        t2 = theta**2
        return 1 - t2 / 6, mp.mpf(1) / 2 - t2 / 24, mp.mpf(1) / 6 - t2 / 120
    s, c = mp.sin(theta), mp.cos(theta)
    return s / theta, (1 - c) / theta**2, (theta - s) / theta**3


def mp_exp(x) -> mp.matrix:
    """``Exp(x^)`` as a 4x4 mpmath matrix; ``x = [v; w]`` (linear part first)."""
    x = [mp.mpf(float(c)) if not isinstance(c, mp.mpf) else c for c in x]
    v, w = mp.matrix(x[:3]), x[3:]
    theta = mp.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    A, B, C = _coef(theta)
    W = _skew(w)
    W2 = W * W
    eye = mp.eye(3)
    R = eye + A * W + B * W2
    V = eye + B * W + C * W2
    p = V * v
    H = mp.eye(4)
    for i in range(3):
        for j in range(3):
            H[i, j] = R[i, j]
        H[i, 3] = p[i]
    return H


def mp_log(H: mp.matrix) -> list:
    """``Log(H)^v`` of a 4x4 mpmath rigid transform with rotation angle below pi."""
    tr = H[0, 0] + H[1, 1] + H[2, 2]
    wsin = [(H[2, 1] - H[1, 2]) / 2, (H[0, 2] - H[2, 0]) / 2, (H[1, 0] - H[0, 1]) / 2]
    s = mp.sqrt(sum(c**2 for c in wsin))
    theta = mp.atan2(s, (tr - 1) / 2)
    A, B, _ = _coef(theta)
    w = [c / A for c in wsin]
    W = _skew(w)
    if theta < mp.mpf(10) ** (-DIGITS // 4):
        D = mp.mpf(1) / 12 + theta**2 / 720
    else:
        D = (1 - A / (2 * B)) / theta**2
    Vinv = mp.eye(3) - W / 2 + D * (W * W)
    p = mp.matrix([H[0, 3], H[1, 3], H[2, 3]])
    v = Vinv * p
    return [v[0], v[1], v[2], w[0], w[1], w[2]]


def _endpoints(A0, z):
    """``(q_a, q_b)`` from the chart ``z = (q_a, r)`` (eq:endpoint_relative_chart), working precision."""
    qa, r = list(z[:6]), list(z[6:])
    qb = [sum(A0[i, j] * qa[j] for j in range(6)) + r[i] for i in range(6)]
    return qa, qb


def _adjoint(H):
    """``Ad(H)`` of a 4x4 mpmath rigid transform (twists linear first)."""
    R = mp.matrix([[H[i, j] for j in range(3)] for i in range(3)])
    P = _skew([H[0, 3], H[1, 3], H[2, 3]]) * R
    A = mp.zeros(6, 6)
    for i in range(3):
        for j in range(3):
            A[i, j] = R[i, j]
            A[i + 3, j + 3] = R[i, j]
            A[i, j + 3] = P[i, j]
    return A


class _ExactMaps:
    """``delta d(z)`` and ``sigma(lam, z)`` in working precision for one reference ``d0``."""

    def __init__(self, d0, lam):
        self.d0 = [mp.mpf(float(c)) for c in d0]
        self.G0 = mp_exp(self.d0)
        self.A0 = _adjoint(mp_exp([-c for c in self.d0]))
        self.lam = None if lam is None else mp.mpf(float(lam))
        if lam is not None:
            self.Gl = mp_exp([-self.lam * c for c in self.d0])

    def __call__(self, z):
        qa, qb = _endpoints(self.A0, z)
        d = mp_log(mp_exp([-c for c in qa]) * self.G0 * mp_exp(qb))
        if self.lam is None:
            return [d[k] - self.d0[k] for k in range(6)]
        return mp_log(self.Gl * mp_exp(qa) * mp_exp([self.lam * c for c in d]))


def exact_parity_parts(
    d0: np.ndarray, z: np.ndarray, lam: float | None = None, direction: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Even and odd parts ``(f(z) + f(-z))/2`` and ``(f(z) - f(-z))/2`` of ``f = delta d`` (or of
    ``f = sigma(lam)`` when ``lam`` is given), formed in working precision before rounding.

    With ``direction`` the parts are those of the directional derivative ``Df(z)[direction]``
    (eq:action_order), by a central difference of step 1e-12 in working precision (truncation
    ~1e-24, cancellation ~1e-28). Along a ray ``z = h zbar`` the parts hold the Taylor terms of
    even and odd degree in ``h``; rounding after the split keeps a small part accurate to its
    own size, not to the size of ``f``.
    """
    even = np.empty((len(z), 6))
    odd = np.empty((len(z), 6))
    with mp.workdps(DIGITS):
        f = _ExactMaps(d0, lam)
        if direction is not None:
            step = mp.mpf(10) ** -12
            dz = [mp.mpf(float(c)) for c in direction]

            def g(zm):
                plus = f([a + step * b for a, b in zip(zm, dz)])
                minus = f([a - step * b for a, b in zip(zm, dz)])
                return [(p - m) / (2 * step) for p, m in zip(plus, minus)]
        else:
            g = f
        for i, zi in enumerate(np.asarray(z, dtype=float)):
            zm = [mp.mpf(float(c)) for c in zi]
            fp, fm = g(zm), g([-c for c in zm])
            even[i] = [float((a + b) / 2) for a, b in zip(fp, fm)]
            odd[i] = [float((a - b) / 2) for a, b in zip(fp, fm)]
    return even, odd


def exact_values(d0: np.ndarray, z: np.ndarray, lam: float | None = None) -> np.ndarray:
    """``delta d`` (eq:d_exact), or ``sigma(lam)`` (eq:sigma_exact) when ``lam`` is given, at chart
    points ``z = (q_a, r)`` ``(P, 12)`` with ``q_b = A0 q_a + r``; returns ``(P, 6)``."""
    out = np.empty((len(z), 6))
    with mp.workdps(DIGITS):
        f = _ExactMaps(d0, lam)
        for i, zi in enumerate(np.asarray(z, dtype=float)):
            out[i] = [float(c) for c in f([mp.mpf(float(c)) for c in zi])]
    return out
