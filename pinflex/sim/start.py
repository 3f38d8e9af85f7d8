"""The start of a coupled run from its static aeroelastic equilibrium (``SimulationOptions.start``).

A run that starts at rest switches the air on at ``t = 0``: an impulsive start, whose transient (the
wing falling under gravity, Wagner's lift build-up, the starting vortex) is seldom the question. A
static start puts the run where the aircraft already flies at its initial joint angles:

1. the structure at the static aeroelastic equilibrium of :func:`pinflex.sim.static.static_equilibrium`
   (the driven joints at their law's angle at ``t = 0``, the free and spring joints at their own
   equilibrium, gravity as the run has it), at rest;
2. the vortex lattice in its discrete steady state on that deformed surface: the wake the run's
   prescribed wake would have after a long steady flight, ``wake_rows`` rows of ``U dt`` along the
   free stream from the trailing edge, each carrying the trailing-edge circulation, and the bound
   circulation that solves the no-penetration condition with that wake,
   ``(A_b + A_w K) Gamma_0 = -n . U`` (``K`` picks the trailing-edge rings; :func:`steady_wake`);
   its circulation history is ``Gamma_0`` twice, so the first step's ``dGamma/dt`` is second order.

The static solve uses the steady lattice with one wake row 1 km long; the run's wake is truncated at
``wake_rows`` rows (the longer of 20 chords and 1.5 spans by default, :data:`pinflex.sim.model.WAKE_SPANS`),
whose loads differ by a few parts in a thousand, enough to set the retained modes the step does not
resolve ringing for the whole run (Newmark's rule does not damp them). So Newton then solves the run's
own equations at rest with the loads of its discrete steady state, to the run's tolerance: the run starts
in its equilibrium. A correction is shortened (halved, down to a sixteenth) until it passes Deuflhard's
natural monotonicity test (the static solve's; the stiff axial rows of a full-order beam veto a plain
residual test). The static tangent is kept while the iteration contracts by 4 or more a step and renewed
where it does not: across a large correction (a wake much shorter than the static solve's) a full-order
beam's stiff rows curve, so the chord iteration on the first tangent stalls at a residual above the static
state's. The run starts from the iterate of least residual.
``AUTO`` starts static where the root is fixed, no initial coordinates are given,
and the air at the undeformed state (a normal wash on the surface) or gravity loads the structure.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .. import assembly as asm
from ..aero import statespace as ss
from ..aero import uvlm as uv
from ..errors import InputError, InputWarning, NumericalFailure
from ..spec import RootKind
from .model import SimulationError, SimulationModel, StartKind, initial_tree
from .state import aero_loads, assemble_residual, extended_state, surface_states

__all__ = ["StaticStart", "starts_static", "steady_wake", "static_start"]


@dataclass(frozen=True, eq=False)
class StaticStart:
    """The state a static start hands to :func:`pinflex.sim.initial_state`.

    Attributes
    ----------
    q : ndarray (nq,)
        The tree at the equilibrium (its free and spring joints at their equilibrium angles).
    r : ndarray (nr,)
        The elastic coordinates at the equilibrium.
    uvlm : pinflex.aero.uvlm.UVLMResult or None
        One UVLM step of the frozen steady state: its loads are the loads at ``t = 0``.
    restart : tuple or None
        ``(Wake, Gamma_0, Gamma_0)``, where the run's first UVLM step restarts.
    iterations : int
        Newton iterations of the static solve.
    """

    q: np.ndarray
    r: np.ndarray
    uvlm: object
    restart: tuple | None
    iterations: int


def starts_static(model: SimulationModel) -> bool:
    """Whether ``model``'s run starts from the static equilibrium (resolves ``StartKind.AUTO``).

    Raises
    ------
    SimulationError
        ``StartKind.STATIC`` asked on a free-flying root (its equilibrium needs a trim), or with
        initial coordinates.
    """
    o, spec = model.options, model.system.spec
    if o.start is StartKind.REST:
        return False
    fixed = spec.root is RootKind.FIXED
    if o.start is StartKind.STATIC:
        if not fixed:
            raise SimulationError(f"{spec.path}: --start static needs a fixed root (a free aircraft needs a trim)")
        if o.initial_coordinates:
            raise SimulationError(f"{spec.path}: --start static and initial coordinates exclude each other")
        return True
    if not fixed or o.initial_coordinates:
        return False
    if model.gravity is not None and np.any(model.gravity):
        return True
    if model.lattice is None:
        return False
    q, v, _ = initial_tree(model.tree, model.roles)
    zeros = np.zeros(model.nr)
    ext = extended_state(model, q, v, zeros, zeros)
    b = ss.normalwash(model.lattice, model.flight, surface_states(model, ext, t=0.0))
    return bool(np.abs(b).max() > 1e-12 * np.linalg.norm(model.flight.velocity))


def steady_wake(model: SimulationModel, states: list) -> tuple[uv.Wake, np.ndarray]:
    """The UVLM's discrete steady state on the surfaces' ``states``: the prescribed wake of
    ``model.wake_rows`` rows from the trailing edge (:func:`pinflex.aero.uvlm.wake_row_distances` times
    ``U dt``) with the trailing-edge circulation,
    and the bound circulation ``Gamma_0 (R,)`` that solves the no-penetration condition with it."""
    lat, dt, rows = model.lattice, model.options.dt, int(model.wake_rows)
    U = np.asarray(model.flight.velocity, dtype=float)
    geom = uv.lattice_geometry(lat, states)
    T = lat.te_segment_nodes.shape[0]
    Aw = ss.frozen_wake_aic(lat, geom, U, dt, rows).reshape(lat.n_rings, rows, T).sum(axis=1)
    A = uv.bound_aic(lat, geom)
    A[:, lat.te_rings] += Aw  # every wake ring carries its trailing-edge ring's strength
    b = -np.einsum("ri,ri->r", geom.n_O, U - geom.V_O)
    gamma = np.linalg.solve(A, b)
    te = geom.nodes[lat.te_nodes]
    nodes = te[None] + (uv.wake_row_distances(rows)[:, None, None] * dt) * U
    return uv.Wake(nodes=nodes, gamma=np.tile(gamma[lat.te_rings], (rows, 1))), gamma


def static_start(model: SimulationModel) -> StaticStart:
    """The static aeroelastic equilibrium of ``model`` at its initial joint angles, with the lattice's
    discrete steady state there (see the module notes).

    Raises
    ------
    pinflex.sim.static.StaticEquilibriumError
        No static equilibrium (past divergence, or Newton did not converge): the run cannot start
        static (``--start rest`` starts it impulsively).
    """
    from . import static as st  # static builds on the simulation model

    o = model.options
    aero = st.StaticAero.UVLM if model.lattice is not None else st.StaticAero.NONE
    # to the run's own tolerance: the equations at t = 0 need hold no better than every step's
    options = st.StaticOptions(
        aero=aero, gravity=o.gravity, full_order=o.full_order, tolerance=o.tolerance, load_transfer=o.load_transfer
    )
    with warnings.catch_warnings():  # the run has warned of its input already
        warnings.simplefilter("ignore", InputWarning)
        try:
            result = st.static_equilibrium(model.system, options)
        except st.StaticEquilibriumError as exc:
            raise st.StaticEquilibriumError(f"{exc}; --start rest starts the run impulsively instead") from exc
    q, r = result.evaluation.q, result.evaluation.r
    if model.lattice is None:
        return StaticStart(q, r, None, None, result.iterations)
    # the static solve's steady lattice has one wake row 1 km long; the run's wake is truncated: Newton
    # on the run's own equations at rest with the loads of its discrete steady state, on the static
    # tangent, renewed where the iteration slows (module notes), so the run starts in equilibrium
    # (corrections on Deuflhard's natural monotonicity test; the run starts from the iterate of least
    # residual: a short wake, a few chords, may be too far from the static solve's for any tangent)
    problem, u = result.problem, result.u.copy()
    rows = np.concatenate([problem.joint_unknowns, model.nv + np.arange(model.nr)]).astype(int)
    lu, fresh, iterations = None, False, result.iterations
    q, r = st.configuration(problem, u)
    current = best = (q, r) + _at_rest(model, q, r)
    size = float(np.abs(best[4].rows[rows]).max(initial=0.0))
    for _ in range(_POLISH_ITERATIONS):
        res = current[4]
        R = res.rows[rows]
        if not len(R) or np.abs(R).max() <= o.tolerance * res.scale(rows):
            break
        if lu is None:
            lu, fresh = sla.lu_factor(st.tangent(problem, u)), True
        du, taken = -sla.lu_solve(lu, R), None
        norm = float(np.linalg.norm(du))
        for step in _POLISH_STEPS:  # backtracking on Deuflhard's natural monotonicity test (as the static solve)
            trial = u + step * du
            q, r = st.configuration(problem, trial)
            try:
                candidate = (q, r) + _at_rest(model, q, r)
            except (NumericalFailure, InputError, ArithmeticError):  # a state the maps refuse: shorter
                continue
            simplified = float(np.linalg.norm(sla.lu_solve(lu, candidate[4].rows[rows])))
            if simplified <= (1.0 - 0.25 * step) * norm:
                taken = (trial, candidate, simplified / norm)
                break
        if taken is None:
            if fresh:
                break
            lu = None  # a tangent from an earlier iterate: renew it here and try again
            continue
        u, current, contraction = taken
        iterations += 1
        fresh = False
        if contraction > _POLISH_RENEWAL:  # the chord iteration has slowed (a full-order beam's stiff axial
            lu = None  # rows curve across a large correction): Newton's tangent at the new iterate
        new_size = float(np.abs(current[4].rows[rows]).max())
        if new_size < size:  # the run starts from the state of least residual the iteration found
            best, size = current, new_size
    q, r, ur, restart, _ = best
    return StaticStart(q, r, ur, restart, iterations)


_POLISH_ITERATIONS = 12
_POLISH_RENEWAL = 0.25  # the natural contraction above which the tangent is renewed
_POLISH_STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625)


def _at_rest(model: SimulationModel, q: np.ndarray, r: np.ndarray):
    """One UVLM step of the lattice's discrete steady state at ``(q, r)`` at rest, its restart, and the
    run's equations there with its loads: ``(UVLMResult, restart, Residual)``."""
    zeros, v = np.zeros(model.nr), np.zeros(model.nv)
    ext = extended_state(model, q, v, r, zeros)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    states = surface_states(model, ext, kin, t=0.0)
    wake, gamma = steady_wake(model, states)
    ur = uv.simulate_uvlm(model.lattice, model.flight, lambda t: states, 1, model.uvlm_options,
                          restart=(wake, gamma, gamma))  # fmt: skip
    res = assemble_residual(model, q, v, v, zeros, ext, aero_loads(model, kin, ur.loads[-1]), None, kin)
    return ur, (wake, gamma, gamma), res
