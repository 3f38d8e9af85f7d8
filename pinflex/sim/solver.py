"""One coupled step: Newmark's rule on the group, the residual, the quasi-Newton solver, step().

See :mod:`pinflex.sim` (the module notes) for the scheme.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import assembly as asm
from .. import beam as bm
from .. import lie
from ..aero import uvlm as uv
from ..errors import InputError, NumericalFailure
from .model import SimulationModel, apply_driven, driven_motion, initial_coordinates, initial_tree
from .state import (
    Iterate,
    Residual,
    SimulationState,
    StepRecord,
    WorkLedger,
    assemble_residual,
    extended_state,
    external_rows,
    joint_loads,
    pulled_back_loads,
    root_bending_moment,
    stop_tangent,
    surface_states,
)

_EXACT_UNKNOWNS = 24  # up to this many unknowns, the carried step Jacobian is the exact one
_MIN_CONTRACTION = 1e-4  # the estimate's floor: a first residual above 1e4 tolerances is always evaluated
_CONTRACTION_MEMORY = 5  # the estimate takes the largest of this many last measured contractions
_EXACT_RENEWALS = 3  # exact Jacobians one step may form (each where the last one halved the residual)
_CONTRACTION_SAFETY = 2.0  # the estimate takes this many times the largest measured contraction
_VERIFY_EVERY = 8  # a step accepted on the estimate is followed within this many steps by a measured one
_AUDIT_EVERY = 8  # the true residual is evaluated at one in this many steps accepted on the estimate
_INPUT_JUMP = 1e-3  # a driven acceleration or load off its quadratic extrapolation by this part is a change
__all__ = [
    "StepConvergenceError",
    "SingularStepError",
    "DivergedIterateError",
    "unknown_name",
    "StepContext",
    "step_context",
    "evaluate",
    "residual",
    "structural_jacobian",
    "reduced_mass",
    "structural_matrices",
    "PredictorModes",
    "predictor_modes",
    "exact_jacobian",
    "corrected",
    "StepSolver",
    "initial_state",
    "step",
]


class StepConvergenceError(NumericalFailure):
    """A step whose coupled equations did not converge; the state before the step is ``.state``.

    Attributes
    ----------
    state : SimulationState
        The last accepted state, unchanged (the step worked on a copy of its solver).
    evaluations : int
        Residual evaluations the failed step spent.
    reason : str
        The residual left, against the step's force scale.
    """

    def __init__(self, message: str, state: SimulationState, evaluations: int, reason: str):
        super().__init__(message)
        self.state, self.evaluations, self.reason = state, evaluations, reason


# ---------------------------------------------------------------------------------------------
# one step: Newmark's rule on the group, the coupled residual, the quasi-Newton solver
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StepContext:
    """What is fixed for every iterate of one step: its end time ``t1`` (s), the driven joints' motion
    there (:func:`driven_motion`), the caller's loads (:func:`external_rows`) and the velocity of the
    wake's far rows at the load sites, held from the step's first evaluation
    (:class:`pinflex.aero.uvlm.FarWakeField`)."""

    t1: float
    motion: list
    external: np.ndarray | None = None
    law: object = None
    far_wake: uv.FarWakeField = field(default_factory=uv.FarWakeField)

    def loads(self, model: SimulationModel, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """The caller's generalized loads ``(nv + nr,)`` at an iterate's ``(q, v)`` (``None`` without any)."""
        if self.law is None:
            return self.external
        tau = external_rows(model, self.law(self.t1, q.copy(), v.copy()), None)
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
    apply_driven(model.tree, motion, q1, v1, a1)
    ra1 = A[nF:]
    r1 = r + dt * rd_ + 0.25 * dt**2 * (ra + ra1)
    rd1 = rd_ + 0.5 * dt * (ra + ra1)
    return q1, v1, a1, r1, rd1, ra1


class DivergedIterateError(NumericalFailure):
    """An iterate of a step whose state the model cannot evaluate: the step drove it out of the finite
    numbers or out of the range its maps accept (a diverging step)."""


def _diverged(context: StepContext, exc: Exception) -> DivergedIterateError:
    """The :class:`DivergedIterateError` of an iterate whose evaluation raised ``exc``: the model's inputs
    were checked when it was built, so a state that the extended tree, the attachment or the UVLM
    refuses inside a step (out of a map's range), or a kernel's division by zero or overflow on it, is
    one the step diverged to."""
    return DivergedIterateError(
        f"t = {context.t1:.6g} s: an iterate of the step cannot be evaluated ({type(exc).__name__}: {exc})"
    )


def _check_finite(context: StepContext, q, v, r, r_dot) -> None:
    """Raise :class:`DivergedIterateError` where an iterate's state is not finite."""
    if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(r).all() and np.isfinite(r_dot).all()):
        raise DivergedIterateError(f"t = {context.t1:.6g} s: an iterate of the step is not finite (the step diverged)")


