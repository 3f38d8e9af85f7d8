"""Nonlinear static condensation of beam components: bases, static manifold, reduced potential.

Paper Section 4.3 and Appendix C. The full structural coordinates of a clamped beam are the
nodal coordinates of its free nodes, ``x = (q_1, ..., q_n)`` with ``G_k = G0_k Exp(q_k)``
(eq:endpoint_poses). With retained and condensed bases ``x = Phi q + Psi y`` (eq:master_slave)
and ``Psi^T K Phi = 0`` (eq:linear_decoupling), the static manifold ``y = h(q) = h_2 + h_3 + ...``
solves ``g_y(q, h(q)) = Psi^T grad U(Phi q + Psi h(q)) = 0`` (eq:static_manifold_eq) degree by
degree through the homological equations ``K_yy h_n = -[g_y(q, h_<n)]_n`` (eq:homological).

Everything is a truncated polynomial map in the retained coordinates ``q``: the element cards
``delta d^[5]`` (eq:finite_cards) are composed with the element chart coordinates
``z_e(q) = (q_a, q_b - A0 q_a)`` of ``x(q)``, so the reduced potential and the condensed force
come out as exact Taylor polynomials through the degree the cards support (Appendix C: ``d``
through degree 3 for the fourth-order ``H_2`` potential, through degree 5 for the sixth-order
``H_2 + H_3`` potential).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from . import beam as bm
from . import element as el
from . import lie
from .errors import InputError, NumericalFailure
from .poly import Poly, basis, bilinear

__all__ = [
    "CondensedBasisKind",
    "ReductionBases",
    "ReductionError",
    "full_stiffness",
    "reduction_bases",
    "natural_frequencies",
    "band_modes",
    "chordwise_modes",
    "mode_shapes",
    "bases_from_matrices",
    "StaticManifold",
    "static_manifold",
    "reduced_potential",
    "condensed_force",
    "closure",
    "potential_consistency",
    "RouteKind",
    "TipStatics",
    "tip_statics",
    "in_plane_directions",
    "ReducedRoute",
    "reduced_route",
    "with_linear_directions",
    "reduced_mass_polynomial",
    "ReducedResult",
    "ReducedDivergenceError",
    "simulate_reduced",
]

CARD_DEGREE = 5
"""Degree of the element cards: complete reduced potentials through degree 6 (eq:U6)."""

DECOUPLING_TOLERANCE = 1e-10
"""Largest ``|Psi^T K Phi| / |K|`` accepted as decoupled (eq:linear_decoupling)."""


class RouteKind(enum.Enum):
    """How a component's elastic state is parameterized, as a model file's ``<pinflex:reduction route=...>``.

    ``FULL``: the nodal coordinates of the free nodes; ``LINEAR``: ``x = Phi q`` (plus the linear
    condensation where the bases do not decouple); ``H2`` and ``H2_H3``: the static manifold through
    degree 2 or 3 (eq:H2, eq:H23). :attr:`degree` is the manifold's degree (``None`` at full order).
    """

    FULL = "full"
    LINEAR = "linear"
    H2 = "H2"
    H2_H3 = "H2+H3"

    @property
    def degree(self) -> int | None:
        """The route's degree ``upto`` of :func:`reduced_route` (1, 2, 3), ``None`` for ``FULL``."""
        return _ROUTE_DEGREE[self]

    @classmethod
    def of_degree(cls, upto: int) -> RouteKind:
        """The route of degree ``upto`` (1, 2 or 3)."""
        for kind, deg in _ROUTE_DEGREE.items():
            if deg == upto:
                return kind
        raise ReductionError(f"no route of degree {upto} (known: 1, 2, 3)")


_ROUTE_DEGREE = {RouteKind.FULL: None, RouteKind.LINEAR: 1, RouteKind.H2: 2, RouteKind.H2_H3: 3}


class TipStatics(enum.Enum):
    """Static responses a route retains besides its modes (``<pinflex:reduction statics=...>``)."""

    NONE = "none"
    TIP = "tip"
    """The beam's static responses ``K^-1 e`` to a unit force normal to its section's ``x y`` plane and
    unit moments about its section's ``y`` (flap) and ``x`` (torsion) axes at its tip node: what a
    segment loaded through its tip port by the segments beyond it needs (three modes carry only 87%
    of a segment's tip-rotation compliance under a tip moment)."""
    TIP_IN_PLANE = "tip+in-plane"
    """Those of ``TIP`` and the responses to a unit in-plane (section ``y``) force and a unit moment about
    the section's ``z`` axis at the tip: a segment whose outboard neighbour is folded takes that
    neighbour's torsion moment partly as an in-plane bending moment (``sin`` of the fold angle of it).
    On a static-manifold route the in-plane pair enters the chart linearly (:func:`in_plane_directions`)."""

    @property
    def components(self) -> tuple[int, ...]:
        """The tip node's coordinates ``[v; w]`` that are loaded (section frame)."""
        return {TipStatics.TIP: (2, 4, 3), TipStatics.TIP_IN_PLANE: (2, 4, 3, 1, 5)}.get(self, ())

    @property
    def in_plane_components(self) -> tuple[int, ...]:
        """The in-plane ones among :attr:`components` (section ``y`` force, ``z`` moment)."""
        return tuple(c for c in self.components if c in (1, 5))

    @property
    def out_of_plane(self) -> TipStatics:
        """The statics without the in-plane pair: what a static manifold condenses on."""
        return TipStatics.TIP if self is TipStatics.TIP_IN_PLANE else self


def tip_statics(K: np.ndarray, which: TipStatics, components: tuple[int, ...] | None = None) -> np.ndarray | None:
    """``K^-1 E (6 n, k)``: the static responses of the clamped beam to the unit tip loads of ``which``
    (or of the tip coordinates ``components``; ``None`` for none); ``K`` on the free nodal coordinates, the
    tip node last."""
    comps = which.components if components is None else components
    if not comps:
        return None
    E = np.zeros((K.shape[0], len(comps)))
    for j, c in enumerate(comps):
        E[K.shape[0] - 6 + c, j] = 1.0
    return np.linalg.solve(K, E)


