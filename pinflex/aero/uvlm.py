"""Unsteady vortex-lattice method on attachment-generated surfaces (paper Section 6).

Per time step (``t_n -> t_{n+1}``):

1. the surfaces move to their state at ``t_{n+1}`` (structural coordinates, root pose, morphing):
   the lattice nodes, operator sites ``X_O`` with their normals and velocities, and pressure
   sites ``X_P`` with area, dual basis and velocity all come from the attachment;
2. the wake convects over ``dt``: *prescribed* -- every wake node moves with the free stream;
   *free* -- with the free stream plus the velocity induced by the bound and wake vorticity at
   ``t_n`` (explicit Euler; the induced velocity in single precision, see
   :func:`pinflex.aero.biot_savart.segment_velocity`); then a new row is shed from the current trailing edge (the wake's
   first row spans the trailing edge at ``t_{n+1}`` and its own former position), as in Katz and
   Plotkin. With the trailing-edge rings closing ``U dt / 4`` behind the edge and ``U dt`` equal to
   the chordwise panel, every wake ring's front segment then lies a quarter panel into the ring, so
   the wake continues the bound lattice's quarter-point arrangement (the 1/4-3/4 rule) uniformly
   downstream. The lattice is then of first order in ``dt`` at fixed panels (the lift of a plunging
   wing converges at order 1.03 over dt halvings). ``SHED_LEAD`` (0 here) moves the row leaving the
   trailing edge that many extra steps downstream, to where the flow carried its vorticity since its
   mean shedding time: a lead of 0.5 makes the lattice of second order in ``dt`` at fixed panels, but
   breaks that arrangement, and the limit it converges to is several per cent off the 2-D references
   (plunge at ``k = 1`` on 24 panels: amplitude 1.065, 1.113, 1.130 of Theodorsen's at 80, 160, 320
   steps a period; at ``U dt = dx`` Küssner's function is missed by 0.057 against 0.024 without the
   lead, Theodorsen's amplitude at ``k = 0.5`` by 4.1% against 0.6%);
3. no penetration at ``X_O`` (eq:no_penetration, eq:AIC), ``A_b Gamma = -n . (U_inf + u_wake -
   X_dot)`` (the wake's velocity on its structured rows, :func:`pinflex.aero.biot_savart.rows_velocity`):
   the new wake row carries the trailing-edge strengths of the previous step (Katz and
   Plotkin's Kutta condition), so the vorticity shed during the step sits on the trailing-edge
   ring's rear segment, ``ring_offset`` of a panel (or ``LatticeOptions.te_offset``) behind the
   trailing edge -- Katz and Plotkin recommend 0.2 to 0.3 ``U dt``; a shed vortex a whole ``U dt``
   downstream lags the lift build-up (Wagner's function is then missed by 0.1 at two semichords);
4. pressure at ``X_P`` by the moving-surface Bernoulli relation (eq:bernoulli,
   eq:contravariant_velocity, eq:discrete_bernoulli)
   ``pi = Delta p / rho = dGamma/dt|_{u,v} + c^a D_a Gamma``, ``c^a = (u_bar - X_dot) . a^a`` with
   ``u_bar`` the free stream plus the velocity induced by all bound and wake vorticity, ``D_a``
   one-sided differences toward the leading edge and the root (a missing neighbour has
   ``Gamma = 0``) and the jump rate averaged over the panel (its first ``ring_offset`` lies in the
   upstream ring), ``dGamma/dt`` by the second-order backward difference; or by the classic
   Katz-Plotkin panel form (unit tangents over panel edge lengths instead of the dual basis, and
   the free stream plus the wake's velocity instead of ``u_bar``): the two agree on a rigid
   planar orthogonal grid;
5. panel forces (:class:`ForceForm`): by default the complete force, the pressure force
   ``rho pi n dA`` (eq:aero_work) plus the in-plane part of the Kutta-Joukowski force on the bound
   vortex segments (below); or the pressure force alone. They act at the pressure sites and are
   pulled back through the attachment (:func:`pinflex.attachment.pullback_point_forces`) to each
   component's root, nodal and morphing coordinates.

The complete force (Katz and Plotkin, Sections 12.3 and 13.12; Simpson, Palacios and Murua 2013,
"Induced-drag calculations in the unsteady vortex lattice method"). A pressure force ``rho pi n dA``
on a flat panel is normal to it: a flat wing at incidence then has no leading-edge suction, a
streamwise force ``C_N sin(alpha)`` where potential flow has none in two dimensions (d'Alembert)
and only the induced drag in three. Each bound segment ``a -> b`` of net strength ``Gamma_s`` (the
sum of its rings' strengths with their orientation: a leading-edge segment carries its ring's
strength; a trailing-edge segment the trailing-edge ring's less the first wake row's, zero in a
steady wake) carries the Kutta-Joukowski force ``F_s = rho Gamma_s (u_s - X_dot_s) x (b - a)``, with
``u_s`` the free stream plus the velocity induced by all bound and wake vorticity (and the mirror
image) at the segment's force point (its own segment and any segment on the same line induce
nothing there) and ``X_dot_s`` its end nodes' velocities interpolated there. The force point is a
chordwise segment's midpoint, and on a spanwise segment the point at its ring's operator site's
spanwise fraction (``Lattice.site_fraction``): the mid-angle point of a cosine spacing, where the
discrete sheet's downwash converges at second order as at the operator sites (at the midpoint the
induced drag converges at first order in the spanwise panel count, 2 % low at 64 panels). The normal part of the force stays
the moving-surface Bernoulli pressure, which carries the unsteady ``rho dGamma/dt dA n`` term and
is verified against Wagner's and Theodorsen's functions and the lifting-surface lift slope; what
it lacks is the in-plane part, so the complete panel force is
``f_r = rho pi_r n_r dA_r + sum_s w_rs (I - n_r n_r^T) F_s``: the part of each segment force
tangent to the panel it is assigned to. Assignment (the segment forces act at the pressure sites,
where the pullback takes every panel force): a spanwise segment to the ring whose leading segment
it is (its bound vortex lies on that panel's quarter chord), a trailing-edge segment to its ring,
a chordwise segment half to each of its two rings (wholly to a lone one), a segment on a symmetry
plane to none (it cancels with its mirror image). In steady flow the in-plane part of the
Kutta-Joukowski force is exactly what the pressure integral misses (Katz and Plotkin's induced
drag and leading-edge suction); in unsteady flow it is Simpson et al.'s in-plane force, which has
no ``dGamma/dt`` term (that term is normal to the surface). Keeping the verified normal force
rather than replacing it by the Kutta-Joukowski normal component leaves every pressure result
unchanged; the two normal forces agree on a rigid planar steady wing. The power of the complete
force is still ``sum f . X_dot_P`` at the pressure sites, the pulled-back forces' power.

Symmetry plane (:attr:`pinflex.aero.lattice.LatticeOptions.symmetry`): with ``SymmetryPlane.XZ`` the plane
``y = 0`` of the lattice's frame is a mirror, and every influence -- the bound influence matrix,
the first wake row's columns of a steady solve, the wake's velocity at the sites, the induced
velocity of free-wake convection, of the pressure and of the force -- adds the mirror image of
the bound and wake rings. A reflection ``M = diag(1, -1, 1)`` reverses orientation: the image of a
segment ``a -> b`` of strength ``Gamma`` runs ``M a -> M b`` with ``-Gamma``, so its velocity at ``x``
is ``M u(M x)``, ``u`` the velocity of the original segments: the image is evaluated at the
mirrored targets by the same kernels. The free stream must lie in the plane (no ``y`` component).

Gusts (:mod:`pinflex.aero.gust`): a frozen gust's velocity joins the free stream at every operator,
pressure and force site at its own position and time (so ``u_bar``, the normal wash and the
Kutta-Joukowski velocity all see it), and in step 2 every wake node convects with it as well, at the
node's position at ``t_n``. A gust must lie in a symmetry plane (it is uniform across the stream).

Wake truncation: with ``max_wake_rows`` the oldest rows are dropped, and the last node row is moved
back by ``SHED_LEAD`` steps, so a truncated wake is ``max_wake_rows U dt`` long whatever the lead
(:func:`wake_row_distances`; the static start's discrete steady wake is then the same at every ``dt``). The steady VLM is the
special case of one wake row reaching ``steady_wake_length`` downstream along the free stream.
"""

from __future__ import annotations

import enum
import time
import weakref
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetrs as _getrs

from .. import attachment as at
from ..errors import InputError, NumericalFailure
from ..kernels import kernel
from ..kernels.biot_savart import rows_velocity_kernel, segment_velocity_kernel
from ..kernels.threads import kernel_region
from .biot_savart import segment_normalwash_matrix, segment_velocity
from .gust import Gust
from .lattice import Lattice, ring_segments

__all__ = [
    "AeroError",
    "FlightCondition",
    "WakeModel",
    "PressureForm",
    "ForceForm",
    "UVLMOptions",
    "SurfaceState",
    "LatticeGeometry",
    "lattice_geometry",
    "Wake",
    "SHED_LEAD",
    "wake_row_distances",
    "FarWakeField",
    "AeroLoads",
    "solve_steady",
    "UVLMResult",
    "StepParts",
    "lattice_rates",
    "resolve_rates",
    "surface_states",
    "bound_segments",
    "wake_segments",
    "induced_velocity",
    "lattice_induced_velocity",
    "bound_aic",
    "pressure_velocity_points",
    "normalwash_matrix",
    "AeroDivergenceError",
    "simulate_uvlm",
]


