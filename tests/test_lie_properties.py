"""Property tests of the SE(3) toolkit (hypothesis): group laws hold for arbitrary twists."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pinflex import lie

finite = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)
twists = arrays(np.float64, 6, elements=finite)


def principal(x: np.ndarray) -> bool:
    return np.linalg.norm(x[3:]) < np.pi - 1e-3


@settings(max_examples=200, deadline=None)
@given(twists)
def test_log_inverts_exp_inside_the_principal_chart(x):
    if principal(x):
        np.testing.assert_allclose(lie.log(lie.exp(x)), x, atol=1e-11 * (1 + np.abs(x).max()))
    else:  # outside, log returns the principal representative of the same pose
        np.testing.assert_allclose(lie.exp(lie.log(lie.exp(x))), lie.exp(x), atol=1e-10)


@settings(max_examples=100, deadline=None)
@given(twists, twists)
def test_adjoint_is_a_homomorphism_and_intertwines_exp(x, y):
    A, B = lie.exp(x), lie.exp(y)
    np.testing.assert_allclose(lie.Ad(A @ B), lie.Ad(A) @ lie.Ad(B), atol=1e-10 * (1 + np.abs(lie.Ad(A @ B)).max()))
    np.testing.assert_allclose(lie.exp(lie.Ad(A) @ y), A @ B @ lie.inverse(A), atol=1e-9 * (1 + np.abs(A @ B).max()))


@settings(max_examples=100, deadline=None)
@given(twists, twists)
def test_bracket_is_antisymmetric_and_satisfies_jacobi(x, y):
    z = np.roll(x, 2) - y
    b = lie.bracket
    np.testing.assert_allclose(b(x, y), -b(y, x), atol=1e-12)
    jacobi = b(x, b(y, z)) + b(y, b(z, x)) + b(z, b(x, y))
    np.testing.assert_allclose(jacobi, 0.0, atol=1e-10 * (1 + np.abs(x).max() * np.abs(y).max() * np.abs(z).max()))


@settings(max_examples=100, deadline=None)
@given(twists)
def test_left_and_right_jacobians_are_related_by_the_adjoint(x):
    # dexp_x = Ad(Exp(x)) dexp_{-x}
    np.testing.assert_allclose(lie.dexp(x), lie.Ad(lie.exp(x)) @ lie.dexp(-x), atol=1e-10 * (1 + np.abs(x).max() ** 2))
