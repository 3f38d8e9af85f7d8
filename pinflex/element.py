"""Element-local SE(3) coordinates: the exact relative log ``d`` and the section coordinate ``sigma``.

Paper Section 3 and Appendix B. An element has reference endpoint poses ``G_a^0, G_b^0`` and
endpoint perturbations ``q_a, q_b`` (right perturbations, ``G = G^0 Exp(q^)``, eq:endpoint_poses).

Exact maps (batched over leading axes):

* :func:`reference_relative_log` -- ``d0 = Log((G_a^0)^-1 G_b^0)`` (eq:d0)
* :func:`relative_log` -- ``d = Log[Exp(-q_a) Exp(d0) Exp(q_b)]`` (eq:d_exact), with Jacobians
* :func:`chart_matrix`, :func:`endpoints_from_chart` -- ``q_b = A0 q_a + r`` (eq:endpoint_relative_chart)
* :func:`element_strain`, :func:`element_potential` (eq:element_potential) with
  :func:`average_section_stiffness` (eq:average_section_stiffness)
* :func:`section_coordinate` -- ``sigma = Log[Exp(-lam d0) Exp(q_a) Exp(lam d)]`` (eq:sigma_exact), its
  rate ``sigma_,lam`` and Jacobian, and the operators ``E_sigma, D_sigma, Y_sigma`` (eq:sigma_operators)

Finite-order cards (eq:finite_cards): :class:`ElementCard` holds ``d^[N]`` and builds ``sigma^[N]``
by the reference-anchored construction of the paper, as truncated polynomial maps in
``z_e = (q_a, r)`` (12 variables, ``q_a`` first). "Degree" is always total degree in the
endpoint perturbations, never in ``d0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from math import factorial
from typing import Callable

import numpy as np
from numpy.polynomial import chebyshev as _cheb

from . import lie
from .kernels import section
from .kernels.threads import kernel_region
from .poly import Poly, basis, bilinear

__all__ = [
    "reference_relative_log",
    "relative_log",
    "relative_log_increment",
    "relative_log_jacobians",
    "chart_matrix",
    "chart_jacobian",
    "endpoints_from_chart",
    "chart_from_endpoints",
    "average_section_stiffness",
    "element_strain",
    "element_potential",
    "element_potential_gradient",
    "section_coordinate",
    "section_coordinate_rate",
    "section_coordinate_jacobian",
    "section_state",
    "section_batch",
    "raise_section_failure",
    "section_operators",
    "se3_structure_constants",
    "poly_bracket",
    "anchored_increment_series",
    "magnus_terms",
    "ElementCard",
    "build_card",
    "MAX_CARD_DEGREE",
]

MAX_CARD_DEGREE = 6


# --------------------------------------------------------------------------------------------
# exact relative log
# --------------------------------------------------------------------------------------------


def reference_relative_log(Ga0: np.ndarray, Gb0: np.ndarray) -> np.ndarray:
    """Finite reference relative log ``d0 = Log((G_a^0)^-1 G_b^0)^v`` (eq:d0).

    Parameters
    ----------
    Ga0, Gb0 : ndarray, shape (..., 4, 4)
        Reference endpoint section poses (m for translations).

    Returns
    -------
    ndarray, shape (..., 6)
    """
    return lie.log(lie.inverse(Ga0) @ np.asarray(Gb0, dtype=float))


def _reference(d0) -> np.ndarray:
    """``d0`` as a float array ``(..., 6)`` inside the principal log chart, or a clear error."""
    d0 = lie.as_twists(d0, "reference relative log d0")
    angle = np.linalg.norm(d0[..., 3:], axis=-1)
    if np.any(angle >= np.pi):
        raise lie.LogBranchError(
            f"reference relative log d0 has rotation angle {np.max(angle):.6f} rad >= pi: "
            "outside the principal log chart of eq:d0"
        )
    return d0


def relative_log(d0: np.ndarray, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Exact current relative log ``d = Log[Exp(-q_a) Exp(d0) Exp(q_b)]^v`` (eq:d_exact).

    The principal branch is the chart around ``d0`` (paper App. B, chart validity): where the
    perturbed relative rotation leaves it (``d`` jumps by about 2 pi from ``d0``) a
    :class:`pinflex.lie.LogBranchError` is raised instead of returning the wrapped value.

    Parameters
    ----------
    d0 : ndarray, shape (..., 6)
        Reference relative log (eq:d0), rotation angle below pi (m, rad).
    qa, qb : ndarray, shape (..., 6)
        Endpoint perturbations (broadcasting with ``d0``).

    Returns
    -------
    ndarray, shape (..., 6)
        ``d``; ``delta d = d - d0`` (:func:`relative_log_increment`).
    """
    d0 = _reference(d0)
    d = lie.log(lie.exp(-lie.as_twists(qa, "endpoint perturbation q_a")) @ lie.exp(d0) @ lie.exp(qb))
    jump = np.linalg.norm(d[..., 3:] - d0[..., 3:], axis=-1)
    if np.any(jump > np.pi):
        raise lie.LogBranchError(
            f"the relative rotation left the principal log chart around d0 (rotation of d - d0 reaches "
            f"{np.max(jump):.4f} rad): the endpoint perturbation is too large for this reference element"
        )
    return d


