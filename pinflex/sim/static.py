"""Static aeroelastic equilibrium: the nonlinear structure under steady air loads and gravity.

At rest (``v = 0``, ``r_dot = 0``, no accelerations) the coupled equations of :mod:`pinflex.sim`
reduce to

    R(u) = T^T ([0; grad U] - Q_aero(u) - Q_gravity(u)) - Q_joints = 0   on the unknowns u = (theta_f, r),

with ``r`` every component's elastic coordinates (on its route, or nodal at full order), ``theta_f``
the angles of the spring and free joints that are not held, and ``Q_aero`` the steady loads on the
deformed surface: the vortex lattice (:func:`pinflex.aero.uvlm.solve_steady`, one wake row along the
free stream) or strip theory (:mod:`pinflex.aero.strip`). Joints named in
:attr:`StaticOptions.angles` are held at those angles, the other driven joints at their law's angle
at ``t = 0``. Newton's method on ``R`` with its full tangent (the aerodynamic part included, by
forward differences on the unknowns) and a backtracking line search; it stops when ``|R|`` is below
``tolerance`` times the largest force term. Where it does not converge, or converges to an
equilibrium whose tangent has an eigenvalue with a negative real part (past divergence),
:class:`StaticEquilibriumError` says so with the residual and the tangent's least eigenvalue.

:func:`divergence_pressure` linearizes the same equations about the undeformed state and gives the
least dynamic pressure at which the aeroelastic stiffness ``K - q A`` is singular.
"""

from __future__ import annotations

import dataclasses
import enum
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .. import assembly as asm
from .. import lie
from ..aero import lattice as la
from ..aero import load_transfer as lt
from ..aero import strip as sp
from ..aero import uvlm as uv
from ..errors import InputWarning, NumericalFailure
from ..spec import RootKind
from .model import SimulationError, SimulationModel, SimulationOptions, build_model, initial_tree, lift_direction
from .state import aero_loads, assemble_residual, extended_state, surface_states

__all__ = [
    "StaticAero",
    "StaticOptions",
    "StaticResult",
    "StaticEquilibriumError",
    "StaticProblem",
    "static_problem",
    "configuration",
    "evaluate_static",
    "tangent",
    "static_equilibrium",
    "divergence_pressure",
    "STATIC_KEYS",
]


class StaticAero(enum.Enum):
    """The steady aerodynamics of a static solve."""

    UVLM = "uvlm"
    STRIP = "strip"
    NONE = "none"


@dataclass(frozen=True)
class StaticOptions:
    """Options of :func:`static_equilibrium`.

    Attributes
    ----------
    aero : StaticAero
    gravity : bool
        Apply the model file's gravity.
    full_order : bool
        Every component on its nodal coordinates instead of its route.
    angles : dict of joint name -> float
        Joints held at these angles (rad); the other driven joints at their law's angle at ``t = 0``,
        spring and free joints at their own equilibrium.
    velocity : tuple of 3 floats or None
        The air's velocity (m/s, world); default the model file's.
    density : float or None
        kg/m^3; default the model file's.
    strip : pinflex.aero.strip.StripOptions
    steady_wake_length : float
        The vortex lattice's wake row (m).
    tolerance : float
        ``|R|_inf`` relative to the largest force term at the solution.
    max_iterations : int
        Newton iterations.
    load_transfer : pinflex.aero.load_transfer.LoadTransfer
        How the lattice's panel loads reach the structure (the error budget's swaps); default the model's
        own map. The summary's lift and root moment are those of the loads as transferred.
    """

    aero: StaticAero = StaticAero.UVLM
    gravity: bool = True
    full_order: bool = False
    angles: dict = field(default_factory=dict)
    velocity: tuple | None = None
    density: float | None = None
    strip: sp.StripOptions = field(default_factory=sp.StripOptions)
    steady_wake_length: float = 1000.0
    tolerance: float = 1e-8
    max_iterations: int = 40
    load_transfer: lt.LoadTransfer = field(default_factory=lt.LoadTransfer)


