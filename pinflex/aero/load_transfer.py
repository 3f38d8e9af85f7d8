"""How the lattice's panel loads reach the structure, and the refined and proxy maps the error budget swaps in.

The model's map (paper Section 5.3, eq:residual_couple, eq:station_error, eq:rhs_proxy_error): each ring's
load, the pressure force ``rho pi n dA`` of its panel plus the in-plane part of its bound segments'
Kutta-Joukowski force (:mod:`pinflex.aero.uvlm`), acts at the pressure site ``X_P`` on the ring's bound
vortex and is pulled back through the attachment at that material point (eq:force_pullback): a
one-point rule, no residual couple, no station proxy, and the no-penetration equation takes the surface
velocity at the operator site ``X_O`` itself.

:class:`LoadTransfer` swaps one of these maps at a time:

* ``quadrature = g >= 2``: the ring's load spread along its bound vortex, the line ``u = u_P`` across the
  panel, by ``g`` Gauss points in ``v``: ``f = rho pi sum_k n_k |X_u x X_v|_k w_k du dv``, the resultant
  still at ``X_P`` (eq:panel_resultants, the force part: the pressure quadrature order). Chordwise the
  lattice's quarter-panel rule is the load model itself (a flat plate's centre of pressure on its quarter
  chord whatever the chordwise count); spreading the pressure over the whole panel instead would move
  each ring's load a quarter panel aft, a different load model rather than a refinement of this one;
* ``couple = True`` (with ``g >= 2``): that resultant at ``X_P`` with the residual couple of the Gauss forces
  about it, ``c_res = m_O - (X_L - O) x f`` of eq:residual_couple (``X_L = X_P``), applied to ``X_P``'s section;
  on a flat panel under uniform pressure with ``X_P`` mid-span of its bound vortex ``c_res = 0``;
* ``spread = True`` (with ``g >= 2``): the Gauss forces at their own points, so the load reaches every section
  it spans (its resultant and moment are those of ``couple``; what changes is how the element's nodes share
  it, eq:force_pullback);
* ``station_proxy = True``: every load applied at its section's origin on the beam axis (``rho = 0``:
  the force referred to the station ``X_~L`` without its moment, eq:station_error), a proxy the
  attachment's pullback never needs; on a morphing surface the load's work on the morphing parameter
  stays that of its own site (the proxy moves the moment, not the chart);
* ``rhs_station_proxy = True``: the no-penetration equation's surface velocity taken at the operator
  site's section origin ``X_R`` instead of ``X_O`` (eq:rhs_proxy_error, set through
  :attr:`pinflex.aero.lattice.LatticeOptions.rhs_at_station`): the proxy drops the section rotation's
  share ``omega x rho`` of the site's velocity.

The two proxies are checks of what the common-source attachment saves, not models.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace

import numpy as np

from .. import attachment as at
from ..errors import InputError
from . import uvlm as uv

__all__ = ["LoadTransfer", "LoadTransferError", "TransferredLoads", "couple_pullback", "gauss_points", "transfer_loads"]


class LoadTransferError(InputError):
    """A load transfer that cannot be applied as declared."""


@dataclass(frozen=True)
class LoadTransfer:
    """The load transfer of a run or a static solve (module notes); the default is the model's own map.

    Attributes
    ----------
    quadrature : int
        1: the lattice's one-point rule at ``X_P``; ``g`` in 2..8: ``g`` Gauss points along the ring's bound
        vortex.
    couple : bool
        Keep the Gauss forces' residual couple about ``X_P``; needs ``quadrature >= 2``.
    spread : bool
        Apply the Gauss forces at their own points; needs ``quadrature >= 2``.
    station_proxy : bool
        Refer every load to its section's origin without its moment (eq:station_error).
    rhs_station_proxy : bool
        The no-penetration velocity at the operator site's section origin (eq:rhs_proxy_error).
    """

    quadrature: int = 1
    couple: bool = False
    spread: bool = False
    station_proxy: bool = False
    rhs_station_proxy: bool = False

    def __post_init__(self):
        if isinstance(self.quadrature, bool) or not isinstance(self.quadrature, (int, np.integer)):
            raise LoadTransferError(f"load transfer quadrature must be an integer, got {self.quadrature!r}")
        if not 1 <= int(self.quadrature) <= 8:
            raise LoadTransferError(
                f"load transfer quadrature must be 1 to 8 points per direction, got {self.quadrature}"
            )
        if (self.couple or self.spread) and self.quadrature < 2:
            raise LoadTransferError("a residual couple or a spread load needs at least 2 points (quadrature >= 2)")

    @property
    def moves_loads(self) -> bool:
        """Whether the loads differ from the lattice's own (the RHS proxy acts in the lattice, not here)."""
        return self.quadrature > 1 or self.couple or self.spread or self.station_proxy

    @property
    def is_default(self) -> bool:
        return not (self.moves_loads or self.rhs_station_proxy)


