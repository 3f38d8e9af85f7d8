"""`pinflex verify attachment`: identities, duality and derivatives of the material attachment (paper Sec. 5).

Four configurations: a straight rectangular wing, a swept and tapered wing with dihedral, a twisted
and cambered wing (NACA 4-digit mean lines), and a wing on a curved (arc) beam; each is evaluated
in random deformed states (nodal coordinates, root pose, morphing parameter of a sliding chart).
Checks: the reference identity (eq:reference_identity), the duality of the velocity map and the
force pullback (eq:force_pullback, sliding attachment included), tangents, normal, velocity and
point Jacobians against central differences on the group, the normal orientation under a chart
with negative parameter Jacobian (eq:surface_normal), and the site error forms of Section 5.3
(eq:station_error, eq:minimum_norm_point).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import attachment as at
from .. import beam as bm
from .. import lie
from ..planform import Camber, Planform
from .gates import Check, gate_entries

__all__ = [
    "LIMITS",
    "AttachmentLimits",
    "AttachmentStudyOptions",
    "configurations",
    "random_state",
    "run_attachment_study",
    "sliding",
]


@dataclass(frozen=True)
class AttachmentLimits:
    """Gates of the attachment study (the limits of ``tests/test_attachment.py``).

    Attributes
    ----------
    reference_identity : float
        Largest distance of the current surface at the reference state from ``X_0`` (m).
    duality : float
        Largest relative power mismatch of the velocity map and the force pullback.
    jacobian_fd : float
        Largest relative difference of tangents, normal variation, velocity and point Jacobians
        from central differences.
    station_bound_ratio : float
        Largest ratio of the station moment change to its bound (eq:station_error).
    min_norm_point : float
        Largest relative residual of the minimum-norm point (eq:minimum_norm_point).
    """

    reference_identity: float = 1e-13
    duality: float = 1e-12
    jacobian_fd: float = 1e-6
    station_bound_ratio: float = 1.0 + 1e-12
    min_norm_point: float = 1e-12


LIMITS = AttachmentLimits()
"""The gates :func:`run_attachment_study` applies when its options name none."""


def _section() -> bm.Section:
    return bm.Section.from_properties(E=70e9, G=26e9, A=2e-3, Iy=4e-7, Iz=6e-6, J=1e-6, rho=2700.0)


def configurations() -> dict[str, at.Attachment]:
    """The four attachments of the study, keyed ``straight, swept, twisted, curved``."""
    sec = _section()
    out = {}
    pf = Planform("straight", y=(0.0, 1.0, 2.0), chord=(0.4, 0.4, 0.4), x_ref=0.35)
    out["straight"] = at.attach(pf, at.wing_beam(pf, sec, 4), panels=(6, 5))
    pf = Planform("swept", y=(0.0, 1.0, 2.5), chord=(0.6, 0.45, 0.25), sweep_deg=(25.0, 35.0), dihedral_deg=(4.0, 7.0))
    out["swept"] = at.attach(pf, at.wing_beam(pf, sec, 5), panels=(6, 5))
    pf = Planform(
        "twisted",
        y=(0.0, 1.5, 3.0),
        chord=(0.5, 0.4, 0.3),
        twist_deg=(2.0, -1.0, -4.0),
        camber=(Camber("2412"), Camber("4412"), Camber("0012")),
        x_ref=0.4,
    )
    out["twisted"] = at.attach(pf, at.wing_beam(pf, sec, 5), panels=(8, 6))
    # a wing on a circular beam in the y-z plane (radius 3 m, 40 degrees), stations on the arc
    radius, angle, c, xr = 3.0, np.deg2rad(40.0), 0.4, 0.3
    s_nodes = np.linspace(0.0, radius * angle, 13)
    start = np.eye(4)
    start[:3, :3] = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    strain = np.array([1.0, 0.0, 0.0, 0.0, -1.0 / radius, 0.0])
    poses = start @ lie.exp(s_nodes[:, None] * strain)
    beam = bm.beam_from_poses("arc", poses, sec, s_nodes)
    st = poses[::4, :3, 3]
    dih = np.rad2deg(np.arctan2(np.diff(st[:, 2]), np.diff(st[:, 1])))
    pf = Planform(
        "curved", y=tuple(st[:, 1]), chord=(c,) * len(st), dihedral_deg=tuple(dih), x_ref=xr, origin=(-xr * c, 0.0, 0.0)
    )
    out["curved"] = at.attach(pf, beam, panels=(6, 4))
    return out


def sliding(att: at.Attachment, rate: float = 0.05) -> at.Attachment:
    """The same surface with a sliding chart: stations move along the beam and the chord shifts with ``alpha``."""
    c = att.chart
    s_rate = np.zeros_like(c.s)
    s_rate[:, :, 1] = -rate * (1.0 + np.arange(c.n_patches))[:, None]  # outboard stations slide inward
    ups_rate = np.full_like(c.upsilon, 0.1 * rate)
    chart = at.BilinearChart(c.s, c.upsilon, s_rate, ups_rate)
    return at.attach(
        att.planform, att.beam, chart=chart, panels=att.panels, spacing=att.spacing, name=f"{att.name}_sliding"
    )


def random_state(att: at.Attachment, rng: np.random.Generator, scale: float = 1.0):
    """Random deformed state: nodal coordinates ``x`` (node 0 clamped), root pose ``B``, ``alpha``."""
    x = np.concatenate(
        [0.02 * rng.standard_normal((att.beam.n_nodes, 3)), 0.1 * rng.standard_normal((att.beam.n_nodes, 3))], 1
    )
    x[0] = 0.0
    B = lie.exp(np.concatenate([rng.standard_normal(3), 0.6 * rng.standard_normal(3)]))
    return scale * x, B, float(rng.uniform(0.1, 0.5))  # sliding charts move stations inward for alpha > 0


def random_points(att: at.Attachment, rng: np.random.Generator, n: int, margin: float = 0.02):
    """``(patch, u, v)`` inside the patches, away from element ends (where ``X_,s`` may jump)."""
    patch = rng.integers(0, att.n_patches, n)
    u, v = rng.uniform(margin, 1.0 - margin, n), rng.uniform(margin, 1.0 - margin, n)
    return patch, u, v


@dataclass(frozen=True)
class AttachmentStudyOptions:
    """Random cases per configuration and check, the seed, the central-difference step and the gates."""

    cases: int = 64
    seed: int = 20261212
    fd_step: float = 1e-6
    limits: AttachmentLimits | None = None
    """Gates of the study; ``None``: the module's :data:`LIMITS` at run time."""


