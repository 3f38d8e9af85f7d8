"""A run: simulate() as a loop over step() with its observers (histories, history.csv, frames, progress), and the summary."""

from __future__ import annotations

import csv
import json
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from .. import assembly as asm
from ..errors import InputWarning, NumericalFailure
from .model import AeroModel, SimulationModel, SimulationOptions, build_model
from .solver import StepConvergenceError, initial_state, step
from .state import StepRecord, StepSnapshot, extended_state

__all__ = [
    "SimulationResult",
    "SUMMARY_KEYS",
    "HistoryWriter",
    "empty_result",
    "collect",
    "summary",
    "EnergyLedger",
    "simulate",
]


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
    wing_tip_displacement: list = field(default_factory=list)
    """The outermost section's displacement ``(3,)`` in the model's root frame per step (m)."""
    root_bending_moment: list = field(default_factory=list)
    """The flap bending moment at the first component's root section per step, from its strain (N m, tip
    up positive; :func:`pinflex.sim.state.root_bending_moment`)."""
    lift: list = field(default_factory=list)
    """The panel forces' resultant along the run's lift direction per step (N; up, normal to the flight
    velocity)."""
    gust_velocity: list = field(default_factory=list)
    """The gust's magnitude at the run's gust point per step (m/s; zeros without a gust)."""
    work_morphing: list = field(default_factory=list)
    """The air's work on the morphing parameters since ``t = 0`` (J; :attr:`WorkLedger.morphing`)."""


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
    "max_tip_deflection_m": "largest elastic tip displacement of a component in its own root frame, over the components and the run (m)",
    "wing_tip_displacement_m": "the outermost section's displacement [x, y, z] in the model's root frame at its largest over the run (m)",
    "root_bending_moment_peak_Nm": "the largest |flap bending moment| at the first component's root section over the run, from its strain (N m)",
    "lift_peak_N": "the largest |lift| over the run: the panel forces' resultant along the lift direction (up, normal to the flight velocity; N)",
    "gust": "the run's gust (kind, velocity_m_s, length_m, start_s, origin_m, direction), or null",
    "morphing": "per morphing surface: kind, amount_m, the parameter's start and end values, start_s, duration_s",
    "work_morphing_J": "the air's work on the morphing parameters over the run, int Q_alpha alpha_dot dt (J): the morphing actuators do its negative",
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
    "coupling_steps_audited": "steps accepted on the estimate whose true residual was evaluated as well",
    "coupling_residual_audited_max": "the largest audited residual over its step's force scale (dimensionless; against coupling_tolerance)",
    "coupling_tolerance": "the step's tolerance on the residual over its force scale",
    "coupling_estimation_stopped_at_s": "the time of the step whose audit exceeded the tolerance, after which no step was accepted on the estimate, or null",
    "start": "'static' (from the static aeroelastic equilibrium at the initial joint angles, with the steady wake) or 'rest' (impulsive)",
    "static_iterations": "Newton iterations of the static start (0 at rest)",
    "coupling": "the coupling scheme, in words",
    "interrupted": "the signal that ended the run at a step boundary ('SIGINT', 'SIGTERM'), or null",
    "warnings": "what the input has that can run but is suspect (Mach above 0.3, a motion under a few steps), in words",
    "aero_model": "'uvlm' (the nonlinear vortex lattice), or 'linear' / 'rom' (the linear run about the static start, pinflex.sim.linear)",
    "linear": "for a linear run: its states, wake states (kept and full), the march's wall time per step (s), the build's wall time (s) and the quasi-steady correction's size; null otherwise",
}
"""The keys of ``summary.json`` (and :attr:`SimulationResult.summary`) with their units: a contract
for scripts (keys are added, never renamed or dropped)."""


