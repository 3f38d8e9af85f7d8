"""Linear time runs about the static start (pinflex.sim.linear, ``pinflex simulate --aero linear|rom``)."""

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from pinflex import assembly as asm
from pinflex import cli, io, sim
from pinflex.aero import statespace as ss
from pinflex.aero import uvlm as uv
from pinflex.cli import AERO_MODELS
from pinflex.errors import InputWarning

MODELS = Path(__file__).resolve().parents[1] / "models"


def _half_degree_fold(tmp_path: Path) -> Path:
    """The folding wing with both folds moved from 0 to half a degree over 0.2 s from t = 0.05 s."""
    text = (MODELS / "folding_wing.urdf").read_text()
    law = 'from="0" to="60" start="0" duration="1"'
    assert text.count(law) == 2
    path = tmp_path / "folding_wing_half_degree.urdf"
    path.write_text(text.replace(law, 'from="0" to="0.5" start="0.05" duration="0.2"'))
    return path


@pytest.fixture(scope="module")
def half_degree_runs(tmp_path_factory):
    system = asm.build_system(io.load_model(_half_degree_fold(tmp_path_factory.mktemp("fold"))))
    runs = {m: sim.simulate(system, sim.SimulationOptions(t_end=0.4, aero_model=m)) for m in sim.AeroModel}
    return system, runs


def _increment_error(nonlinear: np.ndarray, linear: np.ndarray) -> float:
    """The largest difference of the changes from t = 0 over the largest nonlinear change."""
    d_nl, d_l = nonlinear - nonlinear[0], linear - linear[0]
    return float(np.abs(d_l - d_nl).max() / np.abs(d_nl).max())


@pytest.mark.parametrize("aero", [sim.AeroModel.LINEAR, sim.AeroModel.ROM])
def test_a_linear_run_follows_the_nonlinear_run_within_two_percent_for_half_a_degree_of_fold(half_degree_runs, aero):
    system, runs = half_degree_runs
    nl, lin = runs[sim.AeroModel.UVLM], runs[aero]
    assert nl.summary["stopped_because"] == lin.summary["stopped_because"] == "t_end reached"
    assert len(nl.t) == len(lin.t) == 81
    model = sim.build_model(system, sim.SimulationOptions(t_end=0.4))
    tau_nl, tau_l = np.array(nl.joint_torques), np.array(lin.joint_torques)
    for role in model.one_dof:
        i = model.tree.joints[role.joint].idx_v
        assert tau_l[0, i] == tau_nl[0, i]  # the same static start
        assert np.ptp(tau_nl[:, i]) > 0.1  # the perturbation moves the hinge torque (N m)
        assert _increment_error(tau_nl[:, i], tau_l[:, i]) < 0.02, role.name
    rm_nl, rm_l = np.array(nl.root_bending_moment), np.array(lin.root_bending_moment)
    assert np.ptp(rm_nl) > 1.0
    assert _increment_error(rm_nl, rm_l) < 0.02
    tip_nl, tip_l = np.array(nl.wing_tip_displacement), np.array(lin.wing_tip_displacement)
    assert np.abs(tip_l - tip_nl).max() < 0.02 * np.ptp(tip_nl[:, 2])
    # the fold moves the wing: the histories' joint angles are the law's
    fold = model.tree.joints[model.one_dof[0].joint].idx_q
    assert np.array(lin.q_pin)[-1, fold] == pytest.approx(np.deg2rad(0.5), rel=1e-12)


def test_a_linear_run_says_what_it_is_and_keeps_no_energy_balance(half_degree_runs):
    _, runs = half_degree_runs
    s = runs[sim.AeroModel.ROM].summary
    assert list(s) == list(sim.SUMMARY_KEYS)
    assert s["aero_model"] == "rom" and s["energy_residual_rel"] is None
    lin = s["linear"]
    assert 1 <= lin["wake_states"] < lin["wake_states_full"] == (60 + 2) * 18  # rows and two memory rows, 18 TE rings
    assert runs[sim.AeroModel.LINEAR].summary["linear"]["wake_states"] == lin["wake_states_full"]
    assert runs[sim.AeroModel.UVLM].summary["linear"] is None
    # the quasi-steady correction is a few percent of the state space's steady gain, not nothing
    assert 0.005 < lin["quasi_steady_rel"]["stiffness_rel"] < 0.2
    assert set(AERO_MODELS) == {m.value for m in sim.AeroModel}


