"""Flared hinges and rotation stops (the URDF ``<limit>`` on free and spring joints), models/hinged_wingtip.urdf."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly as asm
from pinflex import io, sim
from pinflex.sim import static
from pinflex.viz import scene

MODELS = Path(__file__).resolve().parents[1] / "models"
HINGED = MODELS / "hinged_wingtip.urdf"
FLARE = np.deg2rad(15.0)


def _spec():
    return io.load_model(HINGED)


def test_a_free_hinge_takes_its_stops_from_the_urdf_limit():
    spec = _spec()
    law = spec.joint_laws["hinge"]
    assert law.kind is io.JointLawKind.FREE
    assert (law.lower, law.upper) == (-0.3490659, 1.3962634)  # the URDF <limit>, rad
    assert (law.stop_stiffness, law.stop_damping) == (50.0, 0.5)
    role = next(r for r in asm.joint_roles(asm.build_system(spec)) if r.name == "hinge")
    assert role.stopped and not role.spring
    # a driven law has no stops: the prescribed folds of the main job keep theirs unset
    main = io.load_model(MODELS / "folding_wing.urdf").joint_laws["fold1"]
    assert (main.lower, main.upper) == (-np.inf, np.inf)
    text = HINGED.read_text()
    with pytest.raises(io.ModelFileError, match=r"h.urdf: <limit>: joint 'hinge': <limit> lower 1 rad is not below "
                                                r"upper -0.349066 rad"):  # fmt: skip
        io.loads_model(text.replace('lower="-0.3490659" upper="1.3962634"', 'lower="1" upper="-0.3490659"'), "h.urdf")
    with pytest.raises(io.ModelFileError, match=r"<pinflex:joint name='hinge'>: from=1.5708 rad lies outside the "
                                                r"joint's <limit> \[-0.349066, 1.39626\] rad"):  # fmt: skip
        io.loads_model(text.replace('law="free" from="0"', 'law="free" from="90"'), "h.urdf")
    with pytest.raises(io.ModelFileError, match=r"attribute 'stop_stiffness' must be positive, got '0'"):
        io.loads_model(text.replace('stop_stiffness="50"', 'stop_stiffness="0"'), "h.urdf")
    with pytest.raises(io.ModelFileError, match=r"attribute 'stop_damping' has no meaning for law 'locked'"):
        io.loads_model(text.replace('law="free" from="0"', 'law="locked" from="0"'), "h.urdf")
    # without <limit> (a continuous joint) the hinge swings unstopped
    unlimited = text.replace(
        'type="revolute">\n    <parent link="inner"/>', 'type="continuous">\n    <parent link="inner"/>'
    )
    assert io.loads_model(unlimited, "h.urdf").joint_laws["hinge"].upper == np.inf


def test_the_stop_torque_is_a_smooth_penalty_and_its_stiffness_is_its_derivative():
    role = asm.JointRole(1, "hinge", False, lower=-0.2, upper=0.5, stop_stiffness=40.0, stop_damping=0.3)
    w = asm.STOP_ONSET
    assert role.stop_torque(0.1, 5.0) == (0.0, 0.0, 0.0)
    assert role.stop_torque(0.5 + 3 * w, 0.0)[0] == pytest.approx(-40.0 * 2.5 * w, rel=1e-12)
    assert role.stop_torque(-0.2 - 3 * w, 0.0)[0] == pytest.approx(40.0 * 2.5 * w, rel=1e-12)
    assert role.stop_torque(0.5 + 0.5 * w, 0.0)[0] == pytest.approx(-40.0 * 0.125 * w, rel=1e-12)
    for angle in (0.5 + 0.3 * w, 0.5 + 2 * w, -0.2 - 0.7 * w, -0.2 - 4 * w):
        h = 1e-7
        k_fd = -(role.stop_torque(angle + h, 0.0)[0] - role.stop_torque(angle - h, 0.0)[0]) / (2 * h)
        tau, k, c = role.stop_torque(angle, 2.0)
        assert k == pytest.approx(k_fd, rel=1e-6)
        assert c == pytest.approx(-(role.stop_torque(angle, 2.0 + h)[0] - tau) / h, rel=1e-6)
    # continuous at contact and at the end of the onset
    for edge in (0.5, 0.5 + w):
        assert role.stop_torque(edge - 1e-12, 0.0)[0] == pytest.approx(role.stop_torque(edge + 1e-12, 0.0)[0], abs=1e-9)


def test_a_free_wingtip_hangs_on_its_stop_where_the_holding_torque_compresses_it():
    # no air, gravity on: the free tip falls onto its lower stop; the stop holds it where its torque equals
    # the torque that holds the tip locked at the stop (an independent static solve with the hinge held)
    spec = _spec()
    system = asm.build_system(spec)
    law = spec.joint_laws["hinge"]
    hanging = static.static_equilibrium(system, static.StaticOptions(aero=static.StaticAero.NONE))
    angle = np.deg2rad(hanging.summary()["angles_deg"]["hinge"])
    unstopped = dataclasses.replace(law, lower=-np.inf)  # held at the same angle without the stop
    system = asm.build_system(dataclasses.replace(spec, joint_laws={"hinge": unstopped}))
    with pytest.warns(Warning, match=r"--angle hinge: -21.5\d* deg is outside the joint's URDF <limit>"):
        held = static.static_equilibrium(system, static.StaticOptions(aero=static.StaticAero.NONE,
                                                                      angles={"hinge": angle}))  # fmt: skip
    tau = held.summary()["hinge_moments_Nm"]["hinge"]
    assert tau > 0.5  # the tip's weight about the flared axis, about 1.1 N m
    depth = tau / law.stop_stiffness + 0.5 * asm.STOP_ONSET  # past the onset: k (d - w / 2) = tau
    assert depth == pytest.approx(np.deg2rad(1.525), rel=0.01)
    assert law.lower - angle == pytest.approx(depth, rel=1e-4)


def test_a_wingtip_dropped_onto_its_stop_bounces_off_it_and_keeps_the_energy_balance():
    spec = _spec()
    law = dataclasses.replace(spec.joint_laws["hinge"], stop_damping=0.0)
    system = asm.build_system(dataclasses.replace(spec, joint_laws={"hinge": law}))
    res = sim.simulate(system, sim.SimulationOptions(dt=2e-3, t_end=0.4, aero=False, start=sim.StartKind.REST))
    q = np.array([x[0] for x in res.q_pin])
    assert res.summary["stopped_because"] == "t_end reached"
    assert q.min() < law.lower - asm.STOP_ONSET  # it reaches the stop
    assert q.min() > law.lower - np.deg2rad(10.0)  # and does not swing through the wing (unstopped: -173 deg)
    assert q[np.argmin(q) :].max() > law.lower + 0.01  # it bounces back off
    assert res.summary["energy_residual_rel"] < 1e-3
    tau = np.array(res.joint_torques)[:, 0]
    # recorded as a spring's, k (theta - stop): negative on the lower stop, zero inside the limits
    assert tau.min() < -1.0 and np.abs(tau[q > law.lower]).max() == 0.0


def test_the_flared_hinge_turns_the_tip_nose_down_as_it_folds_up_and_the_viewer_draws_its_axis():
    spec = _spec()
    system = asm.build_system(spec)
    tree = system.tree
    j = tree.getJointId("hinge")
    axis = np.asarray(tree.joints[j].extract().axis, dtype=float)
    assert axis == pytest.approx([np.cos(FLARE), -np.sin(FLARE), 0.0], abs=1e-7)
    layout = scene.scene_layout(system, None)
    drawn = dict(layout.joints)["hinge"]
    assert drawn == pytest.approx(axis, abs=1e-12)
    # a positive hinge angle folds the tip up (its span rises by cos(flare) sin(theta)) and lowers its
    # leading edge (by sin(flare) sin(theta) per unit chord): the fold unloads the tip
    import pinocchio as pin

    theta = np.deg2rad(20.0)
    R = pin.AngleAxis(theta, axis).toRotationMatrix()
    assert (R @ [0.0, 1.0, 0.0])[2] == pytest.approx(np.cos(FLARE) * np.sin(theta), rel=1e-6)
    assert (R @ [-1.0, 0.0, 0.0])[2] == pytest.approx(-np.sin(FLARE) * np.sin(theta), rel=1e-6)
    # and the model's free tip, in the air at 5 deg root incidence, floats up to where it carries no hinge
    # moment: folded up, the lift it sheds leaves the root bending moment below the locked wing's
    free = static.static_equilibrium(system).summary()
    locked = static.static_equilibrium(system, static.StaticOptions(angles={"hinge": 0.0})).summary()
    assert 10.0 < free["angles_deg"]["hinge"] < 25.0 and abs(free["hinge_moments_Nm"]["hinge"]) < 1e-9
    assert free["root_bending_moment_Nm"] < 0.7 * locked["root_bending_moment_Nm"]
    assert locked["hinge_moments_Nm"]["hinge"] < 0  # held down against the tip's lift


def test_the_gust_alleviation_study_runs_from_one_command_and_the_locked_wing_meets_its_quasi_steady_limit(
    tmp_path, capsys
):
    import json

    from pinflex import cli

    out, plot = tmp_path / "gust.json", tmp_path / "gust.png"
    assert cli.main(["verify", "gust", "--gradients", "1", "8", "--json", str(out), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "ratio free" in text and "gates: all 3 passed" in text
    data = json.loads(out.read_text())
    assert plot.stat().st_size > 10_000
    for key in ("alleviation_ratio", "peak_incremental_root_bending_moment_Nm", "peak_hinge_rotation_deg",
                "peak_incremental_tip_displacement_m", "runs", "quasi_steady", "checks", "passed"):  # fmt: skip
        assert key in data
    assert data["passed"] and data["gradients_m"] == [1.0, 8.0]
    # the gust's peak is scaled as CS-25 scales it: W_ref (H / H_ref)^(1/6)
    assert data["gust_velocity_m_s"] == pytest.approx([1.5 * (1 / 8) ** (1 / 6), 1.5], rel=1e-12)
    # independent of the time integration, wake and gust field: in the 16 m gust the locked wing's incremental
    # root moment is the static equilibrium's in the air turned by the gust's peak (measured +0.03%; +0.4% with the wake shed half a step later)
    assert abs(data["quasi_steady"]["rel"]) < 0.02
    # the locked hinge is held, the free and sprung ones fold up in the gust; the free hinge sheds the most root
    # moment in the long gust (measured 0.538, sprung 0.759), none in the short one (1.13: the tip first lags
    # the bending inner wing, nose up through the flare, before it folds up)
    rot = data["peak_hinge_rotation_deg"]
    assert rot["locked"] == [0.0, 0.0] and 5.0 < rot["sprung"][1] < rot["free"][1] < 30.0
    ratio = data["alleviation_ratio"]
    assert ratio["free"][1] == pytest.approx(0.537, abs=0.02) and ratio["sprung"][1] == pytest.approx(0.758, abs=0.02)
    assert ratio["free"][1] < ratio["sprung"][1] < 0.85 < 1.0 < ratio["free"][0]
    assert max(r["energy_residual_rel"] for case in data["runs"].values() for r in case) < 1e-3


def test_a_segment_too_short_for_its_route_is_named_once_in_the_error():
    text = HINGED.read_text().replace('name="tip_spar" link="tip" section="spar" elements="6"',
                                      'name="tip_spar" link="tip" section="spar" elements="4"')  # fmt: skip
    with pytest.raises(sim.SimulationError) as err:
        sim.build_model(asm.build_system(io.loads_model(text, "h.urdf")), sim.SimulationOptions(t_end=0.01))
    message = str(err.value)
    assert message.startswith("h.urdf: beam 'tip_spar': route H2: condensed=21 directions asked, between 1 and the 18")
    assert message.count("tip_spar") == 1