class HistoryWriter:
    """Observer that appends one row per recorded instant to ``history.csv`` (flushed as the run goes; a CSV
    writer quotes a name with a comma or a line break, so the header always matches the rows)."""

    def __init__(self, model: SimulationModel, path: Path):
        tree = model.tree
        self.model = model
        self._file = open(path, "w", newline="")  # noqa: SIM115 - kept open for the run, closed by close()
        self._csv = csv.writer(self._file, lineterminator="\n")
        qcols = []
        for j in range(1, tree.njoints):
            nq_j = tree.joints[j].nq
            qcols += [f"q_{tree.names[j]}"] if nq_j == 1 else [f"q_{tree.names[j]}_{i}" for i in range(nq_j)]
        self._csv.writerow(["t", *qcols, "tip_deflection_m", "kinetic_J", "strain_J", "work_aero_J",
                            "work_actuators_J", "work_gravity_J", "work_joints_J",
                            *[f"torque_{r_.name}_Nm" for r_ in model.one_dof], "work_external_J",
                            "wing_tip_dx_m", "wing_tip_dy_m", "wing_tip_dz_m", "root_bending_moment_Nm",
                            "lift_N", "gust_velocity_m_s", "work_morphing_J"])  # fmt: skip

    def __call__(self, rec: StepRecord) -> None:
        W, tree = rec.works, self.model.tree
        torques = [rec.torques[tree.joints[r_.joint].idx_v] for r_ in self.model.one_dof]
        row = [rec.t, *rec.q, rec.tip_deflection, rec.kinetic, rec.strain, W.aero, W.actuators, W.gravity, W.joints,
               *torques, W.external, *rec.wing_tip_displacement, rec.root_bending_moment, rec.lift,
               rec.gust_velocity, W.morphing]  # fmt: skip
        self._csv.writerow([f"{v_:.10g}" for v_ in row])
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def empty_result() -> SimulationResult:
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
    result.wing_tip_displacement.append(np.asarray(rec.wing_tip_displacement, dtype=float))
    result.root_bending_moment.append(float(rec.root_bending_moment))
    result.lift.append(float(rec.lift))
    result.gust_velocity.append(float(rec.gust_velocity))
    result.work_morphing.append(W.morphing)


class EnergyLedger:
    """Observer of the energy balance (eq:mechanical_energy_rate): kinetic plus strain energy against the
    work of the aerodynamic loads, actuators, gravity, joint springs and dampers and the caller's loads.

    :attr:`relative` is the largest ``|E - E_0 - W|`` over the instants seen, relative to the largest
    energy or work (``energy_residual_rel`` of the summary; NaN before the first instant).
    """

    def __init__(self):
        self.initial: float | None = None
        self.imbalance = 0.0
        self.level = 1e-300

    def __call__(self, rec: StepRecord) -> None:
        W = rec.works
        energy = rec.kinetic + rec.strain
        work = W.total
        if self.initial is None:
            self.initial = energy
        self.imbalance = max(self.imbalance, abs(energy - self.initial - work))
        self.level = max(self.level, abs(energy), *(abs(w_) for w_ in (W.aero, W.actuators, W.gravity, W.joints,
                                                                      W.external)))  # fmt: skip

    @property
    def relative(self) -> float:
        return float(self.imbalance / self.level) if self.initial is not None else float("nan")