def evaluate(
    model: SimulationModel, state: SimulationState, accelerations: np.ndarray, context: StepContext
) -> Iterate:
    """The step's :class:`Iterate` at the unknown accelerations ``accelerations`` ``(len(model.unknown),)``:
    the state at ``t_{n+1}``, its extended state, one UVLM step to ``t_{n+1}`` on it (restarted from
    the wake at ``t_n``) and the residual with those loads."""
    q1, v1, a1, r1, rd1, ra1 = _advance(model, state, accelerations, context.motion)
    _check_finite(context, q1, v1, r1, rd1)
    external = context.loads(model, q1, v1)  # the caller's law: its own errors are the caller's
    ur = None
    try:
        ext1 = extended_state(model, q1, v1, r1, rd1)
        kin = asm.root_kinematics(model.system, model.data, ext1.q_ext, ext1.v_ext)  # shared by loads and inertia
        if model.lattice is None:
            Qz = np.zeros(model.nv_ext + model.nx)
        else:
            s1 = surface_states(model, ext1, kin, t=context.t1)
            half = 0.5 * model.options.dt

            def surfaces(t, state=state, s1=s1):
                return surface_states(model, state.extended, state.kinematics, t=state.t) if t <= half else s1

            ur = uv.simulate_uvlm(model.lattice, model.flight, surfaces, 1, model.uvlm_options,
                                  restart=state.wake_restart, far_wake=context.far_wake, gust=model.gust,
                                  t_start=state.t)  # fmt: skip
            Qz, Qa = pulled_back_loads(model, kin, ur.loads[-1])
        res = assemble_residual(model, q1, v1, a1, ra1, ext1, Qz, external, kin, None if ur is None else Qa)
    except NumericalFailure:
        raise
    except (InputError, ArithmeticError) as exc:
        raise _diverged(context, exc) from exc
    return Iterate(accelerations, q1, v1, a1, r1, rd1, ra1, ext1, res, ur)


def residual(
    model: SimulationModel,
    state: SimulationState,
    accelerations: np.ndarray,
    *,
    joint_torques=None,
    external_loads=None,
) -> Residual:
    """The coupled equations of the step from ``state`` at the unknown accelerations ``accelerations``
    (see the module notes): zero on ``model.unknown`` at the step's solution."""
    ctx = step_context(model, state, joint_torques, external_loads)
    return evaluate(model, state, np.asarray(accelerations, dtype=float), ctx).residual


def structural_jacobian(model: SimulationModel, it: Iterate) -> np.ndarray:
    """``T^T M T + dt/2 C + dt^2/4 K`` on the unknown rows (the structure's own tangent of the step)."""
    Mr, C, K = structural_matrices(model, it.extended, it.residual.mass, it.q, it.v)
    dt = model.options.dt
    return Mr + 0.5 * dt * C + 0.25 * dt**2 * K