def _m_orthonormal(X: np.ndarray, against: np.ndarray, M: np.ndarray) -> np.ndarray:
    """The columns of ``X`` made M-orthonormal to the M-orthonormal ``against`` and to one another, in order."""
    X = X - against @ (against.T @ (M @ X))
    for j in range(X.shape[1]):
        for i in range(j):
            X[:, j] -= X[:, i] * (X[:, i] @ M @ X[:, j])
        X[:, j] /= np.sqrt(X[:, j] @ M @ X[:, j])
    return X


def in_plane_directions(model: bm.BeamModel, modes, statics: TipStatics, phi: np.ndarray) -> np.ndarray:
    """The directions a static-manifold route appends linearly (:func:`with_linear_directions`): the
    chordwise ``modes`` (mass-normalized, :func:`mode_shapes`), then the in-plane tip statics of
    ``statics``, M-orthonormal to the route's retained basis ``phi (6n, m)`` and to the modes;
    ``(6n, k)``."""
    D = mode_shapes(model, modes)
    comps = statics.in_plane_components
    if comps:
        K, M = full_stiffness(model)
        S = _m_orthonormal(tip_statics(K, statics, comps), np.column_stack([phi, D]), M)
        D = np.column_stack([D, S])
    return D


class ReductionError(InputError):
    """A reduction that cannot be built as requested (singular K_yy, failed decoupling, ...)."""


class CondensedBasisKind(enum.Enum):
    """How the condensed basis ``Psi`` is chosen (all are made K-orthogonal to ``Phi``)."""

    MODAL_DERIVATIVES = "modal_derivatives"
    """Static modal derivatives of second order, ``K^-1 [grad U(Phi q)]_2`` (one per quadratic
    monomial of ``q``), then of third order, ``K^-1 [grad U(Phi q + Psi_2 h_2(q))]_3`` (one per cubic
    monomial), then further modes to the requested count. Projected K-orthogonally to ``Phi``,
    the second-order set contains ``Psi h_2`` exactly and both sets together contain
    ``Psi (h_2 + h_3)`` exactly (the homological solution is ``-P K^-1 [g]_n`` with ``P`` the
    K-orthogonal projector), so with at least ``m(m+1)/2 + m(m+1)(m+2)/6`` directions the
    ``H_2 + H_3`` route equals exact static condensation through degree 3 while ``K_yy`` stays small.
    With fewer, the third-order set is cut and ``h_3`` becomes a Galerkin projection that stiffens
    the sixth-order potential."""
    MODES = "modes"
    """The next linear modes after the retained ones."""
    COMPLEMENT = "complement"
    """The whole K-orthogonal complement of ``Phi``: exact static condensation."""


@dataclass(frozen=True)
class ReductionBases:
    """Retained and condensed bases on the free nodal coordinates ``x`` (length ``6 n``).

    Attributes
    ----------
    phi : ndarray, shape (6n, m)
        Retained basis (mass-normalized linear modes).
    psi : ndarray, shape (6n, p)
        Condensed basis, ``psi.T @ K @ phi = 0``.
    K : ndarray, shape (6n, 6n)
        ``grad^2 U(0)`` (eq:linear_decoupling).
    M : ndarray, shape (6n, 6n)
        Mass matrix at the reference.
    kind : CondensedBasisKind or None
        ``None`` for user-supplied matrices (:func:`bases_from_matrices`).
    frequencies_hz : ndarray, shape (m,)
        Rayleigh frequencies ``sqrt(phi_i^T K phi_i / phi_i^T M phi_i) / 2 pi`` of the retained
        columns (the natural frequencies when they are modes).
    """

    phi: np.ndarray
    psi: np.ndarray
    K: np.ndarray
    M: np.ndarray
    kind: CondensedBasisKind | None
    frequencies_hz: np.ndarray

    @property
    def K_yy(self) -> np.ndarray:
        """``Psi^T K Psi`` (eq:Kyy)."""
        return self.psi.T @ self.K @ self.psi

    @property
    def coupling(self) -> float:
        """``max |Psi^T K Phi| / max |K|``: zero when the bases decouple (eq:linear_decoupling)."""
        return float(np.abs(self.psi.T @ self.K @ self.phi).max() / np.abs(self.K).max())


def _free(model: bm.BeamModel) -> np.ndarray:
    return np.arange(6, 6 * model.n_nodes)  # node 0 clamped


def natural_frequencies(model: bm.BeamModel) -> np.ndarray:
    """The beam's natural frequencies clamped at its root (rad/s, ascending), from ``K`` and ``M`` at its
    reference (:func:`full_stiffness`)."""
    import scipy.linalg as sla

    K, M = full_stiffness(model)
    return np.sqrt(np.maximum(sla.eigh(K, M, eigvals_only=True), 0.0))


def band_modes(model: bm.BeamModel, band: tuple) -> list[int]:
    """The indices of the beam's modes (ascending frequency) whose natural frequency is in ``band = (low,
    high)`` rad/s: a route's retained modes selected by frequency, of any type (flap, torsion,
    chordwise)."""
    low, high = band
    omega = natural_frequencies(model)
    return [int(i) for i in np.flatnonzero((omega >= low) & (omega <= high))]


def _largest_components(V: np.ndarray, n_elements: int) -> np.ndarray:
    """The largest magnitude of each nodal component over the free nodes, per mode column of ``V``
    ``(6n, modes)``: ``(6, modes)``, rows axial, chordwise, flap translation, twist, flap and chordwise
    rotation."""
    return np.abs(V.reshape(n_elements, 6, -1)).max(axis=0)


def _is_chordwise(Vr: np.ndarray) -> np.ndarray:
    """Modes whose section-``y`` (in-plane) translation dominates the flap translation and the twist."""
    return Vr[1] > np.maximum(Vr[2], Vr[3])


def chordwise_modes(model: bm.BeamModel, indices=None) -> list[int]:
    """The indices (ascending frequency, among ``indices`` when given) of the beam's chordwise (in-plane)
    bending modes clamped at its root: those whose section-``y`` translation dominates the flap
    translation and the twist, the test :func:`reduction_bases` selects ``chordwise`` modes by."""
    import scipy.linalg as sla

    K, M = full_stiffness(model)
    _, V = sla.eigh(K, M)
    lag = np.flatnonzero(_is_chordwise(_largest_components(V, model.n_elements)))
    return [int(i) for i in lag if indices is None or i in set(indices)]


