"""pinflex.aero: Biot-Savart kernels, the vortex lattice, steady VLM and UVLM (issue 6)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pinflex import attachment as at
from pinflex import beam as bm
from pinflex.aero import biot_savart as bs
from pinflex.aero import lattice as la
from pinflex.aero import uvlm as uv
from pinflex.planform import Planform, Spacing

SEC = bm.Section.from_properties(E=70e9, G=26e9, A=2e-3, Iy=4e-7, Iz=6e-6, J=1e-6, rho=2700.0)


def rectangular(AR, nu, nv, patches=1, spacing=(Spacing.UNIFORM, Spacing.COSINE)):
    b = float(AR)
    pf = Planform("rect", y=tuple(np.linspace(-b / 2, b / 2, patches + 1)), chord=(1.0,) * (patches + 1), x_ref=0.25)
    att = at.attach(pf, at.wing_beam(pf, SEC, 2), panels=(nu, nv), spacing=spacing)
    return la.build_lattice(att)


def lift_coefficient(loads, alpha, b):
    return loads.total_force @ np.array([-np.sin(alpha), 0.0, np.cos(alpha)]) / (0.5 * 100.0 * b)


def test_segment_kernel_against_closed_forms():
    # finite segment on the perpendicular bisector: |u| = Gamma / (4 pi h) 2 sin(theta)
    h, L = 0.3, 2.0
    u = bs.segment_velocity([[0.0, 0.0, h]], [[0.0, -L / 2, 0.0]], [[0.0, L / 2, 0.0]], [2.5], core=1e-9)
    expected = 2.5 / (4 * np.pi * h) * 2 * (L / 2) / np.hypot(h, L / 2)
    np.testing.assert_allclose(u[0], [expected, 0.0, 0.0], rtol=1e-13)  # right-hand rule about +y at +z: +x
    # square ring of side a at its centre: 2 sqrt(2) Gamma / (pi a), along the right-hand normal
    a = 0.7
    c = np.array([[0, 0, 0], [a, 0, 0], [a, a, 0], [0, a, 0]], dtype=float)
    u = bs.segment_velocity([[a / 2, a / 2, 0.0]], c, np.roll(c, -1, axis=0), np.ones(4), core=1e-9)
    np.testing.assert_allclose(u[0], [0.0, 0.0, 2 * np.sqrt(2) / (np.pi * a)], rtol=1e-13)
    # on the segment's line and at its end points: no velocity, no NaN (finite core)
    u = bs.segment_velocity(
        [[0.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 3.0, 0.0]], [[0.0, -1.0, 0.0]], [[0.0, 1.0, 0.0]], [1.0], 1e-6
    )
    assert np.all(np.isfinite(u)) and np.abs(u).max() == 0.0
    # inside the core the velocity falls linearly: Rankine-like
    d = 1e-4
    u = bs.segment_velocity([[0.0, 0.0, d / 10]], [[0.0, -1e3, 0.0]], [[0.0, 1e3, 0.0]], [1.0], core=d)
    assert u[0, 0] == pytest.approx((d / 10) / (2 * np.pi * (d**2 + (d / 10) ** 2)), rel=1e-9)
    with pytest.raises(ValueError, match=r"points\[0\] is not finite"):
        bs.segment_velocity([[np.nan, 0.0, 0.0]], c, c, np.ones(4), 1e-6)


def test_normalwash_matrix_is_the_ring_velocity_dotted_with_the_normal():
    rng = np.random.default_rng(0)
    rings = rng.standard_normal((5, 4, 3))
    nodes = rings.reshape(-1, 3)
    idx = np.arange(20).reshape(5, 4)
    segs, owner, sign = la.ring_segments(idx, 20)
    x, n = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
    A = bs.segment_normalwash_matrix(x, n, nodes[segs[:, 0]], nodes[segs[:, 1]], owner, sign, 5, 1e-9)
    for r in range(5):
        u = bs.segment_velocity(x, rings[r], np.roll(rings[r], -1, axis=0), np.ones(4), 1e-9)
        np.testing.assert_allclose(A[:, r], np.einsum("ij,ij->i", u, n), rtol=1e-12, atol=1e-14)


def test_rows_kernel_is_the_segment_sum_of_a_structured_wake():
    # two strips of trailing-edge segments (a gap between nodes 3 and 4, ends not in node order) on
    # five rows: the rows kernel equals the sum over the same segments of the segment kernel
    rng = np.random.default_rng(4)
    R, N = 5, 8
    rows, span = np.meshgrid(0.3 * np.arange(R), np.linspace(0.0, 2.0, N), indexing="ij")
    W = np.stack([rows, span, np.zeros_like(rows)], axis=-1) + 0.05 * rng.standard_normal((R, N, 3))
    ends = np.array([[0, 1], [1, 2], [3, 2], [4, 5], [5, 6], [6, 7]])
    sg, cg = rng.standard_normal((R, len(ends))), rng.standard_normal((R - 1, N))
    x = np.concatenate([rng.standard_normal((9, 3)), W[2, 5][None], W[0, 0][None]])  # two points on nodes
    a = np.concatenate([W[:, ends[:, 0]].reshape(-1, 3), W[:-1].reshape(-1, 3)])
    b = np.concatenate([W[:, ends[:, 1]].reshape(-1, 3), W[1:].reshape(-1, 3)])
    g = np.concatenate([sg.reshape(-1), cg.reshape(-1)])
    ref = bs.segment_velocity(x, a, b, g, 1e-3)
    u = bs.rows_velocity(x, W, sg, cg, ends, 1e-3)
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, ref, rtol=1e-12, atol=1e-13 * np.abs(ref).max())
    # one target per thread block and more blocks than targets: the same sums
    np.testing.assert_allclose(bs.rows_velocity(x[:1], W, sg, cg, ends, 1e-3), ref[:1], rtol=1e-12, atol=1e-14)
    assert bs.rows_velocity(np.zeros((0, 3)), W, sg, cg, ends, 1e-3).shape == (0, 3)
    with pytest.raises(ValueError, match=r"span_gamma \(5, 6\) and chord_gamma \(4, 8\)"):
        bs.rows_velocity(x, W, sg[:, :-1], cg, ends, 1e-3)
    with pytest.raises(ValueError, match="span_ends index 8 is outside 0..7"):
        bs.rows_velocity(x, W, sg, cg, ends + 1, 1e-3)
    bad = W.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"nodes \(flat index 10\) is not finite"):
        bs.rows_velocity(x, bad, sg, cg, ends, 1e-3)
    # the UVLM's wake velocity (rows kernel) equals the sum over its wake segments
    lat = rectangular(4, 2, 4)
    res = uv.simulate_uvlm(lat, uv.FlightCondition(), lambda t: [uv.SurfaceState()], 6, uv.UVLMOptions(dt=0.05))
    pts = uv.lattice_geometry(lat).X_P
    ref = bs.segment_velocity(pts, *uv.wake_segments(lat, res.wake), lat.core)
    np.testing.assert_allclose(uv._wake_velocity(lat, res.wake, pts), ref, rtol=1e-12, atol=1e-15)


def test_lattice_topology_merges_patches_and_finds_the_trailing_edge():
    one, two = (
        rectangular(6, 4, 12, patches=1, spacing=(Spacing.UNIFORM, Spacing.UNIFORM)),
        rectangular(6, 4, 6, patches=2, spacing=(Spacing.UNIFORM, Spacing.UNIFORM)),
    )
    assert one.n_rings == two.n_rings == 48
    assert one.n_nodes == two.n_nodes == 5 * 13  # the shared station's nodes are one node
    assert len(one.segments) == len(two.segments)
    assert np.sum(two.owner[:, 1] >= 0) == np.sum(one.owner[:, 1] >= 0)  # interior segments have two rings
    shared = two.owner[:, 1] >= 0
    assert np.all(two.sign[shared, 0] == -two.sign[shared, 1])
    assert len(two.te_rings) == 12 and np.all(two.ring_row[two.te_rings] == 3)
    assert np.sum(two.rootward < 0) == 4 and np.sum(two.upstream < 0) == 12  # tip column and leading row


def test_steady_lift_slope_converged_and_against_the_reference():
    # linear lifting-surface value for AR 8 (Richardson-extrapolated VLM of pinflex.verify.aero): 4.586
    a = np.deg2rad(2.0)
    lat = rectangular(8, 8, 32)
    flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
    loads = uv.solve_steady(lat, flight)
    CL = lift_coefficient(loads, a, 8.0)
    assert CL / np.sin(a) == pytest.approx(4.586, rel=0.005)  # the complete force (suction included)
    fine = lift_coefficient(uv.solve_steady(rectangular(8, 16, 64), flight), a, 8.0)
    assert abs(fine - CL) < 1e-3 * CL  # converged with paneling
    g = loads.gamma.reshape(8, 32)
    np.testing.assert_allclose(g, g[:, ::-1], rtol=1e-9, atol=1e-12)  # symmetric span loading
    assert np.all(g > 0)  # ring strength = phi_upper - phi_lower > 0 for lift


def test_impulsive_start_approaches_the_steady_lift():
    a = np.deg2rad(5.0)
    lat = rectangular(8, 4, 16, spacing=(Spacing.UNIFORM, Spacing.UNIFORM))
    flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
    res = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], 80, uv.UVLMOptions(dt=1.0 / 40))
    CL = res.force @ np.array([-np.sin(a), 0.0, np.cos(a)]) / (0.5 * 100.0 * 8.0)
    steady = lift_coefficient(uv.solve_steady(lat, flight), a, 8.0)
    assert CL[0] > 1.5 * steady  # the added-mass spike of the impulsive start
    assert np.all(np.diff(CL[2:]) > 0)  # then the wake's growth lifts it monotonically (Wagner)
    assert 0.7 * steady < CL[2] < 0.85 * steady and abs(CL[-1] - steady) < 0.01 * steady


def test_bad_aerodynamic_input_is_a_clear_error():
    lat = rectangular(4, 2, 4)
    with pytest.raises(uv.AeroError, match="density must be positive"):
        uv.FlightCondition(density=0.0)
    with pytest.raises(uv.AeroError, match="non-zero free stream"):
        uv.solve_steady(lat, uv.FlightCondition(velocity=(0.0, 0.0, 0.0)))
    with pytest.raises(uv.AeroError, match="one SurfaceState per surface"):
        uv.solve_steady(lat, uv.FlightCondition(), [uv.SurfaceState(), uv.SurfaceState()])
    with pytest.raises(la.LatticeError, match="collocation"):
        la.build_lattice(lat.surfaces, la.LatticeOptions(collocation=1.5))


def test_two_surfaces_sharing_an_edge_form_one_lattice():
    # a folding-wing-like pair: inboard and outboard segments on their own beams, meeting at y = 2
    inner = Planform("inner", y=(0.0, 2.0), chord=(1.0, 1.0))
    outer = Planform("outer", y=(2.0, 4.0), chord=(1.0, 1.0), origin=(0.0, 2.0, 0.0))
    sp = (Spacing.UNIFORM, Spacing.UNIFORM)
    a1 = at.attach(inner, at.wing_beam(inner, SEC, 2), panels=(4, 6), spacing=sp)
    a2 = at.attach(outer, at.wing_beam(outer, SEC, 2), panels=(4, 6), spacing=sp)
    lat = la.build_lattice([a1, a2])
    single = rectangular(4, 4, 12, spacing=sp)
    assert lat.n_rings == 48 and lat.n_nodes == single.n_nodes  # the hinge-line nodes are shared
    assert np.sum(lat.rootward < 0) == 4  # only the root column has no rootward neighbour
    a = np.deg2rad(3.0)
    flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
    # the same sheet as one 4 m wing: identical circulation (the wings differ only in how they are split)
    pf = Planform("whole", y=(0.0, 4.0), chord=(1.0, 1.0))
    whole = la.build_lattice(at.attach(pf, at.wing_beam(pf, SEC, 2), panels=(4, 12), spacing=sp))
    F_whole = uv.solve_steady(whole, flight).total_force
    # the side force is zero by symmetry about y = 2: a sum of in-plane spanwise panel forces cancelling to round-off
    np.testing.assert_allclose(
        uv.solve_steady(lat, flight, [uv.SurfaceState(), uv.SurfaceState()]).total_force,
        F_whole,
        rtol=1e-10,
        atol=1e-12 * np.abs(F_whole).max(),
    )


def test_free_wake_and_restart():
    a = np.deg2rad(5.0)
    lat = rectangular(8, 4, 16, spacing=(Spacing.UNIFORM, Spacing.UNIFORM))
    flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
    still = lambda t: [uv.SurfaceState()]  # noqa: E731
    opts = uv.UVLMOptions(dt=1.0 / 40, wake=uv.WakeModel.FREE)
    free = uv.simulate_uvlm(lat, flight, still, 40, opts)
    prescribed = uv.simulate_uvlm(lat, flight, still, 40, uv.UVLMOptions(dt=1.0 / 40))
    assert np.all(np.isfinite(free.wake.nodes))
    rel = np.abs(free.force[-1] - prescribed.force[-1]).max() / np.abs(prescribed.force[-1]).max()
    assert 1e-6 < rel < 0.02  # the free wake rolls up: a small, nonzero change of the lift
    assert np.abs(free.wake.nodes[-1, :, 2] - prescribed.wake.nodes[-1, :, 2]).max() > 1e-3  # tips roll up
    # a restart continues the run exactly
    first = uv.simulate_uvlm(lat, flight, still, 20, opts)
    rest = uv.simulate_uvlm(lat, flight, lambda t: still(t + 0.5), 20, opts, restart=(first.wake, first.gamma[-1]))
    np.testing.assert_allclose(rest.gamma[-1], free.gamma[-1], rtol=1e-6, atol=1e-12)


def test_one_step_restarts_continue_an_unsteady_run_exactly():
    """A coupled run advances the UVLM one step at a time from restarts: with the circulation before,
    each restart continues the second-order dGamma/dt, so the chained run is the uninterrupted one."""
    lat = rectangular(6, 2, 6)
    flight = uv.FlightCondition(velocity=(10.0, 0.0, 0.0), density=1.2)
    h, w = 0.05, 20.0

    def plunge(t):
        B = np.eye(4)
        B[2, 3] = h * np.sin(w * t)
        return [uv.SurfaceState(B=B, V_B=np.array([0.0, 0.0, h * w * np.cos(w * t), 0.0, 0.0, 0.0]))]

    opts = uv.UVLMOptions(dt=0.01)
    whole = uv.simulate_uvlm(lat, flight, plunge, 12, opts, keep_loads=True)
    for with_history in (True, False):
        run = uv.simulate_uvlm(lat, flight, plunge, 1, opts)
        gammas, forces = [run.gamma[-1]], [run.force[-1]]
        for n in range(1, 12):
            restart = (run.wake, gammas[-1]) + ((gammas[-2],) if with_history and n >= 2 else ())
            run = uv.simulate_uvlm(lat, flight, lambda t, n=n: plunge(t + n * opts.dt), 1, opts, restart=restart)
            gammas.append(run.gamma[-1])
            forces.append(run.force[-1])
        np.testing.assert_allclose(np.array(gammas), whole.gamma, rtol=1e-12, atol=1e-14)
        err = np.abs(np.array(forces) - whole.force).max() / np.abs(whole.force).max()
        if with_history:
            assert err < 1e-12
        else:  # without it every step falls back to the first-order rate: the loads differ
            assert err > 1e-3
    with pytest.raises(uv.AeroError, match="restart"):
        uv.simulate_uvlm(lat, flight, plunge, 1, opts, restart=(run.wake,))


def test_power_identity_and_pullback_on_a_moving_deforming_wing():
    from pinflex.verify.aero import _power_identity

    assert _power_identity(lambda m: None) < 1e-12


def test_degenerate_input_is_a_clear_error():
    lat = rectangular(4, 2, 4)
    x = np.zeros((lat.surfaces[0].beam.n_nodes, 6))
    x[1, 0] = np.inf
    with pytest.raises(at.AttachmentError, match="not finite"):
        uv.solve_steady(lat, uv.FlightCondition(), [uv.SurfaceState(x=x)])
    with pytest.raises(uv.AeroError, match="velocity must be 3 finite numbers"):
        uv.FlightCondition(velocity=(np.nan, 0.0, 0.0))
    with pytest.raises(uv.AeroError, match="dt > 0"):
        uv.simulate_uvlm(lat, uv.FlightCondition(), lambda t: [uv.SurfaceState()], 3, uv.UVLMOptions(dt=0.0))
    with pytest.raises(la.LatticeError, match="te_offset"):
        la.build_lattice(lat.surfaces, la.LatticeOptions(te_offset=2.0))
    # a wake passing through an operator site is regularized by the finite core, not a NaN
    u = bs.segment_velocity([[0.0, 0.0, 0.0]], [[-1.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [1.0], lat.core)
    assert np.all(np.isfinite(u))


def test_verify_aero_study_meets_the_issue_gates():
    from pinflex.verify.aero import run_aero_study

    data = run_aero_study()
    for row in data["steady"]:
        assert abs(row["rel_error_vs_reference"]) < 0.01
        conv = [c["CL"] for c in row["convergence"]]
        assert abs(conv[-1] - conv[-2]) < 2e-3 * conv[-1]  # converged with paneling
    assert data["wagner"]["max_abs_error_s_ge_2"] < 0.02
    for r in data["theodorsen"]:
        assert abs(r["amplitude_ratio"] - 1) < 0.03 and abs(r["phase_error_deg"]) < 3.0
    assert data["kussner"]["max_abs_error_s_ge_2"] < 0.02
    for r in data["sears"]:
        assert abs(r["amplitude_ratio"] - 1) < 0.03 and abs(r["phase_error_deg"]) < 3.0
    assert [r["k"] for r in data["sears"]] == [0.1, 0.5, 1.0]
    for key in ("kussner_max_abs_error", "sears_amplitude_max_rel", "sears_phase_max_deg"):
        assert data["checks"][key]["passed"] and data["checks"][key]["value"] == data[key]
    assert data["passed"]
    assert data["bernoulli_vs_kp_rigid"] < 1e-8 and data["power_identity_rel_error"] < 1e-10
    ref = data["steady_reference"]["values"]
    assert ref["4"] == pytest.approx(3.612, abs=2e-3) and ref["16"] == pytest.approx(5.271, abs=3e-3)


def test_generalized_loads_of_several_deformed_surfaces_match_the_per_surface_pullback():
    from pathlib import Path

    from pinflex import io

    spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing_level.urdf")
    atts = [att for att, _ in spec.surfaces.values()]
    rng = np.random.default_rng(2)
    B = [np.eye(4) for _ in atts]
    for i in range(3):
        B[i][:3, 3] = [0.0, 0.6 * i, 0.0]
    lat = la.build_lattice(atts, root_poses=B)
    states = [
        uv.SurfaceState(x=np.vstack([np.zeros(6), 0.01 * rng.standard_normal((att.beam.n_nodes - 1, 6))]), B=B[i])
        for i, att in enumerate(atts)
    ]
    loads = uv.solve_steady(lat, uv.FlightCondition(velocity=(20.0, 0.0, 1.0), density=1.225), states)
    batch = loads.generalized()
    fresh = dataclasses.replace(loads, geometry=None).generalized()  # evaluated anew
    p = lat.pressure
    for si, (att, st) in enumerate(zip(atts, states)):
        s = np.flatnonzero(p.surface == si)
        one = at.pullback_point_forces(att, p.patch[s], p.u[s], p.v[s], loads.forces[s], st.x, st.B)
        for q in (batch[si], fresh[si]):
            np.testing.assert_allclose(q.root, one.root, atol=1e-12 * np.abs(one.root).max())
            np.testing.assert_allclose(q.nodal, one.nodal, atol=1e-12 * np.abs(one.nodal).max())
        assert np.abs(one.nodal).max() > 0.01  # the surfaces carry load


def test_resolving_a_step_with_new_rates_is_the_step_run_with_them():
    """resolve_rates keeps the step's positions, wake and influence matrix and solves it again with
    new surface rates: with the rates of the step it is that step bit for bit, with other rates on
    the same positions it is the step run with them, and the loads move with the rates."""
    lat = rectangular(6, 3, 6)
    flight = uv.FlightCondition(velocity=(12.0, 0.0, 0.5), density=1.2)
    opts = uv.UVLMOptions(dt=0.01, max_wake_rows=30)
    att = lat.surfaces[0]
    rng = np.random.default_rng(5)
    x = np.vstack([np.zeros(6), 0.02 * rng.standard_normal((att.beam.n_nodes - 1, 6))])

    def state(t, rate):
        B = np.eye(4)
        B[2, 3] = 0.03 * np.sin(15 * t)
        V = np.array([0.0, 0.0, 0.45 * np.cos(15 * t), 0.2 * rate, 0.0, 0.0])
        xd = np.vstack([np.zeros(6), rate * rng.standard_normal((att.beam.n_nodes - 1, 6))])
        return uv.SurfaceState(x=(1 + t) * x, x_dot=xd, B=B, V_B=V)

    start = uv.simulate_uvlm(lat, flight, lambda t: [state(t, 0.0)], 8, opts)
    restart = (start.wake, start.gamma[-1], start.gamma[-2])
    t8 = 8 * opts.dt
    s0, s1 = state(t8, 0.0), state(t8 + opts.dt, 0.3)
    s2 = dataclasses.replace(s1, x_dot=s1.x_dot + 0.5 * rng.standard_normal(s1.x_dot.shape), V_B=s1.V_B + 0.1)
    step = uv.simulate_uvlm(lat, flight, lambda t: [s0 if t <= 0.5 * opts.dt else s1], 1, opts, restart=restart)
    same = uv.resolve_rates(lat, flight, step, [s1], opts)
    assert np.array_equal(same.gamma, step.gamma) and np.array_equal(same.loads[-1].forces, step.loads[-1].forces)
    assert same.wake is step.wake
    new = uv.resolve_rates(lat, flight, step, [s2], opts)
    ran = uv.simulate_uvlm(lat, flight, lambda t: [s0 if t <= 0.5 * opts.dt else s2], 1, opts, restart=restart)
    np.testing.assert_allclose(new.gamma, ran.gamma, rtol=0, atol=1e-13 * np.abs(ran.gamma).max())
    np.testing.assert_allclose(new.loads[-1].forces, ran.loads[-1].forces, rtol=0,
                               atol=1e-12 * np.abs(ran.loads[-1].forces).max())  # fmt: skip
    assert np.abs(new.force - step.force).max() > 1e-3 * np.abs(step.force).max()  # the rates matter
    geom = uv.lattice_geometry(lat, [s2])
    rates = uv.lattice_rates(lat, step.last_step.geometry, [s2])
    for name in ("V_O", "V_P", "X_O", "n_O", "X_P"):
        np.testing.assert_allclose(getattr(rates, name), getattr(geom, name), rtol=0, atol=1e-14)
    with pytest.raises(uv.AeroError, match="differs"):
        uv.resolve_rates(lat, flight, step, [s2], uv.UVLMOptions(dt=0.02))
    rigid = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], 2, opts)
    with pytest.raises(uv.AeroError, match="deforming lattice"):
        uv.resolve_rates(lat, flight, rigid, [s2], opts)


@pytest.mark.parametrize("form", list(uv.PressureForm))
def test_compiled_pressure_and_loads_equal_the_array_form(form):
    lat = rectangular(5, 4, 6)
    rng = np.random.default_rng(8)
    att = lat.surfaces[0]
    x = np.vstack([np.zeros(6), 0.03 * rng.standard_normal((att.beam.n_nodes - 1, 6))])
    xd = np.vstack([np.zeros(6), rng.standard_normal((att.beam.n_nodes - 1, 6))])
    B = np.eye(4)
    B[:3, 3] = [0.3, -0.2, 0.1]
    geom = uv.lattice_geometry(lat, [uv.SurfaceState(x=x, x_dot=xd, B=B, V_B=rng.standard_normal(6))])
    R = lat.n_rings
    gamma, gamma_dot = rng.standard_normal(R), 10 * rng.standard_normal(R)
    u_fw, u_b = np.array([15.0, 0.0, 1.0]) + rng.standard_normal((R, 3)), rng.standard_normal((R, 3))
    flight = uv.FlightCondition(velocity=(15.0, 0.0, 1.0), density=1.1)
    loads = uv._loads(lat, geom, None, gamma, gamma_dot, u_fw, u_b, flight, form)
    pi = uv._pressure(lat, geom, gamma, gamma_dot, u_fw + u_b, u_fw, form)
    f = flight.density * pi[:, None] * geom.n_P * geom.dA[:, None]
    np.testing.assert_allclose(loads.pi, pi, rtol=1e-13, atol=1e-13 * np.abs(pi).max())
    np.testing.assert_allclose(loads.forces, f, rtol=1e-13, atol=1e-13 * np.abs(f).max())
    np.testing.assert_allclose(loads.total_force, f.sum(0), rtol=1e-12, atol=1e-12 * np.abs(f).sum())
    m = np.cross(geom.X_P, f).sum(0)
    np.testing.assert_allclose(loads.total_moment, m, rtol=1e-12, atol=1e-12 * np.abs(np.cross(geom.X_P, f)).sum())
    assert np.abs(pi).max() > 1.0  # every term contributes


@pytest.mark.parametrize("nu", [1, 2, 4, 8])
def test_the_centre_of_pressure_of_a_flat_wing_is_its_quarter_chord_at_any_chordwise_count(nu):
    # thin-airfoil theory: a flat plate's lift acts at its quarter chord; a vortex-ring panel's load belongs
    # to its bound vortex (the pressure site), so the lattice's centre of pressure is there for any
    # chordwise count (with the load at the panel centres it sat c / (4 nu) aft: 0.0625 c at 4 panels)
    a = np.deg2rad(3.0)
    flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
    loads = uv.solve_steady(rectangular(20, nu, 40), flight)
    x_cp = -loads.total_moment[1] / loads.total_force[2]  # about the root leading edge, chord 1
    assert x_cp == pytest.approx(0.25, abs=0.004)  # AR 20: within 0.4% of the chord of the 2-D value


def test_a_held_far_wake_is_the_superposition_of_its_rows_and_follows_only_its_own_wake():
    """:class:`pinflex.aero.uvlm.FarWakeField`: the near rows evaluated and the far rows held give the
    velocity of the whole wake at the sites where the far rows were evaluated (to round-off), a
    velocity within the far rows' gradient times the sites' motion at moved sites, and the whole
    wake's own velocity where the wake is another step's."""
    lat = rectangular(6, 2, 6)
    flight = uv.FlightCondition(velocity=(10.0, 0.0, 1.0), density=1.2)
    h, w = 0.05, 20.0

    def plunge(t, dz=0.0):
        B = np.eye(4)
        B[2, 3] = h * np.sin(w * t) + dz
        return [uv.SurfaceState(B=B, V_B=np.array([0.0, 0.0, h * w * np.cos(w * t), 0.0, 0.0, 0.0]))]

    opts = uv.UVLMOptions(dt=0.01)
    run = uv.simulate_uvlm(lat, flight, plunge, 30, opts)
    restart = (run.wake, run.gamma[-1], run.gamma[-2])
    assert run.wake.rows == 30
    rng = np.random.default_rng(3)
    sites = rng.uniform([-0.25, -3.0, -0.1], [0.75, 3.0, 0.1], (40, 3))  # on and about the wing
    whole = uv._wake_velocity(lat, run.wake, sites)
    far = uv.FarWakeField(near_rows=4)
    np.testing.assert_allclose(far.velocity_at(lat, run.wake, sites), whole, rtol=0, atol=1e-14 * np.abs(whole).max())
    moved = sites + 1e-5 * rng.standard_normal(sites.shape)
    err = np.abs(far.velocity_at(lat, run.wake, moved) - uv._wake_velocity(lat, run.wake, moved)).max()
    assert 0 < err < 1e-4 * np.abs(whole).max()  # the far rows' gradient (up to 10/m) times 1e-5 m
    other = uv.Wake(nodes=run.wake.nodes + np.array([0.1, 0.0, 0.0]), gamma=run.wake.gamma)  # another step's wake
    np.testing.assert_array_equal(far.velocity_at(lat, other, moved), uv._wake_velocity(lat, other, moved))
    # the first solve of a step with the field is the step without it; a later solve whose surface moved by
    # 1 or 2 um (an iterate's correction dt^2/4 dA with dA = 0.16 or 0.32 m/s^2 at dt = 5 ms) differs from its
    # own exact solve in proportion, by the far rows' velocity gradient
    held = uv.FarWakeField()
    kin = lambda dz: lambda t: plunge(t + 30 * opts.dt, dz if t > 0 else 0.0)  # noqa: E731
    exact0 = uv.simulate_uvlm(lat, flight, kin(0.0), 1, opts, restart=restart)
    first = uv.simulate_uvlm(lat, flight, kin(0.0), 1, opts, restart=restart, far_wake=held)
    np.testing.assert_allclose(first.force[-1], exact0.force[-1], rtol=1e-11, atol=1e-12)  # summation order apart
    errors = []
    for dz in (1e-6, 2e-6):
        exact = uv.simulate_uvlm(lat, flight, kin(dz), 1, opts, restart=restart)
        later = uv.simulate_uvlm(lat, flight, kin(dz), 1, opts, restart=restart, far_wake=held)
        errors.append(np.abs(later.force[-1] - exact.force[-1]).max() / np.abs(exact.force[-1]).max())
    assert 0 < errors[0] < 2e-5 and errors[1] == pytest.approx(2 * errors[0], rel=0.05)  # 8.7e-6: a gradient


def test_the_wake_is_shed_where_the_quarter_point_lattice_continues_and_that_beats_a_half_step_lead(monkeypatch):
    """``SHED_LEAD = 0`` (Katz and Plotkin): with the trailing-edge rings closing ``U dt / 4`` behind the edge
    and ``U dt`` equal to the chordwise panel, every wake ring's front segment lies a quarter panel into it, as
    the bound rings' do. The lift is then of first order in ``dt`` at fixed panels (a half-step lead makes it
    second order, the knob is checked both ways), and the 2-D plunge at ``U dt = dx`` is closer to Theodorsen's
    function than with the lead, whose second order converges to a limit several per cent high."""
    from pinflex.verify import aero as va

    assert uv.SHED_LEAD == 0.0
    np.testing.assert_array_equal(uv.wake_row_distances(3), [0.0, 1.0, 2.0, 3.0])
    lat = rectangular(8, 4, 8)
    flight = uv.FlightCondition(velocity=(10.0, 0.0, 0.0), density=1.2)
    h, w = 0.05, 6.0  # reduced frequency 0.3

    def plunge(t, h=h, w=w):
        B = np.eye(4)
        B[2, 3] = h * np.sin(w * t)
        return [uv.SurfaceState(B=B, V_B=np.array([0.0, 0.0, h * w * np.cos(w * t), 0.0, 0.0, 0.0]))]

    def order():
        lift = [uv.simulate_uvlm(lat, flight, plunge, round(0.8 / dt), uv.UVLMOptions(dt=dt)).force[-1][2]
                for dt in (0.01, 0.005, 0.0025)]  # fmt: skip
        return np.log2(abs(lift[0] - lift[1]) / abs(lift[1] - lift[2]))

    def theodorsen_amplitude(k, nu=8):
        V, b = 10.0, 0.5
        dt = 2 * b / (nu * V)  # U dt = dx
        strip = va.rectangular_wing(200.0, nu, 8, 1.0, (Spacing.UNIFORM, Spacing.UNIFORM), te_offset=0.25 * V * dt)
        wk = k * V / b
        z0 = 0.01 * b
        n = int(np.ceil(3 * 2 * np.pi / wk / dt))
        res = uv.simulate_uvlm(strip, uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0),
                               lambda t: plunge(t, z0, wk), n, uv.UVLMOptions(dt=dt), keep_loads=True)  # fmt: skip
        sec = va._midspan_lift(strip, np.array([L.forces for L in res.loads]), np.array([0.0, 0.0, 1.0]), 200.0)
        last = res.t > res.t[-1] - 4 * np.pi / wk
        basis = np.column_stack([np.sin(wk * res.t[last]), np.cos(wk * res.t[last]), np.ones(last.sum())])
        cs, cc, _ = np.linalg.lstsq(basis, sec[last] / (V**2 * b), rcond=None)[0]
        return abs(complex(cs, cc) / (z0 / b)) / abs(va.theodorsen_plunge(k))

    assert 0.9 < order() < 1.2
    quarter = theodorsen_amplitude(0.5)
    monkeypatch.setattr(uv, "SHED_LEAD", 0.5)
    assert 1.6 < order() < 2.3
    half = theodorsen_amplitude(0.5)
    np.testing.assert_array_equal(uv.wake_row_distances(3), [0.0, 1.5, 2.5, 3.0])  # truncated: 3 U dt long
    assert abs(quarter - 1.0) < 0.02 and half - 1.0 > 2 * abs(quarter - 1.0), (quarter, half)


def test_the_span_across_the_flow_counts_the_mirror_image_and_ignores_the_chord():
    # a rectangular wing of span 6 (chord 1): 6 across a stream along x, the chord across a stream along
    # y; its half from the plane y = 0 spans 3 alone and 6 with the mirror image; placed by a root pose
    assert la.span_across(rectangular(6, 2, 4), (1.0, 0.0, 0.0)) == pytest.approx(6.0, rel=1e-12)
    assert la.span_across(rectangular(6, 2, 4), (0.0, 1.0, 0.0)) == pytest.approx(1.0, rel=1e-12)
    pf = Planform("half", y=(0.0, 3.0), chord=(1.0, 1.0), x_ref=0.25)
    att = at.attach(pf, at.wing_beam(pf, SEC, 2), panels=(2, 4))
    assert la.span_across(la.build_lattice(att), (1.0, 0.0, 0.0)) == pytest.approx(3.0, rel=1e-12)
    mirrored = la.build_lattice(att, la.LatticeOptions(symmetry=la.SymmetryPlane.XZ))
    assert la.span_across(mirrored, (1.0, 0.0, 0.0)) == pytest.approx(6.0, rel=1e-12)
    B = np.eye(4)
    B[:3, :3] = [[1.0, 0.0, 0.0], [0.0, np.cos(0.5), -np.sin(0.5)], [0.0, np.sin(0.5), np.cos(0.5)]]  # dihedral
    assert la.span_across(la.build_lattice(att, root_poses=[B]), (1.0, 0.0, 0.0)) == pytest.approx(3.0, rel=1e-12)


def test_kussner_and_sears_references_are_the_thin_aerofoil_theory():
    from scipy import integrate
    from scipy.special import hankel2

    from pinflex.verify import aero as va

    # Sears' function: quasi-steady at low frequency, |S| -> 1 / sqrt(2 pi k) at high frequency
    assert abs(va.sears_function(1e-4) - 1.0) < 1e-3
    assert abs(va.sears_function(50.0)) * np.sqrt(2 * np.pi * 50.0) == pytest.approx(1.0, abs=1e-4)

    # the synthesis behind Kussner's function, applied to Theodorsen's C(k), gives Wagner's function
    # (Jones' approximation is within 0.006 of it)
    def wagner(s):
        def re(k):
            return float(np.real(hankel2(1, k) / (hankel2(1, k) + 1j * hankel2(0, k)))) / k

        head = integrate.quad(lambda k: re(k) * np.sin(k * s), 1e-12, 60.0, limit=2000)[0]
        return 2 / np.pi * (head + integrate.quad(re, 60.0, np.inf, weight="sin", wvar=s, limlst=200)[0])

    s = np.array([0.5, 2.0, 5.0, 20.0])
    assert np.abs([wagner(x) for x in s] - va.jones_wagner(s)).max() < 0.006
    # Kussner's function: zero before the front, one long after; Sears and Sparks' fit and Jones' approximation
    s = np.array([0.25, 0.5, 1.0, 2.0, 5.0, 12.0, 20.0, 40.0])
    psi = va.kussner_function(s)
    sears_sparks = 1 - 0.236 * np.exp(-0.058 * s) - 0.513 * np.exp(-0.364 * s) - 0.171 * np.exp(-2.42 * s)
    jones = 1 - 0.5 * np.exp(-0.13 * s) - 0.5 * np.exp(-s)
    assert np.abs(psi - sears_sparks).max() < 0.015 and np.abs(psi - jones)[s >= 1].max() < 0.04
    assert va.kussner_function([-1.0, 0.0]).tolist() == [0.0, 0.0]
    assert va.kussner_function([200.0])[0] == pytest.approx(1.0, abs=0.01)
    assert np.all(np.diff(psi) > 0)
