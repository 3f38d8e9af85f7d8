"""The errors pinflex raises: one base class, and a split between bad input and a run's numerical failure.

Every error pinflex raises on purpose derives from :class:`PinflexError`. Two families sit under it:

- :class:`InputError` (also a ``ValueError``): something the user declared cannot be built or evaluated
  as given: a model file, a beam, a planform, options. The message names the file, element and value.
- :class:`NumericalFailure` (also an ``ArithmeticError``): a run that was set up correctly stopped
  because its numbers did: no convergence, a singular step, a chart leaving its domain, a non-finite
  state. :func:`pinflex.sim.simulate` turns exactly these into ``summary["stopped_because"]`` and keeps
  what it computed; any other exception (a programming error, an exception raised by a user's observer
  or control law) propagates.

The layer modules define their own classes under these (``pinflex.io.ModelFileError``,
``pinflex.aero.uvlm.AeroDivergenceError``, ...), so ``except pinflex.PinflexError`` catches them all.

:class:`InputWarning` is input that is legitimate but suspect (a flight speed beyond the incompressible
vortex lattice, a prescribed motion shorter than a few steps): the run goes on, the warning is issued
through :mod:`warnings` and listed under ``warnings`` in ``summary.json``.
"""

from __future__ import annotations

__all__ = ["PinflexError", "InputError", "NumericalFailure", "InputWarning"]


class PinflexError(Exception):
    """Base class of every error pinflex raises on purpose."""


class InputError(PinflexError, ValueError):
    """Input that cannot be built or evaluated as declared (the message names the file, element and value)."""


class NumericalFailure(PinflexError, ArithmeticError):
    """A correctly declared computation whose numbers failed: no convergence, a singular step, a chart
    leaving its domain, a non-finite state. A run stops on it with a diagnosis and keeps its results."""


class InputWarning(UserWarning):
    """Input that can run but whose answer is suspect; its message names the element, the value and why."""
