"""States, residuals and records of a run: what one instant holds and what one evaluation of the step gives (the Data)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import assembly as asm
from .. import beam as bm
from ..aero import load_transfer as lt
from ..aero import uvlm as uv
from ..routes import expand_all
from .model import SimulationError, SimulationModel

if TYPE_CHECKING:
    from .solver import StepSolver

__all__ = [
    "StepSnapshot",
    "ExtendedState",
    "Residual",
    "Iterate",
    "WorkLedger",
    "StepRecord",
    "SimulationState",
    "extended_state",
    "joint_loads",
    "stop_tangent",
    "assemble_residual",
    "surface_states",
    "root_bending_moment",
    "aero_loads",
    "pulled_back_loads",
    "morphing_parameter",
    "external_rows",
]


@dataclass(frozen=True)
class StepSnapshot:
    """What an observer of :func:`simulate` sees after each accepted step (and at ``t = 0``).

    Attributes
    ----------
    t : float
        Time (s).
    q_ext : ndarray
        Configuration of the extended Pinocchio tree (``system.model``).
    nodal : list of ndarray, each (N, 6)
        Every component's nodal coordinates, root node included (zeros).
    loads : pinflex.aero.uvlm.AeroLoads or None
        The step's aerodynamic loads (its lattice geometry included); None without aerodynamics and at ``t = 0``.
    wake : pinflex.aero.uvlm.Wake or None
    root_poses : ndarray, shape (n_components, 4, 4), or None
        The components' root poses at ``q_ext`` where the simulator has them (observers reuse them).
    """

    t: float
    q_ext: np.ndarray
    nodal: list
    loads: object = None
    wake: object = None
    root_poses: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# states, residuals, records
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ExtendedState:
    """The extended tree's state and every component's nodal state at one ``(q, v, r, r_dot)``.

    ``z_ext_dot = T [v; r_dot]`` and ``z_ext_ddot = T [a; r_ddot] + offset`` with ``z_ext = (q_ext, x)``.

    Attributes
    ----------
    x, x_dot : list of ndarray (N_k - 1, 6)
        Each component's nodal coordinates and rates (free nodes).
    tangents : list of ndarray (6 (N_k - 1), size_k)
        ``dx/dr`` per component (identity at full order, ``J_h`` on a route).
    q_ext, v_ext : ndarray
        The extended tree's configuration and velocity (``system.model``).
    T : ndarray (nv_ext + nx, nv + nr) or None
    offset : ndarray (nv_ext + nx,) or None
        ``None`` for a state-only evaluation.
    """

    x: list
    x_dot: list
    tangents: list
    q_ext: np.ndarray
    v_ext: np.ndarray
    T: np.ndarray | None = None
    offset: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Residual:
    """The reduced equations ``T^T (M z_ddot + b + [0; grad U] - Q_aero - Q_gravity) - Q_joints - Q_ext``
    at one iterate, with their parts (all on the rows of ``[v; r_dot]``, ``(nv + nr,)``; N, N m).

    Attributes
    ----------
    rows : ndarray (nv + nr,)
        The residual. On the unknown rows it vanishes at the solution; on the driven joints' rows it
        is the actuator torque.
    inertia, elastic, aero, gravity : ndarray (nv + nr,)
        ``T^T (M z_ddot + b)``, ``T^T [0; grad U]``, ``T^T Q_aero``, ``T^T Q_gravity``.
    joints : ndarray (nv,)
        The spring-damper joints' torques ``-k (theta - rest) - c theta_dot``.
    external : ndarray (nv + nr,) or None
        The caller's joint torques and generalized loads (:func:`step`); ``None`` without them.
    mass : ndarray (nv_ext + nx, nv_ext + nx)
        The extended mass matrix ``M(z)`` of the iterate (of the first iterate for an estimated one).
    strain_energy : float
        ``U`` (J).
    kinematics : pinflex.assembly.RootKinematics or None
        The components' root kinematics of the iterate where they were computed.
    morphing : ndarray (n_surfaces,) or None
        The air's generalized force on each surface's morphing parameter, ``Q_alpha`` (N m per unit
        parameter; :func:`pulled_back_loads`); ``None`` without aerodynamic loads.
    """

    rows: np.ndarray
    inertia: np.ndarray
    elastic: np.ndarray
    aero: np.ndarray
    gravity: np.ndarray
    joints: np.ndarray
    external: np.ndarray | None
    mass: np.ndarray
    strain_energy: float
    kinematics: asm.RootKinematics | None = None
    morphing: np.ndarray | None = None

    def scale(self, unknown: np.ndarray) -> float:
        """The largest force term on the ``unknown`` rows (the tolerance's reference, N or N m)."""
        s = max(np.abs(p_[unknown]).max() for p_ in (self.inertia, self.elastic, self.aero, self.gravity))
        if self.external is not None:
            s = max(s, np.abs(self.external[unknown]).max())
        return max(s, np.abs(self.joints).max(initial=0.0), 1e-12)

    def torques(self, model: SimulationModel) -> np.ndarray:
        """``(nv,)``: the actuator torque of the driven joints and the spring-damper torque
        ``k (theta - rest) + c theta_dot`` of spring joints with their stops' (zero on free ones inside
        their stops), N m."""
        tau = np.zeros(model.nv)
        tau[model.driven_v] = self.rows[model.driven_v]
        held = model.stiffness_v + model.damping_v > 0
        held[[model.tree.joints[r_.joint].idx_v for r_ in model.stops]] = True
        tau[held] = -self.joints[held]
        return tau


@dataclass(frozen=True, eq=False)
class Iterate:
    """One evaluation of a step at the accelerations ``accelerations`` (the unknowns at ``t_{n+1}``).

    ``q, v, a, r, r_dot, r_ddot`` are the state at ``t_{n+1}`` that Newmark's rule gives for them,
    ``extended`` its extended state, ``residual`` the equations there, ``uvlm`` the UVLM step to
    ``t_{n+1}`` on it (``None`` without aerodynamics).
    """

    accelerations: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    r: np.ndarray
    r_dot: np.ndarray
    r_ddot: np.ndarray
    extended: ExtendedState
    residual: Residual
    uvlm: uv.UVLMResult | None = None


@dataclass(frozen=True)
class WorkLedger:
    """The work done on the system since ``t = 0`` (J), trapezoidal in time (eq:mechanical_energy_rate)."""

    aero: float = 0.0
    actuators: float = 0.0
    gravity: float = 0.0
    joints: float = 0.0
    external: float = 0.0
    morphing: float = 0.0
    """The air's work on the morphing parameters, ``int Q_alpha alpha_dot dt`` (J): the morphing actuators do
    its negative. Not work on the structure (not in :attr:`total`): the air's whole work on the surfaces,
    ``int sum f . X_dot dt``, is ``aero + morphing`` (eq:aero_power_identity with eq:sliding_attachment)."""

    @property
    def total(self) -> float:
        """All the work done on the system (J): what the kinetic plus strain energy gained."""
        return sum((self.aero, self.actuators, self.gravity, self.joints, self.external))


@dataclass(frozen=True, eq=False)
class StepRecord:
    """What one instant of a run records (the state after a step, or at ``t = 0``).

    Attributes
    ----------
    t : float
        Time (s).
    q, v : ndarray (nv,)
        The file tree's configuration and velocity.
    r, r_dot : ndarray (nr,)
        Elastic coordinates and rates (reduced where a route is used).
    kinetic, strain : float
        Kinetic and strain energy (J).
    works : WorkLedger
    torques : ndarray (nv,)
        As :meth:`Residual.torques`.
    tip_deflection : float
        The largest elastic tip displacement of a component in its own root frame: ``|G_N - G_N^0|`` of
        its tip node on its root (m).
    wing_tip_displacement : ndarray (3,)
        The outermost section's displacement in the model's root frame (the world for a fixed root) from
        where it would be with every component undeformed at the same joint angles (m).
    root_bending_moment : float
        :func:`root_bending_moment` (N m).
    lift : float
        The panel forces' resultant along the run's lift direction (N; :attr:`SimulationModel.lift`).
    gust_velocity : float
        The gust's magnitude at the run's gust point (m/s, along the gust's direction; 0 without one).
    aero_force : ndarray (3,)
        World resultant of the panel forces (N).
    generalized_aero : ndarray (nv + nr,)
        Aerodynamic generalized forces on ``(v, r_dot)``.
    evaluations : int
        Residual evaluations of the step (0 at ``t = 0``).
    estimated : bool
        The step was accepted on the estimate (see the module notes).
    extended : ExtendedState
    root_poses : ndarray (n_components, 4, 4)
    loads : pinflex.aero.uvlm.AeroLoads or None
    wake : pinflex.aero.uvlm.Wake or None
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    r: np.ndarray
    r_dot: np.ndarray
    kinetic: float
    strain: float
    works: WorkLedger
    torques: np.ndarray
    tip_deflection: float
    aero_force: np.ndarray
    generalized_aero: np.ndarray
    evaluations: int
    estimated: bool
    extended: ExtendedState
    root_poses: np.ndarray
    loads: object = None
    wake: object = None
    wing_tip_displacement: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_bending_moment: float = 0.0
    lift: float = 0.0
    gust_velocity: float = 0.0

    def snapshot(self) -> StepSnapshot:
        """The :class:`StepSnapshot` an observer of :func:`simulate` sees (nodal states with their root node)."""
        full = [np.concatenate([np.zeros((1, 6)), x_]) for x_ in self.extended.x]
        return StepSnapshot(t=self.t, q_ext=self.extended.q_ext.copy(), nodal=full, loads=self.loads, wake=self.wake,
                            root_poses=self.root_poses)  # fmt: skip


@dataclass(frozen=True, eq=False)
class SimulationState:
    """The state of a run at one instant (what :func:`step` advances).

    Attributes
    ----------
    t : float
        Time (s).
    n : int
        Steps taken.
    q, v, a : ndarray
        The file tree's configuration, velocity and acceleration.
    r, r_dot, r_ddot : ndarray (nr,)
        Elastic coordinates, rates and accelerations.
    extended : ExtendedState
    wake_restart : tuple or None
        ``(Wake, Gamma_n[, Gamma_n-1])``: where the next UVLM step restarts; ``None`` before the first.
    uvlm_steps : int
        UVLM steps taken (its ``dGamma/dt`` is second order from the third on).
    history : tuple of ndarray
        The unknown accelerations of the last (up to four) instants, for the step's predictor.
    residual : Residual
        The equations at this state (its loads enter the next step's work).
    record : StepRecord
    start : str
        How the run started: ``"static"`` (from its static equilibrium) or ``"rest"``.
    static_iterations : int
        Newton iterations of the static start (0 at rest).
    solver : StepSolver
        The quasi-Newton solver's carried state (its Jacobian and contraction history) as this state
        left it; :func:`pinflex.sim.step` works on a copy, so a state is never changed by stepping it.
    """

    t: float
    n: int
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    r: np.ndarray
    r_dot: np.ndarray
    r_ddot: np.ndarray
    extended: ExtendedState
    wake_restart: tuple | None
    uvlm_steps: int
    history: tuple
    residual: Residual
    record: StepRecord
    solver: StepSolver
    start: str = "rest"
    static_iterations: int = 0

    @property
    def works(self) -> WorkLedger:
        return self.record.works

    @property
    def kinematics(self) -> asm.RootKinematics | None:
        """Root kinematics of this state where its step computed them (the UVLM's surfaces at ``t_n``)."""
        return self.residual.kinematics


def extended_state(model: SimulationModel, q, v, r, r_dot, *, state_only: bool = False) -> ExtendedState:
    """The :class:`ExtendedState` at the file tree's ``(q, v)`` and elastic ``(r, r_dot)``; ``state_only``
    skips ``T`` and its offset (and the routes' curvature)."""
    comps, nv, nr, nx = model.comps, model.nv, model.nr, model.nx
    noffs, roffs = model.n_offsets, model.r_offsets
    parts = expand_all(comps, model.split(r), model.split(r_dot), curvature=not state_only)
    xs, xds, Ys, cs = (list(p_) for p_ in zip(*parts)) if parts else ([], [], [], [])
    if state_only:
        q_e, v_e = asm.extended_state(model.system, q, v, xs, xds, maps=False)[:2]
        return ExtendedState(xs, xds, Ys, q_e, v_e)
    q_e, v_e, Tp, tdot = asm.extended_state(model.system, q, v, xs, xds)
    Y = np.zeros((nx, nr))
    for k, Yk in enumerate(Ys):
        Y[noffs[k] : noffs[k + 1], roffs[k] : roffs[k + 1]] = Yk
    c = np.concatenate(cs) if comps else np.zeros(0)
    nv_e = model.nv_ext
    T = np.zeros((nv_e + nx, nv + nr))
    T[:nv_e, :nv] = Tp[:, :nv]
    T[:nv_e, nv:] = Tp[:, nv:] @ Y
    T[nv_e:, nv:] = Y
    offset = np.concatenate([Tp[:, nv:] @ c + tdot, c])
    return ExtendedState(xs, xds, Ys, q_e, v_e, T, offset)


def joint_loads(model: SimulationModel, q, v) -> np.ndarray:
    """The spring-damper joints' torques ``-k (theta - rest) - c theta_dot`` and the rotation stops' torques
    past a stop (:meth:`pinflex.assembly.JointRole.stop_torque`), (nv,), N m."""
    S = np.zeros(model.nv)
    for r_ in model.springs:
        i = model.tree.joints[r_.joint].idx_v
        S[i] = -r_.stiffness * (asm.joint_angle(model.tree, q, r_.joint) - r_.rest) - r_.damping * v[i]
    for r_ in model.stops:
        i = model.tree.joints[r_.joint].idx_v
        S[i] += r_.stop_torque(asm.joint_angle(model.tree, q, r_.joint), float(v[i]))[0]
    return S


def stop_tangent(model: SimulationModel, q, v) -> tuple[np.ndarray, np.ndarray]:
    """The engaged rotation stops' stiffness (N m/rad) and damping (N m s/rad) by velocity index, ``(nv,)``
    each: zero on a joint inside its limits."""
    K, C = np.zeros(model.nv), np.zeros(model.nv)
    for r_ in model.stops:
        i = model.tree.joints[r_.joint].idx_v
        _, K[i], C[i] = r_.stop_torque(asm.joint_angle(model.tree, q, r_.joint), float(v[i]))
    return K, C


def assemble_residual(
    model: SimulationModel, q, v, a, r_ddot, ext: ExtendedState, Qz, external, kin=None, morphing=None
) -> Residual:
    """The :class:`Residual` at a state with its accelerations, given the extended aerodynamic loads ``Qz``
    (and the air's generalized forces on the morphing parameters, ``morphing``)."""
    system, nv, nv_e, nx = model.system, model.nv, model.nv_ext, model.nx
    if model.gravity is not None:
        M, b, G = asm.system_loaded_terms(system, model.data, ext.q_ext, ext.v_ext, ext.x, ext.x_dot, model.gravity,
                                          kinematics=kin)  # fmt: skip
    else:
        M, b = asm.system_inertial_terms(system, model.data, ext.q_ext, ext.v_ext, ext.x, ext.x_dot, kinematics=kin)
        G = np.zeros(nv_e + nx)
    g, U = bm.strain_gradient(model.strain, ext.x)
    S = joint_loads(model, q, v)
    T = ext.T
    zdd = T @ np.concatenate([a, r_ddot]) + ext.offset
    inertia = T.T @ (M @ zdd + b)
    elastic = T[nv_e:].T @ g
    Qr, Gr = T.T @ Qz, T.T @ G
    F = inertia + elastic - Qr - Gr
    F[:nv] -= S
    if external is not None:
        F -= external
    return Residual(F, inertia, elastic, Qr, Gr, S, external, M, U, kin, morphing)


def surface_states(model: SimulationModel, ext: ExtendedState, kin=None, *, t: float) -> list:
    """The surfaces' states at an extended state at time ``t`` (s): beam coordinates and rates, root poses
    and twists (from ``kin`` where given), and each morphing surface's parameter and rate at ``t``
    (:attr:`SimulationModel.morphing`; the rate zero where ``options.morphing_transport`` is off)."""
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext) if kin is None else kin
    B, V = kin.poses, kin.twists
    states = []
    for i, k in enumerate(model.surface_components):
        xf = np.concatenate([np.zeros((1, 6)), ext.x[k]])
        xdf = np.concatenate([np.zeros((1, 6)), ext.x_dot[k]])
        alpha, alpha_dot = morphing_parameter(model, i, t)
        states.append(uv.SurfaceState(x=xf, x_dot=xdf, B=B[k], V_B=V[k], alpha=alpha, alpha_dot=alpha_dot))
    return states


def morphing_parameter(model: SimulationModel, surface: int, t: float) -> tuple[float, float]:
    """``(alpha, alpha_dot)`` of the lattice's surface ``surface`` at time ``t`` (zero without a morphing law;
    the rate zero where ``options.morphing_transport`` is off: the transport term dropped)."""
    laws = model.morphing
    law = laws[surface] if surface < len(laws) else None
    if law is None:
        return 0.0, 0.0
    alpha, alpha_dot, _ = law.value(t)
    return alpha, alpha_dot if model.options.morphing_transport else 0.0


def root_bending_moment(model: SimulationModel, x0: np.ndarray) -> float:
    """The flap bending moment at the first component's root section from its strain (N m, tip up
    positive): the moment part of the strain-energy gradient on its root node (the elastic wrench its
    root element applies, in the root section's frame), ``x0 (N - 1, 6)`` its nodal coordinates without
    the root node. At rest in equilibrium it is the moment of every load on the component about its
    root section (:func:`pinflex.sim.static.static_equilibrium`'s ``root_bending_moment_Nm``), less the
    root node's own share; in a run it carries the inertial loads too."""
    if not model.comps:
        return 0.0
    beam = model.comps[0].beam
    poses = bm.poses_from_coordinates(beam, np.concatenate([np.zeros((1, 6)), x0]))
    return float(bm.internal_force(beam, poses)[0, 4])


def aero_loads(model: SimulationModel, kin, loads) -> np.ndarray:
    """Generalized aerodynamic forces on the extended ``(q_ext, nodal x)`` of the UVLM loads."""
    return pulled_back_loads(model, kin, loads)[0]


def pulled_back_loads(model: SimulationModel, kin, loads) -> tuple[np.ndarray, np.ndarray]:
    """``(Q_z, Q_alpha)``: the UVLM loads as generalized forces on the extended ``(q_ext, nodal x)`` and on
    each surface's morphing parameter (``(n_surfaces,)``, ``Q_alpha = sum f . X_,alpha``, paired with
    ``alpha_dot``: the air's power on the morphing is ``Q_alpha alpha_dot``; eq:sliding_attachment; zero
    where ``options.morphing_transport`` is off, the term dropped from the virtual map as from the velocity)."""
    nv_e, noffs = model.nv_ext, model.n_offsets
    Qz = np.zeros(nv_e + model.nx)
    J = kin.jacobians
    if isinstance(loads, uv.AeroLoads):
        loads = lt.transfer_loads(loads, model.options.load_transfer)
    gens = loads.generalized()
    for k, gen in zip(model.surface_components, gens):
        Qz[:nv_e] += J[k].T @ gen.root
        Qz[nv_e + noffs[k] : nv_e + noffs[k + 1]] += gen.nodal[1:].reshape(-1)
    Qa = np.array([float(gen.alpha) for gen in gens])
    return Qz, Qa if model.options.morphing_transport else np.zeros_like(Qa)


def external_rows(model: SimulationModel, joint_torques=None, external_loads=None) -> np.ndarray | None:
    """The caller's loads of a step as generalized forces on ``(v, r_dot)`` ``(nv + nr,)``, or ``None``.

    Parameters
    ----------
    joint_torques : ndarray (nv,), optional
        Torques (N m) or forces (N) on the file tree's velocity coordinates (e.g. a control law on a
        free joint).
    external_loads : ndarray (nv + nr,), optional
        Generalized forces on the tree's velocity coordinates and the elastic coordinates.

    Raises
    ------
    SimulationError
        A load of the wrong shape or with non-finite entries.
    """
    if joint_torques is None and external_loads is None:
        return None
    out = np.zeros(model.nv + model.nr)
    for name, value, n in (("joint_torques", joint_torques, model.nv), ("external_loads", external_loads, len(out))):
        if value is None:
            continue
        arr = np.asarray(value, dtype=float)
        if arr.shape != (n,) or not np.isfinite(arr).all():
            raise SimulationError(f"{name} must be {n} finite numbers, got shape {arr.shape}")
        out[:n] += arr
    return out