def mode_shapes(model: bm.BeamModel, indices) -> np.ndarray:
    """The beam's mass-normalized modes clamped at its root, columns ``indices`` (ascending frequency),
    on the free nodal coordinates: ``(6n, len(indices))``."""
    import scipy.linalg as sla

    K, M = full_stiffness(model)
    _, V = sla.eigh(K, M)
    return V[:, list(indices)]


def full_stiffness(model: bm.BeamModel) -> tuple[np.ndarray, np.ndarray]:
    """``(K, M)`` at the reference on the free nodal coordinates (node 0 clamped)."""
    free = _free(model)
    K = bm.tangent_stiffness(model, model.reference_poses).toarray()[np.ix_(free, free)]
    M = bm.mass_matrix(model, model.reference_poses).toarray()[np.ix_(free, free)]
    return 0.5 * (K + K.T), 0.5 * (M + M.T)


def reduction_bases(
    model: bm.BeamModel,
    retained_modes: int | list[int] = 3,
    condensed: int | None = None,
    kind: CondensedBasisKind = CondensedBasisKind.MODAL_DERIVATIVES,
    *,
    thickness_bending: bool = True,
    torsion: int = 0,
    statics: TipStatics = TipStatics.NONE,
    extra: np.ndarray | None = None,
    chordwise: int = 0,
) -> ReductionBases:
    """Retained modes ``Phi`` and a condensed basis ``Psi`` with ``Psi^T K Phi = 0``.

    Parameters
    ----------
    retained_modes : int or list of int
        Number of retained modes (the lowest bending modes in the section z direction when
        ``thickness_bending``), or explicit mode indices.
    condensed : int, optional
        Number of condensed directions (ignored for ``COMPLEMENT``). Default: the complete set of
        second- and third-order modal derivatives, ``m(m+1)/2 + m(m+1)(m+2)/6`` (16 for three
        retained modes), with which ``H_2 + H_3`` is exact static condensation through degree 3.
    kind : CondensedBasisKind
    torsion : int
        Torsion modes retained besides (the lowest modes whose rotation about the section axis
        dominates): the twist the air's moment drives, which bending modes do not carry.
    chordwise : int
        Chordwise (in-plane) bending modes retained besides: the lowest modes whose section-``y``
        translation dominates the flap translation and the twist (a bent wing's flutter couples them).
    statics : TipStatics
        Static responses to tip loads retained besides (:func:`tip_statics`), M-orthonormalized
        against the modes.
    extra : ndarray (6 n, k), optional
        Further retained directions, M-orthonormalized after the modes and the statics.
    """
    import scipy.linalg as sla

    K, M = full_stiffness(model)
    nx = K.shape[0]
    w2, V = sla.eigh(K, M)
    if isinstance(retained_modes, int):
        if thickness_bending:
            z = np.abs(V.reshape(model.n_elements, 6, -1)[:, 2, :]).max(axis=0)
            y = np.abs(V.reshape(model.n_elements, 6, -1)[:, 1, :]).max(axis=0)
            candidates = [i for i in range(nx) if z[i] > y[i] and z[i] > 1e-6 * np.abs(V[:, i]).max()]
        else:
            candidates = list(range(nx))
        if retained_modes > len(candidates):
            raise ReductionError(
                f"beam {model.name!r}: retained={retained_modes} modes asked, the beam has "
                f"{len(candidates)} {'thickness-bending ' if thickness_bending else ''}modes"
            )
        idx = candidates[:retained_modes]
    else:
        idx = list(retained_modes)
    Vr = _largest_components(V, model.n_elements)
    if torsion:
        twist = [i for i in range(nx) if Vr[3, i] > 10.0 * max(Vr[1, i], Vr[2, i]) and i not in idx]
        if torsion > len(twist):
            raise ReductionError(f"beam {model.name!r}: torsion={torsion} modes asked, the beam has {len(twist)}")
        idx = idx + twist[:torsion]
    if chordwise:
        lag = [int(i) for i in np.flatnonzero(_is_chordwise(Vr)) if i not in idx]
        if chordwise > len(lag):
            raise ReductionError(f"beam {model.name!r}: chordwise={chordwise} modes asked, the beam has {len(lag)}")
        idx = idx + lag[:chordwise]
    added = [a for a in (tip_statics(K, statics), extra) if a is not None]
    extra = np.column_stack(added) if added else None
    if not idx:
        raise ReductionError(f"beam {model.name!r}: no retained mode selected")
    phi = V[:, idx]
    if extra is not None:  # further retained directions (static responses): M-orthonormal to the modes
        phi = np.column_stack([phi, _m_orthonormal(np.asarray(extra, dtype=float), phi, M)])
    m = phi.shape[1]
    if condensed is None:
        condensed = m * (m + 1) // 2 + m * (m + 1) * (m + 2) // 6
    elif not 1 <= condensed <= nx - m:
        raise ReductionError(
            f"beam {model.name!r}: condensed={condensed} directions asked, between 1 and the {nx - m} free "
            "coordinates the retained modes leave"
        )
    freqs = np.sqrt(np.maximum(np.einsum("ij,ij->j", phi, K @ phi), 0.0)) / (2 * np.pi)  # Rayleigh (M-normal)
    # K-orthogonal projector onto the complement of Phi
    Kp = K @ phi
    proj = np.eye(nx) - phi @ np.linalg.solve(phi.T @ Kp, Kp.T)
    if kind is CondensedBasisKind.COMPLEMENT:
        C = np.delete(V, idx, axis=1)
    elif kind is CondensedBasisKind.MODES:
        rest = [i for i in range(nx) if i not in idx]
        C = V[:, rest[:condensed]]
    else:
        rest = [i for i in range(nx) if i not in idx]
        C = np.column_stack(_modal_derivatives(model, phi, K, proj) + [V[:, i] for i in rest])
    C = proj @ C
    C = C / np.maximum(np.linalg.norm(C, axis=0), np.finfo(float).tiny)
    # orthonormalize in order (Gram-Schmidt by QR), dropping directions dependent on earlier ones
    Q, R = np.linalg.qr(C)
    keep = np.abs(np.diag(R)) > 1e-8
    C = Q[:, keep]
    if kind is not CondensedBasisKind.COMPLEMENT:
        C = C[:, :condensed]
    C = proj @ C  # project again: Gram-Schmidt mixes in round-off along Phi, amplified by near dependence
    Kc = C.T @ K @ C
    ev, U = np.linalg.eigh(0.5 * (Kc + Kc.T))
    if ev.min() <= 1e-12 * ev.max():
        raise ReductionError(f"beam {model.name!r}: K_yy is singular on the condensed subspace (eigenvalues {ev[:3]})")
    psi = C @ U
    out = ReductionBases(phi=phi, psi=psi, K=K, M=M, kind=kind, frequencies_hz=freqs)
    if out.coupling > DECOUPLING_TOLERANCE:
        raise ReductionError(f"beam {model.name!r}: failed decoupling, |Psi^T K Phi| / |K| = {out.coupling:.2e}")
    return out