def _rel(a, b) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def run_attachment_study(options: AttachmentStudyOptions = AttachmentStudyOptions()) -> dict:
    """Run all checks; returns the JSON dictionary.

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`AttachmentLimits`).
    """
    t0 = time.perf_counter()
    o = options
    rng = np.random.default_rng(o.seed)
    h = o.fd_step
    per = {}
    n_cases = 0
    worst = {"reference_identity": 0.0, "duality": 0.0, "X_u": 0.0, "X_v": 0.0, "normal": 0.0, "velocity": 0.0,
             "J_X": 0.0, "J_alpha": 0.0}  # fmt: skip
    for name, base in configurations().items():
        rec = {}
        for att in (base, sliding(base)):
            patch, u, v = random_points(att, rng, o.cases)
            n_cases += o.cases
            # reference identity: the current-surface path at the reference state reproduces X_0
            ev0 = at.evaluate_surface(att, patch, u, v)
            e_ref = float(np.abs(ev0.X - att.planform.surface(patch, u, v)).max())
            x, B, a = random_state(att, rng)
            if not att.chart.morphing:
                a = 0.0
            ev = at.evaluate_surface(att, patch, u, v, x, B, a, jacobians=True)

            def X_at(du=0.0, dv=0.0, t=0.0, rates=None):
                xd, VB, ad = rates if rates is not None else (0.0, np.zeros(6), 0.0)
                return at.evaluate_surface(att, patch, u + du, v + dv, x + t * xd, B @ lie.exp(t * VB), a + t * ad)

            e_u = _rel((X_at(du=h).X - X_at(du=-h).X) / (2 * h), ev.X_u)
            e_v = _rel((X_at(dv=h).X - X_at(dv=-h).X) / (2 * h), ev.X_v)
            xd = np.concatenate(
                [0.05 * rng.standard_normal((att.beam.n_nodes, 3)), rng.standard_normal((att.beam.n_nodes, 3))], 1
            )
            xd[0] = 0.0
            VB = rng.standard_normal(6)
            ad = float(rng.standard_normal()) if att.chart.morphing else 0.0
            plus, minus = X_at(t=h, rates=(xd, VB, ad)), X_at(t=-h, rates=(xd, VB, ad))
            fd_X = (plus.X - minus.X) / (2 * h)
            fd_n = (plus.normal - minus.normal) / (2 * h)
            vel = at.surface_velocity(att, patch, u, v, x, xd, B, VB, a, ad)
            Jx = at.dense_elastic_jacobian(ev, att.beam.n_nodes)
            Jn = at.dense_elastic_jacobian(ev, att.beam.n_nodes, "dn_x")
            jac = np.einsum("nij,j->ni", ev.J_B, VB) + np.einsum("nij,j->ni", Jx, xd.reshape(-1)) + ev.J_alpha * ad
            dn = np.einsum("nij,j->ni", ev.dn_B, VB) + np.einsum("nij,j->ni", Jn, xd.reshape(-1))
            if att.chart.morphing:  # the normal variation covers (B, x); difference out the alpha channel
                fd_n = (X_at(t=h, rates=(xd, VB, 0.0)).normal - X_at(t=-h, rates=(xd, VB, 0.0)).normal) / (2 * h)
            e_vel, e_J, e_n = _rel(vel, fd_X), _rel(jac, fd_X), _rel(dn, fd_n)
            e_a = 0.0
            if att.chart.morphing:
                fd_a = (X_at(t=h, rates=(0 * xd, 0 * VB, 1.0)).X - X_at(t=-h, rates=(0 * xd, 0 * VB, 1.0)).X) / (2 * h)
                e_a = _rel(ev.J_alpha, fd_a)
            # duality: velocity map (eq:surface_velocity) against the pullback (eq:force_pullback)
            f = rng.standard_normal((len(u), 3)) * rng.uniform(0.1, 10.0, (len(u), 1))
            Q = at.pullback_point_forces(att, patch, u, v, f, x, B, a)
            power = float(np.sum(f * vel))
            dual = abs(power - (Q.root @ VB + np.sum(Q.nodal * xd) + Q.alpha * ad))
            e_dual = dual / float(np.sum(np.linalg.norm(f, axis=1) * np.linalg.norm(vel, axis=1)))
            key = "sliding" if att.chart.morphing else "fixed"
            rec[key] = {"reference_identity": e_ref, "duality": e_dual, "X_u": e_u, "X_v": e_v, "normal": e_n,
                        "velocity": e_vel, "J_X": e_J, "J_alpha": e_a}  # fmt: skip
            for k2, val in rec[key].items():
                worst[k2] = max(worst[k2], val)
        per[name] = rec
    orientation = _orientation_check()
    sites = _site_checks(rng, o.cases)
    n_cases += sites.pop("cases")
    jac_keys = ("X_u", "X_v", "normal", "velocity", "J_X", "J_alpha")
    lim = LIMITS if o.limits is None else o.limits
    jac_worst = max(worst[k] for k in jac_keys)
    checks = [
        Check(
            "reference_identity_max_error",
            worst["reference_identity"],
            lim.reference_identity,
            what="current surface at the reference state against X_0 (m, eq:reference_identity)",
        ),
        Check(
            "duality_max_rel_error",
            worst["duality"],
            lim.duality,
            what="velocity map against the force pullback (eq:force_pullback), sliding charts included",
        ),
        Check(
            "jacobian_fd_max_rel_error",
            jac_worst,
            lim.jacobian_fd,
            what="tangents, normal variation, velocity and point Jacobians against central differences",
        ),
        Check.holds(
            "normal_orientation_ok",
            orientation["ok"],
            what="normal follows the declared (u, v) orientation under a chart with det < 0",
        ),
        Check(
            "station_bound_worst_ratio",
            sites["station_bound_worst_ratio"],
            lim.station_bound_ratio,
            what="station moment change over its bound (eq:station_error)",
        ),
        Check(
            "min_norm_point_residual",
            sites["min_norm_point_residual"],
            lim.min_norm_point,
            what="relative residual of the minimum-norm point (eq:minimum_norm_point)",
        ),
    ]
    return {
        "reference_identity_max_error": worst["reference_identity"],
        "duality_max_rel_error": worst["duality"],
        "jacobian_fd_max_rel_error": jac_worst,
        "jacobian_fd_by_quantity": {k: worst[k] for k in jac_keys},
        "normal_orientation_ok": orientation["ok"],
        "orientation": orientation,
        "station_bound_holds": sites["station_bound_holds"],
        "min_norm_point_residual": sites["min_norm_point_residual"],
        "sites": sites,
        "n_random_cases": n_cases,
        "configurations": per,
        "fd_step": h,
        "wall_s": time.perf_counter() - t0,
        **gate_entries(checks),
    }