@dataclass(frozen=True, eq=False)
class _GaussPoints:
    points: at.PointSet
    ring: np.ndarray  # (n,) the ring of each point (the points surface by surface)
    weight: np.ndarray  # (n,) Gauss weight times the panel's du dv


_GAUSS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_GAUSS_SETS = 8  # Gauss point sets kept per lattice (one per quadrature order and morphing parameters)


def gauss_points(lat, order: int, alphas: tuple) -> _GaussPoints:
    """The ``order`` Gauss points along every ring's bound vortex (``u = u_P``) across its panel, as one point
    set (cached per lattice and morphing parameters); weights ``w_k du dv``.

    Panel ``r`` spans ``v_P - f dv .. v_P + (1 - f) dv`` (``f`` the lattice's ``site_fraction``)."""
    cache = _GAUSS.setdefault(lat, {})
    key = (int(order), tuple(float(a) for a in alphas))
    hit = cache.get(key)
    if hit is not None:
        return hit
    x, w = np.polynomial.legendre.leggauss(int(order))
    t, wt = 0.5 * (x + 1.0), 0.5 * w
    P = lat.pressure
    frac = 0.5 if lat.site_fraction is None else lat.site_fraction
    v0 = P.v - frac * lat.panel_dv
    U = np.broadcast_to(P.u[:, None], (lat.n_rings, len(t)))
    V = v0[:, None] + t[None, :] * lat.panel_dv[:, None]
    W = wt[None, :] * (lat.panel_du * lat.panel_dv)[:, None]
    ring = np.broadcast_to(np.arange(lat.n_rings)[:, None], U.shape)
    patches, us, vs, rings, weights = [], [], [], [], []
    for si in range(len(lat.surfaces)):
        sel = P.surface == si
        patches.append(np.broadcast_to(P.patch[sel][:, None], U[sel].shape).reshape(-1))
        us.append(U[sel].reshape(-1))
        vs.append(V[sel].reshape(-1))
        rings.append(ring[sel].reshape(-1))
        weights.append(W[sel].reshape(-1))
    out = _GaussPoints(
        at.point_set(lat.surfaces, patches, us, vs, alphas), np.concatenate(rings), np.concatenate(weights)
    )
    if len(cache) >= _GAUSS_SETS:  # a morphing run's parameters change every step: keep the latest few
        cache.pop(next(iter(cache)))
    cache[key] = out
    return out


def _at_stations(ev: at.SurfaceEvaluation) -> at.SurfaceEvaluation:
    """``ev`` with every point moved to its section's origin (``rho = 0``): the station proxy."""
    rho = np.zeros_like(ev.rho)
    rho.flags.writeable = ev.rho.flags.writeable  # the compiled kernels' loaded signatures: no second one
    return replace(ev, rho=rho, X=ev.section_pose[:, :3, 3].copy())


def couple_pullback(ps: at.PointSet, ev: at.SurfaceEvaluation, couples: np.ndarray) -> list:
    """Generalized forces of world couples ``c (n, 3)`` (N m) on the sections of the points of ``ps``: one
    :class:`pinflex.attachment.PulledBackForce` per surface.

    The section wrench of a couple is ``[0; R_w^T c]`` (eq:section_wrench with ``f = 0``), pulled back as the
    point forces' (eq:force_pullback): ``Q_x += Y^T w`` on the element's end nodes, ``Q_B += [0; R m_S]``; a
    couple does no work on a morphing parameter's chart transport of points (``Q_alpha = 0``)."""
    c = np.asarray(couples, dtype=float)
    Rw = ev.section_pose[:, :3, :3]
    m = np.einsum("nji,nj->ni", Rw, c)
    w = np.concatenate([np.zeros_like(m), m], axis=1)
    Y = ev.section_jacobian
    qa = np.einsum("nrc,nr->nc", Y[:, :, :6], w)
    qb = np.einsum("nrc,nr->nc", Y[:, :, 6:], w)
    Qx = np.zeros((int(ps.node_offsets[-1]), 6))
    np.add.at(Qx, ps.node_a, qa)
    np.add.at(Qx, ps.node_a + 1, qb)
    root = np.einsum("nij,nj->ni", ev.component_pose[:, :3, :3], m)
    out = []
    for i in range(len(ps.attachments)):
        pts = slice(ps.bounds[i], ps.bounds[i + 1])
        QB = np.concatenate([np.zeros(3), root[pts].sum(axis=0)])
        nodes = slice(ps.node_offsets[i], ps.node_offsets[i + 1])
        out.append(at.PulledBackForce(root=QB, nodal=Qx[nodes].copy(), alpha=0.0, section_wrenches=w[pts]))
    return out


