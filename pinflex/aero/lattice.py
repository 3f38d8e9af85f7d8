"""Vortex-ring lattice on attachment-generated surfaces (paper Section 6.1).

Every patch of every attached surface is paneled by its ``(n_u, n_v)`` grid with the attachment's
spacing (:meth:`pinflex.attachment.Attachment.grid`; uniform chordwise, for which the quarter-panel
rule is exact in two dimensions, and cosine spanwise by default). Declared panel scheme (the
defaults are Katz and Plotkin's):

* rings are offset ``ring_offset`` of a panel downstream: ring row ``i`` spans
  ``u_i + o du_i .. u_{i+1} + o du_{i+1}`` and the last ring closes ``o du`` behind the trailing
  edge (the surface's analytic extension), so the bound vortex of each panel lies on its
  quarter chord;
* the operator (collocation) site ``X_O`` is at ``collocation`` of the panel chord and, spanwise,
  at the panel's midpoint in the generating coordinate of its spacing (mid-``v`` for uniform,
  mid-angle for cosine spacing: with cosine spacing and mid-``v`` sites the lift converges only at
  first order in the spanwise count, with mid-angle sites it is converged at 32 panels), with the
  attachment-generated normal ``n = X_u x X_v / |...|`` (eq:surface_normal);
* the pressure site ``X_P`` is on the panel's bound vortex (its quarter chord, ``ring_offset`` of the
  panel) at the operator site's spanwise position: a ring's load belongs to its bound vortex, so a
  flat plate's centre of pressure lies on its quarter chord whatever the chordwise count (at the panel
  centre it sat a quarter panel aft, and the pitching moment converged at first order).

Orientation: a ring's circulation is positive when its leading segment runs in ``+v`` (root to
tip); the ring path is leading edge (``+v``), tip side (``+u``), trailing edge (``-v``), root side
(``-u``). With the normal pointing to the upper side this makes the ring strength the potential
jump ``Gamma = phi_upper - phi_lower`` (eq:jump_convention), positive for lift. Kutta condition:
the newest wake row carries the strength of the trailing-edge ring it leaves, so the trailing-edge
segment and the wake's first segment cancel and no vorticity sits on the trailing edge.

Nodes shared between patches (and between surfaces, e.g. the segments of a folding wing meeting
at a hinge line) are merged at the reference geometry, so the lattice is one connected sheet: a
shared segment belongs to both of its rings. The nodes are material points of one owning patch
and follow it when the structure moves.

Symmetry plane (``LatticeOptions.symmetry = SymmetryPlane.XZ``): the plane ``y = 0`` of the lattice's frame (the
frame of its nodes: the model's root frame) is a mirror, as a wind-tunnel wall under a half model
or the plane of symmetry of a symmetric aircraft of which one half is modelled. Every influence of
the UVLM then adds the mirror image of the bound and wake rings (:mod:`pinflex.aero.uvlm`); the
lattice must lie on ``y >= 0`` (a node below ``-tolerance``, ``merge_tolerance`` of the lattice
size, is refused, naming the surface). Nodes within the tolerance of the plane are
``plane_nodes``; a ring whose root side lies on the plane and which has no rootward ring is its
own rootward neighbour (its mirror image across the plane carries the same potential jump), so
the spanwise difference of the pressure there is zero as on the full, symmetric lattice.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .. import attachment as at
from ..errors import InputError
from ..planform import Spacing

__all__ = [
    "LatticeError",
    "LatticeOptions",
    "SymmetryPlane",
    "MaterialPoints",
    "Lattice",
    "build_lattice",
    "ring_segments",
]


class LatticeError(InputError):
    """A lattice that cannot be built (names the surface and patch)."""


class SymmetryPlane(enum.Enum):
    """A mirror plane of the lattice's frame (module notes)."""

    NONE = "none"
    """No mirror: the lattice is all there is."""
    XZ = "xz"
    """The plane ``y = 0``: every influence adds the mirror image of the bound and wake rings."""


