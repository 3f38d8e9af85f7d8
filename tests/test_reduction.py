"""pinflex.reduction: bases, homological equations, closure, potential consistency (issue 4, part 1)."""

from __future__ import annotations

import numpy as np
import pytest

from pinflex import beam, lie
from pinflex import reduction as rd
from pinflex.poly import Poly, basis
from pinflex.verify.beam import table1_section
from pinflex.verify.manifold import exact_condensation


@pytest.fixture(scope="module")
def fixture():
    model = beam.straight_beam("table1", 1.0, 8, table1_section())
    bases = rd.reduction_bases(model, 3, 10)
    return model, bases, rd.static_manifold(model, bases, degree=3)


def test_bases_decouple_and_retain_the_bending_modes(fixture):
    model, bases, _ = fixture
    K = bases.K
    assert np.abs(bases.psi.T @ K @ bases.phi).max() < 1e-10 * np.abs(K).max()
    np.testing.assert_allclose(bases.phi.T @ bases.M @ bases.phi, np.eye(3), atol=1e-10)
    f = beam.linear_modes(model, n_modes=8).frequencies_hz
    assert set(np.round(bases.frequencies_hz, 6)) <= set(np.round(f, 6))
    assert np.linalg.eigvalsh(bases.K_yy).min() > 0


@pytest.mark.parametrize("kind", list(rd.CondensedBasisKind))
def test_every_condensed_basis_kind_builds(fixture, kind):
    model, _, _ = fixture
    b = rd.reduction_bases(model, 2, 6, kind)
    assert np.abs(b.psi.T @ b.K @ b.phi).max() < 1e-10 * np.abs(b.K).max()
    if kind is rd.CondensedBasisKind.COMPLEMENT:
        assert b.psi.shape[1] == b.K.shape[0] - 2


def test_reduced_potential_matches_the_full_energy(fixture):
    # the polynomial pullback of the element cards is the Taylor polynomial of the exact energy
    model, bases, _ = fixture
    b = basis(3, 6)
    x = Poly.linear(b, bases.phi)
    U = rd.reduced_potential(model, x, 6)
    qbar = np.array([1.0, -0.5, 0.3])
    qbar /= np.abs(bases.phi @ qbar).max()
    hs = np.array([0.04, 0.02, 0.01])
    err = []
    for h in hs:
        xk = np.concatenate([np.zeros(6), bases.phi @ (h * qbar)]).reshape(-1, 6)
        exact = beam.strain_energy(model, beam.poses_from_coordinates(model, xk))
        err.append(abs(U(h * qbar) - exact) / exact)
    assert max(err) < 1e-3
    assert np.polyfit(np.log(hs), np.log(err), 1)[0] > 3.5  # relative error O(h^5) at least


def test_homological_closure_and_potential_consistency(fixture):
    model, _, manifold = fixture
    c2, c3 = manifold.closures
    assert c2 < 1e-12 and c3 < 1e-12
    assert all(d > 0 for d in manifold.denominators)
    assert rd.potential_consistency(model, manifold) < 1e-10
    for n, t in enumerate(manifold.terms, start=2):
        assert t.degree_range() == (n, n)


def test_manifold_against_exact_static_condensation(fixture):
    model, bases, manifold = fixture
    qbar = np.array([1.0, 0.4, -0.2])
    qbar /= np.abs(bases.phi @ qbar).max()
    amps = np.array([0.005, 0.0025, 0.00125])  # inside the radius where the series is asymptotic
    e2, e3 = [], []
    for a in amps:
        q = a * qbar
        y = exact_condensation(model, bases, q, manifold.h()(q))
        e2.append(np.linalg.norm(manifold.h(2)(q) - y))
        e3.append(np.linalg.norm(manifold.h(3)(q) - y))
    assert np.polyfit(np.log(amps), np.log(e2), 1)[0] > 2.7  # H2 misses h3: O(q^3)
    assert np.polyfit(np.log(amps), np.log(e3), 1)[0] > 3.8  # H2+H3: O(q^4) or better
    assert e3[-1] < 0.1 * e2[-1]


