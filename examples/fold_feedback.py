"""Drive the simulator one step at a time: a feedback law holds a free fold joint at a commanded angle.

The folding wing of the main job, with its first fold joint free (no prescribed law) and the second
locked. The script owns the loop: each step it sets the command (a smooth fold from 0 to 20 degrees
in 0.4 s, then held), and :func:`pinflex.sim.step` advances the coupled system (flexible segments on
their H2 routes, the UVLM at 20 m/s) under a PD law on the measured hinge angle and rate. The law
is passed as a function of the state, so the step evaluates it on the state it solves for, as it
does a joint spring: a hinge on the flexible tip of a segment has a light, fast relative mode (the
tip turns under the hinge torque), which a torque held over a 5 ms step would drive unstable. The
energy balance closes with the controller's work (the ledger's ``external`` term).

Run: python examples/fold_feedback.py  (PINFLEX_T_END=0.2 for a short run)
"""

import dataclasses
import os
from pathlib import Path

import numpy as np

from pinflex import assembly, io, sim
from pinflex.spec import JointLaw, JointLawKind

spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing_level.urdf")
laws = {"fold1": JointLaw("fold1", JointLawKind.FREE), "fold2": JointLaw("fold2", JointLawKind.LOCKED)}
system = assembly.build_system(dataclasses.replace(spec, joint_laws=laws))

model = sim.build_model(system, sim.SimulationOptions(dt=0.005, t_end=float(os.environ.get("PINFLEX_T_END", "1.0"))))
state = sim.initial_state(model)
joint = model.tree.getJointId("fold1")
iv = model.tree.joints[joint].idx_v

command = np.radians(20.0)  # rad
kp, kd = 400.0, 12.0  # N m/rad, N m s/rad


def commanded(t):
    """The fold command (rad): a quintic smooth step from 0 to ``command`` over 0.4 s, then held."""
    s_ = min(t / 0.4, 1.0)
    return command * (10 * s_**3 - 15 * s_**4 + 6 * s_**5)


def pd(t, q, v):
    """Hinge torque from the measured angle and rate of fold1 (N m on the tree's velocity coordinates)."""
    tau = np.zeros(model.nv)
    tau[iv] = kp * (commanded(t) - assembly.joint_angle(model.tree, q, joint)) - kd * v[iv]
    return tau


angles, torques, errors = [], [], []
for _ in range(model.n_steps):
    state, record = sim.step(model, state, joint_torques=pd)
    angles.append(assembly.joint_angle(model.tree, state.q, joint))
    torques.append(pd(state.t, state.q, state.v)[iv])
    errors.append(angles[-1] - commanded(state.t))

first = sim.initial_state(model).record
W = record.works
energy = record.kinetic + record.strain - first.kinetic - first.strain
work = W.total  # aerodynamic, actuator, gravity, joint-spring and controller work
print(f"{model.n_steps} steps to t = {state.t:.3f} s")
print(f"fold1: command {np.degrees(command):.1f} deg, final {np.degrees(angles[-1]):.2f} deg, "
      f"largest tracking error {np.degrees(np.abs(errors)).max():.2f} deg")  # fmt: skip
print(f"hinge torque: final {torques[-1]:.3f} N m, peak {np.abs(torques).max():.3f} N m")
print(f"energy balance: E - E0 = {energy:.6f} J, work = {work:.6f} J (controller {W.external:.6f} J)")