@dataclass(frozen=True)
class LatticeOptions:
    """Declared panel scheme.

    Attributes
    ----------
    ring_offset : float
        Rings shifted this fraction of a panel downstream (Katz-Plotkin 1/4).
    collocation : float
        Chordwise position of the operator site in the panel (Katz-Plotkin 3/4).
    core_fraction : float
        Vortex core radius as a fraction of the smallest panel edge at the reference (see
        :mod:`pinflex.aero.biot_savart`).
    merge_tolerance : float
        Nodes closer than this fraction of the lattice size are one node.
    te_offset : float or None
        Where the trailing-edge rings close, in chord fraction ``u`` behind the trailing edge;
        default ``ring_offset`` of the last panel. In the UVLM this is where the vorticity shed
        during a step sits: Katz and Plotkin recommend 0.2 to 0.3 ``U dt``, which the default
        matches when ``U dt`` is one panel chord.
    """

    ring_offset: float = 0.25
    collocation: float = 0.75
    core_fraction: float = 1e-3
    merge_tolerance: float = 1e-9
    te_offset: float | None = None
    symmetry: SymmetryPlane = SymmetryPlane.NONE
    """:attr:`SymmetryPlane.XZ`: the plane ``y = 0`` of the lattice's frame is a symmetry plane (see the module
    notes); the lattice must lie on ``y >= 0``."""
    rhs_at_station: bool = False
    """The no-penetration equation's surface velocity at each operator site's section origin on the beam axis
    instead of at the site (eq:rhs_proxy_error): a proxy that drops the section rotation's share of the
    site's velocity, for the error budget (:mod:`pinflex.aero.load_transfer`), not a model."""


@dataclass(frozen=True)
class MaterialPoints:
    """Material points: surface index, patch, u, v, each ``(k,)``."""

    surface: np.ndarray
    patch: np.ndarray
    u: np.ndarray
    v: np.ndarray


@dataclass(frozen=True, eq=False)
class Lattice:
    """Immutable vortex-ring lattice (Model): topology and material points of nodes and sites.

    Attributes
    ----------
    surfaces : tuple of Attachment
    options : LatticeOptions
    nodes : MaterialPoints
        One material point per unique lattice node (``N`` nodes).
    rings : ndarray of int, shape (R, 4)
        Node indices (LE root, LE tip, TE tip, TE root).
    ring_surface, ring_patch, ring_row, ring_col : ndarray of int, shape (R,)
    operator, pressure : MaterialPoints
        ``X_O`` and ``X_P`` of each ring's panel.
    panel_du, panel_dv : ndarray, shape (R,)
        Parameter size of each panel.
    upstream, rootward : ndarray of int, shape (R,)
        Neighbouring ring in ``-u`` (same column) and ``-v`` (same row, across patches), ``-1`` if none;
        with a symmetry plane, a root ring on the plane is its own rootward neighbour (module notes).
    segments : ndarray of int, shape (S, 2)
        Unique bound segments (node index pairs).
    owner, sign : ndarray, shape (S, 2)
        Rings owning each segment and the segment's orientation in them.
    te_rings : ndarray of int, shape (T,)
        Trailing-edge rings; ``te_segments (T, 2)`` their trailing nodes as (root, tip).
    te_nodes : ndarray of int, shape (Nt,)
        Unique trailing-edge nodes; ``te_segment_nodes (T, 2)`` index into them.
    core : float
        Vortex core radius (m).
    plane_nodes : ndarray of bool, shape (N,), or None
        With a symmetry plane: the nodes on it (at the reference); ``None`` without one.
    plane_tolerance : float
        How far below the symmetry plane a node may lie (m): ``merge_tolerance`` of the lattice size.
    site_fraction : ndarray, shape (R,)
        Spanwise position of each ring's operator site in its panel, as a fraction of the panel's ``dv``
        from its root side (1/2 for uniform spacing, the mid-angle point for cosine spacing): where the
        UVLM evaluates the velocity on the ring's spanwise segments for their force.
    """

    surfaces: tuple
    options: LatticeOptions
    nodes: MaterialPoints
    rings: np.ndarray
    ring_surface: np.ndarray
    ring_patch: np.ndarray
    ring_row: np.ndarray
    ring_col: np.ndarray
    operator: MaterialPoints
    pressure: MaterialPoints
    panel_du: np.ndarray
    panel_dv: np.ndarray
    upstream: np.ndarray
    rootward: np.ndarray
    segments: np.ndarray
    owner: np.ndarray
    sign: np.ndarray
    te_rings: np.ndarray
    te_segments: np.ndarray
    te_nodes: np.ndarray
    te_segment_nodes: np.ndarray
    core: float
    plane_nodes: np.ndarray | None = None
    plane_tolerance: float = 0.0
    site_fraction: np.ndarray | None = None

    @property
    def symmetric(self) -> bool:
        """Whether the lattice has a symmetry plane (its influences add the mirror image)."""
        return self.options.symmetry is not SymmetryPlane.NONE

    @property
    def n_rings(self) -> int:
        return len(self.rings)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes.u)