def test_complete_modal_derivative_basis_is_exact_condensation_through_degree_3(fixture):
    # Psi h_n = -P K^-1 [g]_n lies in the span of the n-th order modal derivatives: with all
    # 6 + 10 of them (three retained modes) H2+H3 equals condensation on the whole complement;
    # cutting one third-order direction leaves h_3 a Galerkin projection.
    model, _, _ = fixture
    exact = rd.static_manifold(model, rd.reduction_bases(model, 3, kind=rd.CondensedBasisKind.COMPLEMENT), 3)
    full = rd.reduction_bases(model, 3)
    assert full.psi.shape[1] == 16
    cut = rd.static_manifold(model, rd.reduction_bases(model, 3, 15), 3)
    md = rd.static_manifold(model, full, 3)
    for n, tol in ((2, 1e-12), (3, 1e-8)):
        ref = exact.x(n).homogeneous(n).coeffs
        assert np.abs(md.x(n).homogeneous(n).coeffs - ref).max() < tol * np.abs(ref).max()
    ref3 = exact.x(3).homogeneous(3).coeffs
    assert np.abs(cut.x(3).homogeneous(3).coeffs - ref3).max() > 1e-3 * np.abs(ref3).max()
    np.testing.assert_allclose(
        cut.x(2).homogeneous(2).coeffs, exact.x(2).homogeneous(2).coeffs, atol=1e-12 * np.abs(exact.x(2).coeffs).max()
    )


def test_coupled_bases_are_refused_or_keep_h1(fixture):
    # a condensed basis that is not K-orthogonal to Phi: the next modes mixed with the retained ones
    model, bases, _ = fixture
    psi = bases.psi[:, :8] + 0.3 * bases.phi[:, [0, 1, 2, 0, 1, 2, 0, 1]]
    coupled = rd.bases_from_matrices(model, bases.phi, psi)
    assert coupled.coupling > 1e-5 and coupled.kind is None
    with pytest.raises(rd.ReductionError, match="failed decoupling.*retain_h1"):
        rd.static_manifold(model, coupled, 3)
    man = rd.static_manifold(model, coupled, 3, retain_h1=True)
    H1 = man.linear.jacobian()(np.zeros(3))
    assert np.abs(psi.T @ coupled.K @ (coupled.phi + psi @ H1)).max() < 1e-10 * np.abs(coupled.K).max()
    assert max(man.closures) < 1e-12
    qbar = np.array([1.0, 0.4, -0.2]) / np.abs(bases.phi @ np.array([1.0, 0.4, -0.2])).max()
    amps = np.array([0.004, 0.002, 0.001])
    e3 = []
    for a in amps:
        y = exact_condensation(model, coupled, a * qbar, man.h()(a * qbar))
        e3.append(np.linalg.norm(man.h()(a * qbar) - y) / np.linalg.norm(y))
    assert np.polyfit(np.log(amps), np.log(e3), 1)[0] > 2.8  # relative O(q^3) after h1, h2, h3
    assert rd.reduced_route(model, man, coupled, 1).chart.degree_range() == (1, 1)


def test_user_bases_are_validated(fixture):
    model, bases, _ = fixture
    with pytest.raises(rd.ReductionError, match=r"psi must have shape \(48"):
        rd.bases_from_matrices(model, bases.phi, bases.psi[:-1])
    with pytest.raises(rd.ReductionError, match="dependent"):
        rd.bases_from_matrices(model, bases.phi, np.column_stack([bases.psi[:, :2], bases.phi[:, 0]]))
    with pytest.raises(rd.ReductionError, match="non-finite"):
        rd.bases_from_matrices(model, bases.phi * np.nan, bases.psi)