def summary(model: SimulationModel, result: SimulationResult, *, stopped: str, evaluations, estimated: int,
            wall: float, energy: EnergyLedger, solver=None, start=None) -> dict:  # fmt: skip
    """The run's summary (:data:`SUMMARY_KEYS`) from its histories and its energy ledger."""
    torques = np.array(result.joint_torques)
    tree, t = model.tree, result.t
    return {
        "model": model.system.spec.name,
        "t_end": float(t[-1]) if t else 0.0,
        "steps": max(len(t) - 1, 0),
        "dt": model.options.dt,
        "wall_s": wall,
        "realtime_factor": (float(t[-1]) / wall) if t and wall > 0 else 0.0,
        "max_tip_deflection_m": float(np.max(result.tip_deflection)) if result.tip_deflection else 0.0,
        "wing_tip_displacement_m": _peak(result.wing_tip_displacement),
        "root_bending_moment_peak_Nm": float(np.abs(result.root_bending_moment).max(initial=0.0)),
        "lift_peak_N": float(np.abs(result.lift).max(initial=0.0)),
        "gust": _gust_summary(model.gust),
        "morphing": {
            law.surface: {
                "kind": law.kind.value,
                "amount_m": law.amount,
                "from": law.start_value,
                "to": law.end_value,
                "start_s": law.start,
                "duration_s": law.duration,
            }
            for law in model.morphing
            if law is not None
        },  # fmt: skip
        "work_morphing_J": float(result.work_morphing[-1]) if result.work_morphing else 0.0,
        "energy_residual_rel": energy.relative,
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
        "coupling_steps_audited": solver.audited_total if solver is not None else 0,
        "coupling_residual_audited_max": solver.audited_max if solver is not None else 0.0,
        "coupling_tolerance": model.options.tolerance,
        "coupling_estimation_stopped_at_s": solver.estimation_stopped_at if solver is not None else None,
        "start": start.start if start is not None else None,
        "static_iterations": start.static_iterations if start is not None else 0,
        "coupling": "monolithic quasi-Newton (carried Jacobian with the current reduced mass, Broyden within the step, first correction accepted on twice the measured contraction and audited); Newmark average acceleration on the group",
        "interrupted": None,
        "warnings": list(model.warnings),
        "aero_model": model.options.aero_model.value,
        "linear": None,
    }


def _gust_summary(gust) -> dict | None:
    """The run's gust as plain values (``None`` without one)."""
    if gust is None:
        return None
    return {"kind": gust.kind.value, "velocity_m_s": gust.velocity, "length_m": gust.length, "start_s": gust.start,
            "origin_m": list(gust.origin), "direction": list(gust.direction)}  # fmt: skip


def _peak(vectors: list) -> list:
    """The vector of largest norm (``[0, 0, 0]`` for none)."""
    if not vectors:
        return [0.0, 0.0, 0.0]
    return np.asarray(vectors[int(np.argmax([np.linalg.norm(v_) for v_ in vectors]))], dtype=float).tolist()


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


class SignalStop:
    """While a run goes (in the main thread): SIGINT and SIGTERM end it at the next step boundary, with its
    results and summary kept (``stopped_because`` and ``interrupted`` name the signal); a second SIGINT
    interrupts at once. The previous handlers come back when the run ends."""

    def __init__(self):
        self.received: str | None = None
        self._previous: dict = {}

    def __enter__(self) -> SignalStop:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.getsignal(sig)
                signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)


