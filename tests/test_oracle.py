"""Tests of the independent truncated-power-series oracle (pinflex.verify.oracle).

The oracle is checked against the exact matrix formulas (eq:d_exact, eq:sigma_exact) evaluated
with :func:`pinflex.lie.exp` / :func:`pinflex.lie.log`, and against the structural identities
of the element-local coordinates (rigid motions, endpoint identities).
"""

from __future__ import annotations

import ast
import inspect
from functools import lru_cache

import numpy as np
import pytest

from pinflex import lie
from pinflex.poly import Poly, basis
from pinflex.verify import oracle as O


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


U1 = _unit([1.0, 2.0, -0.5])
U2 = _unit([-0.3, 0.5, 0.8])

CASES = {
    "zero_rotation": np.array([0.4, 0.1, -0.2, 0.0, 0.0, 0.0]),
    "rotation_0.3": np.r_[0.3, 0.1, -0.2, 0.3 * U1],
    "rotation_1.0": np.r_[0.3, -0.1, 0.2, 1.0 * U2],
    "pure_rotation": np.r_[0.0, 0.0, 0.0, 0.7 * U1],
}
LAMS = (0.3, 0.7)
DEGREES = (1, 2, 3, 4, 5)
HS = np.geomspace(0.1, 0.01, 7)

# Round-off floor of the comparison: lie.log of a product of O(1) matrices carries an absolute
# error of a few eps (~1e-15 at most); errors below 1e-14 would bias the log-log slope.
ROUNDOFF_FLOOR = 1e-14
# |zbar| per compared function, so that the degree-5 errors stay above the floor over at least
# half of the h range (sigma's remainders are smaller than delta_d's).
ZBAR_SCALE = {"delta_d": 2.0, "sigma": 3.0}
# Bound on the degree-6 Taylor part along a unit direction (measured <= 2e-5 for these d0).
C6 = 1e-4


def _zbar(scale: float, seed: int = 20240611) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(12)
    return scale * z / np.linalg.norm(z)


def exact_delta_d(d0, z):
    """``Log[Exp(-qa) Exp(d0) Exp(A0 qa + r)] - d0`` at points ``z = (qa, r)`` ``(..., 12)``."""
    A0 = lie.Ad(lie.exp(-d0))
    qa, r = z[..., :6], z[..., 6:]
    qb = qa @ A0.T + r
    return lie.log(lie.exp(-qa) @ lie.exp(d0) @ lie.exp(qb)) - d0


def exact_sigma(d0, lam, z):
    """``Log[Exp(-lam d0) Exp(qa) Exp(lam d)]`` at points ``z = (qa, r)`` ``(..., 12)``."""
    d = exact_delta_d(d0, z) + d0
    return lie.log(lie.exp(-lam * d0) @ lie.exp(z[..., :6]) @ lie.exp(lam * d))


@lru_cache(maxsize=None)
def _dd(case: str, degree: int) -> Poly:
    return O.oracle_delta_d(CASES[case], degree)


@lru_cache(maxsize=None)
def _sig(case: str, lam: float, degree: int) -> Poly:
    return O.oracle_sigma(CASES[case], lam, degree)


def _only_qa_mask(b) -> np.ndarray:
    """Monomials that involve qa only (no r variable)."""
    return b.exponents[:, 6:].sum(axis=1) == 0


def _slope(hs, err):
    """Least-squares log-log slope over the errors above the round-off floor (None if < 3)."""
    keep = err > ROUNDOFF_FLOOR
    if keep.sum() < 3:
        return None
    return np.polyfit(np.log(hs[keep]), np.log(err[keep]), 1)[0]