def test_singular_condensed_stiffness_is_a_clear_error(fixture):
    model, _, _ = fixture
    with pytest.raises(rd.ReductionError, match="no retained mode"):
        rd.reduction_bases(model, [], 4)
    with pytest.raises(rd.ReductionError, match="degree"):
        rd.static_manifold(model, rd.reduction_bases(model, 2, 4), degree=5)


@pytest.mark.parametrize("upto", [1, 2, 3])
def test_reduced_mass_is_the_tangent_pullback_of_the_kinetic_energy(fixture, upto):
    # T(X(q), J_h q_dot) computed from the full beam equals 1/2 q_dot^T M_r q_dot with M_r = J_h^T M J_h
    model, bases, manifold = fixture
    route = rd.reduced_route(model, manifold, bases, upto)
    q = np.array([0.02, -0.01, 0.005]) / np.abs(bases.phi).max()
    qdot = np.array([0.3, 0.1, -0.2]) / np.abs(bases.phi).max()
    Mr = route.mass(q)
    # independent: nodal body twists by differentiating the poses along the path q + t qdot
    eps = 1e-6
    Gp, Gm, G0 = route.poses(q + eps * qdot), route.poses(q - eps * qdot), route.poses(q)
    V = (lie.log(lie.inverse(G0) @ Gp) - lie.log(lie.inverse(G0) @ Gm)) / (2 * eps)
    T_full = beam.kinetic_energy(model, G0, V)
    assert 0.5 * qdot @ Mr @ qdot == pytest.approx(T_full, rel=1e-8)
    np.testing.assert_allclose(Mr, Mr.T, atol=1e-12 * np.abs(Mr).max())
    if upto == 1:
        np.testing.assert_allclose(route.mass(np.zeros(3)), np.eye(3), atol=1e-10)  # mass-normalized modes


def test_reduced_generalized_force_is_the_virtual_work(fixture):
    model, bases, manifold = fixture
    route = rd.reduced_route(model, manifold, bases, 3)
    loads = [beam.NodalLoad(model.n_nodes - 1, force=(0.0, 0.0, 3.0))]
    q = np.array([0.01, 0.004, -0.002]) / np.abs(bases.phi).max()
    tip = lambda q: route.poses(q)[-1, :3, 3]  # noqa: E731
    eps = 1e-7
    fd = np.array([(tip(q + eps * e) - tip(q - eps * e)) / (2 * eps) for e in np.eye(3)]) @ np.array([0.0, 0.0, 3.0])
    np.testing.assert_allclose(route.generalized_force(q, loads), fd, rtol=1e-6)
    # the manifold correction matters: the H2+H3 and linear tangents differ away from q = 0
    lin = rd.reduced_route(model, manifold, bases, 1)
    assert np.abs(route.tangent(q) - lin.tangent(q)).max() > 1e-6 * np.abs(lin.tangent(q)).max()


@pytest.fixture(scope="module")
def routes(fixture):
    model, bases, manifold = fixture
    out = {}
    for upto in (1, 2, 3):
        r = rd.reduced_route(model, manifold, bases, upto)
        out[r.name] = (r, rd.reduced_mass_polynomial(r))
    return out


def test_polynomial_reduced_mass_is_the_taylor_polynomial_of_M_r(fixture, routes):
    _, bases, _ = fixture
    route, Mp = routes["H2+H3"]
    qbar = np.array([1.0, 0.5, -0.3])
    qbar /= np.abs(bases.phi @ qbar).max()
    errs = [np.abs(Mp(a * qbar) - route.mass(a * qbar)).max() for a in (0.04, 0.02, 0.01)]
    assert errs[-1] < 1e-12
    assert errs[0] / errs[1] > 25  # O(q^5) or better: complete through degree 4
    np.testing.assert_allclose(Mp(np.zeros(3)), np.eye(3), atol=1e-12)
    # another kinetic map on the same chart: the linear tangent Phi without the manifold correction
    lin_kin = rd.ReducedRoute(route.model, route.chart, routes["linear"][0].tangent, route.potential, "lin-kin")
    Ml = rd.reduced_mass_polynomial(lin_kin)
    q = 0.02 * qbar
    assert np.abs(Ml(q) - lin_kin.mass(q)).max() < 1e-9 * np.abs(Ml(q)).max()
    assert np.abs(Ml(q) - Mp(q)).max() > 1e-4 * np.abs(Mp(q)).max()


