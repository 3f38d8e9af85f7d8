"""SE(3) and se(3) toolkit, batched over leading axes.

Conventions (stated once, asserted in ``tests/test_lie.py``; see DESIGN.md section 1):

* A twist is ``x = [v; w]`` with the linear part first, exactly Pinocchio's ``Motion``.
* ``hat(x) = [[w^, v], [0, 0]]`` (4x4), ``vee`` is its inverse.
* Perturbations are right (body) perturbations, ``G = G0 Exp(q^)``.
* ``Ad(H)`` is the 6x6 adjoint, ``V_A = Ad(H_AB) V_B`` (eq:pairing); it equals Pinocchio's ``SE3.action``.
* ``ad(x)`` is the algebra adjoint, ``ad(x) y = [x, y]``; it equals Pinocchio's ``Motion(x).action``.
* ``coad(x) = ad(x).T`` is the plain dual (eq:pairing), ``<coad(x) mu, y> = <mu, ad(x) y>``.
* ``dexp(x) = sum_k ad(x)^k / (k+1)!`` is the left Jacobian ``dexp_x``; the right Jacobian
  ``dexp_{-x} = dexp(-x)`` equals Pinocchio's ``Jexp6(x)`` and satisfies
  ``Exp(x + dx) = Exp(x) Exp(dexp(-x) dx) + O(dx^2)``; ``dexp_inv(-x)`` equals ``Jlog6(Exp(x))``.

Every function accepts arrays with arbitrary leading batch axes: twists ``(..., 6)``, poses
``(..., 4, 4)``, operators ``(..., 6, 6)``; translations in m, rotations in rad. Coefficient
functions of the rotation angle use their Taylor series below 1 rad, so that no closed form is
evaluated in its cancellation regime, and every coefficient is accurate to round-off at every
angle. Bad input (wrong shape, non-finite entries, non-rigid poses, a log at pi) raises a
``ValueError`` subclass that names the batch index.
"""

from __future__ import annotations

from fractions import Fraction
from math import comb, factorial
from typing import Callable, TypeVar

import numba
import numpy as np

from .errors import InputError, NumericalFailure

__all__ = [
    "LogBranchError",
    "NotRigidTransformError",
    "skew",
    "unskew",
    "hat",
    "vee",
    "exp",
    "log",
    "inverse",
    "Ad",
    "ad",
    "coad",
    "bracket",
    "dexp",
    "dexp_inv",
    "adjoint_inverse_into",
    "bch",
    "bch_series",
    "act_point",
    "bernoulli_numbers",
    "as_twists",
]

_SERIES_THRESHOLD = 1.0  # rad; compiled into the numba kernels
_NTERMS = 10

# ---------------------------------------------------------------------------------------------
# compiled kernels: loaded with their module
# ---------------------------------------------------------------------------------------------

_KERNEL_TYPES = {"f": numba.types.float64, "i": numba.types.int64, "b": numba.types.int8, "?": numba.types.boolean}
LOADED_KERNELS: list = []
"""The kernels :func:`load_kernel` loaded, with their signatures (the tests check that the runs call
them with exactly these types, so that no call compiles or loads another specialization)."""


def load_kernel(kernel, signature: str) -> None:
    """Load a numba kernel's machine code for one signature now, from numba's cache (or compile it).

    pinflex's kernels take one array type each (C-contiguous float64 or integer arrays), so their
    code is loaded when their module is imported rather than on the first call: a simulation's
    first step does not stall on it (about 0.1 s for the step's fourteen kernels).

    Parameters
    ----------
    kernel : numba dispatcher
    signature : str
        Argument types separated by spaces: ``f``, ``i``, ``?`` for a float64, int64 or bool
        scalar; ``f2``, ``i1``, ``b1`` ... for a C-contiguous float64, int64 or int8 array of that
        many dimensions, with ``r`` appended for a read-only one (``f3r``).
    """
    args = []
    for code in signature.split():
        base = _KERNEL_TYPES[code[0]]
        args.append(base if len(code) == 1 else numba.types.Array(base, int(code[1]), "C", readonly=code.endswith("r")))
    kernel.compile(tuple(args))
    LOADED_KERNELS.append((kernel, tuple(args)))