# --------------------------------------------------------------------------------------------
# convergence against the exact formula
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("what", ["delta_d", *[f"sigma_{lam}" for lam in LAMS]])
def test_taylor_order_against_exact(case, what):
    """Truncation error of the degree-N oracle decays like h^(N+1).

    The error e(h) = oracle(h zbar) - exact(h zbar) of an exact Taylor polynomial is
    sum_{k>N} P_k(zbar) h^k. It is split by parity in h with the values at -h:
    lead = |e(h) + (-1)^(N+1) e(-h)| / 2 = |P_(N+1) h^(N+1) + P_(N+3) h^(N+3) + ...| and
    next = |e(h) - (-1)^(N+1) e(-h)| / 2 = |P_(N+2) h^(N+2) + ...|, so the next degree does not
    bias the slope (for nearly straight references sigma's even-degree parts are small and
    P_(N+2) h would otherwise rival P_(N+1) at h = 0.1). A wrong coefficient of degree
    k <= N would add c h^k to one of the two parts and lower its slope by at least 1.
    """
    d0 = CASES[case]
    kind = "delta_d" if what == "delta_d" else "sigma"
    zbar = _zbar(ZBAR_SCALE[kind])
    Zp, Zm = HS[:, None] * zbar, -HS[:, None] * zbar
    if kind == "delta_d":
        exact = (exact_delta_d(d0, Zp), exact_delta_d(d0, Zm))
        polys = {N: _dd(case, N) for N in DEGREES}
    else:
        lam = float(what.split("_")[1])
        exact = (exact_sigma(d0, lam, Zp), exact_sigma(d0, lam, Zm))
        polys = {N: _sig(case, lam, N) for N in DEGREES}
    for N, p in polys.items():
        ep, em = p(Zp) - exact[0], p(Zm) - exact[1]
        sign = (-1.0) ** (N + 1)
        lead = np.abs(ep + sign * em).max(axis=-1) / 2
        nxt = np.abs(ep - sign * em).max(axis=-1) / 2
        s = _slope(HS, lead)
        assert s is not None, f"{what} {case} degree {N}: errors at the round-off floor: {lead}"
        assert abs(s - (N + 1)) < 0.1, f"{what} {case} degree {N}: slope {s:.3f}, errors {lead}"
        s = _slope(HS, nxt)
        if s is None:
            assert nxt.max() < 1e-12, f"{what} {case} degree {N}: {nxt}"
        else:
            assert abs(s - (N + 2)) < 0.1, f"{what} {case} degree {N}: next-parity slope {s:.3f}, errors {nxt}"
    # degree 5 at h = 0.01: the Taylor remainder C6 (h |zbar|)^6 plus round-off
    err5 = np.abs(polys[5](Zp[-1]) - exact[0][-1]).max()
    bound = C6 * (HS[-1] * np.linalg.norm(zbar)) ** 6 + ROUNDOFF_FLOOR
    assert bound < 1e-12
    assert err5 < bound, f"{what} {case}: degree-5 error {err5:.2e} at h = 0.01 above {bound:.2e}"


# --------------------------------------------------------------------------------------------
# constant and linear terms
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
def test_constant_term_and_jacobian(case):
    d0 = CASES[case]
    p = _dd(case, 3)
    b = p.basis
    assert np.all(p.constant_term() == 0.0)
    step = 1e-5
    E = np.eye(12) * step
    J = (exact_delta_d(d0, E) - exact_delta_d(d0, -E)).T / (2 * step)  # (6, 12)
    lin = p.coeffs[:, b.block(1)]
    assert np.abs(lin - J).max() < 1e-7
    # the linear part is independent of the truncation degree
    assert np.abs(_dd(case, 5).coeffs[:, basis(12, 5).block(1)] - lin).max() < 1e-14
    for lam in LAMS:
        assert np.abs(_sig(case, lam, 3).constant_term()).max() < 1e-14


# --------------------------------------------------------------------------------------------
# rigid motions and endpoint identities
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
def test_rigid_motion(case):
    d0 = CASES[case]
    p = _dd(case, 5)
    b = p.basis
    mask = _only_qa_mask(b)
    assert np.abs(p.coeffs[:, mask]).max() < 1e-13
    lin_qa = b.offsets[1] + np.arange(6)
    higher = mask & (b.degrees != 1)
    for lam in (*LAMS, 1.0):
        s = _sig(case, lam, 5)
        A = lie.Ad(lie.exp(-lam * d0))
        assert np.abs(s.coeffs[:, lin_qa] - A).max() < 1e-13
        assert np.abs(s.coeffs[:, higher]).max() < 1e-13


@pytest.mark.parametrize("case", list(CASES))
def test_endpoint_identities(case):
    d0 = CASES[case]
    qa, qb = O.endpoint_variables(d0, 5)
    s0 = _sig(case, 0.0, 5)
    s1 = _sig(case, 1.0, 5)
    assert np.abs(s0.coeffs - qa.coeffs).max() < 1e-11
    assert np.abs(s1.coeffs - qb.coeffs).max() < 1e-11


# --------------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------------


def test_matmul_matches_broadcast_product():
    b = basis(12, 3)
    rng = np.random.default_rng(0)
    A = Poly(b, rng.standard_normal((4, 3, b.size)))
    B = Poly(b, rng.standard_normal((3, 5, b.size)))
    ref = (A[..., :, :, None] * B[..., None, :, :]).sum(axis=-2)
    assert np.abs(O.matmul(A, B).coeffs - ref.coeffs).max() < 1e-12
    C = rng.standard_normal((5, 2))
    assert np.abs(O.matmul(B, C).coeffs - O.matmul(B, Poly.constant(b, C)).coeffs).max() < 1e-12
    C = rng.standard_normal((2, 4))
    assert np.abs(O.matmul(C, A).coeffs - O.matmul(Poly.constant(b, C), A).coeffs).max() < 1e-12


