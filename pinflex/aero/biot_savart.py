"""Induced velocity of straight vortex segments (Biot-Savart), compiled and parallel over target points.

A segment from ``a`` to ``b`` with circulation ``Gamma`` (positive by the right-hand rule about
``b - a``) induces at ``x``, with ``r1 = x - a``, ``r2 = x - b``, ``r0 = b - a``,

    ``u = Gamma / (4 pi) (r1 x r2) [r0 . (r1/|r1| - r2/|r2|)] / (|r1 x r2|^2 + delta^2 |r0|^2)``

(Katz and Plotkin, eq. 10.115). Regularization: since ``|r1 x r2| = |r0| h`` with ``h`` the distance
from the segment's line, the extra term makes the denominator ``|r0|^2 (h^2 + delta^2)``: a
finite core of radius ``delta`` (m) in which the velocity falls linearly to zero on the line
instead of diverging (Rankine-like); outside a few ``delta`` it is the exact Biot-Savart law. A
point on an end point gets no velocity from that segment. The lattice chooses ``delta``
(:class:`pinflex.aero.lattice.LatticeOptions`).

Kernels take structure-of-arrays float64 segment data and run in parallel over targets
(``numba.prange``), with the inner loop over segments vectorized.
"""

from __future__ import annotations

import numba
import numpy as np

from .. import lie

__all__ = ["segment_velocity", "segment_normalwash_matrix", "rows_velocity"]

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


@numba.njit(cache=True, parallel=True, fastmath=True)
def _velocity(x, A, B, g, core2):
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


@numba.njit(cache=True, parallel=True, fastmath=True)
def _rows_velocity(xT, W, span_g, chord_g, p, q, core2, chunks):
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
def _velocity_single(x, A, B, g, core2):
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


@numba.njit(cache=True, parallel=True, fastmath=True)
def _normalwash(x, nrm, A, B, owner, sign, n_cols, core2):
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


def _as3(name: str, arr) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name}[{bad}] is not finite: {arr[bad]}")
    return arr


def _segments(seg_start, seg_end):
    a, b = _as3("segment starts", seg_start), _as3("segment ends", seg_end)
    if a.shape != b.shape:
        raise ValueError(f"segment starts {a.shape} and ends {b.shape} differ in shape")
    return np.ascontiguousarray(a.T), np.ascontiguousarray(b.T)


def segment_velocity(points, seg_start, seg_end, gamma, core: float, *, single: bool = False) -> np.ndarray:
    """Velocity induced at ``points (P, 3)`` by segments ``seg_start -> seg_end (S, 3)`` of strengths ``gamma (S,)``.

    Parameters
    ----------
    core : float
        Core radius ``delta`` (m).
    single : bool
        Evaluate in single precision (about three times faster; relative error about 1e-6, 1e-5
        next to a segment): meant for free-wake convection, where the explicit step's own error
        is far larger. Boundary conditions and pressures use double precision.

    Returns
    -------
    ndarray, shape (P, 3)
        Induced velocity (m/s for ``gamma`` in m^2/s).
    """
    x = np.ascontiguousarray(_as3("points", points))
    A, B = _segments(seg_start, seg_end)
    g = np.ascontiguousarray(gamma, dtype=np.float64)
    if g.shape != (A.shape[1],):
        raise ValueError(f"{A.shape[1]} segments need one strength each, got shape {g.shape}")
    if not np.isfinite(g).all():
        raise ValueError(f"segment strength {int(np.flatnonzero(~np.isfinite(g))[0])} is not finite")
    if single:
        f = np.float32
        return _velocity_single(x, A.astype(f), B.astype(f), g.astype(f), f(float(core) ** 2))
    return _velocity(x, A, B, g, float(core) ** 2)


