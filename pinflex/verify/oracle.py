"""Independent truncated-power-series oracle for the element-local coordinates.

For a finite reference relative log ``d0`` and endpoint perturbations ``qa, qb`` in the chart
``qb = A0 qa + r``, ``A0 = Ad(Exp(-d0))`` (eq:endpoint_relative_chart), the element coordinates
are (eq:d_exact, eq:sigma_exact)

    d(qa, qb)          = Log[ Exp(-qa) Exp(d0) Exp(qb) ],      delta_d = d - d0,
    sigma(lam, qa, qb) = Log[ Exp(-lam d0) Exp(qa) Exp(lam d) ].

This module computes their Taylor polynomials in ``z = (qa, r)`` (12 variables, ``qa`` first)
by evaluating exactly these matrix formulas in the truncated polynomial algebra of
:mod:`pinflex.poly`: 4x4 matrices of polynomials are multiplied as matrices (truncated at the
degree), ``Exp`` is the matrix exponential series or the Rodrigues formula, ``Log`` is the
matrix logarithm series or the closed-form SE(3) logarithm, and every scalar function
(reciprocal, sqrt, sin, cos, atan, ...) enters through its closed-form univariate Taylor
coefficients (:meth:`Poly.power_series`). No BCH, Magnus, dexp or series-reversion formula is
used, so the result is an independent check of the reference-anchored element cards.

A matrix of polynomials is one :class:`~pinflex.poly.Poly` of value shape ``(..., n, m)``.

Accuracy. Through the requested degree the oracle is exact up to floating-point round-off. The
closed forms in sin/cos/sqrt/atan divide by powers of the reference angle (coefficient errors
grow like ``eps * theta0^-(k+3)`` at degree ``k``), so they are used only for constant angles of
at least ``TRIG_MIN_ANGLE``; below it the same Rodrigues and logarithm formulas take their
coefficient functions as power series in ``theta^2``, which have no cancellation, and at a zero
constant rotation the terminating matrix series are used.
"""

from __future__ import annotations

import enum
from math import comb, factorial

import numpy as np

from .. import lie
from ..poly import Poly, basis

__all__ = [
    "Branch",
    "IDENTITY_ANGLE_TOL",
    "TRIG_MIN_ANGLE",
    "oracle_delta_d",
    "oracle_sigma",
    "endpoint_variables",
    "matmul",
    "eye",
    "skew",
    "hat",
    "vee",
    "reciprocal",
    "sqrt",
    "sin",
    "cos",
    "one_minus_cos",
    "atan",
    "exp_nilpotent",
    "exp_twist",
    "log_pose",
]

IDENTITY_ANGLE_TOL = 1e-12
"""Constant rotation angle (rad) below which ``Exp``/``Log`` use the terminating matrix series."""

TRIG_MIN_ANGLE = 1.5
"""Constant angle (rad) from which :func:`exp_twist` and :func:`log_pose` use closed forms in
sin/cos/sqrt/atan; below it their coefficient functions are power series in ``theta^2``."""

_EVEN_SERIES_TERMS = 40
"""Terms of the entire ``theta^2`` series of the Rodrigues coefficients (ample for angles < pi)."""


# --------------------------------------------------------------------------------------------
# matrices of polynomials
# --------------------------------------------------------------------------------------------


def eye(b, n: int) -> Poly:
    """Constant identity matrix.

    Parameters
    ----------
    b : MonomialBasis
    n : int

    Returns
    -------
    Poly
        Shape ``(n, n)``.
    """
    return Poly.constant(b, np.eye(n))


