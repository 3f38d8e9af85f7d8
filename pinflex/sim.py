"""Coupled time simulation of a system: the Pinocchio tree, flexible components (full order or reduced), UVLM.

Unknowns: the accelerations of the tree's free degrees of freedom (a free-flying root, joints with
a ``free`` or ``spring_damper`` law) and of every component's elastic coordinates; joints with a
``prescribed`` law follow it, joints with a ``locked`` law or none stay at their angle, and the
actuator torques that impose them are recorded. A component's elastic coordinates are the nodal
coordinates ``x`` of its free nodes (route ``full``) or the retained coordinates ``q`` of its
reduction route, ``x = X(q)`` (``linear``, ``H2``, ``H2+H3``; eq:H2, eq:H23): the equations are
then projected on the route's tangent ``J_h = DX`` (eq:manifold_tangent) with
``x_dot = J_h q_dot``, ``x_ddot = J_h q_ddot + (dJ_h/dt) q_dot``, so the reduced mass is the
manifold-corrected ``J_h^T M_x J_h`` (eq:reduced_lagrangian_manifold) and the potential is the
strain energy on the route, ``U(X(q))``.

Equations (Euler-Lagrange-d'Alembert, on the unknown rows, with ``T = diag(I, J_h1, ...)``)

    ``T^T ( M(z) z_ddot + b(z, z_dot) + [0; grad_x U] - Q_aero - Q_gravity - Q_joints ) = 0``

with :func:`pinflex.assembly.system_mass_matrix` and :func:`pinflex.assembly.system_bias_forces` (one
batch: :func:`pinflex.assembly.system_inertial_terms`),
the strain-energy gradient ``dexp_{-x_k}^T f_k``, the aerodynamic loads pulled back through the
attachment, gravity (:func:`pinflex.assembly.gravity_forces`) and the spring-damper joints'
``-k (theta - rest) - c theta_dot``; the same rows at the prescribed joints are the actuator
torques. Time: Newmark's average-acceleration rule (second order, no numerical damping); the tree's
configuration advances on its group, ``q_{n+1} = q_n (+) (dt v_n + dt^2/4 (a_n + a_{n+1}))``
(``pin.integrate``), so a free-flying root keeps a unit quaternion. Coupling: monolithic in the
step (strong, implicit): the unknown accelerations solve the structure's equations with the loads
of the UVLM advanced to ``t_{n+1}`` on the same iterate, so every evaluation of the residual is one
UVLM step (restarted from the wake at ``t_n``, with the circulation history that keeps its
``dGamma/dt`` second order) and one evaluation of the structure. The iteration is quasi-Newton
on a carried step Jacobian: the exact one by forward differences (the structure's tangent
``T^T M T + dt c/2 + dt^2/4 K`` for large systems), formed at the first step and renewed after a
step that needed more than three evaluations or after the second step in a row that needed three. Each step starts from it with its leading term, the
reduced mass ``T^T M T``, taken at the step's first iterate instead of where it was formed (a
folding wing's inertia moves with the fold angles), and Broyden's rank-one updates correct it
within the step. Where an iterate does not halve the residual, the step returns to its best iterate with the
structure's own tangent, then with the exact Jacobian by forward differences. The step is second
order and implicit in the coupling, which keeps it stable where the air's apparent mass is a
sizeable part of a light structure's (a loosely coupled step diverges there).

Acceptance. A step ends where an evaluated iterate meets the tolerance, or, after its first
evaluation, on the estimate of simplified Newton methods (Hairer and Wanner's stopping rule with the
contraction carried between steps): the first correction ``dA = -J^-1 F`` is accepted without a new
evaluation where ``theta |F| <= tol``, with ``theta`` the largest residual ratio after / before the
first correction measured on the last five steps that evaluated it from the carried Jacobian (at
least ``1e-4``, so a first residual above 1e4 tolerances is always evaluated; a measuring step at
least every ninth; the measurements are dropped when the Jacobian is renewed, and it is renewed
when the UVLM's ``dGamma/dt`` turns second order at the third step). The correction moves the
velocities by ``dt/2 dA`` and the positions only by ``dt^2/4 dA``, so the UVLM step is solved
again with the new surface rates on the iterate's positions and wake
(:func:`pinflex.aero.uvlm.resolve_rates`: its circulation and wake carry on to the next step);
the strain energy and the joint springs are evaluated at the new state, and the actuator torques
take the inertial and aerodynamic parts of the change. A step of the default run takes 1.3
evaluations on average (2.17 when every accepted iterate is evaluated; 169 of its 200 steps are
accepted on the estimate), on the solution converged to 1e-9 to 5e-7 in the coordinates and 1e-6
in the torques; the free-flying wing and the HALE wing stay within 3e-7 and 4e-9 of theirs.

Energy bookkeeping: kinetic and strain energy against the work of the aerodynamic loads, gravity,
the joints' springs and dampers and the actuators (trapezoidal in time);
``energy_residual_rel`` is the largest imbalance over the run relative to the largest energy or
work (eq:mechanical_energy_rate). Results are appended to ``history.csv`` as the run goes and
``summary.json`` is written at the end or when the run stops early, with the reason.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from . import assembly as asm
from . import beam as bm
from . import lie
from . import reduction as rd
from . import routes
from .aero import lattice as la
from .aero import uvlm as uv
from .errors import InputError, NumericalFailure
from .routes import ElasticCoordinates, expand_all

_EXACT_UNKNOWNS = 24  # up to this many unknowns, the carried step Jacobian is the exact one
_VERIFY_EVERY = 8  # a step accepted on the estimate is followed within this many steps by a measured one
_MIN_CONTRACTION = 1e-4  # the estimate's floor: a first residual above 1e4 tolerances is always evaluated
_CONTRACTION_MEMORY = 5  # the estimate takes the largest of this many last measured contractions
__all__ = [
    "SimulationOptions",
    "SimulationResult",
    "SimulationError",
    "StepConvergenceError",
    "ElasticCoordinates",
    "elastic_coordinates",
    "expand_all",
    "StepSnapshot",
    "SimulationModel",
    "build_model",
    "ExtendedState",
    "Residual",
    "Iterate",
    "WorkLedger",
    "StepRecord",
    "SimulationState",
    "StepSolver",
    "initial_state",
    "extended_state",
    "evaluate",
    "residual",
    "step",
    "SUMMARY_KEYS",
    "summary",
    "simulate",
]


class SimulationError(InputError):
    """A system or options the simulator cannot run as declared (names the joint or component)."""


class StepConvergenceError(NumericalFailure):
    """A step whose coupled equations did not converge; the state before the step is ``.state``.

    Attributes
    ----------
    state : SimulationState
        The last accepted state (nothing of the failed step is in it).
    evaluations : int
        Residual evaluations the failed step spent.
    reason : str
        The residual left, against the step's force scale.
    """

    def __init__(self, message: str, state: SimulationState, evaluations: int, reason: str):
        super().__init__(message)
        self.state, self.evaluations, self.reason = state, evaluations, reason


@dataclass(frozen=True)
class SimulationOptions:
    """Time stepping and physics switches.

    Attributes
    ----------
    dt, t_end : float
        Time step and end time (s).
    aero : bool
        Couple the UVLM (prescribed wake).
    gravity : bool
        Apply the model file's gravity (``<pinflex:flight gravity=...>``) to the tree and the components.
    full_order : bool
        Ignore the model file's reduction routes and integrate every component in its nodal coordinates.
    wake_rows : int or None
        Wake truncation (rows); default 20 chords of wake.
    tolerance : float
        The step's equations hold to this fraction of their largest force term (inertial, elastic,
        aerodynamic, gravity, joint); with aerodynamics the loads are those of the same iterate, so the
        coupling converges to the same tolerance.
    max_iterations : int
        Residual evaluations per step (each one UVLM step with aerodynamics on).
    initial_coordinates : dict of component name -> ndarray
        Initial elastic coordinates (e.g. a deflected state to release): nodal ``(N - 1, 6)`` for a
        full-order component, the route's ``(m,)`` retained coordinates otherwise.
    accept_estimated : bool
        Accept a step's first quasi-Newton correction without evaluating the residual there where
        the contraction measured on recent steps puts that residual within the tolerance (see the
        module notes); ``False`` evaluates every accepted iterate.
    """

    dt: float = 0.005
    t_end: float = 1.0
    aero: bool = True
    gravity: bool = True
    full_order: bool = False
    wake_rows: int | None = None
    tolerance: float = 1e-6
    max_iterations: int = 30
    initial_coordinates: dict = field(default_factory=dict)
    accept_estimated: bool = True


@dataclass
class SimulationResult:
    """Time histories (one row per step) and the summary.

    ``q_pin, v_pin`` are the file tree's Pinocchio configuration and velocity, ``x, x_dot`` the
    elastic coordinates of all components and their rates (concatenated; reduced where a route is
    used), ``joint_torques (nv,)`` the actuator torque of
    prescribed and locked joints and the spring-damper torque ``k (theta - rest) + c theta_dot`` of
    spring joints (zero on free ones).
    """

    t: list
    q_pin: list
    v_pin: list
    x: list
    x_dot: list
    kinetic: list
    strain: list
    work_aero: list
    work_actuators: list
    work_gravity: list
    work_joints: list
    joint_torques: list
    tip_deflection: list
    summary: dict
    aero_force: list = field(default_factory=list)
    """World resultant of the aerodynamic panel forces ``(3,)`` per step (N); zeros without aerodynamics."""
    generalized_aero: list = field(default_factory=list)
    """Aerodynamic generalized forces ``(nv + nr,)`` per step on ``(v, r_dot)`` (N, N m)."""
    work_external: list = field(default_factory=list)
    """Work of the caller's joint torques and generalized loads (:func:`step`) since ``t = 0`` (J)."""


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
# the simulation model: everything fixed for a run, built once (Model)
# ---------------------------------------------------------------------------------------------


