"""Linearized wake state space of the UVLM and its balanced truncation (paper Section 7.2).

Linearization point, wake law and Kutta map (stated with the model):

* the reference geometry is the lattice in the surfaces' reference states (:class:`SurfaceState`
  given to :func:`linearize`), with the flight condition's free stream; the reference circulation
  ``Gamma_0`` is the steady solution there;
* the wake is frozen: ``rows`` rows of rings laid from the trailing edge along the free stream,
  the first ``(1 + SHED_LEAD) U dt`` long and the others ``U dt`` (all ``U dt`` with no lead)
  (:func:`pinflex.aero.uvlm.wake_row_distances`), as the prescribed wake of
  :func:`pinflex.aero.uvlm.simulate_uvlm` leaves a fixed wing; each step shifts the wake circulation one row downstream and drops the last row
  (the truncation of ``max_wake_rows``);
* Kutta map: the new first row takes the trailing-edge strengths of the previous step.

With the normal-wash ``b`` at the operator sites (the right-hand side of eq:AIC, from structural,
rigid and geometry-change motion) as input, the bound circulation is algebraic,
``Gamma_b = A_b^-1 (b - A_w x_w)``, and the wake circulation ``x_w`` is the state:
``x_{n+1} = A x_n + B b_n``. Outputs ``y = W pi`` are linear functionals of the pressure
``pi = Gamma_dot + c_0^a D_a Gamma`` (eq:discrete_bernoulli) in the frozen-reference form
(``c_0`` at the reference, forces with reference normals and areas; exact at zero reference
lift), with ``Gamma_dot`` the same second-order backward difference as the nonlinear UVLM. Since
``A_b`` and ``A_w`` are frozen, ``Gamma_dot = A_b^-1 (b_dot - A_w x_dot)`` where ``b_dot`` is the
discrete input rate (the same difference of ``b``) and ``x_dot`` follows from the state: the rows
of ``x`` one and two steps back are the current rows shifted, plus two memory rows of the dropped
circulation. The realization (eq:aero_ss1, eq:aero_ss2, discrete form) is therefore

    ``x_{n+1} = A x_n + B b_n``,   ``y_n = C x_n + D b_n + D_bdot b_dot_n``

with all of ``x`` wake circulation. Balanced truncation (square-root method, eq:balanced_reduction)
acts on ``x`` only and keeps ``D`` and ``D_bdot`` unchanged (eq:direct_preservation).

Forces. The outputs are the pressure's (``rho pi n dA``); the in-plane Kutta-Joukowski part of the
nonlinear UVLM's complete force (:class:`pinflex.aero.uvlm.ForceForm`) is ``rho Gamma (u - X_dot) x l``
projected on the surface, of second order about a zero-lift reference (``Gamma_0 = 0`` and ``U x l``
normal to a planar wing), so the linear outputs are the complete force's to first order there.

Symmetry plane: with :attr:`pinflex.aero.lattice.LatticeOptions.symmetry` every influence (``A_b``,
``A_w``, the reference ``u_bar_0``) includes the mirror image of the bound and frozen wake rings,
as the nonlinear UVLM's, and a root ring on the plane is its own rootward neighbour in ``D_v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg as sla

from .. import attachment as at
from .lattice import Lattice, ring_segments
from .uvlm import (
    AeroError,
    FlightCondition,
    ForceForm,
    UVLMOptions,
    Wake,
    bound_aic,
    bound_segments,
    lattice_geometry,
    lattice_induced_velocity,
    normalwash_matrix,
    pressure_velocity_points,
    solve_steady,
    surface_states,
    wake_row_distances,
    wake_segments,
)

__all__ = [
    "WakeStateSpace",
    "OutputMap",
    "generalized_force_outputs",
    "panel_pressure_outputs",
    "linearize",
    "normalwash",
    "discrete_rate",
    "simulate_linear",
    "frequency_response",
    "BalancedModel",
    "Balancer",
    "balance",
    "stein",
    "balanced_truncation",
    "balanced_on_inputs",
    "frozen_wake_aic",
    "reference_u_bar",
]


@dataclass(frozen=True, eq=False)
class OutputMap:
    """Outputs ``y = W pi`` (``W (n_out, R)``) with a name per row."""

    W: np.ndarray
    names: tuple


@dataclass(frozen=True, eq=False)
class WakeStateSpace:
    """Discrete-time realization ``x+ = A x + B b``, ``y = C x + D b + D_bdot b_dot`` (time step ``dt``).

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, R)
    C : ndarray, shape (p, n)
    D, D_bdot : ndarray, shape (p, R)
    dt : float
    rows : int
        Wake rows (``n = (rows + 2) T``: the rows and two memory rows).
    outputs : OutputMap
    point : dict
        The linearization point: reference circulation, free stream, density, wake law.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    D_bdot: np.ndarray
    dt: float
    rows: int
    outputs: OutputMap
    point: dict

    @property
    def order(self) -> int:
        return self.A.shape[0]