def matmul(A, B) -> Poly:
    """Matrix product of matrices of polynomials, truncated at the basis degree.

    Parameters
    ----------
    A, B : Poly or ndarray
        Shapes ``(..., n, k)`` and ``(..., k, m)`` (batch axes broadcast). Either may be a
        constant ndarray.

    Returns
    -------
    Poly
        ``C_ij = sum_l A_il B_lj``, shape ``(..., n, m)``.

    Notes
    -----
    Equal to ``(A[..., :, :, None] * B[..., None, :, :]).sum(axis=-2)``; for two polynomial
    factors the contraction over ``l`` is done on each pair of degree blocks before the
    monomial product table is applied, which needs ``k`` times fewer table applications.
    """
    if not isinstance(A, Poly):
        A = np.asarray(A, dtype=float)
        return Poly(B.basis, np.einsum("...il,...ljm->...ijm", A, B.coeffs))
    if not isinstance(B, Poly):
        B = np.asarray(B, dtype=float)
        return Poly(A.basis, np.einsum("...ilm,...lj->...ijm", A.coeffs, B))
    b = A.basis
    if B.basis is not b:
        raise ValueError(f"matrices on different bases: {A.basis} and {B.basis}")
    if A.shape[-1] != B.shape[-2]:
        raise ValueError(f"matmul shape mismatch: {A.shape} @ {B.shape}")
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    n, m = A.shape[-2], B.shape[-1]
    Ac = np.broadcast_to(A.coeffs, batch + A.shape[-2:] + (b.size,))
    Bc = np.broadcast_to(B.coeffs, batch + B.shape[-2:] + (b.size,))
    out = np.zeros(batch + (n, m, b.size))
    alo, ahi = A.degree_range()
    blo, bhi = B.degree_range()
    for da in range(alo, ahi + 1):
        Ab = Ac[..., b.block(da)]
        for db in range(blo, min(bhi, b.degree - da) + 1):
            Bb = Bc[..., b.block(db)]
            # (..., n, m, |a|, |b|): contraction over the inner matrix index first
            outer = np.einsum("...ila,...ljb->...ijab", Ab, Bb, optimize=True)
            flat = outer.reshape(-1, Ab.shape[-1] * Bb.shape[-1])
            prod = (b.product_table(da, db).T @ flat.T).T
            out[..., b.block(da + db)] += prod.reshape(batch + (n, m, -1))
    return Poly(b, out)


def _matvec(A: Poly, x: Poly) -> Poly:
    """``A x`` for a matrix ``(..., n, k)`` and a vector ``(..., k)`` of polynomials."""
    return (A * x[..., None, :]).sum(axis=-1)


def skew(w: Poly) -> Poly:
    """Cross-product matrix of a polynomial 3-vector.

    Parameters
    ----------
    w : Poly
        Shape ``(..., 3)``.

    Returns
    -------
    Poly
        Shape ``(..., 3, 3)``, ``skew(w) y = w x y``.
    """
    c = w.coeffs
    out = np.zeros(w.shape[:-1] + (3, 3, w.basis.size))
    out[..., 0, 1, :] = -c[..., 2, :]
    out[..., 0, 2, :] = c[..., 1, :]
    out[..., 1, 0, :] = c[..., 2, :]
    out[..., 1, 2, :] = -c[..., 0, :]
    out[..., 2, 0, :] = -c[..., 1, :]
    out[..., 2, 1, :] = c[..., 0, :]
    return Poly(w.basis, out)


def hat(x: Poly) -> Poly:
    """se(3) hat map of a polynomial twist ``x = [v; w]``.

    Parameters
    ----------
    x : Poly
        Shape ``(..., 6)``, linear part first.

    Returns
    -------
    Poly
        ``[[w^, v], [0, 0]]``, shape ``(..., 4, 4)``.
    """
    out = np.zeros(x.shape[:-1] + (4, 4, x.basis.size))
    out[..., :3, :3, :] = skew(x[..., 3:]).coeffs
    out[..., :3, 3, :] = x.coeffs[..., :3, :]
    return Poly(x.basis, out)