class StaticEquilibriumError(NumericalFailure):
    """No static equilibrium: Newton did not converge, or the equilibrium found is unstable (past divergence)."""


STATIC_KEYS: dict[str, str] = {
    "model": "the model's name",
    "aero": "'uvlm', 'strip' or 'none'",
    "velocity_m_s": "the air's velocity (m/s, world)",
    "dynamic_pressure_Pa": "1/2 rho |V|^2",
    "angles_deg": "per 1-DoF joint, its angle at the equilibrium (deg)",
    "tip_displacement_m": "per component, its elastic tip displacement [x, y, z] in its own root frame (m)",
    "wing_tip_displacement_m": "the outermost section's displacement [x, y, z] in the model's root frame (m)",
    "tip_twist_deg": "the outermost section's elastic rotation about its beam axis (deg, nose up positive on a right wing)",
    "lift_N": "the air force normal to the free stream, upward (N)",
    "CL": "lift over dynamic pressure and the surfaces' planform area",
    "reference_area_m2": "the surfaces' planform area (m^2)",
    "root_bending_moment_Nm": "flap bending moment of the air loads and gravity about the first component's root section (N m, tip up positive)",
    "root_moment_section_Nm": "the same moment as [x, y, z] in the root section's frame (N m)",
    "hinge_moments_Nm": "per 1-DoF joint, the torque that holds it (actuator or spring; zero on a free joint) (N m)",
    "iterations": "Newton iterations",
    "residual": "|R|_inf over the largest force term at the solution",
    "least_tangent_eigenvalue": "the least real eigenvalue of the tangent (N m or N per coordinate unit; null where every eigenvalue is complex); past divergence its determinant has the other sign than the structure's",
}
"""The keys of ``pinflex static --json`` and :meth:`StaticResult.summary`, with their units."""


@dataclass(frozen=True, eq=False)
class StaticProblem:
    """A static problem (Model): the simulation model, the held angles, the unknown joints, the air and the
    steady aerodynamics' own model (a lattice or strips)."""

    model: SimulationModel
    options: StaticOptions
    q0: np.ndarray
    joint_unknowns: np.ndarray
    flight: uv.FlightCondition
    lattice: object
    strips: object

    @property
    def n_unknowns(self) -> int:
        return len(self.joint_unknowns) + self.model.nr

    @property
    def rows(self) -> np.ndarray:
        """The residual's rows of the unknowns ``(n_unknowns,)``: the unknown joints', then every elastic
        coordinate's."""
        return _rows(self)