def normalwash(lat: Lattice, flight: FlightCondition, states=None) -> np.ndarray:
    """``b = -n_O . (U_inf - X_dot_O)`` at the operator sites for the surfaces' states, shape ``(R,)``."""
    geom = lattice_geometry(lat, states)
    U = np.asarray(flight.velocity, dtype=float)
    return -np.einsum("ri,ri->r", geom.n_O, U - geom.V_O)


def discrete_rate(b: np.ndarray, dt: float) -> np.ndarray:
    """The input rate of the realization: ``(3 b_n - 4 b_{n-1} + b_{n-2}) / (2 dt)``, zero history, ``(steps, R)``."""
    b = np.asarray(b, dtype=float)
    p1 = np.concatenate([np.zeros_like(b[:1]), b[:-1]])
    p2 = np.concatenate([np.zeros_like(b[:2]), b[:-2]])
    return (3.0 * b - 4.0 * p1 + p2) / (2.0 * dt)


def generalized_force_outputs(
    lat: Lattice, flight: FlightCondition, states=None, *, modes: dict | None = None, joints: list | None = None
) -> OutputMap:
    """``y = S_Q Q_a`` (eq:selected_outputs): root wrenches, elastic-mode forces and joint torques as ``W pi``.

    Every row pulls the panel forces ``rho pi n dA`` back through the attachment Jacobians at the
    pressure sites (eq:force_pullback), so ``y . z_dot`` is the power of the pressure loads.

    Parameters
    ----------
    modes : dict ``surface index -> ndarray (6 N, m)``, optional
        Elastic coordinates of a component as nodal-coordinate modes: the outputs ``Phi^T Q_x``.
    joints : list of (name, point (3,), axis (3,), surfaces), optional
        A revolute joint at ``point`` about ``axis`` (world) carrying the listed surfaces: its
        generalized force ``axis . sum (X - point) x f``.
    """
    states = surface_states(lat, states)
    geom = lattice_geometry(lat, states)
    rows, names = [], []
    for si, (att, st) in enumerate(zip(lat.surfaces, states)):
        s = np.flatnonzero(lat.pressure.surface == si)
        x = None if st.x is None else st.x
        ev = at.evaluate_surface(
            att, lat.pressure.patch[s], lat.pressure.u[s], lat.pressure.v[s], x, st.B, st.alpha, jacobians=True
        )
        unit = flight.density * geom.n_P[s] * geom.dA[s, None]  # force per unit pi, (k, 3)
        QB = np.einsum("kij,ki->jk", ev.J_B, unit)  # (6, k)
        for c, label in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
            row = np.zeros(lat.n_rings)
            row[s] = QB[c]
            rows.append(row)
            names.append(f"{att.name}.root.{label}")
        if modes and si in modes:
            Jx = at.dense_elastic_jacobian(ev, att.beam.n_nodes)  # (k, 3, 6N)
            Phi = np.asarray(modes[si], dtype=float)
            Qm = np.einsum("kij,ki,jm->mk", Jx, unit, Phi)
            for m in range(Phi.shape[1]):
                row = np.zeros(lat.n_rings)
                row[s] = Qm[m]
                rows.append(row)
                names.append(f"{att.name}.mode{m}")
    for name, point, axis, surfaces in joints or []:
        axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        sel = np.isin(lat.pressure.surface, list(surfaces))
        row = np.zeros(lat.n_rings)
        lever = geom.X_P[sel] - np.asarray(point, dtype=float)
        row[sel] = np.cross(lever, flight.density * geom.n_P[sel] * geom.dA[sel, None]) @ axis
        rows.append(row)
        names.append(f"joint.{name}")
    return OutputMap(W=np.array(rows), names=tuple(names))