def _unskew(S: Poly) -> Poly:
    """``[S_21 - S_12, S_02 - S_20, S_10 - S_01]`` of a ``(..., 3, 3)`` polynomial matrix."""
    c = S.coeffs
    rows = [c[..., 2, 1, :] - c[..., 1, 2, :], c[..., 0, 2, :] - c[..., 2, 0, :], c[..., 1, 0, :] - c[..., 0, 1, :]]
    out = np.stack(rows, axis=-2)
    return Poly(S.basis, out)


def vee(X: Poly) -> Poly:
    """se(3) vee map: translation column and the axial vector of the rotation block's skew part.

    Parameters
    ----------
    X : Poly
        Shape ``(..., 4, 4)``.

    Returns
    -------
    Poly
        Shape ``(..., 6)``, ``[X[:3, 3]; unskew(X[:3, :3])]``; inverse of :func:`hat`.
    """
    v = X[..., :3, 3]
    w = _unskew(X[..., :3, :3]) * 0.5
    return Poly(X.basis, np.concatenate([v.coeffs, w.coeffs], axis=-2))


# --------------------------------------------------------------------------------------------
# scalar functions through closed-form univariate Taylor coefficients
# --------------------------------------------------------------------------------------------


def _taylor(p: Poly, coeffs_fn) -> Poly:
    """``f(p)`` from ``coeffs_fn(p0, k) = f^(k)(p0) / k!`` (elementwise over the value shape)."""
    p0 = p.constant_term()
    return p.power_series([coeffs_fn(p0, k) for k in range(p.basis.degree + 1)])


def reciprocal(p: Poly) -> Poly:
    """``1 / p`` elementwise; the constant term must be nonzero.

    Parameters
    ----------
    p : Poly

    Returns
    -------
    Poly
        Taylor coefficients ``(-1)^k / p0^(k+1)``.
    """
    if np.any(p.constant_term() == 0.0):
        raise ZeroDivisionError("reciprocal of a polynomial with zero constant term")
    return _taylor(p, lambda x0, k: (-1.0) ** k / x0 ** (k + 1))


def sqrt(p: Poly) -> Poly:
    """``sqrt(p)`` elementwise; the constant term must be positive.

    Parameters
    ----------
    p : Poly

    Returns
    -------
    Poly
        Taylor coefficients ``binom(1/2, k) p0^(1/2 - k)``.
    """
    if np.any(p.constant_term() <= 0.0):
        raise ValueError("sqrt of a polynomial needs a positive constant term")

    def coeff(x0, k):
        binom = 1.0
        for j in range(k):
            binom *= (0.5 - j) / (j + 1)
        return binom * x0 ** (0.5 - k)

    return _taylor(p, coeff)


def _trig_coeff(x0: np.ndarray, k: int, phase: int) -> np.ndarray:
    """``d^k/dx^k`` of ``sin`` (phase 0) or ``cos`` (phase 1) at ``x0``, divided by ``k!``."""
    j = (k + phase) % 4
    val = (np.sin(x0), np.cos(x0), -np.sin(x0), -np.cos(x0))[j]
    return val / factorial(k)


def sin(p: Poly) -> Poly:
    """``sin(p)`` elementwise (Taylor coefficients ``sin(p0 + k pi/2) / k!``)."""
    return _taylor(p, lambda x0, k: _trig_coeff(x0, k, 0))


def cos(p: Poly) -> Poly:
    """``cos(p)`` elementwise (Taylor coefficients ``cos(p0 + k pi/2) / k!``)."""
    return _taylor(p, lambda x0, k: _trig_coeff(x0, k, 1))


def one_minus_cos(p: Poly) -> Poly:
    """``1 - cos(p)`` elementwise, with the constant term ``2 sin^2(p0/2)`` free of cancellation."""
    return _taylor(p, lambda x0, k: 2.0 * np.sin(0.5 * x0) ** 2 if k == 0 else -_trig_coeff(x0, k, 1))