def test_scalar_functions_identities():
    b = basis(3, 6)
    z = Poly.variables(b)
    p = z[0] * 0.7 - z[1] * z[2] + z[2] * 0.3 + 0.8  # constant 0.8
    one = Poly.constant(b, 1.0)
    tol = 1e-13
    assert np.abs((O.reciprocal(p) * p - one).coeffs).max() < tol
    assert np.abs((O.sqrt(p) * O.sqrt(p) - p).coeffs).max() < tol
    assert np.abs((O.sin(p) * O.sin(p) + O.cos(p) * O.cos(p) - one).coeffs).max() < tol
    assert np.abs((O.sin(p * 2.0) - O.sin(p) * O.cos(p) * 2.0).coeffs).max() < tol
    assert np.abs((O.one_minus_cos(p) - (1.0 - O.cos(p))).coeffs).max() < tol
    t = O.atan(p)
    assert np.abs((O.sin(t) * O.reciprocal(O.cos(t)) - p).coeffs).max() < tol
    # values near the expansion point
    zz = np.array([[1e-3, -2e-3, 1.5e-3]])
    pairs = [(O.sqrt, np.sqrt), (O.sin, np.sin), (O.cos, np.cos), (O.atan, np.arctan), (O.reciprocal, lambda x: 1 / x)]
    for f, g in pairs:
        assert abs(f(p)(zz)[0] - g(p(zz)[0])) < 1e-15


def _twist_poly(x0, degree=4, seed=3):
    b = basis(12, degree)
    rng = np.random.default_rng(seed)
    z = Poly.variables(b)
    return Poly.linear(b, 0.3 * rng.standard_normal((6, 12)), x0) + (z[:6] * z[6:]) * 0.1


@pytest.mark.parametrize("theta0", [0.0, 1e-6, 0.3, 1.0, 2.0])
def test_exp_log_branches(theta0):
    x = _twist_poly(np.r_[0.3, -0.2, 0.1, theta0 * U1])
    E = O.exp_twist(x)
    assert np.abs(E.constant_term() - lie.exp(x.constant_term())).max() < 1e-15
    # the branches agree where both apply
    if theta0 == 0.0:
        assert np.abs(O.exp_twist(x, O.Branch.EVEN).coeffs - E.coeffs).max() < 1e-14
        assert np.abs(O.log_pose(E, O.Branch.EVEN).coeffs - O.log_pose(E, O.Branch.SERIES).coeffs).max() < 1e-14
    if theta0 >= 1.0:
        for m in (O.Branch.EVEN, O.Branch.TRIG):
            assert np.abs(O.exp_twist(x, m).coeffs - E.coeffs).max() < 1e-13
            assert np.abs(O.log_pose(E, m).coeffs - x.coeffs).max() < 1e-13
    # Log(Exp(x)) = x coefficient-wise
    assert np.abs(O.log_pose(E).coeffs - x.coeffs).max() < 1e-13


def test_oracle_is_independent_of_series_machinery():
    """The oracle uses only lie.exp, lie.log and lie.Ad (for constants), no BCH/dexp."""
    tree = ast.parse(inspect.getsource(O))
    used = {
        n.attr
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "lie"
    }
    assert used <= {"exp", "log", "Ad"}
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert imported <= {"annotations", "comb", "factorial", "lie", "Poly", "basis"}


def test_argument_checks():
    with pytest.raises(ValueError):
        O.oracle_delta_d(np.zeros(5), 3)
    with pytest.raises(ValueError):
        O.oracle_sigma(np.zeros(6), 0.5, 0)


@pytest.mark.parametrize("d0", [CASES["zero_rotation"], CASES["rotation_0.3"], np.r_[0.2, 0.1, 0.0, 2.0 * U2]])
def test_inverse_identity(d0):
    """Coefficient-wise ``d(qa, qb) = -Log[Exp(-qb) Exp(-d0) Exp(qa)]`` (the inverse product)."""
    qa, qb = O.endpoint_variables(d0, 4)
    M_inv = O.matmul(O.matmul(O.exp_nilpotent(O.hat(-qb)), lie.exp(-d0)), O.exp_nilpotent(O.hat(qa)))
    other = -O.log_pose(M_inv) - d0
    dd = O.oracle_delta_d(d0, 4)
    assert np.abs(other.constant_term()).max() < 1e-14
    assert np.abs(dd.coeffs[:, 1:] - other.coeffs[:, 1:]).max() < 1e-12


def test_exp_nilpotent_inverse():
    """``Exp(X) Exp(-X) = I`` coefficient-wise, and the series equals the Rodrigues form."""
    x = _twist_poly(np.zeros(6))
    E = O.exp_nilpotent(O.hat(x))
    P = O.matmul(E, O.exp_nilpotent(O.hat(-x)))
    assert np.abs(P.coeffs - O.eye(x.basis, 4).coeffs).max() < 1e-14
    assert np.abs(O.exp_twist(x, O.Branch.EVEN).coeffs - E.coeffs).max() < 1e-14