def panel_pressure_outputs(lat: Lattice) -> OutputMap:
    """Every panel's ``pi`` as an output (the pressure coordinates the paper warns against reducing for)."""
    return OutputMap(W=np.eye(lat.n_rings), names=tuple(f"pi[{r}]" for r in range(lat.n_rings)))


def frozen_wake_aic(lat: Lattice, geom, U: np.ndarray, dt: float, rows: int) -> np.ndarray:
    """Influence ``A_w`` of unit-strength frozen wake rings at the operator sites (the wake of :func:`linearize`).

    ``rows`` rows of rings laid from the trailing edge along the free stream, node rows at
    :func:`pinflex.aero.uvlm.wake_row_distances` times ``U dt``.

    Parameters
    ----------
    lat : Lattice
    geom : LatticeGeometry
        The lattice at the reference (:func:`pinflex.aero.uvlm.lattice_geometry`).
    U : ndarray, shape (3,)
        Free stream (m/s).
    dt : float
        Time step (s).
    rows : int
        Wake rows.

    Returns
    -------
    ndarray, shape (R, rows T)
        Normal velocity at each operator site per unit strength of each wake ring, row-major
        (row ``k`` of trailing-edge ring ``t`` in column ``k T + t``) (1/m).
    """
    Nt = len(lat.te_nodes)
    te = geom.nodes[lat.te_nodes]
    nodes = te[None] + (wake_row_distances(rows)[:, None, None] * dt) * U
    p, q = lat.te_segment_nodes[:, 0], lat.te_segment_nodes[:, 1]
    r = np.arange(rows)[:, None]
    rings = np.stack([r * Nt + p, r * Nt + q, (r + 1) * Nt + q, (r + 1) * Nt + p], axis=-1).reshape(-1, 4)
    segs, owner, sign = ring_segments(rings, (rows + 1) * Nt)
    flat = nodes.reshape(-1, 3)
    return normalwash_matrix(lat, geom.X_O, geom.n_O, flat[segs[:, 0]], flat[segs[:, 1]], owner, sign, rows * len(p))


def linearize(
    lat: Lattice, flight: FlightCondition, dt: float, rows: int, outputs: OutputMap | None = None, states=None
) -> WakeStateSpace:
    """The wake state space about the reference (see the module notes for the point, wake law and Kutta map).

    Parameters
    ----------
    dt : float
        Time step (s); the frozen wake rows are ``U dt`` long.
    rows : int
        Wake rows kept (truncation).
    outputs : OutputMap, optional
        Default: :func:`generalized_force_outputs` without modes or joints.
    """
    if not (dt > 0 and rows >= 2):
        raise AeroError(f"linearization needs dt > 0 and at least 2 wake rows, got dt = {dt}, rows = {rows}")
    states = surface_states(lat, states)
    U = np.asarray(flight.velocity, dtype=float)
    geom = lattice_geometry(lat, states)
    outputs = generalized_force_outputs(lat, flight, states) if outputs is None else outputs
    R = lat.n_rings
    T = lat.te_segment_nodes.shape[0]
    Ab = bound_aic(lat, geom)
    Aw = frozen_wake_aic(lat, geom, U, dt, rows)
    lu = sla.lu_factor(Ab)
    Ab_inv_Aw = sla.lu_solve(lu, Aw)  # (R, rows T)
    Ab_inv = sla.lu_solve(lu, np.eye(R))
    n = (rows + 2) * T
    nx = rows * T
    K = np.zeros((T, R))
    K[np.arange(T), lat.te_rings] = 1.0
    A = np.zeros((n, n))
    B = np.zeros((n, R))
    A[:T, :nx] = -K @ Ab_inv_Aw  # new first row: the trailing edge of Gamma_b = Ab^-1 (b - Aw x)
    B[:T] = K @ Ab_inv
    A[T:nx, : nx - T] = np.eye(nx - T)  # rows shift downstream
    A[nx : nx + T, nx - T : nx] = np.eye(T)  # m1+ = the dropped last row
    A[nx + T :, nx : nx + T] = np.eye(T)  # m2+ = m1
    # x one and two steps back from the state: shifted rows and the memory rows
    S1 = np.zeros((nx, n))
    S1[: nx - T, T:nx] = np.eye(nx - T)
    S1[nx - T :, nx : nx + T] = np.eye(T)
    S2 = np.zeros((nx, n))
    S2[: nx - 2 * T, 2 * T : nx] = np.eye(nx - 2 * T)
    S2[nx - 2 * T : nx - T, nx : nx + T] = np.eye(T)
    S2[nx - T :, nx + T :] = np.eye(T)
    Sx = np.zeros((nx, n))
    Sx[:, :nx] = np.eye(nx)
    xdot = (3.0 * Sx - 4.0 * S1 + S2) / (2.0 * dt)
    # pressure operator in the frozen-reference form
    steady = solve_steady(lat, flight, states, UVLMOptions(force=ForceForm.PRESSURE))  # its circulation
    u_bar = reference_u_bar(lat, geom, steady.gamma, U, dt)
    c0 = np.einsum("rai,ri->ra", geom.dual, u_bar - geom.V_P)
    up, root = lat.upstream, lat.rootward
    Du = np.eye(R) / lat.panel_du[:, None]
    Dv = np.eye(R) / lat.panel_dv[:, None]
    Du[np.flatnonzero(up >= 0), up[up >= 0]] -= 1.0 / lat.panel_du[up >= 0]
    Dv[np.flatnonzero(root >= 0), root[root >= 0]] -= 1.0 / lat.panel_dv[root >= 0]
    P = c0[:, :1] * Du + c0[:, 1:] * Dv
    o = lat.options.ring_offset
    Avg = (1.0 - o) * np.eye(R)
    Avg[np.flatnonzero(up >= 0), up[up >= 0]] += o
    W = outputs.W
    C = W @ (-(Avg @ Ab_inv_Aw) @ xdot - (P @ Ab_inv_Aw) @ Sx)
    D = W @ P @ Ab_inv
    D_bdot = W @ Avg @ Ab_inv
    point = {
        "reference_circulation_max": float(np.abs(steady.gamma).max()),
        "free_stream": U.tolist(),
        "density": flight.density,
        "wake_law": f"frozen prescribed wake, {rows} rows of U dt along the free stream, last row dropped",
        "kutta_map": "new first wake row = trailing-edge bound circulation of the previous step",
        "pressure": "frozen-reference Bernoulli form: c_0 = (u_bar_0 - X_dot_0) . a_0, reference normals and areas",
    }
    return WakeStateSpace(A=A, B=B, C=C, D=D, D_bdot=D_bdot, dt=float(dt), rows=rows, outputs=outputs, point=point)


