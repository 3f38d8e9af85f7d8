"""The main job from Python: the three-segment wing folds from 0 to 60 degrees in 1 s at 20 m/s.

The same run as ``pinflex simulate models/folding_wing.urdf --out out/folding_wing``: flexible
segments on their H2 routes, each fold joint carried by the tip of the segment before it, the UVLM
strongly coupled. Run: python examples/folding_wing.py  (PINFLEX_T_END=0.1 for a short run)
"""

import os
from pathlib import Path

import numpy as np

from pinflex import assembly, io, sim

spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf")
system = assembly.build_system(spec)
print("components:", [c.name for c in system.components], "ports:", [system.model.names[p.joint] for p in system.ports])
for name, law in spec.joint_laws.items():
    print(
        f"joint {name}: {law.kind.value} from {np.degrees(law.start_angle):.0f} to {np.degrees(law.end_angle):.0f} deg"
    )

options = sim.SimulationOptions(dt=0.005, t_end=float(os.environ.get("PINFLEX_T_END", "1.0")))
result = sim.simulate(system, options)

s = result.summary
print(f"{s['steps']} steps in {s['wall_s']:.1f} s (realtime factor {s['realtime_factor']:.3f}): {s['stopped_because']}")
print(
    f"max tip deflection {s['max_tip_deflection_m'] * 1000:.2f} mm, energy_residual_rel {s['energy_residual_rel']:.1e}"
)
print("peak actuator torques (N m):", {k: round(v, 3) for k, v in s["joint_torque_peak_Nm"].items()})
t, q = np.array(result.t), np.degrees(np.array(result.q_pin))
for i in np.linspace(0, len(t) - 1, 5).astype(int):
    print(
        f"  t = {t[i]:.3f} s: fold angles {np.round(q[i], 2)} deg, tip deflection {result.tip_deflection[i] * 1000:.2f} mm"
    )