def bernoulli_numbers(n: int) -> tuple[float, ...]:
    """Bernoulli numbers ``B_0 .. B_n`` with ``B_1 = -1/2``, exact (rational arithmetic) then rounded.

    Used by the BCH recursion, the Magnus generator and ``dexp^-1`` (``ad/(e^ad - 1) = sum B_k ad^k / k!``).
    """
    B = [Fraction(1)]
    for m in range(1, n + 1):
        B.append(-sum(comb(m + 1, k) * B[k] for k in range(m)) / (m + 1))
    return tuple(float(b) for b in B)


_BERNOULLI = bernoulli_numbers(2 * _NTERMS + 2)


class LogBranchError(NumericalFailure, ValueError):
    """Raised where the principal logarithm of a rotation is not unique (angle at pi)."""


class NotRigidTransformError(InputError):
    """Raised where an input that must be a rigid transform is not one."""


# --------------------------------------------------------------------------------------------
# coefficient functions of theta, stable for all angles
# --------------------------------------------------------------------------------------------


_A_SER = [(-1) ** k / factorial(2 * k + 1) for k in range(_NTERMS)]  # sin t / t
_B_SER = [(-1) ** k / factorial(2 * k + 2) for k in range(_NTERMS)]  # (1 - cos t) / t^2
_C_SER = [(-1) ** k / factorial(2 * k + 3) for k in range(_NTERMS)]  # (t - sin t) / t^3
_Q2_SER = [(-1) ** k / factorial(2 * k + 4) for k in range(_NTERMS)]  # (t^2 + 2cos t - 2)/(2t^4)
_Q3_SER = [(-1) ** k * (k + 1) / factorial(2 * k + 5) for k in range(_NTERMS)]
# D(t) = (1 - (t/2) cot(t/2)) / t^2 = sum_{n>=1} (-1)^(n+1) B_2n t^(2n-2) / (2n)!
_D_SER = [(-1) ** (n + 1) * _BERNOULLI[2 * n] / factorial(2 * n) for n in range(1, _NTERMS + 1)]


def as_twists(x, name: str = "twist") -> np.ndarray:
    """``x`` as a float array of shape ``(..., 6)`` with finite entries, or a clear error."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[-1] != 6:
        raise ValueError(f"expected {name}s of shape (..., 6), got shape {x.shape}")
    if np.isfinite(np.vdot(x, x)):  # fast path: finite entries below 1e154 in magnitude
        return x
    bad = ~(np.isfinite(x) & (np.abs(x) < 1e150)).all(axis=-1)
    i = int(np.flatnonzero(bad)[0])
    idx = tuple(int(k) for k in np.unravel_index(i, bad.shape))
    raise ValueError(f"{name} at batch index {idx} has non-finite or overflowing entries: {x.reshape(-1, 6)[i]}")


# --------------------------------------------------------------------------------------------
# hat / vee
# --------------------------------------------------------------------------------------------


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``w^`` of ``w`` with shape ``(..., 3)``; returns ``(..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def unskew(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`skew` on the skew part: ``(..., 3, 3) -> (..., 3)``."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def hat(x: np.ndarray) -> np.ndarray:
    """se(3) hat map ``x = [v; w] -> [[w^, v], [0, 0]]``.

    Parameters
    ----------
    x : ndarray, shape (..., 6)
        Twists, linear part first (m or m/s, rad or rad/s).

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    x = as_twists(x)
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, :3] = skew(x[..., 3:])
    out[..., :3, 3] = x[..., :3]
    return out


def vee(X: np.ndarray) -> np.ndarray:
    """se(3) vee map ``(..., 4, 4) -> (..., 6)``, inverse of :func:`hat`."""
    X = _poses(X)
    return np.concatenate([X[..., :3, 3], unskew(X[..., :3, :3])], axis=-1)


# --------------------------------------------------------------------------------------------
# Exp / Log
# --------------------------------------------------------------------------------------------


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
    if t < _SERIES_THRESHOLD:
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
def _exp_into(x, out):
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


@numba.njit(cache=True)
def _exp_kernel(x, out):
    for i in range(x.shape[0]):
        _exp_into(x[i], out[i])