def static_problem(system: asm.System, options: StaticOptions = StaticOptions()) -> StaticProblem:
    """The :class:`StaticProblem` of ``system`` (routes built or read from the cache).

    Raises
    ------
    SimulationError
        A free root, an unknown joint name, or air loads asked without air.
    """
    spec = system.spec
    if spec.root is not RootKind.FIXED:
        raise SimulationError(f"{spec.path}: a static equilibrium needs a fixed root (a free aircraft needs a trim)")
    with warnings.catch_warnings():  # a run's warnings (a motion under a few steps) say nothing of a static state
        warnings.simplefilter("ignore", InputWarning)
        model = build_model(
            system,
            SimulationOptions(
                aero=False, gravity=options.gravity, full_order=options.full_order, load_transfer=options.load_transfer
            ),
        )
    tree = model.tree
    q0, _, _ = initial_tree(tree, model.roles)
    held = set()
    for name, angle in options.angles.items():
        if not tree.existJointName(name) or tree.joints[tree.getJointId(name)].nv != 1:
            raise SimulationError(f"{spec.path}: --angle {name}: no 1-DoF joint of that name")
        if not np.isfinite(angle):
            raise SimulationError(f"{spec.path}: --angle {name}: the angle must be finite, got {angle}")
        j = tree.getJointId(name)
        lo, hi = (
            float(tree.lowerPositionLimit[tree.joints[j].idx_q]),
            float(tree.upperPositionLimit[tree.joints[j].idx_q]),
        )
        if tree.joints[j].nq == 1 and np.isfinite([lo, hi]).all() and hi > lo and not lo <= angle <= hi:
            warnings.warn(
                f"{spec.path}: --angle {name}: {np.rad2deg(angle):.6g} deg is outside the joint's URDF <limit> "
                f"[{np.rad2deg(lo):.6g}, {np.rad2deg(hi):.6g}] deg",
                InputWarning,
                stacklevel=2,
            )
        asm.set_joint_angle(tree, q0, j, float(angle))
        held.add(name)
    unknown_v = [tree.joints[r_.joint].idx_v for r_ in model.roles if not r_.driven and r_.name not in held]
    velocity = spec.flight.velocity if options.velocity is None else np.asarray(options.velocity, dtype=float)
    density = spec.flight.density if options.density is None else float(options.density)
    flight = uv.FlightCondition(velocity=tuple(float(v) for v in velocity), density=density)
    lattice = strips = None
    surfaces = [s.attachment for s in spec.surfaces.values()]
    if options.aero is not StaticAero.NONE and surfaces:
        if not np.any(flight.velocity):
            raise SimulationError(f"{spec.path}: steady air loads asked but the flight velocity is zero")
        if options.aero is StaticAero.UVLM:
            ext = extended_state(model, q0, np.zeros(model.nv), np.zeros(model.nr), np.zeros(model.nr), state_only=True)
            B0 = asm.root_poses(system, model.data, ext.q_ext)
            lattice = la.build_lattice(
                surfaces,
                la.LatticeOptions(symmetry=spec.flight.symmetry, rhs_at_station=options.load_transfer.rhs_station_proxy),
                root_poses=[B0[k] for k in model.surface_components],
            )  # fmt: skip
        else:
            if not options.load_transfer.is_default:
                raise SimulationError(
                    f"{spec.path}: a load transfer acts on the vortex lattice's panels, not on strips"
                )
            strips = sp.strip_model(surfaces, options.strip)
    return StaticProblem(model, options, q0, np.array(unknown_v, dtype=int), flight, lattice, strips)


@dataclass(frozen=True, eq=False)
class StaticEvaluation:
    """The residual of a static problem at one ``u``: the tree's ``q``, coordinates ``r``, the extended state,
    the residual's parts, the air loads (or None)."""

    q: np.ndarray
    r: np.ndarray
    extended: object
    residual: object
    loads: object
    kinematics: object


