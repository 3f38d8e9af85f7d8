"""The error budget (pinflex.budget, eq:error_decomposition) and the load-transfer swaps it is built from
(pinflex.aero.load_transfer, eq:residual_couple, eq:station_error, eq:rhs_proxy_error): every swap vanishes on a
case where its contribution is known to be zero, and is measurably nonzero where it is not."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly, io
from pinflex import attachment as at
from pinflex import beam as bm
from pinflex import budget as bd
from pinflex.aero import lattice as la
from pinflex.aero import uvlm as uv
from pinflex.aero.load_transfer import LoadTransfer, LoadTransferError, transfer_loads
from pinflex.planform import Planform, Spacing
from pinflex.sim import static

ROOT = Path(__file__).resolve().parents[1]


def _two_segments(tmp_path: Path, *, chordwise: int = 4, incidence_deg: float = 4.0, route: str = "H2",
                  law: str = 'law="prescribed" from="10" to="30" start="0" duration="0.5"') -> str:  # fmt: skip
    """A two-segment clamped folding wing (0.5 m segments, 0.25 m chord, the beam on the quarter chord)."""
    reduction = "" if route == "full" else f'<pinflex:reduction route="{route}" retained="2" torsion="1"/>'
    beams = "".join(
        f"""
  <pinflex:beam name="spar{i}" link="seg{i}" section="spar" elements="4">
    <pinflex:point xyz="0.0625 0 0"/><pinflex:point xyz="0.0625 0.5 0"/>{reduction}
  </pinflex:beam>
  <pinflex:surface name="wing{i}" beam="spar{i}" chordwise="{chordwise}" spanwise="4" x_ref="0.25">
    <pinflex:station y="0" chord="0.25"/><pinflex:station y="0.5" chord="0.25"/>
  </pinflex:surface>"""
        for i in (1, 2)
    )
    text = f"""<?xml version="1.0"?>
<robot name="two_segments" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="root"/><link name="seg1"/><link name="seg2"/>
  <joint name="wing_root" type="fixed">
    <parent link="root"/><child link="seg1"/><origin xyz="0 0 0" rpy="0 {np.deg2rad(incidence_deg):.9f} 0"/>
  </joint>
  <joint name="fold" type="revolute">
    <parent link="seg1"/><child link="seg2"/><origin xyz="0 0.5 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <pinflex:section name="spar" E="70e9" G="26e9" A="1.2e-4" Iy="4.0e-9" Iz="2.0e-8" J="1.5e-9" rho="2700"/>{beams}
  <pinflex:joint name="fold" {law}/>
  <pinflex:flight velocity="15 0 0" density="1.225" gravity="0 0 -9.81" symmetry="xz"/>