def bases_from_matrices(model: bm.BeamModel, phi: np.ndarray, psi: np.ndarray) -> ReductionBases:
    """User-supplied retained and condensed bases on the free nodal coordinates.

    ``Psi`` need not be K-orthogonal to ``Phi``: :func:`static_manifold` then refuses it unless
    asked to retain the linear term ``h_1`` (``retain_h1=True``).

    Parameters
    ----------
    phi : array_like, shape (6n, m)
    psi : array_like, shape (6n, p)

    Raises
    ------
    ReductionError
        Wrong shapes, non-finite entries, dependent columns or a singular ``K_yy``.
    """
    K, M = full_stiffness(model)
    nx = K.shape[0]
    phi, psi = np.asarray(phi, dtype=float), np.asarray(psi, dtype=float)
    for name, A in (("phi", phi), ("psi", psi)):
        if A.ndim != 2 or A.shape[0] != nx or A.shape[1] < 1:
            raise ReductionError(f"beam {model.name!r}: {name} must have shape ({nx}, k >= 1), got {A.shape}")
        if not np.all(np.isfinite(A)):
            raise ReductionError(f"beam {model.name!r}: {name} has non-finite entries")
    sv = np.linalg.svd(
        np.column_stack([phi, psi]) / np.linalg.norm(np.column_stack([phi, psi]), axis=0), compute_uv=False
    )
    if sv.min() < 1e-10 * sv.max():
        raise ReductionError(
            f"beam {model.name!r}: the columns of [phi, psi] are dependent (smallest singular value {sv.min():.2e})"
        )
    ev = np.linalg.eigvalsh(psi.T @ K @ psi)
    if ev.min() <= 1e-12 * abs(ev).max():
        raise ReductionError(f"beam {model.name!r}: K_yy is singular on the condensed subspace (eigenvalues {ev[:3]})")
    ray = np.einsum("ij,ij->j", phi, K @ phi) / np.einsum("ij,ij->j", phi, M @ phi)
    return ReductionBases(
        phi=phi, psi=psi, K=K, M=M, kind=None, frequencies_hz=np.sqrt(np.maximum(ray, 0)) / (2 * np.pi)
    )


# --------------------------------------------------------------------------------------------
# polynomial pullback of the element cards
# --------------------------------------------------------------------------------------------


_CARD_CACHE: dict[tuple, el.ElementCard] = {}
_CARD_CACHE_SIZE = 256


def _cards(model: bm.BeamModel) -> list[el.ElementCard]:
    """Degree-5 cards of the elements, built once per distinct reference ``d0`` in the process (a route's
    construction pulls the same cards back several times; the cards' arrays are read-only)."""
    out = []
    for d0 in model.d0:
        key = (tuple(np.round(d0, 14)), CARD_DEGREE)
        card = _CARD_CACHE.get(key)
        if card is None:
            card = el.build_card(d0, CARD_DEGREE)
            for arr in (card.d0, card.delta_d.coeffs, card.chi.coeffs, card.increment.coeffs, card.reversion.coeffs):
                arr.flags.writeable = False
            if len(_CARD_CACHE) >= _CARD_CACHE_SIZE:
                _CARD_CACHE.pop(next(iter(_CARD_CACHE)))
            _CARD_CACHE[key] = card
        out.append(card)
    return out


def _element_charts(model: bm.BeamModel, x: Poly) -> list[Poly]:
    """``z_e = (q_a, q_b - A0 q_a)`` of each element as polynomials, from ``x`` of shape ``(6n,)``."""
    full = Poly(x.basis, np.concatenate([np.zeros((6, x.basis.size)), x.coeffs]))  # node 0 clamped
    out = []
    for e in range(model.n_elements):
        qa, qb = full[6 * e : 6 * e + 6], full[6 * e + 6 : 6 * e + 12]
        r = qb - qa.transform(el.chart_matrix(model.d0[e]))
        out.append(Poly(x.basis, np.concatenate([qa.coeffs, r.coeffs])))
    return out


def _pullback(model: bm.BeamModel, x: Poly, with_gradient: bool):
    """Reduced potential ``U(x(q))`` and, optionally, ``grad_x U(x(q))`` as polynomials in ``q``."""
    cards = _cards(model)
    zs = _element_charts(model, x)
    U = Poly.zeros(x.basis)
    grad = Poly.zeros(x.basis, (6 * model.n_nodes,)) if with_gradient else None
    for e, (card, z) in enumerate(zip(cards, zs)):  # per element: polynomial algebra, not a hot path
        dd = card.delta_d.compose(z).truncate(CARD_DEGREE)
        Kd = dd.transform(model.stiffness[e] / model.lengths[e])
        U = U + 0.5 * (dd * Kd).sum()
        if with_gradient:
            Jz = card.delta_d.jacobian().compose(z).truncate(CARD_DEGREE - 1)  # (6, 12)
            gz = (Jz * Kd[:, None]).sum(axis=0)  # d U_e / d z_e, shape (12,)
            A0 = el.chart_matrix(model.d0[e])
            # z = (q_a, q_b - A0 q_a): dU/dq_a = g_a - A0^T g_r, dU/dq_b = g_r
            ga = gz[:6] - gz[6:].transform(A0.T)
            gc = grad.coeffs.copy()
            gc[6 * e : 6 * e + 6] += ga.coeffs
            gc[6 * e + 6 : 6 * e + 12] += gz[6:].coeffs
            grad = Poly(x.basis, gc)
    if with_gradient:
        grad = Poly(x.basis, grad.coeffs[6:])  # free coordinates only
    return U, grad