def configuration(problem: StaticProblem, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tree's ``q`` and the elastic coordinates ``r`` at the unknowns ``u`` (:func:`evaluate_static`)."""
    import pinocchio as pin

    model = problem.model
    nj = len(problem.joint_unknowns)
    dv = np.zeros(model.nv)
    dv[problem.joint_unknowns] = u[:nj]
    return pin.integrate(model.tree, problem.q0, dv), u[nj:]


def evaluate_static(problem: StaticProblem, u: np.ndarray) -> StaticEvaluation:
    """The static residual at the unknowns ``u`` ``(n_unknowns,)`` (joint angle increments from the held
    configuration, then the elastic coordinates)."""
    model, o = problem.model, problem.options
    q, r = configuration(problem, u)
    zeros_v, zeros_r = np.zeros(model.nv), np.zeros(model.nr)
    ext = extended_state(model, q, zeros_v, r, zeros_r)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    loads = None
    if problem.lattice is not None or problem.strips is not None:
        states = surface_states(model, ext, kin, t=0.0)
        if problem.lattice is not None:
            uvo = uv.UVLMOptions(steady_wake_length=o.steady_wake_length)
            loads = lt.transfer_loads(uv.solve_steady(problem.lattice, problem.flight, states, uvo), o.load_transfer)
        else:
            loads = sp.strip_loads(problem.strips, problem.flight.velocity, problem.flight.density, states)
        Qz = aero_loads(model, kin, loads)
    else:
        Qz = np.zeros(model.nv_ext + model.nx)
    res = assemble_residual(model, q, zeros_v, zeros_v, zeros_r, ext, Qz, None, kin)
    return StaticEvaluation(q, r, ext, res, loads, kin)


def _rows(problem: StaticProblem) -> np.ndarray:
    return np.concatenate([problem.joint_unknowns, problem.model.nv + np.arange(problem.model.nr)]).astype(int)


def tangent(problem: StaticProblem, u: np.ndarray, R: np.ndarray | None = None, factor: float = 1.0) -> np.ndarray:
    """``dR/du`` ``(n, n)`` by forward differences (one residual evaluation per unknown), the air loads'
    change with the deformed surface included; ``factor`` scales the air loads and gravity."""
    rows = _rows(problem)
    R = _loaded(evaluate_static(problem, u), rows, factor) if R is None else R
    J = np.empty((len(u), len(u)))
    h = 1e-7 * np.maximum(1.0, np.abs(u))
    for i in range(len(u)):  # one column per unknown: a model-sized loop of full evaluations
        e = u.copy()
        e[i] += h[i]
        J[:, i] = (_loaded(evaluate_static(problem, e), rows, factor) - R) / h[i]
    return J


def _scale(problem: StaticProblem, ev: StaticEvaluation) -> float:
    return max(ev.residual.scale(_rows(problem)), 10 * problem.model.round_off)


def _loaded(ev: StaticEvaluation, rows: np.ndarray, factor: float) -> np.ndarray:
    """The residual on ``rows`` with the air loads and gravity scaled by ``factor`` (load continuation)."""
    res = ev.residual
    return (res.rows + (1.0 - factor) * (res.aero + res.gravity))[rows]


class _Tangent:
    """The tangent's LU factors and the point they were computed at (reused while they contract)."""

    def __init__(self):
        self.lu, self.J, self.fresh = None, None, False

    def update(self, problem: StaticProblem, u: np.ndarray, R: np.ndarray, factor: float) -> bool:
        self.J = tangent(problem, u, R, factor)
        self.fresh = True
        try:
            self.lu = sla.lu_factor(self.J)
        except (ValueError, np.linalg.LinAlgError):
            self.lu = None
        return self.lu is not None


def _newton(problem: StaticProblem, u: np.ndarray, factor: float, iterations: int, tan: _Tangent):
    """Newton at one load factor with a reused tangent (refreshed when a step does not contract) and a
    backtracking line search: ``(u, evaluation, iterations, relative residual)``; the relative residual
    is above the tolerance where it did not converge."""
    o, rows = problem.options, _rows(problem)
    ev = evaluate_static(problem, u)
    R = _loaded(ev, rows, factor)
    rel = float("inf")
    for it in range(iterations + 1):
        rel = float(np.abs(R).max(initial=0.0)) / _scale(problem, ev)
        if rel <= o.tolerance or it == iterations:
            return u, ev, it, rel
        if tan.lu is None and not tan.update(problem, u, R, factor):
            return u, ev, it, float("inf")
        trial, step = _search(problem, u, R, factor, tan)
        if trial is None and not tan.fresh:  # the old tangent no longer contracts: refresh once
            if not tan.update(problem, u, R, factor):
                return u, ev, it, float("inf")
            trial, step = _search(problem, u, R, factor, tan)
        if trial is None:
            return u, ev, it, rel
        tan.fresh = False
        u, ev = trial
        R = _loaded(ev, rows, factor)
    return u, ev, iterations, rel


_TRIAL_REFUSALS = (NumericalFailure, la.LatticeError, uv.AeroError)
"""What a Newton trial may raise and be refused for: the trial lies beyond the maps' domain (an element's
chart, a panel across the symmetry plane). At the first iterate the same errors are the input's and
propagate."""


def _search(problem: StaticProblem, u, R, factor, tan: _Tangent):
    """A step along ``-J^-1 R`` that passes Deuflhard's natural monotonicity test (the simplified
    correction ``J^-1 R(u + s du)`` shrinks; affine invariant, so the stiff axial rows do not veto a
    step the soft ones need): ``((u_new, evaluation), s)`` or ``(None, 0)``."""
    o, rows = problem.options, _rows(problem)
    du = sla.lu_solve(tan.lu, -R)
    if not np.isfinite(du).all():
        return None, 0.0
    size, step = float(np.linalg.norm(du)), 1.0
    for _ in range(10 if tan.fresh else 1):
        try:
            cand = evaluate_static(problem, u + step * du)
        except _TRIAL_REFUSALS:  # a trial the maps or the lattice refuse (a panel past the symmetry plane): shorter
            cand = None
        if cand is not None:
            Rc = _loaded(cand, rows, factor)
            simplified = sla.lu_solve(tan.lu, -Rc)
            contracts = np.linalg.norm(simplified) <= (1.0 - 0.25 * step) * size * (1.0 if tan.fresh else 0.5)
            if contracts or np.abs(Rc).max() <= o.tolerance * _scale(problem, cand):
                return (u + step * du, cand), step
        step *= 0.5
    return None, 0.0


def solve(problem: StaticProblem, u0: np.ndarray | None = None) -> tuple[np.ndarray, StaticEvaluation, int, float]:
    """Newton from ``u0`` (default zero) under load continuation: the full loads first; where Newton does
    not converge within 12 iterations, nor Newton with full steps on a fresh tangent at each iterate
    (:func:`_undamped_newton`), the loads are applied in increments (halved on each failure, down to
    1/256 of the loads), each solved from the last the same way. The tangent at the full loads is checked
    first: a determinant of the other sign than the structure's alone is past divergence.
    Returns ``(u, evaluation, iterations, relative residual)``.

    Raises
    ------
    StaticEquilibriumError
        No convergence (or a singular tangent), with the residual and the tangent's least eigenvalue.
    """
    o, rows = problem.options, _rows(problem)
    u = np.zeros(problem.n_unknowns) if u0 is None else np.asarray(u0, dtype=float).copy()
    tan = _Tangent()
    ev0 = evaluate_static(problem, u)
    R0 = _loaded(ev0, rows, 1.0)
    if tan.update(problem, u, R0, 1.0) and (problem.lattice is not None or problem.strips is not None):
        if _past_divergence(tan.J, tangent(problem, u, factor=0.0)):
            raise StaticEquilibriumError(_diagnosis(problem, tan.J, 1.0, 0, "the loaded tangent at the start"))
    done, inc, total = 0.0, 1.0, 0
    while True:
        target = min(1.0, done + inc)
        u1, ev, it, rel = _newton(problem, u, target, 12, tan)
        total += it
        if rel <= o.tolerance:
            u, done = u1, target
            if done == 1.0:
                return u, ev, total, rel
            inc = min(2.0 * inc, 1.0 - done)
            continue
        u2, ev2, it2, rel2 = _undamped_newton(problem, u, target, 12)
        total += it2
        if rel2 <= o.tolerance:  # full Newton steps reach it where damped ones stall (_undamped_newton)
            u, done = u2, target
            if done == 1.0:
                return u, ev2, total, rel2
            inc = min(2.0 * inc, 1.0 - done)
            tan.lu = None
            continue
        inc *= 0.5
        tan.lu = None
        if inc < 1.0 / 256 or total > 5 * o.max_iterations:
            J = tangent(problem, u1, factor=target)
            why = f"no convergence at load factor {target:.4g}, the last converged {done:.4g}"
            raise StaticEquilibriumError(_diagnosis(problem, J, rel, total, why))


def _undamped_newton(problem: StaticProblem, u: np.ndarray, factor: float, iterations: int):
    """Newton with full steps on a fresh tangent at every iterate, from ``u`` at load ``factor``:
    ``(u, evaluation, iterations, relative residual)``, stopped where a step is not finite, the maps
    refuse a state, or the correction grows three times in a row. A geometrically exact beam's stiff
    rows curve across a partial step, so a damped iteration can stall where the full steps converge
    quadratically (the HALE wing at full order from rest: 6 iterations, against a damped iteration that
    leaves the residual at 1e3 N)."""
    rows = _rows(problem)
    ev = evaluate_static(problem, u)
    R = _loaded(ev, rows, factor)
    rel, last, growing = float("inf"), float("inf"), 0
    for it in range(iterations + 1):
        rel = float(np.abs(R).max(initial=0.0)) / _scale(problem, ev)
        if rel <= problem.options.tolerance or it == iterations:
            return u, ev, it, rel
        try:
            du = -np.linalg.solve(tangent(problem, u, R, factor), R)
        except np.linalg.LinAlgError:
            return u, ev, it, float("inf")
        size = float(np.linalg.norm(du))
        growing = growing + 1 if size > last else 0
        if not np.isfinite(size) or growing >= 3:
            return u, ev, it, float("inf")
        last = size
        try:
            ev = evaluate_static(problem, u + du)
        except _TRIAL_REFUSALS:
            return u, ev, it, float("inf")
        u = u + du
        R = _loaded(ev, rows, factor)
    return u, ev, iterations, rel


def _least(J: np.ndarray) -> float:
    """The least real eigenvalue of ``J`` (0 for an empty ``J``; ``inf`` where every eigenvalue is complex)."""
    if not J.size:
        return 0.0
    lam = np.linalg.eigvals(J)
    real = lam.real[np.abs(lam.imag) <= 1e-9 * np.abs(lam).max()]
    return float(real.min()) if real.size else float("inf")


def _past_divergence(J: np.ndarray, J_structure: np.ndarray | None) -> bool:
    """Whether the aeroelastic tangent ``J`` has passed a divergence from the structure's ``J_structure``
    (``None``: a stable structure's, whose determinant is positive): its determinant's sign has turned
    (an odd number of real eigenvalues through zero). The air makes
    the tangent unsymmetric: a complex pair of its eigenvalues with a negative real part, or two real
    ones it splits into, leave the determinant's sign and the equilibrium there (a wing whose mass centre
    lies behind its elastic axis, well below divergence), so the least eigenvalue's sign is no test."""
    if not J.size:
        return False
    reference = 1.0 if J_structure is None else np.linalg.slogdet(J_structure)[0]
    return bool(np.linalg.slogdet(J)[0] * reference < 0)


def _diagnosis(problem: StaticProblem, J: np.ndarray, rel: float, it: int, why: str) -> str:
    least = _least(J)
    q = 0.5 * problem.flight.density * float(np.dot(problem.flight.velocity, problem.flight.velocity))
    aero = problem.lattice is not None or problem.strips is not None
    said = ""
    if aero:
        J0 = tangent(dataclasses.replace(problem, lattice=None, strips=None), np.zeros(len(J)))
        structure = _least(J0)
        if _past_divergence(J, J0):
            said = (
                f" against the structure's {structure:.4g}: the aeroelastic stiffness is not positive, past divergence"
            )
        elif least < 0.05 * structure:
            said = f" against the structure's {structure:.4g}: the aeroelastic stiffness is nearly singular, at the edge of divergence"
    return (
        f"{problem.model.system.spec.path}: no static equilibrium at q = {q:.6g} Pa after {it} Newton iterations "
        f"({why}; |R| / scale = {rel:.3g}); the tangent's least real eigenvalue is {least:.4g}" + said
    )


@dataclass(frozen=True, eq=False)
class StaticResult:
    """A static equilibrium: the unknowns, its evaluation, what :data:`STATIC_KEYS` reports."""

    problem: StaticProblem
    u: np.ndarray
    evaluation: StaticEvaluation
    iterations: int
    residual: float
    least_eigenvalue: float

    def summary(self) -> dict:
        """The :data:`STATIC_KEYS` of the equilibrium."""
        return _summary(self)

    def node_positions(self) -> tuple[list, list]:
        """Every component's node positions in the world, ``(deformed, undeformed)``: two lists of
        ``(N_k, 3)`` arrays, the undeformed at the equilibrium's joint angles (m)."""
        model, ev = self.problem.model, self.evaluation
        rigid = _rigid(self)
        out = ([], [])
        for k, ec in enumerate(model.comps):
            xs = np.concatenate([np.zeros((1, 6)), ev.extended.x[k]])
            G = ec.beam.reference_poses @ lie.exp(xs)
            out[0].append((ev.kinematics.poses[k] @ G)[:, :3, 3])
            out[1].append((rigid.kinematics.poses[k] @ ec.beam.reference_poses)[:, :3, 3])
        return out


def static_equilibrium(system: asm.System, options: StaticOptions = StaticOptions()) -> StaticResult:
    """The static aeroelastic equilibrium of ``system`` (see the module notes).

    Raises
    ------
    SimulationError
        A problem that cannot be posed (see :func:`static_problem`).
    StaticEquilibriumError
        No equilibrium, or an unstable one (past divergence).
    """
    problem = static_problem(system, options)
    u, ev, it, rel = solve(problem)
    J = tangent(problem, u, ev.residual.rows[_rows(problem)])
    least = _least(J)
    if _past_divergence(J, None):  # against the structure's positive determinant: no second tangent
        raise StaticEquilibriumError(_diagnosis(problem, J, rel, it, "an unstable equilibrium"))
    return StaticResult(problem, u, ev, it, rel, least)


def divergence_pressure(system: asm.System, options: StaticOptions = StaticOptions()) -> float:
    """The least dynamic pressure (Pa) at which the linearized aeroelastic stiffness ``K - q A`` about the
    undeformed state is singular, in the direction of ``options.velocity`` (or the model's); ``inf``
    when none is positive. Gravity off; ``A`` from the tangent at a unit dynamic pressure."""
    base = StaticOptions(**{**options.__dict__, "gravity": False})
    speed_dir = np.asarray(base.velocity if base.velocity is not None else system.spec.flight.velocity, dtype=float)
    rho = base.density if base.density is not None else system.spec.flight.density
    V1 = speed_dir / np.linalg.norm(speed_dir) * np.sqrt(2.0 / rho)  # q = 1 Pa
    structure = static_problem(system, StaticOptions(**{**base.__dict__, "aero": StaticAero.NONE}))
    air = static_problem(system, StaticOptions(**{**base.__dict__, "velocity": tuple(V1)}))
    u0 = np.zeros(structure.n_unknowns)
    K = tangent(structure, u0)
    A = K - tangent(air, u0)  # the air's stiffness per pascal
    mu = sla.eigvals(K, A)
    real = mu[np.isfinite(mu) & (np.abs(mu.imag) <= 1e-6 * np.abs(mu.real)) & (mu.real > 0)].real
    return float(real.min()) if real.size else float("inf")


# ---------------------------------------------------------------------------------------------
# what a static equilibrium reports
# ---------------------------------------------------------------------------------------------


def _rigid(result: StaticResult) -> StaticEvaluation:
    """The evaluation at the equilibrium's joint angles with every component undeformed, without air."""
    problem = result.problem
    nj = len(problem.joint_unknowns)
    u = np.concatenate([result.u[:nj], np.zeros(problem.model.nr)])
    return evaluate_static(dataclasses.replace(problem, lattice=None, strips=None), u)


def _outermost(problem: StaticProblem, ev: StaticEvaluation, undeformed: StaticEvaluation) -> int:
    """The component whose undeformed tip lies farthest from the model's root."""
    B = undeformed.kinematics.poses
    tips = [np.linalg.norm((B[k] @ ec.beam.reference_poses[-1])[:3, 3]) for k, ec in enumerate(problem.model.comps)]
    return int(np.argmax(tips))


def _summary(result: StaticResult) -> dict:
    problem, ev = result.problem, result.evaluation
    model, o = problem.model, problem.options
    comps, tree = model.comps, model.tree
    rigid = _rigid(result)
    tips = {}
    for k, ec in enumerate(comps):
        G0 = ec.beam.reference_poses[-1]
        tips[ec.name] = (G0[:3, :3] @ lie.exp(ev.extended.x[k][-1])[:3, 3]).tolist()
    out = {"model": model.system.spec.name, "aero": o.aero.value, "velocity_m_s": list(problem.flight.velocity)}
    V = np.asarray(problem.flight.velocity)
    q_dyn = 0.5 * problem.flight.density * float(V @ V)
    out["dynamic_pressure_Pa"] = q_dyn
    out["angles_deg"] = {r_.name: float(np.rad2deg(asm.joint_angle(tree, ev.q, r_.joint))) for r_ in model.one_dof}
    out["tip_displacement_m"] = tips
    if comps:
        k = _outermost(problem, ev, rigid)
        Hd = ev.kinematics.poses[k] @ comps[k].beam.reference_poses[-1] @ lie.exp(ev.extended.x[k][-1])
        Hr = rigid.kinematics.poses[k] @ comps[k].beam.reference_poses[-1]
        out["wing_tip_displacement_m"] = (Hd[:3, 3] - Hr[:3, 3]).tolist()
        rot = lie.log(lie.inverse(Hr) @ Hd)[3:]
        out["tip_twist_deg"] = float(np.rad2deg(rot[0]))
    else:
        out["wing_tip_displacement_m"], out["tip_twist_deg"] = [0.0, 0.0, 0.0], 0.0
    force = ev.loads.total_force if ev.loads is not None else np.zeros(3)
    up = _up(model, V)
    out["lift_N"] = float(force @ up)
    area = sum(_planform_area(s.attachment.planform) for s in model.system.spec.surfaces.values())
    out["reference_area_m2"] = area
    out["CL"] = out["lift_N"] / (q_dyn * area) if q_dyn > 0 and area > 0 else 0.0
    out.update(_root_moment(problem, ev))
    out["hinge_moments_Nm"] = _hinge_moments(problem, ev)
    out["iterations"] = result.iterations
    out["residual"] = result.residual
    out["least_tangent_eigenvalue"] = result.least_eigenvalue
    return out


def _hinge_moments(problem: StaticProblem, ev: StaticEvaluation) -> dict:
    """Per 1-DoF joint: the torque that holds a held or driven joint (its residual row, the spring's torque
    included), the spring torque ``k (theta - rest)`` of a spring joint at its own equilibrium, zero on a
    free one."""
    model, tree = problem.model, problem.model.tree
    free = set(problem.joint_unknowns.tolist())
    out = {}
    for r_ in model.one_dof:
        i = tree.joints[r_.joint].idx_v
        out[r_.name] = float(-ev.residual.joints[i] if i in free else ev.residual.rows[i])
    return out


def _up(model: SimulationModel, V: np.ndarray) -> np.ndarray:
    """Upward (against gravity, else world z) normal to the free stream."""
    return lift_direction(V, model.system.spec.flight.gravity)


def _planform_area(planform) -> float:
    """The planform's area: chord times the reference line's length, patch by patch (trapezoids)."""
    P = planform.reference_points()
    c = np.asarray(planform.chord, dtype=float)
    return float((0.5 * (c[:-1] + c[1:]) * np.linalg.norm(np.diff(P, axis=0), axis=1)).sum())


def _root_moment(problem: StaticProblem, ev: StaticEvaluation) -> dict:
    """The air loads' and gravity's moment about the first component's root section (its flap part)."""
    model = problem.model
    if not model.comps:
        return {"root_bending_moment_Nm": 0.0, "root_moment_section_Nm": [0.0, 0.0, 0.0]}
    H0 = ev.kinematics.poses[0] @ model.comps[0].beam.reference_poses[0]
    p0 = H0[:3, 3]
    M = np.zeros(3)
    if ev.loads is not None:
        M += ev.loads.total_moment - np.cross(p0, ev.loads.total_force)
    if model.gravity is not None:
        xs = ev.extended.x
        M += asm.gravity_wrench(model.system, model.data, ev.extended.q_ext, xs, model.gravity, p0)[1]
    m_sec = H0[:3, :3].T @ M
    return {"root_bending_moment_Nm": float(-m_sec[1]), "root_moment_section_Nm": m_sec.tolist()}