def structural_matrices(model: SimulationModel, extended, mass: np.ndarray, q=None, v=None) -> tuple:
    """The structure's reduced mass ``T^T M T``, damping ``C`` and stiffness ``K`` on the unknown rows, at
    the extended state ``extended`` with the system mass matrix ``mass`` (kg, N s, N per unit of each
    unknown; the strain energy's Hessian without its gradient's curvature term, the joints' springs, and
    the rotation stops engaged at the tree state ``q, v`` where given)."""
    nv, roffs = model.nv, model.r_offsets
    T = extended.T
    k_v, c_v = model.stiffness_v, model.damping_v
    if q is not None and model.stops:
        k_s, c_s = stop_tangent(model, q, v)
        k_v, c_v = k_v + k_s, c_v + c_s
    K = np.diag(np.concatenate([k_v, np.zeros(model.nr)]))
    for k, ec in enumerate(model.comps):
        Yk = extended.tangents[k]
        K[nv + roffs[k] : nv + roffs[k + 1], nv + roffs[k] : nv + roffs[k + 1]] = (
            Yk.T @ bm.coordinate_stiffness(ec.beam, extended.x[k]) @ Yk
        )
    C = np.diag(np.concatenate([c_v, np.zeros(model.nr)]))
    u = np.ix_(model.unknown, model.unknown)
    return (T.T @ mass @ T)[u], C[u], K[u]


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
    _check_finite(context, q1, v1, r1, rd1)
    res0, T0 = it0.residual, it0.extended.T
    ur1, kin1, Qr1 = it0.uvlm, None, res0.aero
    try:
        ext2 = extended_state(model, q1, v1, r1, rd1, state_only=True)
        U1 = bm.strain_gradient(model.strain, ext2.x)[1]
        if it0.uvlm is not None:
            kin1 = asm.root_kinematics(model.system, model.data, ext2.q_ext, ext2.v_ext)
            states = surface_states(model, ext2, kin1, t=context.t1)
            ur1 = uv.resolve_rates(model.lattice, model.flight, it0.uvlm, states, model.uvlm_options)
    except NumericalFailure:
        raise
    except (InputError, ArithmeticError) as exc:
        raise _diverged(context, exc) from exc
    F1 = res0.rows + T0.T @ (res0.mass @ (T0[:, model.unknown] @ dA))
    S1 = joint_loads(model, q1, v1)
    Qa1 = res0.morphing
    if it0.uvlm is not None:
        Qz1, Qa1 = pulled_back_loads(model, res0.kinematics, ur1.loads[-1])
        Qr1 = T0.T @ Qz1
        F1 -= Qr1 - res0.aero
    F1[: model.nv] += res0.joints - S1
    external = res0.external
    if context.law is not None:  # the control law at the corrected state
        external = context.loads(model, q1, v1)
        F1 -= external - res0.external
    F1[model.unknown] = 0.0  # the correction solves the linearized equations
    res1 = Residual(F1, res0.inertia, res0.elastic, Qr1, res0.gravity, S1, external, res0.mass, U1, kin1, Qa1)
    return Iterate(A, q1, v1, a1, r1, rd1, ra1, ext2, res1, ur1)


class SingularStepError(NumericalFailure):
    """A step Jacobian (or the initial mass matrix on the unknowns) that cannot be solved."""


def _solve(model: SimulationModel, J: np.ndarray, rhs: np.ndarray, what: str) -> np.ndarray:
    """``J^-1 rhs`` on the unknowns; a singular ``J`` is a :class:`SingularStepError` naming the unknowns
    of its null direction (a free joint on a massless link, a component without mass or stiffness)."""
    try:
        return np.linalg.solve(J, rhs)
    except np.linalg.LinAlgError as exc:
        raise SingularStepError(f"{what} is singular ({exc}){_null_direction(model, J)}") from None


def unknown_name(model: SimulationModel, i: int) -> str:
    """The unknown ``i`` of ``model.unknown`` in words: a free tree coordinate by its joint and link, or a
    component's elastic coordinate."""
    tree = model.tree
    if i < model.n_free:
        iv = int(model.free_v[i])
        j = next(
            j for j in range(1, tree.njoints) if tree.joints[j].idx_v <= iv < tree.joints[j].idx_v + tree.joints[j].nv
        )
        links = [f.name for f in tree.frames if f.parentJoint == j and str(f.type) == "BODY"]
        return f"joint {tree.names[j]!r}" + (f" (link {links[0]!r})" if links else "")
    k = i - model.n_free
    c = int(np.searchsorted(model.r_offsets, k, side="right") - 1)
    return f"beam {model.comps[c].name!r} elastic coordinate {k - int(model.r_offsets[c])}"