# --------------------------------------------------------------------------------------------
# static manifold
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StaticManifold:
    """``y = h(q) = h_2 + ... + h_N`` (eq:h_expansion) with its bases.

    Attributes
    ----------
    bases : ReductionBases
    terms : list of Poly
        ``[h_2, ..., h_N]``, homogeneous, on ``basis(m, 6)``, shape ``(p,)``.
    residual_norms, denominators : list of float
        Numerator and denominator of the closure ``c_n`` (eq:closure_metric) for each term.
    linear : Poly or None
        ``h_1 = -K_yy^-1 Psi^T K Phi q`` when the bases do not decouple and it was retained.
    """

    bases: ReductionBases
    terms: list
    residual_norms: list
    denominators: list
    linear: Poly | None = None

    @property
    def degree(self) -> int:
        return 1 + len(self.terms)

    def h(self, upto: int | None = None) -> Poly:
        """``sum_{n<=upto} h_n``."""
        b = self.terms[0].basis
        out = Poly.zeros(b, (self.bases.psi.shape[1],)) if self.linear is None else self.linear
        for n, t in enumerate(self.terms, start=2):
            if upto is None or n <= upto:
                out = out + t
        return out

    def x(self, upto: int | None = None) -> Poly:
        """``X(q) = Phi q + Psi h(q)`` (eq:manifold_tangent) on ``basis(m, 6)``."""
        b = self.terms[0].basis
        return Poly.linear(b, self.bases.phi) + self.h(upto).transform(self.bases.psi)

    @property
    def closures(self) -> list[float]:
        """``c_n`` of eq:closure_metric for ``n = 2..N``."""
        return [r / d for r, d in zip(self.residual_norms, self.denominators)]


def condensed_force(model: bm.BeamModel, bases: ReductionBases, y: Poly) -> Poly:
    """``g_y(q, y) = Psi^T grad U(Phi q + Psi y)`` (eq:static_manifold_eq) as a polynomial in ``q``."""
    x = Poly.linear(y.basis, bases.phi) + y.transform(bases.psi)
    _, grad = _pullback(model, x, with_gradient=True)
    return grad.transform(bases.psi.T)


def static_manifold(
    model: bm.BeamModel, bases: ReductionBases, degree: int = 3, *, retain_h1: bool = False
) -> StaticManifold:
    """Solve the homological equations ``K_yy h_n = -[g_y(q, h_<n)]_n`` for ``n = 2..degree``.

    With ``Psi^T K Phi = 0`` the linear term ``h_1`` vanishes (eq:linear_decoupling). Each
    ``h_n`` is checked by the closure ``c_n`` (eq:closure_metric).

    Parameters
    ----------
    retain_h1 : bool
        For bases that do not decouple: keep ``h_1 = -K_yy^-1 Psi^T K Phi q`` as the linear term
        of the manifold instead of refusing the bases.

    Raises
    ------
    ReductionError
        Bases that do not decouple (unless ``retain_h1``), or a degree the cards cannot support.
    """
    if not 2 <= degree <= 3:
        raise ReductionError(f"static manifold degree must be 2 or 3 with degree-{CARD_DEGREE} cards, got {degree}")
    m, p = bases.phi.shape[1], bases.psi.shape[1]
    b = basis(m, degree)  # h_n through ``degree`` needs nothing above it (h has no constant term)
    Kyy_inv = np.linalg.inv(bases.K_yy)
    h = Poly.zeros(b, (p,))
    linear = None
    if bases.coupling > DECOUPLING_TOLERANCE:
        if not retain_h1:
            raise ReductionError(
                f"beam {model.name!r}: failed decoupling, |Psi^T K Phi| / |K| = {bases.coupling:.2e}; "
                "make Psi K-orthogonal to Phi or pass retain_h1=True to keep the linear term h_1"
            )
        linear = Poly.linear(b, -Kyy_inv @ (bases.psi.T @ bases.K @ bases.phi))
        h = linear
    terms, numerators, denominators = [], [], []
    eps = np.finfo(float).eps
    for n in range(2, degree + 1):
        g_prev = condensed_force(model, bases, h).homogeneous(n)
        hn = -g_prev.transform(Kyy_inv)
        h = h + hn
        g_new = condensed_force(model, bases, h).homogeneous(n)
        numerators.append(float(np.linalg.norm(g_new.coeffs)))
        denominators.append(
            float(max(np.linalg.norm(hn.transform(bases.K_yy).coeffs), np.linalg.norm(g_prev.coeffs), eps))
        )
        terms.append(hn)
    full = basis(m, 6)  # the routes' basis
    return StaticManifold(
        bases=bases,
        terms=[t.on_basis(full) for t in terms],
        residual_norms=numerators,
        denominators=denominators,
        linear=None if linear is None else linear.on_basis(full),
    )


def reduced_potential(model: bm.BeamModel, x: Poly, degree: int) -> Poly:
    """``Pi_{<=degree} U(x(q))`` (eq:Um) for a polynomial chart ``x(q)`` of the free coordinates."""
    if degree < x.basis.degree and not np.any(x.constant_term()):
        # without a constant term every factor of the chart has degree >= 1: its terms above ``degree`` cannot
        # reach the potential's terms through ``degree``, so the algebra runs on the smaller basis
        U, _ = _pullback(model, x.on_basis(basis(x.basis.nvars, degree)), with_gradient=False)
        return U.on_basis(x.basis)
    U, _ = _pullback(model, x, with_gradient=False)
    return U.truncate(degree)


def closure(manifold: StaticManifold) -> dict:
    """``c_n`` and their denominators (eq:closure_metric)."""
    return {"c": manifold.closures, "denominators": manifold.denominators}


def potential_consistency(model: bm.BeamModel, manifold: StaticManifold) -> float:
    """``max |Pi_<=4 U_{H2+H3} - U_{H2}| / max |U_{H2}|`` over coefficients (eq:potential_consistency)."""
    U2 = reduced_potential(model, manifold.x(upto=2), 4)
    U23 = reduced_potential(model, manifold.x(upto=3), 6).truncate(4)
    return float(np.abs(U23.coeffs - U2.coeffs).max() / np.abs(U2.coeffs).max())


