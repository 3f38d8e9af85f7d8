"""pinflex's compiled kernels (numba), shared by the layers below, and the machinery that loads them.

The subpackage sits right below :mod:`pinflex.errors` in the layering: its modules import only
numpy, numba, threadpoolctl and the standard library, and every other layer may use them.

* :mod:`pinflex.kernels.se3` -- the SE(3) into-kernels (``Exp``, ``dexp``, ``Log``, adjoints, pose
  products) of one twist or pose, the algebra :mod:`pinflex.lie` batches;
* :mod:`pinflex.kernels.section` -- the element section maps (eq:d_exact, eq:sigma_exact,
  eq:sigma_operators) of :mod:`pinflex.element`, the assembly and the attachment;
* :mod:`pinflex.kernels.biot_savart` -- the induced velocity of straight vortex segments of
  :mod:`pinflex.aero.biot_savart`;
* :mod:`pinflex.kernels.threads` -- the thread policy: one setting for numba and BLAS
  (``PINFLEX_THREADS``), one thread for a call below its kernel's measured size of work.

A kernel is declared with its one signature next to it (:func:`kernel`): its machine code is
loaded from numba's cache (or compiled) when its module is imported, so that a simulation's first
step does not stall on it, and :data:`LOADED_KERNELS` records it (the tests check that a run calls
each kernel with exactly these types, so that no call compiles or loads another specialization).
"""

from __future__ import annotations

import numba

__all__ = ["LOADED_KERNELS", "TYPE_CODES", "kernel", "signature_types"]

TYPE_CODES = {"f": numba.types.float64, "i": numba.types.int64, "b": numba.types.int8, "?": numba.types.boolean}
"""The type codes of a kernel signature: ``f``, ``i``, ``b``, ``?`` for float64, int64, int8, bool."""

LOADED_KERNELS: list = []
"""``(dispatcher, argument types)`` of every kernel :func:`kernel` loaded, in import order."""


def signature_types(signature: str) -> tuple:
    """The numba argument types of a signature string.

    Parameters
    ----------
    signature : str
        Argument types separated by spaces: ``f``, ``i``, ``?`` for a float64, int64 or bool
        scalar; ``f2``, ``i1``, ``b1`` ... for a C-contiguous float64, int64 or int8 array of that
        many dimensions, with ``r`` appended for a read-only one (``f3r``).

    Returns
    -------
    tuple of numba types
    """
    args = []
    for code in signature.split():
        base = TYPE_CODES[code[0]]
        args.append(base if len(code) == 1 else numba.types.Array(base, int(code[1]), "C", readonly=code.endswith("r")))
    return tuple(args)


def kernel(signature: str, **options):
    """Decorator: ``numba.njit(cache=True, **options)`` and the machine code of one signature loaded now.

    pinflex's kernels take one array type each (C-contiguous float64 or integer arrays), so their
    code is loaded when their module is imported rather than on the first call (about 0.1 s for a
    simulation step's kernels, from numba's cache).

    Parameters
    ----------
    signature : str
        The kernel's argument types (:func:`signature_types`), e.g. ``"f2 f3 ?"``.
    **options
        Further ``numba.njit`` options (``parallel=True``, ``fastmath=True``, ...).

    Examples
    --------
    >>> @kernel("i1 i1 f2 f2")  # doctest: +SKIP
    ... def monomials_kernel(pred, var, zt, out): ...
    """
    args = signature_types(signature)

    def decorate(fn):
        dispatcher = numba.njit(cache=True, **options)(fn)
        dispatcher.compile(args)
        LOADED_KERNELS.append((dispatcher, args))
        return dispatcher

    return decorate
