"""A large-deflection cantilever: statics under a dead tip load, linear modes, and a short free vibration.

Run: python examples/cantilever.py
"""

import numpy as np

from pinflex import beam

# the aluminium strip of the paper's Table 1: 1 m x 30 mm x 6 mm
b, h = 0.03, 0.006
section = beam.Section.from_properties(
    E=70e9, nu=0.33, A=b * h, Iy=b * h**3 / 12, Iz=h * b**3 / 12, J=1.3e-9, rho=2700.0
)
model = beam.straight_beam("strip", length=1.0, n_elements=15, section=section)

# statics: 30 N along the thickness direction at the tip, applied in load steps by Newton's method
static = beam.solve_static(
    model, [beam.NodalLoad(node=15, force=(0.0, 0.0, 30.0))], beam.StaticOptions(initial_steps=4)
)
print("tip position under 30 N (m):", np.round(static.poses[-1, :3, 3], 5), f"({static.iterations} Newton iterations)")

# linear modes about the undeformed state
modes = beam.linear_modes(model, n_modes=4)
print("first natural frequencies (Hz):", np.round(modes.frequencies_hz, 3))

# release the load and integrate 0.1 s of free vibration (energy-conserving implicit midpoint)
free = beam.simulate_dynamics(model, lambda t: [], beam.DynamicOptions(dt=1e-3, t_end=0.1), initial_poses=static.poses)
energy = free.kinetic + free.strain
print(
    f"tip z after 0.1 s: {free.poses[-1, -1, 2, 3]:.4f} m, energy drift {abs(energy[-1] - energy[0]) / energy[0]:.1e}"
)
