"""Biot-Savart cores, compiled: the velocity induced by straight vortex segments of
:mod:`pinflex.aero.biot_savart` (which states the law, the core regularization and checks the inputs).

Structure-of-arrays float64 segment data (``A, B (3, S)`` segment starts and ends, m), parallel over
target points (``numba.prange``) with the inner loop over segments vectorized (``fastmath``).
"""

from __future__ import annotations

import numba
import numpy as np

from . import kernel

__all__ = ["normalwash_kernel", "rows_velocity_kernel", "segment_velocity_kernel", "segment_velocity_single_kernel"]

_INV4PI = 1.0 / (4.0 * np.pi)


@numba.njit(cache=True)
def _segment_terms(A, B, core2):
    """Per segment: ``r0 = b - a`` and ``delta^2 |r0|^2``, shape ``(4, S)``."""
    S = A.shape[1]
    E = np.empty((4, S))
    for j in range(S):
        e0, e1, e2 = B[0, j] - A[0, j], B[1, j] - A[1, j], B[2, j] - A[2, j]
        E[0, j], E[1, j], E[2, j] = e0, e1, e2
        E[3, j] = core2 * (e0 * e0 + e1 * e1 + e2 * e2)
    return E


@kernel("f2 f2 f2 f1 f", parallel=True, fastmath=True)
def segment_velocity_kernel(x, A, B, g, core2):
    """Velocity ``(n, 3)`` induced at ``x (n, 3)`` by the segments ``A -> B (3, S)`` of strengths ``g (S,)``
    with the squared core radius ``core2`` (m^2); parallel over the targets."""
    # r0 . (r1/|r1| - r2/|r2|) = r0 . (r1 |r2| - r2 |r1|) / (|r1| |r2|): one division per pair; a point
    # on an end point has r1 = 0 (or r2 = 0), so the numerator vanishes and the guard gives zero
    n, S = x.shape[0], A.shape[1]
    E = _segment_terms(A, B, core2)
    out = np.zeros((n, 3))
    for i in numba.prange(n):
        x0, x1, x2 = x[i, 0], x[i, 1], x[i, 2]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for j in range(S):
            r10, r11, r12 = x0 - A[0, j], x1 - A[1, j], x2 - A[2, j]
            r20, r21, r22 = x0 - B[0, j], x1 - B[1, j], x2 - B[2, j]
            c0 = r11 * r22 - r12 * r21
            c1 = r12 * r20 - r10 * r22
            c2 = r10 * r21 - r11 * r20
            n1 = np.sqrt(r10 * r10 + r11 * r11 + r12 * r12)
            n2 = np.sqrt(r20 * r20 + r21 * r21 + r22 * r22)
            num = E[0, j] * (r10 * n2 - r20 * n1) + E[1, j] * (r11 * n2 - r21 * n1) + E[2, j] * (r12 * n2 - r22 * n1)
            k = g[j] * num / (n1 * n2 * (c0 * c0 + c1 * c1 + c2 * c2 + E[3, j]) + 1e-300)
            s0 += k * c0
            s1 += k * c1
            s2 += k * c2
        out[i, 0], out[i, 1], out[i, 2] = s0 * _INV4PI, s1 * _INV4PI, s2 * _INV4PI
    return out