class AeroError(InputError):
    """Bad aerodynamic input (names the quantity and the value)."""


class AeroDivergenceError(NumericalFailure, RuntimeError):
    """A UVLM run that produced a non-finite state; ``.result`` holds the steps so far."""

    def __init__(self, message: str, result):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class FlightCondition:
    """Free stream and air.

    Attributes
    ----------
    velocity : tuple of 3 floats
        Velocity of the air in the world frame (m/s); a flying aircraft in still air has zero
        here and carries its motion in the surface velocities.
    density : float
        Air density (kg/m^3).
    """

    velocity: tuple = (10.0, 0.0, 0.0)
    density: float = 1.225

    def __post_init__(self):
        v = np.asarray(self.velocity, dtype=float)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise AeroError(f"flight condition: velocity must be 3 finite numbers, got {self.velocity}")
        if not (np.isfinite(self.density) and self.density > 0):
            raise AeroError(f"flight condition: density must be positive, got {self.density}")


class WakeModel(enum.Enum):
    PRESCRIBED = "prescribed"
    """Wake nodes convect with the free stream (frozen shape)."""
    FREE = "free"
    """Wake nodes convect with the local velocity (free stream plus induced)."""


class PressureForm(enum.Enum):
    BERNOULLI = "bernoulli"
    """The moving-surface Bernoulli relation with the dual basis (eq:bernoulli)."""
    KATZ_PLOTKIN = "katz_plotkin"
    """Katz and Plotkin's panel form: unit tangents over panel edge lengths (cross-check)."""


class ForceForm(enum.Enum):
    COMPLETE = "complete"
    """The pressure force plus the in-plane part of the bound segments' Kutta-Joukowski force (module notes):
    leading-edge suction and induced drag."""
    PRESSURE = "pressure"
    """The pressure force ``rho pi n dA`` alone (normal to the panels: no suction, no induced drag)."""


@dataclass(frozen=True)
class UVLMOptions:
    """Time stepping, wake and pressure options.

    Attributes
    ----------
    dt : float
        Time step (s).
    wake : WakeModel
    max_wake_rows : int or None
        Keep at most this many wake rows (oldest dropped); ``None`` keeps all.
    pressure : PressureForm
    steady_wake_length : float
        Length of the single wake row of a steady solve (m).
    force : ForceForm
        The panel forces: complete (default) or the pressure force alone.
    """

    dt: float = 0.01
    wake: WakeModel = WakeModel.PRESCRIBED
    max_wake_rows: int | None = None
    pressure: PressureForm = PressureForm.BERNOULLI
    steady_wake_length: float = 1000.0
    force: ForceForm = ForceForm.COMPLETE


@dataclass(frozen=True)
class SurfaceState:
    """State and rates of one attached surface's component (defaults: at rest in the reference).

    ``x, x_dot (N, 6)`` beam nodal coordinates and rates, ``B (4, 4)`` root pose, ``V_B (6,)`` its
    body twist, ``alpha, alpha_dot`` the chart's morphing parameter.
    """

    x: np.ndarray | None = None
    x_dot: np.ndarray | None = None
    B: np.ndarray | None = None
    V_B: np.ndarray | None = None
    alpha: float = 0.0
    alpha_dot: float = 0.0


@dataclass
class LatticeGeometry:
    """The lattice at one instant (Data): world positions (m), normals, velocities (m/s)."""

    nodes: np.ndarray
    X_O: np.ndarray
    n_O: np.ndarray
    V_O: np.ndarray
    X_P: np.ndarray
    n_P: np.ndarray
    V_P: np.ndarray
    dA: np.ndarray
    X_u: np.ndarray
    X_v: np.ndarray
    dual: np.ndarray
    pressure_evaluation: tuple | None = field(default=None, repr=False)
    """``(PointSet, SurfaceEvaluation, rows)``: the pressure sites of all surfaces and the rows of the lattice's
    evaluation that hold them (reused by the load pullback)."""
    point_evaluation: tuple | None = field(default=None, repr=False)
    """``(PointSet, SurfaceEvaluation, scatter)``: every lattice point's evaluation and where it goes
    (reused by :func:`lattice_rates`)."""
    V_N: np.ndarray | None = None
    """Velocities of the nodes (m/s), ``(N, 3)``."""


def surface_states(lat: Lattice, states) -> list[SurfaceState]:
    """One :class:`SurfaceState` per surface of the lattice: ``states`` as a list, checked for its length.

    Parameters
    ----------
    lat : Lattice
    states : SurfaceState, sequence of SurfaceState, or None
        ``None``: every surface at rest in its reference; a single state for a one-surface lattice.

    Returns
    -------
    list of SurfaceState, one per ``lat.surfaces``

    Raises
    ------
    AeroError
        Where the number of states differs from the number of surfaces.
    """
    if states is None:
        return [SurfaceState() for _ in lat.surfaces]
    states = list(states) if isinstance(states, (list, tuple)) else [states]
    if len(states) != len(lat.surfaces):
        raise AeroError(f"need one SurfaceState per surface ({len(lat.surfaces)}), got {len(states)}")
    return states


def _rates_or_zero(att, st: SurfaceState):
    n = att.beam.n_nodes
    x = np.zeros((n, 6)) if st.x is None else st.x
    xd = np.zeros((n, 6)) if st.x_dot is None else st.x_dot
    VB = np.zeros(6) if st.V_B is None else st.V_B
    return x, xd, VB


_POINT_SETS = 8  # point sets kept per lattice (one per set of morphing parameters)


@dataclass(eq=False)
class _LatticeTables:
    """The UVLM's work arrays of one lattice, built on first use and kept here (not on the lattice): the
    point sets by morphing parameters, the trailing-edge segments' ends and node rings, the bound
    segments' end points of the last geometry, the segment signs as floats, the pressure sites' order, the
    segment forces' shares (:func:`_force_shares`)."""

    point_sets: dict = field(default_factory=dict)
    te_segment_ends: tuple | None = None
    te_node_rings: tuple | None = None
    bound_ends: tuple | None = None
    float_signs: np.ndarray | None = None
    pressure_order: np.ndarray | None = None
    force_shares: tuple | None = None
    lead_segments: np.ndarray | None = None


_TABLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Lattice -> _LatticeTables


_LAST: list = [lambda: None, None]  # the last lattice asked for (a weak reference) and its tables


def _tables(lat: Lattice) -> _LatticeTables:
    """The :class:`_LatticeTables` of ``lat`` (made on first use; they go with the lattice). A step asks for
    them about ten times, so the last lattice's are kept at hand."""
    if _LAST[0]() is lat:
        return _LAST[1]
    t = _TABLES.get(lat)
    if t is None:
        t = _TABLES[lat] = _LatticeTables()
    _LAST[:] = [weakref.ref(lat), t]
    return t


def _lattice_points(lat: Lattice, alphas: tuple):
    """The lattice's material points as attachment point sets: ``(all, pressure, scatter)``, built once per
    lattice and morphing parameters. ``all`` holds, surface by surface, its nodes, operator sites and
    pressure sites; ``scatter[key] = (rows, sources, gather)`` maps them back to the lattice's arrays
    (``key`` ``"N"``, ``"O"``, ``"P"``): ``out[rows] = all[sources]``, or at once ``out = all[gather]``."""
    cache = _tables(lat).point_sets
    hit = cache.get(alphas)
    if hit is not None:
        return hit
    patches, us, vs, dst = [], [], [], {"N": [], "O": [], "P": []}
    src = {"N": [], "O": [], "P": []}
    offset = 0
    for si in range(len(lat.surfaces)):
        parts = (("N", lat.nodes), ("O", lat.operator), ("P", lat.pressure))
        idx = [np.flatnonzero(site.surface == si) for _, site in parts]
        for (key, _), sel in zip(parts, idx):
            dst[key].append(sel)
            src[key].append(offset + np.arange(len(sel)))
            offset += len(sel)
        patches.append(np.concatenate([site.patch[sel] for (_, site), sel in zip(parts, idx)]))
        us.append(np.concatenate([site.u[sel] for (_, site), sel in zip(parts, idx)]))
        vs.append(np.concatenate([site.v[sel] for (_, site), sel in zip(parts, idx)]))
    everything = at.point_set(lat.surfaces, patches, us, vs, alphas)
    scatter = {}
    for k in dst:
        rows, sources = np.concatenate(dst[k]), np.concatenate(src[k])
        gather = np.empty(len(rows), dtype=np.int64)
        gather[rows] = sources  # every node and site belongs to one surface: rows is a permutation
        scatter[k] = (rows, sources, gather)
    s_P = [np.flatnonzero(lat.pressure.surface == si) for si in range(len(lat.surfaces))]
    p = lat.pressure
    pressure = at.point_set(
        lat.surfaces, [p.patch[s] for s in s_P], [p.u[s] for s in s_P], [p.v[s] for s in s_P], alphas
    )
    if len(cache) >= _POINT_SETS:
        cache.pop(next(iter(cache)))
    cache[alphas] = (everything, pressure, scatter)
    return cache[alphas]


def lattice_geometry(lat: Lattice, states=None) -> LatticeGeometry:
    """Evaluate nodes and sites of the lattice for the surfaces' states (one batch over all surfaces and sites)."""
    states = surface_states(lat, states)
    ps, ps_P, scatter = _lattice_points(lat, tuple(float(st.alpha) for st in states))
    xs, xds, VBs = zip(*[_rates_or_zero(att, st) for att, st in zip(lat.surfaces, states)])
    ev = at.evaluate_points(ps, xs, [st.B for st in states])
    V = at.point_velocities(ps, ev, xds, VBs, [st.alpha_dot for st in states])
    return _scattered(lat, ps, ps_P, scatter, ev, V, _station_velocities(lat, ps, ev, xds, VBs, states))