def _homogeneous_columns(g: Poly, n: int) -> list[np.ndarray]:
    """Coefficient vectors of the degree-``n`` monomials of a vector polynomial ``g``."""
    return list(g.coeffs[:, g.basis.block(n)].T)


def _modal_derivatives(model: bm.BeamModel, phi: np.ndarray, K: np.ndarray, proj: np.ndarray) -> list[np.ndarray]:
    """Second- then third-order static modal derivatives of the retained modes (see
    :attr:`CondensedBasisKind.MODAL_DERIVATIVES`), each a vector of the free coordinates."""
    b = basis(phi.shape[1], 3)
    _, grad = _pullback(model, Poly.linear(b, phi), with_gradient=True)
    second = [np.linalg.solve(K, g) for g in _homogeneous_columns(grad, 2)]
    # h_2 on the second-order set (exact: it lies in their span), then the cubic force on H_2
    C2 = proj @ np.column_stack(second)
    Q, R = np.linalg.qr(C2)
    Q = Q[:, np.abs(np.diag(R)) > 1e-10 * np.abs(np.diag(R)).max()]
    g2 = Poly(b, grad.coeffs * (b.degrees == 2)[None, :]).transform(Q.T)
    h2 = -g2.transform(np.linalg.inv(Q.T @ K @ Q))
    _, grad3 = _pullback(model, Poly.linear(b, phi) + h2.transform(Q), with_gradient=True)
    third = [np.linalg.solve(K, g) for g in _homogeneous_columns(grad3, 3)]
    return second + third


# --------------------------------------------------------------------------------------------
# manifold tangent, reduced mass and generalized forces
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ReducedRoute:
    """A reduction route ``x = X(q)`` of a clamped beam (linear: ``Phi q``; ``H_2``; ``H_2 + H_3``).

    Attributes
    ----------
    model : BeamModel
    chart : Poly
        ``X(q)`` on ``basis(m, 6)``, shape ``(6n,)`` (eq:H2, eq:H23).
    tangent : Poly
        ``J_h(q) = DX(q) = Phi + Psi Dh(q)`` (eq:manifold_tangent), shape ``(6n, m)``.
    potential : Poly
        ``Pi_{<=N} U(X(q))`` (degree 2, 4 or 6: eq:Um).
    name : str
    """

    model: bm.BeamModel
    chart: Poly
    tangent: Poly
    potential: Poly
    name: str

    def poses(self, q: np.ndarray) -> np.ndarray:
        """Nodal poses ``(n+1, 4, 4)`` at retained coordinates ``q``; node 0 is the clamped root."""
        x = np.concatenate([np.zeros(6), self.chart(q)]).reshape(-1, 6)
        return bm.poses_from_coordinates(self.model, x)

    def mass(self, q: np.ndarray) -> np.ndarray:
        """Reduced mass ``M_r(q) = J_h^T M_x J_h`` (eq:reduced_lagrangian_manifold), ``(m, m)``.

        ``M_x = Jr(x)^T M(G) Jr(x)`` is the beam's consistent mass in nodal coordinate rates
        (``V_k = dexp_{-x_k} x_k_dot``), so ``T = 1/2 q_dot^T M_r q_dot`` exactly.
        """
        x = np.concatenate([np.zeros(6), self.chart(q)]).reshape(-1, 6)
        T = _coordinate_rate_map(x)[6:, 6:]
        Mx = T.T @ (bm.mass_matrix(self.model, bm.poses_from_coordinates(self.model, x)).toarray()[6:, 6:] @ T)
        J = self.tangent(q)
        return J.T @ Mx @ J

    def generalized_force(self, q: np.ndarray, loads) -> np.ndarray:
        """External loads pulled back through the manifold tangent: ``J_h^T Jr^T Q``, ``(m,)``."""
        x = np.concatenate([np.zeros(6), self.chart(q)]).reshape(-1, 6)
        Q = bm.load_vector(self.model, bm.poses_from_coordinates(self.model, x), loads)
        Qx = np.einsum("kji,kj->ki", lie.dexp(-x), Q).reshape(-1)[6:]
        return self.tangent(q).T @ Qx

    def node_position(self, node: int) -> Poly:
        """Position of a node as a polynomial in ``q``, shape ``(3,)`` (m).

        ``X_k(q) = p0_k + R0_k V(w) v`` with ``(v, w) = x_k(q)`` and ``V(w) v = sum_j (w^)^j v / (j+1)!``,
        which terminates in the truncated algebra because ``x_k`` has no constant term.
        """
        if not 1 <= node < self.model.n_nodes:
            raise ReductionError(
                f"beam {self.model.name!r}: node {node} is not a free node (1..{self.model.n_nodes - 1})"
            )
        xk = self.chart[6 * (node - 1) : 6 * node]
        v, w = xk[:3], xk[3:]
        eps = np.zeros((3, 3, 3))
        eps[0, 1, 2] = eps[1, 2, 0] = eps[2, 0, 1] = 1.0
        eps[0, 2, 1] = eps[2, 1, 0] = eps[1, 0, 2] = -1.0
        term, total = v, v
        for j in range(1, self.chart.basis.degree + 1):
            term = bilinear(w, term, eps) * (1.0 / (j + 1))
            total = total + term
        G0 = self.model.reference_poses[node]
        return total.transform(G0[:3, :3]) + G0[:3, 3]

    def potential_gradient(self, q: np.ndarray) -> np.ndarray:
        """``dU_r/dq`` of the reduced polynomial potential, ``(m,)``."""
        return self.potential.jacobian()(q)


def _coordinate_rate_map(x: np.ndarray) -> np.ndarray:
    """Block-diagonal ``dexp_{-x_k}``: nodal body twists from coordinate rates, ``(6N, 6N)``."""
    from scipy.linalg import block_diag

    return block_diag(*lie.dexp(-x))


def reduced_route(
    model: bm.BeamModel, manifold: StaticManifold | None, bases: ReductionBases, upto: int
) -> ReducedRoute:
    """The linear route (``upto = 1``), ``H_2`` (``upto = 2``) or ``H_2 + H_3`` (``upto = 3``).

    The potential keeps the complete degree of Appendix C: 2, 4 and 6 respectively.
    """
    m = bases.phi.shape[1]
    b = basis(m, 6)
    if upto == 1:
        chart = Poly.linear(b, bases.phi)
        if manifold is not None and manifold.linear is not None:
            chart = chart + manifold.linear.transform(bases.psi)
    else:
        if manifold is None or manifold.degree < upto:
            raise ReductionError(f"route H{upto} needs a static manifold through degree {upto}")
        chart = manifold.x(upto=upto)
    degree = 2 * upto
    name = RouteKind.of_degree(upto).value
    return ReducedRoute(
        model=model,
        chart=chart,
        tangent=chart.jacobian(),
        potential=reduced_potential(model, chart, degree),
        name=name,
    )


