"""Strip theory on the attached surfaces: 2-D lift at the quarter chord of each spanwise strip.

Each spanwise panel column of an attached surface is a strip. Its lift acts at the quarter-chord point
``X_ac`` (``u = 1/4``, the strip's mid-span ``v``) of the current surface, normal to the air's velocity
relative to the strip, in the plane of the strip's chord and normal:

    w = V_air - X_dot(X_ac),  w_p = w - (w . s) s,  alpha = atan2(w_p . n, w_p . t),
    dL = 1/2 rho |w_p|^2 a (alpha - alpha_0) dA,   f = dL (n - (n . w_hat) w_hat) / |...|,

with ``t`` the chord line (leading to trailing edge of the current surface), ``n = t x X_v / |t x X_v|``
the strip's normal (the surface's, eq:surface_normal, on a flat mean line), ``s = n x t`` the spanwise
direction (the sweep-independence principle: the spanwise component of the flow carries no lift),
``a`` the 2-D lift slope (``2 pi`` by default), ``alpha_0`` the zero-lift angle of the strip's NACA mean
line by thin-airfoil theory, and ``dA = |X_u x X_v| dv`` the strip's area (the quarter-chord value of
the area density over the strip's ``dv``). No induced velocity, no unsteadiness, no stall: the linear,
quasi-steady model of the closed forms (the twist of a clamped straight wing and its divergence
pressure), used where they are the reference.

The forces are point forces at material points, pulled back through the attachment
(eq:force_pullback) as the vortex lattice's are: :meth:`StripLoads.generalized` has the form of
:meth:`pinflex.aero.uvlm.AeroLoads.generalized`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import attachment as at
from ..errors import InputError

__all__ = ["StripOptions", "StripModel", "StripLoads", "strip_model", "strip_loads", "zero_lift_angle"]


class StripError(InputError):
    """Strip theory that cannot be built or evaluated as declared."""


@dataclass(frozen=True)
class StripOptions:
    """``lift_slope``: the 2-D lift-curve slope ``a`` (1/rad, default ``2 pi``); ``aerodynamic_centre``: its
    chord fraction (default 1/4)."""

    lift_slope: float = 2.0 * np.pi
    aerodynamic_centre: float = 0.25

    def __post_init__(self):
        if not (np.isfinite(self.lift_slope) and self.lift_slope > 0):
            raise StripError(f"strip theory: lift_slope must be positive, got {self.lift_slope}")
        if not 0.0 <= self.aerodynamic_centre <= 1.0:
            raise StripError(f"strip theory: aerodynamic_centre must be in [0, 1], got {self.aerodynamic_centre}")


def zero_lift_angle(camber) -> float:
    """Thin-airfoil zero-lift angle of a mean line (rad): ``alpha_0 = -1/pi int_0^pi z'(x) (cos th - 1) dth``,
    ``x = (1 - cos th) / 2`` (Gauss-Legendre, 32 points on each side of the maximum camber, where the
    slope's derivative jumps; ``-2.08 deg`` for NACA 2412)."""
    if camber.m == 0.0:
        return 0.0
    g, w = np.polynomial.legendre.leggauss(32)
    th_p = float(np.arccos(1.0 - 2.0 * camber.p))
    total = 0.0
    for a, b in ((0.0, th_p), (th_p, np.pi)):
        th = a + 0.5 * (b - a) * (g + 1.0)
        x = 0.5 * (1.0 - np.cos(th))
        total += 0.5 * (b - a) * float((w * camber.dz(x) * (np.cos(th) - 1.0)).sum())
    return -total / np.pi


@dataclass(frozen=True, eq=False)
class StripModel:
    """The strips of attached surfaces (Model): three points per strip (leading edge, aerodynamic centre,
    trailing edge) on one :class:`pinflex.attachment.PointSet`, each strip's ``dv`` and zero-lift angle.

    Attributes
    ----------
    points : pinflex.attachment.PointSet
        Rows ``3 i, 3 i + 1, 3 i + 2``: strip ``i``'s leading edge, aerodynamic centre, trailing edge.
    dv : ndarray (n_strips,)
    alpha0 : ndarray (n_strips,)
        Zero-lift angle (rad), interpolated in ``v`` between the patch's stations.
    surface : ndarray of int (n_strips,)
    options : StripOptions
    """

    points: at.PointSet
    dv: np.ndarray
    alpha0: np.ndarray
    surface: np.ndarray
    options: StripOptions = field(default_factory=StripOptions)

    @property
    def n_strips(self) -> int:
        return len(self.dv)


def strip_model(attachments, options: StripOptions = StripOptions()) -> StripModel:
    """The :class:`StripModel` of attached surfaces: one strip per spanwise panel of each patch."""
    patches, us, vs, dvs, a0s, surf = [], [], [], [], [], []
    for k, att in enumerate(attachments):
        pp, uu, vv = [], [], []
        cam = att.planform.camber
        a0_station = [zero_lift_angle(c) for c in cam] if isinstance(cam, tuple) else None
        for j in range(att.n_patches):  # model construction
            v_nodes = att.grid(j)[1][0]
            mid = 0.5 * (v_nodes[:-1] + v_nodes[1:])
            dvs.append(np.diff(v_nodes))
            if a0_station is None:
                a0s.append(np.full(len(mid), zero_lift_angle(cam)))
            else:
                a0s.append((1.0 - mid) * a0_station[j] + mid * a0_station[j + 1])
            for u in (0.0, options.aerodynamic_centre, 1.0):
                pp.append(np.full(len(mid), j))
                uu.append(np.full(len(mid), u))
                vv.append(mid)
            surf.append(np.full(len(mid), k))
        # interleave: strip by strip, (LE, AC, TE)
        n = sum(len(x) for x in vv) // 3
        order = _interleaved(pp, n)
        patches.append(np.concatenate(pp)[order])
        us.append(np.concatenate(uu)[order])
        vs.append(np.concatenate(vv)[order])
    ps = at.point_set(attachments, patches, us, vs)
    return StripModel(ps, np.concatenate(dvs), np.concatenate(a0s), np.concatenate(surf).astype(int), options)


def _interleaved(groups: list, n: int) -> np.ndarray:
    """The permutation that takes patch-wise blocks (LE of the patch's strips, AC, TE; patch after patch)
    to strip-wise triples."""
    order, base = [], 0
    for j in range(0, len(groups), 3):
        m = len(groups[j])
        idx = np.arange(m)
        order.append(np.stack([base + idx, base + m + idx, base + 2 * m + idx], axis=1).reshape(-1))
        base += 3 * m
    out = np.concatenate(order)
    assert len(out) == 3 * n
    return out


@dataclass(frozen=True, eq=False)
class StripLoads:
    """Strip-theory loads at one state.

    Attributes
    ----------
    forces : ndarray (n_strips, 3)
        World lift forces at the aerodynamic centres ``X_ac`` (N).
    X_ac : ndarray (n_strips, 3)
    alpha : ndarray (n_strips,)
        Each strip's angle of attack (rad).
    lift_per_area : ndarray (n_strips,)
        ``dL / dA`` (Pa).
    total_force, total_moment : ndarray (3,)
        Sums (moment about the world origin, N m).
    """

    forces: np.ndarray
    X_ac: np.ndarray
    alpha: np.ndarray
    lift_per_area: np.ndarray
    total_force: np.ndarray
    total_moment: np.ndarray
    model: StripModel = field(repr=False)
    evaluation: object = field(repr=False)

    def generalized(self) -> list:
        """The forces pulled back through the attachment (eq:force_pullback): one
        :class:`pinflex.attachment.PulledBackForce` per surface."""
        f = np.zeros((3 * self.model.n_strips, 3))
        f[1::3] = self.forces
        return at.pullback_point_set(self.model.points, self.evaluation, f)


def strip_loads(model: StripModel, velocity, density: float, states) -> StripLoads:
    """Strip-theory loads on the surfaces in ``states`` (one :class:`pinflex.aero.uvlm.SurfaceState` each:
    ``x``, ``B`` and, where given, ``x_dot``, ``V_B``) in air moving at ``velocity`` ``(3,)`` (m/s, world)
    of ``density`` (kg/m^3)."""
    ps = model.points
    xs = [st.x for st in states]
    ev = at.evaluate_points(ps, xs, [st.B for st in states])
    V = np.asarray(velocity, dtype=float)
    moving = any(st.x_dot is not None or st.V_B is not None for st in states)
    if moving:
        rates = [np.zeros_like(st.x) if st.x_dot is None else st.x_dot for st in states]
        X_dot = at.point_velocities(ps, ev, rates, [st.V_B for st in states])[1::3]
    else:
        X_dot = np.zeros((model.n_strips, 3))
    X = ev.X.reshape(-1, 3, 3)
    t = X[:, 2] - X[:, 0]
    X_v = ev.X_v[1::3]
    n = np.cross(t, X_v)
    n /= np.linalg.norm(n, axis=1)[:, None]
    t_hat = t / np.linalg.norm(t, axis=1)[:, None]
    s = np.cross(n, t_hat)
    w = V[None, :] - X_dot
    w_p = w - np.einsum("ij,ij->i", w, s)[:, None] * s
    alpha = np.arctan2(np.einsum("ij,ij->i", w_p, n), np.einsum("ij,ij->i", w_p, t_hat))
    q = 0.5 * density * np.einsum("ij,ij->i", w_p, w_p)
    lift = q * model.options.lift_slope * (alpha - model.alpha0)
    speed = np.linalg.norm(w_p, axis=1)
    w_hat = w_p / np.maximum(speed, np.finfo(float).tiny)[:, None]
    e_L = n - np.einsum("ij,ij->i", n, w_hat)[:, None] * w_hat
    e_L /= np.maximum(np.linalg.norm(e_L, axis=1), np.finfo(float).tiny)[:, None]
    dA = ev.area_density[1::3] * model.dv
    f = (lift * dA)[:, None] * e_L
    X_ac = X[:, 1]
    if not np.isfinite(f).all():
        raise StripError("strip theory: a strip load is not finite (a degenerate strip or state)")
    return StripLoads(f, X_ac, alpha, lift, f.sum(0), np.cross(X_ac, f).sum(0), model, ev)