def ring_segments(rings: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique segments of vortex rings ``(R, 4)`` with their owners and orientations.

    Returns
    -------
    segments : ndarray of int, shape (S, 2)
        ``(start, end)`` node pairs with ``start < end``.
    owner : ndarray of int, shape (S, 2)
        Owning rings (``-1`` where a segment has one ring).
    sign : ndarray, shape (S, 2)
        ``+1`` where the ring runs the segment from ``start`` to ``end``.
    """
    R = len(rings)
    a = rings.reshape(-1)
    b = np.roll(rings, -1, axis=1).reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * n_nodes + hi
    uniq, inv = np.unique(key, return_inverse=True)
    ring_of = np.repeat(np.arange(R), 4)
    sgn = np.where(a == lo, 1.0, -1.0)
    counts = np.bincount(inv, minlength=len(uniq))
    if counts.max(initial=0) > 2:
        s = int(np.argmax(counts))
        raise LatticeError(f"lattice segment {uniq[s] // n_nodes}-{uniq[s] % n_nodes} belongs to {counts[s]} rings")
    order = np.argsort(inv, kind="stable")
    first = np.searchsorted(inv[order], np.arange(len(uniq)))
    owner = -np.ones((len(uniq), 2), dtype=np.int64)
    sign = np.zeros((len(uniq), 2))
    owner[:, 0], sign[:, 0] = ring_of[order[first]], sgn[order[first]]
    two = np.flatnonzero(counts == 2)
    owner[two, 1], sign[two, 1] = ring_of[order[first[two] + 1]], sgn[order[first[two] + 1]]
    segs = np.stack([uniq // n_nodes, uniq % n_nodes], axis=1)
    return segs, owner, sign


def build_lattice(surfaces, options: LatticeOptions = LatticeOptions(), root_poses=None) -> Lattice:
    """Build the lattice of one or more attached surfaces (see the module notes for the scheme).

    ``root_poses`` (one ``(4, 4)`` per surface, default identity) place the components in the
    world for the node merge: surfaces given in their own component frames meet where the tree
    puts them (a fold line shared by two segments).

    Raises
    ------
    LatticeError
        Bad options, or patches whose shared edges do not match node for node.
    """
    surfaces = tuple(surfaces) if isinstance(surfaces, (list, tuple)) else (surfaces,)
    o = options
    if o.te_offset is not None and not (0.0 < o.te_offset < 1.0):
        raise LatticeError(f"te_offset must be in (0, 1) chords, got {o.te_offset}")
    if not (0.0 <= o.ring_offset < 1.0 and 0.0 < o.collocation < 1.0):
        raise LatticeError(
            f"ring_offset must be in [0, 1) and collocation in (0, 1), got {o.ring_offset}, {o.collocation}"
        )
    if not isinstance(o.symmetry, SymmetryPlane):
        raise LatticeError(
            f"symmetry must be a SymmetryPlane ({', '.join(m.name for m in SymmetryPlane)}), got {o.symmetry!r}"
        )
    pts = {k: [] for k in ("surface", "patch", "u", "v")}
    ops = {k: [] for k in pts}
    prs = {k: [] for k in pts}
    ring_local, meta, du_all, dv_all, frac_all = [], [], [], [], []
    base = 0
    col_offset = 0
    for si, att in enumerate(surfaces):
        for j in range(att.n_patches):  # model construction: loops over patches
            nu, nv = att.panels[j]
            u, v = att.grid(j)
            ue, ve = u[:, 0], v[0, :]
            du = np.diff(ue)
            te = o.ring_offset * du[-1] if o.te_offset is None else o.te_offset
            ur = np.concatenate([ue[:-1] + o.ring_offset * du, [1.0 + te]])
            U, V = np.meshgrid(ur, ve, indexing="ij")  # (nu+1, nv+1) ring nodes
            for k, arr in (
                ("surface", np.full(U.size, si)),
                ("patch", np.full(U.size, j)),
                ("u", U.ravel()),
                ("v", V.ravel()),
            ):
                pts[k].append(arr)
            idx = base + np.arange(U.size).reshape(U.shape)
            rings = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1, 4)
            ring_local.append(rings)
            I, Kc = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
            meta.append(np.stack([np.full(I.size, si), np.full(I.size, j), I.ravel(), Kc.ravel() + col_offset], axis=1))
            DU, DV = np.meshgrid(du, np.diff(ve), indexing="ij")
            U0, V0 = np.meshgrid(ue[:-1], ve[:-1], indexing="ij")
            v_mid = _spacing_midpoints(att.spacing[1], ve)
            for d, frac, vm in ((ops, o.collocation, v_mid), (prs, o.ring_offset, v_mid)):
                d["surface"].append(np.full(I.size, si))
                d["patch"].append(np.full(I.size, j))
                d["u"].append((U0 + frac * DU).ravel())
                d["v"].append(np.broadcast_to(vm[None, :], U0.shape).ravel())
            du_all.append(DU.ravel())
            dv_all.append(DV.ravel())
            frac_all.append(np.broadcast_to(((v_mid - ve[:-1]) / np.diff(ve))[None, :], U0.shape).ravel())
            base += U.size
            col_offset += nv
        col_offset += 1  # surfaces do not neighbour each other spanwise unless their nodes merge
    raw = MaterialPoints(*(np.concatenate(pts[k]) for k in ("surface", "patch", "u", "v")))
    if root_poses is not None and len(root_poses) != len(surfaces):
        raise LatticeError(f"need one root pose per surface ({len(surfaces)}), got {len(root_poses)}")
    X = _positions(surfaces, raw, None if root_poses is None else [(None, B, 0.0) for B in root_poses])
    scale = float(np.ptp(X, axis=0).max())
    tol = o.merge_tolerance * max(scale, 1e-300)
    key = np.round(X / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    keep = np.sort(first)
    # node index of every raw point: its merged group, numbered in order of first appearance
    group_rank = np.empty(len(first), dtype=np.int64)
    group_rank[np.argsort(first)] = np.arange(len(first))
    node_of_raw = group_rank[inv]
    nodes = MaterialPoints(raw.surface[keep], raw.patch[keep], raw.u[keep], raw.v[keep])
    rings = node_of_raw[np.concatenate(ring_local)]
    meta = np.concatenate(meta)
    segs, owner, sign = ring_segments(rings, len(keep))
    operator = MaterialPoints(*(np.concatenate(ops[k]) for k in ("surface", "patch", "u", "v")))
    pressure = MaterialPoints(*(np.concatenate(prs[k]) for k in ("surface", "patch", "u", "v")))
    # neighbours: upstream in the same patch column; rootward through the shared spanwise segment
    R = len(rings)
    upstream = -np.ones(R, dtype=np.int64)
    rootward = -np.ones(R, dtype=np.int64)
    trail = {(int(a), int(b)): r for r, (a, b) in enumerate(rings[:, [3, 2]])}  # TE root, TE tip
    tips = {(int(a), int(b)): r for r, (a, b) in enumerate(rings[:, [1, 2]])}  # LE tip, TE tip
    for r in range(R):  # model construction
        upstream[r] = trail.get((int(rings[r, 0]), int(rings[r, 1])), -1)
        rootward[r] = tips.get((int(rings[r, 0]), int(rings[r, 3])), -1)
    te = np.flatnonzero(~np.isin(np.arange(R), upstream[upstream >= 0]))
    te_segments = rings[te][:, [3, 2]]
    te_nodes, te_idx = np.unique(te_segments.reshape(-1), return_inverse=True)
    Xn = X[keep]
    plane = None if o.symmetry is SymmetryPlane.NONE else _symmetry_plane(surfaces, nodes, Xn, rings, rootward, tol)
    lengths = np.linalg.norm(Xn[segs[:, 1]] - Xn[segs[:, 0]], axis=1)
    if not np.all(lengths > 0):
        raise LatticeError(f"lattice has a zero-length segment (nodes {segs[np.argmin(lengths)]}): a degenerate panel")
    return Lattice(
        surfaces=surfaces, options=o, nodes=nodes, rings=rings,
        ring_surface=meta[:, 0], ring_patch=meta[:, 1], ring_row=meta[:, 2], ring_col=meta[:, 3],
        operator=operator, pressure=pressure,
        panel_du=np.concatenate(du_all), panel_dv=np.concatenate(dv_all), site_fraction=np.concatenate(frac_all),
        upstream=upstream, rootward=rootward, segments=segs, owner=owner, sign=sign,
        te_rings=te, te_segments=te_segments, te_nodes=te_nodes, te_segment_nodes=te_idx.reshape(-1, 2),
        core=float(o.core_fraction * lengths.min()), plane_nodes=plane, plane_tolerance=float(tol),
    )  # fmt: skip


def span_across(lat: Lattice, direction, root_poses=None) -> float:
    """The lattice's span across the flow ``direction`` ``(3,)``, its mirror image included (m).

    The largest extent of the nodes at the reference (placed by ``root_poses``, one ``(4, 4)`` per
    surface) projected on the plane normal to ``direction``, measured along the projection's principal
    axis: the span a wake's trailing vortices are apart. With :attr:`SymmetryPlane.XZ` the nodes'
    mirror images count (a wall-mounted half wing spans twice its own width).
    """
    X = _positions(lat.surfaces, lat.nodes, None if root_poses is None else [(None, B, 0.0) for B in root_poses])
    if lat.options.symmetry is SymmetryPlane.XZ:
        X = np.vstack([X, X * np.array([1.0, -1.0, 1.0])])
    e = np.asarray(direction, dtype=float)
    e = e / np.linalg.norm(e)
    P = X - np.outer(X @ e, e)
    P = P - P.mean(axis=0)
    axis = np.linalg.svd(P, full_matrices=False)[2][0]
    return float(np.ptp(P @ axis))


def _symmetry_plane(surfaces, nodes: MaterialPoints, X, rings, rootward, tol) -> np.ndarray:
    """The nodes on the symmetry plane ``y = 0`` (``|y| <= tol``); sets ``rootward`` of the root rings on
    the plane to themselves (their mirror image, module notes).

    Raises
    ------
    LatticeError
        A node below ``-tol``: the lattice crosses the plane (the surface and the lowest ``y`` named).
    """
    low = np.flatnonzero(X[:, 1] < -tol)
    if low.size:
        k = low[np.argmin(X[low, 1])]
        name = surfaces[int(nodes.surface[k])].name
        raise LatticeError(
            f"surface {name!r} crosses the symmetry plane y = 0 (a node at y = {X[k, 1]:.6g} m): with the "
            "xz symmetry plane the lattice must lie on y >= 0 (model one half, its mirror image is added)"
        )
    on = np.abs(X[:, 1]) <= tol
    mirrored = (rootward < 0) & on[rings[:, 0]] & on[rings[:, 3]]
    rootward[mirrored] = np.flatnonzero(mirrored)
    return on


def _spacing_midpoints(spacing: Spacing, edges: np.ndarray) -> np.ndarray:
    """Panel midpoints in the generating coordinate ``t`` of a spacing (``v = spacing(t)``)."""
    e = np.clip(edges, 0.0, 1.0)
    if spacing is Spacing.COSINE:
        t = np.arccos(1.0 - 2.0 * e) / np.pi
        tm = 0.5 * (t[:-1] + t[1:])
        return (1.0 - np.cos(np.pi * tm)) / 2.0
    if spacing is Spacing.HALF_COSINE:
        t = 2.0 * np.arcsin(e) / np.pi
        return np.sin(0.5 * np.pi * 0.5 * (t[:-1] + t[1:]))
    return 0.5 * (edges[:-1] + edges[1:])


def _positions(surfaces, pts: MaterialPoints, states=None) -> np.ndarray:
    """World positions of material points; ``states[s] = (x, B, alpha)`` per surface (default reference)."""
    out = np.empty((len(pts.u), 3))
    for si, att in enumerate(surfaces):  # one batched evaluation per surface
        sel = np.flatnonzero(pts.surface == si)
        if sel.size:
            x, B, a = (None, None, 0.0) if states is None else states[si]
            out[sel] = at.evaluate_surface(att, pts.patch[sel], pts.u[sel], pts.v[sel], x, B, a).X
    return out
