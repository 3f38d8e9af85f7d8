"""Section poses along a deformed curved element from the exact sigma and from its degree-3 card.

Run: python examples/section_poses.py
"""

import numpy as np

from pinflex import element, lie

# a 0.5 m element bent by 0.6 rad in its x-y plane, starting at the origin
d0 = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.6])
G_a0 = np.eye(4)
# end a twisted by 0.05 rad, end b lifted by 2 cm: endpoint perturbations (right, body-frame)
qa = np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0])
qb = np.array([0.0, 0.0, 0.02, 0.0, -0.03, 0.0])
r = element.chart_from_endpoints(d0, qa, qb)
z = np.concatenate([qa, r])

card = element.build_card(d0, degree=3)
print(" lam   section position (exact)           |card - exact| (m)")
for lam in np.linspace(0.0, 1.0, 5):
    sigma = element.section_coordinate(d0, qa, qb, lam)
    G = G_a0 @ lie.exp(lam * d0) @ lie.exp(sigma)  # G_e = G_e^0(lam) Exp(sigma)
    G_card = G_a0 @ lie.exp(lam * d0) @ lie.exp(card.sigma(lam)(z))
    err = np.linalg.norm(G_card[:3, 3] - G[:3, 3])
    print(f"{lam:4.2f}   {np.array2string(G[:3, 3], precision=5):34s} {err:.2e}")

K = np.diag([1e7, 4e6, 4e6, 50.0, 80.0, 800.0])  # EA, GA_y, GA_z (N), GJ, EI_y, EI_z (N m^2)
print(f"strain energy of the element: {element.element_potential(d0, qa, qb, K, 0.5):.4f} J")
