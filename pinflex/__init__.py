"""pinflex: aeroelastic simulation of morphing, flexible, multibody aircraft on Pinocchio.

The layers follow the paper's dependency chain (``docs/design.md`` section 2): :mod:`pinflex.lie`
(SE(3) toolkit), :mod:`pinflex.poly` (truncated polynomial maps), :mod:`pinflex.element`
(element-local coordinates ``d`` and ``sigma`` and their finite-order cards), :mod:`pinflex.beam`,
:mod:`pinflex.reduction` and :mod:`pinflex.routes` (static condensation and reduced coordinates),
:mod:`pinflex.attachment` and :mod:`pinflex.aero` (surfaces and the vortex lattice),
:mod:`pinflex.spec`, :mod:`pinflex.io` and :mod:`pinflex.assembly` (model files on Pinocchio's tree),
:mod:`pinflex.sim` (the coupled step and runs) and :mod:`pinflex.viz`. Every error pinflex raises
derives from :class:`PinflexError` (:mod:`pinflex.errors`).
"""

from .errors import InputError, NumericalFailure, PinflexError

__version__ = "0.1.0"
__all__ = ["PinflexError", "InputError", "NumericalFailure", "__version__", "set_threads", "threads"]


def __getattr__(name: str):
    """``pinflex.set_threads`` and ``pinflex.threads``: the thread policy (:mod:`pinflex.kernels.threads`),
    imported on first use so that ``import pinflex`` stays light."""
    if name in ("set_threads", "threads"):
        from .kernels import threads as policy

        return getattr(policy, name)
    raise AttributeError(f"module 'pinflex' has no attribute {name!r}")
