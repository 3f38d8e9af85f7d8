"""SE(3) into-kernels: the group algebra of one twist or pose, compiled (numba), written once.

Conventions are those of :mod:`pinflex.lie` (twists ``x = [v; w]`` with the linear part first, right
perturbations, ``dexp_x`` the left Jacobian); ``lie`` batches these kernels over leading axes and
checks its inputs, the other layers' kernels call them on one twist or pose at a time. Every
kernel writes into caller-provided buffers (``out``) and allocates nothing: twists ``(6,)`` (m,
rad), poses ``(4, 4)`` (translations in m), operators ``(6, 6)``. Coefficient functions of the
rotation angle use their Taylor series below :data:`SERIES_THRESHOLD` (1 rad), so that no closed
form is evaluated in its cancellation regime.
"""

from __future__ import annotations

from fractions import Fraction
from math import comb, factorial

import numba
import numpy as np

__all__ = [
    "BERNOULLI",
    "LOG_AT_PI",
    "LOG_NONFINITE",
    "LOG_NOT_RIGID",
    "LOG_OK",
    "NTERMS",
    "SERIES_THRESHOLD",
    "adjoint_into",
    "adjoint_inverse_into",
    "bernoulli_numbers",
    "compose_into",
    "dexp_into",
    "exp_into",
    "log_into",
]

SERIES_THRESHOLD = 1.0  # rad; compiled into the kernels
"""Rotation angle (rad) below which the coefficient functions use their Taylor series."""
NTERMS = 10
"""Terms of each coefficient series."""


def bernoulli_numbers(n: int) -> tuple[float, ...]:
    """Bernoulli numbers ``B_0 .. B_n`` with ``B_1 = -1/2``, exact (rational arithmetic) then rounded.

    Used by the BCH recursion, the Magnus generator and ``dexp^-1`` (``ad/(e^ad - 1) = sum B_k ad^k / k!``).
    """
    B = [Fraction(1)]
    for m in range(1, n + 1):
        B.append(-sum(comb(m + 1, k) * B[k] for k in range(m)) / (m + 1))
    return tuple(float(b) for b in B)


BERNOULLI = bernoulli_numbers(2 * NTERMS + 2)
"""``B_0 .. B_{2 NTERMS + 2}`` (:func:`bernoulli_numbers`)."""


_A_SER = [(-1) ** k / factorial(2 * k + 1) for k in range(NTERMS)]  # sin t / t
_B_SER = [(-1) ** k / factorial(2 * k + 2) for k in range(NTERMS)]  # (1 - cos t) / t^2
_C_SER = [(-1) ** k / factorial(2 * k + 3) for k in range(NTERMS)]  # (t - sin t) / t^3
_Q2_SER = [(-1) ** k / factorial(2 * k + 4) for k in range(NTERMS)]  # (t^2 + 2cos t - 2)/(2t^4)
_Q3_SER = [(-1) ** k * (k + 1) / factorial(2 * k + 5) for k in range(NTERMS)]
# D(t) = (1 - (t/2) cot(t/2)) / t^2 = sum_{n>=1} (-1)^(n+1) B_2n t^(2n-2) / (2n)!
_D_SER = [(-1) ** (n + 1) * BERNOULLI[2 * n] / factorial(2 * n) for n in range(1, NTERMS + 1)]

_A_ARR = np.array(_A_SER)
_B_ARR = np.array(_B_SER)
_C_ARR = np.array(_C_SER)
_D_ARR = np.array(_D_SER)


@numba.njit(cache=True, inline="always")
def _horner(t2, coeffs):
    out = 0.0
    for k in range(len(coeffs) - 1, -1, -1):
        out = out * t2 + coeffs[k]
    return out


@numba.njit(cache=True, inline="always")
def _abc_scalar(t2):
    """A = sin t/t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 of one angle (scalar kernel)."""
    t = np.sqrt(t2)
    if t < SERIES_THRESHOLD:
        return _horner(t2, _A_ARR), _horner(t2, _B_ARR), _horner(t2, _C_ARR)
    st = np.sin(t)
    sh = np.sin(0.5 * t)
    return st / t, 2.0 * sh * sh / t2, (t - st) / (t2 * t)