def with_linear_directions(route: ReducedRoute, directions: np.ndarray) -> ReducedRoute:
    """``route`` with further coordinates ``r`` that enter its chart linearly, outside its static manifold:
    ``X'(q, r) = X(q) + D r``.

    For the chordwise (in-plane) bending modes of a wing spar. Condensed on a static manifold as masters,
    their second-order modal derivatives with the flap modes carry twist and flap bending with
    coefficients of order ``EI_chord / GJ`` (400 on the HALE wing): the manifold is only second-order
    right, and at a finite flap deflection its error in these stiff directions locks the bent wing (the
    HALE wing under its steady air: tip 1.27 against 1.62 m at full order). Entering linearly, the chart
    at ``r = 0`` is ``route``'s, so a route that holds the statics keeps them, and the coupling of the
    in-plane bending with flap and twist comes from the exact potential on the chart (its cubic terms
    ``kappa_flap kappa_chord twist``), truncated at ``route``'s degree like the rest.

    Parameters
    ----------
    route : ReducedRoute
        On ``basis(m, 6)``; its potential of degree 2, 4 or 6 (eq:Um).
    directions : ndarray, shape (6n, k)
        The further directions on the free nodal coordinates (m and rad per unit coordinate).

    Returns
    -------
    ReducedRoute
        On ``basis(m + k, 6)``: coordinates ``(q, r)``, the potential ``Pi_{<=N} U(X'(q, r))`` of
        ``route``'s degree ``N``.
    """
    D = np.asarray(directions, dtype=float)
    m, k = route.chart.basis.nvars, (D.shape[1] if D.ndim == 2 else 0)
    if D.ndim != 2 or D.shape[0] != route.chart.shape[0] or k < 1:
        raise ReductionError(
            f"beam {route.model.name!r}: linear directions of shape {D.shape}, expected ({route.chart.shape[0]}, k >= 1)"
        )
    b = basis(m + k, 6)
    embed = Poly.linear(b, np.eye(m, m + k))  # q as the first m of (q, r)
    chart = route.chart.compose(embed) + Poly.linear(b, np.column_stack([np.zeros((D.shape[0], m)), D]))
    degree = 2 * RouteKind(route.name).degree  # the complete degree of Appendix C, as reduced_route
    return ReducedRoute(
        model=route.model,
        chart=chart,
        tangent=chart.jacobian(),
        potential=reduced_potential(route.model, chart, degree),
        name=route.name,
    )


def reduced_mass_polynomial(route: ReducedRoute, degree: int = 4, n_gauss: int = 4) -> Poly:
    """``Pi_{<=degree} M_r(q)`` as a polynomial map ``(m, m)`` (eq:reduced_lagrangian_manifold).

    ``G_e(lam) = G_e^0(lam) Exp(sigma)`` gives the section twist ``xi = dexp_{-sigma} sigma_dot``
    exactly (eq:sigma_operators); with the section cards ``sigma^[5](lam; z_e(q))``, which have no
    constant term, ``dexp_{-sigma} = sum_k (-ad_sigma)^k / (k+1)!`` terminates in the truncated
    algebra. So ``xi = Y(q) q_dot`` with ``Y = dexp_{-sigma} dsigma/dq`` and
    ``M_r = sum_e L_e int Y^T M_e Y dlam`` (Gauss in ``lam``) are polynomials: their derivatives
    (the convective terms) are exact and cheap. Complete through degree 4 with degree-5 cards.
    The rates ``dz_e/dq`` come from ``route.tangent`` (for a route of :func:`reduced_route`, the
    jacobian of the chart), so a route with another tangent gives that kinetic map's mass.
    """
    if degree > CARD_DEGREE - 1:
        raise ReductionError(f"reduced mass degree must be at most {CARD_DEGREE - 1} with degree-{CARD_DEGREE} cards")
    model = route.model
    b = route.chart.basis
    m = route.tangent.shape[1]
    zs = _element_charts(model, route.chart)
    # element chart rates from the route's tangent (the manifold tangent, or another kinetic map)
    J = route.tangent.coeffs  # (6n, m, M)
    J = np.concatenate([np.zeros((6,) + J.shape[1:]), J])
    xg, wg = np.polynomial.legendre.leggauss(n_gauss)
    lams, wts = 0.5 * (xg + 1.0), 0.5 * wg
    cards = _cards(model)
    M = Poly.zeros(b, (m, m))
    for e, z in enumerate(zs):  # per element and Gauss point: polynomial algebra, built once per route
        Ja, Jb = J[6 * e : 6 * e + 6], J[6 * e + 6 : 6 * e + 12]
        A0 = el.chart_matrix(model.d0[e])
        dz = Poly(b, np.concatenate([Ja, Jb - np.einsum("ij,jkl->ikl", A0, Ja)]))  # (12, m)
        for lam, w in zip(lams, wts):
            s = cards[e].sigma(float(lam))
            both = Poly(s.basis, np.concatenate([s.coeffs, s.jacobian().coeffs.reshape(72, -1)]))
            comp = both.compose(z).truncate(CARD_DEGREE)
            sig = Poly(b, comp.coeffs[:6])
            S_z = Poly(b, comp.coeffs[6:].reshape(6, 12, -1)).truncate(CARD_DEGREE - 1)
            dsig = (S_z[:, :, None] * dz[None, :, :]).sum(axis=1)  # (6, m)
            # Y = dexp_{-sigma} dsig, column by column (as rows of shape (m, 6))
            term = Poly(b, np.swapaxes(dsig.coeffs, 0, 1))
            Yt = term
            for k in range(1, degree + 1):
                term = el.poly_bracket(sig[None, :], term) * (-1.0 / (k + 1))
                Yt = Yt + term
            MY = Poly(b, np.einsum("ab,jbk->jak", model.mass[e], Yt.coeffs))  # (m, 6)
            M = M + (Yt[:, None, :] * MY[None, :, :]).sum(axis=-1) * (w * model.lengths[e])
    return M.truncate(degree)