def _station_velocities(lat: Lattice, ps, ev, xds, VBs, states):
    """With :attr:`LatticeOptions.rhs_at_station` the velocities of every point's section origin (the
    no-penetration velocity's station proxy, eq:rhs_proxy_error); otherwise ``None``."""
    if not lat.options.rhs_at_station:
        return None
    rho = np.zeros_like(ev.rho)
    rho.flags.writeable = ev.rho.flags.writeable  # the compiled kernel's loaded signature: no second one
    return at.point_velocities(ps, replace(ev, rho=rho), xds, VBs, [st.alpha_dot for st in states])


def _scattered(lat: Lattice, ps, ps_P, scatter, ev, V, V_station=None) -> LatticeGeometry:
    """The lattice's arrays from one evaluation ``ev`` of all its points with their velocities ``V``
    (``V_O`` from ``V_station`` where given: :func:`_station_velocities`)."""
    nodes = ev.X[scatter["N"][2]]
    out = {"V_N": V[scatter["N"][2]]}
    for key in ("O", "P"):
        g = scatter[key][2]
        out["X_" + key], out["n_" + key], out["V_" + key] = ev.X[g], ev.normal[g], V[g]
    if V_station is not None:
        out["V_O"] = V_station[scatter["O"][2]]
    _, s_, g = scatter["P"]
    dA = ev.area_density[g] * lat.panel_du * lat.panel_dv
    dual, X_u, X_v = ev.dual[g], ev.X_u[g], ev.X_v[g]
    pressure = (ps_P, ev, s_)  # rows s_ of ev: the pressure sites surface by surface (the pressure set's order)
    return LatticeGeometry(
        nodes=nodes, dA=dA, dual=dual, X_u=X_u, X_v=X_v, pressure_evaluation=pressure,
        point_evaluation=(ps, ev, scatter), **out,
    )  # fmt: skip


def lattice_rates(lat: Lattice, geom: LatticeGeometry, states) -> LatticeGeometry:
    """``geom`` with the site and node velocities ``V_O, V_P, V_N`` of new surface rates (eq:surface_velocity).

    The positions, normals and areas stay those of ``geom``; only the rates of ``states``
    (``x_dot``, ``V_B``, ``alpha_dot``) are used, on the section maps evaluated for ``geom``. With
    the rates ``geom`` was built with, the result equals ``geom`` bit for bit.

    Parameters
    ----------
    geom : LatticeGeometry
        From :func:`lattice_geometry` (not the rigid-lattice shortcut).
    states : list of SurfaceState
        One per surface; their positions are ignored.
    """
    if geom.point_evaluation is None:
        raise AeroError("lattice_rates needs a geometry from lattice_geometry (it keeps the point evaluation)")
    states = surface_states(lat, states)
    ps, ev, scatter = geom.point_evaluation
    xds = [_rates_or_zero(att, st)[1] for att, st in zip(lat.surfaces, states)]
    VBs = [_rates_or_zero(att, st)[2] for att, st in zip(lat.surfaces, states)]
    V = at.point_velocities(ps, ev, xds, VBs, [st.alpha_dot for st in states])
    V_station = _station_velocities(lat, ps, ev, xds, VBs, states)
    V_O = (V if V_station is None else V_station)[scatter["O"][2]]
    return replace(geom, V_O=V_O, V_P=V[scatter["P"][2]], V_N=V[scatter["N"][2]])


def _rigid_geometry(lat: Lattice, st: SurfaceState, cache: dict) -> LatticeGeometry:
    """Geometry of an undeformed surface moved rigidly by ``B`` with body twist ``V_B``.

    The component-frame geometry is evaluated once; world positions, normals and tangents follow
    by the rotation, and velocities are the rigid field ``R (v + w x X_c)`` of eq:surface_velocity.
    """
    if "c" not in cache:
        cache["c"] = lattice_geometry(lat, [SurfaceState()])
    c = cache["c"]
    B = np.eye(4) if st.B is None else np.asarray(st.B, dtype=float)
    VB = np.zeros(6) if st.V_B is None else np.asarray(st.V_B, dtype=float)
    R, p = B[:3, :3], B[:3, 3]

    def vel(Xc):
        return (VB[:3] + np.cross(VB[3:], Xc)) @ R.T

    return LatticeGeometry(
        nodes=c.nodes @ R.T + p, X_O=c.X_O @ R.T + p, n_O=c.n_O @ R.T, V_O=vel(c.X_O),
        X_P=c.X_P @ R.T + p, n_P=c.n_P @ R.T, V_P=vel(c.X_P), dA=c.dA, X_u=c.X_u @ R.T, X_v=c.X_v @ R.T,
        dual=c.dual @ R.T, V_N=vel(c.nodes),
    )  # fmt: skip


SHED_LEAD = 0.0
"""The extra steps of free-stream convection a wake row takes in its first step (the module notes, 2)."""


def wake_row_distances(rows: int) -> np.ndarray:
    """``(rows + 1,)``: how far behind the trailing edge the node rows of a fixed wing's prescribed wake
    truncated at ``rows`` rows lie, in units of ``U dt``: ``0, 1 + SHED_LEAD, 2 + SHED_LEAD, ...,
    rows - 1 + SHED_LEAD, rows`` (the truncation keeps the wake's length, :func:`simulate_uvlm`)."""
    d = np.arange(rows + 1, dtype=float)
    d[1:-1] += SHED_LEAD
    return d


@dataclass
class Wake:
    """Wake rows (Data): ``nodes (rows + 1, Nt, 3)`` on the trailing-edge node lines, ``gamma (rows, T)``."""

    nodes: np.ndarray
    gamma: np.ndarray

    @property
    def rows(self) -> int:
        return self.gamma.shape[0]


def _wake_rings(lat: Lattice, rows: int) -> np.ndarray:
    """Ring node indices into the flattened wake nodes ``(rows + 1) * Nt``, shape ``(rows * T, 4)``."""
    Nt = len(lat.te_nodes)
    p, q = lat.te_segment_nodes[:, 0], lat.te_segment_nodes[:, 1]  # root, tip
    r = np.arange(rows)[:, None]
    ring = np.stack([r * Nt + p, r * Nt + q, (r + 1) * Nt + q, (r + 1) * Nt + p], axis=-1)
    return ring.reshape(-1, 4)


def _wake_strengths(lat: Lattice, wake: Wake):
    """Net strengths of the wake's segments on its structured rows: ``span (rows + 1, T)``, ``chord (rows, Nt)``.

    Spanwise lines ``r = 0..rows`` carry ``Gamma[r] - Gamma[r-1]`` (the ring ahead minus the ring
    behind), the streamwise lines at trailing-edge node ``i`` carry the ring on whose tip side
    they are minus the ring on whose root side they are.
    """
    G, rows = wake.gamma, wake.rows
    Gpad = np.concatenate([np.zeros((1, G.shape[1])), G, np.zeros((1, G.shape[1]))])
    tip_of, root_of = _te_node_rings(lat)
    Gz = np.concatenate([G, np.zeros((rows, 1))], axis=1)  # index T is "no ring"
    return Gpad[1:] - Gpad[:-1], Gz[:, tip_of] - Gz[:, root_of]


def wake_segments(lat: Lattice, wake: Wake):
    """The wake's vortex segments with their net strengths (:func:`_wake_strengths`), each segment once:
    the spanwise ones row by row, then the streamwise ones.

    Parameters
    ----------
    lat : Lattice
    wake : Wake
        ``rows`` rows of rings on ``wake.nodes (rows + 1, Nt, 3)``.

    Returns
    -------
    a, b : ndarray, shape (S, 3)
        Segment start and end points (m); ``S = (rows + 1) T + rows Nt`` (none without rows).
    gamma : ndarray, shape (S,)
        Net segment strengths (m^2/s).
    """
    rows = wake.rows
    if rows == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    W = wake.nodes
    p, q = lat.te_segment_nodes[:, 0], lat.te_segment_nodes[:, 1]
    span_g, chord_g = _wake_strengths(lat, wake)
    span_a, span_b = W[:, p].reshape(-1, 3), W[:, q].reshape(-1, 3)
    chord_a, chord_b = W[:-1].reshape(-1, 3), W[1:].reshape(-1, 3)
    return (
        np.concatenate([span_a, chord_a]), np.concatenate([span_b, chord_b]),
        np.concatenate([span_g.reshape(-1), chord_g.reshape(-1)]),
    )  # fmt: skip


