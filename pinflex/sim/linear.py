"""Linear time runs about the static start (``SimulationOptions.aero_model``, ``pinflex simulate --aero linear|rom``).

A small-perturbation run (a control input: the driven joints moved by a fraction of a degree from
where the aircraft flies) needs neither the nonlinear structure nor the nonlinear lattice. The linear
run starts where the nonlinear run starts, in its static start (:mod:`pinflex.sim.start`: the
equilibrium of the run's own equations with the lattice's discrete steady wake), and linearizes there
on every coordinate ``delta`` of ``[v; r_dot]`` (joint increments by ``pin.integrate``, the elastic
coordinates; the driven joints' become inputs):

* the structure: ``M, C, K = dF/d(delta_ddot, delta_dot, delta)`` of the run's residual without air
  (central differences; gravity's stiffness, joint springs and dampers, the route's reduced mass);
* the air: the lattice's discrete wake state space (:func:`pinflex.aero.statespace.linearize`) on the
  deformed, folded surface with the run's ``dt`` and wake rows, the normal wash
  ``b = B_q delta + B_v delta_dot`` at the operator sites and outputs ``W pi`` (the generalized
  forces of the pressure on every coordinate, and the resultant);
* the quasi-steady part made the run's own: the state space's frozen-reference outputs drop the
  steady pressure's rotation with the surface, the transport of ``Gamma_0`` by the surface velocity
  and the in-plane force, all of first order about a lifting equilibrium. Their sum is measured as
  the run's lattice in its discrete steady state (the loads a static start sees) at perturbed
  configurations and surface rates, less the state space's steady gain on the same normal wash, and
  added as an air stiffness and damping; the steady limit of the linear run is then the tangent of
  the nonlinear run's steady loads.

The driven joints' law, less its value at ``t = 0``, is the input ``w = (theta, theta_dot,
theta_ddot)``. Time: Newmark's average acceleration on the free coordinates with the air of the step's
end, as the simulator, written as one step matrix of ``s = (z_n, w_{n+1})``:

    ``z = (u, u_dot, u_ddot, x, b_n, b_{n-1})``,   ``z_{n+1} = P s``,   ``y_{n+1} = O s``

(``x`` the wake state, ``b`` the normal wash, whose backward difference is the input rate of the
realization). With :attr:`AeroModel.ROM` the wake state is the balanced truncation
(eq:balanced_reduction) of the state space on the normal wash the coordinates can make (the columns of
``[B_q, B_v]``), the direct and input-rate channels kept (eq:direct_preservation). The outputs ``y``
are deviations; the histories add the static start's values: joint torques, generalized air forces
and resultant, the root bending moment, the wing tip's displacement and every component's tip.

A linear run records no energy balance (``energy_residual_rel`` is null: its energies are quadratic
forms of the deviations, not the run's) and no frames of the lattice's wake.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import pinocchio as pin

from .. import assembly as asm
from .. import lie
from ..aero import statespace as ss
from ..aero import uvlm as uv
from ..errors import NumericalFailure
from .model import AeroModel, SimulationError, SimulationModel, driven_motion
from .state import (
    SimulationState,
    aero_loads,
    assemble_residual,
    extended_state,
    root_bending_moment,
    surface_states,
)

__all__ = [
    "LinearRunModel",
    "linear_run_model",
    "check_size",
    "linear_histories",
    "driven_inputs",
    "largest_excursion",
    "result_from",
    "write_history",
    "ROM_TOLERANCE",
    "MAX_WAKE_STATES",
    "SMALL_EXCURSION",
]

MAX_WAKE_STATES = 4000
"""The full wake state space is dense: its states are bounded (a 4000-state ``A`` is 128 MB)."""

ROM_TOLERANCE = 1e-4
"""The default reduced order keeps the Hankel singular values above this part of the largest."""


@dataclass(frozen=True, eq=False)
class LinearRunModel:
    """A linear run's step and output matrices at the static start (Model).

    Attributes
    ----------
    start : SimulationState
        The static start (:func:`pinflex.sim.initial_state`): the linearization point.
    free, driven : ndarray of int
        Rows of ``[v; r_dot]`` solved for (the unknowns) and driven by their law (inputs).
    step_matrix : ndarray (N, N + 3 d)
        ``P``: ``z_{n+1} = P (z_n, w_{n+1})``.
    output_matrix : ndarray (p, N + 3 d)
        ``O``: the deviations ``y_{n+1} = O (z_n, w_{n+1})`` in :attr:`outputs`' order.
    outputs : dict of name -> slice
        ``delta``, ``delta_dot`` (every coordinate), ``torques`` (nv), ``aero`` (nv + nr), ``force`` (3),
        ``root_moment`` (1), ``wing_tip`` (3), ``tips`` (3 per component).
    wake_order, wake_order_full : int
        The wake states kept and those of the full state space.
    hsv : ndarray or None
        The Hankel singular values where the wake was reduced.
    quasi_steady : dict
        The largest generalized force of the quasi-steady correction per unit coordinate and rate,
        against the state space's own (``stiffness_rel``, ``damping_rel``).
    """

    model: SimulationModel
    start: SimulationState
    free: np.ndarray
    driven: np.ndarray
    step_matrix: np.ndarray
    output_matrix: np.ndarray
    outputs: dict
    wake_order: int
    wake_order_full: int
    hsv: np.ndarray | None
    quasi_steady: dict

    @property
    def n_state(self) -> int:
        return self.step_matrix.shape[0]


def _configuration(model: SimulationModel, start: SimulationState, delta: np.ndarray):
    """The tree's ``q`` and elastic ``r`` at the deviation ``delta (nv + nr,)`` from the start."""
    return pin.integrate(model.tree, start.q, delta[: model.nv]), start.r + delta[model.nv :]