@numba.njit(cache=True, inline="always")
def adjoint_inverse_into(G, A):
    """``A = Ad(G^-1) = [[R^T, -R^T p^], [0, R^T]]`` of a pose ``G (4, 4)`` into ``A (6, 6)`` (compiled;
    the lower-left block of ``A`` is left as it is, zero in every caller's buffer)."""
    for i in range(3):
        for j in range(3):
            A[i, j] = G[j, i]
            A[i + 3, j + 3] = G[j, i]
    p0, p1, p2 = G[0, 3], G[1, 3], G[2, 3]
    for i in range(3):  # -R^T p^: row i is (p x R[:, i])^T
        r0, r1, r2 = G[0, i], G[1, i], G[2, i]
        A[i, 3] = p1 * r2 - p2 * r1
        A[i, 4] = p2 * r0 - p0 * r2
        A[i, 5] = p0 * r1 - p1 * r0


@numba.njit(cache=True)
def adjoint_into(H, out):
    """``Ad(H) = [[R, p^ R], [0, R]]`` of a pose ``H (4, 4)`` into ``out (6, 6)``."""
    p1, p2, p3 = H[0, 3], H[1, 3], H[2, 3]
    for j in range(3):
        r1, r2, r3 = H[0, j], H[1, j], H[2, j]
        for i in range(3):
            out[i, j] = H[i, j]
            out[i + 3, j + 3] = H[i, j]
            out[i + 3, j] = 0.0
        out[0, j + 3] = -p3 * r2 + p2 * r3
        out[1, j + 3] = p3 * r1 - p1 * r3
        out[2, j + 3] = -p2 * r1 + p1 * r2


@numba.njit(cache=True, inline="always")
def compose_into(A, B, out):
    """The pose product ``out = A B`` of ``A, B (4, 4)`` into ``out (4, 4)`` (``out`` must not alias them),
    each entry summed left to right, ``A[i, 0] B[0, j] + A[i, 1] B[1, j] + A[i, 2] B[2, j] + A[i, 3] B[3, j]``.

    Inlined (numba IR): a caller compiled with ``fastmath`` evaluates it under its own flags."""
    for i in range(4):
        for j in range(4):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]


@numba.njit(cache=True)
def exp_into(x, out):
    """``Exp`` of one twist ``x (6,)`` into ``out (4, 4)`` (scalar kernel)."""
    v1, v2, v3, w1, w2, w3 = x[0], x[1], x[2], x[3], x[4], x[5]
    t2 = w1 * w1 + w2 * w2 + w3 * w3
    A, B, C = _abc_scalar(t2)
    diag = 1.0 - B * t2
    out[0, 0] = diag + B * w1 * w1
    out[1, 1] = diag + B * w2 * w2
    out[2, 2] = diag + B * w3 * w3
    b12, b13, b23 = B * w1 * w2, B * w1 * w3, B * w2 * w3
    out[0, 1] = b12 - A * w3
    out[1, 0] = b12 + A * w3
    out[0, 2] = b13 + A * w2
    out[2, 0] = b13 - A * w2
    out[1, 2] = b23 - A * w1
    out[2, 1] = b23 + A * w1
    c1 = w2 * v3 - w3 * v2
    c2 = w3 * v1 - w1 * v3
    c3 = w1 * v2 - w2 * v1
    out[0, 3] = v1 + B * c1 + C * (w2 * c3 - w3 * c2)
    out[1, 3] = v2 + B * c2 + C * (w3 * c1 - w1 * c3)
    out[2, 3] = v3 + B * c3 + C * (w1 * c2 - w2 * c1)
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


LOG_OK, LOG_NONFINITE, LOG_NOT_RIGID, LOG_AT_PI = 0, 1, 2, 3  # the status codes of log_into


