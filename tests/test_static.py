"""Static aeroelastic equilibrium and strip theory against closed forms and independent sums.

References: the twist of a uniform clamped wing under strip theory and its divergence pressure
(Bisplinghoff, Ashley and Halfman, Aeroelasticity, sec. 8-2: ``theta = alpha_r (tan(lam L) sin(lam y)
+ cos(lam y) - 1)``, ``lam^2 = q c e a / GJ``, ``q_D = pi^2 GJ / (4 L^2 c e a)``); ``q S a alpha`` for a
rigid flat wing; the thin-airfoil zero-lift angle of a NACA mean line by quadrature; hinge and root
moments as direct sums of the panel forces about the hinge (no pullback, no Pinocchio).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly as asm
from pinflex import cli, io
from pinflex.aero import strip as sp
from pinflex.aero import uvlm as uv
from pinflex.planform import Camber
from pinflex.sim import static as st

ROOT = Path(__file__).resolve().parents[1]
WING = ROOT / "models" / "folding_wing.urdf"

# the closed-form wing: uniform, straight, clamped; elastic axis e behind the quarter chord
L, C, E, A, GJ, N = 1.0, 0.2, 0.02, 2.0 * np.pi, 100.0, 40
X_REF = 0.25 + E / C
STRIP_WING = f"""<robot name="strip_wing" xmlns:pinflex="https://pinflex.dev/schema/1">
  <link name="root"/><link name="wing"/>
  <joint name="clamp" type="fixed"><parent link="root"/><child link="wing"/></joint>
  <pinflex:section name="s" EA="1e8" GAy="1e8" GAz="1e8" GJ="{GJ}" EIy="1e4" EIz="1e5" m="0"/>
  <pinflex:beam name="spar" link="wing" section="s" elements="{N}">
    <pinflex:point xyz="{X_REF * C} 0 0"/><pinflex:point xyz="{X_REF * C} {L} 0"/>
  </pinflex:beam>
  <pinflex:surface name="w" beam="spar" chordwise="1" spanwise="{N}" x_ref="{X_REF}">
    <pinflex:station y="0" chord="{C}"/><pinflex:station y="{L}" chord="{C}"/>
  </pinflex:surface>
  <pinflex:flight velocity="20 0 0" density="1.225"/>
