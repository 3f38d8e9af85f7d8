"""Coupled time simulation of a system: the Pinocchio tree, flexible components (full order or reduced), UVLM.

Unknowns: the accelerations of the tree's free degrees of freedom (a free-flying root, joints with
a ``free`` or ``spring_damper`` law) and of every component's elastic coordinates; joints with a
``prescribed`` law follow it, joints with a ``locked`` law or none stay at their angle, and the
actuator torques that impose them are recorded. A component's elastic coordinates are the nodal
coordinates ``x`` of its free nodes (route ``full``) or the retained coordinates ``q`` of its
reduction route, ``x = X(q)`` (``linear``, ``H2``, ``H2+H3``; eq:H2, eq:H23): the equations are
then projected on the route's tangent ``J_h = DX`` (eq:manifold_tangent) with
``x_dot = J_h q_dot``, ``x_ddot = J_h q_ddot + (dJ_h/dt) q_dot``, so the reduced mass is the
manifold-corrected ``J_h^T M_x J_h`` (eq:reduced_lagrangian_manifold) and the potential is the
strain energy on the route, ``U(X(q))``.

Equations (Euler-Lagrange-d'Alembert, on the unknown rows, with ``T = diag(I, J_h1, ...)``)

    ``T^T ( M(z) z_ddot + b(z, z_dot) + [0; grad_x U] - Q_aero - Q_gravity - Q_joints ) = 0``

with :func:`pinflex.assembly.system_mass_matrix` and :func:`pinflex.assembly.system_bias_forces` (one
batch: :func:`pinflex.assembly.system_inertial_terms`),
the strain-energy gradient ``dexp_{-x_k}^T f_k``, the aerodynamic loads pulled back through the
attachment, gravity (:func:`pinflex.assembly.gravity_forces`) and the spring-damper joints'
``-k (theta - rest) - c theta_dot``; the same rows at the prescribed joints are the actuator
torques. Time: Newmark's average-acceleration rule (second order, no numerical damping); the tree's
configuration advances on its group, ``q_{n+1} = q_n (+) (dt v_n + dt^2/4 (a_n + a_{n+1}))``
(``pin.integrate``), so a free-flying root keeps a unit quaternion. Coupling: monolithic in the
step (strong, implicit): the unknown accelerations solve the structure's equations with the loads
of the UVLM advanced to ``t_{n+1}`` on the same iterate, so every evaluation of the residual is one
UVLM step (restarted from the wake at ``t_n``, with the circulation history that keeps its
``dGamma/dt`` second order) and one evaluation of the structure. The iteration is quasi-Newton
on a carried step Jacobian: the exact one by forward differences (the structure's tangent
``T^T M T + dt c/2 + dt^2/4 K`` for large systems), formed at the first step and renewed after a
step that needed more than three evaluations or after the second step in a row that needed three. Each step starts from it with its leading term, the
reduced mass ``T^T M T``, taken at the step's first iterate instead of where it was formed (a
folding wing's inertia moves with the fold angles), and Broyden's rank-one updates correct it
within the step. Where an iterate does not halve the residual, the step returns to its best iterate with the
structure's own tangent, then with the exact Jacobian by forward differences. The step is second
order and implicit in the coupling, which keeps it stable where the air's apparent mass is a
sizeable part of a light structure's (a loosely coupled step diverges there).

Acceptance. A step ends where an evaluated iterate meets the tolerance, or, after its first
evaluation, on the estimate of simplified Newton methods (Hairer and Wanner's stopping rule with the
contraction carried between steps): the first correction ``dA = -J^-1 F`` is accepted without a new
evaluation where ``theta |F| <= tol``, with ``theta`` the largest residual ratio after / before the
first correction measured on the last five steps that evaluated it from the carried Jacobian (at
least ``1e-4``, so a first residual above 1e4 tolerances is always evaluated; a measuring step at
least every ninth; the measurements are dropped when the Jacobian is renewed, and it is renewed
when the UVLM's ``dGamma/dt`` turns second order at the third step). The correction moves the
velocities by ``dt/2 dA`` and the positions only by ``dt^2/4 dA``, so the UVLM step is solved
again with the new surface rates on the iterate's positions and wake
(:func:`pinflex.aero.uvlm.resolve_rates`: its circulation and wake carry on to the next step);
the strain energy and the joint springs are evaluated at the new state, and the actuator torques
take the inertial and aerodynamic parts of the change. A step of the default run takes 1.3
evaluations on average (2.17 when every accepted iterate is evaluated; 169 of its 200 steps are
accepted on the estimate), on the solution converged to 1e-9 to 5e-7 in the coordinates and 1e-6
in the torques; the free-flying wing and the HALE wing stay within 3e-7 and 4e-9 of theirs.

Energy bookkeeping: kinetic and strain energy against the work of the aerodynamic loads, gravity,
the joints' springs and dampers and the actuators (trapezoidal in time);
``energy_residual_rel`` is the largest imbalance over the run relative to the largest energy or
work (eq:mechanical_energy_rate). Results are appended to ``history.csv`` as the run goes and
``summary.json`` is written at the end or when the run stops early, with the reason.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numba
import numpy as np
from scipy.linalg import block_diag
from threadpoolctl import ThreadpoolController

from . import assembly as asm
from . import beam as bm
from . import element as el
from . import lie, poly
from . import reduction as rd
from .aero import lattice as la
from .aero import uvlm as uv
from .errors import InputError
from .poly import Poly

_EXACT_UNKNOWNS = 24  # up to this many unknowns, the carried step Jacobian is the exact one
_VERIFY_EVERY = 8  # a step accepted on the estimate is followed within this many steps by a measured one
_MIN_CONTRACTION = 1e-4  # the estimate's floor: a first residual above 1e4 tolerances is always evaluated
_CONTRACTION_MEMORY = 5  # the estimate takes the largest of this many last measured contractions
__all__ = [
    "SimulationOptions",
    "SimulationResult",
    "SimulationError",
    "ElasticCoordinates",
    "elastic_coordinates",
    "expand_all",
    "route_cache_dir",
    "StepSnapshot",
    "simulate",
]


class SimulationError(InputError):
    """A system the simulator cannot run as declared (names the joint or component)."""


@dataclass(frozen=True)
class SimulationOptions:
    """Time stepping and physics switches.

    Attributes
    ----------
    dt, t_end : float
        Time step and end time (s).
    aero : bool
        Couple the UVLM (prescribed wake).
    gravity : bool
        Apply the model file's gravity (``<pinflex:flight gravity=...>``) to the tree and the components.
    full_order : bool
        Ignore the model file's reduction routes and integrate every component in its nodal coordinates.
    wake_rows : int or None
        Wake truncation (rows); default 20 chords of wake.
    tolerance : float
        The step's equations hold to this fraction of their largest force term (inertial, elastic,
        aerodynamic, gravity, joint); with aerodynamics the loads are those of the same iterate, so the
        coupling converges to the same tolerance.
    max_iterations : int
        Residual evaluations per step (each one UVLM step with aerodynamics on).
    initial_coordinates : dict of component name -> ndarray
        Initial elastic coordinates (e.g. a deflected state to release): nodal ``(N - 1, 6)`` for a
        full-order component, the route's ``(m,)`` retained coordinates otherwise.
    accept_estimated : bool
        Accept a step's first quasi-Newton correction without evaluating the residual there where
        the contraction measured on recent steps puts that residual within the tolerance (see the
        module notes); ``False`` evaluates every accepted iterate.
    """

    dt: float = 0.005
    t_end: float = 1.0
    aero: bool = True
    gravity: bool = True
    full_order: bool = False
    wake_rows: int | None = None
    tolerance: float = 1e-6
    max_iterations: int = 30
    initial_coordinates: dict = field(default_factory=dict)
    accept_estimated: bool = True


@dataclass
class SimulationResult:
    """Time histories (one row per step) and the summary.

    ``q_pin, v_pin`` are the file tree's Pinocchio configuration and velocity, ``x, x_dot`` the
    elastic coordinates of all components and their rates (concatenated; reduced where a route is
    used), ``joint_torques (nv,)`` the actuator torque of
    prescribed and locked joints and the spring-damper torque ``k (theta - rest) + c theta_dot`` of
    spring joints (zero on free ones).
    """

    t: list
    q_pin: list
    v_pin: list
    x: list
    x_dot: list
    kinetic: list
    strain: list
    work_aero: list
    work_actuators: list
    work_gravity: list
    work_joints: list
    joint_torques: list
    tip_deflection: list
    summary: dict
    aero_force: list = field(default_factory=list)
    """World resultant of the aerodynamic panel forces ``(3,)`` per step (N); zeros without aerodynamics."""
    generalized_aero: list = field(default_factory=list)
    """Aerodynamic generalized forces ``(nv + nr,)`` per step on ``(v, r_dot)`` (N, N m)."""


@dataclass(frozen=True)
class StepSnapshot:
    """What an observer of :func:`simulate` sees after each accepted step (and at ``t = 0``).

    Attributes
    ----------
    t : float
        Time (s).
    q_ext : ndarray
        Configuration of the extended Pinocchio tree (``system.model``).
    nodal : list of ndarray, each (N, 6)
        Every component's nodal coordinates, root node included (zeros).
    loads : pinflex.aero.uvlm.AeroLoads or None
        The step's aerodynamic loads (its lattice geometry included); None without aerodynamics and at ``t = 0``.
    wake : pinflex.aero.uvlm.Wake or None
    root_poses : ndarray, shape (n_components, 4, 4), or None
        The components' root poses at ``q_ext`` where the simulator has them (observers reuse them).
    """

    t: float
    q_ext: np.ndarray
    nodal: list
    loads: object = None
    wake: object = None
    root_poses: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# elastic coordinates of the components
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ElasticCoordinates:
    """How one component's elastic state is parameterized (Model).

    Attributes
    ----------
    name : str
        The component (beam) name.
    beam : pinflex.beam.BeamModel
    route : pinflex.reduction.ReducedRoute or None
        ``None``: the nodal coordinates of the free nodes are the unknowns.
    """

    name: str
    beam: bm.BeamModel
    route: rd.ReducedRoute | None

    @property
    def n_nodal(self) -> int:
        return 6 * (self.beam.n_nodes - 1)

    @property
    def size(self) -> int:
        return self.n_nodal if self.route is None else self.route.tangent.shape[1]

    def expand(self, r: np.ndarray, r_dot: np.ndarray):
        """Nodal state of the component from its coordinates.

        Returns
        -------
        x, x_dot : ndarray (N - 1, 6)
            Nodal coordinates and rates of the free nodes.
        tangent : ndarray (6 (N - 1), size)
            ``dx/dr`` (identity at full order, ``J_h(r)`` on a route).
        curvature : ndarray (6 (N - 1),)
            ``(dJ_h/dt) r_dot``; a central difference along ``r_dot``, exact because ``J_h`` is a
            polynomial of degree at most 2.
        """
        return expand_all([self], [r], [r_dot])[0]


def expand_all(comps, rs, r_dots, *, curvature: bool = True) -> list:
    """:meth:`ElasticCoordinates.expand` of several components; those on one route share its
    polynomial evaluations (one batch of points per route, one monomial table for chart and tangent).

    Parameters
    ----------
    comps : sequence of ElasticCoordinates
    rs, r_dots : sequence of ndarray, each (size,)
        Each component's coordinates and rates (route coordinates, or nodal ones at full order).
    curvature : bool
        Also the curvature term; without it that entry is ``None`` (the tangent is evaluated at
        the points only, not at their neighbours along the rates).

    Returns
    -------
    list of tuple
        Per component ``(x (N - 1, 6), x_dot (N - 1, 6), tangent (6 (N - 1), size), curvature (6 (N - 1),))``
        as :meth:`ElasticCoordinates.expand`.
    """
    out = [None] * len(comps)
    groups: dict = {}
    for k, ec in enumerate(comps):
        r, rd = np.asarray(rs[k], dtype=float), np.asarray(r_dots[k], dtype=float)
        if ec.route is None:
            out[k] = (
                r.reshape(-1, 6),
                rd.reshape(-1, 6),
                np.eye(ec.n_nodal),
                np.zeros(ec.n_nodal) if curvature else None,
            )
        else:
            groups.setdefault(id(ec.route), (ec.route, []))[1].append((k, r, rd))
    for route, members in groups.values():
        r = np.array([m[1] for m in members])
        rd = np.array([m[2] for m in members])
        P, (n6, m) = len(members), route.tangent.shape
        if route.chart.basis is route.tangent.basis:  # one table of monomials for both maps, in one pass
            b_ = route.chart.basis
            x, xd, J = np.empty((P, n6)), np.empty((P, n6)), np.empty((P, n6, m))
            c = np.empty((P, n6) if curvature else (0, n6))
            chart, tangent = _route_coefficients(route)
            _route_kernel(b_.pred, b_.var, chart, tangent, r, rd, x, xd, J, c)
            for i, (k, _, _) in enumerate(members):
                out[k] = (x[i].reshape(-1, 6), xd[i].reshape(-1, 6), J[i], c[i] if curvature else None)
            continue
        size = np.abs(rd).max(axis=1)
        h = np.where(size > 0, 1.0 / np.maximum(size, 1e-300), 0.0)[:, None]
        z = np.concatenate([r, r + h * rd, r - h * rd]) if curvature else r
        x, J = route.chart(r), route.tangent(z)  # (P, 6n), (3P, 6n, m)
        for i, (k, _, _) in enumerate(members):
            Jk = J[i]
            if not curvature:
                c = None
            elif size[i] > 0:
                c = (J[P + i] - J[2 * P + i]) @ rd[i] / (2 * h[i, 0])
            else:
                c = np.zeros(Jk.shape[0])
            out[k] = (x[i].reshape(-1, 6), (Jk @ rd[i]).reshape(-1, 6), Jk, c)
    return out


def _route_coefficients(route):
    """A route's chart and tangent coefficients as ``(6n, M)`` and ``(6n m, M)`` C arrays (cached on the route)."""
    cached = route.__dict__.get("_coefficients_cache")
    if cached is None:
        M = route.chart.basis.size
        cached = tuple(
            np.ascontiguousarray(p_.coeffs.reshape(-1, M), dtype=np.float64) for p_ in (route.chart, route.tangent)
        )
        object.__setattr__(route, "_coefficients_cache", cached)
    return cached