def test_a_run_at_rest_or_without_air_cannot_be_linearized():
    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    with pytest.raises(sim.SimulationError, match="has none"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.01, aero=False, aero_model=sim.AeroModel.LINEAR))
    with pytest.raises(sim.SimulationError, match="starts at rest"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.01, start=sim.StartKind.REST, aero_model=sim.AeroModel.ROM))
    with pytest.raises(sim.SimulationError, match="--rom must be a positive"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.01, aero_model=sim.AeroModel.ROM, rom_order=0))


def test_the_runs_root_moment_at_a_static_start_is_the_moment_of_its_air_and_gravity_about_the_root():
    """Two routes to one number: the strain of the root element (the run's) and the loads' moment about the
    root section (the static summary's formula) on the run's own loads at t = 0."""
    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    model = sim.build_model(system, sim.SimulationOptions(t_end=0.01))
    rec = sim.initial_state(model).record
    H0 = rec.root_poses[0] @ model.comps[0].beam.reference_poses[0]
    p0 = H0[:3, 3]
    moment = rec.loads.total_moment - np.cross(p0, rec.loads.total_force)
    moment += asm.gravity_wrench(system, model.data, rec.extended.q_ext, rec.extended.x, model.gravity, p0)[1]
    expected = -(H0[:3, :3].T @ moment)[1]
    assert expected > 10.0
    # the root node's own share of the loads (at no arm) is the difference: 0.3% here
    assert rec.root_bending_moment == pytest.approx(expected, rel=5e-3)


def test_the_squared_smith_iteration_solves_the_stein_equation_as_scipy():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(40, 40))
    A *= 0.95 / np.abs(np.linalg.eigvals(A)).max()
    Bm = rng.normal(size=(40, 3))
    P = ss.stein(A, Bm @ Bm.T)
    ref = sla.solve_discrete_lyapunov(A, Bm @ Bm.T)
    assert np.abs(P - ref).max() < 1e-10 * np.abs(ref).max()
    with pytest.raises(uv.AeroError, match="not stable"):
        ss.stein(1.01 * np.eye(2), np.eye(2))


def test_simulate_aero_rom_from_the_command_line(tmp_path, capsys):
    model = _half_degree_fold(tmp_path)
    out = tmp_path / "rom"
    args = ["simulate", str(model), "--t-end", "0.05", "--aero", "rom", "--rom", "12", "--out", str(out), "--no-plots"]
    assert cli.main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["aero_model"] == "rom" and s["linear"]["wake_states"] == 12 and s["energy_residual_rel"] is None
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 12 and rows[0].endswith("root_bending_moment_Nm,lift_N,gust_velocity_m_s,work_morphing_J")
    col = rows[0].split(",").index("lift_N")
    lift = [float(r.split(",")[col]) for r in rows[1:]]
    assert min(lift) > 50.0  # the wing at 5 degrees: 58 N at the static start
    capsys.readouterr()
    assert cli.main([*args[:-3], "--no-aero"]) == 2
    assert "has none" in capsys.readouterr().err


def test_a_linear_run_of_a_large_fold_says_it_is_outside_what_it_holds():
    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))  # the folds from 0 to 60 deg in 1 s
    with pytest.warns(InputWarning, match="small perturbations"):
        res = sim.simulate(system, sim.SimulationOptions(t_end=0.3, aero_model=sim.AeroModel.LINEAR))
    assert any("9.78 deg" in w for w in res.summary["warnings"])  # the smooth step at 0.3 s: 0.163 of 60 deg


def test_a_linear_run_that_diverges_stops_with_its_reason_and_keeps_what_it_computed(tmp_path):
    import dataclasses

    from pinflex.sim import linear as ln

    system = asm.build_system(io.load_model(_half_degree_fold(tmp_path)))
    model = sim.build_model(system, sim.SimulationOptions(t_end=1.0, aero_model=sim.AeroModel.LINEAR))
    lin = ln.linear_run_model(model, sim.initial_state(model))
    grows = dataclasses.replace(lin, step_matrix=1.2 * lin.step_matrix)  # every state amplified: unstable
    times, y, _ = ln.linear_histories(grows, model.n_steps)
    result = sim.empty_result()
    assert ln.result_from(grows, times, y, result)
    assert 2 < len(result.t) < model.n_steps and np.isfinite(np.array(result.joint_torques)).all()
    steady = sim.empty_result()
    assert not ln.result_from(lin, *ln.linear_histories(lin, model.n_steps)[:2], steady)
    assert len(steady.t) == model.n_steps + 1


def test_a_wake_too_large_for_dense_matrices_is_refused_before_the_static_start(capsys):
    # the HALE wing's default wake: 384 rows of 16 trailing-edge rings, 6,176 states
    assert cli.main(["simulate", str(MODELS / "hale_wing.urdf"), "--aero", "rom", "--t-end", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "6176 wake states, above 4000" in err and "a longer --dt" in err