@numba.njit(cache=True, fastmath=True, inline="always")
def _pair_terms(A, B, e0, e1, e2, e3, g, acc):
    """Add the velocity (times ``4 pi``) of one segment, ``r0 = (e0, e1, e2)``, ``e3 = delta^2 |r0|^2`` and
    strength ``g``, at every target of ``acc (3, m)``, from the targets' offsets and distances to its
    start ``A (4, m)`` (``x - a, |x - a|``) and their distances to its end ``B[3]``.

    With ``r2 = r1 - r0``: ``r1 x r2 = r0 x r1`` and ``r0 . r2 = r0 . r1 - |r0|^2``, so the kernel's
    numerator ``r0 . (r1 |r2| - r2 |r1|)`` is ``(|r2| - |r1|) r0 . r1 + |r1| |r0|^2``. A target on either
    end point (``|r1| |r2| = 0``) gets no velocity from the segment."""
    ee = e0 * e0 + e1 * e1 + e2 * e2
    for t in range(acc.shape[1]):
        r10, r11, r12, n1, n2 = A[0, t], A[1, t], A[2, t], A[3, t], B[3, t]
        c0 = e1 * r12 - e2 * r11
        c1 = e2 * r10 - e0 * r12
        c2 = e0 * r11 - e1 * r10
        er = e0 * r10 + e1 * r11 + e2 * r12
        num = (n2 - n1) * er + n1 * ee
        den = n1 * n2 * (c0 * c0 + c1 * c1 + c2 * c2 + e3)
        k = g * num / den if den > 0.0 else 0.0  # a target on an end point: no velocity
        acc[0, t] += k * c0
        acc[1, t] += k * c1
        acc[2, t] += k * c2


@kernel("f2 f3 f2 f2 i1 i1 f i", parallel=True, fastmath=True)
def rows_velocity_kernel(xT, W, span_g, chord_g, p, q, core2, chunks):
    """Velocity ``(3, n)`` induced at ``xT (3, n)`` by the vortex lines on the rows of nodes ``W (3, R, N)``:
    spanwise segments ``p[s] -> q[s]`` of strengths ``span_g (R, T)``, streamwise ones of strengths
    ``chord_g (R - 1, N)``, squared core radius ``core2`` (m^2), in ``chunks`` blocks of targets."""
    # the targets in ``chunks`` contiguous blocks (one per thread); each block keeps the offsets and
    # distances of its targets to two rows of nodes, so a node's distance is taken once per target
    # (not once per segment end), and the inner loops run over targets (vectorized)
    R1, N = W.shape[1], W.shape[2]
    n = xT.shape[1]
    out = np.zeros((3, n))
    for c in numba.prange(chunks):
        lo, hi = c * n // chunks, (c + 1) * n // chunks
        m = hi - lo
        rows = np.empty((2, N, 4, m))
        acc = np.zeros((3, m))
        for r in range(R1):
            cur = r % 2
            for j in range(N):
                w0, w1, w2 = W[0, r, j], W[1, r, j], W[2, r, j]
                for t in range(m):
                    a0, a1, a2 = xT[0, lo + t] - w0, xT[1, lo + t] - w1, xT[2, lo + t] - w2
                    rows[cur, j, 0, t], rows[cur, j, 1, t], rows[cur, j, 2, t] = a0, a1, a2
                    rows[cur, j, 3, t] = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            for s in range(p.shape[0]):  # the row's spanwise segments p -> q
                e0, e1, e2 = W[0, r, q[s]] - W[0, r, p[s]], W[1, r, q[s]] - W[1, r, p[s]], W[2, r, q[s]] - W[2, r, p[s]]
                e3 = core2 * (e0 * e0 + e1 * e1 + e2 * e2)
                _pair_terms(rows[cur, p[s]], rows[cur, q[s]], e0, e1, e2, e3, span_g[r, s], acc)
            if r > 0:  # the streamwise segments from row r - 1 to row r
                for j in range(N):
                    e0, e1, e2 = W[0, r, j] - W[0, r - 1, j], W[1, r, j] - W[1, r - 1, j], W[2, r, j] - W[2, r - 1, j]
                    e3 = core2 * (e0 * e0 + e1 * e1 + e2 * e2)
                    _pair_terms(rows[1 - cur, j], rows[cur, j], e0, e1, e2, e3, chord_g[r - 1, j], acc)
        for t in range(m):
            out[0, lo + t] = acc[0, t] * _INV4PI
            out[1, lo + t] = acc[1, t] * _INV4PI
            out[2, lo + t] = acc[2, t] * _INV4PI
    return out


