"""Build the degree-1..5 cards of one curved, twisted element and watch the error fall as h^(N+1).

Run: python examples/element_cards.py
"""

import numpy as np

from pinflex import element

d0 = np.array([0.25, 0.0, 0.0, 0.2, -0.3, 0.4])  # reference relative log of a 0.25 m element
rng = np.random.default_rng(1)
zbar = rng.normal(size=12)
zbar /= np.linalg.norm(zbar)  # direction of the endpoint perturbation z = (q_a, r)

print(" h       " + "  ".join(f"N={n}      " for n in range(1, 6)))
cards = [element.build_card(d0, n) for n in range(1, 6)]
for h in [0.1, 0.05, 0.025]:
    z = h * zbar
    qa, qb = z[:6], element.endpoints_from_chart(d0, z[:6], z[6:])
    exact = element.relative_log(d0, qa, qb) - d0
    errors = [np.linalg.norm(card.delta_d(z) - exact) for card in cards]
    print(f"{h:<8.3f}" + "  ".join(f"{e:.3e}" for e in errors))