@pytest.mark.parametrize("name", ["linear", "H2", "H2+H3"])
def test_reduced_free_vibration_conserves_energy(fixture, routes, name):
    _, bases, _ = fixture
    route, Mp = routes[name]
    q0 = np.array([0.1, 0.0, 0.0]) / np.abs(bases.phi[:, 0]).max()  # about 0.1 L of tip deflection
    T1 = 1.0 / bases.frequencies_hz[0]
    res = rd.simulate_reduced(route, lambda t: [], T1 / 100, 10 * T1, mass=Mp, q0=q0)
    E = res.kinetic + res.potential
    assert res.kinetic.max() > 0.5 * E[0]
    assert np.abs(E - E[0]).max() < 1e-4 * E[0]


def test_small_amplitude_linear_route_vibrates_at_the_first_mode(fixture, routes):
    _, bases, _ = fixture
    route, Mp = routes["linear"]
    f1 = bases.frequencies_hz[0]
    res = rd.simulate_reduced(route, lambda t: [], 1.0 / (400 * f1), 1.05 / f1, mass=Mp, q0=np.array([1e-6, 0.0, 0.0]))
    i = int(np.argmax(res.q[300:, 0])) + 300
    a, b, _ = np.polyfit(res.t[i - 2 : i + 3], res.q[i - 2 : i + 3, 0], 2)
    assert -b / (2 * a) == pytest.approx(1.0 / f1, rel=5e-5)


def test_reduced_forced_response_tracks_the_full_model_and_balances_work(fixture, routes):
    model, bases, _ = fixture
    route, Mp = routes["H2+H3"]
    n = model.n_nodes - 1
    F = lambda t: [beam.NodalLoad(n, force=(0.0, 0.0, 0.5 * np.sin(2 * np.pi * 3.0 * t)))]  # noqa: E731
    red = rd.simulate_reduced(route, F, 1e-3, 0.3, mass=Mp)
    E = red.kinetic + red.potential
    np.testing.assert_allclose(E - E[0], red.external_work, atol=1e-10 * np.abs(red.external_work).max())
    full = beam.simulate_dynamics(model, F, beam.DynamicOptions(dt=1e-3, t_end=0.3))
    w_red = route.node_position(n)(red.q)[:, 2]  # tip position, the quantity the full model reports
    w_full = full.poses[:, -1, 2, 3]
    assert np.linalg.norm(w_red - w_full) / np.linalg.norm(w_full) < 2e-3  # 3 modes, small load (measured 6e-4)


def test_polynomial_node_position_is_the_pose_translation(fixture, routes):
    model, bases, _ = fixture
    route, _ = routes["H2+H3"]
    X = route.node_position(model.n_nodes - 1)
    qbar = np.array([1.0, -0.4, 0.2]) / np.abs(bases.phi).max()
    errs = [np.abs(X(a * qbar) - route.poses(a * qbar)[-1, :3, 3]).max() for a in (0.02, 0.01)]
    assert errs[1] < 1e-10 and errs[0] / errs[1] > 60  # O(q^7): the chart is truncated at degree 6
    with pytest.raises(rd.ReductionError, match="not a free node"):
        route.node_position(0)


