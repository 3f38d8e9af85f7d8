"""pinflex.element: exact d and sigma, their identities and tangent maps, and the anchored cards."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from conftest import central_difference, group_difference
from pinflex import element as el
from pinflex import lie
from pinflex.kernels import section
from pinflex.kernels.threads import PARALLEL_WORK
from pinflex.poly import Poly, basis, bilinear

D0_CASES = {
    "straight": np.array([0.25, 0.0, 0.0, 0.0, 0.0, 0.0]),
    "curved": np.array([0.25, 0.0, 0.0, 0.0, 0.0, 0.6]),
    "twisted_oblique": np.array([0.2, 0.03, -0.02, 0.3, -0.5, 0.7]),
}


@pytest.fixture(params=list(D0_CASES))
def d0(request):
    return D0_CASES[request.param]


# ---------------------------------------------------------------- exact relative log


def test_d0_from_reference_poses(rng, d0):
    Ga0 = lie.exp(rng.normal(size=6))
    Gb0 = Ga0 @ lie.exp(d0)
    np.testing.assert_allclose(el.reference_relative_log(Ga0, Gb0), d0, atol=1e-13)


def test_d_is_log_of_current_relative_pose(rng, d0):
    Ga0 = lie.exp(rng.normal(size=6))
    Gb0 = Ga0 @ lie.exp(d0)
    qa, qb = 0.1 * rng.normal(size=(2, 6))
    Ga, Gb = Ga0 @ lie.exp(qa), Gb0 @ lie.exp(qb)
    np.testing.assert_allclose(el.relative_log(d0, qa, qb), lie.log(lie.inverse(Ga) @ Gb), atol=1e-12)
    np.testing.assert_allclose(el.relative_log(d0, np.zeros(6), np.zeros(6)), d0, atol=1e-15)
    np.testing.assert_allclose(el.relative_log_increment(d0, qa, qb), el.relative_log(d0, qa, qb) - d0, atol=1e-15)


def test_rigid_motion_leaves_d_unchanged(rng, d0):
    # eq:adjoint_identity_d: q_b = A0 q_a (r = 0) is a rigid motion of the element
    qa = 0.3 * rng.normal(size=(10, 6))
    qb = el.endpoints_from_chart(d0, qa, np.zeros(6))
    np.testing.assert_allclose(el.relative_log(d0, qa, qb), np.broadcast_to(d0, (10, 6)), atol=1e-13)
    np.testing.assert_allclose(lie.exp(d0) @ lie.exp(-qb), lie.exp(-qa) @ lie.exp(d0), atol=1e-13)


def test_chart_round_trip_and_jacobian(rng, d0):
    qa, r = rng.normal(size=(2, 6))
    qb = el.endpoints_from_chart(d0, qa, r)
    np.testing.assert_allclose(el.chart_from_endpoints(d0, qa, qb), r, atol=1e-14)
    T = el.chart_jacobian(d0)
    fd = central_difference(lambda z: np.r_[z[:6], el.endpoints_from_chart(d0, z[:6], z[6:])], np.r_[qa, r])
    np.testing.assert_allclose(T, fd, atol=1e-9)


def test_relative_log_jacobians_against_finite_differences(rng, d0):
    qa, qb = 0.2 * rng.normal(size=(2, 6))
    Ja, Jb = el.relative_log_jacobians(d0, qa, qb)
    fd = central_difference(lambda q: el.relative_log(d0, q[:6], q[6:]), np.r_[qa, qb])
    np.testing.assert_allclose(np.concatenate([Ja, Jb], axis=-1), fd, atol=1e-8)


def test_relative_log_is_batched(rng, d0):
    qa, qb = 0.2 * rng.normal(size=(2, 3, 4, 6))
    d = el.relative_log(d0, qa, qb)
    Ja, _ = el.relative_log_jacobians(d0, qa, qb)
    assert d.shape == (3, 4, 6) and Ja.shape == (3, 4, 6, 6)
    np.testing.assert_allclose(d[1, 2], el.relative_log(d0, qa[1, 2], qb[1, 2]), atol=1e-15)


# ---------------------------------------------------------------- strain and potential


def test_average_section_stiffness():
    K0, K1 = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), np.diag([2.0, 1.0, 1.0, 1.0, 1.0, 0.5])

    def K(s):  # linear in s on [0, 2]
        t = np.asarray(s)[:, None, None] / 2.0
        return (1 - t) * K0 + t * K1

    np.testing.assert_allclose(el.average_section_stiffness(K, 0.0, 2.0), 0.5 * (K0 + K1), atol=1e-14)
    np.testing.assert_allclose(el.average_section_stiffness(K0, 0.0, 1.0), K0)
    # a non-polynomial field against adaptive quadrature
    Kc = lambda s: np.cos(np.asarray(s))[:, None, None] * K0  # noqa: E731
    ref = quad(np.cos, 0.3, 1.1)[0] / 0.8
    np.testing.assert_allclose(el.average_section_stiffness(Kc, 0.3, 1.1), ref * K0, rtol=1e-12)
    with pytest.raises(ValueError, match="s_b > s_a"):
        el.average_section_stiffness(K0, 1.0, 1.0)
    with pytest.raises(ValueError, match="6x6"):
        el.average_section_stiffness(np.eye(3), 0.0, 1.0)


def test_element_potential_equals_section_integral_and_gradient_is_exact(rng, d0):
    K = np.diag([1e6, 5e5, 5e5, 2e2, 3e2, 4e2])
    L = 0.25
    qa, qb = 0.05 * rng.normal(size=(2, 6))
    d = el.relative_log(d0, qa, qb)
    eps = el.element_strain(d0, d, L)
    # U = 1/2 int eps^T K eps ds with constant strain on the element
    np.testing.assert_allclose(el.element_potential(d0, qa, qb, K, L), 0.5 * L * eps @ K @ eps, rtol=1e-13)
    g = el.element_potential_gradient(d0, qa, qb, K, L)
    fd = central_difference(lambda q: el.element_potential(d0, q[:6], q[6:], K, L), np.r_[qa, qb], eps=1e-7)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6 * np.abs(g).max())
    # rigid motions carry no energy
    qb_rigid = el.endpoints_from_chart(d0, qa, np.zeros(6))
    assert abs(el.element_potential(d0, qa, qb_rigid, K, L)) < 1e-18 * K.max()
    with pytest.raises(ValueError, match="positive"):
        el.element_strain(d0, d, 0.0)


# ---------------------------------------------------------------- exact section coordinate


def test_sigma_endpoint_identities(rng, d0):
    qa, qb = 0.2 * rng.normal(size=(2, 6))
    np.testing.assert_allclose(el.section_coordinate(d0, qa, qb, 0.0), qa, atol=1e-14)
    np.testing.assert_allclose(el.section_coordinate(d0, qa, qb, 1.0), qb, atol=1e-13)


def test_sigma_gives_the_current_section_pose(rng, d0):
    # G_e = G_a0 Exp(q_a) Exp(lam d) = G_e^0(lam) Exp(sigma) (eq:current_interp, eq:sigma_exact)
    Ga0 = lie.exp(rng.normal(size=6))
    qa, qb = 0.2 * rng.normal(size=(2, 6))
    lam = np.array([0.0, 0.25, 0.5, 0.9, 1.0])
    d = el.relative_log(d0, qa, qb)
    G = Ga0 @ lie.exp(qa) @ lie.exp(lam[:, None] * d)
    G_ref = Ga0 @ lie.exp(lam[:, None] * d0)
    sigma = el.section_coordinate(d0, qa, qb, lam)
    np.testing.assert_allclose(G_ref @ lie.exp(sigma), G, atol=1e-13)


def test_sigma_rate_against_finite_differences(rng, d0):
    qa, qb = 0.2 * rng.normal(size=(2, 6))
    for lam in [0.0, 0.3, 0.75, 1.0]:
        fd = central_difference(lambda t: el.section_coordinate(d0, qa, qb, t[0]), np.array([lam]))[:, 0]
        np.testing.assert_allclose(el.section_coordinate_rate(d0, qa, qb, lam), fd, atol=1e-8)


def test_sigma_jacobian_and_Y_against_finite_differences_on_the_group(rng, d0):
    qa, qb = 0.2 * rng.normal(size=(2, 6))
    Ga0 = lie.exp(rng.normal(size=6))
    for lam in [0.0, 0.4, 1.0]:
        Jsig, Y = el.section_coordinate_jacobian(d0, qa, qb, lam)
        fd = central_difference(lambda q: el.section_coordinate(d0, q[:6], q[6:], lam), np.r_[qa, qb])
        np.testing.assert_allclose(Jsig, fd, atol=1e-8)
        # Y_sigma = D_sigma sigma_,q is the body tangent map of the section pose
        pose = lambda q: Ga0 @ lie.exp(lam * d0) @ lie.exp(el.section_coordinate(d0, q[:6], q[6:], lam))  # noqa: E731
        np.testing.assert_allclose(Y, group_difference(pose, np.r_[qa, qb]), atol=1e-8)
        if lam == 0.0:
            np.testing.assert_allclose(Y, np.concatenate([lie.dexp(-qa), np.zeros((6, 6))], axis=1), atol=1e-14)
        if lam == 1.0:
            np.testing.assert_allclose(Y, np.concatenate([np.zeros((6, 6)), lie.dexp(-qb)], axis=1), atol=1e-13)
        E, D = el.section_operators(el.section_coordinate(d0, qa, qb, lam))
        np.testing.assert_allclose(Y, D @ Jsig, atol=1e-13)
        np.testing.assert_allclose(E, lie.Ad(lie.exp(-el.section_coordinate(d0, qa, qb, lam))), atol=1e-14)


def test_section_state_is_the_three_maps_in_one_batch(rng, d0):
    qa, qb = 0.3 * rng.normal(size=(2, 5, 6))
    lam = rng.uniform(0.0, 1.0, size=5)
    d, sig, sig_q, Y = el.section_state(d0, qa, qb, lam)
    np.testing.assert_allclose(d, el.relative_log(d0, qa, qb), atol=1e-15)
    np.testing.assert_allclose(sig, el.section_coordinate(d0, qa, qb, lam), atol=1e-15)
    J_ref, Y_ref = el.section_coordinate_jacobian(d0, qa, qb, lam)
    np.testing.assert_allclose(sig_q, J_ref, atol=1e-15)
    np.testing.assert_allclose(Y, Y_ref, atol=1e-15)
    for i in range(5):  # each row of the batch is the unbatched map, checked on the group
        fd = central_difference(lambda q, i=i: el.section_coordinate(d0, q[:6], q[6:], lam[i]), np.r_[qa[i], qb[i]])
        np.testing.assert_allclose(sig_q[i], fd, atol=1e-8)


def test_large_section_batches_split_over_threads_give_the_serial_values(rng, d0):
    n = 3 * PARALLEL_WORK["sections"] + 1
    qa, qb = 0.3 * rng.normal(size=(2, n, 6))
    lam = rng.uniform(0.0, 1.0, size=n)
    d, sig, sig_q, Y = el.section_state(d0, qa, qb, lam)  # the threaded kernel
    flat = [np.array(np.broadcast_to(a, (n, 6)), order="C") for a in (d0, qa, qb)]  # writable: the kernel's one type
    out = [np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6, 12)), np.empty((n, 6, 12))]
    status, info = np.zeros(n, dtype=np.int8), np.zeros(n)
    section.section_kernel(*flat, lam, *out, status, info, 0, n)  # one thread, in order
    for a, b in zip((d, sig, sig_q, Y), out):
        np.testing.assert_array_equal(a, b)
    # without sigma_q (the assembly's and the attachment's batches) the other maps are the same bits
    for m in (n, PARALLEL_WORK["sections"] - 1):
        args = [np.ascontiguousarray(a_[:m]) for a_ in flat] + [np.ascontiguousarray(lam[:m])]
        d2, sig2, sq2, Y2 = el.section_batch(*args, sigma_q=False)
        assert sq2.shape == (0, 6, 12)
        for a, b in zip((d2, sig2, Y2), (d, sig, Y)):
            np.testing.assert_array_equal(a, b[:m])
    # an element leaving the chart deep in the batch is reported at its own index
    d_near = np.broadcast_to(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0]), (n, 6)).copy()
    qb_bad = np.zeros((n, 6))
    qb_bad[n - 7, 5] = 0.15
    with pytest.raises(lie.LogBranchError, match=f"flat batch index {n - 7}"):
        el.section_state(d_near, np.zeros((n, 6)), qb_bad, np.full(n, 0.5))


def test_sections_of_one_element_share_its_terms_with_the_values_of_separate_calls(rng, d0):
    # runs of sections on one element (quadrature points) reuse the element's d, J_a, J_b
    qa, qb = 0.3 * rng.normal(size=(2, 3, 6))
    lam = rng.uniform(0.0, 1.0, size=(3, 5))
    run = [np.repeat(a, 5, axis=0) for a in (qa, qb)]
    out = el.section_state(d0, run[0], run[1], lam.reshape(-1))
    for i in range(15):
        one = el.section_state(d0, run[0][i], run[1][i], lam.reshape(-1)[i])
        for a, b in zip(out, one):
            np.testing.assert_array_equal(a[i], b)


# ---------------------------------------------------------------- anchored construction


def test_structure_constants_reproduce_the_bracket(rng):
    f = el.se3_structure_constants()
    x, y = rng.normal(size=(2, 6))
    np.testing.assert_allclose(np.einsum("cab,a,b->c", f, x, y), lie.bracket(x, y), atol=1e-14)


def test_magnus_first_term_is_dexp_minus_a(rng, d0):
    Om = el.magnus_terms(d0, 3)
    b = basis(6, 3)
    assert all(o.basis is b for o in Om)
    # eq:magnus1: Omega_1 = dexp_{-a} e
    np.testing.assert_allclose(Om[0].coeffs[:, b.block(1)], lie.dexp(-d0), atol=1e-14)
    for k, o in enumerate(Om, start=1):
        assert o.degree_range() == (k, k)


def test_magnus_second_term_is_the_double_integral(rng):
    # eq:magnus2 by nested Gauss-Legendre quadrature of the interaction field
    a = np.array([0.3, -0.1, 0.2, 0.4, -0.5, 0.6])
    e = rng.normal(size=6)
    x, w = np.polynomial.legendre.leggauss(40)

    def b_I(t):
        return lie.Ad(lie.exp(-t * a)) @ e

    total = np.zeros(6)
    for t1, w1 in zip(0.5 * (x + 1), 0.5 * w):
        inner = sum(w2 * t1 * lie.bracket(b_I(t1), b_I(t2 * t1)) for t2, w2 in zip(0.5 * (x + 1), 0.5 * w))
        total += w1 * inner
    Omega2 = el.magnus_terms(a, 2)[1]
    np.testing.assert_allclose(Omega2(e), 0.5 * total, atol=1e-13)


def test_increment_series_converges_to_F_d0(rng, d0):
    F = el.anchored_increment_series(d0, 4)
    ebar = rng.normal(size=6)
    ebar /= np.linalg.norm(ebar)
    hs = np.geomspace(0.1, 0.03, 5)
    err = np.array([np.linalg.norm(F(h * ebar) - lie.log(lie.exp(-d0) @ lie.exp(d0 + h * ebar))) for h in hs])
    # O(h^5) at least (a pure-translation anchor has a vanishing degree-5 term in some directions)
    assert np.all(err <= 0.1 * hs**5)
    assert err[-1] / err[0] <= (hs[-1] / hs[0]) ** 4.9


def test_series_reversion_inverts_F(d0):
    card = el.build_card(d0, 5)
    c = Poly.variables(card.increment.basis)
    roundtrip = card.increment.compose(card.reversion)
    np.testing.assert_allclose(roundtrip.coeffs, c.coeffs, atol=1e-12)


def test_card_truncations_are_consistent(d0):
    # the degree-N card is the degree-N truncation of the degree-5 card
    top = el.build_card(d0, 5)
    for n in (1, 2, 3, 4):
        low = el.build_card(d0, n)
        b = low.basis
        idx = top.basis.index(b.exponents)
        np.testing.assert_allclose(low.delta_d.coeffs, top.delta_d.coeffs[:, idx], atol=1e-13)
        np.testing.assert_allclose(low.sigma(0.5).coeffs, top.sigma(0.5).coeffs[:, idx], atol=1e-13)


def test_card_rigid_motion_and_endpoint_identities(rng, d0):
    card = el.build_card(d0, 4)
    qa = 0.1 * rng.normal(size=(6, 6))
    z0 = np.concatenate([qa, np.zeros_like(qa)], axis=-1)
    assert np.abs(card.delta_d(z0)).max() < 1e-15
    for lam in (0.25, 0.5):
        np.testing.assert_allclose(card.sigma(lam)(z0), qa @ lie.Ad(lie.exp(-lam * d0)).T, atol=1e-15)
    z = 0.1 * rng.normal(size=(6, 12))
    np.testing.assert_allclose(card.sigma(0.0)(z), z[:, :6], atol=1e-15)
    np.testing.assert_allclose(card.sigma(1.0)(z), el.endpoints_from_chart(d0, z[:, :6], z[:, 6:]), atol=1e-14)


def test_sigma_degree_two_formula(rng, d0):
    # eq:sigma_degree2: sigma^[2] = Pi_2(q_hat + chi_R + 1/2 [q_hat, chi_R]), with chi_R through
    # degree 2 built here independently of the Magnus recursion: Omega_1 = dexp_{-a} e
    # (eq:magnus1) and Omega_2 as the double integral of eq:magnus2 by Gauss-Legendre quadrature.
    lam = 0.4
    a = lam * d0
    card = el.build_card(d0, 2)
    x, w = np.polynomial.legendre.leggauss(24)
    t, w = 0.5 * (x + 1.0), 0.5 * w
    Ad_t = lie.Ad(lie.exp(-t[:, None] * a))  # b_I(t) = Ad(Exp(-t a)) e
    f = el.se3_structure_constants()
    # Omega_2[e, e] = 1/2 int_0^1 int_0^t1 [b(t1), b(t2)] dt2 dt1 as a tensor T[c, i, j] e_i e_j
    T = np.zeros((6, 6, 6))
    for t1, w1, A1 in zip(t, w, Ad_t):
        inner_t = t1 * t
        A2 = lie.Ad(lie.exp(-inner_t[:, None] * a))
        T += 0.5 * w1 * t1 * np.einsum("k,cab,ai,kbj->cij", w, f, A1, A2)
    dd1 = card.delta_d.homogeneous(1) * lam
    dd2 = card.delta_d.homogeneous(2) * lam
    chiR = (dd1 + dd2).transform(lie.dexp(-a)) + bilinear(dd1, dd1, T)
    z = Poly.variables(card.basis)
    qhat = z[:6].transform(lie.Ad(lie.exp(-a)))
    expected = qhat + chiR + 0.5 * el.poly_bracket(qhat, chiR)
    np.testing.assert_allclose(card.sigma(lam).coeffs, expected.coeffs, atol=1e-14)


def test_exact_factorizations(rng, d0):
    # eq:d_factorized Exp(d) = Exp(d0) Exp(chi), eq:F_inverse F_d0(delta d) = chi, and
    # eq:sigma_bch sigma = Log(Exp(q_hat) Exp(chi_R(lam d0, lam delta d))), at finite perturbations
    qa, r = 0.15 * rng.normal(size=(2, 6))
    A0 = el.chart_matrix(d0)
    qb = el.endpoints_from_chart(d0, qa, r)
    d = el.relative_log(d0, qa, qb)
    chi = lie.log(lie.exp(-A0 @ qa) @ lie.exp(A0 @ qa + r))
    np.testing.assert_allclose(lie.exp(d), lie.exp(d0) @ lie.exp(chi), atol=1e-13)
    np.testing.assert_allclose(lie.log(lie.exp(-d0) @ lie.exp(d)), chi, atol=1e-13)
    for lam in (0.3, 0.8):
        a, e = lam * d0, lam * (d - d0)
        chiR = lie.log(lie.exp(-a) @ lie.exp(a + e))
        qhat = lie.Ad(lie.exp(-a)) @ qa
        np.testing.assert_allclose(
            el.section_coordinate(d0, qa, qb, lam), lie.log(lie.exp(qhat) @ lie.exp(chiR)), atol=1e-13
        )


def test_card_chi_converges_to_the_exact_chi(rng, d0):
    card = el.build_card(d0, 4)
    zbar = rng.normal(size=12)
    zbar /= np.linalg.norm(zbar)
    A0 = el.chart_matrix(d0)
    hs = np.geomspace(0.2, 0.05, 5)
    err = []
    for h in hs:
        qa, r = h * zbar[:6], h * zbar[6:]
        exact = lie.log(lie.exp(-A0 @ qa) @ lie.exp(A0 @ qa + r))
        err.append(np.linalg.norm(card.chi(h * zbar) - exact))
    err = np.array(err)
    assert np.all(err < 0.05 * hs**5)  # O(h^5) by the small-small BCH through degree 4
    assert err[-1] / err[0] < (hs[-1] / hs[0]) ** 4.9


def test_degree_six_card_against_the_oracle():
    from pinflex.verify.oracle import oracle_delta_d

    d0 = D0_CASES["twisted_oblique"]
    card = el.build_card(d0, 6)
    oracle = oracle_delta_d(d0, 6)
    for k in range(7):  # relative to the largest coefficient of each degree (the constant term is zero)
        s = card.basis.block(k)
        scale = np.abs(oracle.coeffs[:, s]).max() if k else 1.0
        assert np.abs(card.delta_d.coeffs[:, s] - oracle.coeffs[:, s]).max() <= 1e-12 * scale, k


def test_cards_are_read_only(d0):
    card = el.build_card(d0, 2)
    with pytest.raises(ValueError):
        card.delta_d.coeffs[0, 1] = 1.0
    with pytest.raises(ValueError):
        card.sigma(0.5).coeffs[0, 1] = 1.0


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
def test_card_error_order(rng, degree):
    d0 = D0_CASES["twisted_oblique"]
    card = el.build_card(d0, degree)
    zbar = rng.normal(size=12)
    zbar /= np.linalg.norm(zbar)
    hs = np.geomspace(0.1, 0.03, 5)
    z = hs[:, None] * zbar
    qb = el.endpoints_from_chart(d0, z[:, :6], z[:, 6:])
    err = np.linalg.norm(card.delta_d(z) - (el.relative_log(d0, z[:, :6], qb) - d0), axis=-1)
    assert abs(np.polyfit(np.log(hs), np.log(err), 1)[0] - (degree + 1)) < 0.1


def test_card_derivative_matches_exact_jacobian_at_the_reference(d0):
    card = el.build_card(d0, 3)
    J_card = card.delta_d.jacobian()(np.zeros(12))
    Ja, Jb = el.relative_log_jacobians(d0, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(J_card, np.concatenate([Ja, Jb], axis=-1) @ el.chart_jacobian(d0), atol=1e-13)


def test_build_card_rejects_bad_input():
    with pytest.raises(ValueError, match="finite 6-vector"):
        el.build_card([0.1, 0.0, np.nan, 0.0, 0.0, 0.0], 3)
    with pytest.raises(ValueError, match="finite 6-vector"):
        el.build_card(np.zeros((2, 3)), 3)
    with pytest.raises(ValueError, match="degree"):
        el.build_card(np.zeros(6), 9)
    with pytest.raises(ValueError, match="integer"):
        el.build_card(np.zeros(6), 2.5)
    with pytest.raises(ValueError, match="not below pi"):
        el.build_card([0.1, 0.0, 0.0, 0.0, 0.0, 3.2], 2)


def test_exact_maps_reject_bad_input():
    d0 = D0_CASES["curved"]
    with pytest.raises(lie.LogBranchError, match="d0 has rotation angle"):
        el.relative_log([0, 0, 0, 0, 0, 3.5], np.zeros(6), np.zeros(6))
    # a reference near pi whose perturbed rotation crosses it: a clear error, not a 2 pi jump
    d_near = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    el.relative_log(d_near, np.zeros(6), np.array([0, 0, 0, 0, 0, 0.14]))
    with pytest.raises(lie.LogBranchError, match="left the principal log chart"):
        el.relative_log(d_near, np.zeros(6), np.array([0, 0, 0, 0, 0, 0.15]))
    with pytest.raises(ValueError, match="non-finite"):
        el.relative_log(d0, np.full(6, np.nan), np.zeros(6))
    with pytest.raises(ValueError, match="shape"):
        el.relative_log(d0, np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="does not broadcast"):
        el.section_coordinate(d0, np.zeros((4, 6)), np.zeros((4, 6)), np.array([0.1, 0.2, 0.3]))
    K = np.eye(6)
    for L in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="positive and finite"):
            el.element_potential(d0, np.zeros(6), np.zeros(6), K, L)
        with pytest.raises(ValueError, match="positive and finite"):
            el.element_potential_gradient(d0, np.zeros(6), np.zeros(6), K, L)
    with pytest.raises(ValueError, match="non-finite"):
        el.average_section_stiffness(np.full((6, 6), np.nan), 0.0, 1.0)


def test_card_composes_with_nodal_coordinates(rng):
    # the reduction substitutes x(q): a quadratic map from 3 retained coordinates into z_e
    d0 = D0_CASES["curved"]
    card = el.build_card(d0, 4)
    bq = basis(3, 4)
    A, B = rng.normal(size=(12, 3)), 0.5 * rng.normal(size=(12, 3, 3))
    x_lin = Poly.linear(bq, A)
    q = Poly.variables(bq)
    x = x_lin + stack_quadratic(q, B)
    dd_q = card.delta_d.compose(x)
    assert dd_q.basis is bq and dd_q.shape == (6,)
    qbar = rng.normal(size=3)
    hs = np.geomspace(0.02, 0.004, 5)
    err = [
        np.linalg.norm(dd_q(h * qbar) - card.delta_d(A @ (h * qbar) + np.einsum("ijk,j,k->i", B, h * qbar, h * qbar)))
        for h in hs
    ]
    assert abs(np.polyfit(np.log(hs), np.log(err), 1)[0] - 5.0) < 0.1
    # a linear substitution is exact
    np.testing.assert_allclose(
        card.delta_d.compose(x_lin)(hs[:, None] * qbar), card.delta_d(hs[:, None] * qbar @ A.T), atol=1e-15
    )


def stack_quadratic(q: Poly, B: np.ndarray) -> Poly:
    """``x_i = B_ijk q_j q_k`` as a polynomial map."""
    qq = q[:, None] * q[None, :]
    return Poly(q.basis, np.einsum("ijk,jkm->im", B, qq.coeffs))