def _null_direction(model: SimulationModel, J: np.ndarray) -> str:
    """``"; it has no ... on joint 'x' (link 'y')"``: the unknowns that carry the null direction of ``J``."""
    try:
        _, sv, Vt = np.linalg.svd(J)
    except np.linalg.LinAlgError:
        return ""
    v = np.abs(Vt[-1])
    names = [unknown_name(model, int(i)) for i in np.flatnonzero(v >= 0.5 * v.max())]
    return f"; the singular direction is on {', '.join(names)}" if names else ""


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
    since_formed, spacing : int
        Evaluated steps since the Jacobian was formed, and the steps a renewal for two slow steps
        waits (zero while renewals help; doubling, up to 64, while they do not).
    contractions : list of float
        Residual after / before the first correction on the last steps that measured it.
    estimated_since, estimated_total : int
        Steps accepted on the estimate since the last measured one, and in all.
    aero_part : ndarray (n_unknown, n_unknown) or None
        Above ``_EXACT_UNKNOWNS`` unknowns with a lattice, the air's part of the last exact Jacobian.
    audited_total : int
        Steps accepted on the estimate whose true residual was evaluated as well (:func:`step`).
    audited_max : float
        The largest audited residual over its step's force scale (dimensionless; the tolerance is
        ``options.tolerance``).
    estimation_stopped_at : float or None
        The time (s) of the step whose audit exceeded the tolerance; no step is accepted on the
        estimate after it.
    change_pending : bool
        The driven motion or the caller's loads changed in a way the measured contractions have not
        seen: the next step accepted on the estimate is audited.
    inputs : tuple of ndarray
        The last (up to three) steps' driven accelerations and loads, to detect such a change.
    modes : PredictorModes, False or None
        The structure's modes for the predictor, found once a run (``False``: none, at full order;
        ``None``: not yet).
    """

    def __init__(self):
        self.jacobian = None
        self.jacobian_exact = False
        self.jacobian_mass = None
        self.refresh = False
        self.slow = False
        self.since_formed = 0
        self.spacing = 0
        self.contractions: list[float] = []
        self.estimated_since = 0
        self.estimated_total = 0
        self.aero_part = None
        self.audited_total = 0
        self.audited_max = 0.0
        self.estimation_stopped_at = None
        self.change_pending = False
        self.inputs: tuple = ()
        self.modes: PredictorModes | bool | None = None

    def copy(self) -> StepSolver:
        """An independent solver with the same carried state (to step one state along two branches)."""
        new = StepSolver()
        new.__dict__.update(self.__dict__)
        new.contractions = list(self.contractions)
        for name in ("jacobian", "jacobian_mass", "aero_part"):
            if getattr(self, name) is not None:
                setattr(new, name, getattr(self, name).copy())
        return new

    def _form(self, model, state, context, it, resid, floor) -> tuple[np.ndarray, bool, bool, int]:
        """A new carried Jacobian at ``it``: ``(J, exact, structural, evaluations spent)``."""
        n = len(model.unknown)
        if n <= _EXACT_UNKNOWNS or model.lattice is not None:
            self.jacobian, exact, structural, spent = (
                exact_jacobian(model, state, context, it, resid, floor),
                True,
                False,
                n,
            )
            self._keep_aero_part(model, it)
        else:
            self.jacobian, exact, structural, spent = structural_jacobian(model, it), False, True, 0
        self.jacobian_exact, self.jacobian_mass = exact, reduced_mass(model, it)
        self.contractions.clear()  # measured on the Jacobian just replaced
        self.refresh = False
        self.since_formed = 0
        return self.jacobian.copy(), exact, structural, spent

    def _keep_aero_part(self, model, it: Iterate) -> None:
        """Above ``_EXACT_UNKNOWNS`` unknowns with a lattice, keep the air's part of the exact Jacobian just
        formed at ``it``, ``J - J_s`` (its apparent mass, damping and stiffness); the structure's part is
        then taken fresh at every step (:meth:`_tangent`)."""
        if len(model.unknown) > _EXACT_UNKNOWNS and model.lattice is not None:
            self.aero_part = self.jacobian - structural_jacobian(model, it)

    def _tangent(self, model, it: Iterate) -> np.ndarray:
        """The structure's tangent at ``it`` plus the carried part of the air where there is one: the step
        Jacobian of a large system (a full-order beam's light torsion takes most of its inertia from the
        air, so the structure's tangent alone overshoots it several times)."""
        Js = structural_jacobian(model, it)
        return Js if self.aero_part is None else Js + self.aero_part

    def _estimate_allowed(self, model, it: Iterate, size: float, limit: float) -> bool:
        """Whether the first correction may be accepted unevaluated (the module notes, "Acceptance")."""
        return bool(
            model.options.accept_estimated
            and self.contractions
            and (it.uvlm is None or it.uvlm.last_step is not None)  # a step the UVLM can solve again
            and self.estimation_stopped_at is None
            and self.estimated_since < _VERIFY_EVERY
            and _CONTRACTION_SAFETY * max(max(self.contractions), _MIN_CONTRACTION) * size <= limit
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
        J, first, fresh, exact_size, exacts = None, None, False, np.inf, 0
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
                self.change_pending = False  # the contraction has now seen the change
            if size <= limit:
                if self.since_formed == 1:  # the first step after a renewal: did it help?
                    self.spacing = 0 if its < 3 else min(max(2 * self.spacing, 4), 64)
                # the Jacobian lags: renew it (two steps of three in a row only where the last renewal
                # helped, else after a spacing that doubles while renewals do not help)
                self.refresh = its > 3 or (its == 3 and self.slow and self.since_formed > self.spacing)
                self.slow = its >= 3
                self.since_formed += 1
                return it, count, None, False
            if J is None:
                # a large system keeps a carried exact Jacobian: the stall path below renews it
                n = len(unknown)
                if self.jacobian is None or (
                    self.refresh and self.aero_part is None and (n <= _EXACT_UNKNOWNS or not self.jacobian_exact)
                ):
                    J, exact, refreshed, spent = self._form(model, state, context, it, resid, floor)
                    count, fresh = count + spent, True  # formed here: no measure of the carried one
                    exact_size, exacts = (size, 1) if exact else (exact_size, exacts)
                elif self.aero_part is not None:  # the structure's tangent here and the carried air's part
                    J = self._tangent(model, it)
                else:  # the carried Jacobian with the reduced mass of this iterate in place of its own
                    J = self.jacobian + (reduced_mass(model, it) - self.jacobian_mass)
            elif best is not None and size > 0.5 * best[0]:
                size, it, resid = best
                A = it.accelerations
                if not refreshed:
                    J, refreshed = self._tangent(model, it), True
                elif exacts < _EXACT_RENEWALS and (not exact or size < 0.5 * exact_size):
                    # the exact Jacobian, again where the last one brought the residual down by half
                    J, exact, exact_size, exacts = (
                        exact_jacobian(model, state, context, it, resid, floor),
                        True,
                        size,
                        exacts + 1,
                    )
                    count += len(unknown)
                else:
                    break
                self.jacobian, self.jacobian_exact, self.jacobian_mass = J.copy(), exact, reduced_mass(model, it)
                if exact:
                    self._keep_aero_part(model, it)
                self.contractions.clear()
            else:  # Broyden's rank-one correction from the last step taken
                dA, dr = A - prev[0], resid - prev[1]
                J = J + np.outer(dr - J @ dA, dA) / max(float(dA @ dA), 1e-300)
            if best is None or size < best[0]:
                best = (size, it, resid)
            prev = (A, resid)
            dA = -_solve(model, J, resid, f"the step Jacobian at t = {context.t1:.6g} s")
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
    wing_tip = np.zeros(3)
    k = model.outermost
    if k is not None:
        zeros = [np.zeros_like(x_) for x_ in ext.x]
        q_rigid = asm.extended_state(model.system, it.q, it.v, zeros, zeros, maps=False)[0]
        B_rigid = asm.root_poses(model.system, model.rigid_data, q_rigid)[k]
        tip0 = model.tips[k]
        wing_tip = (B[k] @ tip0 @ lie.exp(ext.x[k][-1]))[:3, 3] - (B_rigid @ tip0)[:3, 3]
    return StepRecord(
        t=t, q=it.q.copy(), v=it.v.copy(), r=it.r.copy(), r_dot=it.r_dot.copy(), kinetic=kinetic,
        strain=res.strain_energy, works=works, torques=tau.copy(), tip_deflection=defl,
        aero_force=np.zeros(3) if loads is None else np.array(loads.total_force), generalized_aero=np.array(res.aero),
        evaluations=evaluations, estimated=estimated, extended=ext, root_poses=B, loads=loads,
        wake=None if it.uvlm is None else it.uvlm.wake, wing_tip_displacement=wing_tip,
        root_bending_moment=root_bending_moment(model, ext.x[0]) if model.comps else 0.0,
        lift=0.0 if loads is None else float(np.asarray(loads.total_force) @ model.lift),
        gust_velocity=0.0 if model.gust is None else model.gust.profile(
            model.gust.penetration(model.gust_point, t)).item(),
    )  # fmt: skip


def initial_state(model: SimulationModel) -> SimulationState:
    """The state at ``t = 0``, at rest: from the static aeroelastic equilibrium at the initial joint
    angles with the lattice's steady wake where the run starts static (:mod:`pinflex.sim.start`),
    otherwise the tree at its start angles and the components at ``options.initial_coordinates`` with
    no aerodynamic loads at ``t = 0`` (an impulsive start); the unknown accelerations from the
    equations there."""
    from .start import starts_static, static_start

    q, v, a = initial_tree(model.tree, model.roles)
    parts = initial_coordinates(model.system.spec.path, model.comps, model.options)
    r = np.concatenate(parts) if parts else np.zeros(0)
    start = static_start(model) if starts_static(model) else None
    ur, restart, uvlm_steps = None, None, 0
    if start is not None:
        q, r, ur, restart = start.q, start.r, start.uvlm, start.restart
        uvlm_steps = 2 if ur is not None else 0  # Gamma_0 twice: the first dGamma/dt is second order
    rd_, ra = np.zeros(model.nr), np.zeros(model.nr)
    ext = extended_state(model, q, v, r, rd_)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    Qz, Qa = (np.zeros(model.nv_ext + model.nx), None) if ur is None else pulled_back_loads(model, kin, ur.loads[-1])
    res = assemble_residual(model, q, v, a, ra, ext, Qz, None, kin, Qa)
    unknown, F = model.unknown, res.rows
    if len(unknown):
        Mr = ext.T.T @ res.mass @ ext.T
        A0 = -_solve(model, Mr[np.ix_(unknown, unknown)], F[unknown], "the mass matrix on the unknowns at t = 0")
        a[model.free_v] = A0[: model.n_free]
        ra = A0[model.n_free :].copy()
        F = F + Mr[:, unknown] @ A0
        res = Residual(F, res.inertia, res.elastic, res.aero, res.gravity, res.joints, None, res.mass,
                       res.strain_energy, res.kinematics)  # fmt: skip
    it = Iterate(np.concatenate([a[model.free_v], ra]), q, v, a, r, rd_, ra, ext, res, ur)
    record = _record(model, it, 0.0, WorkLedger(), res.torques(model), 0, False)
    return SimulationState(
        t=0.0, n=0, q=q, v=v, a=a, r=r, r_dot=rd_, r_ddot=ra, extended=ext, wake_restart=restart,
        uvlm_steps=uvlm_steps, history=(it.accelerations,), residual=res, record=record, solver=StepSolver(),
        start="static" if start is not None else "rest",
        static_iterations=start.iterations if start is not None else 0,
    )  # fmt: skip


_EXTRAPOLATIONS = ((1.0,), (2.0, -1.0), (3.0, -3.0, 1.0))  # constant, linear, quadratic (last instant first)


def _extrapolated(history: tuple, order: int) -> np.ndarray:
    """The accelerations after ``history`` extrapolated with the polynomial of degree ``order``."""
    return sum(c * history[-1 - k] for k, c in enumerate(_EXTRAPOLATIONS[order]))


def _nodal_unknowns(model: SimulationModel) -> np.ndarray:
    """``(len(model.unknown),)`` bool: the unknowns that are nodal coordinates of a full-order component."""
    mask = np.zeros(len(model.unknown), dtype=bool)
    for k, ec in enumerate(model.comps):
        if ec.route is None:
            mask[model.n_free + model.r_offsets[k] : model.n_free + model.r_offsets[k + 1]] = True
    return mask


@dataclass(frozen=True, eq=False)
class PredictorModes:
    """The structure's modes at the start of a run, for the predictor (:func:`_predictor`).

    Attributes
    ----------
    shapes, inverse : ndarray (n_unknown, n_unknown)
        The modes ``Phi`` of ``K Phi = M Phi Omega^2`` (the structure's stiffness and reduced mass on the
        unknowns) as columns, and ``Phi^-1``.
    unresolved : ndarray (n_unknown,), bool
        Modes with ``omega dt > _UNRESOLVED_OMEGA_DT``.
    """

    shapes: np.ndarray
    inverse: np.ndarray
    unresolved: np.ndarray


_UNRESOLVED_OMEGA_DT = 1.0  # a mode this fast (about six steps a period or fewer) is predicted as alternating


def predictor_modes(model: SimulationModel, extended, mass: np.ndarray) -> PredictorModes | None:
    """:class:`PredictorModes` at an iterate's extended state and mass matrix (``None`` where a component
    is at full order: its nodal coordinates keep their own rule in :func:`_predictor`)."""
    import scipy.linalg

    if any(ec.route is None for ec in model.comps) or not len(model.unknown):
        return None
    Mr, _, K = structural_matrices(model, extended, mass)
    try:
        w2, shapes = scipy.linalg.eigh(0.5 * (K + K.T), 0.5 * (Mr + Mr.T))
    except (np.linalg.LinAlgError, ValueError):  # a reduced mass that is not positive definite: no modes
        return None
    unresolved = np.sqrt(np.maximum(w2, 0.0)) * model.options.dt > _UNRESOLVED_OMEGA_DT
    return PredictorModes(shapes, np.linalg.inv(shapes), unresolved)


_ALTERNATING = (1.0, 1.0, -1.0)  # linear plus an alternation (-1)^n, from the last three instants (last first)


def _predictor(history: tuple, nodal: np.ndarray | None = None, modes: PredictorModes | None = None) -> np.ndarray:
    """The accelerations extrapolated from the last instants: quadratic (exact for a quadratic history).

    With ``modes`` (a system on routes), each of the structure's modes is extrapolated on its own: those
    the step resolves quadratically, the unresolved ones (``omega dt > 1``) as a linear trend plus an
    alternation, ``a_{n+1} = a_n + a_{n-1} - a_{n-2}`` (exact for ``c_0 + c_1 n + c_2 (-1)^n``).
    Newmark's average-acceleration rule does not damp a mode it does not resolve: its acceleration
    alternates from step to step about the forced response (a route's torsion mode and tip statics at
    ``omega dt`` from 5 to 120 in the default run), which the quadratic extrapolation overshoots
    sevenfold. Against the free oscillation alone the two rules cross at ``omega dt = 2``; with the air's
    apparent mass lowering a light structure's frequencies, 1 is the measured best on the shipped models
    (the default run's steps 4.9 -> 2.3 evaluations, 2.5 once the wake's shed rows took their half-step
    lead; the runs with three flap modes a segment within 10% of the quadratic rule's).

    A full-order component's nodal coordinate (``nodal``) whose quadratic extrapolation would have
    missed its last accepted acceleration by more than twice the best lower degree's miss, and by
    more than 1% of the largest acceleration, takes that lower degree: the stiff modes the step does
    not resolve (a full-order beam's axial and torsional ones) alternate from step to step, which
    the quadratic overshoots sevenfold and the constant by twice. A route's coordinates are the
    modes it resolves.
    """
    n = len(history)
    if n > 3 and modes is not None and modes.unresolved.any():
        eta = [modes.inverse @ h for h in history[-3:]]
        smooth = modes.inverse @ _extrapolated(history, 2)
        alternating = sum(c * eta[-1 - k] for k, c in enumerate(_ALTERNATING))
        return modes.shapes @ np.where(modes.unresolved, alternating, smooth)
    if n <= 3 or nodal is None or not nodal.any():
        return _extrapolated(history, min(n, 3) - 1)
    past, last = history[:-1], history[-1]
    errors = np.abs(np.stack([_extrapolated(past, p) for p in range(3)]) - last)  # (3, n)
    lower = np.argmin(errors[:2], axis=0)
    index = np.arange(len(last))
    switch = nodal & (errors[2] > 2.0 * errors[lower, index]) & (errors[2] > 0.01 * np.abs(last).max())
    order = np.where(switch, lower, 2)
    return np.stack([_extrapolated(history, p) for p in range(3)])[order, index]


def _step_inputs(model: SimulationModel, context: StepContext) -> tuple[np.ndarray, ...]:
    """The step's driven accelerations, the caller's loads (zero without any) and the gust's velocity at the
    run's gust point at the step's end (empty without a gust)."""
    loads = np.zeros(model.nv + model.nr) if context.external is None else np.asarray(context.external, dtype=float)
    gust = np.zeros(0) if model.gust is None else model.gust.velocity_at(model.gust_point, context.t1)
    return np.array([m[4] for m in context.motion], dtype=float), loads, gust


def _note_input_change(model: SimulationModel, solver: StepSolver, context: StepContext) -> None:
    """Flag ``solver.change_pending`` where the step's driven accelerations, loads or gust leave their
    quadratic extrapolation by more than ``_INPUT_JUMP`` of their own size: the start or end of a
    prescribed motion, a load switched on, a gust's front."""
    u = _step_inputs(model, context)
    past = solver.inputs
    if len(past) == 3:
        for k in range(len(u)):
            h = np.stack([p[k] for p in past] + [u[k]])
            if h.size and np.abs(h[3] - (3 * h[2] - 3 * h[1] + h[0])).max() > _INPUT_JUMP * np.abs(h).max():
                solver.change_pending = True
    solver.inputs = (past + (u,))[-3:]


def _audit(model, state, context: StepContext, solver: StepSolver, it: Iterate, count: int):
    """Evaluate the true residual at a step accepted on the estimate, without changing the step where it
    holds: ``(it, count, failure, estimated)`` as :meth:`StepSolver.solve` returns them.

    Where the audited residual exceeds the tolerance, no step is accepted on the estimate for the rest of
    the run, and this one is solved on from the accelerations it had accepted.
    """
    check = evaluate(model, state, it.accelerations, context)
    unknown = model.unknown
    resid = check.residual.rows[unknown]
    scale = check.residual.scale(unknown)
    floor = model.round_off * max(1.0, float(np.abs(check.extended.T).max()))
    size = float(np.abs(resid).max())
    solver.audited_total += 1
    solver.audited_max = max(solver.audited_max, size / scale)
    solver.change_pending = False
    if size <= max(model.options.tolerance * scale, floor):
        return it, count + 1, None, True
    solver.estimation_stopped_at = context.t1
    it, more, failure, estimated = solver.solve(model, state, context, it.accelerations.copy())
    return it, count + 1 + more, failure, estimated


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
    morphing = W.morphing
    moving = any(law is not None for law in model.morphing)
    if moving and prev.morphing is not None and res.morphing is not None:  # the air's work on alpha
        t0, t1 = state.t, state.t + model.options.dt
        d_alpha = np.array([_alpha_at(law, t1) - _alpha_at(law, t0)
                            for law in model.morphing])  # fmt: skip
        morphing = W.morphing + 0.5 * (prev.morphing + res.morphing) @ d_alpha
    return WorkLedger(
        aero=W.aero + 0.5 * (prev.aero + res.aero) @ dz,
        actuators=W.actuators + 0.5 * (tau_prev[dv] + tau[dv]) @ dz[dv],
        gravity=W.gravity + 0.5 * (prev.gravity + res.gravity) @ dz,
        joints=W.joints + 0.5 * (prev.joints + res.joints) @ dz[: model.nv],
        external=external,
        morphing=morphing,
    )


def _alpha_at(law, t: float) -> float:
    """A morphing law's parameter at ``t`` (zero without a law)."""
    return 0.0 if law is None else law.value(t)[0]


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

    Notes
    -----
    ``state`` is not changed: the step advances a copy of its solver (the carried Jacobian and
    contraction history), so stepping one state twice gives the same result twice.

    Raises
    ------
    StepConvergenceError
        The step's equations did not converge (the state before the step is on the error).
    pinflex.errors.NumericalFailure
        Any other numerical failure of the step (a singular Jacobian, a chart leaving its domain,
        a non-finite UVLM state).
    """
    context = step_context(model, state, joint_torques, external_loads)
    solver = state.solver.copy()  # the new state's; the given state stays as it was
    if model.lattice is not None and state.uvlm_steps == 2:
        # the UVLM's dGamma/dt turns second order (eq:discrete_bernoulli): the apparent-mass part of
        # the step Jacobian grows by 3/2, so it is renewed and its contraction measured anew
        solver.refresh = True
        solver.contractions.clear()
    _note_input_change(model, solver, context)
    predicted = _predictor(state.history, _nodal_unknowns(model), solver.modes or None)
    it, count, failure, estimated = solver.solve(model, state, context, predicted.copy())
    if estimated and (solver.change_pending or solver.estimated_total % _AUDIT_EVERY == 1):
        it, count, failure, estimated = _audit(model, state, context, solver, it, count)
    if solver.modes is None and it is not None and it.extended.T is not None:  # once a run, at its first step
        solver.modes = predictor_modes(model, it.extended, it.residual.mass) or False
    if failure:
        raise StepConvergenceError(
            f"structure did not converge at step {state.n + 1} (t = {context.t1:.6g} s): {failure}",
            state,
            count,
            failure,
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
        extended=it.extended, wake_restart=wake, uvlm_steps=uvlm_steps,
        history=(state.history + (it.accelerations,))[-4:], residual=it.residual, record=record, solver=solver,
        start=state.start, static_iterations=state.static_iterations,
    )  # fmt: skip
    return new, record