def test_element_cards_are_built_once_per_reference_and_read_only(fixture):
    # the route's pullbacks share one card per distinct d0 in the process; a card equals a fresh build
    from pinflex import element as el

    model = fixture[0]
    other = beam.straight_beam("table1 again", 1.0, 8, table1_section())
    cards, again = rd._cards(model), rd._cards(other)
    assert all(c is cards[0] for c in cards + again)  # a straight beam: one reference d0
    fresh = el.build_card(model.d0[0], rd.CARD_DEGREE)
    np.testing.assert_array_equal(cards[0].delta_d.coeffs, fresh.delta_d.coeffs)
    np.testing.assert_array_equal(cards[0].reversion.coeffs, fresh.reversion.coeffs)
    with pytest.raises(ValueError, match="read-only"):
        cards[0].delta_d.coeffs[0, 0] = 1.0


def test_torsion_modes_and_tip_statics_extend_the_retained_basis():
    # the folding wing's segment: 6 elements of 0.1 m, GJ = 39 N m^2, polar inertia rho (Iy + Iz)
    from pathlib import Path

    from pinflex import io

    spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf")
    model = spec.beams["spar1"].model
    assert spec.beams["spar1"].torsion == 1 and spec.beams["spar1"].statics is rd.TipStatics.TIP
    b = rd.reduction_bases(model, 2, 15, torsion=1, statics=rd.TipStatics.TIP)
    assert b.phi.shape[1] == 6 and b.coupling < 1e-10
    np.testing.assert_allclose(b.phi.T @ b.M @ b.phi, np.eye(6), atol=1e-10)  # M-orthonormal directions
    # the third direction is the first torsion mode of the clamped shaft: omega = (pi / 2L) sqrt(GJ / rho Ip)
    # (lumped-free closed form; the 6-element beam is within 1%)
    GJ, rhoIp = 26e9 * 1.5e-9, 2700 * (4.0e-9 + 2.0e-8)
    closed = np.pi / (2 * 0.6) * np.sqrt(GJ / rhoIp) / (2 * np.pi)
    assert b.frequencies_hz[2] == pytest.approx(closed, rel=1e-2)
    # the statics are in the span: the linear static response to any tip load in flap or torsion is
    # retained exactly (what the outboard segments' loads need)
    K = b.K
    for c in (2, 4, 3):
        e = np.zeros(K.shape[0])
        e[-6 + c] = 1.0
        x = np.linalg.solve(K, e)
        coef = np.linalg.lstsq(b.phi, x, rcond=None)[0]
        assert np.linalg.norm(b.phi @ coef - x) < 1e-9 * np.linalg.norm(x)
    # three bending modes alone carry only part of the tip-moment compliance
    three = rd.reduction_bases(model, 3, 6)
    e = np.zeros(K.shape[0])
    e[-6 + 4] = 1.0
    exact = e @ np.linalg.solve(K, e)
    modal = sum((three.phi[:, i] @ e) ** 2 / (three.phi[:, i] @ K @ three.phi[:, i]) for i in range(3))
    assert 0.8 < modal / exact < 0.95
    with pytest.raises(rd.ReductionError, match="torsion=99 modes asked"):
        rd.reduction_bases(model, 2, 6, torsion=99)


def test_a_chordwise_mode_is_the_first_in_plane_bending_mode():
    # the HALE wing's spar: 16 m cantilever, EI_chord 4e6 N m^2, 0.75 kg/m; the first chordwise mode of a
    # clamped Euler-Bernoulli beam is 1.8751^2 sqrt(EI / m L^4) = 31.6 rad/s (Patil, Hodges, Cesnik: 31.6)
    from pathlib import Path

    from pinflex import io

    spec = io.load_model(Path(__file__).resolve().parents[1] / "models" / "hale_wing.urdf")
    model = spec.beams["spar"].model
    b = rd.reduction_bases(model, 3, 21, torsion=2, chordwise=1)
    assert b.phi.shape[1] == 6
    closed = 1.8751**2 * np.sqrt(4e6 / (0.75 * 16.0**4))  # 31.72 rad/s; shear and 16 elements: 0.4% below
    assert 2 * np.pi * b.frequencies_hz[5] == pytest.approx(closed, rel=1e-2)
    assert 2 * np.pi * b.frequencies_hz[5] == pytest.approx(31.6, rel=2e-3)
    lag = np.abs(b.phi[:, 5].reshape(-1, 6)).max(axis=0)  # the in-plane translation dominates
    assert lag[1] > 10 * max(lag[2], lag[3])
    with pytest.raises(rd.ReductionError, match="chordwise=99 modes asked"):
        rd.reduction_bases(model, 3, 6, chordwise=99)