def relative_log_increment(d0: np.ndarray, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """``delta d = d(q_a, q_b) - d0`` (eq:d_exact), the relative deformation; shape ``(..., 6)``.

    Zero for rigid motions of the element (``q_b = A0 q_a``, eq:adjoint_identity_d).
    """
    return relative_log(d0, qa, qb) - np.asarray(d0, dtype=float)


def relative_log_jacobians(d0, qa, qb) -> tuple[np.ndarray, np.ndarray]:
    """Partial derivatives ``(dd/dq_a, dd/dq_b)`` of :func:`relative_log`.

    With the right Jacobian ``J_r(x) = dexp_{-x}``: ``dd/dq_b = J_r(d)^-1 J_r(q_b)`` and
    ``dd/dq_a = -J_r(d)^-1 Ad(Exp(-d)) J_r(q_a)``. Right-multiply the concatenation by
    :func:`chart_jacobian` for derivatives in the chart ``(q_a, r)``.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)

    Returns
    -------
    (ndarray, ndarray), each shape (..., 6, 6)
    """
    qa = lie.as_twists(qa, "endpoint perturbation q_a")
    qb = lie.as_twists(qb, "endpoint perturbation q_b")
    return _relative_log_jacobians_at(relative_log(d0, qa, qb), qa, qb)


def _relative_log_jacobians_at(d, qa, qb):
    Jd_inv = lie.dexp_inv(-d)
    return -Jd_inv @ lie.Ad(lie.exp(-d)) @ lie.dexp(-qa), Jd_inv @ lie.dexp(-qb)


# --------------------------------------------------------------------------------------------
# endpoint-relative chart
# --------------------------------------------------------------------------------------------


def chart_matrix(d0: np.ndarray) -> np.ndarray:
    """``A0 = Ad(Exp(-d0))`` of the endpoint-relative chart (eq:endpoint_relative_chart).

    ``q_b = A0 q_a`` is the rigid motion of the element that moves end ``a`` by ``q_a``.

    Parameters
    ----------
    d0 : ndarray, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    return lie.Ad(lie.exp(-lie.as_twists(d0, "reference relative log d0")))


def endpoints_from_chart(d0, qa, r) -> np.ndarray:
    """``q_b = A0 q_a + r`` (eq:endpoint_relative_chart).

    Parameters
    ----------
    d0, qa, r : ndarray, shape (..., 6)
        Reference relative log, end-``a`` perturbation and relative increment ``r``.

    Returns
    -------
    ndarray, shape (..., 6)
        End-``b`` perturbation ``q_b``.
    """
    return np.einsum("...ij,...j->...i", chart_matrix(d0), lie.as_twists(qa, "q_a")) + lie.as_twists(r, "r")


def chart_from_endpoints(d0, qa, qb) -> np.ndarray:
    """``r = q_b - A0 q_a`` (eq:endpoint_relative_chart), the inverse of :func:`endpoints_from_chart`.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 6)
    """
    return lie.as_twists(qb, "q_b") - np.einsum("...ij,...j->...i", chart_matrix(d0), lie.as_twists(qa, "q_a"))


def chart_jacobian(d0) -> np.ndarray:
    """``d(q_a, q_b)/d(q_a, r) = [[I, 0], [A0, I]]`` ``(..., 12, 12)``.

    Right-multiply an endpoint Jacobian ``(..., m, 12)`` by it to get the chart Jacobian.
    """
    A0 = chart_matrix(d0)
    out = np.zeros(A0.shape[:-2] + (12, 12))
    out[..., :6, :6] = np.eye(6)
    out[..., 6:, 6:] = np.eye(6)
    out[..., 6:, :6] = A0
    return out


# --------------------------------------------------------------------------------------------
# strain and potential
# --------------------------------------------------------------------------------------------


def average_section_stiffness(
    stiffness: Callable[[np.ndarray], np.ndarray] | np.ndarray, s_a: float, s_b: float, *, n_gauss: int = 8
) -> np.ndarray:
    """Element-average sectional constitutive matrix (eq:average_section_stiffness).

    ``K_bar = 1/L_e int_{s_a}^{s_b} K(s) ds`` by ``n_gauss``-point Gauss-Legendre quadrature.

    Parameters
    ----------
    stiffness : callable ``s (n,) -> (n, 6, 6)`` or constant array ``(6, 6)``
        Sectional stiffness ``K(s)`` (N, N m^2 units by block) in the section frame.
    s_a, s_b : float
        Element end coordinates along the beam (m), ``s_b > s_a``.

    Returns
    -------
    ndarray, shape (6, 6)
    """
    if not s_b > s_a:
        raise ValueError(f"element must have s_b > s_a, got s_a={s_a}, s_b={s_b}")
    if not callable(stiffness):
        K = np.asarray(stiffness, dtype=float)
        if K.shape != (6, 6):
            raise ValueError(f"section stiffness must be 6x6, got shape {K.shape}")
        if not np.isfinite(K).all():
            raise ValueError(f"section stiffness has non-finite entries: {K}")
        return K.copy()
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    s = 0.5 * (s_a + s_b) + 0.5 * (s_b - s_a) * x
    K = np.asarray(stiffness(s), dtype=float)
    if K.shape != (n_gauss, 6, 6):
        raise ValueError(f"stiffness(s) must return shape ({n_gauss}, 6, 6), got {K.shape}")
    if not np.isfinite(K).all():
        bad = s[~np.isfinite(K).all(axis=(1, 2))]
        raise ValueError(f"section stiffness is not finite at s = {bad} (m)")
    return 0.5 * np.einsum("i,ijk->jk", w, K)


def _length(length) -> np.ndarray:
    L = np.asarray(length, dtype=float)
    if not np.isfinite(L).all() or np.any(L <= 0):
        raise ValueError(f"element length L_e must be positive and finite (m), got {length}")
    return L


def element_strain(d0, d, length) -> np.ndarray:
    """Element strain increment ``eps_e = (d - d0) / L_e`` (eq:element_potential).

    Parameters
    ----------
    d0, d : ndarray, shape (..., 6)
    length : float or ndarray, shape (...)
        Element length ``L_e`` (m).

    Returns
    -------
    ndarray, shape (..., 6)
        Constant left-trivialized strain increment on the element (1/m for curvatures).
    """
    return (np.asarray(d) - np.asarray(d0)) / _length(length)[..., None]


def element_potential(d0, qa, qb, K_bar, length) -> np.ndarray:
    """Element strain energy ``U_e = 1/(2 L_e) dd^T K_bar dd`` (eq:element_potential), in J.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)
    K_bar : ndarray, shape (..., 6, 6)
        Averaged section stiffness (eq:average_section_stiffness).
    length : float or ndarray (...,)
        Element length ``L_e`` (m).
    """
    L = _length(length)
    dd = relative_log_increment(d0, qa, qb)
    return 0.5 * np.einsum("...i,...ij,...j->...", dd, K_bar, dd) / L


def element_potential_gradient(d0, qa, qb, K_bar, length) -> np.ndarray:
    """Gradient of :func:`element_potential` with respect to ``(q_a, q_b)`` (J per unit coordinate).

    ``dU_e/dq = (1/L_e) [dd/dq_a, dd/dq_b]^T K_bar dd`` with :func:`relative_log_jacobians`.

    Returns
    -------
    ndarray, shape (..., 12)
    """
    L = _length(length)
    dd = relative_log_increment(d0, qa, qb)
    Ja, Jb = relative_log_jacobians(d0, qa, qb)
    f = np.einsum("...ij,...j->...i", K_bar, dd) / L[..., None]
    return np.concatenate([np.einsum("...ji,...j->...i", Ja, f), np.einsum("...ji,...j->...i", Jb, f)], axis=-1)


# --------------------------------------------------------------------------------------------
# exact section coordinate
# --------------------------------------------------------------------------------------------


def _section_inputs(d0, qa, qb, lam):
    """``(d0, q_a, q_b, lam, leading shape)`` of a batch of sections, checked (finite, chart, broadcast)."""
    d0 = _reference(d0)
    qa = lie.as_twists(qa, "endpoint perturbation q_a")
    qb = lie.as_twists(qb, "endpoint perturbation q_b")
    lam = np.asarray(lam, dtype=float)
    try:
        lead = np.broadcast_shapes(lam.shape, d0.shape[:-1], qa.shape[:-1], qb.shape[:-1])
    except ValueError:
        raise ValueError(
            f"element coordinate lam {lam.shape} does not broadcast with d0 {d0.shape}, "
            f"q_a {qa.shape}, q_b {qb.shape} (lam has the shape of the leading axes)"
        ) from None
    if not np.isfinite(lam).all():
        raise ValueError(f"element coordinate lam must be finite, got {lam}")
    return d0, qa, qb, lam, lead


def _section_state(d0, qa, qb, lam):
    """``(lam[..., None], q_a, d, sigma)`` of eq:sigma_exact with broadcast shapes checked."""
    d0, qa, qb, lam, _ = _section_inputs(d0, qa, qb, lam)
    lam = lam[..., None]
    d = relative_log(d0, qa, qb)
    sigma = lie.log(lie.exp(-lam * d0) @ lie.exp(qa) @ lie.exp(lam * d))
    return lam, qa, d, sigma


def section_coordinate(d0, qa, qb, lam) -> np.ndarray:
    """Exact section coordinate ``sigma = Log[Exp(-lam d0) Exp(q_a) Exp(lam d)]`` (eq:sigma_exact).

    ``G_e(lam) = G_e^0(lam) Exp(sigma^)`` with ``G_e^0(lam) = G_a^0 Exp(lam d0)``
    (eq:reference_interp, eq:current_interp); ``sigma(0) = q_a``, ``sigma(1) = q_b``.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)
    lam : float or ndarray, shape (...)
        Element coordinate ``(s - s_a)/L_e``, usually in ``[0, 1]``.

    Returns
    -------
    ndarray, shape (..., 6)
    """
    return section_state(d0, qa, qb, lam)[1]


def section_coordinate_rate(d0, qa, qb, lam) -> np.ndarray:
    """``sigma_,lam = J_r(sigma)^-1 (d - Ad(Exp(-lam d)) Ad(Exp(-q_a)) d0)`` (eq:sigma_operators).

    ``sigma_,s = sigma_,lam / L_e`` is the section interpolation derivative along the beam.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)
    lam : float or ndarray, shape (...)

    Returns
    -------
    ndarray, shape (..., 6)
    """
    lam, qa, d, sigma = _section_state(d0, qa, qb, lam)
    transport = lie.Ad(lie.exp(-lam * d)) @ lie.Ad(lie.exp(-qa))
    body = d - np.einsum("...ij,...j->...i", transport, np.broadcast_to(d0, d.shape))
    return np.einsum("...ij,...j->...i", lie.dexp_inv(-sigma), body)


def section_coordinate_jacobian(d0, qa, qb, lam) -> tuple[np.ndarray, np.ndarray]:
    """``(sigma_,q, Y_sigma)`` with respect to ``q = (q_a, q_b)`` (eq:sigma_operators).

    ``Y_sigma = D_sigma sigma_,q`` maps endpoint rates to the section body twist relative to the
    reference interpolation: ``Y_sigma dq = Ad(Exp(-lam d)) J_r(q_a) dq_a + lam J_r(lam d) dd``
    with ``J_r(x) = dexp_{-x}``; ``Y_sigma(lam=0) = [J_r(q_a), 0]``, ``Y_sigma(lam=1) = [0, J_r(q_b)]``.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)
    lam : float or ndarray, shape (...)

    Returns
    -------
    (ndarray, ndarray), each shape (..., 6, 12)
    """
    _, sigma, sigma_q, Y = section_state(d0, qa, qb, lam)
    return sigma_q, Y


def section_state(d0, qa, qb, lam) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(d, sigma, sigma_,q, Y_sigma)`` of a batch of sections in one compiled pass (eq:d_exact,
    eq:sigma_exact, eq:sigma_operators): what :func:`relative_log`, :func:`section_coordinate` and
    :func:`section_coordinate_jacobian` return, with the shared terms evaluated once per section.

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (..., 6)
    lam : float or ndarray, shape (...)

    Returns
    -------
    d, sigma : ndarray, shape (..., 6)
    sigma_q, Y : ndarray, shape (..., 6, 12)

    Raises
    ------
    pinflex.lie.LogBranchError
        Where ``d`` leaves the principal chart around ``d0`` or a log meets the angle pi.
    """
    d0, qa, qb, lam, lead = _section_inputs(d0, qa, qb, lam)
    flat = [np.ascontiguousarray(np.broadcast_to(a_, lead + (6,)).reshape(-1, 6)) for a_ in (d0, qa, qb)]
    lam_f = np.ascontiguousarray(np.broadcast_to(lam, lead).reshape(-1))
    d, sig, sig_q, Y = section_batch(*flat, lam_f)
    return d.reshape(lead + (6,)), sig.reshape(lead + (6,)), sig_q.reshape(lead + (6, 12)), Y.reshape(lead + (6, 12))