def atan(p: Poly) -> Poly:
    """``atan(p)`` elementwise, for any real constant term (used with a small one).

    Parameters
    ----------
    p : Poly

    Returns
    -------
    Poly
        Taylor coefficients ``atan(p0)`` and, for ``k >= 1``, ``(-1)^(k-1)/k Im[(p0 - i)^-k]``
        (from ``atan'(x) = Im[1/(x - i)]``).
    """

    def coeff(x0, k):
        if k == 0:
            return np.arctan(x0)
        return (-1.0) ** (k - 1) / k * np.imag((x0 - 1j) ** (-k))

    return _taylor(p, coeff)


def _even_series(p: Poly, a: list[float]) -> Poly:
    """``f(p)`` for an entire ``f(s) = sum_j a_j s^j``; Taylor coefficients at ``p0`` are summed.

    ``f^(k)(p0)/k! = sum_{j>=k} a_j binom(j, k) p0^(j-k)``, evaluated directly from the power
    series (accurate for the moderate ``p0`` used here: no closed form with cancellation).
    """

    def coeff(x0, k):
        return sum(a[j] * comb(j, k) * x0 ** (j - k) for j in range(k, len(a)))

    return _taylor(p, coeff)


# --------------------------------------------------------------------------------------------
# Exp and Log of polynomial matrices
# --------------------------------------------------------------------------------------------

_SINC = [(-1.0) ** j / factorial(2 * j + 1) for j in range(_EVEN_SERIES_TERMS)]  # sin(t)/t in t^2
_VERS = [(-1.0) ** j / factorial(2 * j + 2) for j in range(_EVEN_SERIES_TERMS)]  # (1-cos t)/t^2
_CUBE = [(-1.0) ** j / factorial(2 * j + 3) for j in range(_EVEN_SERIES_TERMS)]  # (t-sin t)/t^3
# F(v) = (sinc - cos)(sqrt v) / v, so that (1 - (t/2) cot(t/2)) / t^2 = F(t^2/4) / (4 sinc(t/2))
_FSER = [
    (-1.0) ** (j + 1) * (1.0 / factorial(2 * j + 3) - 1.0 / factorial(2 * j + 2)) for j in range(_EVEN_SERIES_TERMS)
]


def _acos2_series(y0: float, degree: int) -> list[float]:
    """Power series of ``arccos(1 - y)^2 = 2 sum_{n>=1} (2y)^n / (n^2 binom(2n, n))`` in ``y``.

    Enough terms for the Taylor coefficients at ``y0`` (convergence ratio ``y0/2``).
    """
    ratio = 0.5 * y0
    if ratio > 0.9:
        raise ValueError(f"y0 = {y0} too close to 2 (angle near pi) for the arccos^2 series")
    n = degree + 8 + (int(np.ceil(-20.0 / np.log10(ratio))) if ratio > 0.0 else 0)
    out, bk = [0.0], 1.0  # bk = 2^k / binom(2k, k)
    for k in range(1, n + 1):
        bk *= k / (2.0 * k - 1.0)
        out.append(2.0 * bk / (k * k))
    return out


def exp_nilpotent(X: Poly, order: int | None = None) -> Poly:
    """Matrix exponential ``sum_{k<=order} X^k / k!`` (Horner form), truncated at the basis degree.

    Parameters
    ----------
    X : Poly
        Square matrix ``(..., n, n)``. Exact through the basis degree when ``X`` has no
        constant term and ``order >= degree`` (``X^k`` then starts at degree ``k``), or whenever
        the powers ``X^k`` with ``k > order`` vanish through the degree.
    order : int, optional
        Highest power; defaults to the basis degree.

    Returns
    -------
    Poly
        Shape ``(..., n, n)``.
    """
    n = X.shape[-1]
    order = X.basis.degree if order is None else int(order)
    I = eye(X.basis, n)
    E = I
    for k in range(order, 0, -1):
        E = I + matmul(X, E) * (1.0 / k)
    return E