def _orientation_check() -> dict:
    """A chart with negative parameter Jacobian keeps the declared ``(u, v)`` orientation; ``X_s x X_upsilon`` flips it."""
    att = configurations()["straight"]
    u = np.linspace(0.1, 0.9, 9)
    v = np.linspace(0.1, 0.9, 9)
    U, V = [a.ravel() for a in np.meshgrid(u, v)]
    results = {}
    for label, flip in (("station chart", False), ("upsilon reversed", True)):
        chart = att.chart if not flip else at.BilinearChart(att.chart.s, -att.chart.upsilon)
        a2 = at.attach(att.planform, att.beam, chart=chart, panels=att.panels, spacing=att.spacing)
        ev = at.evaluate_surface(a2, 0, U, V)
        det = np.linalg.det(chart.evaluate(np.zeros(U.shape, int), U, V)[2])
        n_sw = np.cross(ev.X_s, ev.X_upsilon)
        n_sw /= np.linalg.norm(n_sw, axis=1)[:, None]
        results[label] = {
            "det_sign": int(np.sign(det).min()) if np.all(np.sign(det) == np.sign(det[0])) else 0,
            "normal_z_min": float(ev.normal[:, 2].min()),  # declared: u aft, v outboard -> up
            "Xs_x_Xupsilon_z_max": float(n_sw[:, 2].max()),
            "Xs_x_Xupsilon_z_min": float(n_sw[:, 2].min()),
        }
    neg, pos = results["station chart"], results["upsilon reversed"]
    ok = (
        neg["det_sign"] == -1
        and neg["normal_z_min"] > 0.999
        and neg["Xs_x_Xupsilon_z_max"] < -0.999
        and pos["det_sign"] == 1
        and pos["normal_z_min"] > 0.999
        and pos["Xs_x_Xupsilon_z_min"] > 0.999
    )
    return {"ok": bool(ok), **results}


