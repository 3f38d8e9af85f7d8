"""pinflex.sim as a steppable model: build_model, initial_state, residual, step, and simulate() as a loop."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly as asm
from pinflex import beam as bm
from pinflex import errors, io, sim
from pinflex.spec import JointLaw, JointLawKind

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"


@pytest.fixture(scope="module")
def wing():
    return asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))


def _free_fold1():
    spec = io.load_model(MODELS / "folding_wing_level.urdf")
    laws = {"fold1": JointLaw("fold1", JointLawKind.FREE), "fold2": JointLaw("fold2", JointLawKind.LOCKED)}
    return asm.build_system(dataclasses.replace(spec, joint_laws=laws))


def test_a_loop_over_step_reproduces_simulate(wing):
    opts = sim.SimulationOptions(t_end=0.06)
    res = sim.simulate(wing, opts)
    model = sim.build_model(wing, opts)
    state = sim.initial_state(model)
    records = [state.record]
    for _ in range(model.n_steps):
        state, rec = sim.step(model, state)
        records.append(rec)
    assert rec is state.record and state.n == model.n_steps == 12
    assert state.t == pytest.approx(0.06, rel=1e-12)
    np.testing.assert_array_equal(np.array([r.q for r in records]), np.array(res.q_pin))
    np.testing.assert_array_equal(np.array([r.r for r in records]), np.array(res.x))
    np.testing.assert_array_equal(np.array([r.torques for r in records]), np.array(res.joint_torques))
    np.testing.assert_array_equal([r.works.aero for r in records], res.work_aero)
    assert sum(r.estimated for r in records) == res.summary["coupling_steps_estimated"] > 0
    assert np.mean([r.evaluations for r in records[1:]]) == res.summary["coupling_iterations_mean"]


def test_the_residual_vanishes_at_an_accepted_step_and_not_elsewhere(wing):
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.03, accept_estimated=False))
    state = sim.initial_state(model)
    for _ in range(3):
        prev, (state, rec) = state, sim.step(model, state)
    assert not rec.estimated
    A = state.history[-1]
    res = sim.residual(model, prev, A)
    unknown = model.unknown
    assert np.abs(res.rows[unknown]).max() <= model.options.tolerance * res.scale(unknown)
    # the driven rows are the actuator torques the step recorded
    np.testing.assert_allclose(res.torques(model), rec.torques, rtol=1e-12, atol=1e-12)
    # the parts add up to the residual: inertia + elastic - aero - gravity - joints
    rebuilt = res.inertia + res.elastic - res.aero - res.gravity
    rebuilt[: model.nv] -= res.joints
    np.testing.assert_allclose(rebuilt, res.rows, rtol=0, atol=1e-12 * np.abs(res.inertia).max())
    # one unknown acceleration off by 1%: the residual is far from zero
    off = A.copy()
    off[-1] *= 1.01
    assert np.abs(sim.residual(model, prev, off).rows[unknown]).max() > 1e3 * np.abs(res.rows[unknown]).max()


def test_an_observers_exception_propagates(wing):
    def observer(snapshot):
        if snapshot.t > 0.012:
            raise ValueError("the user's observer failed")

    with pytest.raises(ValueError, match="the user's observer failed"):
        sim.simulate(wing, sim.SimulationOptions(t_end=0.05), observer=observer)


def test_a_programming_error_inside_a_step_propagates(wing, monkeypatch):
    def broken(batch, xs):
        raise TypeError("a bug")

    monkeypatch.setattr(bm, "strain_gradient", broken)
    with pytest.raises(TypeError, match="a bug"):
        sim.simulate(wing, sim.SimulationOptions(t_end=0.02))


def test_a_numerical_failure_stops_the_run_and_keeps_its_results(wing, monkeypatch, tmp_path):
    real = sim.step

    def failing(model, state, **kw):
        if state.n == 3:
            raise bm.ElementChartError("beam 'spar2', element 4: relative rotation left the log chart")
        return real(model, state, **kw)

    monkeypatch.setattr(sim.run, "step", failing)
    res = sim.simulate(wing, sim.SimulationOptions(t_end=0.05), out=str(tmp_path))
    assert res.summary["steps"] == 3 and len(res.t) == 4
    assert res.summary["stopped_because"].startswith("stopped at t = 0.015 s: ElementChartError: beam 'spar2'")
    assert (tmp_path / "summary.json").is_file() and len((tmp_path / "history.csv").read_text().splitlines()) == 5
    assert issubclass(bm.ElementChartError, errors.NumericalFailure)
    assert issubclass(sim.StepConvergenceError, errors.NumericalFailure)
    assert issubclass(sim.SimulationError, errors.InputError)


def test_every_error_class_derives_from_the_package_base():
    import inspect

    import pinflex.aero.lattice
    import pinflex.aero.uvlm
    import pinflex.attachment
    import pinflex.lie
    import pinflex.planform
    import pinflex.reduction
    import pinflex.viz

    found = []
    for mod in (pinflex.lie, bm, pinflex.reduction, pinflex.planform, pinflex.attachment, pinflex.aero.lattice,
                pinflex.aero.uvlm, asm, sim, io, pinflex.viz):  # fmt: skip
        for name, obj in vars(mod).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__.startswith("pinflex"):
                found.append(name)
                assert issubclass(obj, errors.PinflexError), name
                assert issubclass(obj, (errors.InputError, errors.NumericalFailure)), name
    assert len(set(found)) >= 15


def test_summary_keys_are_the_documented_ones(wing):
    res = sim.simulate(wing, sim.SimulationOptions(t_end=0.01))
    assert list(res.summary) == list(sim.SUMMARY_KEYS)


def test_a_control_law_on_a_free_joint_closes_the_energy_balance_with_its_work():
    system = _free_fold1()
    model = sim.build_model(system, sim.SimulationOptions(t_end=0.3, aero=False))
    state = sim.initial_state(model)
    joint = model.tree.getJointId("fold1")
    iv = model.tree.joints[joint].idx_v

    def pd(t, q, v):
        tau = np.zeros(model.nv)
        tau[iv] = 400.0 * (0.2 * min(t / 0.2, 1.0) - asm.joint_angle(model.tree, q, joint)) - 12.0 * v[iv]
        return tau

    first = state.record
    for _ in range(model.n_steps):
        state, rec = sim.step(model, state, joint_torques=pd)
    W = rec.works
    energy = rec.kinetic + rec.strain - first.kinetic - first.strain
    assert W.external > 1e-3 and W.aero == 0.0 and W.actuators == 0.0  # the locked fold2 does no work
    assert energy == pytest.approx(W.aero + W.actuators + W.gravity + W.joints + W.external, rel=1e-4, abs=1e-9)
    assert asm.joint_angle(model.tree, state.q, joint) == pytest.approx(0.2, abs=0.01)
    # loads of the wrong shape are named
    with pytest.raises(sim.SimulationError, match="joint_torques must be 2 finite numbers"):
        sim.step(model, state, joint_torques=np.zeros(3))
    with pytest.raises(sim.SimulationError, match="external_loads must be"):
        sim.step(model, state, external_loads=np.full(model.nv + model.nr, np.nan))


def test_the_feedback_example_holds_the_commanded_fold_angle():
    env = dict(os.environ, PINFLEX_T_END="0.6")
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "fold_feedback.py")], capture_output=True,
                         text=True, env=env, timeout=600, check=True).stdout  # fmt: skip
    m = re.search(r"command 20\.0 deg, final ([-\d.]+) deg, largest tracking error ([\d.]+) deg", out)
    assert m, out
    assert abs(float(m.group(1)) - 20.0) < 1.0 and float(m.group(2)) < 5.0
    e = re.search(r"E - E0 = ([-\d.]+) J, work = ([-\d.]+) J \(controller ([-\d.]+) J\)", out)
    assert e and float(e.group(3)) > 0 and abs(float(e.group(1)) - float(e.group(2))) < 1e-4 * float(e.group(3))


def test_a_route_cached_by_another_pinflex_version_is_rebuilt(tmp_path, monkeypatch):
    import json

    import pinflex
    from pinflex import reduction as rd
    from pinflex import route_cache, routes

    monkeypatch.setenv("PINFLEX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(routes, "_BUILT", {})
    spec = io.load_model(MODELS / "folding_wing_level.urdf")
    b = spec.beams["spar1"]
    first = routes.component_coordinates("spar1", b.model, b.route, b.retained, b.condensed)
    (path,) = (tmp_path / "routes").glob("*.npz")
    with np.load(path, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    header = json.loads(bytes(members["header"]).decode())
    assert header["pinflex_version"] == pinflex.__version__
    header["pinflex_version"] = "0.0.1"  # as another pinflex wrote it
    members["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(path, **members)
    builds = []
    real = rd.reduction_bases
    monkeypatch.setattr(rd, "reduction_bases", lambda *a, **k: builds.append(1) or real(*a, **k))
    monkeypatch.setattr(routes, "_BUILT", {})
    again = routes.component_coordinates("spar1", b.model, b.route, b.retained, b.condensed)
    assert builds == [1]  # refused and rebuilt, not trusted
    np.testing.assert_array_equal(again.route.chart.coeffs, first.route.chart.coeffs)
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(bytes(z["header"]).decode())["pinflex_version"] == pinflex.__version__  # rewritten
    assert route_cache.load_route(path.stem, b.model) is not None


def test_stepping_leaves_the_state_as_it_was_and_repeats_exactly(wing):
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.05))
    state = sim.initial_state(model)
    for _ in range(4):
        state, _ = sim.step(model, state)
    jacobian, contractions = state.solver.jacobian.copy(), list(state.solver.contractions)
    first = [sim.step(model, state)[1] for _ in range(3)]
    np.testing.assert_array_equal(state.solver.jacobian, jacobian)  # the solver of the state is untouched
    assert state.solver.contractions == contractions
    for rec in first[1:]:
        np.testing.assert_array_equal(rec.r, first[0].r)
        np.testing.assert_array_equal(rec.torques, first[0].torques)
        assert rec.evaluations == first[0].evaluations and rec.estimated == first[0].estimated
    # another input from the same state is another branch, and leaves the first one as it was
    load = np.zeros(model.nv + model.nr)
    load[model.nv] = 0.5  # on the first elastic coordinate (the fold joints are driven: a torque there moves nothing)
    other = sim.step(model, state, external_loads=load)[1]
    assert np.abs(other.r - first[0].r).max() > 1e-3 * np.abs(first[0].r).max()
    np.testing.assert_array_equal(sim.step(model, state)[1].r, first[0].r)


def test_a_diverging_step_stops_the_run_with_its_results(wing, monkeypatch, tmp_path):
    from pinflex.sim import solver

    real = solver._predictor
    calls = []

    def wild(history, nodal=None, modes=None):
        calls.append(1)
        A = real(history, nodal, modes)
        return A + 1e200 if len(calls) == 4 else A  # the fourth step starts from an absurd guess

    monkeypatch.setattr(solver, "_predictor", wild)
    res = sim.simulate(wing, sim.SimulationOptions(t_end=0.05), out=str(tmp_path))
    assert res.summary["steps"] == 3 and len(res.t) == 4
    assert "DivergedIterateError" in res.summary["stopped_because"], res.summary["stopped_because"]
    assert res.summary["stopped_because"].startswith("stopped at t = 0.015 s")
    assert (tmp_path / "summary.json").is_file() and len((tmp_path / "history.csv").read_text().splitlines()) == 5


def test_steps_accepted_on_the_estimate_satisfy_the_equations(wing):
    # the estimated acceptance never evaluates the residual at the accepted accelerations: evaluate it
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.3))
    state, checked = sim.initial_state(model), 0
    for _ in range(model.n_steps):
        prev, (state, rec) = state, sim.step(model, state)
        if rec.estimated:
            res = sim.residual(model, prev, state.history[-1])
            unknown = model.unknown
            # (0.89 of the tolerance at most here; 2.7 with the UVLM step not solved again for the new rates)
            assert np.abs(res.rows[unknown]).max() <= 1.25 * model.options.tolerance * res.scale(unknown)
            checked += 1
    assert checked >= 30


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e200])
@pytest.mark.parametrize("which", [0, -1], ids=["first segment", "last segment"])
def test_an_iterate_out_of_range_is_a_numerical_failure(wing, bad, which):
    # a NaN, an infinity or an absurd acceleration: refused as a diverged iterate, never as bad input
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.05))
    state = sim.initial_state(model)
    A = state.history[-1].copy()
    A[which] = bad
    with pytest.raises(sim.DivergedIterateError, match=r"t = 0\.005 s: an iterate of the step") as exc:
        sim.residual(model, state, A)
    assert isinstance(exc.value, errors.NumericalFailure) and not isinstance(exc.value, errors.InputError)


def test_the_wing_tip_displacement_is_the_outermost_tip_in_the_root_frame(tmp_path, wing):
    # one component on a fixed root at the world: the wing tip's displacement is the component's own
    cantilever = asm.build_system(io.load_model(ROOT / "models" / "cantilever.urdf"))
    released = {"strip": np.array([0.05, 0.0, 0.0])}  # released from a deflected state
    opts = sim.SimulationOptions(t_end=0.05, aero=False, initial_coordinates=released)
    res = sim.simulate(cantilever, opts, out=str(tmp_path))
    norms = np.linalg.norm(np.array(res.wing_tip_displacement), axis=1)
    assert norms == pytest.approx(np.array(res.tip_deflection), rel=1e-12, abs=1e-15) and norms.max() > 1e-4
    assert np.linalg.norm(res.summary["wing_tip_displacement_m"]) == pytest.approx(res.summary["max_tip_deflection_m"])
    # the folding wing: the outboard segment's tip, moved also by the inboard segments' deformation
    model = sim.build_model(wing, sim.SimulationOptions())
    assert model.outermost == 2
    rows = (tmp_path / "history.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[-7:] == ["wing_tip_dx_m", "wing_tip_dy_m", "wing_tip_dz_m", "root_bending_moment_Nm", "lift_N",
                           "gust_velocity_m_s", "work_morphing_J"]  # fmt: skip
    assert len(rows[-1].split(",")) == len(header)


def _run_with_sudden_load(model, at_step: int, load: float, steps: int):
    """Step ``model`` with a generalized load ``load`` (N) on the first elastic coordinate from ``at_step`` on."""
    state, records = sim.initial_state(model), []
    Q = np.zeros(model.nv + model.nr)
    Q[model.nv] = load
    for n in range(steps):
        prev = state
        state, rec = sim.step(model, state, external_loads=Q if n + 1 >= at_step else None)
        records.append((prev, state, rec))
    return records


def test_the_audit_catches_a_sudden_load_the_contraction_has_not_seen(wing, monkeypatch):
    # an estimate made over-optimistic on purpose (no safety factor, no floor): the sudden load's step is
    # accepted on it with a residual far above the tolerance; the audit, due at the first step after an
    # input change, evaluates the true residual, stops the estimation for the rest of the run and solves
    # that step on, so every accepted step satisfies its equations
    from pinflex.sim import solver

    monkeypatch.setattr(solver, "_CONTRACTION_SAFETY", 1e-6)
    monkeypatch.setattr(solver, "_MIN_CONTRACTION", 1e-12)
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.3))
    at = 30
    records = _run_with_sudden_load(model, at, 0.5, 40)
    last = records[-1][1].solver
    assert last.estimation_stopped_at == pytest.approx(at * model.options.dt)
    assert last.audited_total >= 1 and last.audited_max > 10 * model.options.tolerance
    assert not any(rec.estimated for _, _, rec in records[at - 1 :])  # none on the estimate from there on
    prev, state, rec = records[at - 1]  # the step of the sudden load: solved to the tolerance after all
    Q = np.zeros(model.nv + model.nr)
    Q[model.nv] = 0.5
    res = sim.residual(model, prev, state.history[-1], external_loads=Q)
    assert np.abs(res.rows[model.unknown]).max() <= model.options.tolerance * res.scale(model.unknown)


def test_the_audit_is_due_at_the_first_estimated_step_after_an_input_change(wing):
    # with the shipped rule, a small load switched on (one the estimate accepts) is audited at its own step
    # (one more evaluation), the audit holds and the estimation goes on
    model = sim.build_model(wing, sim.SimulationOptions(t_end=0.3))
    at = 30
    records = _run_with_sudden_load(model, at, 1e-6, 45)
    audits = [s.solver.audited_total for _, s, _ in records]
    prev, state, rec = records[at - 1]
    assert rec.estimated and rec.evaluations == 2 and audits[at - 1] == audits[at - 2] + 1
    assert not records[at - 2][1].solver.change_pending and not state.solver.change_pending
    assert state.solver.estimation_stopped_at is None and state.solver.audited_max <= model.options.tolerance
    # a periodic audit too: one in every eight steps accepted on the estimate
    assert audits[-1] >= 1 + records[-1][1].solver.estimated_total // 8


def test_the_predictor_extrapolates_unresolved_modes_as_alternating_and_the_others_quadratically():
    """``pinflex.sim.solver._predictor``: in modal coordinates, a resolved mode's quadratic history and an
    unresolved mode's linear trend plus alternation ``c_0 + c_1 n + c_2 (-1)^n`` are each continued exactly;
    the modes are the structure's at the first step (``K Phi = M Phi Omega^2``), with the default model's
    torsion mode and tip statics among the unresolved ones and none at full order."""
    from pinflex.sim import solver

    rng = np.random.default_rng(5)
    shapes = rng.standard_normal((4, 4))
    unresolved = np.array([False, True, False, True])
    modes = solver.PredictorModes(shapes, np.linalg.inv(shapes), unresolved)
    quad, alt = rng.standard_normal((3, 4)), rng.standard_normal((3, 4))

    def eta(n):
        return np.where(unresolved, alt[0] + alt[1] * n + alt[2] * (-1.0) ** n, quad[0] + quad[1] * n + quad[2] * n**2)

    history = tuple(shapes @ eta(n) for n in range(4))
    np.testing.assert_allclose(solver._predictor(history, None, modes), shapes @ eta(4), rtol=1e-12, atol=1e-12)
    plain = solver._predictor(history, None, None)  # the quadratic rule misses the alternation sevenfold
    assert np.abs(plain - shapes @ eta(4)).max() > 1.0

    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    for full_order in (False, True):
        model = sim.build_model(system, sim.SimulationOptions(full_order=full_order))
        state, _ = sim.step(model, sim.initial_state(model))
        if full_order:
            assert state.solver.modes is False
            continue
        it = sim.solver.evaluate(model, state, state.history[-1], sim.step_context(model, state))
        found = sim.solver.predictor_modes(model, it.extended, it.residual.mass)
        np.testing.assert_array_equal(state.solver.modes.unresolved, found.unresolved)  # the first step's
        Mr, _, K = sim.solver.structural_matrices(model, it.extended, it.residual.mass)
        Phi = found.shapes
        np.testing.assert_allclose(Phi.T @ Mr @ Phi, np.eye(len(Phi)), atol=1e-6)  # M-orthonormal
        w2 = np.diag(Phi.T @ K @ Phi)
        np.testing.assert_allclose(Phi.T @ K @ Phi, np.diag(w2), atol=1e-6 * w2.max())
        fast = np.sqrt(np.maximum(w2, 0)) * model.options.dt > 1.0
        np.testing.assert_array_equal(found.unresolved, fast)
        assert 3 <= fast.sum() < len(fast)  # the torsion modes and the tip statics, not the flap modes
