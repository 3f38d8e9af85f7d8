"""SE(3) and se(3) toolkit, batched over leading axes.

Conventions (stated once, asserted in ``tests/test_lie.py``; see docs/design.md section 1):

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

The algebra of one twist or pose is compiled once, in :mod:`pinflex.kernels.se3` (``exp_into``,
``log_into``, ``dexp_into``, ...); this module batches it over leading axes and checks the inputs.
"""

from __future__ import annotations

from math import factorial
from typing import Callable, TypeVar

import numpy as np

from . import kernels
from .errors import InputError, NumericalFailure
from .kernels import se3
from .kernels.se3 import adjoint_inverse_into, bernoulli_numbers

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

LOADED_KERNELS = kernels.LOADED_KERNELS  # the loaded kernels of every layer (pinflex.kernels.LOADED_KERNELS)
_BERNOULLI = se3.BERNOULLI


class LogBranchError(NumericalFailure, ValueError):
    """Raised where the principal logarithm of a rotation is not unique (angle at pi)."""


class NotRigidTransformError(InputError):
    """Raised where an input that must be a rigid transform is not one."""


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


@kernels.kernel("f2 f3")
def _exp_kernel(x, out):
    for i in range(x.shape[0]):
        se3.exp_into(x[i], out[i])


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


@kernels.kernel("f3 f2 ? f f b1 f1")
def _log_kernel(H, out, check, tol, branch_tol, status, info):
    for i in range(H.shape[0]):
        status[i], info[i] = se3.log_into(H[i], out[i], check, tol, branch_tol)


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
        if code == se3.LOG_NONFINITE:
            raise NotRigidTransformError(f"pose at flat batch index {i} contains non-finite entries")
        if code == se3.LOG_NOT_RIGID:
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


@kernels.kernel("f2 f3 ?")
def _dexp_kernel(x, out, inverse):
    S = np.empty((11, 3, 3))
    for i in range(x.shape[0]):
        se3.dexp_into(x[i], out[i], inverse, S)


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