def test_a_band_retains_every_mode_of_its_frequencies_whatever_its_type():
    # the HALE wing's spar below 35 rad/s: flap 2.24 and 14.1 (Patil, Hodges, Cesnik: 2.24, 14.1), torsion
    # 31.0 and chordwise 31.6 rad/s (31.0, 31.6); the first flap mode's closed form 1.8751^2 sqrt(EI / m L^4)
    from pathlib import Path

    from pinflex import io

    path = Path(__file__).resolve().parents[1] / "models" / "hale_wing.urdf"
    text = path.read_text()
    declared = '<pinflex:reduction route="H2" retained="3" torsion="2" chordwise="1"/>'
    spec = io.loads_model(text.replace(declared, '<pinflex:reduction route="H2" band="0 35"/>'), str(path))
    beam_spec = spec.beams["spar"]
    assert beam_spec.band == (0.0, 35.0)
    modes = rd.band_modes(beam_spec.model, beam_spec.band)
    assert modes == [0, 1, 2, 3]
    b = rd.reduction_bases(beam_spec.model, modes, 10)
    omega = 2 * np.pi * b.frequencies_hz
    assert omega[0] == pytest.approx(1.8751**2 * np.sqrt(2e4 / (0.75 * 16.0**4)), rel=5e-3)
    assert omega == pytest.approx([2.24, 14.1, 31.0, 31.6], rel=5e-3)
    shapes = np.abs(b.phi.reshape(-1, 6, 4)).max(axis=0)  # (component, mode): flap, flap, twist, in-plane
    assert [int(np.argmax(shapes[1:4, k])) for k in range(4)] == [1, 1, 2, 0]
    for bad, why in (('band="0 35" retained="3"', "excludes retained"), ('band="100 101"', "no mode in the band"),
                     ('band="0 300"', "with its 14 modes is above the limit of 6"), ('band="5 1"', "0 <= LOW < HIGH")):  # fmt: skip
        with pytest.raises(io.ModelFileError, match=why):
            io.loads_model(text.replace(declared, f'<pinflex:reduction route="H2" {bad}/>'), str(path))


