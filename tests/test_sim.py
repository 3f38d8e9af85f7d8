"""pinflex.sim: coupled simulation of the folding wing (issue 8, part 3)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pinflex import assembly as asm
from pinflex import beam as bm
from pinflex import io, sim
from pinflex.sim.static import StaticOptions, static_equilibrium

MODELS = Path(__file__).resolve().parents[1] / "models"


def _modal(system, amplitude=1e-3):
    """A smooth deflected state: the first retained mode of every component's route."""
    return {ec.name: amplitude * np.eye(ec.size)[0] for ec in sim.elastic_coordinates(system)}


def _with_laws(path, kind, **kw):
    # the wing with three flap modes on each segment, the modes a step of 0.05 to 1 ms resolves: the energy
    # and momentum of the release are the scheme's (the shipped routes' torsion mode and tip statics, at
    # omega dt up to 24 for 1 ms, keep them to 2e-4 only)
    plain = Path(path).read_text().replace('retained="2" torsion="1" statics="tip"', 'retained="3"')
    spec = io.loads_model(plain, str(path))
    spec.joint_laws.clear()  # no law: locked at zero
    if kind is not None:
        for j in ("fold1", "fold2"):
            spec.joint_laws[j] = io.JointLaw(j, kind, **kw)
    return asm.build_system(spec)


def _energy(res):
    return np.array(res.kinetic) + np.array(res.strain)


def test_released_wing_with_locked_joints_conserves_energy():
    system = _with_laws(MODELS / "folding_wing_level.urdf", None)
    assert [system.model.names[p.joint] for p in system.ports] == ["port_spar1", "port_spar2"]
    res = sim.simulate(
        system, sim.SimulationOptions(dt=1e-3, t_end=0.03, aero=False, initial_coordinates=_modal(system))
    )
    assert res.summary["stopped_because"] == "t_end reached" and res.summary["steps"] == 30
    assert res.summary["components"] == {"spar1": "H2", "spar2": "H2", "spar3": "H2"}
    E = _energy(res)
    assert np.max(res.kinetic) > 0.1 * E.max()  # it really vibrates: strain energy turns into kinetic
    assert np.ptp(E) < 1e-4 * E.max() and res.summary["energy_residual_rel"] < 1e-4
    assert np.abs(np.array(res.joint_torques)).max() > 0  # the locks hold the chain


def test_released_wing_with_free_fold_joints_conserves_energy():
    system = _with_laws(MODELS / "folding_wing_level.urdf", io.JointLawKind.FREE, start_angle=0.3)
    res = sim.simulate(
        system, sim.SimulationOptions(dt=5e-5, t_end=0.005, aero=False, initial_coordinates=_modal(system))
    )
    assert res.summary["stopped_because"] == "t_end reached"
    assert res.summary["joints"] == {"fold1": "free", "fold2": "free"}
    q = np.array(res.q_pin)
    assert np.abs(q - 0.3).max() > 1e-3  # the hinges swing
    assert np.abs(np.array(res.joint_torques)).max() == 0.0 and res.work_actuators[-1] == 0.0
    assert res.summary["energy_residual_rel"] < 1e-4


def test_spring_damper_joints_book_their_work():
    # a stiff spring and a damper at both hinges: the run starts 0.1 rad from rest and decays
    system = _with_laws(MODELS / "folding_wing_level.urdf", io.JointLawKind.SPRING_DAMPER, start_angle=0.1,
                        stiffness=5.0, damping=0.05)  # fmt: skip
    res = sim.simulate(system, sim.SimulationOptions(dt=2e-4, t_end=0.02, aero=False))
    assert res.summary["stopped_because"] == "t_end reached"
    W = np.array(res.work_joints)
    assert W[-1] > 0  # the springs' energy goes into the structure's motion
    # the recorded torque is the spring-damper law k (theta - rest) + c theta_dot, at the first step
    tau = np.array(res.joint_torques)[0]
    assert tau == pytest.approx([5.0 * 0.1, 5.0 * 0.1], rel=1e-12)
    assert res.summary["energy_residual_rel"] < 1e-3


def test_folding_wing_run_writes_its_summary(tmp_path):
    spec = io.load_model(MODELS / "folding_wing_level.urdf")
    system = asm.build_system(spec)
    res = sim.simulate(system, sim.SimulationOptions(dt=5e-3, t_end=0.02), out=str(tmp_path))
    data = json.loads((tmp_path / "summary.json").read_text())
    for key in ("t_end", "steps", "wall_s", "realtime_factor", "max_tip_deflection_m", "energy_residual_rel",
                "joint_torque_peak_Nm", "stopped_because"):  # fmt: skip
        assert key in data
    assert data["stopped_because"] == "t_end reached" and data["steps"] == 4
    assert set(data["joint_torque_peak_Nm"]) == {"fold1", "fold2"}
    assert data["max_tip_deflection_m"] > 0 and data["energy_residual_rel"] < 0.05
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert rows[0].startswith("t,q_fold1,q_fold2") and len(rows) == 6
    q_end = res.q_pin[-1]
    assert q_end[0] == pytest.approx(spec.joint_laws["fold1"].angle(0.02)[0])


