"""Material attachment of lifting surfaces to beam sections (paper Section 5 and Appendix D).

One source for the aerodynamic boundary condition and the structural loads. A surface (a
:class:`pinflex.planform.Planform`, patches ``j`` with parameters ``(u, v)``, ``u`` leading to
trailing edge, ``v`` root to tip) is attached to a beam component by a chart
``psi_j: (u, v) -> (s, upsilon)`` (eq:attachment_chart) and the offset ``rho`` taken once from the
reference surface (eq:rho_reference),

    ``rho(s, upsilon) = R_S0(s)^T [X_0(u, v) - p_S0(s)]``,

so that ``X_0 = p_S0 + R_S0 rho`` holds exactly (eq:reference_identity). The current surface is
``X = p_B + R_B [p_S + R_S rho]`` (eq:current_surface) with the root pose ``B`` of the component and
the section pose generated from the exact section coordinate: inside element ``e`` at
``lam = (s - s_a) / L_e``, ``G_S = G_a^0 Exp(lam d0) Exp(sigma(lam; x_a, x_b))`` (eq:sigma_exact),
``x_k`` the nodal coordinates of the beam (``G_k = G_k^0 Exp(x_k)``). Every derivative below is
differentiated from this one function:

* tangents ``X_,s = R_S (kappa_v + kappa_w x rho + rho_,s)``, ``X_,upsilon = R_S rho_,upsilon``
  (eq:Xs, eq:Xupsilon; ``kappa = d / L_e`` is the element strain of the geodesic interpolation) and
  the chain rule to ``X_,u, X_,v`` (eq:surface_chain_rule); metric, dual basis, the normal
  ``n = X_,u x X_,v / |...|`` oriented by the declared ``(u, v)`` (eq:metric, eq:surface_normal),
  the area density ``|X_,u x X_,v|`` and the normal variation (eq:normal_variation,
  eq:cross_variation);
* the surface velocity ``X_dot = v_S + w_S x (R rho)`` (eq:surface_velocity), the point Jacobians
  ``X_dot = J_B V_B + J_x x_dot + J_alpha alpha_dot`` (eq:point_jacobian) and the force pullback
  (eq:force_pullback) through section wrenches (eq:section_wrench);
* with a morphing parameter ``alpha`` in the chart, the transport term
  ``X_,s s_,alpha + X_,upsilon upsilon_,alpha`` (eq:sliding_attachment) in the velocity map and
  the virtual map alike. The offset field ``rho`` lives on ``(s, upsilon)`` and is defined by the
  reference chart (``alpha = 0``), so its own morphing rate ``rho_,alpha`` is zero: the surface
  slides over the section field.

Conventions: ``V_B`` is the body twist of the root pose (``B_dot = B V_B^``) and ``zeta_B`` a body
variation; forces are world vectors (N); wrenches ``[f; m]`` pair with twists ``[v; w]``
(eq:pairing). The discrete sites of Section 5.3 and their error forms are at the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from . import beam as bm
from . import element as el
from . import lie
from .errors import InputError
from .kernels import kernel, se3
from .kernels.section import section_kernel, section_kernel_parallel
from .kernels.threads import kernel_region
from .planform import Planform, Spacing

__all__ = [
    "AttachmentError",
    "BilinearChart",
    "Attachment",
    "attach",
    "station_chart",
    "morphing_chart",
    "check_morphing",
    "wing_beam",
    "SurfaceEvaluation",
    "PointSet",
    "point_set",
    "evaluate_points",
    "point_velocities",
    "pullback_point_set",
    "evaluate_surface",
    "surface_velocity",
    "PulledBackForce",
    "pullback_point_forces",
    "dense_elastic_jacobian",
    "reduced_point_jacobian",
    "SitePolicy",
    "PanelSites",
    "panel_sites",
    "panel_resultants",
    "residual_couple",
    "station_moment_change",
    "rhs_proxy_defect",
    "minimum_norm_point",
    "section_wrench",
]


class AttachmentError(InputError):
    """An attachment that cannot be built or evaluated as requested (names the surface, patch, cell or point)."""


def _skew(a: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    return out


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", A, x)


# --------------------------------------------------------------------------------------------
# the chart psi: (u, v) -> (s, upsilon)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BilinearChart:
    """Attachment chart ``psi_j(u, v; alpha) = (s, upsilon)``, bilinear in ``(u, v)`` on each patch.

    ``f(u, v) = sum_ij f[j, i, k] N_i(u) N_k(v)`` with ``N_0(t) = 1 - t``, ``N_1(t) = t``: the
    corner values at ``(u, v) = (i, k)``. A morphing parameter moves the corners linearly,
    ``f = f0 + alpha f_rate`` (the sliding attachment of eq:sliding_attachment). The parameter
    Jacobian ``det D psi = s_,u upsilon_,v - s_,v upsilon_,u`` is affine in ``u`` and in ``v``,
    so its values at the corners of a cell bound it on the cell.

    Attributes
    ----------
    s, upsilon : ndarray, shape (P, 2, 2)
        Corner values of the material coordinate (m) and of the section coordinate (m).
    s_rate, upsilon_rate : ndarray, shape (P, 2, 2)
        Their derivatives with respect to ``alpha`` (m per unit ``alpha``).
    """

    s: np.ndarray
    upsilon: np.ndarray
    s_rate: np.ndarray | None = None
    upsilon_rate: np.ndarray | None = None

    def __post_init__(self):
        for name in ("s", "upsilon", "s_rate", "upsilon_rate"):
            val = getattr(self, name)
            arr = np.zeros_like(np.asarray(self.s, dtype=float)) if val is None else np.array(val, dtype=float)
            if arr.ndim != 3 or arr.shape[1:] != (2, 2):
                raise AttachmentError(f"chart {name} must have shape (patches, 2, 2), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise AttachmentError(f"chart {name} has non-finite corner values")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not (self.s.shape == self.upsilon.shape == self.s_rate.shape == self.upsilon_rate.shape):
            raise AttachmentError("chart corner arrays must all have the same number of patches")

    @property
    def n_patches(self) -> int:
        return len(self.s)

    @property
    def morphing(self) -> bool:
        return bool(np.any(self.s_rate) or np.any(self.upsilon_rate))

    @staticmethod
    def _shape(u, v):
        Nu, Nv = np.stack([1.0 - u, u], -1), np.stack([1.0 - v, v], -1)
        dN = np.broadcast_to(np.array([-1.0, 1.0]), Nu.shape)
        return Nu, Nv, dN

    def evaluate(self, patch, u, v, alpha: float = 0.0):
        """``(s, upsilon, D, rates)``: values ``(...)``, ``D = [[s_u, s_v], [ups_u, ups_v]]`` ``(..., 2, 2)``,
        ``rates = (s_alpha, ups_alpha)`` ``(..., 2)``."""
        Nu, Nv, dN = self._shape(u, v)
        out = []
        for c0, c1 in ((self.s, self.s_rate), (self.upsilon, self.upsilon_rate)):
            C = c0[patch] + alpha * c1[patch]
            val = np.einsum("...ik,...i,...k->...", C, Nu, Nv)
            du = np.einsum("...ik,...i,...k->...", C, dN, Nv)
            dv = np.einsum("...ik,...i,...k->...", C, Nu, dN)
            rate = np.einsum("...ik,...i,...k->...", c1[patch], Nu, Nv)
            out.append((val, du, dv, rate))
        (s, s_u, s_v, s_a), (w, w_u, w_v, w_a) = out
        D = np.stack([np.stack([s_u, s_v], -1), np.stack([w_u, w_v], -1)], -2)
        return s, w, D, np.stack([s_a, w_a], -1)

    def reference_inverse(self, patch, s, upsilon, u0, v0, *, tolerance: float = 1e-14, max_iterations: int = 30):
        """``(u, v)`` with ``psi_j(u, v; 0) = (s, upsilon)`` by Newton from ``(u0, v0)`` (batched)."""
        u, v = np.array(u0, dtype=float), np.array(v0, dtype=float)
        target = np.stack(np.broadcast_arrays(s, upsilon), -1)
        scale = np.abs(self.s).max() + np.abs(self.upsilon).max()
        for _ in range(max_iterations):
            s_, w_, D, _ = self.evaluate(patch, u, v, 0.0)
            r = target - np.stack([s_, w_], -1)
            if np.abs(r).max(initial=0.0) <= tolerance * scale:
                return u, v
            step = np.linalg.solve(D, r[..., None])[..., 0]
            u, v = u + step[..., 0], v + step[..., 1]
        raise AttachmentError(
            f"the reference chart could not be inverted (residual {np.abs(r).max():.2e} m): a point slid off its patch"
        )


def _check_stations_on_beam(planform: Planform, beam: bm.BeamModel, P: np.ndarray, nearest: np.ndarray, n: int):
    """Refuse a station whose reference point lies beyond an end of the beam: its nearest section would
    be the end's, and the surface would silently fold back onto the beam."""
    ends = beam.reference_poses[[0, -1]]
    outward = np.stack([-ends[0, :3, 0], ends[1, :3, 0]])  # the section x axis leaves the beam at the tip
    tol = 1e-6 * max(float(beam.s[-1] - beam.s[0]), 1e-9)
    for j in np.flatnonzero((nearest == 0) | (nearest == n - 1)):  # model construction
        e = 0 if nearest[j] == 0 else 1
        beyond = float((P[j] - ends[e, :3, 3]) @ outward[e])
        if beyond > tol:
            raise AttachmentError(
                f"surface {planform.name!r}: station {j} (y = {planform.y[j]:.6g} m) lies {beyond:.6g} m beyond "
                f"the {'root' if e == 0 else 'tip'} of beam {beam.name!r}: a surface lies along its beam"
            )