def reference_u_bar(lat, geom, gamma0, U, dt):
    """The reference velocity ``u_bar_0`` of the frozen-reference pressure (eq:discrete_bernoulli) at the
    pressure sites: the free stream plus the velocity induced by the steady bound circulation and its
    steady wake (one row reaching 1000 ``U / |U|`` m downstream with the trailing-edge strengths).

    Parameters
    ----------
    lat : Lattice
    geom : LatticeGeometry
        The lattice at the reference.
    gamma0 : ndarray, shape (R,)
        Steady ring strengths at the reference (m^2/s, :func:`pinflex.aero.uvlm.solve_steady`).
    U : ndarray, shape (3,)
        Free stream (m/s), nonzero.
    dt : float
        Time step (s); unused (the steady wake does not depend on it).

    Returns
    -------
    ndarray, shape (R, 3)
        ``u_bar_0`` at ``geom.X_P`` (m/s).
    """
    te = geom.nodes[lat.te_nodes]
    speed = np.linalg.norm(U)
    row = np.stack([te, te + 1000.0 * U / speed])
    wake = Wake(nodes=row, gamma=gamma0[lat.te_rings][None, :])
    points = pressure_velocity_points(lat, geom)
    return U + lattice_induced_velocity(lat, points, [bound_segments(lat, geom, gamma0), wake_segments(lat, wake)])


@numba.njit(cache=True)
def _linear_steps(M_state, M_out, b, bd):
    n, R = M_state.shape[0], b.shape[1]
    z = np.zeros(n + 2 * R)  # [x, b, b_dot]
    out = np.empty((b.shape[0], M_out.shape[0]))
    for k in range(b.shape[0]):  # a linear recursion: sequential by nature, compiled
        z[n : n + R] = b[k]
        z[n + R :] = bd[k]
        out[k] = M_out @ z
        z[:n] = M_state @ z[: n + R]
    return out