def _json_safe(value):
    """``value`` with every non-finite float as ``None`` (JSON has no NaN or infinity)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def write_summary(path: Path, summary_: dict) -> None:
    """``summary.json``: valid JSON in every outcome (``null`` where a value is unknown or not finite)."""
    path.write_text(json.dumps(_json_safe(summary_), indent=2, allow_nan=False))


def _run(system, options, *, out, progress, observer) -> SimulationResult:
    if options.aero_model is not AeroModel.UVLM:
        return _run_linear(system, options, out=out, progress=progress, observer=observer)
    wall0 = time.perf_counter()
    model = build_model(system, options)
    result = empty_result()
    outdir = Path(out) if out else None
    writer = None
    if outdir:
        outdir.mkdir(parents=True, exist_ok=True)
        writer = HistoryWriter(model, outdir / "history.csv")
    ledger = EnergyLedger()
    observers = [lambda rec: collect(result, rec), ledger]
    if observer is not None:
        observers.append(lambda rec: observer(rec.snapshot()))
    if writer is not None:
        observers.append(writer)
    stopped, evaluations, state, signals = "t_end reached", [], None, SignalStop()
    try:
        signals.__enter__()
        state = initial_state(model)
        for obs in observers:
            obs(state.record)
        for n in range(model.n_steps):
            if signals.received:
                stopped = f"interrupted by {signals.received} at t = {state.t:.6g} s"
                break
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
        signals.__exit__()
        if writer is not None:
            writer.close()
    estimated = state.solver.estimated_total if state is not None else 0
    result.summary = summary(model, result, stopped=stopped, evaluations=evaluations, estimated=estimated,
                             wall=time.perf_counter() - wall0, energy=ledger,
                             solver=state.solver if state is not None else None, start=state)  # fmt: skip
    result.summary["interrupted"] = signals.received
    if outdir:
        write_summary(outdir / "summary.json", result.summary)
    return result


def _run_linear(system, options, *, out, progress, observer) -> SimulationResult:
    """A linear run (:mod:`pinflex.sim.linear`): the static start, the linearization there, the march, the
    histories and the summary; the observer sees the structure at every step (no lattice loads)."""
    from . import linear as ln

    wall0 = time.perf_counter()
    model = build_model(system, options)
    result = empty_result()
    outdir = Path(out) if out else None
    ln.check_size(model)  # before the static start
    state = initial_state(model)
    lin = ln.linear_run_model(model, state)
    build = time.perf_counter() - wall0
    ln.linear_histories(lin, 1)  # the compiled march loaded (or compiled) before it is timed
    times, y, march = ln.linear_histories(lin, model.n_steps)
    diverged = ln.result_from(lin, times, y, result)
    notes = list(model.warnings)
    excursion = ln.largest_excursion(lin, times)
    if excursion > ln.SMALL_EXCURSION:
        notes.append(
            f"the driven joints move by up to {np.rad2deg(excursion):.3g} deg from the static start: a linear run "
            f"holds for small perturbations (a few degrees at most); --aero uvlm runs the nonlinear lattice"
        )
        warnings.warn(f"{system.spec.path}: {notes[-1]}", InputWarning, stacklevel=3)
    stopped = "t_end reached"
    if diverged:
        stopped = (
            f"stopped at t = {result.t[-1]:.6g} s: the linear run's tips move farther than the wing is long "
            "(the linearization is unstable: see pinflex stability)"
        )
    if progress:
        progress(len(result.t) - 1, model.n_steps)
    if observer is not None:
        for k, t in enumerate(result.t):  # the structure at each step, for the views
            ext = extended_state(model, result.q_pin[k], result.v_pin[k], result.x[k], result.x_dot[k], state_only=True)
            B = asm.root_poses(system, model.data, ext.q_ext)
            full = [np.concatenate([np.zeros((1, 6)), x_]) for x_ in ext.x]
            observer(StepSnapshot(t=t, q_ext=ext.q_ext.copy(), nodal=full, loads=None, wake=None, root_poses=B))
    steps = max(len(result.t) - 1, 1)
    result.summary = summary(model, result, stopped=stopped, evaluations=[], estimated=0,
                             wall=time.perf_counter() - wall0, energy=EnergyLedger(), solver=None, start=state)  # fmt: skip
    result.summary["energy_residual_rel"] = None  # a linear run keeps no energy balance (module notes)
    result.summary["warnings"] = notes
    result.summary["coupling"] = (
        f"linear about the static start: the structure's M, C, K and the lattice's wake state space "
        f"({lin.wake_order} of {lin.wake_order_full} wake states), one step matrix (Newmark average acceleration)"
    )
    result.summary["linear"] = {
        "states": lin.n_state,
        "wake_states": lin.wake_order,
        "wake_states_full": lin.wake_order_full,
        "step_s": march / steps,
        "build_s": build,
        "quasi_steady_rel": lin.quasi_steady,
    }
    if outdir:
        outdir.mkdir(parents=True, exist_ok=True)
        ln.write_history(outdir / "history.csv", lin, result)
        write_summary(outdir / "summary.json", result.summary)
    return result
