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

The compiled cores (:mod:`pinflex.kernels.biot_savart`) take structure-of-arrays float64 segment
data and run in parallel over targets (``numba.prange``), with the inner loop over segments
vectorized; this module checks the inputs and lays them out.
"""

from __future__ import annotations

import numpy as np

from ..kernels.biot_savart import (
    normalwash_kernel,
    rows_velocity_kernel,
    segment_velocity_kernel,
    segment_velocity_single_kernel,
)
from ..kernels.threads import kernel_region

__all__ = ["segment_velocity", "segment_normalwash_matrix", "rows_velocity"]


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
    with kernel_region("segment_velocity", len(x) * len(g)):
        if single:
            f = np.float32
            return segment_velocity_single_kernel(x, A.astype(f), B.astype(f), g.astype(f), f(float(core) ** 2))
        return segment_velocity_kernel(x, A, B, g, float(core) ** 2)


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
    with kernel_region("rows_velocity", len(x) * (sg.size + cg.size)) as n:
        return rows_velocity_kernel(
            np.ascontiguousarray(x.T), np.ascontiguousarray(W.transpose(2, 0, 1)), sg, cg,
            np.array(ends[:, 0], dtype=np.int64), np.array(ends[:, 1], dtype=np.int64), float(core) ** 2, min(n, len(x)),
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
    with kernel_region("normalwash", len(x) * A.shape[1]):
        return normalwash_kernel(x, nrm, A, B, own, sg, int(n_columns), float(core) ** 2)