@numba.njit(cache=True)
def _route_kernel(pred, var, chart, tangent, r, rd, x, xd, J, c):
    """Point by point ``x = chart(r)``, ``J = tangent(r) (6n, m)``, ``x_dot = J r_dot`` and, where ``c`` has
    rows, the curvature ``c = (dJ/dt) r_dot`` as the central difference of the tangent at ``r +- h r_dot``
    (``h = 1 / max |r_dot|``; zero at rest), from one monomial table per point (:class:`pinflex.poly.MonomialBasis`)."""
    P, m = r.shape
    n6, M = chart.shape[0], chart.shape[1]
    Z = np.empty((M, 3))
    zt = np.empty((m, 3))
    for i in range(P):
        size = 0.0
        for b in range(m):
            size = max(size, abs(rd[i, b]))
        h = 1.0 / size if size > 0 else 0.0
        for b in range(m):
            zt[b, 0], zt[b, 1], zt[b, 2] = r[i, b], r[i, b] + h * rd[i, b], r[i, b] - h * rd[i, b]
        poly._monomials_kernel(pred, var, zt, Z)
        for a in range(n6):
            acc = 0.0
            for z in range(M):
                acc += chart[a, z] * Z[z, 0]
            x[i, a] = acc
            v = 0.0
            for b in range(m):
                acc = 0.0
                for z in range(M):
                    acc += tangent[a * m + b, z] * Z[z, 0]
                J[i, a, b] = acc
                v += acc * rd[i, b]
            xd[i, a] = v
            if c.shape[0] > 0:
                cur = 0.0
                if size > 0:
                    for b in range(m):
                        jp, jm = 0.0, 0.0
                        for z in range(M):
                            jp += tangent[a * m + b, z] * Z[z, 1]
                            jm += tangent[a * m + b, z] * Z[z, 2]
                        cur += (jp - jm) * rd[i, b]
                    cur = cur / (2.0 * h)
                c[i, a] = cur