</robot>
"""
    path = tmp_path / f"two_{chordwise}_{incidence_deg:g}_{route}.urdf"
    path.write_text(text)
    return str(path)


def _static(path: str, transfer: LoadTransfer = LoadTransfer()):
    system = assembly.build_system(io.load_model(path))
    return static.static_equilibrium(system, static.StaticOptions(load_transfer=transfer))


# ---------------------------------------------------------------------------------- the load-transfer swaps


def test_a_load_transfer_is_refused_where_it_means_nothing():
    with pytest.raises(LoadTransferError, match="at least 2 points"):
        LoadTransfer(couple=True)
    with pytest.raises(LoadTransferError, match="1 to 8"):
        LoadTransfer(quadrature=0)
    with pytest.raises(LoadTransferError, match="integer"):
        LoadTransfer(quadrature=2.5)
    assert LoadTransfer().is_default and not LoadTransfer(rhs_station_proxy=True).moves_loads


def test_the_station_proxy_vanishes_with_the_load_at_the_station_and_moves_eq_station_error_otherwise(tmp_path):
    # one chordwise panel: its pressure site (a quarter of the panel) is on the quarter-chord beam axis
    on_axis = _two_segments(tmp_path, chordwise=1)
    a, b = _static(on_axis), _static(on_axis, LoadTransfer(station_proxy=True))
    ev = a.evaluation.loads.geometry.pressure_evaluation
    rho = ev[1].rho[ev[2]]
    assert np.abs(rho).max() < 1e-12  # the equivalent point is the station
    for k, v in a.summary()["hinge_moments_Nm"].items():
        assert b.summary()["hinge_moments_Nm"][k] == pytest.approx(v, rel=1e-10, abs=1e-12)
    assert b.summary()["root_bending_moment_Nm"] == pytest.approx(a.summary()["root_bending_moment_Nm"], rel=1e-10)
    # four chordwise panels: the sites sit off the axis; at one state the proxy's moment change is
    # sum (X_station - X_L) x f, bounded by sum |X_L - X_station| |f| (eq:station_error)
    off = _static(_two_segments(tmp_path, chordwise=4))
    loads = off.evaluation.loads
    moved = transfer_loads(loads, LoadTransfer(station_proxy=True))
    ps, ev_all, rows = loads.geometry.pressure_evaluation
    X_L = ev_all.X[rows]
    X_S = ev_all.section_pose[rows][:, :3, 3]
    f = loads.forces[uv.pressure_site_order(loads.lattice)]
    dm, bound = at.station_moment_change(f, X_S, X_L)
    change = moved.total_moment - loads.total_moment
    assert np.allclose(change, dm.sum(axis=0), rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(change) <= bound.sum() and np.linalg.norm(change) > 1e-3 * bound.sum()
    np.testing.assert_allclose(moved.total_force, loads.total_force, rtol=1e-13, atol=1e-12)
    # and the structure feels it: the fold's moment moves by more than the solver's tolerance
    off_proxy = _static(_two_segments(tmp_path, chordwise=4), LoadTransfer(station_proxy=True))
    h0, h1 = off.summary()["hinge_moments_Nm"]["fold"], off_proxy.summary()["hinge_moments_Nm"]["fold"]
    assert abs(h1 - h0) > 1e-3 * abs(h0)


SEC = bm.Section.from_properties(E=70e9, G=26e9, A=1e-4, Iy=4e-9, Iz=2e-8, J=1.5e-9, rho=2700.0)


def _flat_attachment(spanwise_spacing: Spacing = Spacing.COSINE):
    """A flat rectangular wing (1 m span, 0.25 m chord, 3 x 6 panels) on a straight beam at its quarter chord."""
    plan = Planform("flat", y=(0.0, 1.0), chord=(0.25, 0.25), x_ref=0.25)
    return at.attach(plan, at.wing_beam(plan, SEC, 6), panels=(3, 6), spacing=(Spacing.UNIFORM, spanwise_spacing))


def _flat_lattice(spanwise_spacing: Spacing):
    return la.build_lattice([_flat_attachment(spanwise_spacing)])


def _uniform_loads(lat, pi: float = 7.0) -> uv.AeroLoads:
    """Loads of a uniform pressure jump ``pi`` (rho = 1) on the lattice at its reference."""
    geom = uv.lattice_geometry(lat)
    f = pi * geom.n_P * geom.dA[:, None]
    return uv.AeroLoads(pi=np.full(lat.n_rings, pi), forces=f, total_force=f.sum(0),
                        total_moment=np.cross(geom.X_P, f).sum(0), gamma=np.zeros(lat.n_rings), lattice=lat,
                        states=[uv.SurfaceState()], geometry=geom, pressure_forces=f, inplane_forces=None)  # fmt: skip


def _generalized(loads) -> np.ndarray:
    g = loads.generalized()[0]
    return np.concatenate([g.root, g.nodal.reshape(-1)])


def test_quadrature_and_residual_couple_vanish_on_a_uniform_pressure_and_match_the_closed_form_otherwise():
    lat = _flat_lattice(Spacing.UNIFORM)
    base = _uniform_loads(lat)
    Q = _generalized(base)
    for g in (2, 3):
        quad = transfer_loads(base, LoadTransfer(quadrature=g))
        couple = transfer_loads(base, LoadTransfer(quadrature=g, couple=True))
        spread = transfer_loads(base, LoadTransfer(quadrature=g, spread=True))
        # a flat panel: the normal and area density are constant, so the resultant is the one-point one ...
        np.testing.assert_allclose(quad.forces, base.forces, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(_generalized(quad), Q, rtol=1e-12, atol=1e-12)
        # ... and the pressure site is mid-span of its bound vortex: no residual couple (eq:residual_couple)
        np.testing.assert_allclose(couple.total_moment, base.total_moment, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(_generalized(couple), Q, rtol=1e-12, atol=1e-12)
        # spread over the element it spans, the load reaches its end nodes otherwise (consistent loads) while
        # its resultant and moment stay
        np.testing.assert_allclose(spread.total_moment, base.total_moment, rtol=1e-12, atol=1e-12)
        assert np.abs(_generalized(spread) - Q).max() > 1e-4 * np.abs(Q).max()
        np.testing.assert_allclose(spread.generalized()[0].root, base.generalized()[0].root, rtol=1e-12, atol=1e-13)
    # cosine spacing: the site is at the panel's mid-angle, off the bound vortex's midpoint X_m; a uniform
    # line load's couple about the site is then (X_m - X_P) x f per ring (closed form)
    lat = _flat_lattice(Spacing.COSINE)
    base = _uniform_loads(lat)
    couple = transfer_loads(base, LoadTransfer(quadrature=2, couple=True))
    geom = base.geometry
    nodes = geom.nodes[lat.rings]  # (R, 4, 3): LE root, LE tip, TE tip, TE root of each ring
    # the bound vortex is the ring's leading segment on a flat wing: its midpoint, chordwise at X_P
    X_m = 0.5 * (nodes[:, 0] + nodes[:, 1])
    X_m[:, 0] = geom.X_P[:, 0]
    c_res = at.residual_couple(np.cross(X_m - geom.X_P, base.forces), base.forces, geom.X_P, geom.X_P)
    expected = base.total_moment + c_res.sum(axis=0)
    np.testing.assert_allclose(couple.total_moment, expected, rtol=1e-10, atol=1e-12)
    assert np.abs(c_res).max() > 1e-4 * np.abs(base.total_moment).max()


def test_the_rhs_proxy_vanishes_in_translation_and_drops_omega_cross_rho_in_rotation():
    att = _flat_attachment()
    exact = la.build_lattice([att])
    proxy = la.build_lattice([att], la.LatticeOptions(rhs_at_station=True))
    move = [uv.SurfaceState(V_B=np.array([1.0, -2.0, 3.0, 0.0, 0.0, 0.0]))]
    np.testing.assert_allclose(uv.lattice_geometry(proxy, move).V_O, uv.lattice_geometry(exact, move).V_O, atol=1e-14)
    w = np.array([0.3, -0.7, 0.2])
    spin = [uv.SurfaceState(V_B=np.concatenate([np.zeros(3), w]))]
    ge, gp = uv.lattice_geometry(exact, spin), uv.lattice_geometry(proxy, spin)
    # the rigid field: V(X) = w x X; the proxy takes it at the site's section origin X_S (eq:rhs_proxy_error)
    np.testing.assert_allclose(ge.V_O, np.cross(w, ge.X_O), atol=1e-13)
    ps, ev, scatter = ge.point_evaluation
    X_S = ev.section_pose[scatter["O"][2]][:, :3, 3]
    np.testing.assert_allclose(gp.V_O, np.cross(w, X_S), atol=1e-13)
    e_rhs = at.rhs_proxy_defect(ge.n_O, gp.V_O, ge.V_O)
    assert np.abs(e_rhs).max() > 0.05 * np.linalg.norm(w) * 0.25  # a chordwise offset of a panel or more
    # the rates-only update keeps the proxy
    np.testing.assert_allclose(uv.lattice_rates(proxy, gp, spin).V_O, gp.V_O, atol=1e-15)
    # and a run of the rigid surface takes it too (not the rigid shortcut, which has no stations)
    flight = uv.FlightCondition(velocity=(10.0, 0.0, 0.0), density=1.2)
    runs = [uv.simulate_uvlm(lat, flight, lambda t: spin, 2, uv.UVLMOptions(dt=0.01)) for lat in (exact, proxy)]
    lifts = [r.loads[-1].total_force[2] for r in runs]
    assert abs(lifts[1] - lifts[0]) > 1e-3 * abs(lifts[0])


def test_a_linear_run_refuses_a_load_transfer_it_does_not_linearize(tmp_path):
    from pinflex import sim

    system = assembly.build_system(io.load_model(_two_segments(tmp_path)))
    for aero in (sim.AeroModel.LINEAR, sim.AeroModel.ROM):
        with pytest.raises(sim.SimulationError, match="load transfer"):
            sim.simulate(system, sim.SimulationOptions(t_end=0.02, aero_model=aero,
                                                       load_transfer=LoadTransfer(station_proxy=True)))  # fmt: skip


def test_a_rhs_proxy_changes_nothing_at_a_static_state(tmp_path):
    path = _two_segments(tmp_path)
    a, b = _static(path), _static(path, LoadTransfer(rhs_station_proxy=True))
    assert b.summary()["hinge_moments_Nm"] == a.summary()["hinge_moments_Nm"]


# ------------------------------------------------------------------------------------------------ the budget


def _check_budget_contract(r: dict) -> None:
    for key in ("contributions", "sum", "total_measured", "interaction_rel", "quantity"):
        assert key in r
    assert set(r["contributions"]) == set(bd.TERMS) and set(r["explanations"]) == set(bd.TERMS)
    known = [v for v in r["contributions"].values() if v is not None]
    assert r["sum"] == pytest.approx(sum(known), rel=1e-12, abs=1e-15)
    if r["total_measured"]:
        assert r["interaction_rel"] == pytest.approx(abs(r["total_measured"] - r["sum"]) / abs(r["total_measured"]))
    json.dumps(r, allow_nan=False)


def test_at_zero_incidence_the_air_carries_nothing_and_every_aerodynamic_term_vanishes(tmp_path):
    """A flat wing at zero incidence under gravity: the lattice's loads are zero at any panel count, wake,
    quadrature or load site, so only the structural term is left; the steady run's time step changes nothing."""
    path = _two_segments(tmp_path, incidence_deg=0.0, law='law="locked" from="20"')
    r = bd.budget(path, bd.BudgetOptions(t_end=0.04))
    _check_budget_contract(r)
    for name, b in r["quantities"].items():
        scale = max(1.0, abs(b["value"]))
        for term in ("aero", "equivalent_load", "station_proxy"):
            assert abs(b["contributions"][term]) < 1e-8 * scale, (name, term, b["contributions"])
        for part in ("station_proxy.station", "station_proxy.rhs"):
            assert abs(b["parts"][part]) < 1e-8 * scale
    s = r["quantities"]["static.hinge_moment.fold"]
    assert abs(s["contributions"]["structure"]) > 1e-6 * abs(s["value"])  # gravity bends route and full order apart
    # the run holds the static state: the time step's part is at the coupling tolerance
    run = r["quantities"]["run.end_torque.fold"]
    assert abs(run["parts"]["aero.dt"]) < 1e-4 * abs(run["value"])
    assert r["contributions"]["attachment"] is None and "declares" in r["explanations"]["attachment"]