def _structure(model, start, delta, rate, acc) -> np.ndarray:
    """The run's residual without air ``(nv + nr,)`` at a deviation, its rate and acceleration."""
    q, r = _configuration(model, start, delta)
    v, r_dot = rate[: model.nv], rate[model.nv :]
    ext = extended_state(model, q, v, r, r_dot)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    res = assemble_residual(model, q, v, acc[: model.nv], acc[model.nv :], ext,
                            np.zeros(model.nv_ext + model.nx), None, kin)  # fmt: skip
    return res.rows


def _states(model, start, delta, rate):
    q, r = _configuration(model, start, delta)
    ext = extended_state(model, q, rate[: model.nv], r, rate[model.nv :], state_only=True)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    return surface_states(model, ext, kin, t=0.0), ext, kin


def _steady_air(model, start, delta, rate) -> np.ndarray:
    """The run's lattice in its discrete steady state at a deviation and surface rate (the loads a
    static start sees there): generalized forces ``(nv + nr,)`` and the resultant ``(3,)``."""
    from .start import steady_wake

    q, r = _configuration(model, start, delta)
    ext = extended_state(model, q, rate[: model.nv], r, rate[model.nv :])
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    states = surface_states(model, ext, kin, t=0.0)
    wake, gamma = steady_wake(model, states)
    ur = uv.simulate_uvlm(model.lattice, model.flight, lambda t: states, 1, model.uvlm_options,
                          restart=(wake, gamma, gamma))  # fmt: skip
    loads = ur.loads[-1]
    return np.concatenate([ext.T.T @ aero_loads(model, kin, loads), loads.total_force])


def _observables(model, start, delta) -> np.ndarray:
    """``[root moment, wing tip (3), every component's tip (3 each)]`` at a deviation (N m, m)."""
    q, r = _configuration(model, start, delta)
    zeros_v, zeros_r = np.zeros(model.nv), np.zeros(model.nr)
    ext = extended_state(model, q, zeros_v, r, zeros_r, state_only=True)
    B = asm.root_poses(model.system, model.data, ext.q_ext)
    tips = [(B[k] @ tip0 @ lie.exp(ext.x[k][-1]))[:3, 3] - (B[k] @ tip0)[:3, 3] for k, tip0 in enumerate(model.tips)]
    wing = np.zeros(3)
    k = model.outermost
    if k is not None:
        x0 = [np.zeros_like(x_) for x_ in ext.x]
        q_rigid = asm.extended_state(model.system, q, zeros_v, x0, x0, maps=False)[0]
        B_rigid = asm.root_poses(model.system, model.rigid_data, q_rigid)[k]
        wing = (B[k] @ model.tips[k] @ lie.exp(ext.x[k][-1]))[:3, 3] - (B_rigid @ model.tips[k])[:3, 3]
    rm = root_bending_moment(model, ext.x[0]) if model.comps else 0.0
    return np.concatenate([[rm], wing, *tips]) if tips else np.concatenate([[rm], wing])