def _se3(R: Poly, p: Poly) -> Poly:
    """``[[R, p], [0, 1]]`` from a ``(3, 3)`` and a ``(3,)`` polynomial."""
    out = np.zeros(R.shape[:-2] + (4, 4, R.basis.size))
    out[..., :3, :3, :] = R.coeffs
    out[..., :3, 3, :] = p.coeffs
    out[..., 3, 3, 0] = 1.0
    return Poly(R.basis, out)


class Branch(enum.Enum):
    """How :func:`exp_twist` and :func:`log_pose` treat the constant rotation angle ``theta0``."""

    AUTO = "auto"
    """``SERIES`` below ``IDENTITY_ANGLE_TOL``, ``EVEN`` below ``TRIG_MIN_ANGLE``, else ``TRIG``."""
    SERIES = "series"
    """Terminating matrix series (exact when the constant rotation is the identity)."""
    EVEN = "even"
    """Rodrigues / closed-form log with coefficient functions as power series in ``theta^2``."""
    TRIG = "trig"
    """Rodrigues / closed-form log with sin, cos, sqrt, atan composed at ``theta0``."""


def _auto_method(theta0: float) -> "Branch":
    if theta0 < IDENTITY_ANGLE_TOL:
        return Branch.SERIES
    return Branch.EVEN if theta0 < TRIG_MIN_ANGLE else Branch.TRIG


def exp_twist(x: Poly, method: "Branch" = Branch.AUTO) -> Poly:
    """Group exponential ``Exp(x^)`` of a polynomial twist with a finite constant part.

    Parameters
    ----------
    x : Poly
        Twist ``[v; w]``, shape ``(6,)``.
    method : Branch
        ``SERIES``: the matrix series ``sum_{k<=degree+1} X^k/k!``, exact when the constant
        rotation ``w0`` vanishes (the rotation block of ``X`` then has no constant term and
        ``X^k`` has translation block ``w^(k-1) v`` of degree ``>= k-1``).
        ``TRIG``: Rodrigues, ``R = I + A W + B W^2``, ``V = I + B W + C W^2`` with
        ``theta = sqrt(w.w)``, ``A = sin(theta)/theta``, ``B = (1 - cos theta)/theta^2``,
        ``C = (theta - sin theta)/theta^3`` built from sqrt, sin, cos and reciprocal; needs
        ``w0 != 0`` and loses accuracy like ``eps theta0^-(k+3)`` at degree ``k`` for small
        ``theta0``.
        ``EVEN``: the same Rodrigues formula with ``A, B, C`` as entire functions of
        ``s = w.w`` (their alternating power series), free of cancellation; for
        ``theta0 < pi``.
        ``AUTO``: ``series`` if ``|w0| < IDENTITY_ANGLE_TOL``, ``even`` below
        ``TRIG_MIN_ANGLE``, otherwise ``trig``.

    Returns
    -------
    Poly
        The pose ``[[R, V v], [0, 1]]``, shape ``(4, 4)``.
    """
    b = x.basis
    theta0 = float(np.linalg.norm(x.constant_term()[3:]))
    if method is Branch.AUTO:
        method = _auto_method(theta0)
    if method is Branch.SERIES:
        return exp_nilpotent(hat(x), b.degree + 1)
    v, w = x[:3], x[3:]
    s = (w * w).sum()
    if method is Branch.TRIG:
        if theta0 == 0.0:
            raise ValueError("the trigonometric Rodrigues branch needs a nonzero constant rotation")
        theta = sqrt(s)
        it = reciprocal(theta)
        sn = sin(theta)
        A = sn * it
        B = one_minus_cos(theta) * it * it
        C = (theta - sn) * it * it * it
    elif method is Branch.EVEN:
        A, B, C = _even_series(s, _SINC), _even_series(s, _VERS), _even_series(s, _CUBE)
    else:
        raise ValueError(f"unknown Exp method {method!r}")
    W = skew(w)
    W2 = matmul(W, W)
    I = eye(b, 3)
    R = I + A * W + B * W2
    V = I + B * W + C * W2
    return _se3(R, _matvec(V, v))