def station_chart(planform: Planform, beam: bm.BeamModel, *, samples_per_element: int = 64) -> BilinearChart:
    """Default chart: ``s`` by station, ``upsilon`` along the chord from the reference axis.

    On patch ``j``, ``s`` interpolates linearly in ``v`` between the beam coordinates of the
    stations' reference points (their closest points on the beam's reference axis) and
    ``upsilon = (u - x_ref) c(v)``. The parameter Jacobian is ``-(s_{j+1} - s_j) c(v) < 0``: the
    declared ``(u, v)`` orientation, not ``(s, upsilon)``, fixes the normal (eq:surface_normal).
    """
    P = planform.reference_points()
    lam = np.linspace(0.0, 1.0, samples_per_element + 1)
    G = beam.reference_poses[:-1, None] @ lie.exp(lam[None, :, None] * beam.d0[:, None, :])
    pts = G[..., :3, 3].reshape(-1, 3)
    s_all = (beam.s[:-1, None] + lam[None, :] * beam.lengths[:, None]).reshape(-1)
    d2 = ((P[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    nearest = np.argmin(d2, axis=1)
    s_st = s_all[nearest]
    _check_stations_on_beam(planform, beam, P, nearest, len(pts))
    c = np.asarray(planform.chord, dtype=float)
    xr = planform.x_ref
    n = planform.n_patches
    S = np.empty((n, 2, 2))
    W = np.empty((n, 2, 2))
    for j in range(n):  # model construction
        S[j, :, 0], S[j, :, 1] = s_st[j], s_st[j + 1]
        W[j, 0, :], W[j, 1, :] = -xr * c[j : j + 2], (1.0 - xr) * c[j : j + 2]
    return BilinearChart(S, W)


def morphing_chart(chart: BilinearChart, kind: str, amount: float) -> BilinearChart:
    """``chart`` with the corner rates of a morphing surface (eq:sliding_attachment), per unit parameter:

    * ``"span"``: ``s_,alpha = amount (s - s_root) / (s_tip - s_root)``, the stations moving away from the
      root station in proportion, the outermost by ``amount`` (m);
    * ``"chord"``: ``upsilon_,alpha = amount (upsilon - upsilon_LE) / (upsilon_TE - upsilon_LE)``, the
      chord growing aft by ``amount`` (m), the leading edge fixed.

    The rates are continuous across patches (a shared station moves alike on both sides).
    """
    s, ups = np.asarray(chart.s), np.asarray(chart.upsilon)
    s_rate, ups_rate = np.zeros_like(s), np.zeros_like(ups)
    if kind == "span":
        root, tip = s[0, 0, 0], s[-1, 0, 1]
        if tip == root:
            raise AttachmentError("a span morphing needs a surface of nonzero span along its beam")
        s_rate = amount * (s - root) / (tip - root)
    elif kind == "chord":
        le, te = ups[:, :1, :], ups[:, 1:, :]
        ups_rate = amount * (ups - le) / (te - le)
    else:
        raise AttachmentError(f"morphing kind {kind!r}: must be 'span' or 'chord'")
    return BilinearChart(s, ups, s_rate, ups_rate)


def wing_beam(
    planform: Planform, section: bm.Section, elements_per_patch: int = 4, name: str | None = None
) -> bm.BeamModel:
    """A beam along the planform's reference axis (straight between stations), ``s`` its arc length.

    Section frames: ``x`` along the axis segment, ``y`` the component of ``-x_component`` (forward)
    normal to it, ``z = x cross y`` (up for a right wing). At a kink the node takes the frame of the
    outboard segment, so the element ending there carries the bend in its ``d0``.
    """
    P = planform.reference_points()
    poses = []
    for j in range(planform.n_patches):  # model construction
        t = P[j + 1] - P[j]
        ex = t / np.linalg.norm(t)
        fwd = np.array([-1.0, 0.0, 0.0])
        ey = fwd - ex * (fwd @ ex)
        ey /= np.linalg.norm(ey)
        R = np.column_stack([ex, ey, np.cross(ex, ey)])
        for k in range(elements_per_patch + (1 if j == planform.n_patches - 1 else 0)):
            G = np.eye(4)
            G[:3, :3], G[:3, 3] = R, P[j] + t * k / elements_per_patch
            poses.append(G)
    return bm.beam_from_poses(name or f"{planform.name}_beam", np.array(poses), section)


# --------------------------------------------------------------------------------------------
# the attachment model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Attachment:
    """Immutable attachment of one surface to one beam component (eq:attachment_map).

    Attributes
    ----------
    name : str
    planform : Planform
        Reference surface ``X_0(u, v)`` in the component frame, one patch per planform segment.
    beam : BeamModel
        The supporting beam; its reference poses are in the same component frame.
    chart : BilinearChart
        ``psi_j`` of each patch.
    panels : tuple of (int, int)
        Panel counts ``(n_u, n_v)`` of each patch (the cells on which the chart is checked).
    spacing : (Spacing, Spacing)
        Chordwise and spanwise panel spacing (:meth:`pinflex.planform.Planform.grid`).
    """

    name: str
    planform: Planform
    beam: bm.BeamModel
    chart: BilinearChart
    panels: tuple
    spacing: tuple = (Spacing.UNIFORM, Spacing.COSINE)

    def grid(self, patch: int) -> tuple[np.ndarray, np.ndarray]:
        """Panel-node parameters ``(u, v)`` of a patch, each ``(n_u + 1, n_v + 1)``."""
        nu, nv = self.panels[patch]
        return self.planform.grid(patch, nu, nv, *self.spacing)

    @property
    def n_patches(self) -> int:
        return self.planform.n_patches


def _check_chart(name: str, planform: Planform, beam: bm.BeamModel, chart: BilinearChart, panels, spacing, alpha):
    """Local invertibility of ``psi_j`` on every panel cell, and ``s`` inside the beam."""
    for j in range(chart.n_patches):  # model construction and validation
        nu, nv = panels[j]
        u, v = planform.grid(j, nu, nv, *spacing)
        _, _, D, _ = chart.evaluate(j, u, v, alpha)
        det = np.linalg.det(D)
        scale = np.abs(D).max()
        sign = np.sign(det.flat[np.argmax(np.abs(det))])
        signed = det * sign  # positive where the chart keeps the patch's orientation
        # det is affine in u and in v, so its values at a cell's corners bound it on the cell
        worst = np.minimum(np.minimum(signed[:-1, :-1], signed[1:, :-1]), np.minimum(signed[:-1, 1:], signed[1:, 1:]))
        tol = 1e-12 * scale**2
        for kind, bad in (("folded", np.argwhere(worst < -tol)), ("degenerate", np.argwhere(worst <= tol))):
            if bad.size:
                i, k = bad[0]
                raise AttachmentError(
                    f"surface {name!r}, patch {j}, cell ({i}, {k}): {kind} attachment chart, parameter Jacobian "
                    f"det D psi reaches {worst[i, k] * sign:.3e} m^2 where the patch has sign {int(sign):+d}"
                )
        s, _, _, _ = chart.evaluate(j, u, v, alpha)
        out = np.argwhere((s < beam.s[0] - 1e-12) | (s > beam.s[-1] + 1e-12))
        if out.size:
            i, k = out[0]
            raise AttachmentError(
                f"surface {name!r}, patch {j}, node ({i}, {k}): s = {s[i, k]:.6g} m outside the beam "
                f"{beam.name!r} [{beam.s[0]:.6g}, {beam.s[-1]:.6g}] m"
            )


def attach(
    planform: Planform,
    beam: bm.BeamModel,
    *,
    chart: BilinearChart | None = None,
    panels: tuple | list = (8, 8),
    spacing: tuple = (Spacing.UNIFORM, Spacing.COSINE),
    name: str | None = None,
) -> Attachment:
    """Attach a surface to a beam, checking the chart on every panel cell.

    Parameters
    ----------
    chart : BilinearChart, optional
        Default :func:`station_chart`.
    panels : (int, int) or list of (int, int)
        Chordwise and spanwise panel counts, for all patches or per patch.
    spacing : (Spacing, Spacing)
        Chordwise and spanwise spacing of the panel nodes; the default (uniform chordwise, cosine
        spanwise on each patch) suits the vortex lattice's quarter-panel rings.

    Raises
    ------
    AttachmentError
        Patch count mismatch, a degenerate or folded chart (naming the patch and the cell), or an
        ``s`` outside the beam.
    """
    name = name or planform.name
    chart = station_chart(planform, beam) if chart is None else chart
    if chart.n_patches != planform.n_patches:
        raise AttachmentError(
            f"surface {name!r}: the chart has {chart.n_patches} patches, the planform {planform.n_patches}"
        )
    panels = [tuple(panels)] * planform.n_patches if np.ndim(panels) == 1 else [tuple(p) for p in panels]
    if len(panels) != planform.n_patches or any(len(p) != 2 or min(p) < 1 for p in panels):
        raise AttachmentError(
            f"surface {name!r}: panels must be (n_u, n_v) >= 1 for each of {planform.n_patches} patches"
        )
    spacing = tuple(Spacing(sp) for sp in spacing)
    _check_chart(name, planform, beam, chart, panels, spacing, 0.0)
    return Attachment(name=name, planform=planform, beam=beam, chart=chart, panels=tuple(panels), spacing=spacing)


def check_morphing(att: Attachment, alpha: float) -> None:
    """Raise :class:`AttachmentError` where the chart of ``att`` at morphing parameter ``alpha`` folds or
    degenerates on a panel cell or leaves its beam (the checks :func:`attach` makes at ``alpha = 0``)."""
    _check_chart(att.name, att.planform, att.beam, att.chart, att.panels, att.spacing, float(alpha))


# --------------------------------------------------------------------------------------------
# surface evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class SurfaceEvaluation:
    """Surface fields at material points, in the world frame (m) unless stated.

    Attributes
    ----------
    X, X_u, X_v, X_s, X_upsilon : ndarray, shape (n, 3)
        Point and tangents (eq:current_surface, eq:Xs, eq:Xupsilon, eq:surface_chain_rule).
    normal : ndarray, shape (n, 3)
        ``X_u x X_v / |X_u x X_v|`` (eq:surface_normal).
    area_density : ndarray, shape (n,)
        ``|X_u x X_v|`` (m^2 per unit ``du dv``).
    metric : ndarray, shape (n, 2, 2)
        ``g_ab = a_a . a_b`` (eq:metric).
    dual : ndarray, shape (n, 2, 3)
        ``a^a = g^ab a_b``.
    rho : ndarray, shape (n, 3)
        Offset in the section frame (eq:rho_reference).
    s, upsilon : ndarray, shape (n,)
        Attachment coordinates; ``element``, ``lam`` locate ``s`` on the beam.
    section_pose : ndarray, shape (n, 4, 4)
        ``B G_S`` in the world.
    component_pose : ndarray, shape (n, 4, 4)
        ``G_S`` in the component frame.
    J_B : ndarray, shape (n, 3, 6)
        ``dX / zeta_B`` for a body variation of the root (eq:point_jacobian).
    J_x : ndarray, shape (n, 3, 12)
        ``dX / d(x_a, x_b)`` for the nodal coordinates of the element's end nodes.
    J_alpha : ndarray, shape (n, 3)
        ``dX / d alpha`` (eq:sliding_attachment).
    dn_B, dn_x : ndarray, shapes (n, 3, 6), (n, 3, 12)
        Normal variation (eq:normal_variation) for the same variations.
    darea_x : ndarray, shape (n, 12)
        Area-density variation ``n^T delta c`` (Appendix D); rigid root motions leave it unchanged.
    """

    X: np.ndarray
    X_u: np.ndarray
    X_v: np.ndarray
    X_s: np.ndarray
    X_upsilon: np.ndarray
    normal: np.ndarray
    area_density: np.ndarray
    metric: np.ndarray
    dual: np.ndarray
    rho: np.ndarray
    s: np.ndarray
    upsilon: np.ndarray
    element: np.ndarray
    lam: np.ndarray
    section_pose: np.ndarray
    component_pose: np.ndarray
    section_jacobian: np.ndarray = field(repr=False)
    chart_rates: np.ndarray = field(repr=False)
    J_B: np.ndarray | None = None
    J_x: np.ndarray | None = None
    J_alpha: np.ndarray | None = None
    dn_B: np.ndarray | None = None
    dn_x: np.ndarray | None = None
    darea_x: np.ndarray | None = None

    def take(self, index) -> SurfaceEvaluation:
        """The evaluation restricted to the points ``index`` (an index array or slice)."""
        return SurfaceEvaluation(
            **{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[index]) for f in fields(self)}
        )


def _points(att: Attachment, patch, u, v):
    patch = np.asarray(patch)
    u, v = np.broadcast_arrays(np.asarray(u, dtype=float), np.asarray(v, dtype=float))
    patch = np.broadcast_to(patch, u.shape)
    if not np.issubdtype(patch.dtype, np.integer):
        raise AttachmentError(f"surface {att.name!r}: patch indices must be integers, got {patch.dtype}")
    bad = np.flatnonzero((patch < 0) | (patch >= att.n_patches))
    if bad.size:
        raise AttachmentError(
            f"surface {att.name!r}: point {bad[0]} has patch {patch.flat[bad[0]]} (0..{att.n_patches - 1})"
        )
    bad = np.flatnonzero(~(np.isfinite(u) & np.isfinite(v)))
    if bad.size:
        raise AttachmentError(
            f"surface {att.name!r}: point {bad[0]} has non-finite (u, v) = ({u.flat[bad[0]]}, {v.flat[bad[0]]})"
        )
    return patch.reshape(-1), u.reshape(-1), v.reshape(-1)


_EYE3, _EYE4, _ZERO6 = np.eye(3), np.eye(4), np.zeros(6)
_EYE3.flags.writeable = _EYE4.flags.writeable = _ZERO6.flags.writeable = False


def _state(att: Attachment, x, root_pose):
    N = att.beam.n_nodes
    x = np.zeros((N, 6)) if x is None else np.asarray(x, dtype=float)  # read only: the batch stacks a copy
    if x.shape != (N, 6):
        raise AttachmentError(
            f"surface {att.name!r}: nodal coordinates of beam {att.beam.name!r} must have shape ({N}, 6), got {x.shape}"
        )
    if not np.isfinite(x).all():
        bad = np.argwhere(~np.isfinite(x))
        raise AttachmentError(f"surface {att.name!r}: nodal coordinate x[{bad[0][0]}] is not finite: {x[bad[0][0]]}")
    B = _EYE4 if root_pose is None else np.asarray(root_pose, dtype=float)
    if B.shape != (4, 4) or not np.isfinite(B).all() or np.abs(B[:3, :3].T @ B[:3, :3] - _EYE3).max() > 1e-9:
        raise AttachmentError(f"surface {att.name!r}: root pose must be a finite rigid transform (4, 4)")
    return x, B


def _locate(att: Attachment, s, patch):
    beam = att.beam
    bad = np.flatnonzero((s < beam.s[0] - 1e-12) | (s > beam.s[-1] + 1e-12))
    if bad.size:
        k = bad[0]
        raise AttachmentError(
            f"surface {att.name!r}, patch {patch[k]}: point {k} has s = {s[k]:.6g} m outside the beam "
            f"{beam.name!r} [{beam.s[0]:.6g}, {beam.s[-1]:.6g}] m"
        )
    e = np.clip(np.searchsorted(beam.s, s, side="right") - 1, 0, beam.n_elements - 1)
    return e, (s - beam.s[e]) / beam.lengths[e]


_REFERENCE_CACHE_SIZE = 32


_SAME_SECTION = 1e-12  # element coordinates closer than this on one element are one section


def _distinct_sections(e, lam):
    """``(first, inverse)``: one representative point per distinct section ``(e, lam)`` and the map back.

    The points of a chordwise line share their beam section (on an unswept planform all of them), so
    the section maps are evaluated once per section and spread to its points; element coordinates
    within :data:`_SAME_SECTION` (round-off of the chart) count as one section.
    """
    # exact integer keys (element, element coordinate in units of _SAME_SECTION): no float collisions
    key = np.stack([np.asarray(e, dtype=np.int64), np.round(np.asarray(lam) / _SAME_SECTION).astype(np.int64)], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def _reference_field(att: Attachment, patch, u, v, alpha: float):
    """The state-independent part of :func:`evaluate_surface` at material points: chart values, element
    and element coordinate, reference section pose ``G0`` and the offsets ``rho, rho_s, rho_w``
    (eq:rho_reference). Cached on the attachment per point set and morphing parameter (read-only arrays):
    a lattice evaluates the same material points at every step."""
    key = (float(alpha), patch.tobytes(), u.tobytes(), v.tobytes())
    cache = att.__dict__.get("_reference_field_cache")
    if cache is None:
        cache = {}
        object.__setattr__(att, "_reference_field_cache", cache)
    hit = cache.get(key)
    if hit is not None:
        return hit
    beam, chart, pf = att.beam, att.chart, att.planform
    s, ups, D, rates = chart.evaluate(patch, u, v, alpha)
    e, lam = _locate(att, s, patch)
    d0 = beam.d0[e]
    L = beam.lengths[e][:, None]
    G0 = beam.reference_poses[e] @ lie.exp(lam[:, None] * d0)
    R0, p0 = G0[:, :3, :3], G0[:, :3, 3]
    k0 = d0 / L
    if alpha != 0.0 and chart.morphing:
        ur, vr = chart.reference_inverse(patch, s, ups, u, v)
    else:
        ur, vr = u, v
    X0 = pf.surface(patch, ur, vr)
    X0_u, X0_v = pf.tangents(patch, ur, vr)
    _, _, D0, _ = chart.evaluate(patch, ur, vr, 0.0)
    R0T = np.swapaxes(R0, -1, -2)
    rho = _mv(R0T, X0 - p0)
    lever0 = k0[:, :3] + np.cross(k0[:, 3:], rho)
    rho_ur = _mv(R0T, X0_u) - D0[:, 0, 0, None] * lever0
    rho_vr = _mv(R0T, X0_v) - D0[:, 0, 1, None] * lever0
    D0inv = np.linalg.inv(D0)
    rho_s = rho_ur * D0inv[:, 0, 0, None] + rho_vr * D0inv[:, 1, 0, None]
    rho_w = rho_ur * D0inv[:, 0, 1, None] + rho_vr * D0inv[:, 1, 1, None]
    out = (s, ups, D, rates, e, lam, d0, L, G0, rho, rho_s, rho_w)
    for arr in out:
        if isinstance(arr, np.ndarray):
            arr.flags.writeable = False
    if len(cache) >= _REFERENCE_CACHE_SIZE:
        cache.pop(next(iter(cache)))
    cache[key] = out
    return out


@dataclass(frozen=True, eq=False)
class PointSet:
    """Material points on one or several attached surfaces with their state-independent fields (Model).

    Built once by :func:`point_set` (a lattice evaluates the same points at every step) and evaluated
    for the surfaces' states by :func:`evaluate_points`, :func:`point_velocities` and
    :func:`pullback_point_set` in one batch over all surfaces; the section maps run once per distinct
    beam section. Points are stored surface by surface.

    Attributes
    ----------
    attachments : tuple of Attachment
    bounds : ndarray of int, shape (k + 1,)
        Points ``bounds[i]:bounds[i + 1]`` lie on surface ``i``.
    surface, patch : ndarray of int, shape (n,)
    u, v : ndarray, shape (n,)
    alpha : tuple of float
        Morphing parameter of each surface's chart.
    node_offsets : ndarray of int, shape (k + 1,)
        Surface ``i``'s beam nodes are rows ``node_offsets[i]:node_offsets[i + 1]`` of the stacked
        nodal arrays.
    """

    attachments: tuple
    bounds: np.ndarray
    surface: np.ndarray
    patch: np.ndarray
    u: np.ndarray
    v: np.ndarray
    alpha: tuple
    node_offsets: np.ndarray
    fields: tuple = field(repr=False)  # (s, ups, D, rates, e, lam, d0, L, G0, rho, rho_s, rho_w), all points
    node_a: np.ndarray = field(repr=False)  # (n,) stacked start node of each point's element
    first: np.ndarray = field(repr=False)  # a representative point of every distinct section
    inverse: np.ndarray = field(repr=False)  # each point's section in ``first``

    @property
    def n_points(self) -> int:
        return len(self.u)


def point_set(attachments, patches, us, vs, alphas=None) -> PointSet:
    """The :class:`PointSet` of material points ``(patch, u, v)`` on each surface.

    Parameters
    ----------
    attachments : sequence of Attachment
    patches, us, vs : sequence of ndarray, each (n_i,)
        One array triple per surface: patch indices and surface parameters of its points.
    alphas : sequence of float, optional
        Each surface's morphing parameter (default 0).

    Returns
    -------
    PointSet
        The points surface by surface, with their reference fields (cached per attachment) and
        distinct sections.
    """
    atts = tuple(attachments)
    alphas = tuple(0.0 for _ in atts) if alphas is None else tuple(float(a) for a in alphas)
    if not (len(patches) == len(us) == len(vs) == len(alphas) == len(atts)):
        raise AttachmentError(f"need points and a morphing parameter for each of the {len(atts)} surfaces")
    pts = [_points(att, p_, u_, v_) for att, p_, u_, v_ in zip(atts, patches, us, vs)]
    refs = [_reference_field(att, *pt, a) for att, pt, a in zip(atts, pts, alphas)]
    counts = [len(pt[0]) for pt in pts]
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    node_offsets = np.concatenate([[0], np.cumsum([att.beam.n_nodes for att in atts])]).astype(int)
    surface = np.repeat(np.arange(len(atts)), counts)
    fields_ = tuple(np.concatenate([r[k] for r in refs]) for k in range(12))
    node_a = node_offsets[surface] + fields_[4]
    first, inverse = _distinct_sections(node_a, fields_[5])
    out = PointSet(
        attachments=atts, bounds=bounds, surface=surface, patch=np.concatenate([pt[0] for pt in pts]),
        u=np.concatenate([pt[1] for pt in pts]), v=np.concatenate([pt[2] for pt in pts]), alpha=alphas,
        node_offsets=node_offsets, fields=fields_, node_a=node_a, first=first, inverse=inverse,
    )  # fmt: skip
    for arr in (out.bounds, out.surface, out.patch, out.u, out.v, out.node_offsets, out.node_a, *fields_):
        arr.flags.writeable = False
    return out


def _stacked_states(ps: PointSet, nodal_coordinates, root_poses):
    """Stacked nodal coordinates ``(sum N, 6)`` and root poses ``(k, 4, 4)``, each surface's checked."""
    k = len(ps.attachments)
    xs = [None] * k if nodal_coordinates is None else list(nodal_coordinates)
    Bs = [None] * k if root_poses is None else list(root_poses)
    if len(xs) != k or len(Bs) != k:
        raise AttachmentError(f"need nodal coordinates and a root pose for each of the {k} surfaces")
    xs_ = [
        np.zeros((att.beam.n_nodes, 6)) if x_ is None else np.asarray(x_, dtype=float)
        for att, x_ in zip(ps.attachments, xs)
    ]
    Bs_ = [_EYE4 if B_ is None else np.asarray(B_, dtype=float) for B_ in Bs]
    if all(x_.shape == (att.beam.n_nodes, 6) for att, x_ in zip(ps.attachments, xs_)) and all(
        B_.shape == (4, 4) for B_ in Bs_
    ):  # one check of the whole stack; a failing input is named by the per-surface check below
        x, B = np.concatenate(xs_), np.stack(Bs_)
        R = B[:, :3, :3]
        if np.isfinite(x).all() and np.isfinite(B).all() and np.abs(np.swapaxes(R, 1, 2) @ R - _EYE3).max() <= 1e-9:
            return x, B
    states = [_state(att, x_, B_) for att, x_, B_ in zip(ps.attachments, xs, Bs)]
    return np.concatenate([st[0] for st in states]), np.stack([st[1] for st in states])


@kernel("f3 f2 f2r f2r f2r f3r f3 i1r f3 f3 f2 f1 f3 f3 f3")
def _surface_kernel(Gc, k, rho, rho_s, rho_w, D, B, surface, comp, world, normal, area, g, dual, W):
    """Point by point: ``X_c = p + R rho``, ``X_,s = R (kappa_v + kappa_w x rho + rho_,s)``, ``X_,upsilon =
    R rho_,upsilon`` and the chain rule to ``X_,u, X_,v`` (eq:current_surface, eq:Xs, eq:Xupsilon,
    eq:surface_chain_rule) in the component frame (``comp``), the same in the world through the root
    pose (``world``), ``c = X_,u x X_,v``, the area density ``|c|``, the normal ``c / |c|``
    (eq:surface_normal), the metric and dual basis (eq:metric) and the section pose ``B G_S``."""
    t = np.empty(3)
    for i in range(k.shape[0]):
        lev = (
            k[i, 0] + k[i, 4] * rho[i, 2] - k[i, 5] * rho[i, 1] + rho_s[i, 0],
            k[i, 1] + k[i, 5] * rho[i, 0] - k[i, 3] * rho[i, 2] + rho_s[i, 1],
            k[i, 2] + k[i, 3] * rho[i, 1] - k[i, 4] * rho[i, 0] + rho_s[i, 2],
        )
        for r in range(3):
            comp[0, i, r] = Gc[i, r, 3] + Gc[i, r, 0] * rho[i, 0] + Gc[i, r, 1] * rho[i, 1] + Gc[i, r, 2] * rho[i, 2]
            comp[1, i, r] = Gc[i, r, 0] * lev[0] + Gc[i, r, 1] * lev[1] + Gc[i, r, 2] * lev[2]
            comp[2, i, r] = Gc[i, r, 0] * rho_w[i, 0] + Gc[i, r, 1] * rho_w[i, 1] + Gc[i, r, 2] * rho_w[i, 2]
        for r in range(3):
            comp[3, i, r] = comp[1, i, r] * D[i, 0, 0] + comp[2, i, r] * D[i, 1, 0]
            comp[4, i, r] = comp[1, i, r] * D[i, 0, 1] + comp[2, i, r] * D[i, 1, 1]
        b = surface[i]
        for f in range(5):
            for r in range(3):
                t[r] = B[b, r, 0] * comp[f, i, 0] + B[b, r, 1] * comp[f, i, 1] + B[b, r, 2] * comp[f, i, 2]
            for r in range(3):
                world[f, i, r] = t[r] + (B[b, r, 3] if f == 0 else 0.0)
        u0, u1, u2 = world[3, i, 0], world[3, i, 1], world[3, i, 2]
        v0, v1, v2 = world[4, i, 0], world[4, i, 1], world[4, i, 2]
        c0, c1, c2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        a = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        area[i] = a
        inv = 1.0 / a if a > 0 else 0.0
        normal[i, 0], normal[i, 1], normal[i, 2] = c0 * inv, c1 * inv, c2 * inv
        guu, guv, gvv = u0 * u0 + u1 * u1 + u2 * u2, u0 * v0 + u1 * v1 + u2 * v2, v0 * v0 + v1 * v1 + v2 * v2
        g[i, 0, 0], g[i, 0, 1], g[i, 1, 0], g[i, 1, 1] = guu, guv, guv, gvv
        det = guu * gvv - guv * guv
        idet = 1.0 / det if det != 0 else 0.0
        for r in range(3):
            dual[i, 0, r] = (gvv * world[3, i, r] - guv * world[4, i, r]) * idet
            dual[i, 1, r] = (-guv * world[3, i, r] + guu * world[4, i, r]) * idet
        se3.compose_into(B[b], Gc[i], W[i])


@kernel(
    "f2 f3 i1r i1r i1r i1r f2r f1r f2r f3r f2r f2r f2r f3r i f2 f2 f2 f1 f2 f2 f3 f3 f3 b1 f1 f3 f3 f2 f3 f3 f2 f1 f3 f3 f3"
)
def _points_kernel(x, B, first, inverse, node_a, surface, d0, lam, L, G0, rho, rho_s, rho_w, D, chunks,
                   d0_s, qa_s, qb_s, lam_s, d_s, sig_s, sig_q_s, Y_s, G_s, status, info,
                   Gc, Y, k, comp, world, normal, area, g, dual, W):  # fmt: skip
    """:func:`evaluate_points` in one pass: the distinct sections ``first`` (their inputs gathered into
    ``d0_s .. lam_s``) through the section kernel (eq:d_exact, eq:sigma_exact), their poses
    ``G_s = G0 Exp(sigma)``, each point's section (``inverse``) and strain ``k = d / L``, then
    :func:`_surface_kernel`. Stops after the section kernel where a section failed (``status``)."""
    n_sec = first.shape[0]
    for f in range(n_sec):
        i, a = first[f], node_a[first[f]]
        for c in range(6):
            d0_s[f, c], qa_s[f, c], qb_s[f, c] = d0[i, c], x[a, c], x[a + 1, c]
        lam_s[f] = lam[i]
    if chunks > 1:
        section_kernel_parallel(d0_s, qa_s, qb_s, lam_s, d_s, sig_s, sig_q_s, Y_s, status, info, chunks)
    else:
        section_kernel(
            d0_s, qa_s, qb_s, lam_s, d_s, sig_s, sig_q_s, Y_s, status, info, np.int64(0), n_sec
        )  # int64, not a literal
    for f in range(n_sec):
        if status[f] != 0:
            return
    E, t = np.empty((4, 4)), np.empty(6)
    for f in range(n_sec):
        i = first[f]
        for c in range(6):
            t[c] = sig_s[f, c]
        se3.exp_into(t, E)
        se3.compose_into(G0[i], E, G_s[f])
    for p in range(inverse.shape[0]):
        f = inverse[p]
        for r in range(4):
            for c in range(4):
                Gc[p, r, c] = G_s[f, r, c]
        for r in range(6):
            k[p, r] = d_s[f, r] / L[p, 0]
            for c in range(12):
                Y[p, r, c] = Y_s[f, r, c]
    _surface_kernel(Gc, k, rho, rho_s, rho_w, D, B, surface, comp, world, normal, area, g, dual, W)


def _index_arrays(ps: PointSet):
    """``(first, inverse, node_a, surface)`` of a point set as the compiled kernels take them (read-only int64,
    cached)."""
    cached = ps.__dict__.get("_index_arrays_cache")
    if cached is None:
        cached = tuple(
            _read_only(np.asarray(a_, dtype=np.int64)) for a_ in (ps.first, ps.inverse, ps.node_a, ps.surface)
        )
        object.__setattr__(ps, "_index_arrays_cache", cached)
    return cached


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a`` (C-contiguous) as a read-only view (one array type for the compiled kernels)."""
    if a.flags.writeable or not a.flags.c_contiguous:
        a = np.ascontiguousarray(a).view()
        a.flags.writeable = False
    return a


def evaluate_points(ps: PointSet, nodal_coordinates=None, root_poses=None, *, jacobians: bool = False):
    """:func:`evaluate_surface` of every surface of a :class:`PointSet` in one batch.

    Parameters
    ----------
    ps : PointSet
    nodal_coordinates : list of ndarray (N_i, 6), optional
        Each surface's beam nodal coordinates; default the reference (zeros).
    root_poses : list of ndarray (4, 4), optional
        Each surface's component root pose in the world; default identity.
    jacobians : bool
        Also compute ``J_B, J_x, J_alpha`` and the normal variations.

    Returns
    -------
    SurfaceEvaluation
        All points, surface by surface (``ps.bounds``).
    """
    x, B = _stacked_states(ps, nodal_coordinates, root_poses)
    s, ups, D, rates, e, lam, d0, L, G0, rho, rho_s, rho_w = ps.fields
    n_pts, n_sec = len(lam), len(ps.first)
    # current section pose from sigma (eq:sigma_exact) and element strain kappa = d / L, once per section;
    # component-frame point and tangents (Xc, X_s, X_upsilon, X_u, X_v), world ones, normal, area, metric,
    # dual basis and section pose, point by point: one compiled pass
    sec = (np.empty((n_sec, 6)), np.empty((n_sec, 6)), np.empty((n_sec, 6)), np.empty(n_sec), np.empty((n_sec, 6)),
           np.empty((n_sec, 6)), np.empty((0, 6, 12)), np.empty((n_sec, 6, 12)), np.empty((n_sec, 4, 4)))  # fmt: skip
    status, info = np.zeros(n_sec, dtype=np.int8), np.zeros(n_sec)
    Gc, Y, k = np.empty((n_pts, 4, 4)), np.empty((n_pts, 6, 12)), np.empty((n_pts, 6))
    comp, world = np.empty((5, n_pts, 3)), np.empty((5, n_pts, 3))
    normal, area, g, dual, W = (
        np.empty((n_pts, 3)),
        np.empty(n_pts),
        np.empty((n_pts, 2, 2)),
        np.empty((n_pts, 2, 3)),
        np.empty((n_pts, 4, 4)),
    )
    with kernel_region("sections", n_sec) as threads:
        _points_kernel(
            x, B, *_index_arrays(ps), d0, lam, L, G0, rho, rho_s, rho_w, D, min(threads, n_sec), *sec, status, info,
            Gc, Y, k, comp, world, normal, area, g, dual, W,
        )  # fmt: skip
    if status.any():
        el.raise_section_failure(status, info)
    Xc, _, _, Xu_c, Xv_c = comp
    X, X_s, X_w, X_u, X_v = world
    bad = np.flatnonzero(~(area > 0))
    if bad.size:
        i = bad[0]
        j = int(ps.surface[i])
        raise AttachmentError(
            f"surface {ps.attachments[j].name!r}, patch {ps.patch[i]}: degenerate surface at point "
            f"{i - ps.bounds[j]} (u, v) = ({ps.u[i]:.6g}, {ps.v[i]:.6g}), |X_u x X_v| = {area[i]:.3e}"
        )
    n = normal
    out = SurfaceEvaluation(
        X=X, X_u=X_u, X_v=X_v, X_s=X_s, X_upsilon=X_w, normal=n, area_density=area, metric=g, dual=dual,
        rho=rho, s=s, upsilon=ups, element=e, lam=lam, section_pose=W, component_pose=Gc,
        section_jacobian=Y, chart_rates=rates,
    )  # fmt: skip
    if jacobians:
        RB, R = B[ps.surface][:, :3, :3], Gc[:, :3, :3]
        I3 = np.broadcast_to(np.eye(3), (len(X), 3, 3))
        out.J_B = RB @ np.concatenate([I3, -_skew(Xc)], axis=-1)
        out.J_x = RB @ R @ np.concatenate([I3, -_skew(rho)], axis=-1) @ Y
        out.J_alpha = X_s * rates[:, 0, None] + X_w * rates[:, 1, None]
        # normal variation (eq:normal_variation, eq:cross_variation) from dX_u, dX_v
        Ja, Jb = el.relative_log_jacobians(d0, x[ps.node_a], x[ps.node_a + 1])
        dk = np.concatenate([Ja, Jb], axis=-1) / L[:, :, None]  # (n, 6, 12)
        dk_lever = dk[:, :3] - _skew(rho) @ dk[:, 3:]
        dXu = RB @ R @ (-_skew(_mv(np.swapaxes(R, -1, -2), Xu_c)) @ Y[:, 3:] + D[:, 0, 0, None, None] * dk_lever)
        dXv = RB @ R @ (-_skew(_mv(np.swapaxes(R, -1, -2), Xv_c)) @ Y[:, 3:] + D[:, 0, 1, None, None] * dk_lever)
        dc = -_skew(X_v) @ dXu + _skew(X_u) @ dXv
        P = (np.eye(3) - n[:, :, None] * n[:, None, :]) / area[:, None, None]
        out.dn_x = P @ dc
        out.darea_x = np.einsum("ni,nij->nj", n, dc)
        out.dn_B = np.concatenate([np.zeros((len(X), 3, 3)), -_skew(n) @ RB], axis=-1)
    return out


@kernel("f3 f3 f2r f3 f2 i1r f2 i1r f2")
def _velocity_kernel(Gc, W, rho, Y, xd, node_a, VB, surface, out):
    """``X_dot = v_S + w_S x (R_w rho)`` with the section twist ``Ad(G_S^-1) V_B + Y [x_a_dot; x_b_dot]``
    (eq:surface_velocity), written as ``R_B (v_B + w_B x X_c) + R_w (e_v + e_w x rho)``, ``e = Y x_dot``,
    ``R_B = R_w R^T`` and ``X_c = p + R rho``."""
    for i in range(rho.shape[0]):
        a, b = node_a[i], surface[i]
        e = np.zeros(6)
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += Y[i, r, c] * xd[a, c] + Y[i, r, c + 6] * xd[a + 1, c]
            e[r] = acc
        Xc = np.empty(3)
        for r in range(3):
            Xc[r] = Gc[i, r, 3] + Gc[i, r, 0] * rho[i, 0] + Gc[i, r, 1] * rho[i, 1] + Gc[i, r, 2] * rho[i, 2]
        w0, w1, w2 = VB[b, 3], VB[b, 4], VB[b, 5]
        rig = (
            VB[b, 0] + w1 * Xc[2] - w2 * Xc[1],
            VB[b, 1] + w2 * Xc[0] - w0 * Xc[2],
            VB[b, 2] + w0 * Xc[1] - w1 * Xc[0],
        )
        ela = (
            e[0] + e[4] * rho[i, 2] - e[5] * rho[i, 1],
            e[1] + e[5] * rho[i, 0] - e[3] * rho[i, 2],
            e[2] + e[3] * rho[i, 1] - e[4] * rho[i, 0],
        )
        for r in range(3):
            acc = 0.0
            for c in range(3):
                RB = W[i, r, 0] * Gc[i, c, 0] + W[i, r, 1] * Gc[i, c, 1] + W[i, r, 2] * Gc[i, c, 2]  # (R_w R^T)[r, c]
                acc += RB * rig[c] + W[i, r, c] * ela[c]
            out[i, r] = acc


@kernel("i1 f3 f3 f2 f3 f2 f2 f2 f2 i1r i1r f2 f2 f2 f1")
def _pullback_kernel(rows, Gc, W, rho, Y, X_s, X_w, rates, f, node_a, surface, wrench, Qx, QB, Qa):
    """Section wrenches ``w = [R_w^T f; rho x R_w^T f]`` (eq:section_wrench), ``Q_x += Y^T w`` on the
    element's end nodes, ``Q_B += Ad(G_S^-1)^T w = [R f_S; p x R f_S + R m_S]`` (eq:force_pullback) and
    the morphing load ``Q_alpha += f . dX/dalpha``; point ``i`` reads row ``rows[i]`` of the evaluation's
    arrays (``Gc .. rates``)."""
    for i in range(f.shape[0]):
        a, b, e = node_a[i], surface[i], rows[i]
        for r in range(3):
            wrench[i, r] = W[e, 0, r] * f[i, 0] + W[e, 1, r] * f[i, 1] + W[e, 2, r] * f[i, 2]
        wrench[i, 3] = rho[e, 1] * wrench[i, 2] - rho[e, 2] * wrench[i, 1]
        wrench[i, 4] = rho[e, 2] * wrench[i, 0] - rho[e, 0] * wrench[i, 2]
        wrench[i, 5] = rho[e, 0] * wrench[i, 1] - rho[e, 1] * wrench[i, 0]
        for c in range(6):
            qa, qb = 0.0, 0.0
            for r in range(6):
                qa += Y[e, r, c] * wrench[i, r]
                qb += Y[e, r, c + 6] * wrench[i, r]
            Qx[a, c] += qa
            Qx[a + 1, c] += qb
        Rf, Rm = np.empty(3), np.empty(3)
        for r in range(3):
            Rf[r] = Gc[e, r, 0] * wrench[i, 0] + Gc[e, r, 1] * wrench[i, 1] + Gc[e, r, 2] * wrench[i, 2]
            Rm[r] = Gc[e, r, 0] * wrench[i, 3] + Gc[e, r, 1] * wrench[i, 4] + Gc[e, r, 2] * wrench[i, 5]
        p0, p1, p2 = Gc[e, 0, 3], Gc[e, 1, 3], Gc[e, 2, 3]
        QB[b, 0] += Rf[0]
        QB[b, 1] += Rf[1]
        QB[b, 2] += Rf[2]
        QB[b, 3] += p1 * Rf[2] - p2 * Rf[1] + Rm[0]
        QB[b, 4] += p2 * Rf[0] - p0 * Rf[2] + Rm[1]
        QB[b, 5] += p0 * Rf[1] - p1 * Rf[0] + Rm[2]
        r0, r1 = rates[e, 0], rates[e, 1]
        Qa[b] += (
            f[i, 0] * (X_s[e, 0] * r0 + X_w[e, 0] * r1)
            + f[i, 1] * (X_s[e, 1] * r0 + X_w[e, 1] * r1)
            + f[i, 2] * (X_s[e, 2] * r0 + X_w[e, 2] * r1)
        )


def _stacked_rates(ps: PointSet, nodal_rates, root_twists):
    """``(x_dot (sum N, 6), V_B (k, 6))`` stacked and checked at once, or ``None`` where a surface's
    own check must name its input (:func:`point_velocities`)."""
    k = len(ps.attachments)
    try:
        xd = [np.asarray(nodal_rates[i], dtype=float) for i in range(k)]
        VB = [_ZERO6 if root_twists is None or root_twists[i] is None else np.asarray(root_twists[i], dtype=float)
              for i in range(k)]  # fmt: skip
    except (TypeError, ValueError, IndexError):
        return None
    if not all(r.shape == (att.beam.n_nodes, 6) for r, att in zip(xd, ps.attachments)):
        return None
    if not all(V.shape == (6,) for V in VB):
        return None
    xd, VB = np.concatenate(xd), np.stack(VB)
    return (xd, VB) if np.isfinite(xd).all() and np.isfinite(VB).all() else None


def point_velocities(ps: PointSet, ev: SurfaceEvaluation, nodal_rates, root_twists=None, alpha_rates=None):
    """:func:`surface_velocity` of every surface of a :class:`PointSet` in one batch.

    Parameters
    ----------
    ev : SurfaceEvaluation
        :func:`evaluate_points` of the same points and state.
    nodal_rates : list of ndarray (N_i, 6)
    root_twists : list of ndarray (6,), optional
        Body twists ``V_B`` of the roots (m/s, rad/s); default zero.
    alpha_rates : list of float, optional

    Returns
    -------
    ndarray, shape (n, 3)
        World velocity of the points (m/s).
    """
    k = len(ps.attachments)
    xd, VB = [], []
    stacked = _stacked_rates(ps, nodal_rates, root_twists)
    for i, att in enumerate(ps.attachments if stacked is None else ()):
        r = np.asarray(nodal_rates[i], dtype=float)
        if r.shape != (att.beam.n_nodes, 6) or not np.isfinite(r).all():
            raise AttachmentError(
                f"surface {att.name!r}: nodal rates must be finite with shape ({att.beam.n_nodes}, 6)"
            )
        V = np.zeros(6) if root_twists is None or root_twists[i] is None else np.asarray(root_twists[i], dtype=float)
        if V.shape != (6,) or not np.isfinite(V).all():
            raise AttachmentError(f"surface {att.name!r}: root twist must be a finite (6,) vector, got {V}")
        xd.append(r), VB.append(V)
    xd, VB = (np.concatenate(xd), np.stack(VB)) if stacked is None else stacked
    ad = np.zeros(k) if alpha_rates is None else np.asarray(alpha_rates, dtype=float)
    Xdot = np.empty((ps.n_points, 3))
    _velocity_kernel(
        np.ascontiguousarray(ev.component_pose), np.ascontiguousarray(ev.section_pose), np.ascontiguousarray(ev.rho),
        np.ascontiguousarray(ev.section_jacobian), xd, ps.node_a, VB, ps.surface, Xdot,
    )  # fmt: skip
    if np.any(ad):
        rates, a_ = ev.chart_rates, ad[ps.surface][:, None]
        Xdot = Xdot + a_ * (ev.X_s * rates[:, 0, None] + ev.X_upsilon * rates[:, 1, None])
    return Xdot


def _single(att: Attachment, patch, u, v, alpha: float) -> PointSet:
    return point_set([att], [patch], [u], [v], [alpha])


def evaluate_surface(
    att: Attachment,
    patch,
    u,
    v,
    nodal_coordinates: np.ndarray | None = None,
    root_pose: np.ndarray | None = None,
    alpha: float = 0.0,
    *,
    jacobians: bool = False,
) -> SurfaceEvaluation:
    """Surface point, tangents, metric, normal and (optionally) Jacobians at material points.

    Parameters
    ----------
    att : Attachment
    patch : int or ndarray of int, shape (n,)
    u, v : ndarray, shape (n,)
        Surface parameters of the material points on their patches.
    nodal_coordinates : ndarray, shape (N, 6), optional
        Beam nodal coordinates ``x_k`` (``G_k = G_k^0 Exp(x_k)``); default the reference (zeros).
    root_pose : ndarray, shape (4, 4), optional
        Component root pose ``B`` in the world; default identity.
    alpha : float
        Morphing parameter of the chart.
    jacobians : bool
        Also compute ``J_B, J_x, J_alpha`` and the normal variations.

    Returns
    -------
    SurfaceEvaluation
    """
    return evaluate_points(_single(att, patch, u, v, alpha), [nodal_coordinates], [root_pose], jacobians=jacobians)


def surface_velocity(
    att: Attachment,
    patch,
    u,
    v,
    nodal_coordinates,
    nodal_rates,
    root_pose=None,
    root_twist=None,
    alpha: float = 0.0,
    alpha_rate: float = 0.0,
    *,
    evaluation: SurfaceEvaluation | None = None,
) -> np.ndarray:
    """``X_dot = v_S + w_S x (R rho) + X_,s s_,alpha alpha_dot + X_,upsilon upsilon_,alpha alpha_dot``.

    eq:surface_velocity with eq:sliding_attachment; ``(v_S, w_S)`` are the world velocities of the
    section from its body twist ``Ad(G_S^-1) V_B + Y_sigma [x_a_dot; x_b_dot]``.

    Parameters
    ----------
    nodal_coordinates, nodal_rates : ndarray, shape (N, 6)
    root_pose : ndarray, shape (4, 4), optional
    root_twist : ndarray, shape (6,), optional
        Body twist ``V_B`` of the root (m/s, rad/s).
    alpha, alpha_rate : float
    evaluation : SurfaceEvaluation, optional
        :func:`evaluate_surface` of the same points and state, if already computed.

    Returns
    -------
    ndarray, shape (n, 3)
        World velocity of the material points (m/s).
    """
    ps = _single(att, patch, u, v, alpha)
    ev = evaluate_points(ps, [nodal_coordinates], [root_pose]) if evaluation is None else evaluation
    return point_velocities(ps, ev, [nodal_rates], [root_twist], [alpha_rate])


@dataclass
class PulledBackForce:
    """Generalized forces of point forces (eq:force_pullback).

    Attributes
    ----------
    root : ndarray, shape (6,)
        ``Q_B``, the wrench on the root in its body frame (N, N m), paired with ``V_B``.
    nodal : ndarray, shape (N, 6)
        ``Q_x``, paired with the nodal coordinate rates ``x_dot``.
    alpha : float
        ``Q_alpha``, paired with ``alpha_dot``.
    section_wrenches : ndarray, shape (n, 6)
        The point forces as wrenches in their section frames (eq:section_wrench).
    """

    root: np.ndarray
    nodal: np.ndarray
    alpha: float
    section_wrenches: np.ndarray


def pullback_point_forces(
    att: Attachment,
    patch,
    u,
    v,
    forces,
    nodal_coordinates=None,
    root_pose=None,
    alpha: float = 0.0,
    *,
    evaluation: SurfaceEvaluation | None = None,
) -> PulledBackForce:
    """Pull world point forces ``f (n, 3)`` (N) at material points back to ``(V_B, x, alpha)``.

    Through the section wrench ``w_S = [R^T f; rho x R^T f]`` (eq:section_wrench), then
    ``Q_x += Y_sigma^T w_S`` on the element's end nodes and ``Q_B = sum Ad(G_S^-1)^T w_S``; the
    morphing channel is ``Q_alpha = sum f . X_,alpha``. The transposes of the rate maps of
    :func:`surface_velocity`, so ``sum f . X_dot = Q_B . V_B + Q_x . x_dot + Q_alpha alpha_dot``.
    ``evaluation`` is :func:`evaluate_surface` of the same points and state, if already computed.
    """
    ps = _single(att, patch, u, v, alpha)
    ev = evaluate_points(ps, [nodal_coordinates], [root_pose]) if evaluation is None else evaluation
    return pullback_point_set(ps, ev, forces)[0]


def pullback_point_set(ps: PointSet, ev: SurfaceEvaluation, forces, index=None) -> list:
    """:func:`pullback_point_forces` of every surface of a :class:`PointSet` in one batch.

    ``ev`` is :func:`evaluate_points` of the same points and state (or, with ``index``, of a larger
    set whose rows ``index`` are these points), ``forces (n, 3)`` world point forces (N); returns one
    :class:`PulledBackForce` per surface.
    """

    f = np.asarray(forces, dtype=float)
    if f.shape != (ps.n_points, 3) or not np.isfinite(f).all():
        names = ", ".join(repr(a.name) for a in ps.attachments)
        raise AttachmentError(f"surface {names}: forces must be finite with shape {(ps.n_points, 3)}, got {f.shape}")
    k = len(ps.attachments)
    n_rows = len(ev.rho)
    index = np.arange(ps.n_points) if index is None else np.asarray(index)
    if index.shape != (ps.n_points,) or (len(index) and not (0 <= index.min() and index.max() < n_rows)):
        raise AttachmentError(f"pullback: {ps.n_points} rows into an evaluation of {n_rows} points, got {index}")
    w, Qx, QB = np.empty((ps.n_points, 6)), np.zeros((int(ps.node_offsets[-1]), 6)), np.zeros((k, 6))
    Qa = np.zeros(k)
    arrays = (
        ev.component_pose, ev.section_pose, ev.rho, ev.section_jacobian, ev.X_s, ev.X_upsilon, ev.chart_rates, f,
    )  # fmt: skip
    _pullback_kernel(
        np.require(index, np.int64, ("C", "W")), *(np.require(a_, np.float64, ("C", "W")) for a_ in arrays),
        ps.node_a, ps.surface, w, Qx, QB, Qa,
    )  # fmt: skip
    out = []
    for i in range(k):
        pts = slice(ps.bounds[i], ps.bounds[i + 1])
        nodes = slice(ps.node_offsets[i], ps.node_offsets[i + 1])
        out.append(
            PulledBackForce(root=QB[i].copy(), nodal=Qx[nodes].copy(), alpha=float(Qa[i]), section_wrenches=w[pts])
        )
    return out


def dense_elastic_jacobian(ev: SurfaceEvaluation, n_nodes: int, which: str = "J_x") -> np.ndarray:
    """Scatter a per-element Jacobian ``(n, ..., 12)`` (``J_x``, ``dn_x``, ``darea_x``) to all nodal
    coordinates, ``(n, ..., 6 N)``."""
    J = getattr(ev, which)
    if J is None:
        raise AttachmentError("the evaluation has no Jacobians: call evaluate_surface(..., jacobians=True)")
    Jm = np.moveaxis(J, -1, 1)  # (n, 12, ...)
    out = np.zeros((len(J), n_nodes, 6) + J.shape[1:-1])
    idx = np.arange(len(J))
    out[idx, ev.element] = Jm[:, :6]
    out[idx, ev.element + 1] = Jm[:, 6:]
    return np.moveaxis(out.reshape((len(J), 6 * n_nodes) + J.shape[1:-1]), 1, -1)


def reduced_point_jacobian(ev: SurfaceEvaluation, route, q: np.ndarray) -> np.ndarray:
    """``J_{X,q} = J_x J_h(q)`` for a reduced route (:class:`pinflex.reduction.ReducedRoute`), ``(n, 3, m)``.

    The route's chart covers the free nodes ``1..N-1``; node 0 is the clamped root.
    """
    n_nodes = route.model.n_nodes
    Jx = dense_elastic_jacobian(ev, n_nodes)[:, :, 6:]
    return Jx @ route.tangent(np.asarray(q, dtype=float))


# --------------------------------------------------------------------------------------------
# discrete sites and their error forms (Section 5.3, Appendix D)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SitePolicy:
    """Where the discrete roles sit inside a panel, as fractions of the panel in ``(u, v)``.

    Attributes
    ----------
    operator_chord : float
        ``X_O``, the collocation site of the no-penetration equation (Katz-Plotkin: 3/4).
    load_chord : float
        ``X_L``, the equivalent force application site (the bound vortex: 1/4).
    span : float
        Spanwise position of ``X_O`` and ``X_L`` in the panel (1/2).
    pressure_gauss : int
        Gauss points per direction of the pressure and area quadrature ``X_P``.
    """

    operator_chord: float = 0.75
    load_chord: float = 0.25
    span: float = 0.5
    pressure_gauss: int = 2


@dataclass(frozen=True)
class PanelSites:
    """Material parameters of the sites of every panel of one patch, each ``(n_u, n_v)`` (``X_P``: ``(n_u, n_v, g, g)``)."""

    patch: int
    u_edges: np.ndarray
    v_edges: np.ndarray
    operator: tuple
    load: tuple
    pressure: tuple
    pressure_weights: np.ndarray


def panel_sites(att: Attachment, patch: int, policy: SitePolicy = SitePolicy()) -> PanelSites:
    """Operator, load and pressure sites of the panels of one patch (Section 5.3)."""
    u, v = att.grid(patch)
    ue, ve = u[:, 0], v[0, :]
    du, dv = np.diff(ue), np.diff(ve)
    U0, V0 = np.meshgrid(ue[:-1], ve[:-1], indexing="ij")
    DU, DV = np.meshgrid(du, dv, indexing="ij")
    op = (U0 + policy.operator_chord * DU, V0 + policy.span * DV)
    ld = (U0 + policy.load_chord * DU, V0 + policy.span * DV)
    xg, wg = np.polynomial.legendre.leggauss(policy.pressure_gauss)
    t, wt = 0.5 * (xg + 1.0), 0.5 * wg
    Pu = U0[..., None, None] + t[:, None] * DU[..., None, None]
    Pv = V0[..., None, None] + t[None, :] * DV[..., None, None]
    Pu, Pv = np.broadcast_arrays(Pu, Pv)
    W = (wt[:, None] * wt[None, :]) * (DU * DV)[..., None, None]
    return PanelSites(patch=patch, u_edges=ue, v_edges=ve, operator=op, load=ld, pressure=(Pu, Pv), pressure_weights=W)


def panel_resultants(
    att: Attachment, sites: PanelSites, traction, origin, nodal_coordinates=None, root_pose=None, alpha: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``f = int t dA`` and ``m_O = int (X - O) x t dA`` of each panel (eq:panel_resultants).

    Parameters
    ----------
    traction : callable ``(X (k, 3), normal (k, 3)) -> t (k, 3)``
        Surface traction (Pa) at the pressure sites.
    origin : array_like, shape (3,) or (n_u, n_v, 3)
        Moment reference point ``O`` (m).

    Returns
    -------
    f, m_O : ndarray, each shape (n_u, n_v, 3) (N, N m)
    """
    Pu, Pv = sites.pressure
    ev = evaluate_surface(att, sites.patch, Pu.reshape(-1), Pv.reshape(-1), nodal_coordinates, root_pose, alpha)
    t = np.asarray(traction(ev.X, ev.normal), dtype=float).reshape(Pu.shape + (3,))
    dA = (ev.area_density.reshape(Pu.shape) * sites.pressure_weights)[..., None]
    X = ev.X.reshape(Pu.shape + (3,))
    O = np.broadcast_to(np.asarray(origin, dtype=float), Pu.shape[:2] + (3,))[:, :, None, None, :]
    f = (t * dA).sum(axis=(2, 3))
    m = (np.cross(X - O, t) * dA).sum(axis=(2, 3))
    return f, m


def residual_couple(m_O, f, X_L, origin) -> np.ndarray:
    """``c_res = m_O - (X_L - O) x f`` (eq:residual_couple), shape ``(..., 3)`` (N m)."""
    return np.asarray(m_O) - np.cross(np.asarray(X_L) - np.asarray(origin), np.asarray(f))


def station_moment_change(f, X_L, X_station) -> tuple[np.ndarray, np.ndarray]:
    """``Delta m_stat = (X_L - X_station) x f`` and its bound ``|X_L - X_station| |f|`` (eq:station_error)."""
    r = np.asarray(X_L) - np.asarray(X_station)
    f = np.asarray(f)
    return np.cross(r, f), np.linalg.norm(r, axis=-1) * np.linalg.norm(f, axis=-1)


def rhs_proxy_defect(n_O, Xdot_R, Xdot_O) -> np.ndarray:
    """``e_rhs = n_O . [X_dot(X_R) - X_dot(X_O)]`` (eq:rhs_proxy_error), shape ``(...)`` (m/s)."""
    return np.einsum("...i,...i->...", np.asarray(n_O), np.asarray(Xdot_R) - np.asarray(Xdot_O))


def minimum_norm_point(f, m_O) -> tuple[np.ndarray, np.ndarray]:
    """``r_L = f x m_O / |f|^2`` and the parallel couple ``c_par = f f^T m_O / |f|^2``.

    eq:minimum_norm_point, eq:point_moment_projection, eq:parallel_couple:
    ``r_L x f + c_par = m_O``. For ``f = 0`` the moment is a pure couple: ``r_L = 0``, ``c_par = m_O``.
    """
    f, m = np.asarray(f, dtype=float), np.asarray(m_O, dtype=float)
    ff = np.einsum("...i,...i->...", f, f)[..., None]
    zero = ff == 0.0
    safe = np.where(zero, 1.0, ff)
    r = np.where(zero, 0.0, np.cross(f, m) / safe)
    c = np.where(zero, m, f * np.einsum("...i,...i->...", f, m)[..., None] / safe)
    return r, c


def section_wrench(section_pose, X_L, f, c_L=None) -> np.ndarray:
    """``w_S = [R^T f; R^T ((X_L - X_S) x f + c_L)]`` (eq:section_wrench), shape ``(..., 6)``."""
    G = np.asarray(section_pose, dtype=float)
    R, XS = G[..., :3, :3], G[..., :3, 3]
    f = np.asarray(f, dtype=float)
    m = np.cross(np.asarray(X_L) - XS, f) + (0.0 if c_L is None else np.asarray(c_L, dtype=float))
    RT = np.swapaxes(R, -1, -2)
    return np.concatenate([_mv(RT, f), _mv(RT, m)], axis=-1)