def _site_checks(rng: np.random.Generator, cases: int) -> dict:
    """Panel resultants, residual couple, station moment bound, min-norm point on every configuration."""
    bound_ok, resid, n = True, 0.0, 0
    worst_ratio = 0.0
    for att in configurations().values():
        x, B, _ = random_state(att, rng)
        for j in range(att.n_patches):
            sites = at.panel_sites(att, j)
            p0, grad = rng.uniform(-2e3, 2e3), rng.standard_normal(3) * 500.0
            shear = rng.standard_normal(3) * 50.0

            def traction(X, nrm, p0=p0, grad=grad, shear=shear):
                return -(p0 + X @ grad)[:, None] * nrm + shear

            O = att.beam.reference_poses[0, :3, 3]
            f, m = at.panel_resultants(att, sites, traction, O, x, B)
            XL = at.evaluate_surface(att, j, *[a.ravel() for a in sites.load], x, B)
            X_L = XL.X.reshape(f.shape)
            X_station = XL.section_pose[:, :3, 3].reshape(f.shape)
            dm, bound = at.station_moment_change(f, X_L, X_station)
            norm_dm = np.linalg.norm(dm, axis=-1)
            bound_ok &= bool(np.all(norm_dm <= bound * (1 + 1e-12) + 1e-300))
            worst_ratio = max(worst_ratio, float((norm_dm / np.maximum(bound, 1e-300)).max()))
            # the couple left over when f acts at X_L, then the minimum-norm relocation of f that
            # carries its perpendicular part (eq:minimum_norm_point, eq:point_moment_projection)
            c_res = at.residual_couple(m, f, X_L, O)
            r, c_par = at.minimum_norm_point(f, c_res)
            back = np.cross(r, f) + c_par
            resid = max(resid, float(np.abs(back - c_res).max() / np.abs(c_res).max()))
            resid = max(
                resid, float(np.abs(np.einsum("...i,...i->...", r, f)).max() / (np.abs(r).max() * np.abs(f).max()))
            )
            n += f.shape[0] * f.shape[1]
    return {
        "station_bound_holds": bool(bound_ok),
        "station_bound_worst_ratio": worst_ratio,
        "min_norm_point_residual": resid,
        "panels": n,
        "cases": n,
    }