def simulate_linear(model, b: np.ndarray, b_dot: np.ndarray | None = None) -> np.ndarray:
    """Outputs ``y (steps, p)`` of a realization (full or reduced) for inputs ``b (steps, R)`` from a zero state.

    ``b_dot`` defaults to :func:`discrete_rate` of ``b``.
    """
    b = np.ascontiguousarray(b, dtype=float)
    bd = discrete_rate(b, model.dt) if b_dot is None else np.ascontiguousarray(b_dot, dtype=float)
    if b.ndim != 2 or b.shape[1] != model.B.shape[1] or bd.shape != b.shape:
        raise AeroError(f"inputs must have shape (steps, {model.B.shape[1]}), got {b.shape} and {bd.shape}")
    M_state = np.ascontiguousarray(np.hstack([model.A, model.B]))
    M_out = np.ascontiguousarray(np.hstack([model.C, model.D, model.D_bdot]))
    return _linear_steps(M_state, M_out, b, np.ascontiguousarray(bd))


def frequency_response(model, omega: np.ndarray, *, with_direct: bool = True) -> np.ndarray:
    """``G(e^{i w dt}) = C (zI - A)^-1 B + D`` for the ``b`` channel, ``(len(omega), p, R)``."""
    n = model.A.shape[0]
    out = []
    for w in np.atleast_1d(omega):  # one solve per frequency
        z = np.exp(1j * w * model.dt)
        G = model.C @ np.linalg.solve(z * np.eye(n) - model.A, model.B)
        out.append(G + model.D if with_direct else G)
    return np.array(out)


