"""A component's elastic coordinates: the nodal coordinates of its free nodes, or a reduced route.

On a route ``x = X(q)`` (eq:H2, eq:H23) the simulator needs, at every evaluation, the chart, its
tangent ``J_h = DX`` (eq:manifold_tangent), the nodal rates ``x_dot = J_h q_dot`` and the curvature
``(dJ_h/dt) q_dot``: :func:`expand_all` gives them for every component in one compiled pass per
route. :func:`component_coordinates` builds a component's route from its declaration (retained
modes, condensed basis, static manifold: :mod:`pinflex.reduction`) once per process and beam
content, and keeps it between runs in :mod:`pinflex.route_cache`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import beam as bm
from . import poly, route_cache
from . import reduction as rd
from .kernels import kernel

__all__ = [
    "RouteTables",
    "route_tables",
    "ElasticCoordinates",
    "expand_all",
    "component_coordinates",
]


@dataclass(frozen=True, eq=False)
class RouteTables:
    """A route's chart and tangent as the compiled evaluation reads them.

    Attributes
    ----------
    pred, var : ndarray (M,), int64
        The monomial recursion of the shared basis (:class:`pinflex.poly.MonomialBasis`), through the
        chart's own degree (``M = 28`` for six coordinates on H2, of the basis's 924 through degree 6).
    chart : ndarray (6n, M)
        Coefficients of ``X(q)``.
    tangent : ndarray (6n m, M)
        Coefficients of ``J_h(q)``, row ``a m + b`` for entry ``(a, b)``.
    """

    pred: np.ndarray
    var: np.ndarray
    chart: np.ndarray
    tangent: np.ndarray


def route_tables(route: rd.ReducedRoute) -> RouteTables | None:
    """The :class:`RouteTables` of ``route``, or ``None`` where its chart and tangent do not share a basis
    (then :func:`expand_all` evaluates the polynomials directly)."""
    if route.chart.basis is not route.tangent.basis:
        return None
    b_ = route.chart.basis
    M = b_.size
    chart, tangent = (p_.coeffs.reshape(-1, M) for p_ in (route.chart, route.tangent))
    # the basis is graded and each monomial's predecessor comes before it: the tables keep the monomials
    # through the chart's own degree (2 on H2, 3 on H2+H3, of a basis through degree 6)
    used = np.flatnonzero((chart != 0).any(axis=0) | (tangent != 0).any(axis=0))
    degree = int(b_.degrees[used].max()) if used.size else 0
    M = int(b_.offsets[degree + 1])
    chart, tangent = (np.ascontiguousarray(t_[:, :M], dtype=np.float64) for t_ in (chart, tangent))
    return RouteTables(pred=b_.pred[:M].copy(), var=b_.var[:M].copy(), chart=chart, tangent=tangent)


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
    tables : RouteTables or None
        The route's coefficients as the compiled evaluation reads them (shared by the components on
        one route); ``None`` at full order, or where chart and tangent do not share a basis.
    """

    name: str
    beam: bm.BeamModel
    route: rd.ReducedRoute | None
    tables: RouteTables | None = None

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
        r, rdot = np.asarray(rs[k], dtype=float), np.asarray(r_dots[k], dtype=float)
        if ec.route is None:
            out[k] = (
                r.reshape(-1, 6),
                rdot.reshape(-1, 6),
                np.eye(ec.n_nodal),
                np.zeros(ec.n_nodal) if curvature else None,
            )
        else:
            groups.setdefault(id(ec.route), (ec.route, []))[1].append((k, r, rdot))
    for route, members in groups.values():
        r = np.array([m[1] for m in members])
        rdot = np.array([m[2] for m in members])
        P, (n6, m) = len(members), route.tangent.shape
        tables = comps[members[0][0]].tables
        if tables is not None:  # one table of monomials for both maps, in one pass
            x, xd, J = np.empty((P, n6)), np.empty((P, n6)), np.empty((P, n6, m))
            c = np.empty((P, n6) if curvature else (0, n6))
            route_kernel(tables.pred, tables.var, tables.chart, tables.tangent, r, rdot, x, xd, J, c)
            for i, (k, _, _) in enumerate(members):
                out[k] = (x[i].reshape(-1, 6), xd[i].reshape(-1, 6), J[i], c[i] if curvature else None)
            continue
        size = np.abs(rdot).max(axis=1)
        h = np.where(size > 0, 1.0 / np.maximum(size, 1e-300), 0.0)[:, None]
        z = np.concatenate([r, r + h * rdot, r - h * rdot]) if curvature else r
        x, J = route.chart(r), route.tangent(z)  # (P, 6n), (3P, 6n, m)
        for i, (k, _, _) in enumerate(members):
            Jk = J[i]
            if not curvature:
                c = None
            elif size[i] > 0:
                c = (J[P + i] - J[2 * P + i]) @ rdot[i] / (2 * h[i, 0])
            else:
                c = np.zeros(Jk.shape[0])
            out[k] = (x[i].reshape(-1, 6), (Jk @ rdot[i]).reshape(-1, 6), Jk, c)
    return out