def test_a_run_that_cannot_continue_keeps_what_it_computed(tmp_path):
    system = _with_laws(MODELS / "folding_wing_level.urdf", None)
    opts = sim.SimulationOptions(dt=1e-3, t_end=0.01, aero=False, max_iterations=1, initial_coordinates=_modal(system))
    res = sim.simulate(system, opts, out=str(tmp_path))
    assert res.summary["stopped_because"].startswith("structure did not converge at step 1")
    assert json.loads((tmp_path / "summary.json").read_text())["stopped_because"] == res.summary["stopped_because"]
    assert len(res.t) == 1  # the initial state is kept


def test_bad_options_are_clear_errors():
    system = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    with pytest.raises(sim.SimulationError, match="initial coordinates of 'spar2' must be 6 finite route H2"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.01, initial_coordinates={"spar2": np.zeros(36)}))
    with pytest.raises(sim.SimulationError, match="unknown component 'spar9'"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.01, initial_coordinates={"spar9": np.zeros(3)}))
    with pytest.raises(sim.SimulationError, match="must be positive"):
        sim.simulate(asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf")), sim.SimulationOptions(dt=0.0))


@pytest.mark.parametrize("full_order", [False, True], ids=["route H2+H3", "full order"])
def test_suddenly_applied_gravity_doubles_the_static_deflection(full_order):
    # a step load on an undamped, nearly linear cantilever: the peak is twice the static deflection,
    # which beam.solve_static gives independently (and equals q L^4 / (8 EI) to 0.1%)
    spec = io.load_model(MODELS / "cantilever.urdf")
    spec = dataclasses.replace(spec, flight=dataclasses.replace(spec.flight, gravity=np.array([0.0, 0.0, -9.81])))
    system = asm.build_system(spec)
    beam = spec.beams["strip"].model
    static = abs(bm.solve_static(beam, [bm.Gravity((0.0, 0.0, -9.81))]).poses[-1][2, 3])
    EI, q = 70e9 * 5.4e-10, beam.mass[0, 0, 0] * 9.81
    assert static == pytest.approx(q / (8 * EI), rel=2e-3)
    o = sim.SimulationOptions(dt=2e-3, t_end=0.12, aero=False, full_order=full_order, start=sim.StartKind.REST)
    res = sim.simulate(system, o)
    assert res.summary["stopped_because"] == "t_end reached"
    assert res.summary["components"] == {"strip": "full" if full_order else "H2+H3"}
    assert 1.95 < res.summary["max_tip_deflection_m"] / static < 2.1
    assert res.summary["energy_residual_rel"] < 1e-5 and res.work_gravity[-1] > 0
    # started from its static equilibrium (the default where gravity loads the structure) it stays there
    held = sim.simulate(system, dataclasses.replace(o, start=sim.StartKind.AUTO))
    assert held.summary["start"] == "static"
    d = np.array(held.tip_deflection)
    assert d[0] == pytest.approx(static, rel=2e-3) and np.abs(d / d[0] - 1.0).max() < 1e-6


def test_full_order_folding_wing_with_aerodynamics_converges_and_tracks_its_route():
    # 108 nodal unknowns under stiff axial forces: the coupled step's difference Jacobian must lift its
    # columns above the elastic round-off (a fixed 1e-7 step stalled at step 2 before); the full-order
    # wing then follows its H2 route (3 modes per segment) to within the route's truncation
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    runs = {fo: sim.simulate(system, sim.SimulationOptions(t_end=0.05, full_order=fo)) for fo in (False, True)}
    full, route = runs[True], runs[False]
    assert full.summary["stopped_because"] == "t_end reached" and len(full.t) == 11
    assert set(full.summary["components"].values()) == {"full"}
    assert full.summary["coupling_iterations_mean"] < 60  # not an exact Jacobian (108 evaluations) every step
    assert full.tip_deflection[-1] == pytest.approx(route.tip_deflection[-1], rel=0.15)
    assert full.tip_deflection[-1] > 1e-4


def _world_momentum(system, res, i):
    """Total momentum of the aircraft in the world frame at record ``i`` (from Pinocchio's free-flyer rows)."""
    comps = sim.elastic_coordinates(system)
    r, rd = res.x[i], res.x_dot[i]
    xs, xds, off = [], [], 0
    for ec in comps:
        x, xd, _, _ = ec.expand(r[off : off + ec.size], rd[off : off + ec.size])
        xs.append(x), xds.append(xd)
        off += ec.size
    data = system.data()
    q_e, v_e, _, _ = asm.extended_state(system, res.q_pin[i], res.v_pin[i], xs, xds)
    M = asm.system_mass_matrix(system, data, q_e, xs)
    p = M @ np.concatenate([v_e] + [xd.reshape(-1) for xd in xds])
    root = system.model.joints[system.model.getJointId("root_joint")]
    p_root = p[root.idx_v : root.idx_v + 6]  # the momentum in the root's body frame (dual of its body twist)
    oMr = pin.XYZQUATToSE3(q_e[root.idx_q : root.idx_q + 7])
    return oMr.inverse().toActionMatrix().T @ p_root  # w_world = Ad(rMo)^T w_root (eq:pairing)


def test_free_flying_wing_released_in_vacuum_keeps_its_momentum():
    # no aerodynamics, no gravity: the elastic release pushes the fuselage around, the momentum stays zero
    system = _with_laws(MODELS / "folding_wing_free.urdf", None)
    res = sim.simulate(
        system, sim.SimulationOptions(dt=5e-4, t_end=0.01, aero=False, initial_coordinates=_modal(system, 3e-3))
    )
    assert res.summary["stopped_because"] == "t_end reached"
    assert res.summary["joints"]["root_joint"] == "free"
    v = np.array(res.v_pin)
    assert np.abs(v[:, :6]).max() > 1e-3  # the root recoils
    # the scale of the momenta inside the system: the wing's own motion
    level = max(np.abs(asm.system_mass_matrix(system, system.data(), pin.neutral(system.model),
                                              [np.zeros((6, 6))] * 3)[:6, :6]).max() * np.abs(v[:, :6]).max(), 1e-12)  # fmt: skip
    for i in (5, 10, len(res.t) - 1):
        assert np.abs(_world_momentum(system, res, i)).max() < 1e-4 * level  # measured 5e-6
    assert res.summary["energy_residual_rel"] < 1e-3
    # the quaternion stays a unit quaternion (the configuration advances on the group)
    quat = np.array(res.q_pin)[:, 3:7]
    assert np.abs(np.linalg.norm(quat, axis=1) - 1).max() < 1e-12


def test_strain_energy_of_each_component_ignores_the_free_flying_root():
    # root invariance at system level: arbitrary root motion of the free-flying aircraft (and the ports
    # between segments) leaves each component's strain energy a function of its own coordinates
    system = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    comps = sim.elastic_coordinates(system, full_order=True)
    data = system.data()
    rng = np.random.default_rng(7)
    xs = [0.02 * rng.standard_normal((ec.beam.n_nodes - 1, 6)) for ec in comps]
    own = [bm.strain_energy(ec.beam, bm.poses_from_coordinates(ec.beam, np.vstack([np.zeros(6), x])))
           for ec, x in zip(comps, xs)]  # fmt: skip
    assert min(own) > 0
    for _ in range(5):
        q = pin.randomConfiguration(system.tree, -10 * np.ones(system.tree.nq), 10 * np.ones(system.tree.nq))
        v = 10 * rng.standard_normal(system.tree.nv)
        q_e, _, _, _ = asm.extended_state(system, q, v, xs, [np.zeros_like(x) for x in xs])
        B = asm.root_poses(system, data, q_e)
        for k, (ec, x) in enumerate(zip(comps, xs)):
            world = B[k] @ bm.poses_from_coordinates(ec.beam, np.vstack([np.zeros(6), x]))
            assert bm.strain_energy(ec.beam, world) == pytest.approx(own[k], rel=1e-11)


def test_routes_are_kept_between_runs_and_rebuilt_when_unreadable(tmp_path, monkeypatch):
    from pinflex import poly, route_cache, routes
    from pinflex import reduction as rd

    monkeypatch.setenv("PINFLEX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(routes, "_BUILT", {})
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    built = sim.elastic_coordinates(system)
    files = sorted((tmp_path / "routes").glob("*.npz"))
    assert len(files) == 1  # three identical segments share one route
    q = np.array([0.03, -0.02, 0.01, 0.002, -0.001, 0.0005])

    def unbuildable(*args, **kwargs):
        raise AssertionError("the stored route was not used")

    build = rd.reduction_bases
    monkeypatch.setattr(routes, "_BUILT", {})
    monkeypatch.setattr(rd, "reduction_bases", unbuildable)
    loaded = sim.elastic_coordinates(system)  # a later run: read back, not rebuilt
    for a, b in zip(built, loaded):
        assert b.route.model is loaded[0].beam and b.route.name == a.route.name  # identical segments share it
        for part in ("chart", "tangent", "potential"):
            pa, pb = getattr(a.route, part), getattr(b.route, part)
            assert pb.basis is poly.basis(6, pa.basis.degree)  # the shared basis: arithmetic works
            np.testing.assert_array_equal(pb.coeffs, pa.coeffs)
        np.testing.assert_array_equal(b.route.chart(q), a.route.chart(q))
    # a damaged entry is rebuilt and rewritten; an edited beam gets its own entry
    files[0].write_bytes(b"not a route")
    monkeypatch.setattr(routes, "_BUILT", {})
    monkeypatch.setattr(rd, "reduction_bases", build)
    rebuilt = sim.elastic_coordinates(system)
    np.testing.assert_array_equal(rebuilt[0].route.chart.coeffs, built[0].route.chart.coeffs)
    assert route_cache.load_route(next(iter(routes._BUILT)), system.spec.beams["spar1"].model) is not None
    stiffer = io.loads_model(
        (MODELS / "folding_wing_level.urdf").read_text().replace('E="70e9"', 'E="71e9"'), str(MODELS / "stiffer.urdf")
    )
    sim.elastic_coordinates(asm.build_system(stiffer))
    assert len(list((tmp_path / "routes").glob("*.npz"))) == 2
    # PINFLEX_CACHE_DIR="" keeps nothing
    monkeypatch.setenv("PINFLEX_CACHE_DIR", "")
    monkeypatch.setattr(routes, "_BUILT", {})
    assert route_cache.cache_dir() is None
    sim.elastic_coordinates(system)
    assert len(list((tmp_path / "routes").glob("*.npz"))) == 2


def test_batched_strain_energy_gradient_equals_each_beam_and_its_differences():
    from pinflex import lie

    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    comps = sim.elastic_coordinates(system, full_order=True)
    batch = bm.strain_batch([ec.beam for ec in comps], [ec.name for ec in comps])
    rng = np.random.default_rng(8)
    xs = [0.05 * rng.standard_normal((ec.beam.n_nodes - 1, 6)) for ec in comps]
    g, U = bm.strain_gradient(batch, xs)
    off, U_ref = 0, 0.0
    for ec, x in zip(comps, xs):
        xf = np.concatenate([np.zeros((1, 6)), x])
        P = bm.poses_from_coordinates(ec.beam, xf)
        ref = np.einsum("kji,kj->ki", lie.dexp(-xf), bm.internal_force(ec.beam, P))[1:].reshape(-1)
        n = ec.n_nodal
        np.testing.assert_allclose(g[off : off + n], ref, atol=1e-10 * np.abs(ref).max())
        U_ref += bm.strain_energy(ec.beam, P)
        off += n
    assert U == pytest.approx(U_ref, rel=1e-12)
    # against central differences of U in the coordinates of the middle segment
    h = 1e-6
    for i in rng.choice(comps[1].n_nodal, 6, replace=False):
        e = np.zeros(comps[1].n_nodal)
        e[i] = h
        Up = bm.strain_gradient(batch, [xs[0], xs[1] + e.reshape(-1, 6), xs[2]])[1]
        Um = bm.strain_gradient(batch, [xs[0], xs[1] - e.reshape(-1, 6), xs[2]])[1]
        assert (Up - Um) / (2 * h) == pytest.approx(g[comps[0].n_nodal + i], rel=1e-6, abs=1e-6 * np.abs(g).max())
    # an element whose relative rotation leaves the log chart around its (curved) reference is named
    import dataclasses

    d0 = batch.d0.copy()
    d0[comps[0].beam.n_elements + 2, 3:] = [0.0, 0.0, 2.5]  # element 2 of the middle segment, 2.5 rad
    bent = [np.zeros_like(x) for x in xs]
    bent[1][2, 3:] = [0.0, 0.0, 1.0]  # its end node turned by 1 rad more: 3.5 rad wraps to -2.78
    with pytest.raises(bm.ElementChartError, match=r"beam 'spar2', element 2: relative rotation left the log chart"):
        bm.strain_gradient(dataclasses.replace(batch, d0=d0), bent)
    half_turn = [np.zeros_like(x) for x in xs]
    half_turn[2][0, 3:] = [0.0, 0.0, np.pi]  # node 1 of the last segment turned by pi about its neighbour
    with pytest.raises(bm.ElementChartError, match=r"beam 'spar3', element 0: the relative pose has no principal log"):
        bm.strain_gradient(batch, half_turn)


def test_default_run_converges_in_few_evaluations_and_keeps_the_converged_solution():
    """The paper's main job. Evaluating every accepted iterate, the carried Jacobian with each step's
    reduced mass keeps a step near 2.5 evaluations; accepting the first correction where twice the
    measured contraction allows it brings that to about 2.2 with the audits (an audit at 0.535 s finds
    1.2 tolerances and stops the estimation). Both stay on the solution converged to 1e-9."""
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    ref = sim.simulate(system, sim.SimulationOptions(tolerance=1e-9, accept_estimated=False))
    plain = sim.simulate(system, sim.SimulationOptions(accept_estimated=False))
    est = sim.simulate(system, sim.SimulationOptions())
    assert plain.summary["coupling_iterations_mean"] < 2.7 and plain.summary["coupling_steps_estimated"] == 0
    assert est.summary["coupling_iterations_mean"] < 2.4 and est.summary["coupling_steps_estimated"] > 70
    assert est.summary["coupling_steps_audited"] >= est.summary["coupling_steps_estimated"] // 8
    # an audit above the tolerance stops the estimation for the rest of the run (here at 0.535 s: 1.2 of it)
    s = est.summary
    assert (
        s["coupling_residual_audited_max"] <= s["coupling_tolerance"] == 1e-6 or s["coupling_estimation_stopped_at_s"]
    )

    def deviation(res, name):
        a, b = np.array(getattr(res, name)), np.array(getattr(ref, name))
        return np.abs(a - b).max() / np.abs(b).max()

    for res in (plain, est):
        s = res.summary
        assert s["stopped_because"] == "t_end reached" and s["steps"] == 200
        assert s["energy_residual_rel"] < 1e-4
        assert s["max_tip_deflection_m"] == pytest.approx(ref.summary["max_tip_deflection_m"], rel=1e-6)
        assert deviation(res, "x") < 3e-6  # measured: 1.4e-7 evaluated, 2.2e-7 on the estimate
        assert deviation(res, "joint_torques") < 1e-5  # 1.1e-6 and 2.6e-6
        assert deviation(res, "aero_force") < 1e-5  # 9.6e-7 and 7.3e-6
        assert abs(s["energy_residual_rel"] - ref.summary["energy_residual_rel"]) < 3e-7
    # the free-flying wing: the root's six coordinates among the unknowns
    free = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    ref = sim.simulate(free, sim.SimulationOptions(t_end=0.3, tolerance=1e-10, accept_estimated=False))
    est = sim.simulate(free, sim.SimulationOptions(t_end=0.3))
    assert est.summary["coupling_steps_estimated"] > 30 and est.summary["stopped_because"] == "t_end reached"
    # its routes' stiff torsion mode and tip statics (omega dt up to 120) carry the tolerance's noise: ten
    # times the three flap modes' (2.6e-7, 5.4e-9, 3.5e-6, 9.9e-6)
    assert deviation(est, "x") < 5e-6 and deviation(est, "q_pin") < 1e-7  # 1.8e-6 and 1.4e-8
    assert deviation(est, "joint_torques") < 1e-4 and deviation(est, "aero_force") < 2e-4  # 3.4e-5, 5.9e-5


def test_expanded_route_state_equals_the_route_polynomials():
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    comps = sim.elastic_coordinates(system)
    rng = np.random.default_rng(21)
    rs = [0.02 * rng.standard_normal(ec.size) for ec in comps]
    rds = [rng.standard_normal(ec.size) for ec in comps]
    rds[1][:] = 0.0  # a component at rest: no curvature term
    out = sim.expand_all(comps, rs, rds)
    for ec, r, rd, (x, xd, J, c) in zip(comps, rs, rds, out):
        m = ec.size  # the compiled tables keep the monomials through the H2 chart's degree, of a basis through 6
        assert ec.tables.chart.shape[1] == (m + 1) * (m + 2) // 2 < ec.route.chart.basis.size
        np.testing.assert_allclose(x.reshape(-1), ec.route.chart(r), rtol=0, atol=1e-15 * max(1.0, np.abs(x).max()))
        np.testing.assert_allclose(J, ec.route.tangent(r), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(xd.reshape(-1), ec.route.tangent(r) @ rd, rtol=1e-14, atol=1e-14)
        e = 1e-4  # the tangent is at most quadratic: the central difference is exact up to round-off
        fd = (ec.route.tangent(r + e * rd) - ec.route.tangent(r - e * rd)) @ rd / (2 * e)
        np.testing.assert_allclose(c, fd, rtol=0, atol=1e-9 * max(1.0, np.abs(fd).max()))
    assert np.all(out[1][3] == 0)
    for (x, xd, J, _), (x2, xd2, J2, c2) in zip(out, sim.expand_all(comps, rs, rds, curvature=False)):
        assert c2 is None  # the same maps from the points alone (other matrix shapes: round-off apart)
        for a, b in ((x, x2), (xd, xd2), (J, J2)):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-15 * max(1.0, np.abs(a).max()))


def test_a_run_calls_the_kernels_loaded_with_their_modules_with_their_own_types():
    # the kernels load with their modules (pinflex.kernels.kernel): a run that called one with other array types
    # would compile or load a second specialization on its first step
    from pinflex import lie

    for name in ("folding_wing_level.urdf", "folding_wing_free.urdf"):
        sim.simulate(asm.build_system(io.load_model(MODELS / name)), sim.SimulationOptions(t_end=0.03))
    names = {k.py_func.__name__ for k, _ in lie.LOADED_KERNELS}
    assert {
        "section_kernel_parallel",
        "_section_terms",
        "segment_velocity_kernel",
        "rows_velocity_kernel",
        "_pressure_kernel",
        "strain_kernel",
    } <= names
    for kernel, signature in lie.LOADED_KERNELS:
        assert kernel.signatures == [signature], kernel.py_func.__name__


def test_blas_runs_single_threaded_inside_a_run_only():
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    before, seen = blas_threads(), []
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    for _ in range(2):  # the second run reuses the process's controller
        sim.simulate(system, sim.SimulationOptions(t_end=0.01), observer=lambda snap: seen.append(blas_threads()))
        assert blas_threads() == before
    assert seen and all(s == [1] * len(before) for s in seen)


def test_full_order_runs_at_incidence_with_the_air_in_its_step_jacobian():
    # the locked folding wing with the air at 0.5 degrees: at full order a segment's light torsion takes
    # most of its inertia from the air (rho pi b^4 / 8 = 2.4e-4 kg m against the spar's 5.5e-5), so a
    # step Jacobian of the structure alone overshoots it about five times and the step stalled ("structure
    # did not converge" at step 38 before); the carried air part of the exact Jacobian fixes that
    spec = io.load_model(MODELS / "folding_wing_level.urdf")
    spec.joint_laws.clear()  # locked at zero
    alpha = np.deg2rad(0.5)
    speed = float(np.linalg.norm(spec.flight.velocity))
    flight = dataclasses.replace(spec.flight, velocity=speed * np.array([np.cos(alpha), 0.0, np.sin(alpha)]))
    spec = dataclasses.replace(spec, flight=flight)
    system = asm.build_system(spec)
    rest = sim.StartKind.REST  # the impulsive start, where the step failed
    runs = {fo: sim.simulate(system, sim.SimulationOptions(t_end=0.5, full_order=fo, start=rest)) for fo in (0, 1)}
    full, route = runs[True], runs[False]
    assert full.summary["stopped_because"] == "t_end reached" and len(full.t) == 101
    assert full.summary["energy_residual_rel"] < 1e-4
    assert full.summary["coupling_iterations_mean"] < 15  # the exact Jacobian (108 evaluations) formed once
    # the tip creeps up (the plunge is overdamped by the air: rho U a c / 2 = 23 N s/m^2 against a
    # critical 2 m omega = 6.5); the H2 route with three flap modes per segment runs 12% high (three
    # modes carry 87% of a segment's tip-rotation compliance under the outboard segments' moment)
    assert 5e-3 < full.tip_deflection[-1] < 0.1
    assert full.tip_deflection[-1] == pytest.approx(route.tip_deflection[-1], rel=0.15)
    # the lift lies between zero and the rigid wing's steady lift at 0.5 degrees (the upward plunge lowers
    # the incidence); the steady lift of the flat wing is the lifting-surface value verified in test_aero
    from pinflex.aero import uvlm as uv

    model = sim.build_model(system, sim.SimulationOptions(t_end=0.5))
    ext = sim.initial_state(model).extended  # the undeformed wing, straight
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    steady = uv.solve_steady(model.lattice, model.flight, sim.surface_states(model, ext, kin, t=0.0))
    lift_dir = np.array([-np.sin(alpha), 0.0, np.cos(alpha)])
    lift_steady = float(np.asarray(steady.total_force) @ lift_dir)
    lift_end = float(np.asarray(full.aero_force[-1]) @ lift_dir)
    assert lift_steady > 0 and 0.3 * lift_steady < lift_end < lift_steady


def _flying(alpha_deg: float, gravity: float = 9.81, laws: bool = False):
    """The folding wing locked straight (or with its file's laws), the air at ``alpha_deg``, gravity on."""
    spec = io.load_model(MODELS / "folding_wing_level.urdf")
    if not laws:
        spec.joint_laws.clear()
    a = np.deg2rad(alpha_deg)
    speed = float(np.linalg.norm(spec.flight.velocity))
    flight = dataclasses.replace(
        spec.flight, velocity=speed * np.array([np.cos(a), 0.0, np.sin(a)]), gravity=np.array([0.0, 0.0, -gravity])
    )
    return asm.build_system(dataclasses.replace(spec, flight=flight))


def test_a_run_started_from_its_static_equilibrium_stays_there():
    # the locked wing at 5 degrees with gravity: started static it flies steadily from t = 0 (the
    # structure at its aeroelastic equilibrium, the lattice in its discrete steady state with the
    # run's truncated wake); started at rest it is an impulsive start that sets the wing swinging
    system = _flying(5.0)
    static = sim.simulate(system, sim.SimulationOptions(t_end=0.2))
    assert static.summary["start"] == "static" and static.summary["static_iterations"] > 0
    rest = sim.simulate(system, sim.SimulationOptions(t_end=0.2, start=sim.StartKind.REST))
    assert rest.summary["start"] == "rest" and rest.tip_deflection[0] == 0.0
    d = np.array(static.tip_deflection)
    assert d[0] > 0.05 and (d.max() - d.min()) / d[0] < 2e-3  # measured 6e-4 (the wake truncated at 20 chords)
    lift = np.array(static.aero_force)[:, 2]
    assert lift[0] > 10.0 and np.abs(lift - lift[0]).max() / lift[0] < 2e-3
    assert static.summary["coupling_iterations_mean"] < 2.5 < rest.summary["coupling_iterations_mean"]
    # at t = 0 the loads are the steady loads of the equilibrium: the static solve's own lift (one 1 km
    # wake row against the run's 20 chords) within 1%
    eq = static_equilibrium(system)
    assert eq.summary()["lift_N"] == pytest.approx(lift[0], rel=1e-2)
    each = [np.linalg.norm(v) for v in eq.summary()["tip_displacement_m"].values()]
    assert d[0] == pytest.approx(max(each), rel=1e-2)  # the largest elastic tip displacement of a segment
    # the impulsive start: the tip falls and rises through the static deflection
    assert abs(rest.tip_deflection[-1] - d[0]) > 0.05 * d[0]


def test_the_start_is_static_only_where_something_loads_the_structure():
    level = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))  # zero incidence, no gravity
    model = sim.build_model(level, sim.SimulationOptions(t_end=0.01))
    assert sim.initial_state(model).start == "rest"
    assert sim.initial_state(sim.build_model(_flying(0.0), sim.SimulationOptions(t_end=0.01))).start == "static"
    free = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    assert sim.initial_state(sim.build_model(free, sim.SimulationOptions(t_end=0.01))).start == "rest"
    with pytest.raises(sim.SimulationError, match="needs a fixed root"):
        sim.initial_state(sim.build_model(free, sim.SimulationOptions(t_end=0.01, start=sim.StartKind.STATIC)))
    given = sim.SimulationOptions(t_end=0.01, initial_coordinates={"spar1": 1e-3 * np.eye(6)[0]})
    assert sim.initial_state(sim.build_model(_flying(5.0), given)).start == "rest"