@dataclass(frozen=True, eq=False)
class BalancedModel:
    """Reduced realization ``A_r = T_L^T A T_R``, ... with the direct channels of the full model (eq:direct_preservation)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    D_bdot: np.ndarray
    dt: float
    hsv: np.ndarray
    T_R: np.ndarray
    T_L: np.ndarray

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def error_bound(self) -> float:
        """``2 sum`` of the truncated Hankel singular values (the a-priori H-infinity bound)."""
        return float(2.0 * self.hsv[self.order :].sum())


def _psd_factor(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


@dataclass(frozen=True, eq=False)
class Balancer:
    """The square-root balancing of a realization, computed once; :meth:`reduce` truncates it."""

    model: WakeStateSpace
    Lc: np.ndarray
    Lo: np.ndarray
    U: np.ndarray
    hsv: np.ndarray
    Vt: np.ndarray

    def reduce(self, order: int) -> BalancedModel:
        """The balanced truncation of the given order (eq:balanced_reduction, eq:direct_preservation)."""
        _check_order(self.hsv, order)
        Si = 1.0 / np.sqrt(self.hsv[:order])
        T_R = self.Lc @ self.Vt[:order].T * Si
        T_L = self.Lo @ self.U[:, :order] * Si
        m = self.model
        return BalancedModel(
            A=T_L.T @ m.A @ T_R, B=T_L.T @ m.B, C=m.C @ T_R, D=m.D, D_bdot=m.D_bdot, dt=m.dt,
            hsv=self.hsv, T_R=T_R, T_L=T_L,
        )  # fmt: skip


def stein(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The solution ``P`` of the discrete Lyapunov (Stein) equation ``A P A^T - P + Q = 0`` for a stable
    ``A``, by the squared Smith iteration ``P <- P + A_k P A_k^T``, ``A_k <- A_k^2``: ``P = sum_j A^j Q
    A^jT`` summed in ``log2`` of the terms, two products a sweep (a wake's ``A``, spectral radius 0.9, in
    nine sweeps; Bartels-Stewart's Schur form costs five times as much).

    Raises
    ------
    AeroError
        ``A`` is not stable (the powers do not vanish).
    """
    P, Ak = np.array(Q, dtype=float), np.array(A, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable map's powers overflow: refused below
        for _ in range(_SMITH_SWEEPS):
            P = P + Ak @ P @ Ak.T
            Ak = Ak @ Ak
            size = float(np.abs(Ak).max(initial=0.0))
            if not np.isfinite(size) or size > 1e150:
                break
            if size < 1e-16:
                return 0.5 * (P + P.T)
    rho = float(np.abs(np.linalg.eigvals(A)).max())
    raise AeroError(f"the wake map is not stable (spectral radius {rho:.6f}); balanced truncation needs it")


_SMITH_SWEEPS = 60
"""Squared Smith sweeps: the powers ``A^(2^60)`` of a map with spectral radius below ``1 - 1e-16`` vanish."""


HSV_ROUND_OFF = 1e-14
"""Hankel singular values below this fraction of the largest are round-off: the balancing transformation of
such a state divides by the square root of noise (on a folding wing's 552 wake states, keeping all of them
turned a 0.36 N m hinge torque into -28,000 N m), so a truncation keeps none of them."""


def _check_order(hsv: np.ndarray, order: int) -> None:
    """A truncation order in ``1..`` the number of Hankel singular values above round-off, or a clear error."""
    resolvable = int(np.sum(hsv > HSV_ROUND_OFF * hsv[0])) if hsv.size and hsv[0] > 0 else 0
    if not 1 <= order <= resolvable:
        beyond = (
            f" (the other {hsv.size - resolvable} of the {hsv.size} Hankel singular values are below "
            f"{HSV_ROUND_OFF:g} of the largest: round-off, which the balancing would divide by)"
            if order > resolvable and hsv.size > resolvable
            else ""
        )
        raise AeroError(f"reduced order must be in 1..{resolvable}, got {order}{beyond}")


def balance(model: WakeStateSpace, *, C: np.ndarray | None = None) -> Balancer:
    """Gramians and balancing factors of the wake states.

    ``A P A^T - P + B B^T = 0`` and ``A^T Q A - Q + C^T C = 0`` by :func:`stein`; with
    ``P = L_c L_c^T``, ``Q = L_o L_o^T`` and
    ``L_o^T L_c = U S V^T`` (``S`` the Hankel singular values), a truncation of order ``r`` is
    ``T_R = L_c V_r S_r^{-1/2}``, ``T_L = L_o U_r S_r^{-1/2}`` with ``T_L^T T_R = I``. ``C``
    overrides the outputs used for balancing (output awareness); the reduced ``C_r = C_model T_R``
    always keeps the model's outputs.

    Raises
    ------
    AeroError
        An unstable wake map (spectral radius >= 1).
    """
    A, B = model.A, model.B
    Cb = model.C if C is None else C
    P = stein(A, B @ B.T)
    Q = stein(A.T, Cb.T @ Cb)
    Lc, Lo = _psd_factor(P), _psd_factor(Q)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    return Balancer(model=model, Lc=Lc, Lo=Lo, U=U, hsv=s, Vt=Vt)


def balanced_truncation(model: WakeStateSpace, order: int, *, C: np.ndarray | None = None) -> BalancedModel:
    """Square-root balanced truncation of the wake states to ``order`` (see :func:`balance`)."""
    return balance(model, C=C).reduce(order)


def balanced_on_inputs(
    model: WakeStateSpace, inputs: np.ndarray, order: int | None = None, tolerance: float = 1e-4
) -> BalancedModel:
    """Balanced truncation of the wake states driven only by the normal wash ``b = inputs c`` (``inputs
    (R, m)``, e.g. a structure's ``[B_q, B_v]``): the controllability Gramian of ``B`` times an orthonormal
    basis of ``inputs``' range, the reduced ``B_r`` of the whole ``B``, the direct and input-rate channels
    kept (eq:direct_preservation). ``order`` default: the Hankel singular values above ``tolerance`` of the
    largest.

    Raises
    ------
    AeroError
        An order outside ``1..`` the number of Hankel singular values above :data:`HSV_ROUND_OFF`, or an unstable
        wake map.
    """
    U_in, s_in, _ = np.linalg.svd(np.asarray(inputs, dtype=float), full_matrices=False)
    if not s_in.size or s_in[0] <= 0:
        raise AeroError("balanced truncation on inputs that make no normal wash")
    reach = U_in[:, s_in > 1e-12 * s_in[0]]
    bal = balance(WakeStateSpace(model.A, model.B @ reach, model.C, model.D, model.D_bdot, model.dt, model.rows,
                                 model.outputs, model.point))  # fmt: skip
    hsv = bal.hsv
    kept = int(np.sum(hsv > tolerance * hsv[0])) if order is None else int(order)
    _check_order(hsv, kept)
    Si = 1.0 / np.sqrt(hsv[:kept])
    T_R = bal.Lc @ bal.Vt[:kept].T * Si
    T_L = bal.Lo @ bal.U[:, :kept] * Si
    return BalancedModel(
        A=T_L.T @ model.A @ T_R, B=T_L.T @ model.B, C=model.C @ T_R, D=model.D, D_bdot=model.D_bdot, dt=model.dt,
        hsv=hsv, T_R=T_R, T_L=T_L,
    )  # fmt: skip