def elastic_coordinates(system: asm.System, *, full_order: bool = False) -> tuple[ElasticCoordinates, ...]:
    """The elastic coordinates of every component as its model file's ``<pinflex:reduction>`` declares
    (:func:`pinflex.routes.component_coordinates`); nodal for every component with ``full_order``.

    Raises
    ------
    SimulationError
        A route that cannot be built (names the file, the beam and the route).
    """
    out = []
    for c in system.components:
        spec = system.spec.beams[c.name]
        kind = rd.RouteKind.FULL if full_order else spec.route
        try:
            out.append(routes.component_coordinates(c.name, spec.model, kind, spec.retained, spec.condensed))
        except rd.ReductionError as exc:
            raise SimulationError(f"{system.spec.path}: beam {c.name!r}: route {kind.value}: {exc}") from exc
    return tuple(out)


@dataclass(frozen=True, eq=False)
class SimulationModel:
    """A run's fixed description (the Model of Pinocchio's Model/Data split): built once by
    :func:`build_model`, read by every step, never changed.

    Attributes
    ----------
    system : pinflex.assembly.System
    options : SimulationOptions
    data : pinocchio.Data
        Scratch buffers of the extended tree for Pinocchio's algorithms (no state is carried in them
        from one call to the next).
    roles : tuple of pinflex.assembly.JointRole
        One per joint of the file's tree.
    comps : tuple of ElasticCoordinates
        One per component, in the system's order.
    strain : pinflex.beam.StrainBatch
        Every component's elements, for the strain-energy gradient.
    r_offsets, n_offsets : ndarray (n_components + 1,)
        Offsets of each component's elastic coordinates in ``r`` and of its nodal coordinates in ``x``.
    nv, nv_ext, nr, nx : int
        Velocity sizes of the file's tree and the extended tree, elastic coordinates, nodal coordinates.
    driven_v, free_v : ndarray of int
        Velocity indices of the driven joints and of the free (unknown) tree coordinates.
    unknown : ndarray of int
        Rows of ``[v; r_dot]`` whose accelerations the step solves for (``free_v``, then every ``r``).
    stiffness_v, damping_v : ndarray (nv,)
        Spring-damper joints' stiffness (N m/rad) and damping (N m s/rad) by velocity index.
    one_dof : tuple of JointRole
        The 1-DoF joints (the history's and summary's torque columns).
    gravity : ndarray (3,) or None
        Gravity (m/s^2) where the run applies it.
    lattice : pinflex.aero.lattice.Lattice or None
        One lattice over every surface, each on its beam's component; ``None`` without aerodynamics.
    surface_components : tuple of int
        The component of each surface (the lattice's order).
    flight : pinflex.aero.uvlm.FlightCondition
    wake_rows : int or None
    uvlm_options : pinflex.aero.uvlm.UVLMOptions
    tips : tuple of ndarray (4, 4)
        Each component's tip reference pose (beam frame).
    round_off : float
        The elastic forces' round-off floor (N): a strain of 100 ulp times the largest stiffness.
    n_steps : int
    """

    system: asm.System
    options: SimulationOptions
    data: object
    roles: tuple
    comps: tuple
    strain: bm.StrainBatch
    r_offsets: np.ndarray
    n_offsets: np.ndarray
    nv: int
    nv_ext: int
    nr: int
    nx: int
    driven_v: np.ndarray
    free_v: np.ndarray
    unknown: np.ndarray
    stiffness_v: np.ndarray
    damping_v: np.ndarray
    one_dof: tuple
    gravity: np.ndarray | None
    lattice: object
    surface_components: tuple
    flight: uv.FlightCondition
    wake_rows: int | None
    uvlm_options: uv.UVLMOptions | None
    tips: tuple
    round_off: float
    n_steps: int

    @property
    def tree(self):
        """The file's joint tree (``pinocchio.Model``): the user's coordinates ``q, v``."""
        return self.system.tree

    @property
    def n_free(self) -> int:
        """The number of free tree coordinates among the unknowns."""
        return len(self.free_v)

    @property
    def springs(self) -> tuple:
        """The joints with a spring or a damper."""
        return tuple(r_ for r_ in self.roles if r_.spring)

    def split(self, r: np.ndarray) -> list[np.ndarray]:
        """``r`` (nr,) as each component's coordinates."""
        o = self.r_offsets
        return [r[o[k] : o[k + 1]] for k in range(len(self.comps))]