@dataclass(eq=False)
class FarWakeField:
    """The velocity a wake's far rows induce at one step's load sites, held for every solve of that step.

    A step solved several times on one wake (the iterates of a coupled step, the columns of a
    difference Jacobian) moves only its newest rows with the surface: the rows from ``near_rows`` on
    convect with the free stream (or with the velocity of the state before the step) whatever the
    iterate, so their velocity moves only with the sites, by the iterates' position corrections
    (``dt^2/4`` times an acceleration correction). The first solve evaluates the far rows'
    velocity at its sites and keeps it; the others evaluate the near rows alone and add it. The
    superposition is exact (the wake is a sum of rings; the row where near and far meet carries
    each side's ring strength), so the only difference from evaluating all rows at every solve is
    the far rows' velocity gradient times the sites' motion between solves.

    Attributes
    ----------
    near_rows : int
        Rows evaluated at every solve (the newest; at least 1, which moves with the trailing edge).
    velocity : ndarray (n, 3) or None
        The far rows' velocity at the first solve's sites (m/s).
    first_far_row : ndarray (Nt, 3) or None
        The nodes where the far rows begin at the first solve: a solve whose wake does not have them
        (another step's wake) evaluates every row itself.
    """

    near_rows: int = 8
    velocity: np.ndarray | None = None
    first_far_row: np.ndarray | None = None

    def velocity_at(self, lat: Lattice, wake: Wake, points: np.ndarray) -> np.ndarray:
        """The wake's velocity at ``points (n, 3)``: the near rows' evaluated, the far rows' held."""
        k = self.near_rows
        if wake.rows <= k:
            return _rows_velocity(lat, wake, points)
        boundary = wake.nodes[k]
        if self.velocity is None:
            self.velocity = _rows_velocity(lat, Wake(nodes=wake.nodes[k:], gamma=wake.gamma[k:]), points)
            self.first_far_row = boundary.copy()
        elif self.velocity.shape != points.shape or not np.array_equal(self.first_far_row, boundary):
            return _rows_velocity(lat, wake, points)
        return _rows_velocity(lat, Wake(nodes=wake.nodes[: k + 1], gamma=wake.gamma[:k]), points) + self.velocity


def _wake_velocity(lat: Lattice, wake: Wake, points: np.ndarray, far: FarWakeField | None = None) -> np.ndarray:
    """Velocity induced by the wake at ``points (n, 3)`` (checked, finite) on its structured rows
    (:func:`pinflex.aero.biot_savart.rows_velocity`): the same sum as the segments of
    :func:`wake_segments`, with each node's distance to a point taken once; with ``far``, its far
    rows' velocity held as :class:`FarWakeField` says."""
    if wake.rows == 0:
        return np.zeros_like(points)
    if far is not None:
        return far.velocity_at(lat, wake, points)
    return _rows_velocity(lat, wake, points)


def _rows_velocity(lat: Lattice, wake: Wake, points: np.ndarray) -> np.ndarray:
    """:func:`_wake_velocity` of every row of ``wake`` (at least one)."""
    span_g, chord_g = _wake_strengths(lat, wake)
    x = _image_targets(lat, points)
    with kernel_region("rows_velocity", len(x) * (span_g.size + chord_g.size)) as n:
        u = rows_velocity_kernel(
            np.ascontiguousarray(x.T), np.ascontiguousarray(wake.nodes.transpose(2, 0, 1)), span_g,
            np.ascontiguousarray(chord_g), *_te_segment_ends(lat), float(lat.core) ** 2, min(n, max(len(x), 1)),
        ).T  # fmt: skip
    return _with_image(lat, u, len(points))


_MIRROR = np.array([1.0, -1.0, 1.0])
"""The reflection ``M`` in the symmetry plane ``y = 0`` (a diagonal)."""


def _image_targets(lat: Lattice, points: np.ndarray) -> np.ndarray:
    """``points (n, 3)``, and with a symmetry plane their mirror images after them ``(2 n, 3)``: the image
    vorticity's velocity at ``x`` is ``M u(M x)`` (module notes), evaluated with the targets."""
    if not lat.symmetric:
        return points
    return np.concatenate([points, points * _MIRROR])


def _with_image(lat: Lattice, u: np.ndarray, n: int) -> np.ndarray:
    """The velocity at the first ``n`` targets of :func:`_image_targets` plus the image's, ``M u(M x)``."""
    if not lat.symmetric:
        return u
    return u[:n] + u[n:] * _MIRROR


def _te_segment_ends(lat: Lattice):
    """The trailing-edge segments' root and tip node indices (into ``te_nodes``), contiguous int64 (cached)."""
    t = _tables(lat)
    if t.te_segment_ends is None:
        t.te_segment_ends = tuple(np.array(lat.te_segment_nodes[:, k], dtype=np.int64) for k in (0, 1))
    return t.te_segment_ends


def _te_node_rings(lat: Lattice):
    """For each trailing-edge node, the trailing-edge segment whose tip (root) it is; ``T`` if none (cached)."""
    t = _tables(lat)
    if t.te_node_rings is None:
        t.te_node_rings = _te_node_rings_of(lat)
    return t.te_node_rings


def _te_node_rings_of(lat: Lattice):
    T, Nt = lat.te_segment_nodes.shape[0], len(lat.te_nodes)
    tip_of, root_of = np.full(Nt, T), np.full(Nt, T)
    tip_of[lat.te_segment_nodes[:, 1]] = np.arange(T)
    root_of[lat.te_segment_nodes[:, 0]] = np.arange(T)
    return tip_of, root_of


@kernel("i2 f2 f1 f1")
def _segment_strengths(owner, sign, gamma, out):
    """Net strength of each segment: the sum of its owning rings' strengths with their orientation."""
    for j in range(owner.shape[0]):
        acc = 0.0
        for k in range(owner.shape[1]):
            if owner[j, k] >= 0:
                acc += sign[j, k] * gamma[owner[j, k]]
        out[j] = acc


def bound_segments(lat: Lattice, geom: LatticeGeometry, gamma: np.ndarray):
    """The bound rings' unique segments with their net strengths: each the sum of its owning rings'
    strengths with their orientation.

    Parameters
    ----------
    lat : Lattice
    geom : LatticeGeometry
        The lattice at one instant (its ``nodes``).
    gamma : ndarray, shape (R,)
        Ring strengths (m^2/s).

    Returns
    -------
    a, b : ndarray, shape (S, 3)
        Segment start and end points (m), the segments of ``lat.segments``.
    gamma : ndarray, shape (S,)
        Net segment strengths (m^2/s).
    """
    g = np.empty(lat.owner.shape[0])
    _segment_strengths(lat.owner, _float_signs(lat), np.ascontiguousarray(gamma, dtype=float), g)
    return geom.nodes[lat.segments[:, 0]], geom.nodes[lat.segments[:, 1]], g


def _lead_segments(lat: Lattice) -> np.ndarray:
    """``(R,)``: each ring's leading (bound-vortex) segment, cached."""
    t = _tables(lat)
    if t.lead_segments is None:
        N = lat.n_nodes
        keys = lat.segments[:, 0] * N + lat.segments[:, 1]
        a, b = lat.rings[:, 0], lat.rings[:, 1]
        t.lead_segments = np.searchsorted(keys, np.minimum(a, b) * N + np.maximum(a, b))
    return t.lead_segments


def pressure_velocity_points(lat: Lattice, geom: LatticeGeometry) -> np.ndarray:
    """``(R, 3)``: where the velocities of the pressure at the sites ``X_P`` are taken -- the point of the
    ring's straight bound segment at the site's spanwise fraction (the spanwise force point of
    :func:`_force_shares`). ``X_P`` is that point on the attachment's curved surface; on a deformed
    surface it lies a little off the straight segment, where the segment's own velocity is near
    singular, while on the segment the segment induces nothing."""
    return _bound_ends(lat, geom)[3][_lead_segments(lat)]


def _bound_ends(lat: Lattice, geom: LatticeGeometry):
    """``(nodes, A, B, midpoints, x_P, x_all)``: the bound segments' ends ``(3, S)`` and force points ``(S, 3)``
    (their midpoints, a spanwise segment's at its ring's operator site's spanwise fraction: :func:`_force_shares`),
    and the targets of :func:`_bound_velocity` with their images (:func:`_image_targets`), the pressure
    sites alone and followed by the force points; gathered once per lattice geometry (a geometry with new
    rates, :func:`lattice_rates`, shares its nodes, its pressure sites and them)."""
    t = _tables(lat)
    cached = t.bound_ends
    if cached is None or cached[0] is not geom.nodes:
        a, b = geom.nodes[lat.segments[:, 0]], geom.nodes[lat.segments[:, 1]]
        mid = a + _force_shares(lat)[4][:, None] * (b - a)
        on = mid[_lead_segments(lat)]  # the pressure's velocity points (pressure_velocity_points)
        x_P = np.ascontiguousarray(_image_targets(lat, on))
        x_all = np.ascontiguousarray(_image_targets(lat, np.concatenate([on, mid])))
        cached = t.bound_ends = (geom.nodes, np.ascontiguousarray(a.T), np.ascontiguousarray(b.T), mid, x_P, x_all)
    return cached


def _bound_velocity(lat: Lattice, geom: LatticeGeometry, gamma: np.ndarray, midpoints: bool = False) -> np.ndarray:
    """Velocity induced by the bound rings of strengths ``gamma (R,)`` (and their image) at the pressure sites
    ``X_P``, and with ``midpoints`` also at the bound segments' force points after them, ``(R [+ S], 3)``
    (the compiled kernel on :func:`bound_segments`, the ends of :func:`_bound_ends`)."""
    _, A, B, mid, x_P, x_all = _bound_ends(lat, geom)
    g = np.empty(lat.owner.shape[0])
    _segment_strengths(lat.owner, _float_signs(lat), np.ascontiguousarray(gamma, dtype=float), g)
    x = x_all if midpoints else x_P
    n = lat.n_rings + (len(mid) if midpoints else 0)
    with kernel_region("segment_velocity", len(x) * len(g)):
        u = segment_velocity_kernel(x, A, B, g, float(lat.core) ** 2)
    return _with_image(lat, u, n)


def _float_signs(lat: Lattice) -> np.ndarray:
    """The lattice's segment orientations ``sign`` as contiguous float64 (cached)."""
    t = _tables(lat)
    if t.float_signs is None:
        t.float_signs = np.ascontiguousarray(lat.sign, dtype=float)
    return t.float_signs