@numba.njit(cache=True)
def log_into(H, out, check, tol, branch_tol):
    """``Log`` of one pose ``H (4, 4)`` into ``out (6,)``; returns ``(status, info)`` (scalar kernel)."""
    R00, R01, R02 = H[0, 0], H[0, 1], H[0, 2]
    R10, R11, R12 = H[1, 0], H[1, 1], H[1, 2]
    R20, R21, R22 = H[2, 0], H[2, 1], H[2, 2]
    p1, p2, p3 = H[0, 3], H[1, 3], H[2, 3]
    if check:
        acc = 0.0
        for a in range(4):
            for b in range(4):
                acc += H[a, b]
        if not np.isfinite(acc):
            return LOG_NONFINITE, 0.0
        g00 = R00 * R00 + R10 * R10 + R20 * R20 - 1.0
        g11 = R01 * R01 + R11 * R11 + R21 * R21 - 1.0
        g22 = R02 * R02 + R12 * R12 + R22 * R22 - 1.0
        g01 = R00 * R01 + R10 * R11 + R20 * R21
        g02 = R00 * R02 + R10 * R12 + R20 * R22
        g12 = R01 * R02 + R11 * R12 + R21 * R22
        ortho = max(abs(g00), abs(g11), abs(g22), abs(g01), abs(g02), abs(g12))
        row = max(abs(H[3, 0]), abs(H[3, 1]), abs(H[3, 2]), abs(H[3, 3] - 1.0))
        det = R00 * (R11 * R22 - R12 * R21) - R01 * (R10 * R22 - R12 * R20) + R02 * (R10 * R21 - R11 * R20)
        if ortho > tol or row > tol or det < 0.0:
            return LOG_NOT_RIGID, max(ortho, row)
    c = 0.5 * (R00 + R11 + R22 - 1.0)
    c = min(1.0, max(-1.0, c))
    s1, s2, s3 = 0.5 * (R21 - R12), 0.5 * (R02 - R20), 0.5 * (R10 - R01)
    s = np.sqrt(s1 * s1 + s2 * s2 + s3 * s3)
    theta = np.arctan2(s, c)
    if np.pi - theta <= branch_tol:
        return LOG_AT_PI, theta
    if c > -0.9:
        t2 = theta * theta
        A = _horner(t2, _A_ARR) if theta < SERIES_THRESHOLD else np.sin(theta) / theta
        w1, w2, w3 = s1 / A, s2 / A, s3 / A
    else:  # near pi: axis from the symmetric part (1 - c) a a^T
        S00, S11, S22 = R00 - c, R11 - c, R22 - c
        S01, S02, S12 = 0.5 * (R01 + R10), 0.5 * (R02 + R20), 0.5 * (R12 + R21)
        if S00 >= S11 and S00 >= S22:
            n = np.sqrt(S00 * (1.0 - c))
            a1, a2, a3 = S00 / n, S01 / n, S02 / n
        elif S11 >= S22:
            n = np.sqrt(S11 * (1.0 - c))
            a1, a2, a3 = S01 / n, S11 / n, S12 / n
        else:
            n = np.sqrt(S22 * (1.0 - c))
            a1, a2, a3 = S02 / n, S12 / n, S22 / n
        if a1 * s1 + a2 * s2 + a3 * s3 < 0.0:
            a1, a2, a3 = -a1, -a2, -a3
        w1, w2, w3 = theta * a1, theta * a2, theta * a3
    t2 = theta * theta
    if theta < SERIES_THRESHOLD:
        D = _horner(t2, _D_ARR)
    else:
        h = 0.5 * theta
        D = (1.0 - h * np.cos(h) / np.sin(h)) / t2
    c1 = w2 * p3 - w3 * p2
    c2 = w3 * p1 - w1 * p3
    c3 = w1 * p2 - w2 * p1
    out[0] = p1 - 0.5 * c1 + D * (w2 * c3 - w3 * c2)
    out[1] = p2 - 0.5 * c2 + D * (w3 * c1 - w1 * c3)
    out[2] = p3 - 0.5 * c3 + D * (w1 * c2 - w2 * c1)
    out[3] = w1
    out[4] = w2
    out[5] = w3
    return LOG_OK, 0.0


