"""pinflex.lie: conventions, agreement with Pinocchio, and every tangent map against on-group
finite differences (one generic tester reused across operations, in the manner of manif)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm

from conftest import central_difference, group_difference, random_twists
from pinflex import lie

ANGLES = [0.0, 1e-9, 1e-4, 0.3, 0.999, 1.0, 1.001, 2.0, 3.0, 3.1, np.pi - 1e-6]


def twists_at(rng, angle, n=20):
    x = rng.normal(size=(n, 6))
    norm = np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
    x[:, 3:] *= angle / norm
    return x


# ---------------------------------------------------------------- conventions


def test_twist_is_linear_first_like_pinocchio(rng):
    x = rng.normal(size=6)
    m = pin.Motion(x)
    np.testing.assert_array_equal(m.linear, x[:3])
    np.testing.assert_array_equal(m.angular, x[3:])
    X = lie.hat(x)
    np.testing.assert_array_equal(X[:3, 3], x[:3])
    np.testing.assert_allclose(X[:3, :3] @ np.array([1.0, 2.0, 3.0]), np.cross(x[3:], [1.0, 2.0, 3.0]), atol=1e-15)
    np.testing.assert_array_equal(lie.vee(X), x)


def test_exp_is_the_matrix_exponential_of_hat(rng):
    for x in random_twists(rng, 20):
        np.testing.assert_allclose(lie.exp(x), expm(lie.hat(x)), atol=1e-12)


def test_adjoint_conventions(rng):
    # V_A = Ad(H_AB) V_B and w_B = Ad(H_AB)^T w_A keep the pairing <w, V> = w @ V invariant
    H = lie.exp(rng.normal(size=6))
    V_B, w_A = rng.normal(size=6), rng.normal(size=6)
    V_A = lie.Ad(H) @ V_B
    w_B = lie.Ad(H).T @ w_A
    assert abs(w_A @ V_A - w_B @ V_B) < 1e-12
    # Exp(Ad_H x) = H Exp(x) H^-1
    x = rng.normal(size=6)
    np.testing.assert_allclose(lie.exp(lie.Ad(H) @ x), H @ lie.exp(x) @ lie.inverse(H), atol=1e-12)
    # ad_x y = [x, y] = vee(hat x hat y - hat y hat x)
    y = rng.normal(size=6)
    comm = lie.hat(x) @ lie.hat(y) - lie.hat(y) @ lie.hat(x)
    np.testing.assert_allclose(lie.ad(x) @ y, lie.vee(comm), atol=1e-13)
    np.testing.assert_allclose(lie.bracket(x, y), lie.vee(comm), atol=1e-13)


def test_coad_is_the_plain_dual_and_pinocchio_cross_is_its_negative(rng):
    x, mu, y = rng.normal(size=(3, 6))
    assert abs((lie.coad(x) @ mu) @ y - mu @ (lie.ad(x) @ y)) < 1e-13
    np.testing.assert_allclose(pin.Motion(x).cross(pin.Force(mu)).vector, -lie.coad(x) @ mu, atol=1e-13)


# ---------------------------------------------------------------- agreement with Pinocchio


@pytest.mark.parametrize("angle", ANGLES)
def test_agrees_with_pinocchio(rng, angle):
    for x in twists_at(rng, angle):
        M = pin.exp6(x)
        H = M.homogeneous
        np.testing.assert_allclose(lie.exp(x), H, atol=1e-12, rtol=0)
        np.testing.assert_allclose(lie.log(H), pin.log6(H).vector, atol=1e-12, rtol=0)
        np.testing.assert_allclose(lie.Ad(H), M.action, atol=1e-12, rtol=0)
        np.testing.assert_allclose(lie.ad(x), pin.Motion(x).action, atol=1e-12, rtol=0)
        if angle in PIN_JACOBIAN_ACCURATE:
            np.testing.assert_allclose(lie.dexp(-x), pin.Jexp6(x), atol=1e-12, rtol=0)
            np.testing.assert_allclose(lie.dexp_inv(-x), pin.Jlog6(M), atol=1e-12, rtol=0)


# Pinocchio 4.1's Jexp6/Jlog6 switch from Taylor expansions to closed forms in a way that loses
# up to ~1e-5 between about 1e-4 and 3e-2 rad (measured against the exact ad-series); there
# pinflex is held to the exact series instead, and must be closer to it than Pinocchio is.
PIN_JACOBIAN_ACCURATE = {0.0, 1e-9, 0.3, 0.999, 1.0, 1.001, 2.0, 3.0, 3.1}


def _ad_series(x, sign=1.0, terms=40):
    adx = sign * lie.ad(x)
    return sum(np.linalg.matrix_power(adx, k) / math.factorial(k + 1) for k in range(terms))


@pytest.mark.parametrize("angle", [1e-4, 3e-4, 1e-3, 4e-3, 1e-2, 3e-2, 0.1, 0.5, 2.0])
def test_jacobians_equal_the_exact_ad_series(rng, angle):
    for x in twists_at(rng, angle, 5):
        exact = _ad_series(x, -1.0)  # dexp_{-x}
        np.testing.assert_allclose(lie.dexp(-x), exact, atol=1e-14, rtol=0)
        np.testing.assert_allclose(lie.dexp_inv(-x), np.linalg.inv(exact), atol=1e-13, rtol=0)
        assert np.abs(lie.dexp(-x) - exact).max() <= np.abs(pin.Jexp6(x) - exact).max() + 1e-15
        M = pin.exp6(x)
        assert (
            np.abs(lie.dexp_inv(-x) - np.linalg.inv(exact)).max()
            <= np.abs(pin.Jlog6(M) - np.linalg.inv(exact)).max() + 1e-15
        )


def test_batched_equals_scalar_calls(rng):
    x = random_twists(rng, 24).reshape(2, 3, 4, 6)
    H = lie.exp(x)
    assert H.shape == (2, 3, 4, 4, 4)
    assert lie.log(H).shape == (2, 3, 4, 6)
    for idx in np.ndindex(2, 3, 4):
        np.testing.assert_allclose(H[idx], pin.exp6(x[idx]).homogeneous, atol=1e-12)
        np.testing.assert_allclose(lie.Ad(H)[idx], pin.SE3(H[idx]).action, atol=1e-12)
        np.testing.assert_allclose(lie.dexp(x)[idx], _ad_series(x[idx]), atol=1e-13)
    np.testing.assert_allclose(lie.log(H), x, atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_log_inverts_exp(rng, angle):
    x = twists_at(rng, angle, 50)
    np.testing.assert_allclose(lie.log(lie.exp(x)), x, atol=2e-13, rtol=0)
    np.testing.assert_allclose(lie.dexp_inv(x) @ lie.dexp(x), np.broadcast_to(np.eye(6), (50, 6, 6)), atol=1e-12)


# ---------------------------------------------------------------- robustness and errors


def test_log_branch_at_pi_is_a_clear_error():
    H = lie.exp(np.array([0.1, 0.2, 0.3, 0.0, 0.0, np.pi]))
    with pytest.raises(lie.LogBranchError, match="within .* of pi"):
        lie.log(H)
    # just inside the branch it is finite and exact
    x = np.array([0.1, 0.2, 0.3, 0.0, 0.0, np.pi - 1e-8])
    np.testing.assert_allclose(lie.log(lie.exp(x)), x, atol=1e-7)


def test_log_rejects_non_rigid_and_non_finite():
    H = np.eye(4)
    H[0, 0] = 1.1
    with pytest.raises(lie.NotRigidTransformError, match="not a rigid transform"):
        lie.log(H)
    H = np.eye(4)
    H[1, 3] = np.nan
    with pytest.raises(lie.NotRigidTransformError, match="non-finite"):
        lie.log(H)
    H = np.diag([1.0, 1.0, -1.0, 1.0])  # a reflection
    with pytest.raises(lie.NotRigidTransformError):
        lie.log(H)
    with pytest.raises(lie.NotRigidTransformError, match="shape"):
        lie.log(np.eye(3))
    for fn in (lie.Ad, lie.inverse, lie.vee):
        with pytest.raises(lie.NotRigidTransformError, match="shape"):
            fn(np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        lie.bracket(np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="shape"):
        lie.bch(np.zeros(5), np.zeros(5), 2)
    with pytest.raises(ValueError, match="overflowing"):
        lie.exp(np.array([0.0, 0.0, 0.0, 1e200, 0.0, 0.0]))


def test_bad_twists_are_clear_errors():
    bad = np.array([[0.0, 0.1, 0.2, 0.3, 0.4, 0.5], [0.0, np.nan, 0.0, 0.0, 0.0, 0.0]])
    for fn in (lie.exp, lie.hat, lie.ad, lie.dexp, lie.dexp_inv):
        with pytest.raises(ValueError, match=r"batch index \(1,\) has non-finite"):
            fn(bad)
        with pytest.raises(ValueError, match="shape"):
            fn(np.zeros(5))


def test_dexp_inv_singular_at_two_pi_is_a_clear_error():
    with pytest.raises(ValueError, match="singular"):
        lie.dexp_inv(np.array([0.0, 0.0, 0.0, 0.0, 2 * np.pi, 0.0]))


# ---------------------------------------------------------------- tangent maps vs finite differences on the group


@pytest.mark.parametrize("angle", [0.0, 1e-3, 0.5, 0.999, 1.2, 2.5, 3.0])
def test_right_jacobian_is_dexp_minus_x(rng, angle):
    # Exp(x + dx) = Exp(x) Exp(dexp_{-x} dx): body tangent map of Exp
    for x in twists_at(rng, angle, 3):
        fd = group_difference(lie.exp, x)
        np.testing.assert_allclose(lie.dexp(-x), fd, atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 0.5, 1.2, 3.0])
def test_left_jacobian_is_dexp_x(rng, angle):
    # Exp(x + dx) = Exp(dexp_x dx) Exp(x): spatial tangent map of Exp
    for x in twists_at(rng, angle, 3):
        E = lie.exp(x)
        fd = central_difference(lambda y: lie.log(lie.exp(y) @ lie.inverse(E)), x)
        np.testing.assert_allclose(lie.dexp(x), fd, atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 0.5, 1.2, 3.0])
def test_dexp_inv_is_the_tangent_map_of_log(rng, angle):
    # Log(H Exp(e)) = Log(H) + dexp_{-Log H}^{-1} e + O(e^2)
    for x in twists_at(rng, angle, 3):
        H = lie.exp(x)
        fd = central_difference(lambda e: lie.log(H @ lie.exp(e)), np.zeros(6))
        np.testing.assert_allclose(lie.dexp_inv(-x), fd, atol=1e-8)


@pytest.mark.parametrize("angle", [1e-3, 0.5, 0.99, 1.01, 2.0, 3.0])
def test_jacobians_against_extended_precision(rng, angle):
    # the ad-series in 40-digit arithmetic as the reference: coefficient functions to round-off
    import mpmath as mp

    for x in twists_at(rng, angle, 2) * np.r_[10.0, 10.0, 10.0, 1.0, 1.0, 1.0]:
        with mp.workdps(40):
            A = mp.matrix((-lie.ad(x)).tolist())
            term, series = mp.eye(6), mp.eye(6)
            for k in range(1, 80):
                term = term * A / (k + 1)
                series = series + term
            ref = np.array(series.tolist(), dtype=float)
            ref_inv = np.array(mp.inverse(series).tolist(), dtype=float)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(lie.dexp(-x), ref, atol=1e-15 * scale, rtol=0)
        np.testing.assert_allclose(lie.dexp_inv(-x), ref_inv, atol=1e-15 * np.abs(ref_inv).max(), rtol=0)
        np.testing.assert_allclose(lie.log(lie.exp(x)), x, atol=2e-15 * np.abs(x).max(), rtol=0)


def test_bernoulli_numbers_are_exact():
    B = lie.bernoulli_numbers(12)
    assert B[:5] == (1.0, -0.5, 1 / 6, 0.0, -1 / 30)
    assert B[12] == -691 / 2730


def test_dexp_is_the_series_of_ad(rng):
    for x in 0.7 * rng.normal(size=(4, 6)):
        np.testing.assert_allclose(lie.dexp(x), _ad_series(x), atol=1e-13)


def test_ad_is_the_tangent_map_of_Ad(rng):
    x, y = rng.normal(size=(2, 6))
    fd = central_difference(lambda t: lie.Ad(lie.exp(t[0] * x)) @ y, np.zeros(1))[:, 0]
    np.testing.assert_allclose(lie.ad(x) @ y, fd, atol=1e-8)


def test_Ad_of_product_and_inverse(rng):
    A, B = lie.exp(rng.normal(size=(2, 6)))
    np.testing.assert_allclose(lie.Ad(A @ B), lie.Ad(A) @ lie.Ad(B), atol=1e-12)
    np.testing.assert_allclose(lie.Ad(lie.inverse(A)), np.linalg.inv(lie.Ad(A)), atol=1e-12)
    p = rng.normal(size=3)
    np.testing.assert_allclose(lie.act_point(A, p), (A @ np.r_[p, 1.0])[:3], atol=1e-14)


# ---------------------------------------------------------------- BCH


def test_bch_low_degrees_match_the_closed_terms(rng):
    x, y = 0.3 * rng.normal(size=(2, 6))
    b = lie.bracket
    np.testing.assert_allclose(lie.bch(x, y, 1), x + y, atol=1e-15)
    np.testing.assert_allclose(lie.bch(x, y, 2), x + y + 0.5 * b(x, y), atol=1e-15)
    z3 = x + y + 0.5 * b(x, y) + (b(x, b(x, y)) + b(y, b(y, x))) / 12.0
    np.testing.assert_allclose(lie.bch(x, y, 3), z3, atol=1e-15)
    z4 = z3 - b(y, b(x, b(x, y))) / 24.0
    np.testing.assert_allclose(lie.bch(x, y, 4), z4, atol=1e-15)


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 6, 7])
def test_bch_truncation_error_has_order_degree_plus_one(rng, degree):
    x, y = rng.normal(size=(2, 6))
    x /= np.linalg.norm(x)
    y /= np.linalg.norm(y)
    h = np.geomspace(0.3, 0.06, 6)
    err = [np.linalg.norm(lie.bch(t * x, t * y, degree) - lie.log(lie.exp(t * x) @ lie.exp(t * y))) for t in h]
    slope = np.polyfit(np.log(h), np.log(err), 1)[0]
    assert abs(slope - (degree + 1)) < 0.1, slope


def test_bch_is_batched(rng):
    x, y = 0.2 * rng.normal(size=(2, 5, 6))
    z = lie.bch(x, y, 4)
    for i in range(5):
        np.testing.assert_allclose(z[i], lie.bch(x[i], y[i], 4), atol=1e-15)


def test_adjoint_inverse_kernel_equals_the_adjoint_of_the_inverse():
    rng = np.random.default_rng(11)
    for _ in range(20):
        G = lie.exp(rng.standard_normal(6) * 2.0)
        A = np.zeros((6, 6))
        lie.adjoint_inverse_into(G, A)
        np.testing.assert_allclose(A, lie.Ad(np.linalg.inv(G)), rtol=0, atol=1e-14)
        np.testing.assert_allclose(A, pin.SE3(G).inverse().action, rtol=0, atol=1e-14)