def section_batch(d0, qa, qb, lam, *, sigma_q: bool = True):
    """:func:`section_state` of a flat batch whose inputs are already checked (the assembly's and the
    attachment's section batches: references of a built beam, finite nodal coordinates).

    Parameters
    ----------
    d0, qa, qb : ndarray, shape (n, 6)
    lam : ndarray, shape (n,)
    sigma_q : bool
        Also compute ``sigma_q``; without it the third output is an empty ``(0, 6, 12)`` array.

    Returns
    -------
    d, sigma (n, 6) and sigma_q, Y (n, 6, 12), as :func:`section_state`.
    """
    # one array type for the kernels (C-contiguous, writable float64): one compiled signature each
    flat = tuple(np.require(a_, np.float64, ("C", "W")) for a_ in (d0, qa, qb))
    lam_f = np.require(lam, np.float64, ("C", "W"))
    n = lam_f.shape[0]
    d, sig = np.empty((n, 6)), np.empty((n, 6))
    sig_q, Y = np.empty((n if sigma_q else 0, 6, 12)), np.empty((n, 6, 12))
    status, info = np.zeros(n, dtype=np.int8), np.zeros(n)
    with kernel_region("sections", n) as threads:
        if min(threads, n) > 1:
            section.section_kernel_parallel(*flat, lam_f, d, sig, sig_q, Y, status, info, min(threads, n))
        else:
            section.section_kernel(*flat, lam_f, d, sig, sig_q, Y, status, info, 0, n)
    if status.any():
        raise_section_failure(status, info)
    return d, sig, sig_q, Y