def log_pose(M: Poly, method: "Branch" = Branch.AUTO) -> Poly:
    """Group logarithm ``Log(M)^v`` of a polynomial pose with a finite constant part.

    Parameters
    ----------
    M : Poly
        ``[[R, p], [0, 1]]``, shape ``(4, 4)``, whose constant term is a rigid transform with
        rotation angle ``theta0`` below pi (principal branch).
    method : Branch
        ``SERIES``: ``Log(I + Y) = sum_{k<=degree+1} (-1)^(k+1) Y^k / k`` with ``Y = M - I``,
        exact when the constant rotation is the identity (the rotation block of ``Y`` then has
        no constant term, so the powers terminate).
        ``TRIG``: ``theta = theta0 + atan(t)``, ``t = (c0 s - s0 c) / (c0 c + s0 s)`` with
        ``c = (tr R - 1)/2``, ``s = |vee(R - R^T)|/2`` and ``c0, s0`` their constant terms;
        ``omega = theta / (2 s) vee(R - R^T)`` and ``v = Vinv p`` with
        ``Vinv = I - W/2 + theta^-2 (1 - theta s / (2 (1 - c))) W^2``, ``W = omega^``; loses
        accuracy like ``eps theta0^-(k+2)`` at degree ``k`` for small ``theta0``.
        ``EVEN``: the same formulas with ``theta^2 = arccos(1 - y)^2``, ``y = 1 - c``, and
        ``theta / sin(theta)`` and the ``W^2`` coefficient ``F(theta^2/4) / (4 sinc(theta/2))``
        as power series in ``theta^2`` (free of cancellation; for ``theta0`` up to about 2.2).
        ``AUTO``: ``series`` below ``IDENTITY_ANGLE_TOL``, ``even`` below ``TRIG_MIN_ANGLE``,
        otherwise ``trig``.

    Returns
    -------
    Poly
        Twist ``[v; omega]``, shape ``(6,)``.
    """
    b = M.basis
    R, p = M[:3, :3], M[:3, 3]
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    a = _unskew(R)  # vee(R - R^T) = 2 sin(theta) n
    c0 = float(c.constant_term())
    s0 = 0.5 * float(np.linalg.norm(a.constant_term()))
    theta0 = float(np.arctan2(s0, c0))
    if method is Branch.AUTO:
        method = _auto_method(theta0)
    if method is Branch.SERIES:
        Y = M - np.eye(4)
        K = b.degree + 1
        L = eye(b, 4) * ((-1.0) ** (K + 1) / K)
        for k in range(K - 1, 0, -1):
            L = eye(b, 4) * ((-1.0) ** (k + 1) / k) + matmul(Y, L)
        return vee(matmul(Y, L))
    if np.pi - theta0 < 1e-6:
        raise ValueError(f"constant rotation angle {theta0} is at pi: the principal logarithm is not unique")
    y = 1.0 - c
    y.coeffs[..., 0] = 2.0 * np.sin(0.5 * theta0) ** 2  # same value, no cancellation
    if method is Branch.TRIG:
        s = sqrt((a * a).sum() * 0.25)
        t = (c0 * s - s0 * c) * reciprocal(c0 * c + s0 * s)
        t = t - t.constant_term()  # exactly zero at the reference
        theta = atan(t) + theta0
        omega = theta * reciprocal(s * 2.0) * a
        it = reciprocal(theta)
        D = it * it * (1.0 - theta * s * reciprocal(y * 2.0))
    elif method is Branch.EVEN:
        u = _even_series(y, _acos2_series(float(y.constant_term()), b.degree))  # theta^2
        omega = reciprocal(_even_series(u, _SINC)) * 0.5 * a
        q = u * 0.25
        D = _even_series(q, _FSER) * reciprocal(_even_series(q, _SINC)) * 0.25
    else:
        raise ValueError(f"unknown Log method {method!r}")
    W = skew(omega)
    Vinv = eye(b, 3) - W * 0.5 + D * matmul(W, W)
    v = _matvec(Vinv, p)
    return Poly(b, np.concatenate([v.coeffs, omega.coeffs], axis=-2))


