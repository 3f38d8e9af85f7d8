"""pinflex.attachment: surface from beam sections, derivatives, duality, sites (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest

from pinflex import attachment as at
from pinflex import lie
from pinflex import reduction as rd
from pinflex.planform import Planform
from pinflex.verify.attachment import (
    AttachmentStudyOptions,
    configurations,
    random_points,
    random_state,
    run_attachment_study,
    sliding,
)

H = 1e-6


@pytest.fixture(scope="module")
def configs():
    return configurations()


@pytest.mark.parametrize("name", ["straight", "swept", "twisted", "curved"])
def test_reference_identity_and_current_surface(configs, name):
    att = configs[name]
    rng = np.random.default_rng(1)
    patch, u, v = random_points(att, rng, 200, margin=0.0)
    ev = at.evaluate_surface(att, patch, u, v)
    np.testing.assert_allclose(ev.X, att.planform.surface(patch, u, v), atol=1e-13)
    X0u, X0v = att.planform.tangents(patch, u, v)
    np.testing.assert_allclose(ev.X_u, X0u, atol=1e-12)
    np.testing.assert_allclose(ev.X_v, X0v, atol=1e-12)
    # eq:current_surface by hand for a rigid motion of the whole component: X -> B X
    x, B, _ = random_state(att, rng)
    evB = at.evaluate_surface(att, patch, u, v, None, B)
    np.testing.assert_allclose(evB.X, ev.X @ B[:3, :3].T + B[:3, 3], atol=1e-13)
    # a rigid rotation of every node about the root carries the surface with it
    G = lie.exp(np.array([0.0, 0.0, 0.0, 0.2, -0.1, 0.3]))
    poses = G @ att.beam.reference_poses
    xr = lie.log(lie.inverse(att.beam.reference_poses) @ poses)
    np.testing.assert_allclose(at.evaluate_surface(att, patch, u, v, xr).X, ev.X @ G[:3, :3].T, atol=1e-12)


@pytest.mark.parametrize("name", ["straight", "swept", "twisted", "curved"])
@pytest.mark.parametrize("slide", [False, True])
def test_tangents_velocity_jacobians_and_normal_against_central_differences(configs, name, slide):
    att = sliding(configs[name]) if slide else configs[name]
    rng = np.random.default_rng(2)
    patch, u, v = random_points(att, rng, 60)
    x, B, a = random_state(att, rng)
    a = a if slide else 0.0
    ev = at.evaluate_surface(att, patch, u, v, x, B, a, jacobians=True)

    def X(du=0.0, dv=0.0, t=0.0, xd=0.0, VB=None, ad=0.0):
        VB = np.zeros(6) if VB is None else VB
        return at.evaluate_surface(att, patch, u + du, v + dv, x + t * xd, B @ lie.exp(t * VB), a + t * ad)

    rel = lambda fd, an: np.abs(fd - an).max() / np.abs(an).max()  # noqa: E731
    assert rel((X(du=H).X - X(du=-H).X) / (2 * H), ev.X_u) < 1e-7
    assert rel((X(dv=H).X - X(dv=-H).X) / (2 * H), ev.X_v) < 1e-7
    xd = rng.standard_normal((att.beam.n_nodes, 6))
    xd[0] = 0.0
    VB, ad = rng.standard_normal(6), (0.8 if slide else 0.0)
    p, m = X(t=H, xd=xd, VB=VB, ad=ad), X(t=-H, xd=xd, VB=VB, ad=ad)
    fd = (p.X - m.X) / (2 * H)
    vel = at.surface_velocity(att, patch, u, v, x, xd, B, VB, a, ad)
    assert rel(fd, vel) < 1e-7
    Jx = at.dense_elastic_jacobian(ev, att.beam.n_nodes)
    jac = np.einsum("nij,j->ni", ev.J_B, VB) + np.einsum("nij,j->ni", Jx, xd.ravel()) + ev.J_alpha * ad
    assert rel(fd, jac) < 1e-7
    # normal variation (eq:normal_variation) over root and elastic motions
    p, m = X(t=H, xd=xd, VB=VB), X(t=-H, xd=xd, VB=VB)
    Jn = at.dense_elastic_jacobian(ev, att.beam.n_nodes, "dn_x")
    dn = np.einsum("nij,j->ni", ev.dn_B, VB) + np.einsum("nij,j->ni", Jn, xd.ravel())
    assert rel((p.normal - m.normal) / (2 * H), dn) < 1e-6
    dA = at.dense_elastic_jacobian(ev, att.beam.n_nodes, "darea_x") @ xd.ravel()
    assert rel((p.area_density - m.area_density) / (2 * H), dA) < 1e-6
    if slide:
        fa = (X(t=H, ad=1.0).X - X(t=-H, ad=1.0).X) / (2 * H)
        assert rel(fa, ev.J_alpha) < 1e-6 and np.abs(ev.J_alpha).max() > 1e-3


def test_geometry_of_the_frame_fields(configs):
    att = configs["twisted"]
    rng = np.random.default_rng(3)
    patch, u, v = random_points(att, rng, 100)
    x, B, _ = random_state(att, rng)
    ev = at.evaluate_surface(att, patch, u, v, x, B)
    a = np.stack([ev.X_u, ev.X_v], axis=1)
    np.testing.assert_allclose(
        np.einsum("nai,nbi->nab", ev.dual, a), np.broadcast_to(np.eye(2), (100, 2, 2)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.norm(ev.normal, axis=1), 1.0, atol=1e-14)
    assert np.abs(np.einsum("ni,ni->n", ev.normal, ev.X_u)).max() < 1e-13
    # the chain rule (eq:surface_chain_rule) from X_s, X_upsilon and the chart
    _, _, D, _ = att.chart.evaluate(patch, u, v)
    np.testing.assert_allclose(ev.X_u, ev.X_s * D[:, 0, 0, None] + ev.X_upsilon * D[:, 1, 0, None], atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(ev.metric), ev.area_density**2, rtol=1e-12)


def test_area_of_a_flat_rectangular_wing_and_constant_pressure_resultant(configs):
    att = configs["straight"]  # span 2 m, chord 0.4 m
    area, force = 0.0, np.zeros(3)
    for j in range(att.n_patches):
        sites = at.panel_sites(att, j)
        f, m = at.panel_resultants(att, sites, lambda X, n: -1000.0 * n, np.zeros(3))
        ev = at.evaluate_surface(att, j, sites.pressure[0].ravel(), sites.pressure[1].ravel())
        area += float((ev.area_density * sites.pressure_weights.ravel()).sum())
        force += f.sum(axis=(0, 1))
    assert area == pytest.approx(0.8, rel=1e-13)
    np.testing.assert_allclose(force, [0.0, 0.0, -800.0], atol=1e-10)


def test_duality_of_velocity_map_and_force_pullback(configs):
    for att in (configs["curved"], sliding(configs["swept"])):
        rng = np.random.default_rng(4)
        patch, u, v = random_points(att, rng, 300)
        x, B, a = random_state(att, rng)
        xd = rng.standard_normal((att.beam.n_nodes, 6))
        VB, ad = rng.standard_normal(6), 0.6
        f = rng.standard_normal((300, 3))
        vel = at.surface_velocity(att, patch, u, v, x, xd, B, VB, a, ad)
        Q = at.pullback_point_forces(att, patch, u, v, f, x, B, a)
        lhs = np.sum(f * vel)
        rhs = Q.root @ VB + np.sum(Q.nodal * xd) + Q.alpha * ad
        assert abs(lhs - rhs) < 1e-12 * np.sum(np.linalg.norm(f, axis=1) * np.linalg.norm(vel, axis=1))
        # the pullback is J^T f with the Jacobians of evaluate_surface (eq:force_pullback)
        ev = at.evaluate_surface(att, patch, u, v, x, B, a, jacobians=True)
        np.testing.assert_allclose(Q.root, np.einsum("nij,ni->j", ev.J_B, f), rtol=1e-12, atol=1e-12)
        Jx = at.dense_elastic_jacobian(ev, att.beam.n_nodes)
        np.testing.assert_allclose(Q.nodal.ravel(), np.einsum("nij,ni->j", Jx, f), rtol=1e-11, atol=1e-11)


def test_root_jacobian_against_pinocchio(configs):
    # independent reference for the rigid part: the velocity of a body point in Pinocchio
    import pinocchio as pin

    att = configs["swept"]
    rng = np.random.default_rng(5)
    patch, u, v = random_points(att, rng, 20)
    x, B, _ = random_state(att, rng)
    ev = at.evaluate_surface(att, patch, u, v, x, B, jacobians=True)
    V = rng.standard_normal(6)
    Xc = (ev.X - B[:3, 3]) @ B[:3, :3]
    for k in range(20):
        point = pin.SE3(np.eye(3), Xc[k])
        local = point.actInv(pin.Motion(V))  # the body twist seen at the point
        np.testing.assert_allclose(ev.J_B[k] @ V, B[:3, :3] @ local.linear, rtol=1e-12, atol=1e-12)


def test_reduced_point_jacobian_follows_the_manifold(configs):
    att = configs["straight"]
    bases = rd.reduction_bases(att.beam, 2, 4, thickness_bending=False)
    route = rd.reduced_route(att.beam, None, bases, 1)
    rng = np.random.default_rng(6)
    patch, u, v = random_points(att, rng, 30)
    q = 0.02 * rng.standard_normal(2)
    xq = lambda q: np.concatenate([np.zeros(6), route.chart(q)]).reshape(-1, 6)  # noqa: E731
    ev = at.evaluate_surface(att, patch, u, v, xq(q), jacobians=True)
    J = at.reduced_point_jacobian(ev, route, q)
    dq = rng.standard_normal(2)
    fd = (
        at.evaluate_surface(att, patch, u, v, xq(q + H * dq)).X
        - at.evaluate_surface(att, patch, u, v, xq(q - H * dq)).X
    ) / (2 * H)
    np.testing.assert_allclose(J @ dq, fd, rtol=1e-7, atol=1e-9 * np.abs(fd).max())


def test_orientation_follows_the_declared_parameterization(configs):
    data = run_attachment_study(AttachmentStudyOptions(cases=8))
    assert data["normal_orientation_ok"]
    neg = data["orientation"]["station chart"]
    assert neg["det_sign"] == -1 and neg["normal_z_min"] > 0.999 and neg["Xs_x_Xupsilon_z_max"] < -0.999


def test_study_contract(configs):
    data = run_attachment_study(AttachmentStudyOptions(cases=26))
    assert data["n_random_cases"] >= 200
    assert data["reference_identity_max_error"] < 1e-13
    assert data["duality_max_rel_error"] < 1e-12
    assert data["jacobian_fd_max_rel_error"] < 1e-6
    assert data["station_bound_holds"] and data["min_norm_point_residual"] < 1e-12


def test_site_error_forms():
    rng = np.random.default_rng(7)
    f, m = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    r, c = at.minimum_norm_point(f, m)
    np.testing.assert_allclose(np.cross(r, f) + c, m, atol=1e-14)
    np.testing.assert_allclose(np.einsum("ni,ni->n", r, f), 0.0, atol=1e-14)
    np.testing.assert_allclose(np.cross(c, f), 0.0, atol=1e-14)  # the parallel couple
    r0, c0 = at.minimum_norm_point(np.zeros(3), m[0])
    assert not r0.any() and np.array_equal(c0, m[0])  # f = 0: a pure couple
    # any other point that reproduces the perpendicular moment is farther away
    other = r + 0.3 * f
    np.testing.assert_allclose(np.cross(other, f), np.cross(r, f), atol=1e-14)
    assert np.all(np.linalg.norm(other, axis=1) > np.linalg.norm(r, axis=1))
    XL, Xs = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    dm, bound = at.station_moment_change(f, XL, Xs)
    assert np.all(np.linalg.norm(dm, axis=1) <= bound * (1 + 1e-15))
    perp = np.cross(f, rng.standard_normal((50, 3)))
    dm2, b2 = at.station_moment_change(f, Xs + perp, Xs)
    np.testing.assert_allclose(np.linalg.norm(dm2, axis=1), b2, rtol=1e-12)  # attained for r perpendicular to f
    O = rng.standard_normal(3)
    np.testing.assert_allclose(at.residual_couple(np.cross(XL - O, f), f, XL, O), 0.0, atol=1e-14)
    n, v1, v2 = rng.standard_normal((3, 50, 3))
    np.testing.assert_allclose(at.rhs_proxy_defect(n, v1, v2), np.einsum("ni,ni->n", n, v1 - v2))


def test_section_wrench_is_the_explicit_work():
    # eq:explicit_work: f . dX_L + c_L . dphi = w_S . (section body variation)
    rng = np.random.default_rng(8)
    G = lie.exp(rng.standard_normal(6))
    XL, f, cL, eta = rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(6)
    w = at.section_wrench(G, XL, f, cL)
    R, XS = G[:3, :3], G[:3, 3]
    dxS, dphi = R @ eta[:3], R @ eta[3:]
    dXL = dxS + np.cross(dphi, XL - XS)
    assert f @ dXL + cL @ dphi == pytest.approx(w @ eta, rel=1e-13)


def test_folded_and_degenerate_charts_are_clear_errors(configs):
    att = configs["straight"]
    S, W = np.array(att.chart.s), np.array(att.chart.upsilon)
    folded = S.copy()
    folded[1, 1, 1] = folded[1, 1, 0] - 0.5  # trailing-edge tip corner behind the root: det changes sign
    with pytest.raises(at.AttachmentError, match=r"surface 'straight', patch 1, cell \(\d+, \d+\): folded"):
        at.attach(att.planform, att.beam, chart=at.BilinearChart(folded, W), panels=att.panels)
    flat = S.copy()
    flat[0, :, 1] = flat[0, :, 0]  # s constant across patch 0
    with pytest.raises(at.AttachmentError, match=r"patch 0, cell \(0, 0\): degenerate"):
        at.attach(att.planform, att.beam, chart=at.BilinearChart(flat, W), panels=att.panels)
    with pytest.raises(
        at.AttachmentError, match=r"patch 0, node \(0, 0\): s = 3 m outside the beam 'straight_beam' \[0, 2\] m"
    ):
        at.attach(att.planform, att.beam, chart=at.BilinearChart(S + (5.0 - S.max()), W), panels=att.panels)
    with pytest.raises(at.AttachmentError, match="patch 7"):
        at.evaluate_surface(att, 7, 0.5, 0.5)
    x = np.zeros((att.beam.n_nodes, 6))
    x[3, 4] = np.nan
    with pytest.raises(at.AttachmentError, match=r"x\[3\] is not finite"):
        at.evaluate_surface(att, 0, 0.5, 0.5, x)
    with pytest.raises(at.AttachmentError, match="2 patches"):
        at.attach(Planform("one", y=(0.0, 1.0), chord=(0.3, 0.3)), att.beam, chart=att.chart)


def test_batched_equals_per_point(configs):
    att = configs["twisted"]
    rng = np.random.default_rng(9)
    patch, u, v = random_points(att, rng, 40)
    x, B, _ = random_state(att, rng)
    ev = at.evaluate_surface(att, patch, u, v, x, B, jacobians=True)
    for k in range(0, 40, 7):
        one = at.evaluate_surface(att, patch[k], u[k], v[k], x, B, jacobians=True)
        np.testing.assert_allclose(one.X[0], ev.X[k], atol=1e-15)
        np.testing.assert_allclose(one.dn_x[0], ev.dn_x[k], atol=1e-13 * np.abs(ev.dn_x).max())


def test_points_sharing_a_section_evaluate_it_once_with_the_same_result(monkeypatch):
    # a lattice's chordwise lines share their beam section: the section maps run once per section
    from pathlib import Path

    from pinflex import io
    from pinflex.aero import lattice as la

    spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing_level.urdf")
    att, _ = spec.surfaces["wing2"]
    lat = la.build_lattice([att])
    sites = (lat.nodes, lat.operator, lat.pressure)
    patch, u, v = (np.concatenate([getattr(s, k) for s in sites]) for k in ("patch", "u", "v"))
    rng = np.random.default_rng(4)
    x, B, _ = random_state(att, rng)
    xd = rng.standard_normal(x.shape)
    ev = at.evaluate_surface(att, patch, u, v, x, B)
    Xd = at.surface_velocity(att, patch, u, v, x, xd, B, np.arange(6.0), evaluation=ev)
    first, inverse = at._distinct_sections(ev.element, ev.lam)
    assert len(patch) == 83 and len(first) == 13  # 7 node lines, 6 strips of operator and pressure sites
    assert np.all(np.abs(ev.lam[first][inverse] - ev.lam) < 1e-12) and np.all(ev.element[first][inverse] == ev.element)
    # every point on its own section: the same fields to round-off
    monkeypatch.setattr(at, "_distinct_sections", lambda e, lam: (np.arange(len(e)), np.arange(len(e))))
    att_fresh = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing_level.urdf").surfaces[
        "wing2"
    ][0]
    own = at.evaluate_surface(att_fresh, patch, u, v, x, B)
    for name in ("X", "normal", "X_u", "X_v", "section_jacobian", "section_pose"):
        a_, b_ = getattr(ev, name), getattr(own, name)
        np.testing.assert_allclose(a_, b_, atol=1e-13 * max(1.0, np.abs(b_).max()), err_msg=name)
    Xd_own = at.surface_velocity(att_fresh, patch, u, v, x, xd, B, np.arange(6.0), evaluation=own)
    np.testing.assert_allclose(Xd, Xd_own, atol=1e-12 * np.abs(Xd_own).max())


def test_point_set_over_several_surfaces_equals_each_surface_alone():
    # the lattice's one batch over all surfaces: evaluation, velocities and force pullback per surface
    from pathlib import Path

    from pinflex import io

    spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing_level.urdf")
    atts = [att for att, _ in spec.surfaces.values()]
    rng = np.random.default_rng(11)
    pts = [random_points(att, rng, 15 + 5 * i) for i, att in enumerate(atts)]
    states = [random_state(att, rng)[:2] for att in atts]
    xds = [rng.standard_normal((att.beam.n_nodes, 6)) for att in atts]
    VBs = [rng.standard_normal(6) for _ in atts]
    ps = at.point_set(atts, *zip(*pts))
    assert list(ps.bounds) == [0, 15, 35, 60]
    ev = at.evaluate_points(ps, [s_[0] for s_ in states], [s_[1] for s_ in states], jacobians=True)
    V = at.point_velocities(ps, ev, xds, VBs)
    f = rng.standard_normal((ps.n_points, 3))
    Q = at.pullback_point_set(ps, ev, f)
    for i, (att, (patch, u, v), (x, B)) in enumerate(zip(atts, pts, states)):
        part = slice(ps.bounds[i], ps.bounds[i + 1])
        one = at.evaluate_surface(att, patch, u, v, x, B, jacobians=True)
        for name in ("X", "normal", "dual", "section_pose", "J_x", "J_B", "dn_x"):
            np.testing.assert_allclose(getattr(ev, name)[part], getattr(one, name), atol=1e-13, err_msg=name)
        np.testing.assert_allclose(V[part], at.surface_velocity(att, patch, u, v, x, xds[i], B, VBs[i]), atol=1e-12)
        q1 = at.pullback_point_forces(att, patch, u, v, f[part], x, B)
        np.testing.assert_allclose(Q[i].root, q1.root, atol=1e-12)
        np.testing.assert_allclose(Q[i].nodal, q1.nodal, atol=1e-12)
        # duality on each surface: sum f . X_dot = Q_B . V_B + Q_x . x_dot
        assert np.sum(f[part] * V[part]) == pytest.approx(Q[i].root @ VBs[i] + np.sum(Q[i].nodal * xds[i]), rel=1e-12)
    with pytest.raises(at.AttachmentError, match="nodal rates"):
        at.point_velocities(ps, ev, xds[:2] + [np.zeros((2, 6))], VBs)
