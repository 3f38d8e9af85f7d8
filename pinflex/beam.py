"""Geometrically exact beam components: sections, component-local potential, statics.

Paper Sections 4.1-4.2. A beam component is a chain of ``n`` elements between ``n + 1`` nodes with
section poses ``G_k`` expressed in the component's root frame ``B`` (eq:component_factor): the
strain energy depends on relative poses only, so it is invariant under any root pose
(eq:local_potential_result). Each element uses the exact relative log ``d`` (eq:d_exact) with
constant strain ``(d - d0)/L_e`` and the element-averaged section stiffness
(eq:average_section_stiffness, eq:element_potential).

Increments. The state is the array of nodal poses; the solvers move it by right increments
``G_k <- G_k Exp(Delta_k)`` (the body perturbation of docs/design.md). Internal forces and tangent
stiffness are the exact gradient and Hessian of ``Delta -> U(G Exp(Delta))`` at ``Delta = 0``: the
first-order part of ``d(Delta)`` is ``[-dexp_inv(d), dexp_inv(-d)]`` and the second-order part is
the degree-2 anchored card with the current ``d`` as anchor (eq:chi_d, eq:F_series,
eq:d_reversionn), its Magnus term ``Omega_2`` (eq:magnus2) by Gauss quadrature. Everything is
vectorized over elements.

Sign convention (one for the whole package): the static residual is
``r(Delta) = dU/dDelta - Q(Delta)`` with ``Q`` the generalized external force; equilibrium is
``r = 0`` (the negative of the d'Alembert residual eq:reduced_residual at rest). The tangent is
``dr/dDelta`` = internal stiffness + load stiffness.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import block_diag

from . import element as el
from . import lie
from .errors import InputError, NumericalFailure
from .kernels import kernel, se3
from .kernels.section import CHART_JUMP, relative_log_into

__all__ = [
    "Section",
    "BeamModel",
    "beam_from_poses",
    "straight_beam",
    "arc_beam",
    "strain_energy",
    "StrainBatch",
    "strain_batch",
    "strain_gradient",
    "coordinate_stiffness",
    "ElementChartError",
    "element_forces",
    "internal_force",
    "tangent_stiffness",
    "geometric_blocks",
    "NodalLoad",
    "SectionLoad",
    "DistributedLoad",
    "Gravity",
    "load_vector",
    "load_stiffness",
    "StaticOptions",
    "StaticResult",
    "StaticConvergenceError",
    "solve_static",
    "node_positions",
    "nodal_coordinates",
    "poses_from_coordinates",
    "section_twist_map",
    "element_mass",
    "mass_matrix",
    "rigid_body_mass",
    "Modes",
    "linear_modes",
    "BeamInputError",
    "section_momenta",
    "kinetic_energy",
    "DynamicOptions",
    "DynamicResult",
    "DynamicsDivergenceError",
    "simulate_dynamics",
]


class BeamInputError(InputError):
    """Non-physical beam data (the message names the component and element)."""


# --------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Section:
    """Sectional constitutive data in the section frame (x along the beam axis).

    Attributes
    ----------
    stiffness : ndarray, shape (6, 6)
        ``K`` with the work-conjugate ordering of the strain twist ``[gamma; k]``: axial and two
        shear strains, torsion and two bending curvatures (N and N m^2 blocks). Symmetric
        positive definite.
    mass : ndarray, shape (6, 6)
        Mass per unit length ``M`` for the section twist ``[v; w]`` at the reference axis:
        ``[[m I, -m c^], [m c^, J_rho]]`` (kg/m, kg m, kg m), kinetic energy ``1/2 xi^T M xi``.
    """

    stiffness: np.ndarray
    mass: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))

    def __post_init__(self):
        K = np.array(self.stiffness, dtype=float)
        M = np.array(self.mass, dtype=float)
        for name, A in (("stiffness", K), ("mass", M)):
            if A.shape != (6, 6) or not np.all(np.isfinite(A)):
                raise BeamInputError(f"section {name} must be a finite 6x6 matrix, got {A!r}")
            if np.abs(A - A.T).max() > 1e-9 * max(np.abs(A).max(), 1e-300):
                raise BeamInputError(f"section {name} must be symmetric")
        ev = np.linalg.eigvalsh(K)
        if ev.min() <= 1e-14 * max(ev.max(), 1e-300):
            raise BeamInputError(f"section stiffness must be positive definite, eigenvalues {ev}")
        evm = np.linalg.eigvalsh(M)
        if evm.min() < -1e-12 * max(evm.max(), 1e-300):
            raise BeamInputError(f"section mass must be positive semidefinite, eigenvalues {evm}")
        K.setflags(write=False)
        M.setflags(write=False)
        object.__setattr__(self, "stiffness", K)
        object.__setattr__(self, "mass", M)

    @classmethod
    def from_properties(
        cls,
        *,
        E: float,
        A: float,
        Iy: float,
        Iz: float,
        J: float,
        G: float | None = None,
        nu: float | None = None,
        ky: float = 5.0 / 6.0,
        kz: float = 5.0 / 6.0,
        rho: float = 0.0,
        elastic_centre: tuple[float, float] = (0.0, 0.0),
        shear_centre: tuple[float, float] = (0.0, 0.0),
        mass_centre: tuple[float, float] | None = None,
    ) -> "Section":
        """Section from engineering data (SI: Pa, m^2, m^4, kg/m^3, m).

        Axial and bending stiffness act at the elastic centre, shear and torsion at the shear
        centre, translational inertia at the mass centre (default: the elastic centre); offsets
        ``(y, z)`` in the section plane are moved to the reference axis by the twist adjoint
        ``[[I, -c^], [0, I]]`` (strain) and its transpose (stress), exactly as twists move.
        ``Iy, Iz`` are second moments about the section y and z axes, ``J`` the torsion constant.
        """
        if G is None:
            if nu is None:
                raise BeamInputError("section needs the shear modulus G or the Poisson ratio nu")
            G = E / (2.0 * (1.0 + nu))
        vals = {"E": E, "G": G, "A": A, "Iy": Iy, "Iz": Iz, "J": J, "ky": ky, "kz": kz}
        for k, v in vals.items():
            if not np.isfinite(v) or v <= 0:
                raise BeamInputError(f"section property {k} must be positive and finite, got {v}")
        if rho < 0 or not np.isfinite(rho):
            raise BeamInputError(f"section density rho must be non-negative, got {rho}")

        def shift(c):
            T = np.eye(6)
            T[:3, 3:] = -lie.skew(np.array([0.0, c[0], c[1]]))
            return T

        Kab = np.diag([E * A, 0.0, 0.0, 0.0, E * Iy, E * Iz])
        Kst = np.diag([0.0, ky * G * A, kz * G * A, G * J, 0.0, 0.0])
        Te, Ts = shift(elastic_centre), shift(shear_centre)
        K = Te.T @ Kab @ Te + Ts.T @ Kst @ Ts
        mc = elastic_centre if mass_centre is None else mass_centre
        Tm = shift(mc)
        Mc = np.diag([rho * A] * 3 + [rho * (Iy + Iz), rho * Iy, rho * Iz])
        M = Tm.T @ Mc @ Tm
        return cls(stiffness=K, mass=M)


# --------------------------------------------------------------------------------------------
# beam component (Model)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BeamModel:
    """Immutable description of one beam component.

    Attributes
    ----------
    name : str
    reference_poses : ndarray, shape (n+1, 4, 4)
        Nodal reference section poses ``G0_k`` in the component root frame (m).
    s : ndarray, shape (n+1,)
        Material coordinate of the nodes (m).
    d0 : ndarray, shape (n, 6)
        Reference relative logs of the elements (eq:d0).
    lengths : ndarray, shape (n,)
        Element lengths ``L_e = s_b - s_a`` (m).
    stiffness : ndarray, shape (n, 6, 6)
        Element-averaged section stiffness (eq:average_section_stiffness).
    mass : ndarray, shape (n, 6, 6)
        Element-averaged section mass per length.
    """

    name: str
    reference_poses: np.ndarray
    s: np.ndarray
    d0: np.ndarray
    lengths: np.ndarray
    stiffness: np.ndarray
    mass: np.ndarray

    @property
    def n_elements(self) -> int:
        return len(self.lengths)

    @property
    def n_nodes(self) -> int:
        return len(self.s)


def beam_from_poses(
    name: str,
    reference_poses: np.ndarray,
    section: Section | Callable[[float], Section],
    s: np.ndarray | None = None,
    *,
    n_gauss: int = 4,
) -> BeamModel:
    """Beam component from nodal reference poses and a (possibly varying) section.

    Parameters
    ----------
    name : str
        Component name, used in every error message.
    reference_poses : ndarray, shape (n+1, 4, 4)
        Reference section poses at the nodes; consecutive poses must differ by a rotation below pi.
    section : Section or callable ``s -> Section``
    s : ndarray, shape (n+1,), optional
        Material coordinates of the nodes (m); default: cumulative element lengths ``|d0|_v``
        along the reference interpolation (arc length of the exponential interpolation).
    n_gauss : int
        Gauss points per element for the section averages.
    """
    G0 = np.array(reference_poses, dtype=float)
    if G0.ndim != 3 or G0.shape[1:] != (4, 4) or len(G0) < 2:
        raise BeamInputError(f"beam {name!r}: reference poses must have shape (n+1, 4, 4) with n >= 1, got {G0.shape}")
    try:
        d0 = lie.log(lie.inverse(G0[:-1]) @ G0[1:])
    except ValueError as exc:
        raise BeamInputError(f"beam {name!r}: invalid reference poses: {exc}") from None
    chord = np.linalg.norm(d0[:, :3], axis=-1)
    if s is None:
        s = np.concatenate([[0.0], np.cumsum(chord)])
    s = np.asarray(s, dtype=float)
    if s.shape != (len(G0),):
        raise BeamInputError(f"beam {name!r}: s must have one value per node ({len(G0)}), got shape {s.shape}")
    L = np.diff(s)
    bad = np.flatnonzero(~(L > 0))
    if bad.size:
        raise BeamInputError(f"beam {name!r}: element {bad[0]} has non-positive length {L[bad[0]]:.3e} m")
    K = np.empty((len(L), 6, 6))
    M = np.empty((len(L), 6, 6))
    if isinstance(section, Section):
        K[:], M[:] = section.stiffness, section.mass
    else:
        x, w = np.polynomial.legendre.leggauss(n_gauss)
        for e in range(len(L)):  # model construction, not a hot path
            pts = s[e] + 0.5 * (x + 1.0) * L[e]
            try:
                secs = [section(float(p)) for p in pts]
            except BeamInputError as exc:
                raise BeamInputError(f"beam {name!r}, element {e}: {exc}") from None
            K[e] = 0.5 * sum(wi * sec.stiffness for wi, sec in zip(w, secs))
            M[e] = 0.5 * sum(wi * sec.mass for wi, sec in zip(w, secs))
    for arr in (G0, s, d0, L, K, M):
        arr.setflags(write=False)
    return BeamModel(name=name, reference_poses=G0, s=s, d0=d0, lengths=L, stiffness=K, mass=M)


def straight_beam(
    name: str, length: float, n_elements: int, section: Section | Callable[[float], Section], *, twist: float = 0.0
) -> BeamModel:
    """Straight beam along the root x axis, optionally pre-twisted by ``twist`` rad over its length."""
    if not length > 0:
        raise BeamInputError(f"beam {name!r}: length must be positive, got {length}")
    if n_elements < 1:
        raise BeamInputError(f"beam {name!r}: needs at least one element, got {n_elements}")
    s = np.linspace(0.0, length, n_elements + 1)
    x = np.zeros((n_elements + 1, 6))
    x[:, 0] = s
    x[:, 3] = twist * s / length
    return beam_from_poses(name, lie.exp(x), section, s)


def arc_beam(
    name: str, radius: float, angle: float, n_elements: int, section: Section | Callable[[float], Section]
) -> BeamModel:
    """Circular arc in the root x-y plane, starting at the origin tangent to x, centre at (0, R, 0)."""
    if not radius > 0 or not angle > 0:
        raise BeamInputError(f"beam {name!r}: radius and angle must be positive, got {radius}, {angle}")
    s = np.linspace(0.0, radius * angle, n_elements + 1)
    x = np.zeros((n_elements + 1, 6))
    x[:, 0] = s
    x[:, 5] = s / radius  # constant curvature about z: Exp of a constant strain is the exact arc
    return beam_from_poses(name, lie.exp(x), section, s)


def nodal_coordinates(model: BeamModel, poses: np.ndarray) -> np.ndarray:
    """Nodal coordinates ``q_k = Log(G0_k^-1 G_k)`` ``(n+1, 6)`` of poses ``G_k = G0_k Exp(q_k)`` (eq:endpoint_poses)."""
    return lie.log(lie.inverse(model.reference_poses) @ np.asarray(poses, dtype=float))


def poses_from_coordinates(model: BeamModel, q: np.ndarray) -> np.ndarray:
    """Nodal poses ``G_k = G0_k Exp(q_k)`` ``(n+1, 4, 4)`` from nodal coordinates ``(n+1, 6)``."""
    return model.reference_poses @ lie.exp(q)


def node_positions(poses: np.ndarray) -> np.ndarray:
    """Positions ``(n+1, 3)`` of nodal poses ``(n+1, 4, 4)`` (m)."""
    return np.asarray(poses)[..., :3, 3]


# --------------------------------------------------------------------------------------------
# potential, internal force, tangent stiffness
# --------------------------------------------------------------------------------------------

# Gauss-Legendre nodes of the Omega_2 double integral: 6 x 6 points reproduce it to round-off
# (1e-15) for element rotations up to about 1 rad
_XQ, _WQ = np.polynomial.legendre.leggauss(6)
_TQ, _WQ = 0.5 * (_XQ + 1.0), 0.5 * _WQ


_CHUNK = 256  # elements per vectorized block: keeps the working set in cache (linear scaling)


def _relative_logs(model: BeamModel, poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.shape != (model.n_nodes, 4, 4):
        raise BeamInputError(f"beam {model.name!r}: expected {model.n_nodes} nodal poses, got shape {poses.shape}")
    try:
        d = lie.log(lie.inverse(poses[:-1]) @ poses[1:])
    except ValueError as exc:
        raise BeamInputError(f"beam {model.name!r}: invalid nodal poses: {exc}") from None
    jump = np.linalg.norm(d[:, 3:] - model.d0[:, 3:], axis=-1)
    if np.any(jump > np.pi):
        e = int(np.argmax(jump))
        raise BeamInputError(
            f"beam {model.name!r}, element {e}: relative rotation left the log chart around its reference "
            f"({jump[e]:.3f} rad from d0); refine the mesh"
        )
    return d


def strain_energy(model: BeamModel, poses: np.ndarray) -> float:
    """Strain energy ``U = sum_e 1/(2 L_e) dd_e^T K_e dd_e`` (eq:element_potential), J.

    Depends on relative nodal poses only (eq:local_potential_result).
    """
    return _element_forces(model, poses)[2]


def element_forces(model: BeamModel, d: np.ndarray):
    """Per-element first-order data: ``(J_a, J_b, g)`` with ``g = K (d - d0) / L`` ``(n, 6)``.

    ``J_a = -dexp_inv(d)``, ``J_b = dexp_inv(-d)`` are the derivatives of ``d`` with respect to
    right increments of the end poses (eq:d_exact differentiated at zero increment).
    """
    g = np.einsum("eij,ej->ei", model.stiffness, d - model.d0) / model.lengths[:, None]
    return -lie.dexp_inv(d), lie.dexp_inv(-d), g


def _element_forces(model: BeamModel, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Every element's start- and end-node forces ``(E, 6)`` and the strain energy, from the nodal poses."""
    d = np.ascontiguousarray(_relative_logs(model, poses))
    fa, fb, energy = np.zeros((model.n_elements, 6)), np.zeros((model.n_elements, 6)), np.zeros(1)
    element_forces_kernel(
        d, _read_only(model.d0), _read_only(model.stiffness), _read_only(model.lengths), fa, fb, energy
    )
    return fa, fb, float(energy[0])


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only C-contiguous float64 view of ``a`` (one array type for the kernel, whatever the model's flags)."""
    v = np.ascontiguousarray(a, dtype=np.float64).view()
    v.setflags(write=False)
    return v


def internal_force(model: BeamModel, poses: np.ndarray) -> np.ndarray:
    """Gradient of the strain energy with respect to nodal right increments, shape ``(n+1, 6)`` (N, N m);
    element by element :func:`element_forces_into` (the strain-energy kernel the simulator shares)."""
    fa, fb, _ = _element_forces(model, poses)
    f = np.zeros((model.n_nodes, 6))
    f[:-1] += fa
    f[1:] += fb
    return f


def geometric_blocks(d: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Geometric (stress) part of the element tangent stiffness: the Hessian of ``g . d2(Delta)`` per element.

    ``d2`` is the degree-2 part of ``Log(Exp(-x) Exp(d) Exp(y))`` in ``Delta = (x, y)``:
    ``d2 = -1/2 F1^-1 [A0 x, r] - F1^-1 Omega_2(F1^-1 r, F1^-1 r)`` with ``r = y - A0 x``,
    ``A0 = Ad(Exp(-d))``, ``F1 = dexp_{-d}`` and ``Omega_2`` of eq:magnus2 (Gauss quadrature).
    :func:`tangent_stiffness` adds it to the material part ``J^T K J / L``.

    Parameters
    ----------
    d : ndarray, shape (n, 6)
        Current relative logs of the elements (m, rad).
    g : ndarray, shape (n, 6)
        Element stress resultants ``K (d - d0) / L`` (N, N m).

    Returns
    -------
    ndarray, shape (n, 12, 12)
        Symmetric blocks on the element's end increments ``(x, y)`` (N/m, N, N m by block).
    """
    n = len(d)
    f = el.se3_structure_constants()
    F1inv = lie.dexp_inv(-d)
    h = np.einsum("eji,ej->ei", F1inv, g)  # F1^-T g
    S = np.einsum("ec,cij->eij", h, f)  # h . [u, v] = u^T S v
    A0 = lie.Ad(lie.exp(-d))
    # Omega_2: h . Omega_2(e, e) = e^T W e, W = 1/2 int_0^1 int_0^t1 A(t1)^T S A(t2) dt2 dt1
    t1 = _TQ
    A1 = lie.Ad(lie.exp(-t1[None, :, None] * d[:, None, :]))  # (n, q, 6, 6)
    B = np.zeros_like(A1)  # sum_j w_j A(t1 tau_j), accumulated to keep memory linear in n
    for tau, w in zip(_TQ, _WQ):
        B += w * lie.Ad(lie.exp(-(tau * t1)[None, :, None] * d[:, None, :]))
    A1t = np.swapaxes(A1, -1, -2) * (0.5 * _WQ * t1)[None, :, None, None]
    W = (A1t @ (S[:, None] @ B)).sum(axis=1)
    # Delta = (x, y): P Delta = A0 x, R Delta = y - A0 x
    eye = np.broadcast_to(np.eye(6), (n, 6, 6))
    P = np.concatenate([A0, np.zeros((n, 6, 6))], axis=-1)
    R = np.concatenate([-A0, eye], axis=-1)
    E = F1inv @ R  # e = F1^-1 r
    Q = -0.5 * np.swapaxes(P, -1, -2) @ S @ R - np.swapaxes(E, -1, -2) @ W @ E
    return Q + np.swapaxes(Q, -1, -2)


def tangent_stiffness(model: BeamModel, poses: np.ndarray, *, element_blocks: bool = False):
    """Hessian of the strain energy with respect to nodal right increments.

    ``H_e = J^T K J / L_e + d^2(g . d2)`` per element (material and geometric parts), assembled
    into a sparse symmetric block-tridiagonal matrix of size ``6(n+1)``; exact at any configuration.

    Parameters
    ----------
    element_blocks : bool
        Return the ``(n, 12, 12)`` element matrices instead of the assembled matrix.
    """
    d = _relative_logs(model, poses)
    H = np.empty((model.n_elements, 12, 12))
    for a in range(0, model.n_elements, _CHUNK):
        sl = slice(a, a + _CHUNK)
        g = np.einsum("eij,ej->ei", model.stiffness[sl], d[sl] - model.d0[sl]) / model.lengths[sl, None]
        J = np.concatenate([-lie.dexp_inv(d[sl]), lie.dexp_inv(-d[sl])], axis=-1)
        KJ = model.stiffness[sl] @ J / model.lengths[sl, None, None]
        H[sl] = np.swapaxes(J, -1, -2) @ KJ + geometric_blocks(d[sl], g)
    if element_blocks:
        return H
    return _assemble(H, model.n_nodes)


def _assemble(blocks: np.ndarray, n_nodes: int) -> sp.csr_matrix:
    """Assemble element matrices ``(n, 12, 12)`` of consecutive node pairs into ``(6N, 6N)``.

    Built directly in block-sparse-row form (block tridiagonal), so assembly is linear in ``n``.
    """
    aa, ab, ba, bb = blocks[:, :6, :6], blocks[:, :6, 6:], blocks[:, 6:, :6], blocks[:, 6:, 6:]
    diag = np.zeros((n_nodes, 6, 6))
    diag[:-1] += aa
    diag[1:] += bb
    # block row i holds (i, i-1), (i, i), (i, i+1) where they exist
    data = np.empty((3 * n_nodes - 2, 6, 6))
    indices = np.empty(3 * n_nodes - 2, dtype=np.int64)
    counts = np.full(n_nodes, 3)
    counts[0] = counts[-1] = 2
    indptr = np.concatenate([[0], np.cumsum(counts)])
    start = indptr[:-1]
    rows = np.arange(n_nodes)
    # lower blocks (rows 1..N-1): element i-1, block (b, a)
    lo = start[1:]
    data[lo], indices[lo] = ba, rows[:-1]
    dg = start + (rows > 0)
    data[dg], indices[dg] = diag, rows
    up = dg[:-1] + 1
    data[up], indices[up] = ab, rows[1:]
    return sp.bsr_matrix((data, indices, indptr), shape=(6 * n_nodes, 6 * n_nodes)).tocsr()


# --------------------------------------------------------------------------------------------
# inertia
# --------------------------------------------------------------------------------------------

_XM, _WM = np.polynomial.legendre.leggauss(4)
_LM, _WM = 0.5 * (_XM + 1.0), 0.5 * _WM


def section_twist_map(d: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """``Y(lam)`` with ``xi(lam) = Y(lam) [V_a; V_b]``, shape ``(n, q, 6, 12)`` (eq:section_twist_reduced).

    The section twist inside an element from the nodal body twists ``V_a, V_b`` (fixed root):
    ``G(lam) = G_a Exp(lam d)`` gives ``xi = Ad(Exp(-lam d)) V_a + lam dexp_{-lam d} d_dot`` with
    ``d_dot = -dexp_inv(d) V_a + dexp_inv(-d) V_b``; this is ``Y_sigma`` of eq:sigma_operators
    anchored at the current configuration.

    Parameters
    ----------
    d : ndarray, shape (n, 6)
        Current relative logs.
    lam : ndarray, shape (q,) or (n, q)
        Element coordinates (shared by all elements, or per element).
    """
    lam = np.broadcast_to(np.asarray(lam, dtype=float), (len(d), np.shape(lam)[-1]))
    x = lam[:, :, None] * d[:, None, :]  # (n, q, 6)
    Ja, Jb = -lie.dexp_inv(d), lie.dexp_inv(-d)
    Jr = lam[:, :, None, None] * lie.dexp(-x)
    Ya = lie.Ad(lie.exp(-x)) + Jr @ Ja[:, None]
    Yb = Jr @ Jb[:, None]
    return np.concatenate([Ya, Yb], axis=-1)


def element_mass(model: BeamModel, poses: np.ndarray) -> np.ndarray:
    """Consistent element mass matrices ``L_e int_0^1 Y^T M Y dlam`` ``(n, 12, 12)`` for nodal body twists.

    Kinetic energy ``T = 1/2 V^T M(G) V`` with ``V`` the stacked nodal body twists (eq:lag_density,
    eq:reduced_inertia); 4-point Gauss quadrature along each element.
    """
    d = _relative_logs(model, poses)
    Y = section_twist_map(d, _LM)
    MY = model.mass[:, None] @ Y
    Yt = np.swapaxes(Y, -1, -2) * (_WM[None, :] * model.lengths[:, None])[:, :, None, None]
    return (Yt @ MY).sum(axis=1)


def mass_matrix(model: BeamModel, poses: np.ndarray) -> sp.csr_matrix:
    """Assembled mass matrix ``(6(n+1), 6(n+1))`` for nodal body twists (kg, kg m, kg m^2 blocks)."""
    return _assemble(element_mass(model, poses), model.n_nodes)


def rigid_body_mass(model: BeamModel, poses: np.ndarray | None = None) -> np.ndarray:
    """6x6 spatial inertia of the component moving rigidly with its root frame.

    With root twist ``V_B`` the nodal body twists are ``V_k = Ad(G_k^-1) V_B``; the result is
    ``T^T M T`` in Pinocchio's ``Inertia.matrix()`` convention (linear part first, root frame).
    """
    poses = np.asarray(model.reference_poses if poses is None else poses)
    T = lie.Ad(lie.inverse(poses)).reshape(-1, 6)  # (6(n+1), 6)
    return T.T @ (mass_matrix(model, poses) @ T)


@dataclass
class Modes:
    """Linear modes about a configuration: ``K phi = omega^2 M phi`` on the free nodes."""

    frequencies_hz: np.ndarray
    shapes: np.ndarray  # (n_modes, n+1, 6) nodal increments


def linear_modes(
    model: BeamModel, poses: np.ndarray | None = None, *, n_modes: int = 6, fixed_nodes: Sequence[int] = (0,)
) -> Modes:
    """Natural frequencies (Hz) and mode shapes about ``poses`` (default: the reference state).

    Uses the exact tangent stiffness and the consistent mass matrix (dense generalized
    symmetric eigenproblem on the free degrees of freedom).
    """
    import scipy.linalg as sla

    poses = np.asarray(model.reference_poses if poses is None else poses)
    N = model.n_nodes
    mask = np.ones((N, 6), dtype=bool)
    for k in fixed_nodes:
        _check_node(model, k)
        mask[k] = False
    free = np.flatnonzero(mask.reshape(-1))
    K = tangent_stiffness(model, poses).toarray()[np.ix_(free, free)]
    M = mass_matrix(model, poses).toarray()[np.ix_(free, free)]
    if np.linalg.eigvalsh(M).min() <= 0:
        raise BeamInputError(f"beam {model.name!r}: the mass matrix is singular (a section without mass?)")
    n_modes = min(n_modes, len(free))
    w2, phi = sla.eigh(0.5 * (K + K.T), 0.5 * (M + M.T), subset_by_index=[0, n_modes - 1])
    shapes = np.zeros((n_modes, N * 6))
    shapes[:, free] = phi.T
    return Modes(frequencies_hz=np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi), shapes=shapes.reshape(n_modes, N, 6))


def section_momenta(model: BeamModel, poses: np.ndarray, velocities: np.ndarray):
    """Section twists and momenta at the quadrature points: ``(Y, xi, mu)``.

    ``xi = Y V`` (eq:section_twist_reduced) and ``mu = M xi`` (eq:lag_density) with ``Y`` of
    shape ``(n, q, 6, 12)``, ``xi, mu`` of shape ``(n, q, 6)``.
    """
    d = _relative_logs(model, poses)
    Y = section_twist_map(d, _LM)
    Ve = np.concatenate([velocities[:-1], velocities[1:]], axis=-1)  # (n, 12)
    xi = np.einsum("eqij,ej->eqi", Y, Ve)
    mu = np.einsum("eij,eqj->eqi", model.mass, xi)
    return Y, xi, mu


def kinetic_energy(model: BeamModel, poses: np.ndarray, velocities: np.ndarray) -> float:
    """``T = 1/2 int xi^T M xi ds`` (eq:lag_density), J; ``velocities`` are nodal body twists ``(n+1, 6)``."""
    _, xi, mu = section_momenta(model, poses, velocities)
    return float(0.5 * np.einsum("q,e,eqi,eqi->", _WM, model.lengths, xi, mu))


def _pull_back(model: BeamModel, Y: np.ndarray, density: np.ndarray) -> np.ndarray:
    """``int Y^T w ds`` of a section wrench density ``(n, q, 6)`` onto the nodes ``(n+1, 6)``."""
    fe = np.einsum("eqji,eqj->ei", Y * (_WM[None, :] * model.lengths[:, None])[:, :, None, None], density)
    out = np.zeros((model.n_nodes, 6))
    out[:-1] += fe[:, :6]
    out[1:] += fe[:, 6:]
    return out


# --------------------------------------------------------------------------------------------
# loads
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NodalLoad:
    """A point wrench at a node (N, N m).

    Attributes
    ----------
    node : int
    force, moment : array_like, shape (3,)
        In the component root frame when ``follower`` is false (dead load, fixed direction);
        in the node's section frame when ``follower`` is true (turns with the section).
    follower : bool
    """

    node: int
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    follower: bool = False


def _load_body_wrench(load: NodalLoad, pose: np.ndarray) -> np.ndarray:
    w = np.concatenate([np.asarray(load.force, dtype=float), np.asarray(load.moment, dtype=float)])
    if load.follower:
        return w
    R = pose[:3, :3]
    return np.concatenate([R.T @ w[:3], R.T @ w[3:]])


@dataclass(frozen=True)
class SectionLoad:
    """A point wrench at any material point: section ``s`` (m) and offset in the section frame (m).

    ``force`` and ``moment`` (N, N m) are in the root frame (dead) or in the section frame
    (``follower``); the force acts at the offset point ``G(s) offset``.
    """

    s: float
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    follower: bool = False
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DistributedLoad:
    """Force and moment per unit length (N/m, N m/m) over ``[s_start, s_end]`` (default: the whole beam)."""

    force_density: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment_density: tuple[float, float, float] = (0.0, 0.0, 0.0)
    follower: bool = False
    s_start: float | None = None
    s_end: float | None = None


@dataclass(frozen=True)
class Gravity:
    """Uniform gravitational acceleration in the root frame (m/s^2), acting at each section's mass centre."""

    acceleration: tuple[float, float, float] = (0.0, 0.0, -9.81)


Load = NodalLoad | SectionLoad | DistributedLoad | Gravity


def _section_samples(model: BeamModel, loads: Sequence) -> tuple:
    """Point wrenches inside elements: ``(element, lam, offset, force, moment, follower)`` arrays."""
    el_, lam_, off_, f_, m_, fol_ = [], [], [], [], [], []
    x, w = np.polynomial.legendre.leggauss(4)
    for load in loads:
        if isinstance(load, SectionLoad):
            if not (model.s[0] <= load.s <= model.s[-1]):
                raise BeamInputError(
                    f"beam {model.name!r}: load at s = {load.s} m outside [{model.s[0]}, {model.s[-1]}]"
                )
            e = int(np.clip(np.searchsorted(model.s, load.s, side="right") - 1, 0, model.n_elements - 1))
            el_.append(e)
            lam_.append((load.s - model.s[e]) / model.lengths[e])
            off_.append(load.offset)
            f_.append(load.force)
            m_.append(load.moment)
            fol_.append(load.follower)
        elif isinstance(load, (DistributedLoad, Gravity)):
            if isinstance(load, Gravity):
                a, b = model.s[0], model.s[-1]
                mass = model.mass[:, 0, 0]
                centre = lie.unskew(model.mass[:, 3:, :3]) / np.where(mass > 0, mass, 1.0)[:, None]
            else:
                a = model.s[0] if load.s_start is None else load.s_start
                b = model.s[-1] if load.s_end is None else load.s_end
                if not (model.s[0] <= a < b <= model.s[-1]):
                    raise BeamInputError(
                        f"beam {model.name!r}: distributed load range [{a}, {b}] m is not inside the beam"
                    )
            for e in range(model.n_elements):  # load description, not a hot path
                lo, hi = max(a, model.s[e]), min(b, model.s[e + 1])
                if hi <= lo:
                    continue
                pts = lo + 0.5 * (x + 1.0) * (hi - lo)
                wts = 0.5 * w * (hi - lo)
                for p, wt in zip(pts, wts):
                    el_.append(e)
                    lam_.append((p - model.s[e]) / model.lengths[e])
                    if isinstance(load, Gravity):
                        off_.append(tuple(centre[e]))
                        f_.append(tuple(wt * model.mass[e, 0, 0] * np.asarray(load.acceleration, dtype=float)))
                        m_.append((0.0, 0.0, 0.0))
                        fol_.append(False)
                    else:
                        off_.append((0.0, 0.0, 0.0))
                        f_.append(tuple(wt * np.asarray(load.force_density, dtype=float)))
                        m_.append(tuple(wt * np.asarray(load.moment_density, dtype=float)))
                        fol_.append(load.follower)
        elif not isinstance(load, NodalLoad):
            raise BeamInputError(f"beam {model.name!r}: unknown load type {type(load).__name__}")
    return (
        np.array(el_, dtype=int),
        np.array(lam_, dtype=float),
        np.array(off_, dtype=float).reshape(-1, 3),
        np.array(f_, dtype=float).reshape(-1, 3),
        np.array(m_, dtype=float).reshape(-1, 3),
        np.array(fol_, dtype=bool),
    )


def _sample_wrenches(model, poses, samples, scale):
    """Body wrenches at the section reference points and the maps ``Y`` of the samples."""
    e, lam, off, f, m, fol = samples
    d = _relative_logs(model, poses)[e]
    G = poses[e] @ lie.exp(lam[:, None] * d)
    R = G[:, :3, :3]
    fb = np.where(fol[:, None], f, np.einsum("kji,kj->ki", R, f)) * scale
    mb = np.where(fol[:, None], m, np.einsum("kji,kj->ki", R, m)) * scale
    wrench = np.concatenate([fb, mb + np.cross(off, fb)], axis=-1)
    Y = section_twist_map(d, lam[:, None])  # (k, 1, 6, 12) per sample
    return wrench, Y[:, 0] if len(e) else np.zeros((0, 6, 12))


def load_vector(model: BeamModel, poses: np.ndarray, loads: Sequence, scale: float = 1.0) -> np.ndarray:
    """Generalized external force on nodal right increments, ``(n+1, 6)`` (N, N m).

    Nodal loads contribute their body wrench; loads inside elements contribute ``Y(lam)^T w``
    (eq:section_twist_reduced transposed: the virtual work of the section wrench).
    """
    Q = np.zeros((model.n_nodes, 6))
    for load in loads:
        if isinstance(load, NodalLoad):
            _check_node(model, load.node)
            Q[load.node] += scale * _load_body_wrench(load, poses[load.node])
    samples = _section_samples(model, loads)
    if len(samples[0]):
        w, Y = _sample_wrenches(model, poses, samples, scale)
        qe = np.einsum("kji,kj->ki", Y, w)
        np.add.at(Q, samples[0], qe[:, :6])
        np.add.at(Q, samples[0] + 1, qe[:, 6:])
    return Q


def _wrench_stiffness(w: np.ndarray, follower: np.ndarray) -> np.ndarray:
    """``-dQ/dDelta`` of body wrenches ``(k, 6)`` at their own section increment, ``(k, 6, 6)``."""
    fh, mh = lie.skew(w[:, :3]), lie.skew(w[:, 3:])
    K = np.zeros((len(w), 6, 6))
    K[:, :3, 3:] = 0.5 * fh
    K[:, 3:, :3] = 0.5 * fh
    K[:, 3:, 3:] = 0.5 * mh
    dead = ~np.asarray(follower, dtype=bool)
    K[dead, :3, 3:] -= fh[dead]
    K[dead, 3:, 3:] -= mh[dead]
    return K


def load_stiffness(model: BeamModel, poses: np.ndarray, loads: Sequence, scale: float = 1.0) -> sp.csr_matrix:
    """``-dQ/dDelta`` of :func:`load_vector` at zero increment, sparse ``(6(n+1), 6(n+1))``.

    With ``Q(Delta) = dexp_{-Delta}^T w_b(Delta)`` and the body wrench ``w_b`` of the load:
    follower ``-dQ/dDelta = 1/2 ad^T(.) w``; dead loads add the rotation of ``w_b`` with the
    section. Exact for nodal loads; for loads inside elements the wrench part is mapped by
    ``Y^T (.) Y`` and the variation of ``Y`` itself is left out (the Newton iteration still
    converges, linearly in that term).
    """
    N = model.n_nodes
    nodal = [ld for ld in loads if isinstance(ld, NodalLoad)]
    blocks = np.zeros((N, 6, 6))
    if nodal:
        w = np.stack([scale * _load_body_wrench(ld, poses[ld.node]) for ld in nodal])
        Kn = _wrench_stiffness(w, np.array([ld.follower for ld in nodal]))
        np.add.at(blocks, np.array([ld.node for ld in nodal]), Kn)
    idx = (6 * np.arange(N))[:, None] + np.arange(6)[None, :]
    rows = [np.broadcast_to(idx[:, :, None], (N, 6, 6)).reshape(-1)]
    cols = [np.broadcast_to(idx[:, None, :], (N, 6, 6)).reshape(-1)]
    vals = [blocks.reshape(-1)]
    samples = _section_samples(model, loads)
    if len(samples[0]):
        w, Y = _sample_wrenches(model, poses, samples, scale)
        Ke = np.swapaxes(Y, -1, -2) @ _wrench_stiffness(w, samples[5]) @ Y  # (k, 12, 12)
        dof = (6 * samples[0])[:, None] + np.arange(12)[None, :]
        rows.append(np.broadcast_to(dof[:, :, None], Ke.shape).reshape(-1))
        cols.append(np.broadcast_to(dof[:, None, :], Ke.shape).reshape(-1))
        vals.append(Ke.reshape(-1))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(6 * N, 6 * N))


def _check_node(model: BeamModel, node: int) -> None:
    if not 0 <= int(node) < model.n_nodes:
        raise BeamInputError(f"beam {model.name!r}: load at node {node}, but nodes are 0..{model.n_nodes - 1}")


# --------------------------------------------------------------------------------------------
# static solver
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StaticOptions:
    """Newton solver with adaptive load stepping.

    Attributes
    ----------
    initial_steps : int
        The load is applied in this many equal increments to start with.
    max_iterations : int
        Newton iterations per load step before the step is halved.
    tolerance : float
        Convergence when the residual norm is below ``tolerance`` times the larger of the
        external force (the norm of the full load vector, or 1 when it vanishes) and the internal
        force ...
    increment_tolerance : float
        ... or when the largest Newton increment is below this fraction of the beam length (m)
        or rad: with quadratic convergence the remaining error is then of its square.
    divergence_factor : float
        A step is abandoned (and retried at half size) when the residual exceeds this multiple
        of its initial value.
    min_step : float
        Smallest load-factor increment before giving up.
    fixed_nodes : tuple of int
        Clamped nodes (all six increments fixed); default the root node 0.
    """

    initial_steps: int = 1
    max_iterations: int = 20
    tolerance: float = 1e-10
    increment_tolerance: float = 1e-10
    divergence_factor: float = 1e8
    min_step: float = 1e-4
    fixed_nodes: tuple[int, ...] = (0,)


@dataclass
class StaticResult:
    """Equilibrium poses and the solver history."""

    poses: np.ndarray
    load_factor: float
    steps: int
    iterations: int
    residual_norm: float


class StaticConvergenceError(NumericalFailure, RuntimeError):
    """The Newton solver stopped before the full load; carries the last converged state."""

    def __init__(self, message: str, result: StaticResult):
        super().__init__(message)
        self.result = result


def _residual_and_tangent(model, poses, loads, lam, free):
    f_int = internal_force(model, poses).reshape(-1)
    r = f_int - load_vector(model, poses, loads, lam).reshape(-1)
    K = tangent_stiffness(model, poses) + load_stiffness(model, poses, loads, lam)
    return r[free], K[free][:, free], float(np.linalg.norm(f_int[free]))


def solve_static(
    model: BeamModel,
    loads: Sequence[NodalLoad],
    options: StaticOptions = StaticOptions(),
    initial_poses: np.ndarray | None = None,
) -> StaticResult:
    """Static equilibrium under ``loads`` by Newton's method on the nodal poses.

    Each iteration solves ``K Delta = -r`` for the free nodes and updates ``G_k <- G_k Exp(Delta_k)``
    (quadratic convergence: ``K`` is the exact derivative of ``r`` in these increments). The
    load factor goes from 0 to 1 in steps that halve on failure and grow after easy steps.

    Raises
    ------
    StaticConvergenceError
        When the step falls below ``options.min_step``; ``.result`` holds the last converged
        state and its load factor.
    """
    poses = np.array(model.reference_poses if initial_poses is None else initial_poses, dtype=float)
    N = model.n_nodes
    for k in options.fixed_nodes:
        _check_node(model, k)
    mask = np.ones((N, 6), dtype=bool)
    mask[list(options.fixed_nodes)] = False
    free = np.flatnonzero(mask.reshape(-1))
    f_ref = np.linalg.norm(load_vector(model, poses, loads)) or 1.0
    length_scale = float(model.s[-1] - model.s[0])
    lam, step = 0.0, 1.0 / max(1, options.initial_steps)
    steps = iterations = 0
    rnorm = 0.0
    while lam < 1.0 - 1e-15:
        target = min(1.0, lam + step)
        trial = poses.copy()
        converged = False
        r, K, _ = _residual_and_tangent(model, trial, loads, target, free)
        r0 = rnorm = float(np.linalg.norm(r))
        for _ in range(options.max_iterations):
            try:
                dx = spla.spsolve(K.tocsc(), -r)
            except RuntimeError:
                break
            if not np.all(np.isfinite(dx)):
                break
            iterations += 1
            delta = np.zeros((N, 6))
            delta.reshape(-1)[free] = dx
            try:
                trial = trial @ lie.exp(delta)
                r, K, f_int = _residual_and_tangent(model, trial, loads, target, free)
            except (BeamInputError, ValueError):
                break
            rnorm = float(np.linalg.norm(r))
            # relative to the external and internal force levels; a Newton increment below the
            # increment tolerance also ends it (the remaining error is of its square)
            if (
                rnorm < options.tolerance * max(f_ref, f_int)
                or np.abs(dx).max() < options.increment_tolerance * length_scale
            ):
                converged = True
                break
            if rnorm > options.divergence_factor * max(r0, f_ref):
                break  # diverging: retry with a smaller load step
        if converged:
            poses, lam = trial, target
            steps += 1
            step = min(1.5 * step, 1.0)
        else:
            step *= 0.5
            if step < options.min_step:
                result = StaticResult(poses, lam, steps, iterations, rnorm)
                raise StaticConvergenceError(
                    f"beam {model.name!r}: Newton did not converge beyond load factor {lam:.6f} "
                    f"(step fell below {options.min_step:g}; last residual {rnorm:.3e})",
                    result,
                )
    return StaticResult(poses, lam, steps, iterations, rnorm)


# --------------------------------------------------------------------------------------------
# dynamics
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DynamicOptions:
    """Implicit Lie-group midpoint integrator (second order, symmetric, no numerical damping).

    Attributes
    ----------
    dt : float
        Time step (s).
    t_end : float
        End time (s).
    tolerance : float
        Relative tolerance of the step equations (residual over the inertial and internal force levels).
    increment_tolerance : float
        ... or the step ends when the displacement update ``dt |dV|`` is below this fraction of
        the beam length.
    max_iterations : int
        Newton iterations of a step before the run stops with a diagnosis.
    fixed_nodes : tuple of int
        Clamped nodes.
    record_every : int
        Keep every k-th state in the result.
    """

    dt: float = 1e-3
    t_end: float = 1.0
    tolerance: float = 1e-9
    increment_tolerance: float = 1e-13
    max_iterations: int = 60
    fixed_nodes: tuple[int, ...] = (0,)
    record_every: int = 1


@dataclass
class DynamicResult:
    """Time histories: ``t (m,)``, ``poses (m, n+1, 4, 4)``, ``velocities (m, n+1, 6)``, energies (J)."""

    t: np.ndarray
    poses: np.ndarray
    velocities: np.ndarray
    kinetic: np.ndarray
    strain: np.ndarray
    external_work: np.ndarray
    iterations: int


class DynamicsDivergenceError(NumericalFailure, RuntimeError):
    """A time step could not be solved; ``.result`` holds everything computed before it."""

    def __init__(self, message: str, result: DynamicResult):
        super().__init__(message)
        self.result = result


_XS, _WS = np.polynomial.legendre.leggauss(4)
_SS, _WS = 0.5 * (_XS + 1.0), 0.5 * _WS


def _path_average_jacobian(model: BeamModel, G: np.ndarray, step: np.ndarray) -> np.ndarray:
    """``int_0^1 [J_a, J_b](G Exp(s step)) ds`` per element ``(n, 6, 12)`` (4-point Gauss).

    Along the path ``G(s) = G Exp(s step)`` the right-increment derivative is ``step``, so
    ``d(1) - d(0) = (int J ds) step``: paired with ``K (dd_n + dd_{n+1}) / 2L`` this is a discrete
    gradient of the strain energy (``U_{n+1} - U_n`` = force . step, to quadrature accuracy).
    """
    out = np.zeros((model.n_elements, 6, 12))
    for s_k, w_k in zip(_SS, _WS):
        d = _relative_logs(model, G @ lie.exp(s_k * step))
        out += w_k * np.concatenate([-lie.dexp_inv(d), lie.dexp_inv(-d)], axis=-1)
    return out


def _rank_one_correction(Y: np.ndarray, Ve: np.ndarray, xi_bar: np.ndarray) -> np.ndarray:
    """``(xi_bar - Y V) V^T / |V|^2`` per element and quadrature point (zero where ``V`` vanishes).

    Makes the discrete inertial force do exactly the work ``xi_bar . (mu_{n+1} - mu_n)`` =
    ``T_{n+1} - T_n`` on the step; the correction is of second order in the step.
    """
    v2 = np.einsum("ei,ei->e", Ve, Ve)
    safe = np.where(v2 > 0, v2, 1.0)
    defect = xi_bar - np.einsum("eqij,ej->eqi", Y, Ve)
    corr = defect[..., :, None] * Ve[:, None, None, :] / safe[:, None, None, None]
    corr[v2 == 0] = 0.0
    return corr


def simulate_dynamics(
    model: BeamModel,
    load_history: Callable[[float], Sequence[NodalLoad]],
    options: DynamicOptions = DynamicOptions(),
    initial_poses: np.ndarray | None = None,
    initial_velocities: np.ndarray | None = None,
) -> DynamicResult:
    """Full-order nonlinear dynamics of a beam with a fixed root (eq:EP, eq:reduced_inertia).

    Scheme (energy-conserving midpoint on the Lie group): with ``V_m = (V_n + V_{n+1})/2``,
    ``G_{n+1} = G_n Exp(h V_m)`` and ``G_m = G_n Exp(h V_m / 2)``, the step solves the d'Alembert
    residual (eq:reduced_residual, in the sign convention of :func:`solve_static`)

        ``int Y_hat^T [(mu_{n+1} - mu_n)/h - ad_{xi_bar}^T mu_bar] ds + f_U - Q(G_m, t_m) = 0``

    the discrete form of ``R_T = int Y^T (ad*_xi mu - mu_dot) ds`` (eq:reduced_inertia), with
    section momenta ``mu = M Y(G) V`` at the quadrature points, ``xi_bar`` the mean of the section
    twists, ``mu_bar = M xi_bar``, ``Y_hat = Y(G_m)`` corrected so that ``Y_hat V_m = xi_bar``,
    and ``f_U`` the discrete gradient of the strain energy (:func:`_path_average_jacobian`). The
    step then conserves ``T + U`` exactly up to the external work ``Q . h V_m`` and quadrature
    round-off (the convective term does no work), which keeps stiff axial and shear modes stable
    where the plain midpoint rule is not; it is second-order accurate and time-symmetric (no
    numerical damping). Modified Newton iterations use ``M(G_m)/h + (h/4) K_T(G_m)``, refactored
    when the residual contracts by less than a factor 4.

    Raises
    ------
    DynamicsDivergenceError
        When a step does not converge or the state becomes invalid; carries the states so far.
    """
    h, N = float(options.dt), model.n_nodes
    if not h > 0 or not options.t_end > 0:
        raise BeamInputError(f"beam {model.name!r}: dt and t_end must be positive, got {options.dt}, {options.t_end}")
    G = np.array(model.reference_poses if initial_poses is None else initial_poses, dtype=float)
    V = np.zeros((N, 6)) if initial_velocities is None else np.array(initial_velocities, dtype=float)
    mask = np.ones((N, 6), dtype=bool)
    for k in options.fixed_nodes:
        _check_node(model, k)
        mask[k] = False
    V[~mask] = 0.0
    free = np.flatnonzero(mask.reshape(-1))
    n_steps = int(round(options.t_end / h))
    length_scale = float(model.s[-1] - model.s[0])
    rec_t, rec_G, rec_V, rec_T, rec_U, rec_W = [], [], [], [], [], []
    work = 0.0
    iterations = 0

    def record(t, G, V):
        rec_t.append(t)
        rec_G.append(G.copy())
        rec_V.append(V.copy())
        rec_T.append(kinetic_energy(model, G, V))
        rec_U.append(strain_energy(model, G))
        rec_W.append(work)

    def result():
        return DynamicResult(
            t=np.array(rec_t),
            poses=np.array(rec_G),
            velocities=np.array(rec_V),
            kinetic=np.array(rec_T),
            strain=np.array(rec_U),
            external_work=np.array(rec_W),
            iterations=iterations,
        )

    record(0.0, G, V)
    solve = None  # factorized iteration matrix, kept across steps while it contracts well
    _, xi_n, mu_n = section_momenta(model, G, V)
    dd_n = _relative_logs(model, G) - model.d0
    for step in range(n_steps):
        t_m = (step + 0.5) * h
        loads = load_history(t_m)
        V_new = V.copy()
        converged = small_update = False
        r_prev = r_best = np.inf
        for _ in range(options.max_iterations + 1):
            Vm = 0.5 * (V + V_new)
            try:
                G_new = G @ lie.exp(h * Vm)
                Gm = G @ lie.exp(0.5 * h * Vm)
                _, xi_new, mu_new = section_momenta(model, G_new, V_new)
                Ym, _, _ = section_momenta(model, Gm, Vm)
                dd_new = _relative_logs(model, G_new) - model.d0
                J_avf = _path_average_jacobian(model, G, h * Vm)
            except (BeamInputError, ValueError) as exc:
                raise DynamicsDivergenceError(
                    f"beam {model.name!r}: invalid state in step {step} (t = {t_m:.6f} s): {exc}", result()
                ) from None
            # kinetic part: section-averaged twist xi_bar, and Y_hat with Y_hat V_m = xi_bar exactly
            if not (np.all(np.isfinite(xi_new)) and np.all(np.isfinite(mu_new))):
                break
            xi_bar = 0.5 * (xi_n + xi_new)
            mu_bar = np.einsum("eij,eqj->eqi", model.mass, xi_bar)
            Ve = np.concatenate([Vm[:-1], Vm[1:]], axis=-1)  # (n, 12)
            Y_hat = Ym + _rank_one_correction(Ym, Ve, xi_bar)
            inertial = (mu_new - mu_n) / h - np.einsum("eqji,eqj->eqi", lie.ad(xi_bar), mu_bar)
            # potential part: discrete gradient, J_avf^T K (dd_n + dd_new) / (2 L)
            g_avg = np.einsum("eij,ej->ei", model.stiffness, 0.5 * (dd_n + dd_new)) / model.lengths[:, None]
            fe = np.einsum("eji,ej->ei", J_avf, g_avg)
            f_int = np.zeros((N, 6))
            f_int[:-1] += fe[:, :6]
            f_int[1:] += fe[:, 6:]
            Q = load_vector(model, Gm, loads)
            r_full = _pull_back(model, Y_hat, inertial) + f_int - Q
            r = r_full.reshape(-1)[free]
            scale = max(
                np.linalg.norm(f_int.reshape(-1)[free]), np.linalg.norm(Q), np.linalg.norm((mu_new - mu_n) / h), 1e-300
            )
            if not np.all(np.isfinite(r)):
                break
            rnorm = float(np.linalg.norm(r))
            if rnorm > 1e6 * r_best:
                break  # the iteration diverges
            r_best = min(r_best, rnorm)
            if rnorm <= options.tolerance * scale or small_update:
                converged = True
                break
            if solve is None or rnorm > 0.25 * r_prev:  # (re)factor when the contraction is slow
                A = mass_matrix(model, Gm) / h + 0.25 * h * (
                    tangent_stiffness(model, Gm) + load_stiffness(model, Gm, loads)
                )
                solve = spla.factorized(A[free][:, free].tocsc())
            r_prev = rnorm
            dV = np.zeros((N, 6))
            dV.reshape(-1)[free] = solve(-r)
            V_new = V_new + dV
            iterations += 1
            # a step update at round-off ends the iteration (the remaining error is of its square)
            small_update = h * np.abs(dV).max() < options.increment_tolerance * length_scale
        if not converged:
            raise DynamicsDivergenceError(
                f"beam {model.name!r}: time step {step} (t = {t_m:.6f} s) did not converge in "
                f"{options.max_iterations} iterations; reduce dt or check the loads",
                result(),
            )
        work += float(np.sum(Q * (h * Vm)))  # external work of the step: Q(G_m) . h V_m
        G, V, xi_n, mu_n, dd_n = G_new, V_new, xi_new, mu_new, dd_new
        if (step + 1) % options.record_every == 0 or step == n_steps - 1:
            record((step + 1) * h, G, V)
    return result()


# ---------------------------------------------------------------------------------------------
# strain energy in nodal coordinates, several beams in one compiled pass (the simulator's elastic forces)
# ---------------------------------------------------------------------------------------------


class ElementChartError(NumericalFailure, ValueError):
    """An element whose relative pose left the log chart about its reference during a run (names the
    beam and the element): a numerical failure of the run, which stops with this diagnosis."""


@dataclass(frozen=True, eq=False)
class StrainBatch:
    """The elements of several beams as one batch for :func:`strain_gradient` (built once per run).

    Nodes are stacked beam after beam; each beam's node 0 is its root (clamped to its root frame)."""

    d0: np.ndarray  # (E, 6)
    stiffness: np.ndarray  # (E, 6, 6)
    lengths: np.ndarray  # (E,)
    node_a: np.ndarray  # (E,) stacked start node of each element (end node: + 1)
    element: np.ndarray  # (E,) the element's index on its beam
    comp: np.ndarray  # (E,)
    names: tuple  # component names
    n_nodes: int
    free: np.ndarray  # stacked free nodes (every node but each component's root)


def strain_batch(beams, names) -> StrainBatch:
    """The :class:`StrainBatch` of ``beams`` (a sequence of BeamModel) named ``names`` in error messages."""
    beams = list(beams)
    offs = np.cumsum([0] + [b.n_nodes for b in beams])
    cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape)  # noqa: E731
    return StrainBatch(
        d0=cat([b.d0 for b in beams], (0, 6)),
        stiffness=cat([b.stiffness for b in beams], (0, 6, 6)),
        lengths=cat([b.lengths for b in beams], (0,)),
        node_a=cat([offs[k] + np.arange(b.n_elements) for k, b in enumerate(beams)], (0,)).astype(int),
        element=cat([np.arange(b.n_elements) for b in beams], (0,)).astype(int),
        comp=cat([np.full(b.n_elements, k) for k, b in enumerate(beams)], (0,)).astype(int),
        names=tuple(names),
        n_nodes=int(offs[-1]),
        free=np.setdiff1d(np.arange(offs[-1]), offs[:-1]).astype(int),
    )


