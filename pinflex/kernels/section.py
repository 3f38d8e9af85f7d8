"""The exact section maps of an element, compiled: ``d`` (eq:d_exact), ``sigma`` (eq:sigma_exact) and
the operators of eq:sigma_operators, for a flat batch of sections.

:mod:`pinflex.element` checks its inputs and calls :func:`section_kernel` (or
:func:`section_kernel_parallel` from ``PARALLEL_WORK["sections"]`` sections on,
:mod:`pinflex.kernels.threads`); the assembly and the
attachment call them inside their own kernels, and the beam's strain kernel calls
:func:`relative_log_into`. A section that fails writes its status code (a log status of
:mod:`pinflex.kernels.se3`, or :data:`CHART_JUMP`) and a value into ``status``, ``info``;
:func:`pinflex.element.raise_section_failure` raises the error of the first one.
"""

from __future__ import annotations

import numba
import numpy as np

from . import kernel, se3

__all__ = ["CHART_JUMP", "relative_log_into", "section_kernel", "section_kernel_parallel"]

CHART_JUMP = 9
"""Section status: the relative rotation left the principal chart around ``d0`` (info: the rotation of ``d - d0``, rad)."""


@numba.njit(cache=True)
def _mm(A, B, C):
    """``C = A @ B`` for small matrices (scalar kernel)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[k, j]
            C[i, j] = acc


@numba.njit(cache=True)
def _mm_se3(A, B, C):
    """``C = A @ B`` for block upper-triangular 6 x 6 matrices ``[[X, Y], [0, Z]]`` (adjoints, dexp and their
    products): four 3 x 3 products instead of a full 6 x 6 one; ``C`` must not alias ``A`` or ``B``."""
    for i in range(3):
        for j in range(3):
            c11, c12, c22 = 0.0, 0.0, 0.0
            for k in range(3):
                c11 += A[i, k] * B[k, j]
                c12 += A[i, k] * B[k, j + 3] + A[i, k + 3] * B[k + 3, j + 3]
                c22 += A[i + 3, k + 3] * B[k + 3, j + 3]
            C[i, j], C[i, j + 3], C[i + 3, j + 3], C[i + 3, j] = c11, c12, c22, 0.0


@numba.njit(cache=True)
def relative_log_into(d0, qa, qb, out, E0, E1, E2, E3, t):
    """``d = Log(Exp(-q_a) Exp(d0) Exp(q_b))`` of one element into ``out (6,)`` (eq:d_exact, scalar kernel);
    returns ``(status, info)``: a log failure of :func:`pinflex.kernels.se3.log_into`, or ``CHART_JUMP`` with
    the rotation of ``d - d0`` where it leaves the principal chart around ``d0``. ``E0..E3 (4, 4)`` and
    ``t (6,)`` are scratch."""
    for k in range(6):
        t[k] = -qa[k]
    se3.exp_into(t, E0)
    se3.exp_into(d0, E1)
    se3.exp_into(qb, E2)
    _mm(E0, E1, E3)
    _mm(E3, E2, E0)
    code, val = se3.log_into(E0, out, False, 0.0, 1e-10)
    if code != 0:
        return code, val
    j1, j2, j3 = out[3] - d0[3], out[4] - d0[4], out[5] - d0[5]
    jump = np.sqrt(j1 * j1 + j2 * j2 + j3 * j3)
    if jump > np.pi:
        return CHART_JUMP, jump
    return 0, 0.0


@numba.njit(cache=True)
def _same_element(d0, qa, qb, i):
    """Section ``i`` has the reference and end-node coordinates of section ``i - 1`` (bit for bit)."""
    for k in range(6):
        if d0[i, k] != d0[i - 1, k] or qa[i, k] != qa[i - 1, k] or qb[i, k] != qb[i - 1, k]:
            return False
    return True


@kernel("f2 f2 f2 f1 f2 f2 f3 f3 b1 f1 i i")
def section_kernel(d0, qa, qb, lam, d, sig, sig_q, Y, status, info, lo, hi):
    """The exact section maps of eq:d_exact, eq:sigma_exact and eq:sigma_operators for sections ``lo:hi``.

    The element's own terms (``d``, ``Exp(q_a)``, ``dexp_{-q_a}``, ``J_a``, ``J_b``) are computed once
    for a run of consecutive sections of one element (the quadrature points of an element, the
    stations of a surface on it) and reused bit for bit.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (n, 6)
        Reference relative logs and end-node perturbations of each section's element (m, rad).
    lam : ndarray, shape (n,)
        Element coordinates.
    d, sig : ndarray, shape (n, 6)
        Out: ``d`` (eq:d_exact) and ``sigma`` (eq:sigma_exact).
    sig_q : ndarray, shape (n, 6, 12) or (0, 6, 12)
        Out: ``sigma_,q``; an empty array skips it.
    Y : ndarray, shape (n, 6, 12)
        Out: ``Y_sigma`` (eq:sigma_operators).
    status : ndarray of int8, shape (n,)
        Out: 0, or the failure code of a section (a log status of :mod:`pinflex.kernels.se3`,
        :data:`CHART_JUMP`); its outputs are then not written.
    info : ndarray, shape (n,)
        Out: the failure's value (a rotation angle, rad).
    lo, hi : int
        The sections ``lo:hi`` to evaluate.
    """
    S = np.empty((11, 3, 3))
    E0, E1, E2, E3 = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    Eqa = np.empty((4, 4))  # Exp(q_a), per element
    M0, M1, M3 = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))
    M4, M5, M6, M7 = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))
    Dqa, JA, JB = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))  # dexp(-q_a), -J_a, J_b per element
    di, sgi, sqi = np.empty(6), np.empty(6), np.empty((6, 12))
    t = np.empty(6)
    have = False  # the element terms in Eqa, Dqa, JA, JB, di belong to section i - 1
    for i in range(lo, hi):
        li = lam[i]
        if not (have and _same_element(d0, qa, qb, i)):
            have = False
            code, val = relative_log_into(d0[i], qa[i], qb[i], di, E0, E1, E2, E3, t)
            if code != 0:
                status[i], info[i] = code, val
                continue
            for k in range(6):
                t[k] = qa[i, k]
            se3.exp_into(t, Eqa)
            # M0 = dexp_inv(-d), M1 = Ad(Exp(-d)), Dqa = dexp(-q_a), M3 = dexp(-q_b); every factor is block
            # upper-triangular (adjoints and dexp of se(3)), so are the products
            for k in range(6):
                t[k] = -di[k]
            se3.dexp_into(t, M0, True, S)
            se3.exp_into(t, E0)
            se3.adjoint_into(E0, M1)
            for k in range(6):
                t[k] = -qa[i, k]
            se3.dexp_into(t, Dqa, False, S)
            for k in range(6):
                t[k] = -qb[i, k]
            se3.dexp_into(t, M3, False, S)
            _mm_se3(M0, M1, M7)
            _mm_se3(M7, Dqa, JA)  # M0 M1 Dqa = -J_a
            _mm_se3(M0, M3, JB)  # J_b
            have = True
        # sigma = Log(Exp(-lam d0) Exp(q_a) Exp(lam d))
        for k in range(6):
            t[k] = -li * d0[i, k]
        se3.exp_into(t, E0)
        for k in range(6):
            t[k] = li * di[k]
        se3.exp_into(t, E2)
        _mm(E0, Eqa, E3)
        _mm(E3, E2, E0)
        code, val = se3.log_into(E0, sgi, False, 0.0, 1e-10)
        if code != 0:
            status[i], info[i] = code, val
            continue
        # M4 = lam dexp(-lam d), M5 = Ad(Exp(-lam d)), M6 = dexp_inv(-sigma)
        for k in range(6):
            t[k] = -li * di[k]
        se3.dexp_into(t, M4, False, S)
        se3.exp_into(t, E0)
        se3.adjoint_into(E0, M5)
        want_q = sig_q.shape[0] > 0  # an empty sigma_q: the caller needs sigma and Y only
        if want_q:
            for k in range(6):
                t[k] = -sgi[k]
            se3.dexp_into(t, M6, True, S)
        for a in range(6):
            for b in range(6):
                M4[a, b] *= li
        # Y_a = M5 Dqa - M4 (M0 M1 Dqa), Y_b = M4 J_b
        _mm_se3(M5, Dqa, M0)
        _mm_se3(M4, JA, M3)
        _mm_se3(M4, JB, M1)
        for a in range(6):
            for b in range(6):
                M0[a, b] -= M3[a, b]  # Y_a
                Y[i, a, b] = M0[a, b]
                Y[i, a, b + 6] = M1[a, b]
        for a in range(6):
            d[i, a], sig[i, a] = di[a], sgi[a]
        if want_q:  # sigma_q = dexp_inv(-sigma) [Y_a, Y_b]
            _mm_se3(M6, M0, M3)
            _mm_se3(M6, M1, M7)
            for a in range(6):
                for b in range(6):
                    sqi[a, b], sqi[a, b + 6] = M3[a, b], M7[a, b]
            for a in range(6):
                for b in range(12):
                    sig_q[i, a, b] = sqi[a, b]


@kernel("f2 f2 f2 f1 f2 f2 f3 f3 b1 f1 i", parallel=True)
def section_kernel_parallel(d0, qa, qb, lam, d, sig, sig_q, Y, status, info, chunks):
    """:func:`section_kernel` on ``chunks`` contiguous chunks of the sections (one per thread)."""
    n = lam.shape[0]
    for c in numba.prange(chunks):
        section_kernel(d0, qa, qb, lam, d, sig, sig_q, Y, status, info, c * n // chunks, (c + 1) * n // chunks)