def _induced(points, part, core) -> np.ndarray:
    """:func:`induced_velocity` of one segment set built here from checked geometry (finite lattice points, a
    wake checked at every step): the compiled kernel without the public entry's checks."""
    a, b, g = part
    if len(g) == 0:
        return np.zeros_like(points)
    with kernel_region("segment_velocity", len(points) * len(g)):
        return segment_velocity_kernel(
            np.ascontiguousarray(points), np.ascontiguousarray(a.T), np.ascontiguousarray(b.T),
            np.ascontiguousarray(g, dtype=float), float(core) ** 2,
        )  # fmt: skip


def induced_velocity(points, parts, core, single: bool = False) -> np.ndarray:
    """Velocity induced at ``points`` by the segment sets ``parts = [(a, b, g), ...]``
    (:func:`pinflex.aero.biot_savart.segment_velocity` of their union).

    Parameters
    ----------
    points : ndarray, shape (P, 3)
        Target points (m).
    parts : list of (ndarray (S_k, 3), ndarray (S_k, 3), ndarray (S_k,))
        Segment starts, ends (m) and strengths (m^2/s), e.g. :func:`bound_segments`,
        :func:`wake_segments`.
    core : float
        Core radius ``delta`` (m).
    single : bool
        Evaluate in single precision (free-wake convection).

    Returns
    -------
    ndarray, shape (P, 3)
        Induced velocity (m/s).
    """
    a = np.concatenate([p[0] for p in parts])
    b = np.concatenate([p[1] for p in parts])
    g = np.concatenate([p[2] for p in parts])
    if len(g) == 0:
        return np.zeros_like(points)
    return segment_velocity(points, a, b, g, core, single=single)


def lattice_induced_velocity(lat: Lattice, points, parts, single: bool = False) -> np.ndarray:
    """:func:`induced_velocity` of ``parts`` with the lattice's core and, with a symmetry plane, their mirror
    image (module notes), at ``points (P, 3)``: ``(P, 3)`` (m/s)."""
    points = np.asarray(points, dtype=float)
    u = induced_velocity(_image_targets(lat, points), parts, lat.core, single=single)
    return _with_image(lat, u, len(points))


def normalwash_matrix(lat: Lattice, points, normals, seg_start, seg_end, owner, sign, n_columns: int) -> np.ndarray:
    """:func:`pinflex.aero.biot_savart.segment_normalwash_matrix` with the lattice's core and, with a symmetry
    plane, the mirror image of the segments: ``n . M u(M x) = (M n) . u(M x)`` added (module notes).

    Returns
    -------
    ndarray, shape (P, n_columns)
        Normal velocity at each point per unit strength of each column's segments and their image (1/m).
    """
    P = len(points)
    if lat.symmetric:
        points = np.concatenate([points, points * _MIRROR])
        normals = np.concatenate([normals, normals * _MIRROR])
    A = segment_normalwash_matrix(points, normals, seg_start, seg_end, owner, sign, n_columns, lat.core)
    return A if not lat.symmetric else A[:P] + A[P:]


def bound_aic(lat: Lattice, geom: LatticeGeometry) -> np.ndarray:
    """The bound rings' aerodynamic influence matrix ``A_b`` (eq:AIC): the normal-wash at each operator
    site ``X_O`` with normal ``n_O`` of each ring at unit strength.

    Parameters
    ----------
    lat : Lattice
    geom : LatticeGeometry
        The lattice at one instant.

    Returns
    -------
    ndarray, shape (R, R)
        ``A_b[i, r]``: normal velocity at site ``i`` per unit strength of ring ``r`` (1/m).
    """
    a, b = geom.nodes[lat.segments[:, 0]], geom.nodes[lat.segments[:, 1]]
    return normalwash_matrix(lat, geom.X_O, geom.n_O, a, b, lat.owner, lat.sign, lat.n_rings)


def _first_row_aic(lat: Lattice, geom: LatticeGeometry, row_nodes: np.ndarray) -> np.ndarray:
    """Influence of the newest wake row (unit strengths) on the trailing-edge rings' columns."""
    T = lat.te_segment_nodes.shape[0]
    rings = _wake_rings(lat, 1)
    segs, owner, sign = ring_segments(rings, row_nodes.shape[0] * row_nodes.shape[1])
    flat = row_nodes.reshape(-1, 3)
    cols = np.where(owner >= 0, lat.te_rings[np.maximum(owner, 0) % T], -1)
    return normalwash_matrix(lat, geom.X_O, geom.n_O, flat[segs[:, 0]], flat[segs[:, 1]], cols, sign, lat.n_rings)


@dataclass
class AeroLoads:
    """Aerodynamic loads at one instant.

    Attributes
    ----------
    pi : ndarray, shape (R,)
        ``Delta p / rho`` at the pressure sites (m^2/s^2), ``Delta p = p_lower - p_upper``.
    forces : ndarray, shape (R, 3)
        Panel forces (N) at ``X_P``: ``pressure_forces`` plus ``inplane_forces`` (:class:`ForceForm`).
    total_force, total_moment : ndarray, shape (3,)
        Sums (moment about the world origin, N m).
    gamma : ndarray, shape (R,)
        Bound ring strengths (m^2/s).
    pressure_forces : ndarray, shape (R, 3)
        The pressure force ``rho pi n dA`` of each panel (N).
    inplane_forces : ndarray, shape (R, 3), or None
        The in-plane part of the bound segments' Kutta-Joukowski forces assigned to each panel (N,
        module notes); ``None`` for :attr:`ForceForm.PRESSURE`.
    """

    pi: np.ndarray
    forces: np.ndarray
    total_force: np.ndarray
    total_moment: np.ndarray
    gamma: np.ndarray
    lattice: Lattice = field(repr=False)
    states: list = field(repr=False)
    geometry: LatticeGeometry | None = field(default=None, repr=False)
    pressure_forces: np.ndarray | None = field(default=None, repr=False)
    inplane_forces: np.ndarray | None = field(default=None, repr=False)

    def generalized(self) -> list:
        """The panel forces pulled back through the attachment (eq:force_pullback, eq:aero_work): one
        :class:`pinflex.attachment.PulledBackForce` (root, nodal, morphing) per surface."""
        lat = self.lattice
        if self.geometry is not None and self.geometry.pressure_evaluation is not None:
            ps, ev, rows = self.geometry.pressure_evaluation
        else:
            _, ps, _ = _lattice_points(lat, tuple(float(st.alpha) for st in self.states))
            xs = [_rates_or_zero(att, st)[0] for att, st in zip(lat.surfaces, self.states)]
            ev, rows = at.evaluate_points(ps, xs, [st.B for st in self.states]), None
        return at.pullback_point_set(ps, ev, self.forces[pressure_site_order(lat)], rows)


def pressure_site_order(lat: Lattice) -> np.ndarray:
    """The pressure sites surface by surface (the order of the lattice's pressure point set), cached."""
    t = _tables(lat)
    if t.pressure_order is None:
        t.pressure_order = np.concatenate(
            [np.flatnonzero(lat.pressure.surface == si) for si in range(len(lat.surfaces))]
        )
    return t.pressure_order


def _pressure(lat, geom, gamma, gamma_dot, u_bar, u_free_wake, form: PressureForm) -> np.ndarray:
    """``pi`` of eq:discrete_bernoulli; Katz-Plotkin's form takes the free stream plus the wake's
    velocity only (the bound sheet's own tangential velocity is what its differences represent).

    The array form of :func:`_pressure_kernel`, which the steps use (the tests hold the two equal)."""
    up = np.where(lat.upstream >= 0, gamma[np.maximum(lat.upstream, 0)], 0.0)
    root = np.where(lat.rootward >= 0, gamma[np.maximum(lat.rootward, 0)], 0.0)
    Du = (gamma - up) / lat.panel_du
    Dv = (gamma - root) / lat.panel_dv
    # the jump rate averaged over the panel: its first ring_offset lies in the upstream ring
    o = lat.options.ring_offset
    up_dot = np.where(lat.upstream >= 0, gamma_dot[np.maximum(lat.upstream, 0)], 0.0)
    gamma_dot = o * up_dot + (1.0 - o) * gamma_dot
    rel = (u_bar if form is PressureForm.BERNOULLI else u_free_wake) - geom.V_P
    if form is PressureForm.BERNOULLI:
        c = np.einsum("rai,ri->ra", geom.dual, rel)  # contravariant velocity (eq:contravariant_velocity)
    else:
        Lu, Lv = np.linalg.norm(geom.X_u, axis=1), np.linalg.norm(geom.X_v, axis=1)
        c = np.stack([np.einsum("ri,ri->r", rel, geom.X_u) / Lu**2, np.einsum("ri,ri->r", rel, geom.X_v) / Lv**2], 1)
    return gamma_dot + c[:, 0] * Du + c[:, 1] * Dv