def _jacobian(f, n: int, step: float, centre: float = 0.0) -> np.ndarray:
    """``df/dz`` at ``z = 0`` ``(len f, n)`` by central differences of step ``step`` (relative to 1)."""
    cols = []
    for i in range(n):  # a model-sized loop of evaluations, at the linearization only
        e = np.zeros(n)
        e[i] = step
        cols.append((f(e) - f(-e)) / (2.0 * step))
    return np.stack(cols, axis=-1) if cols else np.zeros((len(f(np.zeros(n))), 0))


def check_size(model: SimulationModel) -> None:
    """Refuse, before the static start, a linear run whose full wake state space is too large to be dense.

    Raises
    ------
    SimulationError
        A run without air, or more than :data:`MAX_WAKE_STATES` wake states.
    """
    spec, o = model.system.spec, model.options
    if model.lattice is None:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value} linearizes the vortex lattice: the run has no air"
        )
    T = model.lattice.te_segment_nodes.shape[0]
    states = (int(model.wake_rows) + 2) * T
    if states > MAX_WAKE_STATES:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value}: {model.wake_rows} wake rows of {T} trailing-edge rings make "
            f"{states} wake states, above {MAX_WAKE_STATES} (dense matrices): a longer --dt (the rows are U dt "
            "long) or fewer wake rows (SimulationOptions.wake_rows)"
        )


def _wake(model, start, aero: AeroModel, order: int | None, Bq, Bv, W):
    """The wake state space on the start's surface, reduced where asked: ``(A, B, C, D, D_bdot, full order,
    hsv)``."""
    states = _states(model, start, np.zeros(model.nv + model.nr), np.zeros(model.nv + model.nr))[0]
    wss = ss.linearize(model.lattice, model.flight, model.options.dt, int(model.wake_rows),
                       outputs=ss.OutputMap(W=W, names=tuple(f"y{i}" for i in range(W.shape[0]))),
                       states=states)  # fmt: skip
    full = wss.A.shape[0]
    if aero is AeroModel.LINEAR:
        return wss.A, wss.B, wss.C, wss.D, wss.D_bdot, full, None
    try:
        red = ss.balanced_on_inputs(wss, np.hstack([Bq, Bv]), order, ROM_TOLERANCE)
    except uv.AeroError as exc:
        raise SimulationError(f"{model.system.spec.path}: --aero rom: {exc}") from exc
    return red.A, red.B, red.C, red.D, red.D_bdot, full, red.hsv