def elastic_coordinates(system: asm.System, *, full_order: bool = False) -> tuple:
    """The elastic coordinates of every component as its model file's ``<pinflex:reduction>`` declares.

    A route is built from the beam's retained modes (``retained``), its condensed basis of modal
    derivatives (``condensed``) and the static manifold (:mod:`pinflex.reduction`).
    """
    out = []
    for c in system.components:
        spec = system.spec.beams[c.name]
        beam = spec.model
        if full_order or spec.route is rd.RouteKind.FULL:
            out.append(ElasticCoordinates(c.name, beam, None))
            continue
        key = (_digest(beam), spec.route, spec.retained, spec.condensed)
        if key not in _ROUTES:
            route = _stored_route(key, beam)
            if route is None:
                upto = spec.route.degree
                try:
                    bases = rd.reduction_bases(beam, spec.retained, spec.condensed)
                    manifold = rd.static_manifold(beam, bases, degree=upto) if upto > 1 else None
                    route = rd.reduced_route(beam, manifold, bases, upto)
                except rd.ReductionError as exc:
                    raise SimulationError(f"{system.spec.path}: beam {c.name!r}: route {spec.route.value}: {exc}") from exc
                _store_route(key, route)
            _ROUTES[key] = route
        out.append(ElasticCoordinates(c.name, beam, _ROUTES[key]))
    return tuple(out)


# routes already built, by the beam's content: identical segments (and repeated runs) share one
_ROUTES: dict = {}
# the modules whose code builds a route: a change to any of them retires the stored routes
_ROUTE_SOURCES = ("lie.py", "poly.py", "element.py", "beam.py", "reduction.py", "sim.py")


def route_cache_dir() -> Path | None:
    """Where built reduction routes are kept between runs: ``$PINFLEX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/pinflex`` or ``~/.cache/pinflex``; ``PINFLEX_CACHE_DIR=""`` keeps none.

    A route (its chart, tangent and potential polynomials) is stored under a digest of the beam's
    content, the route's declaration and the source of the modules that build it, so an edited
    beam or a changed pinflex never meets a stale route; an unreadable entry is rebuilt.
    """
    import os

    env = os.environ.get("PINFLEX_CACHE_DIR")
    if env is not None:
        return Path(env) if env.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pinflex"


def _route_file(key) -> Path | None:
    import hashlib
    import sys

    folder = route_cache_dir()
    if folder is None:
        return None
    h = hashlib.sha256(repr((key, sys.version_info[:2], np.__version__)).encode())
    here = Path(__file__).resolve().parent
    for name in _ROUTE_SOURCES:
        h.update((here / name).read_bytes())
    return folder / "routes" / f"{h.hexdigest()[:32]}.pkl"


def _stored_route(key, beam: bm.BeamModel) -> rd.ReducedRoute | None:
    """The route stored for ``key`` on this beam, or None (none stored, unreadable or not a route)."""
    import pickle

    path = _route_file(key)
    if path is None or not path.is_file():
        return None
    try:
        tag, chart, tangent, potential, name = pickle.loads(path.read_bytes())
    except Exception:  # noqa: BLE001 - a damaged or foreign entry is rebuilt, never trusted
        return None
    if tag != ("pinflex-route", key) or not all(isinstance(p_, Poly) for p_ in (chart, tangent, potential)):
        return None
    return rd.ReducedRoute(model=beam, chart=chart, tangent=tangent, potential=potential, name=name)


def _store_route(key, route: rd.ReducedRoute) -> None:
    """Keep ``route`` for later runs (written to a temporary file, then renamed; a failure only costs the rebuild)."""
    import os
    import pickle
    import tempfile

    path = _route_file(key)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = pickle.dumps(
            (("pinflex-route", key), route.chart, route.tangent, route.potential, route.name), protocol=5
        )
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, path)
    except OSError:
        return


def _digest(beam: bm.BeamModel) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in (beam.reference_poses, beam.d0, beam.lengths, beam.stiffness, beam.mass):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# joints
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# elastic forces
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _ElasticBatch:
    """Every component's elements as one batch for the strain-energy gradient (built once per run)."""

    d0: np.ndarray  # (E, 6)
    stiffness: np.ndarray  # (E, 6, 6)
    lengths: np.ndarray  # (E,)
    node_a: np.ndarray  # (E,) stacked start node of each element (end node: + 1)
    element: np.ndarray  # (E,) the element's index on its beam
    comp: np.ndarray  # (E,)
    names: tuple  # component names
    n_nodes: int
    free: np.ndarray  # stacked free nodes (every node but each component's root)