@dataclass
class ReducedResult:
    """Reduced time history: ``t (k,)``, ``q, q_dot (k, m)``, energies (J)."""

    t: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    external_work: np.ndarray


class ReducedDivergenceError(NumericalFailure, RuntimeError):
    """A reduced time step did not converge; ``.result`` holds the states so far."""

    def __init__(self, message: str, result: ReducedResult):
        super().__init__(message)
        self.result = result


def simulate_reduced(
    route: ReducedRoute,
    load_history,
    dt: float,
    t_end: float,
    *,
    mass: Poly | None = None,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 50,
) -> ReducedResult:
    """Time integration of a reduced route with the complete manifold tangent in the kinetic energy.

    ``L_r = 1/2 q_dot^T M_r(q) q_dot - U_r(q)`` (eq:reduced_lagrangian_manifold) with the
    polynomial reduced mass of :func:`reduced_mass_polynomial` and the route's polynomial
    potential; loads enter as ``J_h^T Jr^T Q`` (:meth:`ReducedRoute.generalized_force`), dead nodal
    forces through the polynomial node positions (:meth:`ReducedRoute.node_position`).
    Scheme: Gonzalez's discrete gradient of ``H(q, p) = 1/2 p^T M_r^-1 p + U_r`` (second order,
    time-symmetric, ``H_{n+1} - H_n`` = external work of the step exactly); quasi-Newton
    iterations with the matrix ``[[I, -h/2 M^-1], [h/2 K_r, I]]``.
    """
    M = reduced_mass_polynomial(route) if mass is None else mass
    dM = M.jacobian()  # (m, m, m)
    U = route.potential
    gU = U.jacobian()
    HU = gU.jacobian()
    m = M.shape[0]
    q = np.zeros(m) if q0 is None else np.array(q0, dtype=float)
    v = np.zeros(m) if v0 is None else np.array(v0, dtype=float)
    h = float(dt)
    n_steps = int(round(t_end / h))

    # all polynomials share one basis: evaluate them together from one monomial vector per point
    parts = [("M", M), ("dM", dM), ("U", U), ("gU", gU), ("HU", HU)]
    C = np.concatenate([p.coeffs.reshape(-1, p.basis.size) for _, p in parts])
    sizes = np.cumsum([0] + [int(np.prod(p.shape)) for _, p in parts])
    shapes = {name: p.shape for name, p in parts}
    node_jac: dict[int, np.ndarray] = {}
    cache: dict = {}

    def at(qq):
        key = qq.tobytes()
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            mon = M.basis.monomials(qq[None, :])[:, 0]
            vals = C @ mon
            ev = {name: vals[sizes[i] : sizes[i + 1]].reshape(shapes[name]) for i, (name, _) in enumerate(parts)}
            ev["mon"] = mon
            cache[key] = ev
        return cache[key]

    def H(z):
        e = at(z[:m])
        p = z[m:]
        return 0.5 * p @ np.linalg.solve(e["M"], p) + float(e["U"])

    def gradH(z):
        e = at(z[:m])
        vv = np.linalg.solve(e["M"], z[m:])
        return np.concatenate([-0.5 * np.einsum("i,ijk,j->k", vv, e["dM"], vv) + e["gU"], vv])

    def generalized_force(qq, loads):
        """Dead nodal forces through the polynomial node positions; other loads pointwise."""
        Q = np.zeros(m)
        other = []
        for ld in loads:
            if isinstance(ld, bm.NodalLoad) and not ld.follower and not np.any(ld.moment) and ld.node > 0:
                if ld.node not in node_jac:
                    JX = route.node_position(ld.node).jacobian()
                    node_jac[ld.node] = JX.coeffs.reshape(-1, JX.basis.size)
                JXq = (node_jac[ld.node] @ at(qq)["mon"]).reshape(3, m)
                Q += JXq.T @ np.asarray(ld.force, dtype=float)
            else:
                other.append(ld)
        if other:
            Q += route.generalized_force(qq, other)
        return Q

    ts, qs, vs, Ts, Us, Ws = [0.0], [q.copy()], [v.copy()], [], [], []
    work = 0.0

    def energies(qq, vv):
        e = at(qq)
        Ts.append(0.5 * vv @ e["M"] @ vv)
        Us.append(float(e["U"]))
        Ws.append(work)

    def result():
        return ReducedResult(np.array(ts), np.array(qs), np.array(vs), np.array(Ts), np.array(Us), np.array(Ws))

    energies(q, v)
    z0 = np.concatenate([q, at(q)["M"] @ v])
    for step in range(n_steps):
        t_m = (step + 0.5) * h
        loads = load_history(t_m)
        z1 = z0.copy()
        e0 = at(z0[:m])
        A = np.block([[np.eye(m), -0.5 * h * np.linalg.inv(e0["M"])], [0.5 * h * e0["HU"], np.eye(m)]])
        A_inv = np.linalg.inv(A)
        converged = False
        for _ in range(max_iterations):
            zb = 0.5 * (z0 + z1)
            dz = z1 - z0
            g = gradH(zb)
            nz = dz @ dz
            if nz > 0:
                g = g + (H(z1) - H(z0) - g @ dz) / nz * dz
            Q = generalized_force(zb[:m], loads)
            r = dz - h * np.concatenate([g[m:], -g[:m] + Q])
            if np.linalg.norm(r) <= tolerance * max(np.linalg.norm(z1), 1e-300):
                converged = True
                break
            z1 = z1 - A_inv @ r
            if not np.all(np.isfinite(z1)):
                break
        if not converged:
            raise ReducedDivergenceError(
                f"route {route.name}: step {step} (t = {t_m:.6f} s) did not converge in {max_iterations} iterations",
                result(),
            )
        work += float(h * Q @ g[m:])  # Q . dq = Q . h grad_p H: the discrete work of the step
        z0 = z1
        qn = z0[:m]
        vn = np.linalg.solve(at(qn)["M"], z0[m:])
        ts.append((step + 1) * h)
        qs.append(qn.copy())
        vs.append(vn)
        energies(qn, vn)
    return result()