@kernel("f1 f1 i1 i1 f1 f1 f f2 f2 f2 f3 f2 f2 f2 f1 f2 f ? f1 f2 f2")
def _pressure_kernel(gamma, gamma_dot, upstream, rootward, du, dv, o, u_free_wake, u_bound, V, dual, X_u, X_v,
                     normal, dA, X, density, bernoulli, pi, f, totals):  # fmt: skip
    """:func:`_pressure` and the panel forces ``rho pi n dA`` with their sums, ring by ring (scalar kernel):
    ``totals[0]`` the force, ``totals[1]`` its moment about the world origin."""
    for k in range(6):
        totals[k // 3, k % 3] = 0.0
    for r in range(gamma.shape[0]):
        u, w = upstream[r], rootward[r]
        g_up = gamma[u] if u >= 0 else 0.0
        g_root = gamma[w] if w >= 0 else 0.0
        gd_up = gamma_dot[u] if u >= 0 else 0.0
        rel0 = u_free_wake[r, 0] - V[r, 0]
        rel1 = u_free_wake[r, 1] - V[r, 1]
        rel2 = u_free_wake[r, 2] - V[r, 2]
        if bernoulli:
            rel0 += u_bound[r, 0]
            rel1 += u_bound[r, 1]
            rel2 += u_bound[r, 2]
            c0 = dual[r, 0, 0] * rel0 + dual[r, 0, 1] * rel1 + dual[r, 0, 2] * rel2
            c1 = dual[r, 1, 0] * rel0 + dual[r, 1, 1] * rel1 + dual[r, 1, 2] * rel2
        else:
            Lu2 = X_u[r, 0] ** 2 + X_u[r, 1] ** 2 + X_u[r, 2] ** 2
            Lv2 = X_v[r, 0] ** 2 + X_v[r, 1] ** 2 + X_v[r, 2] ** 2
            c0 = (rel0 * X_u[r, 0] + rel1 * X_u[r, 1] + rel2 * X_u[r, 2]) / Lu2
            c1 = (rel0 * X_v[r, 0] + rel1 * X_v[r, 1] + rel2 * X_v[r, 2]) / Lv2
        p = o * gd_up + (1.0 - o) * gamma_dot[r] + c0 * (gamma[r] - g_up) / du[r] + c1 * (gamma[r] - g_root) / dv[r]
        pi[r] = p
        s = density * p * dA[r]
        f0, f1, f2 = s * normal[r, 0], s * normal[r, 1], s * normal[r, 2]
        f[r, 0], f[r, 1], f[r, 2] = f0, f1, f2
        totals[0, 0] += f0
        totals[0, 1] += f1
        totals[0, 2] += f2
        totals[1, 0] += X[r, 1] * f2 - X[r, 2] * f1
        totals[1, 1] += X[r, 2] * f0 - X[r, 0] * f2
        totals[1, 2] += X[r, 0] * f1 - X[r, 1] * f0


def _loads(lat, geom, states, gamma, gamma_dot, u_free_wake, u_bound, flight, form, segments=None) -> AeroLoads:
    """Pressure (:func:`_pressure`, compiled in :func:`_pressure_kernel`) and panel forces of one instant.

    ``u_free_wake, u_bound (R, 3)``: the free stream plus the wake's velocity, and the bound rings', at the
    pressure sites. ``segments = (g (S,), u (S, 3))``, the bound segments' net strengths and the velocity
    at their force points (:func:`_kj_segments`), adds the in-plane Kutta-Joukowski force
    (:attr:`ForceForm.COMPLETE`, :func:`_inplane_kernel`); without it the forces are the pressure's."""
    R = lat.n_rings
    pi, f, totals = np.empty(R), np.empty((R, 3)), np.empty((2, 3))
    c = np.ascontiguousarray
    _pressure_kernel(
        c(gamma, dtype=float), c(gamma_dot, dtype=float), lat.upstream, lat.rootward, lat.panel_du, lat.panel_dv,
        float(lat.options.ring_offset), c(u_free_wake), c(u_bound), c(geom.V_P), c(geom.dual), c(geom.X_u),
        c(geom.X_v), c(geom.n_P), c(geom.dA), c(geom.X_P), float(flight.density), form is PressureForm.BERNOULLI,
        pi, f, totals,
    )  # fmt: skip
    pressure, inplane = f, None
    if segments is not None:
        pressure, inplane = f.copy(), np.empty((R, 3))
        ring, weight, _, _, at = _force_shares(lat)
        _inplane_kernel(
            c(geom.nodes), lat.segments, at, c(segments[0]), c(segments[1]), c(geom.V_N), ring, weight, c(geom.n_P),
            c(geom.X_P), float(flight.density), inplane, f, totals,
        )  # fmt: skip
    return AeroLoads(
        pi=pi, forces=f, total_force=totals[0], total_moment=totals[1], gamma=gamma, lattice=lat, states=states,
        geometry=geom, pressure_forces=pressure, inplane_forces=inplane,
    )  # fmt: skip


@kernel("f2 i2 f1 f1 f2 f2 i2 f2 f2 f2 f f2 f2 f2")
def _inplane_kernel(nodes, segments, at, g, u, V_N, ring, weight, normal, X, density, inplane, f, totals):  # fmt: skip
    """The in-plane Kutta-Joukowski panel forces (module notes) into ``inplane (R, 3)``, added to the panel
    forces ``f (R, 3)`` and their sums ``totals (2, 3)`` (force, moment about the world origin).

    Segment ``s`` runs from node ``segments[s, 0]`` to ``segments[s, 1]`` with net strength ``g[s]`` in the
    velocity ``u[s]`` (free stream and induced, at its force point, the fraction ``at[s]`` along it); its
    force ``rho g (u - X_dot) x (b - a)``, ``X_dot`` its nodes' velocities ``V_N`` interpolated there, goes with the
    weights ``weight[s]`` to the rings ``ring[s]`` (``-1``: none), each taking the part tangent to its
    panel (normal ``normal[r]``, site ``X[r]``)."""
    for r in range(inplane.shape[0]):
        inplane[r, 0] = 0.0
        inplane[r, 1] = 0.0
        inplane[r, 2] = 0.0
    for s in range(segments.shape[0]):
        i, j = segments[s, 0], segments[s, 1]
        l0, l1, l2 = nodes[j, 0] - nodes[i, 0], nodes[j, 1] - nodes[i, 1], nodes[j, 2] - nodes[i, 2]
        t = at[s]
        w0 = u[s, 0] - (1.0 - t) * V_N[i, 0] - t * V_N[j, 0]
        w1 = u[s, 1] - (1.0 - t) * V_N[i, 1] - t * V_N[j, 1]
        w2 = u[s, 2] - (1.0 - t) * V_N[i, 2] - t * V_N[j, 2]
        k = density * g[s]
        F0, F1, F2 = k * (w1 * l2 - w2 * l1), k * (w2 * l0 - w0 * l2), k * (w0 * l1 - w1 * l0)
        for m in range(ring.shape[1]):
            r = ring[s, m]
            if r >= 0:
                n0, n1, n2 = normal[r, 0], normal[r, 1], normal[r, 2]
                fn = F0 * n0 + F1 * n1 + F2 * n2
                c = weight[s, m]
                inplane[r, 0] += c * (F0 - fn * n0)
                inplane[r, 1] += c * (F1 - fn * n1)
                inplane[r, 2] += c * (F2 - fn * n2)
    for r in range(inplane.shape[0]):
        t0, t1, t2 = inplane[r, 0], inplane[r, 1], inplane[r, 2]
        f[r, 0] += t0
        f[r, 1] += t1
        f[r, 2] += t2
        totals[0, 0] += t0
        totals[0, 1] += t1
        totals[0, 2] += t2
        totals[1, 0] += X[r, 1] * t2 - X[r, 2] * t1
        totals[1, 1] += X[r, 2] * t0 - X[r, 0] * t2
        totals[1, 2] += X[r, 0] * t1 - X[r, 1] * t0


def _force_shares(lat: Lattice):
    """``(ring (S, 2), weight (S, 2), te_segment (T,), te_wake_sign (T,), at (S,))``, cached: the rings that take
    each bound segment's force with their weights (module notes: a spanwise segment to the ring whose
    leading segment it is, a trailing-edge segment to its ring, a chordwise one half to each of its rings,
    one on a symmetry plane to none), each trailing-edge ring's rear segment with the orientation in it
    of the first wake row's leading segment (which lies on it), and where along each segment (a fraction
    from its first node) its velocity is taken: a chordwise segment's midpoint, a spanwise one's point
    at its ring's operator-site fraction (``lattice.site_fraction``: the mid-angle point of a cosine
    spacing, where the downwash of the discrete sheet converges at second order as at the sites)."""
    t = _tables(lat)
    if t.force_shares is not None:
        return t.force_shares
    N, S = lat.n_nodes, len(lat.segments)
    keys = lat.segments[:, 0] * N + lat.segments[:, 1]  # sorted (ring_segments)

    def segment_of(a, b):
        return np.searchsorted(keys, np.minimum(a, b) * N + np.maximum(a, b))

    rings, te = lat.rings, lat.te_rings
    ring, weight, at = -np.ones((S, 2), dtype=np.int64), np.zeros((S, 2)), np.full(S, 0.5)
    sides = np.unique(segment_of(rings[:, [1, 3]], rings[:, [2, 0]]))  # chordwise: tip and root sides
    own = lat.owner[sides]
    ring[sides] = own
    weight[sides] = np.where(own >= 0, 1.0 / (own >= 0).sum(axis=1, keepdims=True), 0.0)
    te_seg = segment_of(rings[te, 3], rings[te, 2])
    frac = np.full(lat.n_rings, 0.5) if lat.site_fraction is None else lat.site_fraction
    for root, tip, rs in ((rings[te, 3], rings[te, 2], te), (rings[:, 0], rings[:, 1], np.arange(lat.n_rings))):
        seg = segment_of(root, tip)
        ring[seg], weight[seg] = -1, 0.0
        ring[seg, 0], weight[seg, 0] = rs, 1.0
        at[seg] = np.where(root < tip, frac[rs], 1.0 - frac[rs])  # from the segment's first (lower) node
    if lat.plane_nodes is not None:
        on = lat.plane_nodes[lat.segments].all(axis=1)
        ring[on], weight[on] = -1, 0.0
    # the wake ring's leading segment runs root -> tip: along the stored (low, high) segment if root < tip
    te_sign = np.where(rings[te, 3] < rings[te, 2], 1.0, -1.0)
    t.force_shares = (ring, np.ascontiguousarray(weight), te_seg, te_sign, at)
    return t.force_shares


def _kj_segments(lat: Lattice, gamma: np.ndarray, wake0, u_mid: np.ndarray):
    """``(g, u)`` of :func:`_loads`: the bound segments' net strengths for the rings' ``gamma (R,)`` and the
    first wake row's ``wake0 (T,)`` (``None``: no wake) on the trailing-edge segments, and ``u_mid (S, 3)``."""
    g = np.empty(lat.owner.shape[0])
    _segment_strengths(lat.owner, _float_signs(lat), np.ascontiguousarray(gamma, dtype=float), g)
    if wake0 is not None:
        _, _, te_seg, te_sign, _ = _force_shares(lat)
        g[te_seg] += te_sign * wake0
    return g, u_mid


def _check_symmetry(lat: Lattice, U: np.ndarray, geom: LatticeGeometry | None = None) -> None:
    """With a symmetry plane: the free stream in the plane and the lattice on ``y >= 0`` (an :class:`AeroError`
    naming the surface otherwise)."""
    if not lat.symmetric:
        return
    if abs(U[1]) > 1e-12 * np.linalg.norm(U):
        raise AeroError(
            f"symmetry plane y = 0: the free stream {U.tolist()} m/s crosses it (a y component); a mirrored "
            "flow needs the free stream in the plane"
        )
    if geom is not None and geom.nodes[:, 1].min() < -lat.plane_tolerance:
        k = int(np.argmin(geom.nodes[:, 1]))
        name = lat.surfaces[int(lat.nodes.surface[k])].name
        raise AeroError(
            f"surface {name!r} crosses the symmetry plane y = 0 (a node at y = {geom.nodes[k, 1]:.6g} m): with "
            "the xz symmetry plane the lattice must stay on y >= 0"
        )


def _check_gust(lat: Lattice, gust) -> None:
    """A gust the lattice can take: with a symmetry plane, one whose velocity lies in the plane (a frozen gust
    is uniform across the stream, so it is then its own mirror image)."""
    if gust is None or not lat.symmetric:
        return
    if abs(gust.direction[1]) > 1e-12:
        raise AeroError(
            f"symmetry plane y = 0: the gust's direction {list(gust.direction)} crosses it (a y component); a "
            "mirrored flow needs the gust in the plane"
        )


def _lu_factor(A):
    """``scipy.linalg.lu_factor(A, check_finite=False)`` without its wrapper's overhead (LAPACK getrf, the
    same factors): a singular matrix is not an error here, its solution is checked for finiteness."""
    lu, piv, info = _getrf(A, overwrite_a=True)
    if info < 0:
        raise AeroError(f"LU factorization: LAPACK getrf argument {-info} is invalid")
    return lu, piv


def _lu_solve(lu, b):
    """``scipy.linalg.lu_solve`` without its wrapper's checks (LAPACK getrs on the factors of ``lu_factor``)."""
    x, info = _getrs(lu[0], lu[1], b)
    if info != 0:
        raise AeroError(f"LU back substitution failed (LAPACK getrs info {info})")
    return x


def _solve_and_load(lat, flight, options, geom, states, u_w, lu, gamma, gamma_old, first_order, wake0):
    """No penetration at the operator sites (eq:no_penetration) and the loads of one step: ``(Gamma, AeroLoads)``.

    ``u_w (2 R [+ S], 3)`` is the wake's velocity at the operator and the pressure sites (and, for the
    complete force, the bound segments' force points), ``lu`` the factors of the bound influence matrix,
    ``gamma, gamma_old`` the circulation at the step's start and one step before, ``wake0 (T,)`` the
    first wake row's strengths (``None``: no wake).
    """
    R, U, dt = lat.n_rings, np.asarray(flight.velocity, dtype=float), options.dt
    _check_symmetry(lat, U, geom)
    complete = options.force is ForceForm.COMPLETE
    if complete and len(u_w) != 2 * R + len(lat.segments):
        raise AeroError("the wake's velocity lacks the bound segments' force points: the step ran the pressure force")
    b = -(geom.n_O * (U + u_w[:R] - geom.V_O)).sum(axis=1)
    g_new = _lu_solve(lu, b)
    if not np.isfinite(g_new).all():
        return g_new, None
    u_b = _bound_velocity(lat, geom, g_new, complete)
    # dGamma/dt at fixed material coordinates: second-order backward difference (first order at step 1)
    # (steps 1 and 2 first order: a start from rest is a jump that the three-point formula would ring on)
    g_dot = (g_new - gamma) / dt if first_order else (3.0 * g_new - 4.0 * gamma + gamma_old) / (2.0 * dt)
    u_fw = U + u_w[R:]
    segments = _kj_segments(lat, g_new, wake0, u_fw[R:] + u_b[R:]) if complete else None
    return g_new, _loads(lat, geom, states, g_new, g_dot, u_fw[:R], u_b[:R], flight, options.pressure, segments)


def resolve_rates(
    lat: Lattice, flight: FlightCondition, result: UVLMResult, states, options: UVLMOptions
) -> UVLMResult:
    """The last step of ``result`` again with new surface rates, on the same positions.

    The step's positions, normals, wake and influence matrix stay (``result.last_step``); the
    surface velocities at the operator and pressure sites come from the rates of ``states``
    (:func:`lattice_rates`), and the no-penetration solve, ``dGamma/dt``, the pressure and the loads
    are those of the new rates. A coupled step uses it where an iterate changes the structure's
    velocities by ``dt/2`` times an acceleration correction and its positions only by ``dt^2/4``
    times it. With the rates of the original step the result equals it bit for bit.

    Parameters
    ----------
    result : UVLMResult
        A run of a deforming lattice (``last_step`` set), e.g. one step restarted from a wake.
    states : list of SurfaceState
        One per surface; only ``x_dot``, ``V_B`` and ``alpha_dot`` are read.
    options : UVLMOptions
        Those of the run (``dt``, ``pressure``).

    Returns
    -------
    UVLMResult
        One step: ``t, gamma, force, moment`` of the new rates, their loads, the same wake.
    """
    step = result.last_step
    if step is None:
        raise AeroError("resolve_rates needs a run of a deforming lattice that kept its last step")
    if options.dt != step.dt:
        raise AeroError(f"resolve_rates: options.dt = {options.dt} differs from the run's step {step.dt}")
    states = surface_states(lat, states)
    geom = lattice_rates(lat, step.geometry, states)
    g_new, loads = _solve_and_load(
        lat, flight, options, geom, states, step.u_wake, step.lu, step.gamma_start, step.gamma_before,
        step.first_order, _first_row(result.wake),
    )  # fmt: skip
    if loads is None:
        raise AeroDivergenceError(f"UVLM step at t = {step.t:.6g} s: non-finite bound circulation", result)
    part = replace(step, geometry=geom)
    return UVLMResult(
        np.array([step.t]), g_new[None].copy(), loads.total_force[None], loads.total_moment[None], [loads],
        result.wake, 0.0, part,
    )  # fmt: skip


def _first_row(wake: Wake | None):
    """The first wake row's strengths ``(T,)``, or ``None`` without rows."""
    return None if wake is None or wake.rows == 0 else wake.gamma[0]


def _check_finite(name, arr):
    if not np.isfinite(arr).all():
        raise AeroError(
            f"{name} is not finite at index {int(np.flatnonzero(~np.isfinite(arr).reshape(len(arr), -1).all(1))[0])}"
        )


def solve_steady(lat: Lattice, flight: FlightCondition, states=None, options: UVLMOptions = UVLMOptions()) -> AeroLoads:
    """Steady VLM: one wake row from the trailing edge to ``steady_wake_length`` along the free stream.

    The surfaces' rates in ``states`` enter the boundary condition (a steadily moving surface).
    """
    states = surface_states(lat, states)
    geom = lattice_geometry(lat, states)
    U = np.asarray(flight.velocity, dtype=float)
    speed = np.linalg.norm(U)
    if speed == 0:
        raise AeroError("steady solve needs a non-zero free stream")
    _check_symmetry(lat, U, geom)
    te = geom.nodes[lat.te_nodes]
    row = np.stack([te, te + options.steady_wake_length * U / speed])
    A = bound_aic(lat, geom) + _first_row_aic(lat, geom, row)
    b = -np.einsum("ri,ri->r", geom.n_O, U - geom.V_O)
    gamma = np.linalg.solve(A, b)
    _check_finite("steady bound circulation", gamma)
    wake = Wake(nodes=row, gamma=gamma[lat.te_rings][None, :])
    R, complete = lat.n_rings, options.force is ForceForm.COMPLETE
    on = pressure_velocity_points(lat, geom)
    x = np.concatenate([on, _bound_ends(lat, geom)[3]]) if complete else on
    u_fw = U + lattice_induced_velocity(lat, x, [wake_segments(lat, wake)])
    u_b = _bound_velocity(lat, geom, gamma, complete)
    segments = _kj_segments(lat, gamma, wake.gamma[0], u_fw[R:] + u_b[R:]) if complete else None
    return _loads(lat, geom, states, gamma, np.zeros_like(gamma), u_fw[:R], u_b[:R], flight, options.pressure, segments)


@dataclass
class StepParts:
    """What the last step of a run computed from the lattice's positions (Data, for :func:`resolve_rates`).

    Attributes
    ----------
    geometry : LatticeGeometry
        The lattice at the step's end.
    u_wake : ndarray, shape (2 R [+ S], 3)
        Velocity induced by the wake (after shedding) at the operator and the pressure sites, and for
        the complete force at the bound segments' force points (m/s).
    lu : tuple
        LU factors of the bound rings' influence matrix (eq:AIC), as ``scipy.linalg.lu_factor``.
    gamma_start, gamma_before : ndarray, shape (R,)
        Bound circulation at the step's start and one step before (m^2/s).
    first_order : bool
        The step's ``dGamma/dt`` is the first-order difference (the start of a run from rest).
    t, dt : float
        The step's end time and length (s).
    """

    geometry: LatticeGeometry
    u_wake: np.ndarray
    lu: tuple
    gamma_start: np.ndarray
    gamma_before: np.ndarray
    first_order: bool
    t: float
    dt: float


@dataclass
class UVLMResult:
    """Time history: ``t (k,)``, ``gamma (k, R)``, ``force (k, 3)``, ``moment (k, 3)``, and the last loads and wake;
    ``last_step`` keeps the last step's position-dependent parts (:func:`resolve_rates`)."""

    t: np.ndarray
    gamma: np.ndarray
    force: np.ndarray
    moment: np.ndarray
    loads: list = field(default_factory=list)
    wake: Wake | None = None
    wall_s: float = 0.0
    last_step: StepParts | None = field(default=None, repr=False)


def simulate_uvlm(
    lat: Lattice,
    flight: FlightCondition,
    kinematics: Callable[[float], list],
    n_steps: int,
    options: UVLMOptions = UVLMOptions(),
    *,
    keep_loads: bool = False,
    restart: tuple | None = None,
    far_wake: FarWakeField | None = None,
    gust: Gust | None = None,
    t_start: float = 0.0,
) -> UVLMResult:
    """Run the UVLM for ``n_steps`` steps of ``options.dt``, from rest (no wake) or from a restart.

    Parameters
    ----------
    kinematics : callable ``t -> list of SurfaceState``
        Prescribed states of the surfaces (or of coupled structural models) at time ``t``; time
        runs from 0 (the state before the first step).
    keep_loads : bool
        Keep every step's :class:`AeroLoads` (otherwise only the last).
    restart : (Wake, ndarray (R,)) or (Wake, ndarray (R,), ndarray (R,)), optional
        The wake and bound circulation at ``t = 0`` (e.g. ``(result.wake, result.gamma[-1])`` of an
        earlier run whose kinematics continue here), and optionally the circulation one step before:
        with it the run continues the second-order ``dGamma/dt`` from its first step, exactly as the
        uninterrupted run (``(result.wake, result.gamma[-1], result.gamma[-2])``).
    far_wake : FarWakeField, optional
        For the first step: its far rows' velocity held from the first run given this field (a
        coupled step solves its one UVLM step on every iterate from the same restart).
    gust : pinflex.aero.gust.Gust, optional
        A frozen gust (m/s) added to the free stream at every operator, pressure and force site at its own
        position and at every wake node it convects (explicit Euler at the step's start, as the free wake);
        the run's time ``t`` is the gust's ``t_start + t``.
    t_start : float
        s: the time of the run's ``t = 0`` in the gust's clock (a coupled step passes its own start).

    Raises
    ------
    AeroDivergenceError
        A non-finite circulation or wake (the steps so far are kept).
    """
    if not (options.dt > 0 and n_steps >= 1):
        raise AeroError(f"UVLM needs dt > 0 and at least one step, got dt = {options.dt}, n_steps = {n_steps}")
    t0 = time.perf_counter()
    dt, complete = options.dt, options.force is ForceForm.COMPLETE
    U = np.asarray(flight.velocity, dtype=float)
    _check_symmetry(lat, U)
    _check_gust(lat, gust)
    T = lat.te_segment_nodes.shape[0]
    Nt = len(lat.te_nodes)
    wake = Wake(nodes=np.zeros((1, Nt, 3)), gamma=np.zeros((0, T)))
    gamma = np.zeros(lat.n_rings)
    gamma_before = None
    if restart is not None:
        if len(restart) not in (2, 3):
            raise AeroError(f"restart must be (wake, gamma) or (wake, gamma, gamma_before), got {len(restart)} items")
        wake, gamma = restart[:2]
        gamma_before = None if len(restart) == 2 else np.array(restart[2], dtype=float)
        wake = Wake(nodes=np.array(wake.nodes, dtype=float), gamma=np.array(wake.gamma, dtype=float))
        gamma = np.array(gamma, dtype=float)
        if wake.nodes.shape[1:] != (Nt, 3) or wake.gamma.shape[1:] != (T,) or gamma.shape != (lat.n_rings,):
            raise AeroError(
                f"restart wake {wake.nodes.shape}/{wake.gamma.shape} or circulation {gamma.shape} does not fit the lattice"
            )
    if gamma_before is not None and gamma_before.shape != gamma.shape:
        raise AeroError(f"restart circulation before {gamma_before.shape} does not fit the lattice ({lat.n_rings},)")
    gamma_old = gamma if gamma_before is None else gamma_before
    first_order = 0 if gamma_before is not None else 2
    ts, gs, fs, ms, keep = [], [], [], [], []
    # the lattice at t = 0 is needed for the first wake row (no wake yet) and for free-wake convection
    needs_prev = wake.rows == 0 or options.wake is WakeModel.FREE
    geom_prev = lattice_geometry(lat, surface_states(lat, kinematics(0.0))) if needs_prev else None

    last = [None]

    def result():
        return UVLMResult(
            np.array(ts), np.array(gs), np.array(fs), np.array(ms), keep, wake, time.perf_counter() - t0, last[0]
        )

    lu = None
    rigid_cache = {}
    for n in range(n_steps):
        t = (n + 1) * dt
        states = surface_states(lat, kinematics(t))
        rigid = (
            len(lat.surfaces) == 1
            and not lat.options.rhs_at_station  # the shortcut has no stations
            and all(st.x is None and st.alpha == 0.0 for st in states)
        )
        geom = _rigid_geometry(lat, states[0], rigid_cache) if rigid else lattice_geometry(lat, states)
        # convect the wake (row 0 is the trailing edge of the previous step, which goes 1 + SHED_LEAD
        # steps), then shed a new row that carries the previous trailing-edge strength (Katz-Plotkin):
        # the vorticity shed in this step sits on the trailing-edge ring's rear segment
        old = wake.nodes if wake.rows > 0 else geom_prev.nodes[lat.te_nodes][None]
        steps = np.ones(old.shape[0])
        steps[0] += SHED_LEAD  # the row leaving the trailing edge (module notes, 2; no lead by default)
        if options.wake is WakeModel.FREE:
            flat = old.reshape(-1, 3)
            parts = [bound_segments(lat, geom_prev, gamma), wake_segments(lat, wake)]
            velocity = (U + lattice_induced_velocity(lat, flat, parts, single=True)).reshape(old.shape)
        else:
            velocity = np.broadcast_to(U, old.shape)
        if gust is not None:  # the gust at the nodes where the step starts (explicit Euler)
            velocity = velocity + gust.velocity_at(old, t_start + t - dt)
        moved = old + (steps * dt)[:, None, None] * velocity
        nodes = np.concatenate([geom.nodes[lat.te_nodes][None], moved])
        gam = np.concatenate([gamma[lat.te_rings][None], wake.gamma])
        if options.max_wake_rows is not None and gam.shape[0] > options.max_wake_rows:
            rows = options.max_wake_rows
            nodes, gam = nodes[: rows + 1].copy(), gam[:rows]
            # the truncated wake ends ``max_wake_rows U dt`` behind the edge, whatever the lead
            nodes[-1] -= SHED_LEAD * dt * velocity[rows - 1]
        wake = Wake(nodes=nodes, gamma=gam)
        if rigid and lu is None:  # a rigid lattice keeps its influence matrix: factor it once
            lu = _lu_factor(bound_aic(lat, geom))  # finite geometry; the solution is checked
        sites = [geom.X_O, pressure_velocity_points(lat, geom)] + ([_bound_ends(lat, geom)[3]] if complete else [])
        site_points = np.concatenate(sites)
        u_w = _wake_velocity(lat, wake, site_points, far_wake if n == 0 else None)
        if gust is not None:  # the air's velocity besides the free stream: the wake's and the gust's
            u_w = u_w + gust.velocity_at(site_points, t_start + t)
        step_lu = lu if rigid else _lu_factor(bound_aic(lat, geom))  # the solution is checked
        g_new, loads = _solve_and_load(
            lat, flight, options, geom, states, u_w, step_lu, gamma, gamma_old, n < first_order, _first_row(wake)
        )
        if not np.isfinite(g_new).all():
            raise AeroDivergenceError(f"UVLM step {n} (t = {t:.6g} s): non-finite bound circulation", result())
        if n == n_steps - 1 and not rigid:
            last[0] = StepParts(geom, u_w, step_lu, gamma, gamma_old, n < first_order, t, dt)
        gamma_old, gamma, geom_prev = gamma, g_new, geom
        if not np.isfinite(wake.nodes).all():
            raise AeroDivergenceError(f"UVLM step {n} (t = {t:.6g} s): the wake left the finite domain", result())
        ts.append(t)
        gs.append(gamma.copy())
        fs.append(loads.total_force)
        ms.append(loads.total_moment)
        if keep_loads or n == n_steps - 1:
            keep = (keep + [loads]) if keep_loads else [loads]
    return result()