def _elastic_batch(comps) -> _ElasticBatch:
    beams = [ec.beam for ec in comps]
    offs = np.cumsum([0] + [b.n_nodes for b in beams])
    cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape)  # noqa: E731
    return _ElasticBatch(
        d0=cat([b.d0 for b in beams], (0, 6)),
        stiffness=cat([b.stiffness for b in beams], (0, 6, 6)),
        lengths=cat([b.lengths for b in beams], (0,)),
        node_a=cat([offs[k] + np.arange(b.n_elements) for k, b in enumerate(beams)], (0,)).astype(int),
        element=cat([np.arange(b.n_elements) for b in beams], (0,)).astype(int),
        comp=cat([np.full(b.n_elements, k) for k, b in enumerate(beams)], (0,)).astype(int),
        names=tuple(ec.name for ec in comps),
        n_nodes=int(offs[-1]),
        free=np.setdiff1d(np.arange(offs[-1]), offs[:-1]).astype(int),
    )


@numba.njit(cache=True)
def _elastic_kernel(X, d0, K, L, node_a, f, energy, status, info):
    """Element by element: ``d = Log(Exp(-x_a) Exp(d0) Exp(x_b))``, ``g = K (d - d0) / L``, the nodal
    right-increment forces ``-dexp_inv(d)^T g`` and ``dexp_inv(-d)^T g`` added into ``f`` and the strain
    energy ``1/2 (d - d0) . g`` into ``energy[0]``; then ``f_k <- dexp_{-x_k}^T f_k`` on every node."""
    S = np.empty((11, 3, 3))
    E0, E1, E2, E3 = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    D = np.empty((6, 6))
    t, di, dd, g = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    for e in range(L.shape[0]):
        a = node_a[e]
        code, val = el._relative_log_into(d0[e], X[a], X[a + 1], di, E0, E1, E2, E3, t)
        if code != 0:
            status[e], info[e] = code, val
            continue
        for k in range(6):
            dd[k] = di[k] - d0[e, k]
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += K[e, i, j] * dd[j]
            g[i] = acc / L[e]
            energy[0] += 0.5 * dd[i] * g[i]
        lie._dexp_into(di, D, True, S)
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += D[i, j] * g[i]
            f[a, j] -= acc
        for k in range(6):
            t[k] = -di[k]
        lie._dexp_into(t, D, True, S)
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += D[i, j] * g[i]
            f[a + 1, j] += acc
    fn = np.empty(6)
    for n in range(X.shape[0]):
        for k in range(6):
            t[k] = -X[n, k]
        lie._dexp_into(t, D, False, S)
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += D[i, j] * f[n, i]
            fn[j] = acc
        for j in range(6):
            f[n, j] = fn[j]


def _elastic_gradient(batch: _ElasticBatch, xs):
    """``grad_x U`` on the free nodes of every component (nodal, concatenated) and the strain energy.

    Per element ``d = Log(Exp(-x_a) Exp(d0) Exp(x_b))`` (eq:d_exact), ``g = K (d - d0) / L``, the
    nodal right-increment forces ``-dexp_inv(d)^T g`` and ``dexp_inv(-d)^T g``
    (:func:`pinflex.beam.internal_force`), then ``dexp_{-x}^T f`` on the coordinates; all
    components' elements in one compiled pass.
    """
    if not len(batch.d0):
        return np.zeros(0), 0.0
    X = np.concatenate([np.concatenate([np.zeros((1, 6)), x]) for x in xs])
    f, energy = np.zeros((batch.n_nodes, 6)), np.zeros(1)
    status, info = np.zeros(len(batch.lengths), dtype=np.int8), np.zeros(len(batch.lengths))
    _elastic_kernel(X, batch.d0, batch.stiffness, batch.lengths, batch.node_a, f, energy, status, info)
    if np.any(status):
        i = int(np.argmax(status != 0))
        where = f"beam {batch.names[batch.comp[i]]!r}, element {batch.element[i]}"
        if status[i] == el._CHART_JUMP:
            raise bm.BeamInputError(
                f"{where}: relative rotation left the log chart around its reference ({info[i]:.3f} rad from d0); "
                "refine the mesh"
            )
        raise bm.BeamInputError(
            f"{where}: the relative pose has no principal logarithm (rotation angle {info[i]:.6f} rad)"
        )
    return f[batch.free].reshape(-1), float(energy[0])


def _elastic_stiffness(ec, x):
    """``Jr^T K Jr`` of a component on its free nodes (nodal; the Newton matrix's stiffness part)."""
    xf = np.concatenate([np.zeros((1, 6)), x])
    K = bm.tangent_stiffness(ec.beam, bm.poses_from_coordinates(ec.beam, xf)).toarray()
    Jr = block_diag(*lie.dexp(-xf))
    return (Jr.T @ K @ Jr)[6:, 6:]


def simulate(
    system: asm.System,
    options: SimulationOptions = SimulationOptions(),
    *,
    out: str | None = None,
    progress=None,
    observer=None,
) -> SimulationResult:
    """Run the coupled simulation (see the module notes); never raises on divergence: the summary says why it stopped.

    Parameters
    ----------
    system : pinflex.assembly.System
    options : SimulationOptions
    out : str, optional
        Directory for ``history.csv`` (written as the run goes) and ``summary.json``.
    progress : callable ``(step, n_steps) -> None``, optional
    observer : callable ``(StepSnapshot) -> None``, optional
        Called at ``t = 0`` and after every accepted step (e.g. :class:`pinflex.viz.FrameRecorder`).

    Raises
    ------
    SimulationError
        A system or options the simulator cannot run (before the first step).
    """
    # the step's dense matrices are small: BLAS threads only contend with the compiled kernels' own
    with _blas_controller().limit(limits=1, user_api="blas"):
        return _simulate(system, options, out=out, progress=progress, observer=observer)


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    """The process's BLAS thread pools (found once: the search reads every loaded library's path)."""
    return ThreadpoolController()