def test_chordwise_modes_enter_an_H2_route_linearly_outside_its_static_manifold():
    # the HALE spar (EI_chord / GJ = 400): its first chordwise mode, appended to the flap-torsion H2 route as a
    # coordinate of the chart's linear part alone (pinflex.reduction.with_linear_directions)
    from pathlib import Path

    from pinflex import io

    model = io.load_model(Path(__file__).resolve().parents[1] / "models" / "hale_wing.urdf").beams["spar"].model
    bases = rd.reduction_bases(model, 3, 15, torsion=2)
    plain = rd.reduced_route(model, rd.static_manifold(model, bases, degree=2), bases, 2)
    lag = rd.chordwise_modes(model)
    assert lag[0] == 3 and rd.chordwise_modes(model, [0, 1, 2]) == []  # 2.24, 14.1 flap, 31.1 twist, 31.6 in-plane
    D = rd.mode_shapes(model, lag[:1])
    route = rd.with_linear_directions(plain, D)
    assert route.chart.basis.nvars == 6 and route.name == "H2"
    rng = np.random.default_rng(7)
    q = rng.normal(size=5) * np.array([2.0, 0.3, 0.05, 0.05, 0.02])  # a bent wing: flap 2 (about 1.5 m of tip)
    # at r = 0 the chart, its tangent on q and the potential are the flap-torsion route's
    z0 = np.r_[q, 0.0]
    assert np.abs(route.chart(z0) - plain.chart(q)).max() < 1e-12 * np.abs(plain.chart(q)).max()
    assert np.abs(route.tangent(z0)[:, :5] - plain.tangent(q)).max() < 1e-12 * np.abs(plain.tangent(q)).max()
    assert route.potential(z0) == pytest.approx(plain.potential(q), rel=1e-12)
    # linear in r: the tangent's last column is the mode at every point
    for r in (0.3, -1.0):
        assert np.abs(route.tangent(np.r_[q, r])[:, 5] - D[:, 0]).max() < 1e-12
    # the in-plane mode's own stiffness: 1/2 omega^2 r^2 with the clamped beam's 31.6 rad/s
    U = route.potential
    assert 2.0 * U(np.r_[np.zeros(5), 1e-3]) / 1e-6 == pytest.approx(31.59**2, rel=1e-3)
    # the potential is the Taylor polynomial of degree 4 of the exact energy on the chart (relative error
    # O(h^3)), the in-plane coordinate included
    zbar = np.array([1.0, -0.5, 0.2, 0.3, -0.1, 0.4])
    zbar /= np.abs(route.chart(zbar)).max()
    hs = np.array([0.04, 0.02, 0.01])
    exact = [beam.strain_energy(model, route.poses(h * zbar)) for h in hs]
    err = [abs(U(h * zbar) - e) / e for h, e in zip(hs, exact)]
    assert max(err) < 1e-4 and np.polyfit(np.log(hs), np.log(err), 1)[0] > 2.8  # measured 3.0
    with pytest.raises(rd.ReductionError, match="linear directions of shape"):
        rd.with_linear_directions(plain, D[:-1])


def test_in_plane_tip_statics_enter_a_static_manifold_route_linearly_and_span_the_in_plane_tip_response():
    # a segment whose outboard neighbour is folded takes part of its torsion moment as an in-plane tip moment;
    # statics="tip+in-plane" appends the clamped beam's responses to a unit in-plane tip force and moment
    model = beam.straight_beam("table1", 1.0, 8, table1_section())
    st = rd.TipStatics.TIP_IN_PLANE
    assert st.components == (2, 4, 3, 1, 5) and st.out_of_plane is rd.TipStatics.TIP
    bases = rd.reduction_bases(model, 2, 10, torsion=1, statics=st.out_of_plane)
    route = rd.reduced_route(model, None, bases, 1)  # the chart's linear part is the manifold route's
    D = rd.in_plane_directions(model, [], st, bases.phi)
    assert D.shape == (bases.phi.shape[0], 2)
    assert (
        np.abs(np.column_stack([bases.phi, D]).T @ bases.M @ np.column_stack([bases.phi, D]) - np.eye(8)).max() < 1e-9
    )
    aug = rd.with_linear_directions(route, D)
    J0 = aug.tangent(np.zeros(8))
    for c in (1, 5, 2, 4, 3):  # every unit tip load's linear static response lies in the chart's linear part
        e = np.zeros(bases.K.shape[0])
        e[-6 + c] = 1.0
        u = np.linalg.solve(bases.K, e)
        fit = J0 @ np.linalg.lstsq(J0, u, rcond=None)[0]
        assert np.linalg.norm(fit - u) < 1e-9 * np.linalg.norm(u)
    # without them the in-plane tip moment's response is far outside it
    J1 = route.tangent(np.zeros(6))
    e = np.zeros(bases.K.shape[0])
    e[-1] = 1.0
    u = np.linalg.solve(bases.K, e)
    assert np.linalg.norm(J1 @ np.linalg.lstsq(J1, u, rcond=None)[0] - u) > 0.5 * np.linalg.norm(u)
