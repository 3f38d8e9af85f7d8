"""pinflex.poly: the truncated polynomial algebra against brute-force and numeric references."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from conftest import central_difference
from pinflex.poly import MonomialBasis, Poly, basis, bilinear, stack


def random_poly(rng, b, shape=(), constant=True):
    c = rng.normal(size=tuple(shape) + (b.size,))
    if not constant:
        c[..., 0] = 0.0
    return Poly(b, c)


def brute_product(b, f, g):
    """Coefficients of Pi_N(f g) by explicit double loop over monomials (reference)."""
    out = np.zeros(b.size)
    for i, j in itertools.product(range(b.size), repeat=2):
        e = b.exponents[i] + b.exponents[j]
        if e.sum() <= b.degree:
            out[b.index(e[None])[0]] += f[i] * g[j]
    return out


def test_basis_is_graded_and_complete():
    b = MonomialBasis(4, 3)
    assert b.size == math.comb(7, 3)
    assert np.all(np.diff(b.degrees) >= 0)
    assert len({tuple(e) for e in b.exponents}) == b.size
    np.testing.assert_array_equal(b.index(b.exponents), np.arange(b.size))
    for k in range(1, 4):
        blk = b.block(k)
        np.testing.assert_array_equal(b.exponents[b.pred[blk]] + np.eye(4, dtype=int)[b.var[blk]], b.exponents[blk])
    with pytest.raises(ValueError):
        b.index(np.array([[4, 0, 0, 0]]))


def test_product_matches_brute_force(rng):
    b = basis(3, 4)
    f, g = random_poly(rng, b), random_poly(rng, b)
    np.testing.assert_allclose((f * g).coeffs, brute_product(b, f.coeffs, g.coeffs), atol=1e-12)


def test_product_is_exact_below_the_truncation(rng):
    # for z -> 0 the truncated product differs from the numeric product by O(|z|^(N+1))
    b = basis(5, 3)
    f, g = random_poly(rng, b, (2,)), random_poly(rng, b, (2,))
    zbar = rng.normal(size=5)
    hs = np.geomspace(0.01, 0.001, 5)
    err = [np.abs((f * g)(h * zbar) - f(h * zbar) * g(h * zbar)).max() for h in hs]
    assert abs(np.polyfit(np.log(hs), np.log(err), 1)[0] - 4.0) < 0.05


def test_broadcasting_and_transform(rng):
    b = basis(4, 3)
    f = random_poly(rng, b, (3, 1))
    g = random_poly(rng, b, (1, 5))
    z = 0.3 * rng.normal(size=(7, 4))
    fg = f * g
    assert fg.shape == (3, 5)
    A = rng.normal(size=(2, 5))
    np.testing.assert_allclose(fg.transform(A)(z), np.einsum("ij,pkj->pki", A, fg(z)), atol=1e-12)
    np.testing.assert_allclose((f + 2.0)(z), f(z) + 2.0, atol=1e-14)
    np.testing.assert_allclose((3.0 - f)(z), 3.0 - f(z), atol=1e-14)
    np.testing.assert_allclose((f / 4.0)(z), f(z) / 4.0, atol=1e-14)
    s = stack([f[0, 0], f[1, 0]])
    np.testing.assert_allclose(s(z), f(z)[:, :2, 0], atol=1e-14)


def test_evaluation_matches_explicit_sum(rng):
    b = basis(3, 4)
    f = random_poly(rng, b)
    z = rng.normal(size=(6, 3))
    explicit = np.array([sum(c * np.prod(zp**e) for c, e in zip(f.coeffs, b.exponents)) for zp in z])
    np.testing.assert_allclose(f(z), explicit, rtol=1e-12)
    # chunked evaluation agrees with one block
    np.testing.assert_allclose(f(z, chunk=2), f(z), rtol=1e-14)


def test_derivative_and_jacobian_against_finite_differences(rng):
    b = basis(4, 5)
    f = random_poly(rng, b, (2,))
    z = 0.4 * rng.normal(size=4)
    J = f.jacobian()(z)
    assert J.shape == (2, 4)
    np.testing.assert_allclose(J, central_difference(f, z), atol=1e-8)


def test_compose_with_linear_inner_map_is_exact(rng):
    b = basis(3, 4)
    f = random_poly(rng, b, (2,))
    inner_b = basis(2, 4)
    A = rng.normal(size=(3, 2))
    inner = Poly.linear(inner_b, A)
    w = rng.normal(size=(5, 2))
    np.testing.assert_allclose(f.compose(inner)(w), f(w @ A.T), rtol=1e-11)


def test_compose_truncates_at_inner_degree(rng):
    b = basis(3, 4)
    f = random_poly(rng, b, (2,), constant=True)
    inner_b = basis(2, 4)
    inner = random_poly(rng, inner_b, (3,), constant=False)
    wbar = rng.normal(size=2)
    hs = np.geomspace(0.05, 0.005, 5)
    err = [np.abs(f.compose(inner)(h * wbar) - f(inner(h * wbar))).max() for h in hs]
    assert abs(np.polyfit(np.log(hs), np.log(err), 1)[0] - 5.0) < 0.05


def test_power_series_reproduces_exp_and_reciprocal(rng):
    b = basis(3, 6)
    x = random_poly(rng, b)
    x.coeffs[0] = 0.7
    zbar = rng.normal(size=3)
    exp_coeffs = [math.exp(0.7) / math.factorial(k) for k in range(7)]
    recip_coeffs = [(-1) ** k / 0.7 ** (k + 1) for k in range(7)]
    hs = np.geomspace(0.05, 0.01, 4)
    for coeffs, fn in [(exp_coeffs, np.exp), (recip_coeffs, lambda t: 1.0 / t)]:
        p = x.power_series(coeffs)
        err = [abs(p(h * zbar) - fn(x(h * zbar))) for h in hs]
        assert abs(np.polyfit(np.log(hs), np.log(err), 1)[0] - 7.0) < 0.1


def test_bilinear_cross_product(rng):
    b = basis(3, 3)
    x, y = random_poly(rng, b, (3,)), random_poly(rng, b, (3,))
    eps = np.zeros((3, 3, 3))
    for i, j, k in itertools.permutations(range(3)):
        eps[i, j, k] = np.linalg.det(np.eye(3)[[i, j, k]])
    c = bilinear(x, y, eps)
    zs = 1e-3 * rng.normal(size=(4, 3))
    np.testing.assert_allclose(c(zs), np.cross(x(zs), y(zs)), atol=1e-12)


def test_degree_bookkeeping(rng):
    b = basis(4, 5)
    f = random_poly(rng, b)
    assert f.homogeneous(3).degree_range() == (3, 3)
    assert f.truncate(2).degree_range() == (0, 2)
    assert Poly.zeros(b).degree_range() == (6, -1)
    z = Poly.variables(b)
    np.testing.assert_allclose(z(np.arange(4.0)), np.arange(4.0))


def test_mismatched_inputs_are_clear_errors():
    with pytest.raises(ValueError, match="different bases"):
        Poly.variables(basis(2, 2)) + Poly.variables(basis(3, 2))[:2]
    with pytest.raises(ValueError, match="variables"):
        Poly.variables(basis(2, 2))(np.zeros(3))
    with pytest.raises(ValueError, match="basis size"):
        Poly(basis(2, 2), np.zeros(3))
    with pytest.raises(ValueError, match="variable index"):
        Poly.variables(basis(2, 2)).derivative(2)
    with pytest.raises(ValueError, match="int64"):
        MonomialBasis(40, 6)


def test_a_polynomial_moves_between_degrees_of_one_basis_exactly(rng):
    """Down: ``Pi_{<=d}``; up: the same polynomial; and a composition without a constant term truncated
    before composing equals the composition truncated after (what the reduced potential relies on)."""
    high, low = basis(3, 5), basis(3, 3)
    f = random_poly(rng, high, (2,), constant=True)
    z = rng.normal(size=(4, 3))
    np.testing.assert_allclose(f.on_basis(low)(z), f.truncate(3)(z), rtol=1e-12)
    np.testing.assert_allclose(f.on_basis(low).on_basis(high).coeffs, f.truncate(3).coeffs, rtol=0, atol=0)
    np.testing.assert_array_equal(high.exponents[: low.size], low.exponents)
    outer = random_poly(rng, basis(2, 4), (), constant=True)
    inner = random_poly(rng, high, (2,), constant=False)
    after = outer.compose(inner).truncate(3)
    before = outer.compose(inner.on_basis(low)).on_basis(high)
    np.testing.assert_allclose(before.coeffs, after.coeffs, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="in 3 variables"):
        f.on_basis(basis(2, 3))