@numba.njit(cache=True, parallel=True, fastmath=True)
def segment_velocity_single_kernel(x, A, B, g, core2):
    """:func:`segment_velocity_kernel` in single precision (float32 segments, strengths and ``core2``)."""
    n, S = x.shape[0], A.shape[1]
    out = np.zeros((n, 3))
    one, tiny = np.float32(1.0), np.float32(1e-30)
    for i in numba.prange(n):
        x0, x1, x2 = np.float32(x[i, 0]), np.float32(x[i, 1]), np.float32(x[i, 2])
        s0 = np.float32(0.0)
        s1 = np.float32(0.0)
        s2 = np.float32(0.0)
        for j in range(S):
            r10, r11, r12 = x0 - A[0, j], x1 - A[1, j], x2 - A[2, j]
            r20, r21, r22 = x0 - B[0, j], x1 - B[1, j], x2 - B[2, j]
            c0 = r11 * r22 - r12 * r21
            c1 = r12 * r20 - r10 * r22
            c2 = r10 * r21 - r11 * r20
            i1 = one / np.sqrt(r10 * r10 + r11 * r11 + r12 * r12 + tiny)
            i2 = one / np.sqrt(r20 * r20 + r21 * r21 + r22 * r22 + tiny)
            e0, e1, e2 = B[0, j] - A[0, j], B[1, j] - A[1, j], B[2, j] - A[2, j]
            dot = e0 * (r10 * i1 - r20 * i2) + e1 * (r11 * i1 - r21 * i2) + e2 * (r12 * i1 - r22 * i2)
            k = g[j] * dot / (c0 * c0 + c1 * c1 + c2 * c2 + core2 * (e0 * e0 + e1 * e1 + e2 * e2) + tiny)
            s0 += k * c0
            s1 += k * c1
            s2 += k * c2
        out[i, 0], out[i, 1], out[i, 2] = s0 * _INV4PI, s1 * _INV4PI, s2 * _INV4PI
    return out


@kernel("f2 f2 f2 f2 i2 f2 i f", parallel=True, fastmath=True)
def normalwash_kernel(x, nrm, A, B, owner, sign, n_cols, core2):
    """Influence matrix ``(n, n_cols)``: the normal-wash ``nrm_i . u_j(x_i)`` of each segment ``A -> B (3, S)`` added
    into the columns ``owner[j] (S, k)`` (``-1``: none) with the orientations ``sign (S, k)``."""
    n, S = x.shape[0], A.shape[1]
    E = _segment_terms(A, B, core2)
    out = np.zeros((n, n_cols))
    for i in numba.prange(n):
        x0, x1, x2 = x[i, 0], x[i, 1], x[i, 2]
        m0, m1, m2 = nrm[i, 0] * _INV4PI, nrm[i, 1] * _INV4PI, nrm[i, 2] * _INV4PI
        w = np.empty(S)
        for j in range(S):
            r10, r11, r12 = x0 - A[0, j], x1 - A[1, j], x2 - A[2, j]
            r20, r21, r22 = x0 - B[0, j], x1 - B[1, j], x2 - B[2, j]
            c0 = r11 * r22 - r12 * r21
            c1 = r12 * r20 - r10 * r22
            c2 = r10 * r21 - r11 * r20
            n1 = np.sqrt(r10 * r10 + r11 * r11 + r12 * r12)
            n2 = np.sqrt(r20 * r20 + r21 * r21 + r22 * r22)
            num = E[0, j] * (r10 * n2 - r20 * n1) + E[1, j] * (r11 * n2 - r21 * n1) + E[2, j] * (r12 * n2 - r22 * n1)
            k = num / (n1 * n2 * (c0 * c0 + c1 * c1 + c2 * c2 + E[3, j]) + 1e-300)
            w[j] = k * (c0 * m0 + c1 * m1 + c2 * m2)
        for j in range(S):
            for k in range(owner.shape[1]):
                c = owner[j, k]
                if c >= 0:
                    out[i, c] += sign[j, k] * w[j]
    return out