@numba.njit(cache=True, inline="always")
def element_forces_into(d, d0, K, L, fa, fb, energy, D, S, t, dd, g):
    """One element's strain forces (eq:element_potential): ``g = K (d - d0) / L``, the right-increment forces
    ``-dexp_inv(d)^T g`` added into ``fa (6,)`` (start node) and ``dexp_inv(-d)^T g`` into ``fb (6,)`` (end
    node), and ``1/2 (d - d0) . g`` into ``energy[0]`` (J); ``D, S, t, dd, g`` are work buffers. The one
    strain-energy kernel of :func:`internal_force`, :func:`strain_energy` and :func:`strain_gradient`."""
    for k in range(6):
        dd[k] = d[k] - d0[k]
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += K[i, j] * dd[j]
        g[i] = acc / L
        energy[0] += 0.5 * dd[i] * g[i]
    se3.dexp_into(d, D, True, S)
    for j in range(6):
        acc = 0.0
        for i in range(6):
            acc += D[i, j] * g[i]
        fa[j] -= acc
    for k in range(6):
        t[k] = -d[k]
    se3.dexp_into(t, D, True, S)
    for j in range(6):
        acc = 0.0
        for i in range(6):
            acc += D[i, j] * g[i]
        fb[j] += acc


@kernel("f2 f2r f3r f1r f2 f2 f1")
def element_forces_kernel(d, d0, K, L, fa, fb, energy):
    """:func:`element_forces_into` of every element of relative logs ``d (E, 6)``: forces into
    ``fa, fb (E, 6)``, the strain energy into ``energy[0]``."""
    S = np.empty((11, 3, 3))
    D = np.empty((6, 6))
    t, dd, g = np.empty(6), np.empty(6), np.empty(6)
    for e in range(L.shape[0]):
        element_forces_into(d[e], d0[e], K[e], L[e], fa[e], fb[e], energy, D, S, t, dd, g)


