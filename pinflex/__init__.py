"""pinflex: aeroelastic simulation of morphing, flexible, multibody aircraft on Pinocchio.

Modules follow the paper's dependency chain (DESIGN.md section 2): :mod:`pinflex.lie`
(SE(3) toolkit), :mod:`pinflex.poly` (truncated polynomial maps), :mod:`pinflex.element`
(element-local coordinates ``d`` and ``sigma`` and their finite-order cards).
"""

__version__ = "0.1.0"