def linear_run_model(model: SimulationModel, start: SimulationState) -> LinearRunModel:
    """The linear run of ``model`` about its static start ``start`` (see the module notes).

    Raises
    ------
    SimulationError
        A run without air, or one that does not start static.
    """
    spec, o = model.system.spec, model.options
    if model.lattice is None:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value} linearizes the vortex lattice: the run has no air"
        )
    if start.start != "static":
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value} linearizes about the static start; this run starts at rest"
        )
    if not o.load_transfer.is_default:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value}: a load transfer other than the model's own map "
            "(SimulationOptions.load_transfer) is not linearized; --aero uvlm runs it"
        )
    moving = [law.surface for law in model.morphing if law is not None and law.start_value != law.end_value]
    if moving:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value}: surface {moving[0]!r} morphs during the run, which the "
            "linear run about the static start does not represent (--aero uvlm runs it)"
        )
    nv, nr, dt = model.nv, model.nr, o.dt
    n = nv + nr
    zero = np.zeros(n)
    h = 1e-6
    K = _jacobian(lambda d: _structure(model, start, d, zero, zero), n, h)
    C = _jacobian(lambda d: _structure(model, start, zero, d, zero), n, h)
    M = _jacobian(lambda d: _structure(model, start, zero, zero, d), n, 1.0)
    M = 0.5 * (M + M.T)
    lat, flight = model.lattice, model.flight
    Bq = _jacobian(lambda d: ss.normalwash(lat, flight, _states(model, start, d, zero)[0]), n, h)
    Bv = _jacobian(lambda d: ss.normalwash(lat, flight, _states(model, start, zero, d)[0]), n, h)
    dX = _jacobian(lambda d: uv.lattice_geometry(lat, _states(model, start, d, zero)[0]).X_P, n, h)
    geom = uv.lattice_geometry(lat, _states(model, start, zero, zero)[0])
    unit = flight.density * geom.n_P * geom.dA[:, None]  # the pressure's force per unit pi at each ring (R, 3)
    W = np.vstack([np.einsum("rkn,rk->nr", dX, unit), unit.T])  # (n + 3, R): generalized forces, resultant
    A, B, Cy, D, Dd, full, hsv = _wake(model, start, o.aero_model, o.rom_order, Bq, Bv, W)
    # the quasi-steady part the frozen-reference outputs drop (module notes), as air stiffness and damping
    gain = Cy @ np.linalg.solve(np.eye(A.shape[0]) - A, B) + D
    Sq = _jacobian(lambda d: _steady_air(model, start, d, zero), n, h)
    Sv = _jacobian(lambda d: _steady_air(model, start, zero, d), n, h)
    Kc, Cc = Sq - gain @ Bq, Sv - gain @ Bv  # (n + 3, n): forces per unit deviation and rate
    scale_q = max(float(np.abs(gain @ Bq).max(initial=0.0)), 1e-300)
    scale_v = max(float(np.abs(gain @ Bv).max(initial=0.0)), 1e-300)
    quasi = {"stiffness_rel": float(np.abs(Kc).max(initial=0.0) / scale_q),
             "damping_rel": float(np.abs(Cc).max(initial=0.0) / scale_v)}  # fmt: skip
    obs = _jacobian(lambda d: _observables(model, start, d), n, h)
    free, driven = np.asarray(model.unknown, dtype=int), np.asarray(model.driven_v, dtype=int)
    P, O, outputs = _step_matrices(M, C, K, A, B, Cy, D, Dd, Kc, Cc, Bq, Bv, obs, free, driven, dt, model)
    return LinearRunModel(model, start, free, driven, P, O, outputs, A.shape[0], full, hsv, quasi)


def _step_matrices(M, C, K, A, B, Cy, D, Dd, Kc, Cc, Bq, Bv, obs, free, driven, dt, model):
    """Newmark's average acceleration with the air of the step's end as matrices on ``s = (z_n, w_{n+1})``."""
    n = M.shape[0]
    f, d = free, driven
    nf, nd, nx, R = len(f), len(d), A.shape[0], B.shape[1]
    beta, gamma = 0.25 * dt**2, 0.5 * dt
    N = 3 * nf + nx + 2 * R
    S = N + 3 * nd
    I = np.eye(S)
    iu, iv, ia = I[:nf], I[nf : 2 * nf], I[2 * nf : 3 * nf]
    ix, ib, ibp = I[3 * nf : 3 * nf + nx], I[3 * nf + nx : 3 * nf + nx + R], I[3 * nf + nx + R : N]
    th, thd, thdd = I[N : N + nd], I[N + nd : N + 2 * nd], I[N + 2 * nd :]

    def lift(free_part, driven_part):  # a full-coordinate vector's matrix from its free and driven parts
        out = np.zeros((n, S))
        out[f], out[d] = free_part, driven_part
        return out

    x_new = A @ ix + B @ ib
    u_p, v_p = iu + dt * iv + beta * ia, iv + gamma * ia
    delta_p, rate_p = lift(u_p, th), lift(v_p, thd)  # without a_{n+1}
    b_p = Bq @ delta_p + Bv @ rate_p
    E = beta * Bq[:, f] + gamma * Bv[:, f]  # b's part per unit a_{n+1}
    Dfull = D + 1.5 / dt * Dd
    Ea = beta * Kc[:, f] + gamma * Cc[:, f]  # the quasi-steady forces' part per unit a_{n+1}
    y_p = Cy @ x_new + Dfull @ b_p - Dd @ (2.0 * ib - 0.5 * ibp) / dt + Kc @ delta_p + Cc @ rate_p
    y_a = Dfull @ E + Ea  # (n + 3, nf)
    acc_p = lift(np.zeros((nf, S)), thdd)
    F_p = M @ acc_p + C @ rate_p + K @ delta_p  # the structure's residual without a_{n+1}
    F_a = M[:, f] + gamma * C[:, f] + beta * K[:, f]
    lhs = F_a[f] - y_a[f]
    try:
        L = np.linalg.solve(lhs, -(F_p[f] - y_p[f]))  # a_{n+1} (nf, S)
    except np.linalg.LinAlgError as exc:
        raise NumericalFailure(f"{model.system.spec.path}: the linear run's step matrix is singular") from exc
    P = np.vstack([u_p + beta * L, v_p + gamma * L, L, x_new, b_p + E @ L, ib])
    delta, rate = delta_p + lift(beta * L, np.zeros((nd, S))), rate_p + lift(gamma * L, np.zeros((nd, S)))
    air = y_p + y_a @ L  # (n + 3, S)
    residual = F_p + F_a @ L - air[:n]
    torques = np.zeros((model.nv, S))
    torques[d] = residual[d]
    springs = np.flatnonzero(model.stiffness_v + model.damping_v > 0)
    torques[springs] = (
        model.stiffness_v[springs, None] * delta[springs] + model.damping_v[springs, None] * rate[springs]
    )
    O = np.vstack([delta, rate, torques, air, obs @ delta])
    sizes = [("delta", n), ("delta_dot", n), ("torques", model.nv), ("aero", n), ("force", 3),
             ("root_moment", 1), ("wing_tip", 3), ("tips", obs.shape[0] - 4)]  # fmt: skip
    outputs, k = {}, 0
    for name, size in sizes:
        outputs[name] = slice(k, k + size)
        k += size
    return P, O, outputs