def test_the_structural_term_vanishes_on_a_model_at_full_order(tmp_path):
    path = _two_segments(tmp_path, route="full")
    r = bd.budget(path, bd.BudgetOptions(t_end=0.0))
    _check_budget_contract(r)
    for name, b in r["quantities"].items():
        assert abs(b["parts"]["structure.route_vs_full"]) < 1e-9 * max(1.0, abs(b["value"])), name
        assert abs(b["parts"]["aero.panels"]) > 1e-5 * abs(b["value"])  # the air does load this wing
    assert not any(k.startswith("run.") for k in r["quantities"])


def test_the_cli_budget_writes_the_contract_and_a_figure(tmp_path):
    path = _two_segments(tmp_path)
    out, fig = tmp_path / "b.json", tmp_path / "b.png"
    p = subprocess.run([sys.executable, "-m", "pinflex.cli", "budget", path, "--t-end", "0", "--json", str(out),
                        "--plot", str(fig), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    _check_budget_contract(r)
    assert r["quantity"]["name"] == "static.hinge_moment.fold" and r["quantity"]["unit"] == "N m"
    assert fig.stat().st_size > 10_000
    assert "interaction" in p.stdout
    bad = subprocess.run([sys.executable, "-m", "pinflex.cli", "budget", path, "--quantity", "nope", "--t-end", "0",
                          "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert bad.returncode == 2 and "--quantity nope" in bad.stderr and "static.root_bending_moment" in bad.stderr
    for args, named in ((["--t-end", "-1"], "--t-end"), (["--panel-factor", "1"], "--panel-factor"),
                        (["--quadrature", "1"], "--quadrature")):  # fmt: skip
        p = subprocess.run([sys.executable, "-m", "pinflex.cli", "budget", path, *args, "--quiet"],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
        assert p.returncode == 2 and named in p.stderr and "Traceback" not in p.stderr, p.stderr
    unloaded = _two_segments(tmp_path, incidence_deg=0.0, law='law="locked" from="0"').replace(".urdf", "_0g.urdf")
    Path(unloaded).write_text(Path(unloaded.replace("_0g.urdf", ".urdf")).read_text().replace("0 0 -9.81", "0 0 0"))
    none = subprocess.run([sys.executable, "-m", "pinflex.cli", "budget", unloaded, "--t-end", "0", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert none.returncode == 2 and "exactly zero" in none.stderr and "Traceback" not in none.stderr


def test_the_couple_pullback_is_the_transpose_of_the_sections_angular_velocity():
    """``Q . (V_B, x_dot) = sum c . omega_S`` for couples ``c`` on the sections of material points, with the
    sections' world angular velocity by central differences on the group (a deformed beam, a moving root)."""
    from pinflex import lie
    from pinflex.aero.load_transfer import couple_pullback

    att = _flat_attachment()
    rng = np.random.default_rng(3)
    n = att.beam.n_nodes
    x = 0.02 * rng.standard_normal((n, 6))
    x[0] = 0.0
    xd = rng.standard_normal((n, 6))
    xd[0] = 0.0
    B = lie.exp(np.array([0.1, -0.2, 0.3, 0.2, 0.1, -0.3]))
    VB = rng.standard_normal(6)
    u, v = rng.uniform(0, 1, 9), rng.uniform(0, 1, 9)
    ps = at.point_set([att], [np.zeros(9, dtype=int)], [u], [v])
    c = rng.standard_normal((9, 3))
    g = couple_pullback(ps, at.evaluate_points(ps, [x], [B]), c)[0]
    power = g.root @ VB + np.sum(g.nodal * xd)

    def R(h):
        return at.evaluate_points(ps, [x + h * xd], [B @ lie.exp(h * VB)]).section_pose[:, :3, :3]

    h = 1e-6
    dR = (R(h) - R(-h)) / (2 * h)
    omega = lie.unskew(np.einsum("nij,nkj->nik", dR, R(0.0)))
    assert power == pytest.approx(np.sum(c * omega), rel=1e-7)


def test_the_wake_rom_converges_to_the_full_linear_wake_and_refuses_states_at_round_off(tmp_path):
    """The dynamic-reduction swap's ROM: its difference from the full linear wake falls with the order kept
    (to the march's round-off once the truncated Hankel singular values are negligible); an order that keeps
    states whose singular values are round-off is refused, not run (it divided by noise)."""
    from pinflex import sim

    system = assembly.build_system(io.load_model(_two_segments(tmp_path)))

    def end_torque(**kw):
        r = sim.simulate(system, sim.SimulationOptions(t_end=0.1, **kw))
        return np.asarray(r.joint_torques)[-1, -1], r.summary["linear"]["wake_states_full"]

    full, n = end_torque(aero_model=sim.AeroModel.LINEAR)
    errors = [abs(end_torque(aero_model=sim.AeroModel.ROM, rom_order=k)[0] - full) for k in (10, 40, 200)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-8 * abs(full)
    with pytest.raises(sim.SimulationError, match="round-off"):
        end_torque(aero_model=sim.AeroModel.ROM, rom_order=n)


def test_the_model_variants_edit_panels_and_route_degrees_and_the_degree_swap_vanishes_at_small_deflection(tmp_path):
    path = _two_segments(tmp_path, incidence_deg=0.4)
    text = Path(path).read_text()
    up = bd.model_variant_text(text, path, bd.Variant(degree_up=True, panel_factor=3))
    spec = io.loads_model(up, path)
    assert {b.route.value for b in spec.beams.values()} == {"H2+H3"}
    assert {s.attachment.panels[0] for s in spec.surfaces.values()} == {(12, 12)}
    linear = bd.model_variant_text(text.replace('route="H2"', 'route="linear"'), path, bd.Variant(degree_up=True))
    assert {b.route.value for b in io.loads_model(linear, path).beams.values()} == {"H2"}
    # a wing deflected by a few millimetres: the cubic manifold term is below 1e-8 of the hinge moment while
    # full order, which also frees the modal truncation, moves it by far more
    r = bd.budget(path, bd.BudgetOptions(t_end=0.0))
    b = r["quantities"]["static.hinge_moment.fold"]
    assert abs(b["parts"]["structure.degree"]) < 1e-8 * abs(b["value"])
    assert abs(b["parts"]["structure.route_vs_full"]) > 1e3 * abs(b["parts"]["structure.degree"])
    assert not r["failures"]