def build_model(system: asm.System, options: SimulationOptions = SimulationOptions()) -> SimulationModel:
    """The :class:`SimulationModel` of ``system`` under ``options`` (routes built or read from the cache,
    the lattice on the surfaces at the initial configuration, index maps).

    Raises
    ------
    SimulationError
        Options or a system the simulator cannot run (names the file, joint or component).
    """
    o = options
    if not (o.dt > 0 and o.t_end > 0):
        raise SimulationError(f"dt and t_end must be positive, got {o.dt}, {o.t_end}")
    model, spec = system.tree, system.spec
    try:
        roles = asm.joint_roles(system)
    except asm.AssemblyError as exc:
        raise SimulationError(str(exc)) from exc
    comps = elastic_coordinates(system, full_order=o.full_order)
    names = [ec.name for ec in comps]
    for k in o.initial_coordinates:
        if k not in names:
            raise SimulationError(f"{spec.path}: initial coordinates for unknown component {k!r}")
    nv = model.nv
    roffs = np.cumsum([0] + [ec.size for ec in comps])
    noffs = np.cumsum([0] + [ec.n_nodal for ec in comps])
    nr = int(roffs[-1])
    driven_v = np.array([model.joints[r_.joint].idx_v for r_ in roles if r_.driven], dtype=int)
    free_v = np.array(
        [model.joints[r_.joint].idx_v + i for r_ in roles if not r_.driven for i in range(model.joints[r_.joint].nv)],
        dtype=int,
    )
    k_v, c_v = np.zeros(nv), np.zeros(nv)
    for r_ in roles:
        if r_.spring:
            k_v[model.joints[r_.joint].idx_v] = r_.stiffness
            c_v[model.joints[r_.joint].idx_v] = r_.damping
    g_vec = spec.flight.gravity
    partial = dict(
        system=system, options=o, data=system.data(), roles=roles, comps=comps,
        strain=bm.strain_batch([ec.beam for ec in comps], names), r_offsets=roffs, n_offsets=noffs,
        nv=nv, nv_ext=system.model.nv, nr=nr, nx=int(noffs[-1]), driven_v=driven_v, free_v=free_v,
        unknown=np.concatenate([free_v, nv + np.arange(nr)]).astype(int), stiffness_v=k_v, damping_v=c_v,
        one_dof=tuple(r_ for r_ in roles if model.joints[r_.joint].nv == 1),
        gravity=g_vec if (o.gravity and np.any(g_vec)) else None,
        tips=tuple(ec.beam.reference_poses[-1] for ec in comps),
        # the elastic forces' round-off floor: a strain of one ulp times the largest stiffness (N)
        round_off=100 * np.finfo(float).eps * max([float(np.abs(ec.beam.stiffness).max()) for ec in comps] + [1.0]),
        n_steps=int(round(o.t_end / o.dt)),
    )  # fmt: skip
    return SimulationModel(**partial, **_aerodynamics(system, o, comps, roles, roffs))


def _aerodynamics(system, o: SimulationOptions, comps, roles, roffs) -> dict:
    """The lattice (at the initial configuration), flight condition, wake rows and UVLM options of a run."""
    spec = system.spec
    surf = list(spec.surfaces.values())
    comp_of = {ec.name: k for k, ec in enumerate(comps)}
    flight = uv.FlightCondition(velocity=tuple(spec.flight.velocity), density=spec.flight.density)
    out = dict(lattice=None, surface_components=tuple(comp_of[s.beam] for s in surf), flight=flight,
               wake_rows=o.wake_rows, uvlm_options=None)  # fmt: skip
    if not (o.aero and surf):
        return out
    q, v, _ = _initial_tree(system.tree, roles)
    r = np.concatenate(_initial_coordinates(spec.path, comps, o)) if comps else np.zeros(0)
    xs = [r[roffs[k] : roffs[k + 1]] for k in range(len(comps))]
    parts = expand_all(comps, xs, [np.zeros_like(x) for x in xs], curvature=False)
    q_e = asm.extended_state(system, q, v, [p_[0] for p_ in parts], [p_[1] for p_ in parts], maps=False)[0]
    B0 = asm.root_poses(system, system.data(), q_e)
    lat = la.build_lattice([s.attachment for s in surf], root_poses=[B0[comp_of[s.beam]] for s in surf])
    if not np.any(flight.velocity):
        raise SimulationError(f"{spec.path}: aerodynamics on but the flight velocity is zero")
    rows = o.wake_rows
    if rows is None:
        chord = max(float(np.max(s.attachment.planform.chord)) for s in surf)
        rows = int(np.ceil(20 * chord / (np.linalg.norm(flight.velocity) * o.dt)))
    out.update(lattice=lat, wake_rows=rows, uvlm_options=uv.UVLMOptions(dt=o.dt, max_wake_rows=rows))
    return out


def _initial_coordinates(path: str, comps, o: SimulationOptions) -> list[np.ndarray]:
    """Each component's initial elastic coordinates (``options.initial_coordinates``, zeros elsewhere)."""
    parts = []
    for ec in comps:
        r0 = np.asarray(o.initial_coordinates.get(ec.name, np.zeros(ec.size)), dtype=float).reshape(-1)
        if r0.shape != (ec.size,) or not np.isfinite(r0).all():
            what = "nodal coordinates (N - 1, 6)" if ec.route is None else f"route {ec.route.name} coordinates"
            raise SimulationError(
                f"{path}: initial coordinates of {ec.name!r} must be {ec.size} finite {what}, got shape {r0.shape}"
            )
        parts.append(r0)
    return parts