@pytest.mark.parametrize("name", ["folding_wing_level", "folding_wing_free", "hale_wing"])
def test_the_other_models_routes_follow_full_order_within_one_percent_over_a_second(name):
    # the main job's route on the paper's zero-incidence wing and on its free-flying version: with three
    # flap modes alone they stayed 10 to 16% (level) and 16 to 23% (free) from full order; measured now
    # 0.10% / 0.33% / 0.33% (level: wing tip z, hinge torques, air force) and 0.37% / 0.39% / 0.51% (free);
    # the HALE wing from its static start (384 wake rows, 1.5 spans): 0.033% on the tip, 0.055% on the air
    # force (7.2% on the tip before its full-order start renewed the static tangent)
    system = asm.build_system(io.load_model(MODELS / f"{name}.urdf"))
    runs = {fo: sim.simulate(system, sim.SimulationOptions(full_order=fo, t_end=1.0)) for fo in (False, True)}
    route, full = runs[False], runs[True]
    for res in (route, full):
        assert res.summary["stopped_because"] == "t_end reached"

    def rel(name, col=None):
        a, b = np.array(getattr(route, name)), np.array(getattr(full, name))
        a, b = (a, b) if col is None else (a[:, col], b[:, col])
        return float(np.abs(a - b).max() / np.abs(b).max())

    assert rel("wing_tip_displacement", 2) < 0.01
    if np.array(full.joint_torques).size:  # the HALE wing has no joint
        assert rel("joint_torques") < 0.01
    assert rel("aero_force") < 0.01
    assert rel("tip_deflection") < 0.01