def exp(x: np.ndarray) -> np.ndarray:
    """Group exponential ``Exp(x^)``: ``R = I + A W + B W^2``, ``p = (I + B W + C W^2) v``.

    ``W = w^``, ``A = sin t/t``, ``B = (1 - cos t)/t^2``, ``C = (t - sin t)/t^3`` with ``t = |w|``
    (compiled kernel; Taylor series below 1 rad). Equal to ``pin.exp6(x).homogeneous`` to round-off.

    Parameters
    ----------
    x : ndarray, shape (..., 6)
        Twists ``[v; w]`` (m, rad).

    Returns
    -------
    ndarray, shape (..., 4, 4)
        Homogeneous transforms.
    """
    x = as_twists(x)
    lead = x.shape[:-1]
    xf = np.require(x.reshape(-1, 6), np.float64, ("C", "W"))  # the one type of the loaded kernel
    out = np.empty((xf.shape[0], 4, 4))
    _exp_kernel(xf, out)
    return out.reshape(lead + (4, 4))


_LOG_OK, _LOG_NONFINITE, _LOG_NOT_RIGID, _LOG_AT_PI = 0, 1, 2, 3


@numba.njit(cache=True)
def _log_into(H, out, check, tol, branch_tol):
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
            return _LOG_NONFINITE, 0.0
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
            return _LOG_NOT_RIGID, max(ortho, row)
    c = 0.5 * (R00 + R11 + R22 - 1.0)
    c = min(1.0, max(-1.0, c))
    s1, s2, s3 = 0.5 * (R21 - R12), 0.5 * (R02 - R20), 0.5 * (R10 - R01)
    s = np.sqrt(s1 * s1 + s2 * s2 + s3 * s3)
    theta = np.arctan2(s, c)
    if np.pi - theta <= branch_tol:
        return _LOG_AT_PI, theta
    if c > -0.9:
        t2 = theta * theta
        A = _horner(t2, _A_ARR) if theta < _SERIES_THRESHOLD else np.sin(theta) / theta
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
    if theta < _SERIES_THRESHOLD:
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
    return _LOG_OK, 0.0


@numba.njit(cache=True)
def _log_kernel(H, out, check, tol, branch_tol, status, info):
    for i in range(H.shape[0]):
        status[i], info[i] = _log_into(H[i], out[i], check, tol, branch_tol)


def log(H: np.ndarray, *, check: bool = True, branch_tol: float = 1e-10, tol: float = 1e-8) -> np.ndarray:
    """Group logarithm ``Log(H)^v`` of poses ``(..., 4, 4)``; returns twists ``(..., 6)``.

    The principal branch (rotation angle in ``[0, pi)``) is returned; equal to ``pin.log6(H)``
    to round-off. ``w`` from the skew part (from the symmetric part near pi, where the skew part
    loses accuracy), ``v = (I - W/2 + D W^2) p`` with ``D = (1 - (t/2) cot(t/2))/t^2``.

    Raises
    ------
    LogBranchError
        Where the rotation angle is within ``branch_tol`` of pi: the branch is undefined there.
    NotRigidTransformError
        When ``check`` is true and an input is non-finite or not a rigid transform within ``tol``.
    """
    H = np.asarray(H, dtype=float)
    if H.shape[-2:] != (4, 4):
        raise NotRigidTransformError(f"expected poses of shape (..., 4, 4), got {H.shape}")
    lead = H.shape[:-2]
    Hf = np.require(H.reshape(-1, 4, 4), np.float64, ("C", "W"))
    out = np.empty((Hf.shape[0], 6))
    status = np.zeros(Hf.shape[0], dtype=np.int8)
    info = np.zeros(Hf.shape[0])
    _log_kernel(Hf, out, bool(check), float(tol), float(branch_tol), status, info)
    if np.any(status):
        i = int(np.argmax(status != 0))
        code = int(status[i])
        if code == _LOG_NONFINITE:
            raise NotRigidTransformError(f"pose at flat batch index {i} contains non-finite entries")
        if code == _LOG_NOT_RIGID:
            raise NotRigidTransformError(
                f"pose at flat batch index {i} is not a rigid transform: "
                f"orthonormality/bottom-row error {info[i]:.3e} > {tol:g} or det R < 0"
            )
        raise LogBranchError(
            f"rotation angle {info[i]:.15f} rad at flat batch index {i} is within {branch_tol:g} of pi: "
            "the principal logarithm is not unique there"
        )
    return out.reshape(lead + (6,))


def _poses(H) -> np.ndarray:
    """``H`` as a float array of shape ``(..., 4, 4)``, or a clear error (rigidity is not checked)."""
    H = np.asarray(H, dtype=float)
    if H.ndim < 2 or H.shape[-2:] != (4, 4):
        raise NotRigidTransformError(f"expected poses of shape (..., 4, 4), got shape {H.shape}")
    return H