def _simulate(system, options, *, out, progress, observer) -> SimulationResult:
    import pinocchio as pin

    wall0 = time.perf_counter()
    o = options
    if not (o.dt > 0 and o.t_end > 0):
        raise SimulationError(f"dt and t_end must be positive, got {o.dt}, {o.t_end}")
    model, spec = system.tree, system.spec  # the file's tree: the user's coordinates
    data = system.data()
    nv, nv_e = model.nv, system.model.nv
    roles = asm.joint_roles(system)
    comps = elastic_coordinates(system, full_order=o.full_order)
    sizes = [ec.size for ec in comps]
    elastic_batch = _elastic_batch(comps)
    roffs = np.cumsum([0] + sizes)
    nr = int(roffs[-1])
    noffs = np.cumsum([0] + [ec.n_nodal for ec in comps])
    nx = int(noffs[-1])
    driven_v = np.array([model.joints[r_.joint].idx_v for r_ in roles if r_.driven], dtype=int)
    free_v = np.array(
        [model.joints[r_.joint].idx_v + i for r_ in roles if not r_.driven for i in range(model.joints[r_.joint].nv)],
        dtype=int,
    )
    nF = len(free_v)
    unknown = np.concatenate([free_v, nv + np.arange(nr)]).astype(int)
    springs = [r_ for r_ in roles if r_.stiffness > 0 or r_.damping > 0]
    k_v, c_v = np.zeros(nv), np.zeros(nv)
    for r_ in springs:
        k_v[model.joints[r_.joint].idx_v] = r_.stiffness
        c_v[model.joints[r_.joint].idx_v] = r_.damping

    names = [ec.name for ec in comps]
    for k in o.initial_coordinates:
        if k not in names:
            raise SimulationError(f"{spec.path}: initial coordinates for unknown component {k!r}")
    r_parts = []
    for ec in comps:
        r0 = np.asarray(o.initial_coordinates.get(ec.name, np.zeros(ec.size)), dtype=float).reshape(-1)
        if r0.shape != (ec.size,) or not np.isfinite(r0).all():
            what = "nodal coordinates (N - 1, 6)" if ec.route is None else f"route {ec.route.name} coordinates"
            raise SimulationError(
                f"{spec.path}: initial coordinates of {ec.name!r} must be {ec.size} finite {what}, got shape {r0.shape}"
            )
        r_parts.append(r0)
    r = np.concatenate(r_parts) if r_parts else np.zeros(0)
    rd_, ra = np.zeros(nr), np.zeros(nr)

    driven_roles = [(r_, model.joints[r_.joint].idx_v) for r_ in roles if r_.driven]

    def driven_motion(t):
        """The driven joints' ``(joint, velocity index, angle, rate, acceleration)`` at time ``t``."""
        return [(r_.joint, i, *(r_.law.angle(t) if r_.law is not None else (0.0, 0.0, 0.0))) for r_, i in driven_roles]

    def apply_driven(motion, q, v, a):
        """Write a :func:`driven_motion` into ``(q, v, a)`` (in place)."""
        for j, i, th, dth, ddth in motion:
            asm.set_joint_angle(model, q, j, th)
            v[i], a[i] = dth, ddth

    def driven(t, q, v, a):
        """Write the driven joints' motion at time ``t`` into ``(q, v, a)`` (in place)."""
        apply_driven(driven_motion(t), q, v, a)

    q = pin.neutral(model)
    for r_ in roles:
        if model.joints[r_.joint].nv == 1 and r_.law is not None:
            asm.set_joint_angle(model, q, r_.joint, r_.law.start_angle)
    v, a = np.zeros(nv), np.zeros(nv)
    driven(0.0, q, v, a)

    def nodal(qv, vv, rv, rdv, state_only=False):
        """The extended state: ``(xs, xds, Ys, q_ext, v_ext, T, offset)`` with ``z_ext_dot = T [v; r_dot]``
        and ``z_ext_ddot = T [a; r_ddot] + offset`` (``T, offset`` are ``None`` with ``state_only``)."""
        parts = expand_all(
            comps, [rv[roffs[k] : roffs[k + 1]] for k in range(len(comps))],
            [rdv[roffs[k] : roffs[k + 1]] for k in range(len(comps))], curvature=not state_only,
        )  # fmt: skip
        xs, xds, Ys, cs = (list(p_) for p_ in zip(*parts)) if parts else ([], [], [], [])
        if state_only:
            return (xs, xds, Ys, *asm.extended_state(system, qv, vv, xs, xds, maps=False)[:2], None, None)
        q_e, v_e, Tp, tdot = asm.extended_state(system, qv, vv, xs, xds)
        Y = np.zeros((nx, nr))
        for k, Yk in enumerate(Ys):
            Y[noffs[k] : noffs[k + 1], roffs[k] : roffs[k + 1]] = Yk
        c = np.concatenate(cs) if comps else np.zeros(0)
        T = np.zeros((nv_e + nx, nv + nr))
        T[:nv_e, :nv] = Tp[:, :nv]
        T[:nv_e, nv:] = Tp[:, nv:] @ Y
        T[nv_e:, nv:] = Y
        offset = np.concatenate([Tp[:, nv:] @ c + tdot, c])
        return xs, xds, Ys, q_e, v_e, T, offset

    def joint_loads(qv, vv):
        S = np.zeros(nv)
        for r_ in springs:
            i = model.joints[r_.joint].idx_v
            S[i] = -r_.stiffness * (asm.joint_angle(model, qv, r_.joint) - r_.rest) - r_.damping * vv[i]
        return S

    g_vec = spec.flight.gravity
    use_gravity = bool(o.gravity and np.any(g_vec))

    def forces(qv, vv, av, rav, nod, Qz, kin=None):
        """Reduced residual ``T^T (M z_ddot + b + grad U - Q - G) - S`` (nv + nr) and its parts."""
        xs, xds, Ys, q_e, v_e, T, offset = nod
        M, b = asm.system_inertial_terms(system, data, q_e, v_e, xs, xds, kinematics=kin)
        g, U = _elastic_gradient(elastic_batch, xs)
        G = asm.gravity_forces(system, data, q_e, xs, g_vec) if use_gravity else np.zeros(nv_e + nx)
        S = joint_loads(qv, vv)
        zdd = T @ np.concatenate([av, rav]) + offset
        inertia = T.T @ (M @ zdd + b)
        elastic = T[nv_e:].T @ g
        Qr, Gr = T.T @ Qz, T.T @ G
        F = inertia + elastic - Qr - Gr
        F[:nv] -= S
        parts = dict(
            M=M, U=U, Qr=Qr, Gr=Gr, S=S, inertia=inertia, elastic=elastic, B=None if kin is None else kin.poses, kin=kin,
        )  # fmt: skip
        return F, parts

    # aerodynamics: one lattice over all surfaces, each surface on its beam's component
    surf = list(spec.surfaces.values())
    comp_of = {ec.name: k for k, ec in enumerate(comps)}
    lat = None
    if o.aero and surf:
        B0 = asm.root_poses(system, data, nodal(q, v, r, rd_)[3])
        lat = la.build_lattice([att for att, _ in surf], root_poses=[B0[comp_of[b_]] for _, b_ in surf])
    flight = uv.FlightCondition(velocity=tuple(spec.flight.velocity), density=spec.flight.density)
    if lat is not None and not np.any(flight.velocity):
        raise SimulationError(f"{spec.path}: aerodynamics on but the flight velocity is zero")
    rows = o.wake_rows
    if lat is not None and rows is None:
        chord = max(float(np.max(att.planform.chord)) for att, _ in surf)
        rows = int(np.ceil(20 * chord / (np.linalg.norm(flight.velocity) * o.dt)))
    wake = None
    uv_options = uv.UVLMOptions(dt=o.dt, max_wake_rows=rows)

    def surface_states(nod, kin=None):
        xs, xds, q_e, v_e = nod[0], nod[1], nod[3], nod[4]
        kin = asm.root_kinematics(system, data, q_e, v_e) if kin is None else kin
        B, V = kin.poses, kin.twists
        states = []
        for _, beam_name in surf:
            k = comp_of[beam_name]
            xf = np.concatenate([np.zeros((1, 6)), xs[k]])
            xdf = np.concatenate([np.zeros((1, 6)), xds[k]])
            states.append(uv.SurfaceState(x=xf, x_dot=xdf, B=B[k], V_B=V[k]))
        return states

    def aero_forces(kin, loads):
        """Generalized aerodynamic forces on the extended ``(q_ext, nodal x)`` of the UVLM loads."""
        Qz = np.zeros(nv_e + nx)
        J = kin.jacobians
        for (_att, beam_name), gen in zip(surf, loads.generalized()):
            k = comp_of[beam_name]
            Qz[:nv_e] += J[k].T @ gen.root
            Qz[nv_e + noffs[k] : nv_e + noffs[k + 1]] += gen.nodal[1:].reshape(-1)
        return Qz

    res = SimulationResult([], [], [], [], [], [], [], [], [], [], [], [], [], {})
    last_loads = [None, None]  # the accepted step's AeroLoads and Wake
    n_steps = int(round(o.t_end / o.dt))
    outdir = Path(out) if out else None
    csv = None
    one_dof = [r_ for r_ in roles if model.joints[r_.joint].nv == 1]
    if outdir:
        outdir.mkdir(parents=True, exist_ok=True)
        csv = open(outdir / "history.csv", "w")  # noqa: SIM115 - kept open for the run, closed in finally
        qcols = []
        for j in range(1, model.njoints):
            nq_j = model.joints[j].nq
            qcols += [f"q_{model.names[j]}"] if nq_j == 1 else [f"q_{model.names[j]}_{i}" for i in range(nq_j)]
        csv.write(",".join(["t", *qcols, "tip_deflection_m", "kinetic_J", "strain_J", "work_aero_J",
                            "work_actuators_J", "work_gravity_J", "work_joints_J",
                            *[f"torque_{r_.name}_Nm" for r_ in one_dof]]) + "\n")  # fmt: skip
    stopped = "t_end reached"
    W = dict(aero=0.0, act=0.0, grav=0.0, joints=0.0)
    tips = [ec.beam.reference_poses[-1] for ec in comps]
    # the elastic forces' round-off floor: a strain of one ulp times the largest stiffness (N)
    round_off = 100 * np.finfo(float).eps * max([float(np.abs(ec.beam.stiffness).max()) for ec in comps] + [1.0])
    coupling_counts = []
    jac, jac_exact, refresh, gam_hist = None, False, False, []  # the carried step Jacobian; circulation history
    slow = [False]  # the last step needed three evaluations or more
    jac_mass = None  # the reduced mass T^T M T (unknown rows) of the state where jac was formed
    contractions = []  # residual after / before the first correction, on the steps that measured it
    estimated = [0, 0]  # steps accepted on the estimate since the last measured one, and in all

    def record(t, qv, vv, nod, tau, U, Qr, M, B=None):
        xs, xds, q_e, v_e = nod[0], nod[1], nod[3], nod[4]
        loads = last_loads[0]
        B = asm.root_poses(system, data, q_e) if B is None else B
        res.aero_force.append(np.zeros(3) if loads is None else np.array(loads.total_force))
        res.generalized_aero.append(np.array(Qr))
        if observer is not None:
            full = [np.concatenate([np.zeros((1, 6)), x_]) for x_ in xs]
            observer(StepSnapshot(t=t, q_ext=q_e.copy(), nodal=full, loads=loads, wake=last_loads[1], root_poses=B))
        zd = np.concatenate([v_e] + [x_.reshape(-1) for x_ in xds])
        T_ = float(0.5 * zd @ M @ zd)  # asm.kinetic_energy with the step's mass matrix
        defl = 0.0
        for k in range(len(comps)):
            tip = tips[k] @ lie.exp(xs[k][-1])  # the tip node's pose G_N = G_N^0 Exp(x_N)
            defl = max(defl, float(np.linalg.norm((B[k] @ tip)[:3, 3] - (B[k] @ tips[k])[:3, 3])))
        res.t.append(t)
        res.q_pin.append(qv.copy())
        res.v_pin.append(vv.copy())
        res.x.append(r.copy())
        res.x_dot.append(rd_.copy())
        res.kinetic.append(T_)
        res.strain.append(U)
        res.work_aero.append(W["aero"])
        res.work_actuators.append(W["act"])
        res.work_gravity.append(W["grav"])
        res.work_joints.append(W["joints"])
        res.joint_torques.append(tau.copy())
        res.tip_deflection.append(defl)
        if csv:
            torques = [tau[model.joints[r_.joint].idx_v] for r_ in one_dof]
            row = [t, *qv, defl, T_, U, W["aero"], W["act"], W["grav"], W["joints"], *torques]
            csv.write(",".join(f"{v_:.10g}" for v_ in row) + "\n")
            csv.flush()

    def torques_of(F, S):
        tau = np.zeros(nv)
        tau[driven_v] = F[driven_v]
        tau[k_v + c_v > 0] = -S[k_v + c_v > 0]
        return tau

    try:
        nod = nodal(q, v, r, rd_)
        # initial accelerations from the equations at rest (no aerodynamic loads at t = 0)
        F0, parts = forces(q, v, a, ra, nod, np.zeros(nv_e + nx))
        Mr = nod[5].T @ parts["M"] @ nod[5]
        if len(unknown):
            A0 = -np.linalg.solve(Mr[np.ix_(unknown, unknown)], F0[unknown])
            a[free_v] = A0[:nF]
            ra = A0[nF:].copy()
            F0 = F0 + Mr[:, unknown] @ A0
        tau_prev = torques_of(F0, parts["S"])
        loads_prev = (parts["Qr"], parts["Gr"], parts["S"])
        record(0.0, q, v, nod, tau_prev, parts["U"], parts["Qr"], parts["M"])
        s_prev = (nod, None)  # the state at t_n (its surfaces are needed only before the wake has a row)
        A = np.concatenate([a[free_v], ra])
        A_hist = [A]
        for n in range(n_steps):
            t1 = (n + 1) * o.dt

            motion1 = driven_motion(t1)  # the same for every iterate of the step

            def advance(Av, q=q, v=v, a=a, r=r, rd_=rd_, ra=ra, motion1=motion1):
                a1 = a.copy()
                a1[free_v] = Av[:nF]
                for _, i, _, _, ddth in motion1:  # the driven accelerations at t1
                    a1[i] = ddth
                q1 = pin.integrate(model, q, o.dt * v + 0.25 * o.dt**2 * (a + a1))
                v1 = v + 0.5 * o.dt * (a + a1)
                apply_driven(motion1, q1, v1, a1)
                ra1 = Av[nF:]
                r1 = r + o.dt * rd_ + 0.25 * o.dt**2 * (ra + ra1)
                rd1 = rd_ + 0.5 * o.dt * (ra + ra1)
                return q1, v1, a1, r1, rd1, ra1

            def evaluate(Av):
                """State, extended state, reduced residual and its parts at the step's accelerations ``Av``;
                with aerodynamics, the UVLM advanced to ``t1`` on that state supplies the loads."""
                st = advance(Av)
                nod1 = nodal(st[0], st[1], st[3], st[4])
                kin = asm.root_kinematics(system, data, nod1[3], nod1[4])  # shared by the loads and the inertia
                ur = None
                if lat is None:
                    Qz = np.zeros(nv_e + nx)
                else:
                    s1 = surface_states(nod1, kin)
                    ur = uv.simulate_uvlm(lat, flight, lambda t, s0=s_prev, s1=s1: surface_states(*s0) if t <= 0.5 * o.dt else s1, 1,
                                          uv_options, restart=wake)  # fmt: skip
                    Qz = aero_forces(kin, ur.loads[-1])
                F, parts = forces(st[0], st[1], st[2], st[5], nod1, Qz, kin)
                return st, nod1, F, parts, ur

            def structural_jacobian(nod1, parts):
                """``T^T M T + dt/2 C + dt^2/4 K`` on the unknown rows (the structure's own tangent)."""
                T = nod1[5]
                K = np.diag(np.concatenate([k_v, np.zeros(nr)]))
                for k, ec in enumerate(comps):
                    Yk = nod1[2][k]
                    K[nv + roffs[k] : nv + roffs[k + 1], nv + roffs[k] : nv + roffs[k + 1]] = (
                        Yk.T @ _elastic_stiffness(ec, nod1[0][k]) @ Yk
                    )
                C = np.diag(np.concatenate([c_v, np.zeros(nr)]))
                Jm = T.T @ parts["M"] @ T + 0.5 * o.dt * C + 0.25 * o.dt**2 * K
                return Jm[np.ix_(unknown, unknown)]

            def reduced_mass(nod1, parts):
                """``T^T M T`` on the unknowns: the leading term of the step Jacobian, exact at every iterate."""
                T = nod1[5][:, unknown]
                return T.T @ parts["M"] @ T

            def exact_jacobian(Av, resid, nod1, parts, floor):
                """The step residual's Jacobian by forward differences (one evaluation per unknown).

                Each unknown's step lifts its own column above the residual's round-off floor: stiff
                elastic forces carry an absolute noise of about ``floor`` (N), so a light coordinate's
                step is ``1e3 floor / |J_s,ii|`` with the structure's tangent ``J_s``, within
                ``[1e-7, 1e-2] max(1, |A|)``.
                """
                diag = np.abs(np.diag(structural_jacobian(nod1, parts)))
                size = max(1.0, float(np.abs(Av).max()))
                h = np.clip(1e3 * floor / np.maximum(diag, 1e-300), 1e-7 * size, 1e-2 * size)
                Jx = np.empty((len(unknown), len(unknown)))
                for i in range(len(unknown)):
                    e = Av.copy()
                    e[i] += h[i]
                    Jx[:, i] = (evaluate(e)[2][unknown] - resid) / h[i]
                return Jx

            def corrected(Av, dA, st0, nod0, F0, parts0, ur0):
                """The state of the corrected accelerations ``Av = A_0 + dA`` without a new evaluation of the
                residual: ``(state, extended state, F, parts, UVLM result)``.

                The correction moves the structure's velocities by ``dt/2 dA`` and its positions by
                ``dt^2/4 dA``: the UVLM step is solved again on the iterate's positions with the new
                surface rates (:func:`pinflex.aero.uvlm.resolve_rates`), the strain energy and the joint
                springs are evaluated at the new state, and the prescribed joints' rows (the actuator
                torques) take the inertial and aerodynamic parts of the change, ``T^T M T dA`` and
                ``T^T (Q_new - Q_0)``.
                """
                st1 = advance(Av)
                nod2 = nodal(st1[0], st1[1], st1[3], st1[4], state_only=True)
                T0 = nod0[5]
                F1 = F0 + T0.T @ (parts0["M"] @ (T0[:, unknown] @ dA))
                parts1 = dict(parts0, S=joint_loads(st1[0], st1[1]), B=None, kin=None)
                parts1["U"] = _elastic_gradient(elastic_batch, nod2[0])[1]
                ur1 = ur0
                if ur0 is not None:
                    kin2 = asm.root_kinematics(system, data, nod2[3], nod2[4])
                    parts1["kin"], parts1["B"] = kin2, kin2.poses
                    ur1 = uv.resolve_rates(lat, flight, ur0, surface_states(nod2, kin2), uv_options)
                    Qr1 = T0.T @ aero_forces(parts0["kin"], ur1.loads[-1])
                    F1 -= Qr1 - parts0["Qr"]
                    parts1["Qr"] = Qr1
                F1[:nv] += parts0["S"] - parts1["S"]
                F1[unknown] = 0.0  # the correction solves the linearized equations
                return st1, nod2, F1, parts1, ur1

            def solve_step(Av):
                """Quasi-Newton on the step's accelerations, monolithic in the coupling (see the module notes).

                Starts from the carried Jacobian (exact by forward differences for up to
                ``_EXACT_UNKNOWNS`` unknowns, the structure's tangent above), refreshed at the first
                step and after a step that needed more than three evaluations or the second step in a
                row that needed three (above ``_EXACT_UNKNOWNS``,
                an exact Jacobian once computed is kept until it stalls), its reduced mass
                ``T^T M T`` replaced by the first iterate's; Broyden's rank-one updates correct it
                within the step. Where an iterate does not halve the residual,
                the step returns to its best iterate with the structure's own tangent, then with the
                exact Jacobian (a heavy chain on a light port makes the inertia's configuration
                dependence dominant). After the first evaluation, the first correction is accepted
                unevaluated where the largest recently measured contraction (at least ``1e-4``) times
                the residual is within the tolerance (:func:`corrected`, the module notes). Returns
                ``(A, state, extended state, F, parts, UVLM result, evaluations, failure)``.
                """
                nonlocal jac, jac_exact, jac_mass, refresh
                best, prev, refreshed, exact, resid, scale, count, its = None, None, False, False, None, 1.0, 0, 0
                J, first, fresh = None, None, False
                for _ in range(o.max_iterations):
                    st, nod1, F, parts, ur = evaluate(Av)
                    count, its = count + 1, its + 1
                    resid = F[unknown]
                    if not len(unknown):
                        return Av, st, nod1, F, parts, ur, count, None
                    scale = max(np.abs(p_[unknown]).max() for p_ in (parts["inertia"], parts["elastic"],
                                                                      parts["Qr"], parts["Gr"]))  # fmt: skip
                    scale = max(scale, np.abs(parts["S"]).max(initial=0.0), 1e-12)
                    floor = round_off * max(1.0, float(np.abs(nod1[5]).max()))
                    size = np.abs(resid).max()
                    if its == 2 and first is not None and not fresh:  # the carried Jacobian's contraction
                        contractions.append(size / first)
                        del contractions[:-_CONTRACTION_MEMORY]
                        estimated[0] = 0
                    if size <= max(o.tolerance * scale, floor):
                        refresh = its > 3 or (its == 3 and slow[0])  # the Jacobian lags: renew it
                        slow[0] = its >= 3
                        return Av, st, nod1, F, parts, ur, count, None
                    if J is None:
                        # a large system keeps a carried exact Jacobian: the stall path below renews it
                        if jac is None or (refresh and (len(unknown) <= _EXACT_UNKNOWNS or not jac_exact)):
                            if len(unknown) <= _EXACT_UNKNOWNS:
                                jac, exact = exact_jacobian(Av, resid, nod1, parts, floor), True
                                count += len(unknown)
                            else:
                                jac, refreshed = structural_jacobian(nod1, parts), True
                            jac_exact, jac_mass = exact, reduced_mass(nod1, parts)
                            contractions.clear()  # measured on the Jacobian just replaced
                            refresh, fresh = False, True  # formed here: no measure of the carried one
                            J = jac.copy()
                        else:  # the carried Jacobian with the reduced mass of this iterate in place of its own
                            J = jac + (reduced_mass(nod1, parts) - jac_mass)
                    elif best is not None and size > 0.5 * best[0]:
                        size, Av, resid, nod1, parts = best
                        if not refreshed:
                            J, refreshed = structural_jacobian(nod1, parts), True
                        elif not exact:
                            J, exact = exact_jacobian(Av, resid, nod1, parts, floor), True
                            count += len(unknown)
                        else:
                            break
                        jac, jac_exact, jac_mass = J.copy(), exact, reduced_mass(nod1, parts)
                        contractions.clear()
                    else:  # Broyden's rank-one correction from the last step taken
                        dA, dr = Av - prev[0], resid - prev[1]
                        J = J + np.outer(dr - J @ dA, dA) / max(float(dA @ dA), 1e-300)
                    if best is None or size < best[0]:
                        best = (size, Av, resid, nod1, parts)
                    prev = (Av, resid)
                    dA = -np.linalg.solve(J, resid)
                    Av = Av + dA
                    if not np.isfinite(Av).all():
                        break
                    if its == 1:
                        first = size
                        if (
                            o.accept_estimated
                            and contractions
                            and (ur is None or ur.last_step is not None)  # a step the UVLM can solve again
                            and estimated[0] < _VERIFY_EVERY
                            and max(max(contractions), _MIN_CONTRACTION) * size <= max(o.tolerance * scale, floor)
                        ):
                            estimated[0] += 1
                            estimated[1] += 1
                            refresh, slow[0] = False, False
                            return (Av, *corrected(Av, dA, st, nod1, F, parts, ur), count, None)
                refresh = True
                return Av, None, None, None, None, None, count, (f"residual {np.abs(resid).max():.3e} of {scale:.3e}")

            # predictor: the accelerations extrapolated from the last steps (exact for a quadratic history)
            k_ = len(A_hist)
            A_pred = (
                A_hist[-1]
                if k_ == 1
                else (2 * A_hist[-1] - A_hist[-2] if k_ == 2 else 3 * A_hist[-1] - 3 * A_hist[-2] + A_hist[-3])
            )
            if lat is not None and len(gam_hist) == 2:
                # the UVLM's dGamma/dt turns second order (eq:discrete_bernoulli): the apparent-mass part of
                # the step Jacobian grows by 3/2, so it is renewed and its contraction measured anew
                refresh = True
                contractions.clear()
            A1, st, nod1, F, parts, ur, its, failure = solve_step(A_pred.copy())
            coupling_counts.append(its)
            if ur is not None:
                last_loads[:] = [ur.loads[-1], ur.wake]
                gam_hist.append(ur.gamma[-1])
                wake = (ur.wake, gam_hist[-1]) + ((gam_hist[-2],) if len(gam_hist) >= 2 else ())
                s_prev = (nod1, parts["kin"])
            if failure:
                stopped = f"structure did not converge at step {n + 1} (t = {t1:.6g} s): {failure}"
                break
            q1, v1, a1, r1, rd1, ra1 = st
            tau = torques_of(F, parts["S"])
            dz = np.concatenate([pin.difference(model, q, q1), r1 - r])
            Qr, Gr, S = parts["Qr"], parts["Gr"], parts["S"]
            W["aero"] += 0.5 * (loads_prev[0] + Qr) @ dz
            W["grav"] += 0.5 * (loads_prev[1] + Gr) @ dz
            W["joints"] += 0.5 * (loads_prev[2] + S) @ dz[:nv]
            W["act"] += 0.5 * (tau_prev[driven_v] + tau[driven_v]) @ dz[driven_v]
            q, v, a, r, rd_, ra = q1, v1, a1, r1, rd1, ra1
            A = A1
            A_hist = (A_hist + [A1])[-3:]
            loads_prev, tau_prev = (Qr, Gr, S), tau
            record(t1, q, v, nod1, tau, parts["U"], parts["Qr"], parts["M"], parts["B"])
            if progress:
                progress(n + 1, n_steps)
    except (ValueError, uv.AeroDivergenceError, np.linalg.LinAlgError, FloatingPointError) as exc:
        stopped = f"stopped at t = {res.t[-1] if res.t else 0.0:.6g} s: {type(exc).__name__}: {exc}"
    finally:
        if csv:
            csv.close()
    E = np.array(res.kinetic) + np.array(res.strain)
    works = [np.array(w_) for w_ in (res.work_aero, res.work_actuators, res.work_gravity, res.work_joints)]
    Wsum = sum(works)
    level = max([np.abs(E).max(initial=0.0)] + [np.abs(w_).max(initial=0.0) for w_ in works] + [1e-300])
    residual = float(np.abs(E - E[0] - Wsum).max() / level) if len(E) else float("nan")
    torques = np.array(res.joint_torques)
    wall = time.perf_counter() - wall0
    res.summary = {
        "model": spec.name,
        "t_end": float(res.t[-1]) if res.t else 0.0,
        "steps": len(res.t) - 1,
        "dt": o.dt,
        "wall_s": wall,
        "realtime_factor": (float(res.t[-1]) / wall) if res.t and wall > 0 else 0.0,
        "max_tip_deflection_m": float(np.max(res.tip_deflection)) if res.tip_deflection else 0.0,
        "energy_residual_rel": residual,
        "joint_torque_peak_Nm": {
            r_.name: float(np.abs(torques[:, model.joints[r_.joint].idx_v]).max()) for r_ in one_dof
        }
        if len(torques)
        else {},
        "stopped_because": stopped,
        "aero": lat is not None,
        "gravity": g_vec.tolist() if use_gravity else None,
        "wake_rows": rows,
        "components": {ec.name: ("full" if ec.route is None else ec.route.name) for ec in comps},
        "elastic_coordinates": nr,
        "joints": {
            r_.name: ("driven" if r_.driven else ("spring_damper" if r_ in springs else "free")) for r_ in roles
        },
        "coupling_iterations_mean": float(np.mean(coupling_counts)) if coupling_counts else 0.0,
        "coupling_steps_estimated": estimated[1],
        "coupling": "monolithic quasi-Newton (carried Jacobian with the current reduced mass, Broyden within the step, first correction accepted on the measured contraction); Newmark average acceleration on the group",
    }
    if outdir:
        (outdir / "summary.json").write_text(json.dumps(res.summary, indent=2))
    return res


# the compiled kernels load with the module (pinflex.lie.load_kernel)
lie.load_kernel(_elastic_kernel, "f2 f2 f3 f1 i1 f2 f1 b1 f1")
lie.load_kernel(_route_kernel, "i1 i1 f2 f2 f2 f2 f2 f2 f3 f2")