</robot>"""
Q_D = np.pi**2 * GJ / (4 * L**2 * C * E * A)


@pytest.fixture(scope="module")
def strip_wing():
    return asm.build_system(io.loads_model(STRIP_WING, "strip_wing.urdf"))


def _flow(q: float, alpha: float) -> tuple:
    V = np.sqrt(2 * q / 1.225)
    return (V * np.cos(alpha), 0.0, V * np.sin(alpha))


def test_strip_twist_of_a_clamped_wing_matches_the_closed_form(strip_wing):
    alpha, q = np.deg2rad(0.5), 0.5 * Q_D
    res = st.static_equilibrium(strip_wing, st.StaticOptions(aero=st.StaticAero.STRIP, full_order=True,
                                                              velocity=_flow(q, alpha)))  # fmt: skip
    y = strip_wing.spec.beams["spar"].model.s[1:]
    lam = np.sqrt(q * C * E * A / GJ)
    exact = alpha * (np.tan(lam * L) * np.sin(lam * y) + np.cos(lam * y) - 1)
    twist = res.evaluation.extended.x[0][:, 3]  # small: the nodal rotation about the section x (span) axis
    assert np.abs(twist - exact).max() <= 0.01 * np.abs(exact).max()
    assert res.summary()["tip_twist_deg"] == pytest.approx(np.rad2deg(exact[-1]), rel=0.01)
    # twice the rigid wing's twist at q_D / 2: the amplification 1 / cos(lam L) - 1 at the tip
    assert exact[-1] / alpha == pytest.approx(1 / np.cos(lam * L) - 1, rel=1e-12)


def test_strip_divergence_pressure_matches_the_closed_form(strip_wing):
    q = st.divergence_pressure(strip_wing, st.StaticOptions(aero=st.StaticAero.STRIP, full_order=True))
    assert q == pytest.approx(Q_D, rel=0.01)
    # past divergence there is no stable equilibrium: a named failure, not a deformed answer
    with pytest.raises(st.StaticEquilibriumError, match=r"past divergence"):
        st.static_equilibrium(strip_wing, st.StaticOptions(aero=st.StaticAero.STRIP, full_order=True,
                                                           velocity=_flow(1.2 * Q_D, np.deg2rad(0.5))))  # fmt: skip


def test_strip_lift_of_a_rigid_flat_wing_is_q_s_a_alpha():
    spec = io.load_model(WING)
    att = spec.surfaces["wing1"].attachment
    model = sp.strip_model([att])
    alpha, speed, rho = 0.05, 20.0, 1.225
    V = speed * np.array([np.cos(alpha), 0.0, np.sin(alpha)])
    loads = sp.strip_loads(model, V, rho, [uv.SurfaceState(x=np.zeros((att.beam.n_nodes, 6)), B=np.eye(4))])
    S = 0.3 * 0.6
    lift_dir = np.array([-np.sin(alpha), 0.0, np.cos(alpha)])
    assert loads.total_force == pytest.approx(0.5 * rho * speed**2 * S * 2 * np.pi * alpha * lift_dir, rel=1e-12)
    assert np.allclose(loads.alpha, alpha, rtol=1e-12)
    # the resultant acts at the quarter chord: its moment about the quarter-chord line has no y part
    ac = np.array([0.075, 0.0, 0.0])
    assert abs((loads.total_moment - np.cross(ac, loads.total_force))[1]) < 1e-12


def test_zero_lift_angle_of_a_naca_mean_line_by_independent_quadrature():
    from scipy.integrate import quad

    m, p = 0.02, 0.4  # NACA 2412

    def slope(x):
        return 2 * m / p**2 * (p - x) if x < p else 2 * m / (1 - p) ** 2 * (p - x)

    th_p = np.arccos(1 - 2 * p)
    integrand = lambda th: slope(0.5 * (1 - np.cos(th))) * (np.cos(th) - 1)  # noqa: E731
    ref = -(quad(integrand, 0, th_p)[0] + quad(integrand, th_p, np.pi)[0]) / np.pi
    assert sp.zero_lift_angle(Camber("2412")) == pytest.approx(ref, rel=1e-6)
    assert np.rad2deg(ref) == pytest.approx(-2.08, abs=0.01)  # the tabulated thin-airfoil value
    assert sp.zero_lift_angle(Camber("0012")) == 0.0


def test_gravity_wrench_against_the_generalized_gravity_of_a_free_root():
    spec = io.load_model(ROOT / "models" / "folding_wing_free.urdf")
    system = asm.build_system(spec)
    import pinocchio as pin

    rng = np.random.default_rng(3)
    q = pin.randomConfiguration(system.model, -np.ones(system.model.nq), np.ones(system.model.nq))
    xs = [0.02 * rng.standard_normal((c.n_nodes - 1, 6)) for c in (spec.beams[k].model for k in spec.beams)]
    g = np.array([0.0, 0.0, -9.81])
    data = system.data()
    Q = asm.gravity_forces(system, data, q, xs, g)
    pin.forwardKinematics(system.model, data, q)
    H = data.oMi[1]  # the free flyer: its generalized force is the wrench in its body frame
    F, M = asm.gravity_wrench(system, data, q, xs, g, H.translation)
    assert Q[:3] == pytest.approx(H.rotation.T @ F, rel=1e-9, abs=1e-9)
    assert Q[3:6] == pytest.approx(H.rotation.T @ M, rel=1e-9, abs=1e-9)
    mass = sum(system.model.inertias[j].mass for j in range(1, system.model.njoints)) + sum(
        float(b.model.mass[:, 0, 0] @ b.model.lengths) for b in spec.beams.values()
    )
    assert np.linalg.norm(F) == pytest.approx(9.81 * mass, rel=1e-9)


@pytest.fixture(scope="module")
def folded():
    system = asm.build_system(io.load_model(WING))
    V = np.array([20.0, 0.0, 0.0])  # the model file's root incidence: 5 degrees
    opts = st.StaticOptions(  # the air alone: the hinges hold its moments (gravity's are checked below)
        velocity=tuple(V), angles={"fold1": np.deg2rad(30), "fold2": np.deg2rad(30)}, gravity=False
    )
    return st.static_equilibrium(system, opts)


def test_hinge_and_root_moments_are_the_moments_of_the_panel_forces(folded):
    ev, model = folded.evaluation, folded.problem.model
    s = folded.summary()
    loads = ev.loads
    surface = loads.lattice.pressure.surface
    X = loads.geometry.X_P
    import pinocchio as pin

    tree = model.system.model  # the extended tree: each hinge on its parent beam's deformed tip
    data = tree.createData()
    pin.forwardKinematics(tree, data, ev.extended.q_ext)
    for joint, outboard in (("fold1", (1, 2)), ("fold2", (2,))):
        H = data.oMi[tree.getJointId(joint)]
        axis = H.rotation @ np.array([1.0, 0.0, 0.0])
        on = np.isin(surface, outboard)
        moment = np.cross(X[on] - H.translation, loads.forces[on]).sum(0) @ axis
        assert s["hinge_moments_Nm"][joint] == pytest.approx(-moment, rel=1e-9)  # the actuator holds the air's moment
    assert s["angles_deg"] == pytest.approx({"fold1": 30.0, "fold2": 30.0})
    assert s["lift_N"] > 0 and 0.1 < s["CL"] < 2 * np.pi * np.deg2rad(5)
    assert s["root_bending_moment_Nm"] > 0 and s["wing_tip_displacement_m"][2] > 0


def test_static_command_writes_every_key_and_names_its_failures(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert cli.main(["static", str(WING), "--alpha", "5", "--angle", "fold1=60", "--angle", "fold2=60",
                     "--json", str(out), "--plot", str(tmp_path / "s.png")]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert set(st.STATIC_KEYS) <= set(s) and s["residual"] <= 1e-8 and (tmp_path / "s.png").stat().st_size > 1e4
    assert "pinflex static folding_wing (uvlm, q = 245 Pa): lift" in capsys.readouterr().out
    assert cli.main(["static", str(WING), "--angle", "fold9=3"]) == 2
    assert "--angle fold9: no 1-DoF joint of that name" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["static", str(WING), "--angle", "fold1"])
    assert exc.value.code == 2 and "must be JOINT=DEG" in capsys.readouterr().err


def test_the_hale_wing_in_its_linear_limit_matches_the_closed_form_strip_solution(tmp_path):
    # Patil-Hodges-Cesnik HALE wing at 25 m/s on strip theory: the closed-form twist (tests above) drives
    # the lift l(y) = q c a (alpha_r + theta(y)), and Euler-Bernoulli bending under it gives the tip
    # deflection and root moment by quadrature; at 0.2 degrees without gravity the wing is linear and
    # the geometrically exact structure on its route (three flap and two torsion modes) agrees within 1%
    out = tmp_path / "hale.json"
    hale = ROOT / "models" / "hale_wing.urdf"
    args = ["static", str(hale), "--velocity", "25", "--aero", "strip", "--alpha", "-1.8", "--no-gravity"]
    assert cli.main(args + ["--json", str(out)]) == 0  # the file's root incidence is 2 degrees
    s = json.loads(out.read_text())
    assert set(st.STATIC_KEYS) <= set(s)
    rho, V, c, L, GJ, EI, a, e, alpha = 0.0889, 25.0, 1.0, 16.0, 1e4, 2e4, 2 * np.pi, 0.25, np.deg2rad(0.2)
    q = 0.5 * rho * V**2
    lam = np.sqrt(q * c * e * a / GJ)
    y = np.linspace(0.0, L, 20001)
    theta = alpha * (np.tan(lam * L) * np.sin(lam * y) + np.cos(lam * y) - 1.0)
    p = q * c * a * (alpha + theta)

    def from_tip(f):  # int_y^L f
        return np.concatenate([np.cumsum((0.5 * (f[1:] + f[:-1]) * np.diff(y))[::-1])[::-1], [0.0]])

    def from_root(f):  # int_0^y f
        return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(y))])

    M = from_tip(from_tip(p))
    w = from_root(from_root(M / EI))
    assert s["lift_N"] == pytest.approx(np.trapezoid(p, y), rel=0.01)  # 16.29 against 16.34 N
    assert s["wing_tip_displacement_m"][2] == pytest.approx(w[-1], rel=0.01)  # 0.474 against 0.477 m
    assert s["tip_twist_deg"] == pytest.approx(np.rad2deg(theta[-1]), rel=0.015)  # 0.205 against 0.207 deg
    assert s["root_bending_moment_Nm"] == pytest.approx(M[0], rel=0.01)  # 144.0 against 144.4 N m


def test_the_lattice_divergence_pressure_converges_at_second_order_to_its_finite_span_value():
    # the closed-form wing (AR 5, a lone wing) on the vortex lattice at 1, 2 and 4 chordwise panels: the
    # divergence pressure converges at second order to about 1.43 q_D of strip theory. It differs because
    # the finite wing lifts less per unit twist: Helmbold's lift slope 2 pi A / (2 + sqrt(A^2 + 4)) = 4.25
    # against strip theory's 2 pi would raise q_D by 1.48; the lattice's span loading, falling toward the
    # tip where the twist is largest, gives the rest (measured: 16302, 14564, 14150, 14051 Pa at 1 to 8
    # chordwise panels, 40 spanwise; 20 spanwise within 0.04%)
    qs = []
    for nc in (1, 2, 4):
        text = STRIP_WING.replace('chordwise="1"', f'chordwise="{nc}"').replace(f'spanwise="{N}"', 'spanwise="20"')
        system = asm.build_system(io.loads_model(text, "w.urdf"))
        qs.append(st.divergence_pressure(system, st.StaticOptions(aero=st.StaticAero.UVLM, full_order=True)))
    p = np.log2((qs[0] - qs[1]) / (qs[1] - qs[2]))
    assert 1.7 < p < 2.3  # 2.07
    converged = qs[2] + (qs[2] - qs[1]) / (2**p - 1)
    AR = L / C  # span L, chord C: a lone wing
    helmbold = 2 * np.pi / (2 * np.pi * AR / (2 + np.sqrt(AR**2 + 4)))
    assert converged / Q_D == pytest.approx(helmbold, rel=0.05)  # 1.43 against 1.48
    assert converged > Q_D  # the finite wing diverges later than its strips


def test_the_hale_wings_route_with_its_chordwise_coordinate_holds_the_bent_wing_of_full_order():
    # strip theory at 25 m/s with gravity: the tip 1.62 m up (10% of the span) and 1.97 degrees of twist.
    # Measured: route 1.6187 m, 1.969 deg; full order 1.6166 m, 1.968 deg. The chordwise mode enters the
    # route's chart linearly (pinflex.reduction.with_linear_directions); condensed as one more master of
    # the quadratic manifold it locked the bent wing at 1.27 m and 1.57 deg
    system = asm.build_system(io.load_model(ROOT / "models" / "hale_wing.urdf"))
    s = [
        st.static_equilibrium(
            system, st.StaticOptions(full_order=fo, aero=st.StaticAero.STRIP, velocity=(25.0, 0.0, 0.0))
        ).summary()
        for fo in (False, True)
    ]
    assert s[1]["wing_tip_displacement_m"][2] == pytest.approx(1.6166, rel=2e-3)  # regression guard
    assert s[0]["wing_tip_displacement_m"][2] == pytest.approx(s[1]["wing_tip_displacement_m"][2], rel=3e-3)
    assert s[0]["tip_twist_deg"] == pytest.approx(s[1]["tip_twist_deg"], rel=3e-3)
    assert s[0]["lift_N"] == pytest.approx(s[1]["lift_N"], rel=1e-3)


def test_full_newton_steps_reach_the_bent_hale_wing_at_full_order_where_damped_ones_stall():
    # full order from rest: the damped iteration left 1e3 N in the stiff rows and took 112 iterations
    # and 76 tangents through load continuation; Newton with full steps takes 15 iterations. The
    # equilibrium is the route's (three flap and two torsion modes) within 0.1%
    system = asm.build_system(io.load_model(ROOT / "models" / "hale_wing.urdf"))
    full = st.static_equilibrium(system, st.StaticOptions(full_order=True, velocity=(25.0, 0.0, 0.0)))
    route = st.static_equilibrium(system, st.StaticOptions(velocity=(25.0, 0.0, 0.0)))
    assert full.iterations < 30
    tip = [r.summary()["wing_tip_displacement_m"][2] for r in (full, route)]
    assert tip[0] == pytest.approx(tip[1], rel=1e-3) and tip[0] == pytest.approx(0.4992, rel=1e-3)


def test_the_full_configuration_in_the_air_loads_its_mirrored_wings_alike():
    """The aircraft of models/folding_aircraft.urdf (its panels halved each way): the left wing, built as
    the right one turned half a turn about the flight direction, carries the same hinge moments; its
    lift is near that of the main job's half wing on its symmetry plane, twice (the fuselage fills the
    gap between the wings; the tail in their downwash lifts down)."""
    from pinflex.bench import scaled_panels

    path = str(ROOT / "models" / "folding_aircraft.urdf")
    text, panels, _ = scaled_panels(Path(path).read_text(), path, 0.5)
    assert panels == 408
    s = st.static_equilibrium(asm.build_system(io.loads_model(text, path)), st.StaticOptions()).summary()
    h = s["hinge_moments_Nm"]
    for k in (1, 2):
        assert h[f"fold{k}_left"] == pytest.approx(h[f"fold{k}_right"], rel=1e-6)
    half = st.static_equilibrium(asm.build_system(io.load_model(ROOT / "models" / "folding_wing.urdf")),
                                 st.StaticOptions()).summary()  # fmt: skip
    assert s["lift_N"] == pytest.approx(2 * half["lift_N"], rel=0.15)
    assert h["fold1_right"] == pytest.approx(half["hinge_moments_Nm"]["fold1"], rel=0.15)