@numba.njit(cache=True)
def _march(P, O, inputs):
    """``z_{n+1} = P (z_n, w_{n+1})``, ``y_{n+1} = O (z_n, w_{n+1})`` from ``z_0 = 0``: ``y (steps, p)``."""
    N, m = P.shape[0], inputs.shape[1]
    s = np.zeros(N + m)
    out = np.empty((inputs.shape[0], O.shape[0]))
    for k in range(inputs.shape[0]):  # a linear recursion: sequential by nature, compiled
        s[N:] = inputs[k]
        out[k] = O @ s
        s[:N] = P @ s
    return out


def driven_inputs(lin: LinearRunModel, times: np.ndarray) -> np.ndarray:
    """The driven joints' law less its value at ``t = 0`` at ``times``: ``(len(times), 3 d)`` as
    ``(theta, theta_dot, theta_ddot)``."""
    model = lin.model
    roles = model.roles
    base = np.array([m[2:] for m in driven_motion(roles, model.tree, 0.0)]).reshape(-1, 3)
    order = {i: k for k, (_, i, *_) in enumerate(driven_motion(roles, model.tree, 0.0))}
    rows = [order[int(i)] for i in lin.driven]
    w = np.empty((len(times), 3 * len(rows)))
    for k, t in enumerate(times):  # the laws, one call per joint and step (outside the compiled march)
        m = np.array([mm[2:] for mm in driven_motion(roles, model.tree, float(t))]).reshape(-1, 3) - base
        m = m[rows]
        w[k] = np.concatenate([m[:, 0], m[:, 1], m[:, 2]])
    return w


SMALL_EXCURSION = np.deg2rad(5.0)
"""A linear run warns where its driven joints move farther than this from the static start (rad)."""


def largest_excursion(lin: LinearRunModel, times: np.ndarray) -> float:
    """The driven joints' largest angle from the static start over ``times`` (rad)."""
    if not len(lin.driven):
        return 0.0
    return float(np.abs(driven_inputs(lin, times)[:, : len(lin.driven)]).max(initial=0.0))