def test_the_default_route_follows_full_order_within_one_percent_over_the_whole_run():
    # the main job (5 degrees, gravity, folding 0 -> 60 degrees from the static start): its route (two
    # flap modes, the first torsion mode and the tip statics in flap and torsion, H2) against every nodal
    # coordinate; with three flap modes alone the route stays 7% low on the static wing tip (the tip statics
    # carry the outboard segments' loads)
    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    runs = {fo: sim.simulate(system, sim.SimulationOptions(full_order=fo)) for fo in (False, True)}
    route, full = runs[False], runs[True]
    for res in (route, full):
        assert res.summary["stopped_because"] == "t_end reached" and res.summary["start"] == "static"
    # the route's torsion mode and tip statics are predicted as alternating (pinflex.sim.solver._predictor):
    # 4.9 evaluations a step with the quadratic predictor alone, 2.5 measured
    assert route.summary["coupling_iterations_mean"] < 2.8

    def rel(name, col=None):
        a, b = np.array(getattr(route, name)), np.array(getattr(full, name))
        a, b = (a, b) if col is None else (a[:, col], b[:, col])
        return float(np.abs(a - b).max() / np.abs(b).max())

    assert rel("wing_tip_displacement", 2) < 0.01  # measured 0.0051
    assert rel("joint_torques") < 0.01  # 0.0040
    assert rel("aero_force") < 0.01
    assert rel("tip_deflection") < 0.01
    # and the statics at fold angles 0 and 60 degrees (lift, hinge moments, wing tip, root bending)
    for angle in (0.0, 60.0):
        held = {"fold1": np.deg2rad(angle), "fold2": np.deg2rad(angle)}
        s = [static_equilibrium(system, StaticOptions(full_order=fo, angles=held)).summary() for fo in (0, 1)]
        assert s[0]["lift_N"] == pytest.approx(s[1]["lift_N"], rel=0.01)
        assert s[0]["root_bending_moment_Nm"] == pytest.approx(s[1]["root_bending_moment_Nm"], rel=0.01)
        for j in ("fold1", "fold2"):
            scale = abs(s[1]["hinge_moments_Nm"]["fold1"]) + abs(s[1]["hinge_moments_Nm"]["fold2"])
            assert abs(s[0]["hinge_moments_Nm"][j] - s[1]["hinge_moments_Nm"][j]) < 0.02 * scale
        assert s[0]["wing_tip_displacement_m"][2] == pytest.approx(
            s[1]["wing_tip_displacement_m"][2], rel=0.01, abs=1e-4
        )