# --------------------------------------------------------------------------------------------
# the element-local coordinates
# --------------------------------------------------------------------------------------------


def endpoint_variables(d0, degree: int) -> tuple[Poly, Poly]:
    """Endpoint perturbations as polynomials in ``z = (qa, r)`` on ``basis(12, degree)``.

    Parameters
    ----------
    d0 : array_like, shape (6,)
        Reference relative log.
    degree : int

    Returns
    -------
    qa, qb : Poly
        Shape ``(6,)`` each; ``qa = z[:6]``, ``qb = A0 qa + z[6:]`` with ``A0 = Ad(Exp(-d0))``.
    """
    d0 = np.asarray(d0, dtype=float)
    b = basis(12, degree)
    z = Poly.variables(b)
    qa, r = z[:6], z[6:]
    A0 = lie.Ad(lie.exp(-d0))
    return qa, qa.transform(A0) + r


def _check(d0, degree: int) -> np.ndarray:
    d0 = np.asarray(d0, dtype=float)
    if d0.shape != (6,):
        raise ValueError(f"d0 must have shape (6,), got {d0.shape}")
    if not 1 <= int(degree) <= 6:
        raise ValueError(f"degree must be in 1..6, got {degree}")
    return d0


def oracle_delta_d(d0, degree: int) -> Poly:
    """Taylor polynomial of ``delta_d(qa, r) = Log[Exp(-qa) Exp(d0) Exp(A0 qa + r)] - d0``.

    Parameters
    ----------
    d0 : array_like, shape (6,)
        Reference relative log (rotation angle below pi).
    degree : int
        Total degree in ``z = (qa, r)``, 1..6.

    Returns
    -------
    Poly
        Shape ``(6,)`` on ``basis(12, degree)``; its constant term is zero.
    """
    d0 = _check(d0, degree)
    qa, qb = endpoint_variables(d0, degree)
    Ea = exp_nilpotent(hat(-qa))
    Eb = exp_nilpotent(hat(qb))
    M = matmul(matmul(Ea, lie.exp(d0)), Eb)
    dd = log_pose(M) - d0
    if np.abs(dd.constant_term()).max() > 1e-9:
        raise ValueError(f"d0 = {d0} is not the principal logarithm of Exp(d0) (rotation angle >= pi)")
    dd.coeffs[..., 0] = 0.0  # Log(Exp(d0)) = d0 up to round-off
    return dd


def oracle_sigma(d0, lam: float, degree: int) -> Poly:
    """Taylor polynomial of ``sigma(lam) = Log[Exp(-lam d0) Exp(qa) Exp(lam d)]`` in ``z``.

    Parameters
    ----------
    d0 : array_like, shape (6,)
        Reference relative log (rotation angle below pi).
    lam : float
        Station along the element, usually in ``[0, 1]``.
    degree : int
        Total degree in ``z = (qa, r)``, 1..6.

    Returns
    -------
    Poly
        Shape ``(6,)`` on ``basis(12, degree)``, with ``d = d0 + delta_d(qa, r)`` from
        :func:`oracle_delta_d`.
    """
    d0 = _check(d0, degree)
    lam = float(lam)
    qa, _ = endpoint_variables(d0, degree)
    d = oracle_delta_d(d0, degree) + d0
    Ea = exp_nilpotent(hat(qa))
    El = exp_twist(d * lam)
    M = matmul(matmul(lie.exp(-lam * d0), Ea), El)
    return log_pose(M)