@kernel("f2 f2 f3 f1 i1 f2 f1 b1 f1")
def strain_kernel(X, d0, K, L, node_a, f, energy, status, info):
    """Element by element: ``d = Log(Exp(-x_a) Exp(d0) Exp(x_b))``, ``g = K (d - d0) / L``, the nodal
    right-increment forces ``-dexp_inv(d)^T g`` and ``dexp_inv(-d)^T g`` added into ``f`` and the strain
    energy ``1/2 (d - d0) . g`` into ``energy[0]``; then ``f_k <- dexp_{-x_k}^T f_k`` on every node."""
    S = np.empty((11, 3, 3))
    E0, E1, E2, E3 = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    D = np.empty((6, 6))
    t, di, dd, g = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    for e in range(L.shape[0]):
        a = node_a[e]
        code, val = relative_log_into(d0[e], X[a], X[a + 1], di, E0, E1, E2, E3, t)
        if code != 0:
            status[e], info[e] = code, val
            continue
        element_forces_into(di, d0[e], K[e], L[e], f[a], f[a + 1], energy, D, S, t, dd, g)
    fn = np.empty(6)
    for n in range(X.shape[0]):
        for k in range(6):
            t[k] = -X[n, k]
        se3.dexp_into(t, D, False, S)
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += D[i, j] * f[n, i]
            fn[j] = acc
        for j in range(6):
            f[n, j] = fn[j]