@dataclass(eq=False)
class TransferredLoads(uv.AeroLoads):
    """:class:`pinflex.aero.uvlm.AeroLoads` moved by a :class:`LoadTransfer`: ``forces`` are each panel's
    resultant, ``total_force`` and ``total_moment`` (about the world origin) those of the loads where they
    act, and :meth:`generalized` pulls them back where they act."""

    transfer: LoadTransfer = field(default_factory=LoadTransfer)
    parts: tuple = field(default=(), repr=False)  # (point set, evaluation, forces (n, 3), couples (n, 3) or None)

    def generalized(self) -> list:
        outs = []
        for ps, ev, f, c in self.parts:
            outs.append(at.pullback_point_set(ps, ev, f))
            if c is not None:
                outs.append(couple_pullback(ps, ev, c))
        total = []
        for pieces in zip(*outs):
            total.append(
                at.PulledBackForce(
                    root=sum(p.root for p in pieces), nodal=sum(p.nodal for p in pieces),
                    alpha=float(sum(p.alpha for p in pieces)),
                    section_wrenches=np.concatenate([p.section_wrenches for p in pieces]),
                )
            )  # fmt: skip
        return total


def _states_arrays(lat, states):
    xs, Bs = [], []
    for att, st in zip(lat.surfaces, states):
        xs.append(np.zeros((att.beam.n_nodes, 6)) if st.x is None else st.x)
        Bs.append(np.eye(4) if st.B is None else st.B)
    return xs, Bs


def transfer_loads(loads: uv.AeroLoads, transfer: LoadTransfer) -> uv.AeroLoads:
    """The loads ``loads`` moved by ``transfer`` (module notes); ``loads`` itself where it moves nothing.

    Raises
    ------
    LoadTransferError
        Loads without the lattice geometry they were computed on.
    """
    if not transfer.moves_loads or isinstance(loads, TransferredLoads):
        return loads
    lat, geom = loads.lattice, loads.geometry
    if geom is None or geom.pressure_evaluation is None:
        raise LoadTransferError("a load transfer needs the loads' lattice geometry (lattice_geometry)")
    states = uv.surface_states(lat, loads.states)
    alphas = tuple(float(st.alpha) for st in states)
    ps_P, ev_all, rows_P = geom.pressure_evaluation
    order = uv.pressure_site_order(lat)
    pressure = loads.forces if loads.pressure_forces is None else loads.pressure_forces
    inplane = np.zeros_like(pressure) if loads.inplane_forces is None else loads.inplane_forces
    ev_P = ev_all.take(rows_P) if rows_P is not None else ev_all
    if transfer.station_proxy:
        ev_P = _at_stations(ev_P)
    X_P = ev_P.X
    F = pressure + inplane
    couples = None
    parts = None
    if transfer.quadrature > 1:
        gp = gauss_points(lat, transfer.quadrature, alphas)
        xs, Bs = _states_arrays(lat, states)
        ev_G = at.evaluate_points(gp.points, xs, Bs)
        rho_pi = np.einsum("ri,ri->r", pressure, geom.n_P) / geom.dA  # rho pi of each ring (n_P unit)
        f_G = (rho_pi[gp.ring] * ev_G.area_density * gp.weight)[:, None] * ev_G.normal
        F = inplane.copy()
        np.add.at(F, gp.ring, f_G)
        if transfer.station_proxy:
            ev_G = _at_stations(ev_G)
        if transfer.spread:
            parts = ((gp.points, ev_G, f_G, None), (ps_P, ev_P, inplane[order], None))
            X_app, f_app = np.concatenate([ev_G.X, X_P]), np.concatenate([f_G, inplane[order]])
        elif transfer.couple:
            at_site = np.empty_like(X_P)
            at_site[order] = X_P  # the pressure sites in ring order
            c_ring = np.zeros_like(F)
            np.add.at(c_ring, gp.ring, np.cross(ev_G.X - at_site[gp.ring], f_G))  # eq:residual_couple about X_P
            couples = c_ring[order]
    if parts is None:
        parts = ((ps_P, ev_P, F[order], couples),)
        X_app, f_app = X_P, F[order]
    total_force = f_app.sum(axis=0)
    total_moment = np.cross(X_app, f_app).sum(axis=0) + (0.0 if couples is None else couples.sum(axis=0))
    return TransferredLoads(
        pi=loads.pi, forces=F, total_force=total_force, total_moment=total_moment, gamma=loads.gamma, lattice=lat,
        states=loads.states, geometry=geom, pressure_forces=loads.pressure_forces, inplane_forces=loads.inplane_forces,
        transfer=transfer, parts=parts,
    )  # fmt: skip