def test_a_short_run_whose_wake_is_far_from_the_static_one_still_starts_static():
    # the HALE wing at full order for 0.02 s: four wake rows (0.5 m) against the static solve's 1 km row;
    # Newton on the run's own equations from the static state then overshoots (it drove the lattice
    # through the symmetry plane before), so each correction is kept only where it lowers the residual
    system = asm.build_system(io.load_model(MODELS / "hale_wing.urdf"))
    res = sim.simulate(system, sim.SimulationOptions(t_end=0.02, full_order=True, wake_rows=4))
    assert res.summary["start"] == "static" and res.summary["stopped_because"] == "t_end reached"
    assert res.tip_deflection[0] > 0.1  # the flying static shape, not the undeformed one


def test_a_full_order_start_renews_its_tangent_and_starts_in_the_runs_own_equilibrium():
    # the HALE wing on 20 chords of wake (160 rows, 0.6 spans): its lift is 1% below the static solve's
    # and, lift and weight nearly cancelling, its tip 7% lower (0.4635 against 0.4992 m). The chord
    # iteration on the static tangent stalled there at full order (the stiff axial rows curve across the
    # correction) and the run started from the static state, drifting 2.5% over 1 s; with the tangent
    # renewed, full order starts within 0.05% of the route, which is independent of those rows
    system = asm.build_system(io.load_model(MODELS / "hale_wing.urdf"))
    opts = {fo: sim.SimulationOptions(t_end=0.02, full_order=fo, wake_rows=160) for fo in (False, True)}
    route, full = (sim.simulate(system, opts[fo]) for fo in (False, True))
    tip = {k: np.array(r.wing_tip_displacement)[:, 2] for k, r in (("route", route), ("full", full))}
    assert tip["full"][0] == pytest.approx(tip["route"][0], rel=1e-3)
    assert tip["full"][0] < 0.97 * static_equilibrium(system).summary()["wing_tip_displacement_m"][2]
    assert np.ptp(tip["full"]) < 1e-5 * tip["full"][0]  # at rest in its own equilibrium (measured 1e-9)