def linear_histories(lin: LinearRunModel, n_steps: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Times ``(n_steps + 1,)``, output deviations ``(n_steps + 1, p)`` (zero at ``t = 0``) and the wall
    time of the march alone (s).

    Raises
    ------
    NumericalFailure
        A deviation that is not finite (a linear run that diverges: an unstable linearization).
    """
    dt = lin.model.options.dt
    times = dt * np.arange(n_steps + 1)
    w = np.ascontiguousarray(driven_inputs(lin, times[1:]))
    P, O = np.ascontiguousarray(lin.step_matrix), np.ascontiguousarray(lin.output_matrix)
    t0 = time.perf_counter()
    y = _march(P, O, w)
    wall = time.perf_counter() - t0
    y = np.vstack([np.zeros((1, O.shape[0])), y])
    return times, y, wall


def write_history(path: Path, lin: LinearRunModel, result) -> None:
    """``history.csv`` of a linear run: the nonlinear run's columns (energies and works empty)."""
    import csv

    model, tree = lin.model, lin.model.tree
    qcols = []
    for j in range(1, tree.njoints):
        nq_j = tree.joints[j].nq
        qcols += [f"q_{tree.names[j]}"] if nq_j == 1 else [f"q_{tree.names[j]}_{i}" for i in range(nq_j)]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t", *qcols, "tip_deflection_m", "kinetic_J", "strain_J", "work_aero_J", "work_actuators_J",
                    "work_gravity_J", "work_joints_J", *[f"torque_{r_.name}_Nm" for r_ in model.one_dof],
                    "work_external_J", "wing_tip_dx_m", "wing_tip_dy_m", "wing_tip_dz_m", "root_bending_moment_Nm",
                    "lift_N", "gust_velocity_m_s", "work_morphing_J"])  # fmt: skip
        idx = [tree.joints[r_.joint].idx_v for r_ in model.one_dof]
        for k, t in enumerate(result.t):
            tau = result.joint_torques[k]
            row = [f"{t:.10g}", *(f"{v_:.10g}" for v_ in result.q_pin[k]), f"{result.tip_deflection[k]:.10g}",
                   "", "", "", "", "", "", *(f"{tau[i]:.10g}" for i in idx), "",
                   *(f"{v_:.10g}" for v_ in result.wing_tip_displacement[k]), f"{result.root_bending_moment[k]:.10g}",
                   f"{result.lift[k]:.10g}", "0", ""]  # fmt: skip
            w.writerow(row)


def result_from(lin: LinearRunModel, times: np.ndarray, y: np.ndarray, result) -> bool:
    """Fill a :class:`pinflex.sim.SimulationResult`'s histories from a linear run's deviations, up to the
    first that is not finite or whose tips have moved farther than the components are long (a linear
    run that diverges: its linearization is unstable); whether it stopped there."""
    model, rec, o = lin.model, lin.start.record, lin.outputs
    nv = model.nv
    tips0 = _observables(model, lin.start, np.zeros(nv + model.nr))
    length = sum(float(np.sum(c.beam.lengths)) for c in model.comps)
    with np.errstate(invalid="ignore", over="ignore"):
        moved = np.abs(y[:, o["wing_tip"].start : o["tips"].stop]).max(axis=1, initial=0.0)
        sane = np.isfinite(y).all(axis=1) & ~(moved > length)
    last = len(y) if sane.all() else int(np.argmin(sane))
    for k in range(last):
        delta, rate = y[k, o["delta"]], y[k, o["delta_dot"]]
        obs = tips0 + y[k, o["root_moment"].start : o["tips"].stop]
        q, r = _configuration(model, lin.start, delta)
        result.t.append(float(times[k]))
        result.q_pin.append(q)
        result.v_pin.append(rate[:nv].copy())
        result.x.append(r)
        result.x_dot.append(rate[nv:].copy())
        result.joint_torques.append(rec.torques + y[k, o["torques"]])
        result.generalized_aero.append(rec.generalized_aero + y[k, o["aero"]])
        result.aero_force.append(np.asarray(rec.aero_force) + y[k, o["force"]])
        result.lift.append(float(result.aero_force[-1] @ model.lift))
        result.gust_velocity.append(0.0)
        result.root_bending_moment.append(float(obs[0]))
        result.wing_tip_displacement.append(obs[1:4])
        tips = obs[4:].reshape(-1, 3)
        result.tip_deflection.append(float(np.linalg.norm(tips, axis=1).max(initial=0.0)))
        for name in ("kinetic", "strain", "work_aero", "work_actuators", "work_gravity", "work_joints",
                     "work_external"):  # fmt: skip
            getattr(result, name).append(float("nan"))
    return last < len(y)