_Q2_ARR = np.array(_Q2_SER)
_Q3_ARR = np.array(_Q3_SER)
_B4_ARR = np.array(_B_SER[:4])


@numba.njit(cache=True)
def _jacobian_coefficients(t2):
    """B, C, Q2, Q3, D of one angle (scalar kernel): series below their thresholds, closed forms above."""
    t = np.sqrt(t2)
    if t < 1e-3:
        B = _horner(t2, _B4_ARR)
    else:
        sh = np.sin(0.5 * t)
        B = 2.0 * sh * sh / t2
    if t < SERIES_THRESHOLD:
        return B, _horner(t2, _C_ARR), _horner(t2, _Q2_ARR), _horner(t2, _Q3_ARR), _horner(t2, _D_ARR)
    st, ct = np.sin(t), np.cos(t)
    h = 0.5 * t
    return (
        B,
        (t - st) / (t2 * t),
        (t2 + 2.0 * ct - 2.0) / (2.0 * t2 * t2),
        (2.0 * t - 3.0 * st + t * ct) / (2.0 * t2 * t2 * t),
        (1.0 - h * np.cos(h) / np.sin(h)) / t2,
    )


@numba.njit(cache=True)
def _mm3(A, B, C):
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@numba.njit(cache=True)
def dexp_into(x, out, inverse, S):
    """``dexp_x`` (``inverse``: its inverse) of one twist ``x (6,)`` into ``out (6, 6)``; ``S (11, 3, 3)`` is scratch."""
    W, V, W2, WV, VW, WVW, T1, T2, T3, J, Q = S[0], S[1], S[2], S[3], S[4], S[5], S[6], S[7], S[8], S[9], S[10]
    v1, v2, v3, w1, w2, w3 = x[0], x[1], x[2], x[3], x[4], x[5]
    W[0, 0], W[0, 1], W[0, 2] = 0.0, -w3, w2
    W[1, 0], W[1, 1], W[1, 2] = w3, 0.0, -w1
    W[2, 0], W[2, 1], W[2, 2] = -w2, w1, 0.0
    V[0, 0], V[0, 1], V[0, 2] = 0.0, -v3, v2
    V[1, 0], V[1, 1], V[1, 2] = v3, 0.0, -v1
    V[2, 0], V[2, 1], V[2, 2] = -v2, v1, 0.0
    B, C, Q2, Q3, D = _jacobian_coefficients(w1 * w1 + w2 * w2 + w3 * w3)
    _mm3(W, W, W2)
    _mm3(W, V, WV)
    _mm3(V, W, VW)
    _mm3(WV, W, WVW)
    _mm3(W2, V, T1)  # W^2 V
    _mm3(VW, W, T2)  # V W^2
    _mm3(WVW, W, T3)  # W V W^2
    for a in range(3):
        for b in range(3):
            Q[a, b] = (
                0.5 * V[a, b]
                + C * (WV[a, b] + VW[a, b] + WVW[a, b])
                + Q2 * (T1[a, b] + T2[a, b] - 3.0 * WVW[a, b])
                + Q3 * (T3[a, b] + W[a, 0] * WVW[0, b] + W[a, 1] * WVW[1, b] + W[a, 2] * WVW[2, b])
            )
            if inverse:
                J[a, b] = (1.0 if a == b else 0.0) - 0.5 * W[a, b] + D * W2[a, b]
            else:
                J[a, b] = (1.0 if a == b else 0.0) + B * W[a, b] + C * W2[a, b]
    if inverse:  # off-diagonal block -J^-1 Q J^-1
        _mm3(J, Q, T1)
        _mm3(T1, J, Q)
        for a in range(3):
            for b in range(3):
                Q[a, b] = -Q[a, b]
    for a in range(3):
        for b in range(3):
            out[a, b] = J[a, b]
            out[a + 3, b + 3] = J[a, b]
            out[a, b + 3] = Q[a, b]
            out[a + 3, b] = 0.0