def inverse(H: np.ndarray) -> np.ndarray:
    """Inverse ``H^-1 = [[R^T, -R^T p], [0, 1]]`` of poses ``(..., 4, 4)``."""
    H = _poses(H)
    Rt = np.swapaxes(H[..., :3, :3], -1, -2)
    out = np.zeros_like(H)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, H[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def act_point(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply poses ``(..., 4, 4)`` to points ``(..., 3)`` (m): ``R p + t``."""
    H = _poses(H)
    return np.einsum("...ij,...j->...i", H[..., :3, :3], p) + H[..., :3, 3]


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
    if t < _SERIES_THRESHOLD:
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
def _dexp_into(x, out, inverse, S):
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


@numba.njit(cache=True)
def _dexp_kernel(x, out, inverse):
    S = np.empty((11, 3, 3))
    for i in range(x.shape[0]):
        _dexp_into(x[i], out[i], inverse, S)


def _dexp_batched(x, inverse):
    lead = x.shape[:-1]
    xf = np.require(x.reshape(-1, 6), np.float64, ("C", "W"))  # the one type of the loaded kernel
    out = np.empty((xf.shape[0], 6, 6))
    _dexp_kernel(xf, out, inverse)
    return out.reshape(lead + (6, 6))


# --------------------------------------------------------------------------------------------
# adjoints
# --------------------------------------------------------------------------------------------


def Ad(H: np.ndarray) -> np.ndarray:
    """Group adjoint ``Ad_H = [[R, p^ R], [0, R]]`` ``(..., 6, 6)`` of poses ``(..., 4, 4)``.

    ``V_A = Ad(H_AB) V_B`` and ``w_B = Ad(H_AB).T w_A`` (eq:pairing); equals ``pin.SE3(H).action``.

    Parameters
    ----------
    H : ndarray, shape (..., 4, 4)
        Poses ``H_AB`` (translations in m).

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    H = _poses(H)
    R, p = H[..., :3, :3], H[..., :3, 3]
    out = np.zeros(H.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., :3, 3:] = skew(p) @ R
    return out


def ad(x: np.ndarray) -> np.ndarray:
    """Algebra adjoint ``ad_x = [[w^, v^], [0, w^]]``, ``ad_x y = [x, y]``; equals ``pin.Motion(x).action``.

    Parameters
    ----------
    x : ndarray, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    x = as_twists(x)
    out = np.zeros(x.shape[:-1] + (6, 6))
    W = skew(x[..., 3:])
    out[..., :3, :3] = W
    out[..., 3:, 3:] = W
    out[..., :3, 3:] = skew(x[..., :3])
    return out


def coad(x: np.ndarray) -> np.ndarray:
    """Coadjoint ``ad*_x = ad_x.T`` ``(..., 6, 6)`` (plain dual under eq:pairing).

    Pinocchio's ``Motion(x).cross(Force(mu))`` equals ``-coad(x) @ mu``.
    """
    return np.swapaxes(ad(x), -1, -2)


def bracket(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Lie bracket ``[x, y] = ad_x y = ([w_x, v_y] + [v_x, w_y], w_x x w_y)`` of twists ``(..., 6)``.

    Broadcasting over leading axes; the bracket of ``hat(x)`` and ``hat(y)`` as matrices.
    """
    x = as_twists(x)
    y = as_twists(y)
    vx, wx, vy, wy = x[..., :3], x[..., 3:], y[..., :3], y[..., 3:]
    return np.concatenate([np.cross(wx, vy) + np.cross(vx, wy), np.cross(wx, wy)], axis=-1)


def dexp(x: np.ndarray) -> np.ndarray:
    """Left Jacobian ``dexp_x = sum_k ad_x^k/(k+1)! = (e^{ad_x} - 1)/ad_x``.

    ``Exp(x + dx) = Exp(dexp_x dx) Exp(x)``; the right Jacobian ``dexp_{-x} = dexp(-x)`` equals
    ``pin.Jexp6(x)``, ``Exp(x + dx) = Exp(x) Exp(dexp_{-x} dx)`` (eq:magnus1, eq:sigma_operators).
    Closed form ``[[J, Q], [0, J]]`` with ``J = I + B W + C W^2`` and the coupling block ``Q`` of
    Barfoot's SE(3) Jacobian in v-first ordering, coefficients by series below 1 rad.

    Parameters
    ----------
    x : ndarray, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    return _dexp_batched(as_twists(x), False)


def dexp_inv(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`dexp`, ``dexp_x^{-1} = ad_x / (e^{ad_x} - 1) = sum_k B_k ad_x^k / k!``.

    ``dexp_inv(-x)`` is the tangent map of ``Log`` at ``Exp(x)`` (``Log(Exp(x) Exp(e)) = x +
    dexp_inv(-x) e + O(e^2)``) and equals ``pin.Jlog6(Exp(x))`` for rotation angles below pi.

    Parameters
    ----------
    x : ndarray, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 6, 6)

    Raises
    ------
    ValueError
        Where the rotation angle is a nonzero multiple of 2 pi (``dexp`` is singular there).
    """
    x = as_twists(x)
    w2 = np.einsum("...i,...i->...", x[..., 3:], x[..., 3:])
    if w2.size and float(w2.max()) > (2 * np.pi - 1e-8) ** 2:  # only then can an angle sit at 2 pi k
        theta = np.sqrt(w2)
        k = np.round(theta / (2 * np.pi))
        singular = (k > 0) & (np.abs(theta - 2 * np.pi * k) < 1e-8)
        if np.any(singular):
            i = int(np.flatnonzero(singular)[0])
            idx = tuple(int(k) for k in np.unravel_index(i, singular.shape))
            raise ValueError(
                f"dexp is singular at rotation angle {float(theta.reshape(-1)[i]):.10f} rad "
                f"(batch index {idx}, a nonzero multiple of 2 pi)"
            )
    return _dexp_batched(x, True)


# --------------------------------------------------------------------------------------------
# Baker-Campbell-Hausdorff
# --------------------------------------------------------------------------------------------

T = TypeVar("T")


def bch_series(x: T, y: T, degree: int, bracket_fn: Callable[[T, T], T]) -> list[T]:
    """Homogeneous BCH terms ``Z_1, ..., Z_degree`` of ``log(exp(x) exp(y))``.

    Uses Varadarajan's recursion ``Z_1 = x + y``,
    ``(n+1) Z_{n+1} = 1/2 [x - y, Z_n] + sum_p B_2p/(2p)! sum_{k_1+..+k_2p=n} [Z_k1,[..[Z_k2p, x+y]..]]``,
    valid in any Lie algebra; ``bracket_fn`` supplies the bracket, so the same recursion serves
    numeric twists and polynomial maps. ``Z_n`` is homogeneous of degree ``n`` in ``(x, y)``.
    """
    if int(degree) != degree or degree < 1:
        raise ValueError(f"BCH degree must be an integer >= 1, got {degree}")
    s = x + y
    dxy = x - y
    Z: list = [None, s]  # 1-based
    # T[j][m] = sum_{k1+..+kj=m} [Z_k1, [..., [Z_kj, s]]]
    Tn: dict[tuple[int, int], object] = {}
    for n in range(1, degree):
        # terms needed: T(2p, n) for 2p <= n; update T(j, n) for all j <= n using Z_1..Z_n
        Tn[(1, n)] = bracket_fn(Z[n], s)
        for j in range(2, n + 1):
            acc = None
            for k in range(1, n - j + 2):
                if (j - 1, n - k) in Tn:
                    term = bracket_fn(Z[k], Tn[(j - 1, n - k)])
                    acc = term if acc is None else acc + term
            if acc is not None:
                Tn[(j, n)] = acc
        znext = 0.5 * bracket_fn(dxy, Z[n])
        for p in range(1, n // 2 + 1):
            coeff = _BERNOULLI[2 * p] / factorial(2 * p)
            if (2 * p, n) in Tn:
                znext = znext + coeff * Tn[(2 * p, n)]
        Z.append(znext * (1.0 / (n + 1)))
    return Z[1:]


def bch(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """BCH series of ``Log(Exp(x) Exp(y))`` truncated at total degree ``degree`` in ``(x, y)``.

    Twists ``(..., 6)`` broadcast against each other. The truncation error is
    ``O(|(x, y)|^(degree+1))``.
    """
    x = as_twists(x)
    y = as_twists(y)
    x, y = np.broadcast_arrays(x, y)
    return sum(bch_series(x, y, degree, bracket))


# the compiled kernels load with the module (pinflex.lie.load_kernel)
load_kernel(_exp_kernel, "f2 f3")
load_kernel(_dexp_kernel, "f2 f3 ?")
load_kernel(_log_kernel, "f3 f2 ? f f b1 f1")