def strain_gradient(batch: StrainBatch, xs):
    """``grad_x U`` on the free nodes of every component (nodal, concatenated) and the strain energy.

    Per element ``d = Log(Exp(-x_a) Exp(d0) Exp(x_b))`` (eq:d_exact), ``g = K (d - d0) / L``, the
    nodal right-increment forces ``-dexp_inv(d)^T g`` and ``dexp_inv(-d)^T g``
    (:func:`internal_force`), then ``dexp_{-x}^T f`` on the coordinates; all beams' elements in one
    compiled pass.

    Parameters
    ----------
    batch : StrainBatch
    xs : sequence of ndarray, each (N_k - 1, 6)
        Each beam's nodal coordinates of its free nodes, ``G = G^0 Exp(x)``.

    Returns
    -------
    grad : ndarray (sum 6 (N_k - 1),)
        ``grad_x U`` (N, N m), beam after beam.
    energy : float
        The strain energy (J).

    Raises
    ------
    ElementChartError
        An element whose relative rotation left the log chart about its reference, or has no
        principal logarithm (names the beam and the element).
    """
    if not len(batch.d0):
        return np.zeros(0), 0.0
    X = np.concatenate([np.concatenate([np.zeros((1, 6)), x]) for x in xs])
    f, energy = np.zeros((batch.n_nodes, 6)), np.zeros(1)
    status, info = np.zeros(len(batch.lengths), dtype=np.int8), np.zeros(len(batch.lengths))
    strain_kernel(X, batch.d0, batch.stiffness, batch.lengths, batch.node_a, f, energy, status, info)
    if np.any(status):
        i = int(np.argmax(status != 0))
        where = f"beam {batch.names[batch.comp[i]]!r}, element {batch.element[i]}"
        if status[i] == CHART_JUMP:
            raise ElementChartError(
                f"{where}: relative rotation left the log chart around its reference ({info[i]:.3f} rad from d0); "
                "refine the mesh"
            )
        raise ElementChartError(
            f"{where}: the relative pose has no principal logarithm (rotation angle {info[i]:.6f} rad)"
        )
    return f[batch.free].reshape(-1), float(energy[0])


def coordinate_stiffness(model: BeamModel, x) -> np.ndarray:
    """``Jr^T K Jr`` on the free nodes' coordinates ``x (N - 1, 6)``: the Hessian of the strain energy in
    the nodal coordinates up to the gradient's curvature term, ``(6 (N - 1), 6 (N - 1))`` (N/m, N, N m).
    """
    xf = np.concatenate([np.zeros((1, 6)), x])
    K = tangent_stiffness(model, poses_from_coordinates(model, xf)).toarray()
    Jr = block_diag(*lie.dexp(-xf))
    return (Jr.T @ K @ Jr)[6:, 6:]