def raise_section_failure(status: np.ndarray, info: np.ndarray) -> None:
    """Raise the error of the first failed section of a compiled section batch.

    Parameters
    ----------
    status : ndarray of int8, shape (n,)
        The section kernels' status codes (:func:`pinflex.kernels.section.section_kernel`): 0 for
        a section evaluated, :data:`pinflex.kernels.section.CHART_JUMP` or a log status otherwise.
    info : ndarray, shape (n,)
        The failure's value: the rotation of ``d - d0`` or the rotation angle of the log (rad).

    Raises
    ------
    pinflex.lie.LogBranchError
        Always (with the flat batch index of the first failed section); call it where ``status.any()``.
    """
    i = int(np.argmax(status != 0))
    if status[i] == section.CHART_JUMP:
        raise lie.LogBranchError(
            f"the relative rotation left the principal log chart around d0 (rotation of d - d0 reaches "
            f"{info[i]:.4f} rad at flat batch index {i}): the endpoint perturbation is too large for this "
            "reference element"
        )
    raise lie.LogBranchError(
        f"rotation angle {info[i]:.15f} rad at flat batch index {i} is within 1e-10 of pi: "
        "the principal logarithm is not unique there"
    )


def section_operators(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(E_sigma, D_sigma) = (Ad(Exp(-sigma)), dexp_{-sigma})`` (eq:sigma_operators).

    ``E_sigma`` transports twists of the reference interpolation frame into the current section
    frame; ``D_sigma`` is the right Jacobian of ``Exp`` at ``sigma``.

    Parameters
    ----------
    sigma : ndarray, shape (..., 6)

    Returns
    -------
    (ndarray, ndarray), each shape (..., 6, 6)
    """
    sigma = lie.as_twists(sigma, "section coordinate sigma")
    return lie.Ad(lie.exp(-sigma)), lie.dexp(-sigma)


# --------------------------------------------------------------------------------------------
# polynomial Lie algebra
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=None)
def se3_structure_constants() -> np.ndarray:
    """``f[c, a, b]`` with ``[x, y]_c = f[c, a, b] x_a y_b`` for :func:`pinflex.lie.bracket`."""
    E = np.eye(6)
    f = lie.bracket(E[:, None, :], E[None, :, :])  # (a, b, c)
    out = np.ascontiguousarray(np.moveaxis(f, -1, 0))
    out.setflags(write=False)
    return out


def poly_bracket(x: Poly, y: Poly) -> Poly:
    """se(3) bracket of polynomial twists (value shapes ``(..., 6)``, broadcasting)."""
    return bilinear(x, y, se3_structure_constants())


# --------------------------------------------------------------------------------------------
# reference-anchored construction
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=None)
def _chebyshev_nodes(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev-Lobatto nodes on [0, 1] and the spectral matrix of ``f -> int_0^t f``."""
    j = np.arange(m + 1)
    x = -np.cos(np.pi * j / m)  # ascending in [-1, 1]
    t = 0.5 * (x + 1.0)
    V = _cheb.chebvander(x, m)  # values = V @ coeffs
    eye = np.eye(m + 1)
    Vint = np.stack([_cheb.chebval(x, _cheb.chebint(eye[k], lbnd=-1.0)) for k in range(m + 1)], axis=1)
    Q = 0.5 * Vint @ np.linalg.inv(V)  # dt = dx / 2
    t.setflags(write=False)
    Q.setflags(write=False)
    return t, Q


def magnus_terms(anchor: np.ndarray, degree: int, *, nodes: int | None = None) -> list[Poly]:
    """Interaction-picture Magnus terms ``Omega_1 .. Omega_degree`` of ``chi_R(a, e)`` in ``e``.

    ``chi_R(a, e) = Log[Exp(-a) Exp(a + e)] = sum_k Omega_k`` (eq:chiR) where ``Y(t) =
    Exp(-t a) Exp(t (a + e))`` solves ``Y' = b_I(t) Y`` with the interaction field
    ``b_I(t) = Ad(Exp(-t a)) e`` (eq:interaction_field). The Magnus generator
    ``Omega' = sum_j B_j/j! ad_Omega^j b_I`` is solved degree by degree (eq:magnus1 ``Omega_1 =
    dexp_{-a} e``, eq:magnus2 and higher) with the time integrals evaluated spectrally on
    Chebyshev-Lobatto nodes in ``t`` (exact to round-off: the integrands are entire in ``t``).
    ``Omega_k`` is homogeneous of degree ``k`` in ``e``; the anchor ``a`` is kept exactly.

    Parameters
    ----------
    anchor : ndarray, shape (6,)
        Finite anchor ``a`` (e.g. ``d0`` or ``lam d0``).
    degree : int
    nodes : int, optional
        Number of Chebyshev intervals; default grows with ``degree * |rotation of a|``.

    Returns
    -------
    list of Poly on ``basis(6, degree)``, each of shape (6,)
        ``[Omega_1(1), ..., Omega_degree(1)]``.
    """
    a = np.asarray(anchor, dtype=float)
    theta = float(np.linalg.norm(a[3:]))
    # the integrands are exponentials of frequency up to degree * theta times polynomials of
    # degree up to 2 * degree in t (the translation part of ad_a is nilpotent)
    m = nodes if nodes is not None else int(24 + 4 * np.ceil(degree * theta))
    t, Q = _chebyshev_nodes(m)
    b = basis(6, degree)
    # b_I(t_j) = Ad(Exp(-t_j a)) e : shape (nodes, 6)
    AdT = lie.Ad(lie.exp(-t[:, None] * a[None, :]))
    A = Poly.linear(b, AdT)

    def integrate(p: Poly) -> Poly:
        return Poly(b, np.einsum("ij,j...->i...", Q, p.coeffs))

    Bn = lie.bernoulli_numbers(degree + 1)  # B_1 = -1/2: the generator of Y' = A Y
    Omega: list[Poly] = [None, integrate(A)]  # 1-based; values at nodes
    S: dict[tuple[int, int], Poly] = {}
    for n in range(2, degree + 1):
        S[(n, 1)] = poly_bracket(Omega[n - 1], A)
        for j in range(2, n):
            acc = None
            for mm in range(1, n - j + 1):
                if (n - mm, j - 1) in S:
                    term = poly_bracket(Omega[mm], S[(n - mm, j - 1)])
                    acc = term if acc is None else acc + term
            if acc is not None:
                S[(n, j)] = acc
        rate = None
        for j in range(1, n):
            if (n, j) in S and Bn[j] != 0.0:
                term = S[(n, j)] * (float(Bn[j]) / factorial(j))
                rate = term if rate is None else rate + term
        Omega.append(integrate(rate))
    return [Poly(b, om.coeffs[-1]) for om in Omega[1:]]


def anchored_increment_series(anchor: np.ndarray, degree: int) -> Poly:
    """``chi_R(a, e) = Log[Exp(-a) Exp(a + e)]`` through degree ``degree`` in ``e`` (eq:chiR, eq:F_d0).

    With ``a = d0`` this is the exact-reference increment map ``F_{d0}`` (eq:F_d0, eq:F_series):
    its linear part is ``dexp_{-d0}``. Returns a Poly on ``basis(6, degree)``, shape (6,).
    """
    terms = magnus_terms(anchor, degree)
    return sum(terms[1:], terms[0])


def _series_reversion(F: Poly) -> Poly:
    """Homogeneous series reversion of ``F(e) = F1 e + F2[e,e] + ...`` (eq:d_reversion1, eq:d_reversionn).

    Returns ``G`` with ``F(G(c)) = c`` through the degree of ``F.basis``: ``G_1 = F1^-1 c`` and
    ``G_n = -F1^-1 [F(G_1 + .. + G_{n-1}) - c]_n``.
    """
    b = F.basis
    F1 = F.coeffs[:, b.block(1)]  # dexp_{-d0}: invertible for rotation angles below 2 pi
    F1inv = np.linalg.inv(F1)
    c = Poly.variables(b)
    G = c.transform(F1inv)
    for n in range(2, b.degree + 1):
        resid = (F.compose(G) - c).homogeneous(n)
        G = G - resid.transform(F1inv)
    return G


def _bch_poly(x: Poly, y: Poly, degree: int) -> Poly:
    terms = lie.bch_series(x, y, degree, poly_bracket)
    return sum(terms[1:], terms[0])


@dataclass(frozen=True, eq=False)
class ElementCard:
    """Degree-``N`` reference-anchored card of one element (eq:finite_cards).

    Attributes
    ----------
    d0 : ndarray, shape (6,)
        Finite reference relative log (eq:d0), kept exactly.
    degree : int
        Total degree ``N`` in ``z_e = (q_a, r)``.
    delta_d : Poly
        ``Pi_{<=N} delta d(z_e)`` on ``basis(12, N)``, shape (6,); ``d^[N] = d0 + delta_d``.
    chi : Poly
        ``chi(q_a, r) = Log[Exp(-A0 q_a) Exp(A0 q_a + r)]`` (eq:chi_d), truncated.
    increment : Poly
        ``F_{d0}(e)`` on ``basis(6, N)`` (eq:F_series).
    reversion : Poly
        ``F_{d0}^{-1}(c)`` on ``basis(6, N)`` (eq:d_reversion1, eq:d_reversionn).

    Use :func:`build_card` to construct, :meth:`sigma` for section cards.
    """

    d0: np.ndarray
    degree: int
    delta_d: Poly
    chi: Poly
    increment: Poly
    reversion: Poly
    _sigma_cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def basis(self):
        return self.delta_d.basis

    @property
    def chart(self) -> np.ndarray:
        """``A0 = Ad(Exp(-d0))`` (eq:endpoint_relative_chart)."""
        return chart_matrix(self.d0)

    def d(self, z: np.ndarray) -> np.ndarray:
        """``d^[N](z) = d0 + Pi_{<=N} delta d(z)`` (eq:finite_cards) at chart points, batched.

        Parameters
        ----------
        z : ndarray, shape (..., 12)
            ``(q_a, r)`` in the endpoint-relative chart.

        Returns
        -------
        ndarray, shape (..., 6)
        """
        return self.d0 + self.delta_d(z)

    def sigma(self, lam: float) -> Poly:
        """Section card ``sigma^[N](lam)`` (eq:finite_cards) on ``basis(12, N)``, shape (6,).

        ``sigma = BCH(q_hat_a, chi_R(lam d0, lam delta_d))`` (eq:sigma_bch, eq:sigma_app_exact) with
        ``q_hat_a = Ad(Exp(-lam d0)) q_a`` (eq:anchored_defs), ``chi_R`` from the Magnus terms
        with anchor ``lam d0`` composed with the card ``lam delta_d``, and the small-small BCH
        projected at total degree ``N`` in ``(q_a, r)`` (eq:sigma_degree2 for ``N = 2``).
        """
        lam = float(lam)
        if lam not in self._sigma_cache:
            a = lam * self.d0
            z = Poly.variables(self.basis)
            qhat = z[:6].transform(lie.Ad(lie.exp(-a)))
            chiR = anchored_increment_series(a, self.degree).compose(self.delta_d * lam)
            self._sigma_cache[lam] = _read_only(_bch_poly(qhat, chiR, self.degree))
        return self._sigma_cache[lam]


def build_card(d0: np.ndarray, degree: int) -> ElementCard:
    """Build the degree-``degree`` card of an element with reference relative log ``d0``.

    The reference-anchored construction (Appendix B): ``chi(q_a, r)`` by the small-small BCH of
    ``-A0 q_a`` and ``A0 q_a + r`` (eq:chi_d); ``F_{d0}`` from the interaction-picture Magnus
    terms with the finite anchor ``d0`` (eq:F_d0, eq:F_series); homogeneous series reversion
    of ``F_{d0}`` (eq:d_reversion1, eq:d_reversionn) in the increment variable, composed with
    ``chi`` and projected by ``Pi_{<=N}`` in ``(q_a, r)`` (eq:finite_cards).

    Parameters
    ----------
    d0 : array_like, shape (6,)
        Reference relative log; its rotation angle must be below pi (valid log chart).
    degree : int
        ``1 <= degree <= MAX_CARD_DEGREE``.
    """
    d0 = np.array(d0, dtype=float)
    if d0.shape != (6,) or not np.isfinite(d0).all():
        raise ValueError(f"d0 must be a finite 6-vector, got {d0!r}")
    if isinstance(degree, bool) or int(degree) != degree or not (1 <= int(degree) <= MAX_CARD_DEGREE):
        raise ValueError(f"card degree must be an integer in 1..{MAX_CARD_DEGREE}, got {degree!r}")
    if np.linalg.norm(d0[3:]) >= np.pi:
        raise ValueError(
            f"d0 rotation angle {np.linalg.norm(d0[3:]):.6f} rad is not below pi: outside the principal log chart"
        )
    degree = int(degree)
    b = basis(12, degree)
    z = Poly.variables(b)
    x = z[:6].transform(chart_matrix(d0))
    chi = _bch_poly(-x, x + z[6:], degree)
    F = anchored_increment_series(d0, degree)
    G = _series_reversion(F)
    delta_d = G.compose(chi)
    d0.setflags(write=False)
    return ElementCard(
        d0=d0,
        degree=degree,
        delta_d=_read_only(delta_d),
        chi=_read_only(chi),
        increment=_read_only(F),
        reversion=_read_only(G),
    )


def _read_only(p: Poly) -> Poly:
    """Freeze a card's coefficients: cards are shared descriptions, not work arrays."""
    p.coeffs.setflags(write=False)
    return p