@kernel("i1 i1 f2 f2 f2 f2 f2 f2 f3 f2")
def route_kernel(pred, var, chart, tangent, r, rd, x, xd, J, c):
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
        poly.monomials_kernel(pred, var, zt, Z)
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


def _build_route(beam, kind, retained, condensed, torsion, statics, chordwise, band) -> rd.ReducedRoute:
    """The route of :func:`component_coordinates`, built. On ``H2`` and ``H2+H3`` the in-plane directions,
    the chordwise modes (declared, or in the band) and the in-plane tip statics, enter the chart linearly
    outside the static manifold of the others (:func:`pinflex.reduction.with_linear_directions`; the design
    notes' *Chordwise coordinates on a static manifold*)."""
    upto = kind.degree
    modes = rd.band_modes(beam, band) if band is not None else None
    in_plane: list[int] = []
    linear_statics = statics
    if upto > 1:
        linear_statics, statics = statics, statics.out_of_plane
        if modes is not None:
            in_plane = rd.chordwise_modes(beam, modes)
            modes = [i for i in modes if i not in in_plane]
        elif chordwise:
            in_plane = rd.chordwise_modes(beam)[:chordwise]
            if len(in_plane) < chordwise:
                raise rd.ReductionError(
                    f"beam {beam.name!r}: chordwise={chordwise} modes asked, the beam has {len(in_plane)}"
                )
            chordwise = 0
    if modes is not None and not modes:
        raise rd.ReductionError(
            f"beam {beam.name!r}: the band {band[0]:g} to {band[1]:g} rad/s holds only chordwise modes; a "
            f"{kind.value} route needs a flap or torsion mode for its static manifold (widen the band)"
        )
    extended = torsion > 0 or chordwise > 0 or band is not None or statics is not rd.TipStatics.NONE
    if extended and condensed is None and kind is rd.RouteKind.H2:
        m = (len(modes) if modes is not None else retained + torsion + chordwise) + len(statics.components)
        condensed = m * (m + 1) // 2
    if modes is not None:
        bases = rd.reduction_bases(beam, modes, condensed, statics=statics)
    else:
        bases = rd.reduction_bases(beam, retained, condensed, torsion=torsion, statics=statics, chordwise=chordwise)
    manifold = rd.static_manifold(beam, bases, degree=upto) if upto > 1 else None
    route = rd.reduced_route(beam, manifold, bases, upto)
    if upto > 1 and (in_plane or linear_statics.in_plane_components):
        route = rd.with_linear_directions(route, rd.in_plane_directions(beam, in_plane, linear_statics, bases.phi))
    return route


# routes built in this process, by the beam's content and the declaration: identical segments share one
_BUILT: dict = {}


def component_coordinates(
    name: str,
    beam: bm.BeamModel,
    kind: rd.RouteKind,
    retained: int,
    condensed: int | None,
    torsion: int = 0,
    statics: rd.TipStatics = rd.TipStatics.NONE,
    chordwise: int = 0,
    band: tuple | None = None,
) -> ElasticCoordinates:
    """A component's elastic coordinates as declared: nodal at ``RouteKind.FULL``, else its route.

    The route is built from ``retained`` bending modes, ``torsion`` torsion modes, ``chordwise``
    chordwise bending modes (or, with ``band = (low, high)`` rad/s, every mode whose natural frequency
    is in it, with a ``retained`` limit of the route's) and the tip
    ``statics`` (:func:`pinflex.reduction.reduction_bases`), ``condensed`` directions and the static
    manifold through ``kind.degree`` (:func:`pinflex.reduction.reduced_route`), or read back from the
    route cache (:func:`pinflex.route_cache.load_route`) where an identical beam was reduced before.
    Components whose beams have the same content share one route and its tables. A basis extended by
    torsion modes or statics condenses, by default on H2, on the second-order modal derivatives alone
    (they contain ``Psi h_2`` exactly; the third-order ones, which only H2+H3 reads, are nearly
    dependent on them for so many retained directions).

    Raises
    ------
    pinflex.reduction.ReductionError
        A route that cannot be built as declared.
    """
    if kind is rd.RouteKind.FULL:
        return ElasticCoordinates(name, beam, None)
    key = route_cache.route_key(
        beam, kind.value, retained, condensed, torsion=torsion, statics=statics.value, chordwise=chordwise, band=band
    )
    if key not in _BUILT:
        route = route_cache.load_route(key, beam)
        if route is None:
            route = _build_route(beam, kind, retained, condensed, torsion, statics, chordwise, band)
            route_cache.store_route(key, route)
        _BUILT[key] = (route, route_tables(route))
    route, tables = _BUILT[key]
    return ElasticCoordinates(name, beam, route, tables)