def test_the_default_wake_is_the_longer_of_twenty_chords_and_one_and_a_half_spans():
    # the folding wing: 20 chords of 0.3 m (6 m) against 1.5 x 3.6 m (its 1.8 m half and the mirror), in
    # rows of U dt = 0.1 m; the HALE wing: 1.5 x 32 m against 20 m, rows of 0.125 m; a run from rest keeps
    # the same truncation (it sheds one row a step and reaches it only on a long run)
    for name, rows in (("folding_wing", 60), ("hale_wing", 384)):
        system = asm.build_system(io.load_model(MODELS / f"{name}.urdf"))
        for t_end in (0.02, 1.0):
            assert sim.build_model(system, sim.SimulationOptions(t_end=t_end)).wake_rows == rows
        assert sim.build_model(system, sim.SimulationOptions(dt=0.0025)).wake_rows == 2 * rows


def test_the_wake_is_measured_in_mean_aerodynamic_chords_of_all_the_surfaces():
    from types import SimpleNamespace as NS

    from pinflex.sim.model import mean_aerodynamic_chord

    # a trapezoid of taper lam: (2/3) c0 (1 + lam + lam^2) / (1 + lam), the textbook closed form
    c0, lam = 0.4, 0.25
    mac = mean_aerodynamic_chord([NS(y=(0.0, 0.7, 1.5), chord=(c0, c0 * (1 - 0.7 / 1.5 * (1 - lam)), c0 * lam))])
    assert mac == pytest.approx(2 / 3 * c0 * (1 + lam + lam**2) / (1 + lam), rel=1e-12)
    assert mean_aerodynamic_chord([NS(y=(0.0, 0.6), chord=(0.3, 0.3))] * 3) == 0.3  # exactly
    # the aircraft: wings of 0.3 m (3.6 m of span), a fuselage of 1.2 m (0.14 m), a tail of 0.2 m (0.6 m)
    expected = (3.6 * 0.3**2 + 0.14 * 1.2**2 + 0.6 * 0.2**2) / (3.6 * 0.3 + 0.14 * 1.2 + 0.6 * 0.2)
    spec = io.load_model(MODELS / "folding_aircraft.urdf")
    assert mean_aerodynamic_chord([s.attachment.planform for s in spec.surfaces.values()]) == pytest.approx(expected)
    system = asm.build_system(spec)  # 20 of them, 8.0 m, beat 1.5 spans across (1.5 x 3.74 m), rows of 0.1 m
    assert sim.build_model(system, sim.SimulationOptions(t_end=0.01)).wake_rows == math.ceil(20 * expected / 0.1)