def rows_velocity(points, nodes, span_gamma, chord_gamma, span_ends, core: float) -> np.ndarray:
    """Velocity induced at ``points (P, 3)`` by vortex lines on rows of nodes (a wake's structured lattice).

    Row ``r`` of ``nodes (R, N, 3)`` carries the spanwise segments ``nodes[r, a_s] -> nodes[r, b_s]``
    with ``(a_s, b_s) = span_ends[s]`` and strengths ``span_gamma[r, s]``; the streamwise segments
    ``nodes[r, j] -> nodes[r + 1, j]`` carry ``chord_gamma[r, j]``. The result is that of
    :func:`segment_velocity` on these ``R T + (R - 1) N`` segments to round-off; each node's
    distance to a point is taken once (not once per segment end), about 1.6 times faster on one
    thread.

    Parameters
    ----------
    points : ndarray, shape (P, 3)
    nodes : ndarray, shape (R, N, 3)
    span_gamma : ndarray, shape (R, T)
    chord_gamma : ndarray, shape (R - 1, N)
    span_ends : ndarray of int, shape (T, 2)
        Node indices ``0 <= a_s, b_s < N`` of each spanwise segment.
    core : float
        Core radius ``delta`` (m).

    Returns
    -------
    ndarray, shape (P, 3)
        Induced velocity (m/s for strengths in m^2/s).
    """
    x = _as3("points", points)
    W = np.asarray(nodes, dtype=np.float64)
    ends = np.asarray(span_ends)
    if W.ndim != 3 or W.shape[2] != 3 or W.shape[0] < 1:
        raise ValueError(f"nodes must have shape (R, N, 3) with R >= 1, got {W.shape}")
    R, N = W.shape[:2]
    if ends.ndim != 2 or ends.shape[1] != 2 or not np.issubdtype(ends.dtype, np.integer):
        raise ValueError(f"span_ends must be integer node pairs of shape (T, 2), got {ends.dtype} {ends.shape}")
    if ends.size and (ends.min() < 0 or ends.max() >= N):
        raise ValueError(f"span_ends index {int(ends.min() if ends.min() < 0 else ends.max())} is outside 0..{N - 1}")
    sg = np.require(span_gamma, np.float64, ("C", "W"))
    cg = np.require(chord_gamma, np.float64, ("C", "W"))
    if sg.shape != (R, len(ends)) or cg.shape != (R - 1, N):
        raise ValueError(
            f"{R} rows of {N} nodes need span_gamma ({R}, {len(ends)}) and chord_gamma ({R - 1}, {N}), "
            f"got {sg.shape} and {cg.shape}"
        )
    for name, arr in (("nodes", W.reshape(-1, 3)), ("span_gamma", sg.reshape(-1)), ("chord_gamma", cg.reshape(-1))):
        if not np.isfinite(arr).all():
            raise ValueError(
                f"{name} (flat index {int(np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(1))[0])}) is not finite"
            )
    if len(x) == 0:
        return np.zeros((0, 3))
    return _rows_velocity(
        np.ascontiguousarray(x.T), np.ascontiguousarray(W.transpose(2, 0, 1)), sg, cg,
        np.array(ends[:, 0], dtype=np.int64), np.array(ends[:, 1], dtype=np.int64),
        float(core) ** 2, min(numba.get_num_threads(), len(x)),
    ).T  # fmt: skip


def segment_normalwash_matrix(
    points, normals, seg_start, seg_end, owner, sign, n_columns: int, core: float
) -> np.ndarray:
    """Influence matrix ``A[i, c] = sum_j sign[j, k] n_i . u_j(x_i)`` over the segments ``j`` owned by column ``c``.

    A segment shared by two vortex rings enters both columns with its orientation in each, so every
    segment is evaluated once per target (eq:AIC).

    Parameters
    ----------
    points, normals : ndarray, shape (P, 3)
    seg_start, seg_end : ndarray, shape (S, 3)
    owner : ndarray of int, shape (S, k)
        Columns (rings) that own each segment, ``-1`` for none.
    sign : ndarray, shape (S, k)
        Orientation of the segment in each owning ring (+1 or -1).
    n_columns : int
    core : float
        Core radius ``delta`` (m).

    Returns
    -------
    ndarray, shape (P, n_columns)
    """
    x, nrm = np.ascontiguousarray(_as3("points", points)), np.ascontiguousarray(_as3("normals", normals))
    A, B = _segments(seg_start, seg_end)
    own = np.ascontiguousarray(owner, dtype=np.int64)
    sg = np.ascontiguousarray(sign, dtype=np.float64)
    if own.shape[0] != A.shape[1] or own.shape != sg.shape or nrm.shape != x.shape:
        raise ValueError("owner, sign, segments and points/normals must have matching shapes")
    if own.size and own.max() >= n_columns:
        raise ValueError(f"segment owner {own.max()} out of range for {n_columns} columns")
    return _normalwash(x, nrm, A, B, own, sg, int(n_columns), float(core) ** 2)


# the compiled kernels load with the module (pinflex.lie.load_kernel)
lie.load_kernel(_normalwash, "f2 f2 f2 f2 i2 f2 i f")
lie.load_kernel(_velocity, "f2 f2 f2 f1 f")
lie.load_kernel(_rows_velocity, "f2 f3 f2 f2 i1 i1 f i")