def _initial_tree(model, roles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tree's ``(q, v, a)`` at ``t = 0``: neutral, each joint with a law at its start angle, the
    driven joints' motion at ``t = 0``."""
    import pinocchio as pin

    q = pin.neutral(model)
    for r_ in roles:
        if model.joints[r_.joint].nv == 1 and r_.law is not None:
            asm.set_joint_angle(model, q, r_.joint, r_.law.start_angle)
    v, a = np.zeros(model.nv), np.zeros(model.nv)
    _apply_driven(model, driven_motion(roles, model, 0.0), q, v, a)
    return q, v, a


def driven_motion(roles, model, t: float) -> list[tuple[int, int, float, float, float]]:
    """The driven joints' ``(joint, velocity index, angle, rate, acceleration)`` at time ``t`` (rad, rad/s,
    rad/s^2); a driven joint without a law is locked at zero."""
    return [
        (r_.joint, model.joints[r_.joint].idx_v, *(r_.law.angle(t) if r_.law is not None else (0.0, 0.0, 0.0)))
        for r_ in roles
        if r_.driven
    ]


def _apply_driven(model, motion, q, v, a) -> None:
    """Write a :func:`driven_motion` into ``(q, v, a)`` (in place)."""
    for j, i, th, dth, ddth in motion:
        asm.set_joint_angle(model, q, j, th)
        v[i], a[i] = dth, ddth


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

    def scale(self, unknown: np.ndarray) -> float:
        """The largest force term on the ``unknown`` rows (the tolerance's reference, N or N m)."""
        s = max(np.abs(p_[unknown]).max() for p_ in (self.inertia, self.elastic, self.aero, self.gravity))
        if self.external is not None:
            s = max(s, np.abs(self.external[unknown]).max())
        return max(s, np.abs(self.joints).max(initial=0.0), 1e-12)

    def torques(self, model: SimulationModel) -> np.ndarray:
        """``(nv,)``: the actuator torque of the driven joints and the spring-damper torque
        ``k (theta - rest) + c theta_dot`` of spring joints (zero on free ones), N m."""
        tau = np.zeros(model.nv)
        tau[model.driven_v] = self.rows[model.driven_v]
        springs = model.stiffness_v + model.damping_v > 0
        tau[springs] = -self.joints[springs]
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
        The largest displacement of a component's tip from its undeformed position on its root (m).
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
    kinematics : pinflex.assembly.RootKinematics or None
        Root kinematics of the state where a step computed them (the UVLM's surfaces at ``t_n``).
    wake_restart : tuple or None
        ``(Wake, Gamma_n[, Gamma_n-1])``: where the next UVLM step restarts; ``None`` before the first.
    uvlm_steps : int
        UVLM steps taken (its ``dGamma/dt`` is second order from the third on).
    history : tuple of ndarray
        The unknown accelerations of the last (up to three) instants, for the step's predictor.
    residual : Residual
        The equations at this state (its loads enter the next step's work).
    record : StepRecord
    solver : StepSolver
        The quasi-Newton solver's carried state (its Jacobian and contraction history); a work
        object shared by the states of one run.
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
    kinematics: asm.RootKinematics | None
    wake_restart: tuple | None
    uvlm_steps: int
    history: tuple
    residual: Residual
    record: StepRecord
    solver: StepSolver

    @property
    def works(self) -> WorkLedger:
        return self.record.works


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


def _joint_loads(model: SimulationModel, q, v) -> np.ndarray:
    """The spring-damper joints' torques ``-k (theta - rest) - c theta_dot`` (nv,), N m."""
    S = np.zeros(model.nv)
    for r_ in model.springs:
        i = model.tree.joints[r_.joint].idx_v
        S[i] = -r_.stiffness * (asm.joint_angle(model.tree, q, r_.joint) - r_.rest) - r_.damping * v[i]
    return S


def _forces(model: SimulationModel, q, v, a, r_ddot, ext: ExtendedState, Qz, external, kin=None) -> Residual:
    """The :class:`Residual` at a state with its accelerations, given the extended aerodynamic loads ``Qz``."""
    system, nv, nv_e, nx = model.system, model.nv, model.nv_ext, model.nx
    M, b = asm.system_inertial_terms(system, model.data, ext.q_ext, ext.v_ext, ext.x, ext.x_dot, kinematics=kin)
    g, U = bm.strain_gradient(model.strain, ext.x)
    if model.gravity is not None:
        G = asm.gravity_forces(system, model.data, ext.q_ext, ext.x, model.gravity)
    else:
        G = np.zeros(nv_e + nx)
    S = _joint_loads(model, q, v)
    T = ext.T
    zdd = T @ np.concatenate([a, r_ddot]) + ext.offset
    inertia = T.T @ (M @ zdd + b)
    elastic = T[nv_e:].T @ g
    Qr, Gr = T.T @ Qz, T.T @ G
    F = inertia + elastic - Qr - Gr
    F[:nv] -= S
    if external is not None:
        F -= external
    return Residual(F, inertia, elastic, Qr, Gr, S, external, M, U, kin)


def _surface_states(model: SimulationModel, ext: ExtendedState, kin=None) -> list:
    """The surfaces' beam states at an extended state (root poses and twists from ``kin`` where given)."""
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext) if kin is None else kin
    B, V = kin.poses, kin.twists
    states = []
    for k in model.surface_components:
        xf = np.concatenate([np.zeros((1, 6)), ext.x[k]])
        xdf = np.concatenate([np.zeros((1, 6)), ext.x_dot[k]])
        states.append(uv.SurfaceState(x=xf, x_dot=xdf, B=B[k], V_B=V[k]))
    return states


def _aero_forces(model: SimulationModel, kin, loads) -> np.ndarray:
    """Generalized aerodynamic forces on the extended ``(q_ext, nodal x)`` of the UVLM loads."""
    nv_e, noffs = model.nv_ext, model.n_offsets
    Qz = np.zeros(nv_e + model.nx)
    J = kin.jacobians
    for k, gen in zip(model.surface_components, loads.generalized()):
        Qz[:nv_e] += J[k].T @ gen.root
        Qz[nv_e + noffs[k] : nv_e + noffs[k + 1]] += gen.nodal[1:].reshape(-1)
    return Qz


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


# ---------------------------------------------------------------------------------------------
# one step: Newmark's rule on the group, the coupled residual, the quasi-Newton solver
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StepContext:
    """What is fixed for every iterate of one step: its end time ``t1`` (s), the driven joints' motion
    there (:func:`driven_motion`) and the caller's loads (:func:`external_rows`)."""

    t1: float
    motion: list
    external: np.ndarray | None = None
    law: object = None

    def loads(self, model: SimulationModel, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """The caller's generalized loads ``(nv + nr,)`` at an iterate's ``(q, v)`` (``None`` without any)."""
        if self.law is None:
            return self.external
        tau = external_rows(model, self.law(self.t1, q, v), None)
        return tau if self.external is None else tau + self.external


def step_context(model: SimulationModel, state: SimulationState, joint_torques=None, external_loads=None):
    """The :class:`StepContext` of the step from ``state`` to ``t_{n+1} = (n + 1) dt``."""
    t1 = (state.n + 1) * model.options.dt
    motion = driven_motion(model.roles, model.tree, t1)
    if callable(joint_torques):
        return StepContext(t1, motion, external_rows(model, None, external_loads), joint_torques)
    return StepContext(t1, motion, external_rows(model, joint_torques, external_loads))


def _advance(model: SimulationModel, state: SimulationState, A: np.ndarray, motion) -> tuple:
    """Newmark's average-acceleration rule from ``state`` with the unknown accelerations ``A`` at
    ``t_{n+1}``: ``(q, v, a, r, r_dot, r_ddot)`` there; the tree's configuration advances on its group."""
    import pinocchio as pin

    dt, nF = model.options.dt, model.n_free
    q, v, a, r, rd_, ra = state.q, state.v, state.a, state.r, state.r_dot, state.r_ddot
    a1 = a.copy()
    a1[model.free_v] = A[:nF]
    for _, i, _, _, ddth in motion:  # the driven accelerations at t1
        a1[i] = ddth
    q1 = pin.integrate(model.tree, q, dt * v + 0.25 * dt**2 * (a + a1))
    v1 = v + 0.5 * dt * (a + a1)
    _apply_driven(model.tree, motion, q1, v1, a1)
    ra1 = A[nF:]
    r1 = r + dt * rd_ + 0.25 * dt**2 * (ra + ra1)
    rd1 = rd_ + 0.5 * dt * (ra + ra1)
    return q1, v1, a1, r1, rd1, ra1


def evaluate(model: SimulationModel, state: SimulationState, accelerations: np.ndarray, context: StepContext) -> Iterate:
    """The step's :class:`Iterate` at the unknown accelerations ``accelerations`` ``(len(model.unknown),)``:
    the state at ``t_{n+1}``, its extended state, one UVLM step to ``t_{n+1}`` on it (restarted from
    the wake at ``t_n``) and the residual with those loads."""
    q1, v1, a1, r1, rd1, ra1 = _advance(model, state, accelerations, context.motion)
    ext1 = extended_state(model, q1, v1, r1, rd1)
    kin = asm.root_kinematics(model.system, model.data, ext1.q_ext, ext1.v_ext)  # shared by the loads and the inertia
    ur = None
    if model.lattice is None:
        Qz = np.zeros(model.nv_ext + model.nx)
    else:
        s1 = _surface_states(model, ext1, kin)
        half = 0.5 * model.options.dt

        def surfaces(t, state=state, s1=s1):
            return _surface_states(model, state.extended, state.kinematics) if t <= half else s1

        ur = uv.simulate_uvlm(model.lattice, model.flight, surfaces, 1, model.uvlm_options, restart=state.wake_restart)
        Qz = _aero_forces(model, kin, ur.loads[-1])
    res = _forces(model, q1, v1, a1, ra1, ext1, Qz, context.loads(model, q1, v1), kin)
    return Iterate(accelerations, q1, v1, a1, r1, rd1, ra1, ext1, res, ur)


def residual(
    model: SimulationModel, state: SimulationState, accelerations: np.ndarray, *, joint_torques=None, external_loads=None
) -> Residual:
    """The coupled equations of the step from ``state`` at the unknown accelerations ``accelerations``
    (see the module notes): zero on ``model.unknown`` at the step's solution."""
    ctx = step_context(model, state, joint_torques, external_loads)
    return evaluate(model, state, np.asarray(accelerations, dtype=float), ctx).residual


def structural_jacobian(model: SimulationModel, it: Iterate) -> np.ndarray:
    """``T^T M T + dt/2 C + dt^2/4 K`` on the unknown rows (the structure's own tangent of the step)."""
    nv, roffs, dt = model.nv, model.r_offsets, model.options.dt
    T = it.extended.T
    K = np.diag(np.concatenate([model.stiffness_v, np.zeros(model.nr)]))
    for k, ec in enumerate(model.comps):
        Yk = it.extended.tangents[k]
        K[nv + roffs[k] : nv + roffs[k + 1], nv + roffs[k] : nv + roffs[k + 1]] = (
            Yk.T @ bm.coordinate_stiffness(ec.beam, it.extended.x[k]) @ Yk
        )
    C = np.diag(np.concatenate([model.damping_v, np.zeros(model.nr)]))
    Jm = T.T @ it.residual.mass @ T + 0.5 * dt * C + 0.25 * dt**2 * K
    return Jm[np.ix_(model.unknown, model.unknown)]


def reduced_mass(model: SimulationModel, it: Iterate) -> np.ndarray:
    """``T^T M T`` on the unknowns: the leading term of the step Jacobian, exact at every iterate."""
    T = it.extended.T[:, model.unknown]
    return T.T @ it.residual.mass @ T


def exact_jacobian(model, state, context: StepContext, it: Iterate, resid: np.ndarray, floor: float) -> np.ndarray:
    """The step residual's Jacobian at ``it`` by forward differences (one evaluation per unknown).

    Each unknown's step lifts its own column above the residual's round-off floor: stiff elastic
    forces carry an absolute noise of about ``floor`` (N), so a light coordinate's step is
    ``1e3 floor / |J_s,ii|`` with the structure's tangent ``J_s``, within ``[1e-7, 1e-2] max(1, |A|)``.
    """
    Av, unknown = it.accelerations, model.unknown
    diag = np.abs(np.diag(structural_jacobian(model, it)))
    size = max(1.0, float(np.abs(Av).max()))
    h = np.clip(1e3 * floor / np.maximum(diag, 1e-300), 1e-7 * size, 1e-2 * size)
    Jx = np.empty((len(unknown), len(unknown)))
    for i in range(len(unknown)):
        e = Av.copy()
        e[i] += h[i]
        Jx[:, i] = (evaluate(model, state, e, context).residual.rows[unknown] - resid) / h[i]
    return Jx


def corrected(model, state, context: StepContext, it0: Iterate, A: np.ndarray, dA: np.ndarray) -> Iterate:
    """The iterate of the corrected accelerations ``A = A_0 + dA`` without a new evaluation of the residual.

    The correction moves the structure's velocities by ``dt/2 dA`` and its positions by ``dt^2/4 dA``:
    the UVLM step is solved again on the iterate's positions with the new surface rates
    (:func:`pinflex.aero.uvlm.resolve_rates`), the strain energy and the joint springs are evaluated
    at the new state, and the prescribed joints' rows (the actuator torques) take the inertial and
    aerodynamic parts of the change, ``T^T M T dA`` and ``T^T (Q_new - Q_0)``.
    """
    q1, v1, a1, r1, rd1, ra1 = _advance(model, state, A, context.motion)
    ext2 = extended_state(model, q1, v1, r1, rd1, state_only=True)
    res0, T0 = it0.residual, it0.extended.T
    F1 = res0.rows + T0.T @ (res0.mass @ (T0[:, model.unknown] @ dA))
    S1 = _joint_loads(model, q1, v1)
    U1 = bm.strain_gradient(model.strain, ext2.x)[1]
    ur1, kin1, Qr1 = it0.uvlm, None, res0.aero
    if it0.uvlm is not None:
        kin1 = asm.root_kinematics(model.system, model.data, ext2.q_ext, ext2.v_ext)
        states = _surface_states(model, ext2, kin1)
        ur1 = uv.resolve_rates(model.lattice, model.flight, it0.uvlm, states, model.uvlm_options)
        Qr1 = T0.T @ _aero_forces(model, res0.kinematics, ur1.loads[-1])
        F1 -= Qr1 - res0.aero
    F1[: model.nv] += res0.joints - S1
    external = res0.external
    if context.law is not None:  # the control law at the corrected state
        external = context.loads(model, q1, v1)
        F1 -= external - res0.external
    F1[model.unknown] = 0.0  # the correction solves the linearized equations
    res1 = Residual(F1, res0.inertia, res0.elastic, Qr1, res0.gravity, S1, external, res0.mass, U1, kin1)
    return Iterate(A, q1, v1, a1, r1, rd1, ra1, ext2, res1, ur1)


class SingularStepError(NumericalFailure):
    """A step Jacobian (or the initial mass matrix on the unknowns) that cannot be solved."""


def _solve(J: np.ndarray, rhs: np.ndarray, what: str) -> np.ndarray:
    try:
        return np.linalg.solve(J, rhs)
    except np.linalg.LinAlgError as exc:
        raise SingularStepError(f"{what} is singular ({exc})") from None


class StepSolver:
    """The step's quasi-Newton solver (see the module notes): it owns the carried Jacobian, the
    contraction history and the acceptance rule, and carries them from one step to the next (the
    Data of the run's Model/Data split: one solver per run).

    Attributes
    ----------
    jacobian : ndarray (n_unknown, n_unknown) or None
        The carried step Jacobian (exact by forward differences for up to ``_EXACT_UNKNOWNS``
        unknowns, the structure's tangent above).
    jacobian_exact : bool
    jacobian_mass : ndarray or None
        The reduced mass ``T^T M T`` of the state where the carried Jacobian was formed.
    refresh : bool
        Renew the Jacobian at the next step.
    slow : bool
        The last step needed three evaluations or more.
    contractions : list of float
        Residual after / before the first correction on the last steps that measured it.
    estimated_since, estimated_total : int
        Steps accepted on the estimate since the last measured one, and in all.
    """

    def __init__(self):
        self.jacobian = None
        self.jacobian_exact = False
        self.jacobian_mass = None
        self.refresh = False
        self.slow = False
        self.contractions: list[float] = []
        self.estimated_since = 0
        self.estimated_total = 0

    def _form(self, model, state, context, it, resid, floor) -> tuple[np.ndarray, bool, bool, int]:
        """A new carried Jacobian at ``it``: ``(J, exact, structural, evaluations spent)``."""
        n = len(model.unknown)
        if n <= _EXACT_UNKNOWNS:
            self.jacobian, exact, structural, spent = exact_jacobian(model, state, context, it, resid, floor), True, False, n
        else:
            self.jacobian, exact, structural, spent = structural_jacobian(model, it), False, True, 0
        self.jacobian_exact, self.jacobian_mass = exact, reduced_mass(model, it)
        self.contractions.clear()  # measured on the Jacobian just replaced
        self.refresh = False
        return self.jacobian.copy(), exact, structural, spent

    def _estimate_allowed(self, model, it: Iterate, size: float, limit: float) -> bool:
        """Whether the first correction may be accepted unevaluated (the module notes, "Acceptance")."""
        return bool(
            model.options.accept_estimated
            and self.contractions
            and (it.uvlm is None or it.uvlm.last_step is not None)  # a step the UVLM can solve again
            and self.estimated_since < _VERIFY_EVERY
            and max(max(self.contractions), _MIN_CONTRACTION) * size <= limit
        )

    def solve(self, model: SimulationModel, state: SimulationState, context: StepContext, A: np.ndarray):
        """Quasi-Newton on the step's accelerations from the predictor ``A``, monolithic in the coupling.

        Starts from the carried Jacobian, refreshed at the first step and after a step that needed
        more than three evaluations or the second step in a row that needed three (above
        ``_EXACT_UNKNOWNS``, an exact Jacobian once computed is kept until it stalls), its reduced
        mass ``T^T M T`` replaced by the first iterate's; Broyden's rank-one updates correct it within
        the step. Where an iterate does not halve the residual, the step returns to its best iterate
        with the structure's own tangent, then with the exact Jacobian (a heavy chain on a light port
        makes the inertia's configuration dependence dominant). After the first evaluation, the
        first correction is accepted unevaluated where the largest recently measured contraction (at
        least ``1e-4``) times the residual is within the tolerance (:func:`corrected`).

        Returns
        -------
        iterate : Iterate or None
            The accepted iterate; ``None`` where the step did not converge.
        evaluations : int
        failure : str or None
            The residual left, where the step did not converge.
        estimated : bool
            Accepted on the estimate.
        """
        o, unknown = model.options, model.unknown
        best, prev, refreshed, exact, resid, scale, count, its = None, None, False, False, None, 1.0, 0, 0
        J, first, fresh = None, None, False
        for _ in range(o.max_iterations):
            it = evaluate(model, state, A, context)
            count, its = count + 1, its + 1
            resid = it.residual.rows[unknown]
            if not len(unknown):
                return it, count, None, False
            scale = it.residual.scale(unknown)
            floor = model.round_off * max(1.0, float(np.abs(it.extended.T).max()))
            size = np.abs(resid).max()
            limit = max(o.tolerance * scale, floor)
            if its == 2 and first is not None and not fresh:  # the carried Jacobian's contraction
                self.contractions.append(size / first)
                del self.contractions[:-_CONTRACTION_MEMORY]
                self.estimated_since = 0
            if size <= limit:
                self.refresh = its > 3 or (its == 3 and self.slow)  # the Jacobian lags: renew it
                self.slow = its >= 3
                return it, count, None, False
            if J is None:
                # a large system keeps a carried exact Jacobian: the stall path below renews it
                n = len(unknown)
                if self.jacobian is None or (self.refresh and (n <= _EXACT_UNKNOWNS or not self.jacobian_exact)):
                    J, exact, refreshed, spent = self._form(model, state, context, it, resid, floor)
                    count, fresh = count + spent, True  # formed here: no measure of the carried one
                else:  # the carried Jacobian with the reduced mass of this iterate in place of its own
                    J = self.jacobian + (reduced_mass(model, it) - self.jacobian_mass)
            elif best is not None and size > 0.5 * best[0]:
                size, it, resid = best
                A = it.accelerations
                if not refreshed:
                    J, refreshed = structural_jacobian(model, it), True
                elif not exact:
                    J, exact = exact_jacobian(model, state, context, it, resid, floor), True
                    count += len(unknown)
                else:
                    break
                self.jacobian, self.jacobian_exact, self.jacobian_mass = J.copy(), exact, reduced_mass(model, it)
                self.contractions.clear()
            else:  # Broyden's rank-one correction from the last step taken
                dA, dr = A - prev[0], resid - prev[1]
                J = J + np.outer(dr - J @ dA, dA) / max(float(dA @ dA), 1e-300)
            if best is None or size < best[0]:
                best = (size, it, resid)
            prev = (A, resid)
            dA = -_solve(J, resid, f"the step Jacobian at t = {context.t1:.6g} s")
            A = A + dA
            if not np.isfinite(A).all():
                break
            if its == 1:
                first = size
                if self._estimate_allowed(model, it, size, limit):
                    self.estimated_since += 1
                    self.estimated_total += 1
                    self.refresh, self.slow = False, False
                    return corrected(model, state, context, it, A, dA), count, None, True
        self.refresh = True
        return None, count, f"residual {np.abs(resid).max():.3e} of {scale:.3e}", False


def _record(model: SimulationModel, it: Iterate, t: float, works: WorkLedger, tau, evaluations: int, estimated: bool):
    """The :class:`StepRecord` of an accepted iterate (or of the initial state) at time ``t``."""
    ext, res = it.extended, it.residual
    B = res.kinematics.poses if res.kinematics is not None else asm.root_poses(model.system, model.data, ext.q_ext)
    loads = None if it.uvlm is None else it.uvlm.loads[-1]
    zd = np.concatenate([ext.v_ext] + [x_.reshape(-1) for x_ in ext.x_dot])
    kinetic = float(0.5 * zd @ res.mass @ zd)  # asm.kinetic_energy with the step's mass matrix
    defl = 0.0
    for k, tip0 in enumerate(model.tips):
        tip = tip0 @ lie.exp(ext.x[k][-1])  # the tip node's pose G_N = G_N^0 Exp(x_N)
        defl = max(defl, float(np.linalg.norm((B[k] @ tip)[:3, 3] - (B[k] @ tip0)[:3, 3])))
    return StepRecord(
        t=t, q=it.q.copy(), v=it.v.copy(), r=it.r.copy(), r_dot=it.r_dot.copy(), kinetic=kinetic,
        strain=res.strain_energy, works=works, torques=tau.copy(), tip_deflection=defl,
        aero_force=np.zeros(3) if loads is None else np.array(loads.total_force), generalized_aero=np.array(res.aero),
        evaluations=evaluations, estimated=estimated, extended=ext, root_poses=B, loads=loads,
        wake=None if it.uvlm is None else it.uvlm.wake,
    )  # fmt: skip


def initial_state(model: SimulationModel) -> SimulationState:
    """The state at ``t = 0``: the tree at its start angles, the components at
    ``options.initial_coordinates`` at rest, the unknown accelerations from the equations at rest
    (no aerodynamic loads at ``t = 0``)."""
    q, v, a = _initial_tree(model.tree, model.roles)
    parts = _initial_coordinates(model.system.spec.path, model.comps, model.options)
    r = np.concatenate(parts) if parts else np.zeros(0)
    rd_, ra = np.zeros(model.nr), np.zeros(model.nr)
    ext = extended_state(model, q, v, r, rd_)
    res = _forces(model, q, v, a, ra, ext, np.zeros(model.nv_ext + model.nx), None)
    unknown, F = model.unknown, res.rows
    if len(unknown):
        Mr = ext.T.T @ res.mass @ ext.T
        A0 = -_solve(Mr[np.ix_(unknown, unknown)], F[unknown], "the mass matrix on the unknowns at t = 0")
        a[model.free_v] = A0[: model.n_free]
        ra = A0[model.n_free :].copy()
        F = F + Mr[:, unknown] @ A0
        res = Residual(F, res.inertia, res.elastic, res.aero, res.gravity, res.joints, None, res.mass,
                       res.strain_energy, res.kinematics)  # fmt: skip
    it = Iterate(np.concatenate([a[model.free_v], ra]), q, v, a, r, rd_, ra, ext, res)
    record = _record(model, it, 0.0, WorkLedger(), res.torques(model), 0, False)
    return SimulationState(
        t=0.0, n=0, q=q, v=v, a=a, r=r, r_dot=rd_, r_ddot=ra, extended=ext, kinematics=None, wake_restart=None,
        uvlm_steps=0, history=(it.accelerations,), residual=res, record=record, solver=StepSolver(),
    )  # fmt: skip


def _predictor(history: tuple) -> np.ndarray:
    """The accelerations extrapolated from the last instants (exact for a quadratic history)."""
    if len(history) == 1:
        return history[-1]
    if len(history) == 2:
        return 2 * history[-1] - history[-2]
    return 3 * history[-1] - 3 * history[-2] + history[-3]


def _works(model: SimulationModel, state: SimulationState, it: Iterate, tau: np.ndarray) -> WorkLedger:
    """The work ledger after the step from ``state`` to ``it`` (trapezoidal in time)."""
    import pinocchio as pin

    prev, res, W, dv = state.residual, it.residual, state.record.works, model.driven_v
    tau_prev = state.record.torques
    dz = np.concatenate([pin.difference(model.tree, state.q, it.q), it.r - state.r])
    external = W.external
    if prev.external is not None or res.external is not None:
        zero = np.zeros(model.nv + model.nr)
        e0 = zero if prev.external is None else prev.external
        e1 = zero if res.external is None else res.external
        external = W.external + 0.5 * (e0 + e1) @ dz
    return WorkLedger(
        aero=W.aero + 0.5 * (prev.aero + res.aero) @ dz,
        actuators=W.actuators + 0.5 * (tau_prev[dv] + tau[dv]) @ dz[dv],
        gravity=W.gravity + 0.5 * (prev.gravity + res.gravity) @ dz,
        joints=W.joints + 0.5 * (prev.joints + res.joints) @ dz[: model.nv],
        external=external,
    )


def step(
    model: SimulationModel, state: SimulationState, *, joint_torques=None, external_loads=None
) -> tuple[SimulationState, StepRecord]:
    """Advance ``state`` by one step of ``model.options.dt`` (the coupled step of the module notes).

    Parameters
    ----------
    model : SimulationModel
    state : SimulationState
    joint_torques : ndarray (nv,) or callable ``(t, q, v) -> ndarray (nv,)``, optional
        Torques (N m) on the file tree's velocity coordinates. An array is held over the step (a
        torque computed from ``state``, sampled); a callable is a control law evaluated at every
        iterate on the step's end state ``(t_{n+1}, q_{n+1}, v_{n+1})``, so it is integrated
        implicitly with the structure, as the joint springs are (a stiff feedback law on a light
        hinge needs no smaller step). Their work is the ledger's ``external``.
    external_loads : ndarray (nv + nr,), optional
        Generalized forces on ``(v, r_dot)``, held over the step.

    Returns
    -------
    state : SimulationState
        The state at ``t_{n+1}``.
    record : StepRecord
        Its record (``state.record``).

    Raises
    ------
    StepConvergenceError
        The step's equations did not converge (the state before the step is on the error).
    pinflex.errors.NumericalFailure
        Any other numerical failure of the step (a singular Jacobian, a chart leaving its domain,
        a non-finite UVLM state).
    """
    context = step_context(model, state, joint_torques, external_loads)
    solver = state.solver
    if model.lattice is not None and state.uvlm_steps == 2:
        # the UVLM's dGamma/dt turns second order (eq:discrete_bernoulli): the apparent-mass part of
        # the step Jacobian grows by 3/2, so it is renewed and its contraction measured anew
        solver.refresh = True
        solver.contractions.clear()
    it, count, failure, estimated = solver.solve(model, state, context, _predictor(state.history).copy())
    if failure:
        raise StepConvergenceError(
            f"structure did not converge at step {state.n + 1} (t = {context.t1:.6g} s): {failure}", state, count, failure
        )
    wake, uvlm_steps = state.wake_restart, state.uvlm_steps
    if it.uvlm is not None:
        gamma = it.uvlm.gamma[-1]
        wake = (it.uvlm.wake, gamma) + ((state.wake_restart[1],) if uvlm_steps >= 1 else ())
        uvlm_steps += 1
    tau = it.residual.torques(model)
    record = _record(model, it, context.t1, _works(model, state, it, tau), tau, count, estimated)
    new = SimulationState(
        t=context.t1, n=state.n + 1, q=it.q, v=it.v, a=it.a, r=it.r, r_dot=it.r_dot, r_ddot=it.r_ddot,
        extended=it.extended, kinematics=it.residual.kinematics, wake_restart=wake, uvlm_steps=uvlm_steps,
        history=(state.history + (it.accelerations,))[-3:], residual=it.residual, record=record, solver=solver,
    )  # fmt: skip
    return new, record


# ---------------------------------------------------------------------------------------------
# a run: the loop over step() with its observers, and the summary
# ---------------------------------------------------------------------------------------------

SUMMARY_KEYS: dict[str, str] = {
    "model": "the model's name",
    "t_end": "the last recorded time (s)",
    "steps": "steps taken",
    "dt": "time step (s)",
    "wall_s": "wall time of the whole simulate() call, set-up included (s)",
    "realtime_factor": "simulated time over wall time",
    "max_tip_deflection_m": "largest displacement of a component's tip from its undeformed position on its root (m)",
    "energy_residual_rel": "largest |E - E_0 - W| over the run, relative to the largest energy or work",
    "joint_torque_peak_Nm": "per 1-DoF joint, the largest |actuator or spring-damper torque| (N m)",
    "stopped_because": "'t_end reached', or why the run stopped early",
    "aero": "whether the UVLM was coupled",
    "gravity": "the gravity vector applied (m/s^2), or null",
    "wake_rows": "wake truncation (rows), or null without aerodynamics",
    "components": "per component, 'full' or its route's name",
    "elastic_coordinates": "number of elastic coordinates (reduced where a route is used)",
    "joints": "per joint, 'driven', 'spring_damper' or 'free'",
    "coupling_iterations_mean": "residual evaluations per step, on average",
    "coupling_steps_estimated": "steps accepted on the estimate (see the module notes)",
    "coupling": "the coupling scheme, in words",
}
"""The keys of ``summary.json`` (and :attr:`SimulationResult.summary`) with their units: a contract
for scripts (keys are added, never renamed or dropped)."""


class HistoryWriter:
    """Observer that appends one row per recorded instant to ``history.csv`` (flushed as the run goes)."""

    def __init__(self, model: SimulationModel, path: Path):
        tree = model.tree
        self.model = model
        self._file = open(path, "w")  # noqa: SIM115 - kept open for the run, closed by close()
        qcols = []
        for j in range(1, tree.njoints):
            nq_j = tree.joints[j].nq
            qcols += [f"q_{tree.names[j]}"] if nq_j == 1 else [f"q_{tree.names[j]}_{i}" for i in range(nq_j)]
        self._file.write(",".join(["t", *qcols, "tip_deflection_m", "kinetic_J", "strain_J", "work_aero_J",
                                   "work_actuators_J", "work_gravity_J", "work_joints_J",
                                   *[f"torque_{r_.name}_Nm" for r_ in model.one_dof]]) + "\n")  # fmt: skip

    def __call__(self, rec: StepRecord) -> None:
        W, tree = rec.works, self.model.tree
        torques = [rec.torques[tree.joints[r_.joint].idx_v] for r_ in self.model.one_dof]
        row = [rec.t, *rec.q, rec.tip_deflection, rec.kinetic, rec.strain, W.aero, W.actuators, W.gravity, W.joints,
               *torques]  # fmt: skip
        self._file.write(",".join(f"{v_:.10g}" for v_ in row) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _new_result() -> SimulationResult:
    return SimulationResult([], [], [], [], [], [], [], [], [], [], [], [], [], {})


def collect(result: SimulationResult, rec: StepRecord) -> None:
    """Append a :class:`StepRecord` to the histories of ``result``."""
    W = rec.works
    result.aero_force.append(rec.aero_force)
    result.generalized_aero.append(rec.generalized_aero)
    result.t.append(rec.t)
    result.q_pin.append(rec.q)
    result.v_pin.append(rec.v)
    result.x.append(rec.r)
    result.x_dot.append(rec.r_dot)
    result.kinetic.append(rec.kinetic)
    result.strain.append(rec.strain)
    result.work_aero.append(W.aero)
    result.work_actuators.append(W.actuators)
    result.work_gravity.append(W.gravity)
    result.work_joints.append(W.joints)
    result.work_external.append(W.external)
    result.joint_torques.append(rec.torques)
    result.tip_deflection.append(rec.tip_deflection)


def summary(model: SimulationModel, result: SimulationResult, *, stopped: str, evaluations, estimated: int,
            wall: float) -> dict:  # fmt: skip
    """The run's summary (:data:`SUMMARY_KEYS`) from its histories."""
    E = np.array(result.kinetic) + np.array(result.strain)
    works = [np.array(w_) for w_ in (result.work_aero, result.work_actuators, result.work_gravity, result.work_joints,
                                     result.work_external)]  # fmt: skip
    Wsum = sum(works)
    level = max([np.abs(E).max(initial=0.0)] + [np.abs(w_).max(initial=0.0) for w_ in works] + [1e-300])
    residual_ = float(np.abs(E - E[0] - Wsum).max() / level) if len(E) else float("nan")
    torques = np.array(result.joint_torques)
    tree, t = model.tree, result.t
    return {
        "model": model.system.spec.name,
        "t_end": float(t[-1]) if t else 0.0,
        "steps": len(t) - 1,
        "dt": model.options.dt,
        "wall_s": wall,
        "realtime_factor": (float(t[-1]) / wall) if t and wall > 0 else 0.0,
        "max_tip_deflection_m": float(np.max(result.tip_deflection)) if result.tip_deflection else 0.0,
        "energy_residual_rel": residual_,
        "joint_torque_peak_Nm": {
            r_.name: float(np.abs(torques[:, tree.joints[r_.joint].idx_v]).max()) for r_ in model.one_dof
        }
        if len(torques)
        else {},
        "stopped_because": stopped,
        "aero": model.lattice is not None,
        "gravity": model.gravity.tolist() if model.gravity is not None else None,
        "wake_rows": model.wake_rows,
        "components": {ec.name: ("full" if ec.route is None else ec.route.name) for ec in model.comps},
        "elastic_coordinates": model.nr,
        "joints": {
            r_.name: ("driven" if r_.driven else ("spring_damper" if r_.spring else "free")) for r_ in model.roles
        },
        "coupling_iterations_mean": float(np.mean(evaluations)) if evaluations else 0.0,
        "coupling_steps_estimated": estimated,
        "coupling": "monolithic quasi-Newton (carried Jacobian with the current reduced mass, Broyden within the step, first correction accepted on the measured contraction); Newmark average acceleration on the group",
    }


def simulate(
    system: asm.System,
    options: SimulationOptions = SimulationOptions(),
    *,
    out: str | None = None,
    progress=None,
    observer=None,
) -> SimulationResult:
    """Run the coupled simulation (see the module notes): :func:`build_model`, :func:`initial_state`, then
    :func:`step` to ``t_end`` with its observers (the result's histories, ``history.csv``, ``observer``,
    ``progress``).

    A numerical failure of the run (:class:`pinflex.errors.NumericalFailure`: no convergence, a
    singular step, a chart leaving its domain, a non-finite state) stops it: the summary says why
    and everything computed so far is kept. Any other exception propagates, those raised by
    ``observer`` and ``progress`` included.

    Parameters
    ----------
    system : pinflex.assembly.System
    options : SimulationOptions
    out : str, optional
        Directory for ``history.csv`` (written as the run goes) and ``summary.json``.
    progress : callable ``(step, n_steps) -> None``, optional
    observer : callable ``(StepSnapshot) -> None``, optional
        Called at ``t = 0`` and after every accepted step (e.g. :class:`pinflex.viz.FrameRecorder`).

    Raises
    ------
    SimulationError
        A system or options the simulator cannot run (before the first step).
    """
    # the step's dense matrices are small: BLAS threads only contend with the compiled kernels' own
    with _blas_controller().limit(limits=1, user_api="blas"):
        return _run(system, options, out=out, progress=progress, observer=observer)


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    """The process's BLAS thread pools (found once: the search reads every loaded library's path)."""
    return ThreadpoolController()


def _run(system, options, *, out, progress, observer) -> SimulationResult:
    wall0 = time.perf_counter()
    model = build_model(system, options)
    result = _new_result()
    outdir = Path(out) if out else None
    writer = None
    if outdir:
        outdir.mkdir(parents=True, exist_ok=True)
        writer = HistoryWriter(model, outdir / "history.csv")
    observers = [lambda rec: collect(result, rec)]
    if observer is not None:
        observers.append(lambda rec: observer(rec.snapshot()))
    if writer is not None:
        observers.append(writer)
    stopped, evaluations, state = "t_end reached", [], None
    try:
        state = initial_state(model)
        for obs in observers:
            obs(state.record)
        for n in range(model.n_steps):
            try:
                state, rec = step(model, state)
            except StepConvergenceError as exc:
                evaluations.append(exc.evaluations)
                stopped = str(exc)
                break
            evaluations.append(rec.evaluations)
            for obs in observers:
                obs(rec)
            if progress:
                progress(n + 1, model.n_steps)
    except (NumericalFailure, FloatingPointError) as exc:
        stopped = f"stopped at t = {result.t[-1] if result.t else 0.0:.6g} s: {type(exc).__name__}: {exc}"
    finally:
        if writer is not None:
            writer.close()
    estimated = state.solver.estimated_total if state is not None else 0
    result.summary = summary(model, result, stopped=stopped, evaluations=evaluations, estimated=estimated,
                             wall=time.perf_counter() - wall0)  # fmt: skip
    if outdir:
        (outdir / "summary.json").write_text(json.dumps(result.summary, indent=2))
    return result
