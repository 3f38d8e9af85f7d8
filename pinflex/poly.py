"""Truncated multivariate polynomials (a small, vectorized truncated power-series algebra).

A :class:`Poly` is an array-valued polynomial in ``n`` real variables, truncated at total degree
``N``: every product is projected by ``Pi_{<=N}`` (the paper's notation for total-degree
projection). Coefficients are stored densely on a graded monomial basis
(:class:`MonomialBasis`), so a polynomial map ``R^n -> R^(shape)`` is one array
``coeffs`` of shape ``shape + (M,)``. Products, compositions, derivatives and evaluation are
vectorized over the value shape and over evaluation points; no per-monomial Python loops.

This is what the finite-order element cards (eq:finite_cards) are made of, and what the
reduction substitutes nodal coordinates ``x(q)`` into (:meth:`Poly.compose`).
"""

from __future__ import annotations

from functools import lru_cache
from math import comb
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from .kernels import kernel

__all__ = ["MonomialBasis", "basis", "Poly", "bilinear", "stack"]


@kernel("i1 i1 f2 f2")
def monomials_kernel(pred, var, zt, out):
    """``out[m] = out[pred[m]] * zt[var[m]]`` in the graded order (``pred[m] < m``), ``out[0] = 1``."""
    for p in range(zt.shape[1]):
        out[0, p] = 1.0
    for m in range(1, out.shape[0]):
        a, v = pred[m], var[m]
        for p in range(zt.shape[1]):
            out[m, p] = out[a, p] * zt[v, p]


class MonomialBasis:
    """Monomials ``z^alpha`` in ``nvars`` variables with ``|alpha| <= degree``, graded order.

    Within each degree block monomials are ordered reverse-lexicographically by exponent
    (``z_0^k`` first). Index 0 is the constant monomial.

    Attributes
    ----------
    exponents : ndarray, shape (M, nvars)
    degrees : ndarray, shape (M,)
    offsets : ndarray, shape (degree + 2,)
        Monomials of degree ``k`` occupy ``offsets[k]:offsets[k+1]``.
    pred, var : ndarray, shape (M,)
        ``z^alpha = z^(alpha - e_var) * z_var`` with ``pred`` the index of ``alpha - e_var``
        (``var`` is the first variable with a nonzero exponent); ``-1`` for the constant.
    """

    def __init__(self, nvars: int, degree: int):
        if nvars < 1 or degree < 0:
            raise ValueError(f"invalid monomial basis: nvars={nvars}, degree={degree}")
        if nvars * np.log2(degree + 1) > 62:
            raise ValueError(
                f"monomial basis with nvars={nvars}, degree={degree} exceeds the int64 exponent keys "
                "((degree+1)^nvars must stay below 2^62)"
            )
        self.nvars = int(nvars)
        self.degree = int(degree)
        blocks = [np.zeros((1, nvars), dtype=np.int64)]
        for _ in range(degree):
            prev = blocks[-1]
            # all alpha of the next degree as prev + e_i, deduplicated, in reverse-lex order
            cand = (prev[:, None, :] + np.eye(nvars, dtype=np.int64)[None, :, :]).reshape(-1, nvars)
            cand = np.unique(cand, axis=0)[::-1]
            blocks.append(cand)
        self.exponents = np.concatenate(blocks, axis=0)
        self.size = len(self.exponents)
        assert self.size == comb(nvars + degree, degree)
        self.degrees = self.exponents.sum(axis=1)
        self.offsets = np.concatenate([[0], np.cumsum([len(b) for b in blocks])])
        self._radix = degree + 1
        self._weights = self._radix ** np.arange(nvars, dtype=np.int64)
        keys = self.exponents @ self._weights
        self._order = np.argsort(keys)
        self._sorted_keys = keys[self._order]
        var = np.argmax(self.exponents > 0, axis=1)
        var[0] = -1
        self.var = var
        pe = self.exponents.copy()
        pe[np.arange(1, self.size), var[1:]] -= 1
        self.pred = np.concatenate([[-1], self.index(pe[1:])])
        self._tables: dict[tuple[int, int], tuple[sp.csr_matrix, int, int]] = {}
        self._deriv: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __repr__(self) -> str:
        return f"MonomialBasis(nvars={self.nvars}, degree={self.degree}, size={self.size})"

    def __reduce__(self):
        # a pickled polynomial comes back on the shared basis (arithmetic requires the same object)
        return (basis, (self.nvars, self.degree))

    def block(self, k: int) -> slice:
        """Slice of the monomials of total degree ``k``."""
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))

    def index(self, exponents: np.ndarray) -> np.ndarray:
        """Indices of monomials given by exponent rows ``(..., nvars)``; all must be in the basis."""
        exponents = np.asarray(exponents, dtype=np.int64)
        if np.any(exponents < 0) or np.any(exponents.sum(axis=-1) > self.degree):
            raise ValueError("exponent outside the truncated basis")
        keys = exponents @ self._weights
        pos = np.searchsorted(self._sorted_keys, keys)
        return self._order[pos]

    def product_table(self, da: int, db: int) -> sp.csr_matrix:
        """Sparse map from the outer product of degree blocks ``da`` x ``db`` to block ``da+db``."""
        key = (da, db)
        if key not in self._tables:
            ea = self.exponents[self.block(da)]
            eb = self.exponents[self.block(db)]
            prod = (ea[:, None, :] + eb[None, :, :]).reshape(-1, self.nvars)
            k = self.index(prod) - self.offsets[da + db]
            n_out = int(self.offsets[da + db + 1] - self.offsets[da + db])
            S = sp.csr_matrix((np.ones(len(k)), (np.arange(len(k)), k)), shape=(len(k), n_out))
            self._tables[key] = S
        return self._tables[key]

    def product_table_t(self, da: int, db: int) -> sp.csr_matrix:
        """The transpose of :meth:`product_table` in CSR form (block ``da+db`` rows, pair columns)."""
        key = ("T", da, db)
        if key not in self._tables:
            self._tables[key] = self.product_table(da, db).T.tocsr()
        return self._tables[key]

    def derivative_map(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(src, dst, factor)`` with ``d/dz_i z^src = factor * z^dst``."""
        if i not in self._deriv:
            src = np.nonzero(self.exponents[:, i] > 0)[0]
            e = self.exponents[src].copy()
            factor = e[:, i].astype(float)
            e[:, i] -= 1
            self._deriv[i] = (src, self.index(e), factor)
        return self._deriv[i]

    def monomials(self, z: np.ndarray) -> np.ndarray:
        """Values of all monomials at points ``z`` ``(P, nvars)``; returns ``(M, P)`` (monomial-major)."""
        zt = np.require(np.asarray(z, dtype=float).T, np.float64, ("C", "W"))
        out = np.empty((self.size, zt.shape[1]))
        monomials_kernel(self.pred, self.var, zt, out)
        return out


@lru_cache(maxsize=None)
def basis(nvars: int, degree: int) -> MonomialBasis:
    """Shared (cached) :class:`MonomialBasis` for ``nvars`` variables truncated at ``degree``."""
    return MonomialBasis(nvars, degree)


class Poly:
    """Array-valued truncated polynomial ``z in R^n -> R^shape`` on a :class:`MonomialBasis`.

    Parameters
    ----------
    basis : MonomialBasis
    coeffs : ndarray, shape ``shape + (basis.size,)``

    Arithmetic (``+ - *`` and scalar ``/``) broadcasts over the value shape like NumPy and
    truncates products at ``basis.degree``.
    """

    __slots__ = ("basis", "coeffs")
    __array_priority__ = 100.0

    def __init__(self, basis: MonomialBasis, coeffs: np.ndarray):
        coeffs = np.asarray(coeffs, dtype=float)
        if coeffs.shape[-1:] != (basis.size,):
            raise ValueError(f"coefficient array {coeffs.shape} does not end with basis size {basis.size}")
        self.basis = basis
        self.coeffs = coeffs

    # ---- constructors --------------------------------------------------------------------
    @classmethod
    def zeros(cls, basis: MonomialBasis, shape: tuple[int, ...] = ()) -> "Poly":
        return cls(basis, np.zeros(tuple(shape) + (basis.size,)))

    @classmethod
    def constant(cls, basis: MonomialBasis, value) -> "Poly":
        value = np.asarray(value, dtype=float)
        c = np.zeros(value.shape + (basis.size,))
        c[..., 0] = value
        return cls(basis, c)

    @classmethod
    def variables(cls, basis: MonomialBasis) -> "Poly":
        """The identity map ``z -> z`` (shape ``(nvars,)``)."""
        c = np.zeros((basis.nvars, basis.size))
        c[np.arange(basis.nvars), basis.offsets[1] + np.arange(basis.nvars)] = 1.0
        return cls(basis, c)

    @classmethod
    def linear(cls, basis: MonomialBasis, A: np.ndarray, b=None) -> "Poly":
        """Affine map ``z -> A z + b`` with ``A`` of shape ``shape + (nvars,)``."""
        A = np.asarray(A, dtype=float)
        c = np.zeros(A.shape[:-1] + (basis.size,))
        c[..., basis.block(1)] = A
        if b is not None:
            c[..., 0] = b
        return cls(basis, c)

    # ---- structure -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        return self.coeffs.shape[:-1]

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, idx) -> "Poly":
        if not isinstance(idx, tuple):
            idx = (idx,)
        if any(i is Ellipsis for i in idx):
            idx = idx + (slice(None),)
        return Poly(self.basis, self.coeffs[idx])

    def reshape(self, *shape) -> "Poly":
        if len(shape) == 1 and isinstance(shape[0], tuple):
            shape = shape[0]
        return Poly(self.basis, self.coeffs.reshape(tuple(shape) + (self.basis.size,)))

    def copy(self) -> "Poly":
        return Poly(self.basis, self.coeffs.copy())

    def degree_range(self) -> tuple[int, int]:
        """Lowest and highest total degree with a nonzero coefficient (``(N+1, -1)`` if zero)."""
        b = self.basis
        c = self.coeffs.reshape(-1, b.size)
        nz = [np.any(c[:, b.block(k)] != 0.0) for k in range(b.degree + 1)]
        ks = [k for k, f in enumerate(nz) if f]
        return (ks[0], ks[-1]) if ks else (b.degree + 1, -1)

    def homogeneous(self, k: int) -> "Poly":
        """The homogeneous part of degree ``k``."""
        c = np.zeros_like(self.coeffs)
        s = self.basis.block(k)
        c[..., s] = self.coeffs[..., s]
        return Poly(self.basis, c)

    def truncate(self, degree: int) -> "Poly":
        """``Pi_{<=degree}``: drop all terms of total degree above ``degree``."""
        c = self.coeffs.copy()
        c[..., self.basis.offsets[min(degree, self.basis.degree) + 1] :] = 0.0
        return Poly(self.basis, c)

    def on_basis(self, other: "MonomialBasis") -> "Poly":
        """The same polynomial on a basis of the same variables and another degree: ``Pi_{<=other.degree}``
        of it going down, zero terms above its own degree going up.

        Exact because the graded order of a lower degree is a prefix of a higher one's.
        """
        if other.nvars != self.basis.nvars:
            raise ValueError(f"cannot move a polynomial in {self.basis.nvars} variables onto {other}")
        c = np.zeros(self.shape + (other.size,))
        n = min(other.size, self.basis.size)
        c[..., :n] = self.coeffs[..., :n]
        return Poly(other, c)

    def constant_term(self) -> np.ndarray:
        return self.coeffs[..., 0]

    # ---- arithmetic ----------------------------------------------------------------------
    def _coerce(self, other) -> "Poly":
        if isinstance(other, Poly):
            if other.basis is not self.basis:
                raise ValueError(f"polynomials on different bases: {self.basis} and {other.basis}")
            return other
        return Poly.constant(self.basis, other)

    def __add__(self, other) -> "Poly":
        o = self._coerce(other)
        return Poly(self.basis, self.coeffs + o.coeffs)

    __radd__ = __add__

    def __sub__(self, other) -> "Poly":
        o = self._coerce(other)
        return Poly(self.basis, self.coeffs - o.coeffs)

    def __rsub__(self, other) -> "Poly":
        o = self._coerce(other)
        return Poly(self.basis, o.coeffs - self.coeffs)

    def __neg__(self) -> "Poly":
        return Poly(self.basis, -self.coeffs)

    def __mul__(self, other) -> "Poly":
        if isinstance(other, Poly):
            return _mul(self, self._coerce(other))
        other = np.asarray(other, dtype=float)
        return Poly(self.basis, self.coeffs * other[..., None])

    def __rmul__(self, other) -> "Poly":
        other = np.asarray(other, dtype=float)
        return Poly(self.basis, self.coeffs * other[..., None])

    def __truediv__(self, other) -> "Poly":
        if isinstance(other, Poly):
            raise TypeError("division by a polynomial: compose with the reciprocal series via Poly.power_series")
        other = np.asarray(other, dtype=float)
        return Poly(self.basis, self.coeffs / other[..., None])

    def transform(self, A: np.ndarray) -> "Poly":
        """Apply a constant matrix to the last value axis: ``y_i = A_ij p_j``.

        ``A`` has shape ``(..., m, k)`` broadcasting against ``self.shape[:-1]``; ``self.shape[-1] == k``.
        """
        A = np.asarray(A, dtype=float)
        return Poly(self.basis, np.einsum("...ij,...jm->...im", A, self.coeffs))

    def sum(self, axis: int = -1) -> "Poly":
        ax = axis - 1 if axis < 0 else axis
        return Poly(self.basis, self.coeffs.sum(axis=ax))

    def power_series(self, coeffs: Sequence[float]) -> "Poly":
        """``sum_k coeffs[k] * (self - c0)^k`` where ``c0`` is the constant term.

        The univariate Taylor coefficients ``coeffs[k] = f^(k)(c0)/k!`` of a function ``f`` give
        ``f(self)`` in the truncated algebra (the composition rule of truncated power series).
        Terms beyond ``basis.degree`` are not needed since ``self - c0`` has no constant part.
        """
        delta = self - self.constant_term()
        out = Poly.constant(self.basis, np.zeros(self.shape)) + coeffs[0]
        term = None
        for k in range(1, min(len(coeffs), self.basis.degree + 1)):
            term = delta if term is None else term * delta
            out = out + term * coeffs[k]
        return out

    # ---- calculus and evaluation ---------------------------------------------------------
    def derivative(self, i: int) -> "Poly":
        """Partial derivative with respect to variable ``i`` (degree drops by one).

        Parameters
        ----------
        i : int
            Variable index, ``0 <= i < nvars``.

        Returns
        -------
        Poly
            Same basis and shape.
        """
        if not 0 <= int(i) < self.basis.nvars:
            raise ValueError(f"variable index {i} outside 0..{self.basis.nvars - 1}")
        src, dst, factor = self.basis.derivative_map(int(i))
        c = np.zeros_like(self.coeffs)
        c[..., dst] = self.coeffs[..., src] * factor
        return Poly(self.basis, c)

    def jacobian(self) -> "Poly":
        """All partial derivatives as one polynomial map of shape ``self.shape + (nvars,)``.

        Evaluate it at points ``z`` for the Jacobian matrices ``(..., *shape, nvars)``; contract
        with a direction for the directional action (eq:action_order).
        """
        return stack([self.derivative(i) for i in range(self.basis.nvars)], axis=-1)

    def __call__(self, z: np.ndarray, *, chunk: int | None = None) -> np.ndarray:
        """Evaluate at points, batched.

        Parameters
        ----------
        z : ndarray, shape (..., nvars)
        chunk : int, optional
            Points per block of the monomial table (default keeps it near 16 MB).

        Returns
        -------
        ndarray, shape (..., *self.shape)
        """
        z = np.asarray(z, dtype=float)
        if z.shape[-1] != self.basis.nvars:
            raise ValueError(f"points have {z.shape[-1]} coordinates, polynomial has {self.basis.nvars} variables")
        lead = z.shape[:-1]
        zf = z.reshape(-1, self.basis.nvars)
        C = self.coeffs.reshape(-1, self.basis.size)
        out = np.empty((zf.shape[0], C.shape[0]))
        if chunk is None:  # keep the monomial table near 16 MB
            chunk = max(64, (1 << 21) // self.basis.size)
        for s in range(0, zf.shape[0], chunk):
            out[s : s + chunk] = (C @ self.basis.monomials(zf[s : s + chunk])).T
        return out.reshape(lead + self.shape)

    def compose(self, inner: "Poly") -> "Poly":
        """Substitute ``z = inner(w)``: returns ``Pi_{<=N}`` of ``self(inner(w))`` on ``inner.basis``.

        Parameters
        ----------
        inner : Poly, shape (nvars,)
            The substituted map (e.g. nodal coordinates ``x(q)`` of the reduction).

        Returns
        -------
        Poly
            Shape ``self.shape`` on ``inner.basis``.

        Notes
        -----
        The result is exact through the degree of
        ``inner.basis`` when ``inner`` has no constant term (the usual case: the reduction's
        ``x(q)``); with a constant term, the truncation of ``self`` at its own degree applies.
        """
        if inner.shape != (self.basis.nvars,):
            raise ValueError(f"inner map has shape {inner.shape}, expected ({self.basis.nvars},)")
        b = self.basis
        ib = inner.basis
        mons = np.zeros((b.size, ib.size))
        mons[0, 0] = 1.0
        for k in range(1, b.degree + 1):
            blk = b.block(k)
            left = Poly(ib, mons[b.pred[blk]])
            right = Poly(ib, inner.coeffs[b.var[blk]])
            mons[blk] = _mul(left, right).coeffs
        return Poly(ib, self.coeffs @ mons)

    def __repr__(self) -> str:
        lo, hi = self.degree_range()
        return f"Poly(shape={self.shape}, nvars={self.basis.nvars}, degree<={self.basis.degree}, nonzero degrees {lo}..{hi})"


def _mul(f: Poly, g: Poly) -> Poly:
    """Truncated product with broadcasting over value shapes."""
    b = f.basis
    shape = np.broadcast_shapes(f.shape, g.shape)
    F = np.broadcast_to(f.coeffs, shape + (b.size,)).reshape(-1, b.size)
    G = np.broadcast_to(g.coeffs, shape + (b.size,)).reshape(-1, b.size)
    out = np.zeros((F.shape[0], b.size))
    flo, fhi = f.degree_range()
    glo, ghi = g.degree_range()
    FT, GT = np.ascontiguousarray(F.T), np.ascontiguousarray(G.T)  # (size, rows): contiguous outer products
    for da in range(flo, fhi + 1):
        Fa = FT[b.block(da)]
        for db in range(glo, min(ghi, b.degree - da) + 1):
            Gb = GT[b.block(db)]
            outer = (Fa[:, None, :] * Gb[None, :, :]).reshape(-1, F.shape[0])  # (pairs, rows)
            out[:, b.block(da + db)] += (b.product_table_t(da, db) @ outer).T
    return Poly(b, out.reshape(shape + (b.size,)))


def bilinear(x: Poly, y: Poly, structure: np.ndarray) -> Poly:
    """Bilinear form of vector polynomials: ``out_c = sum_ab structure[c, a, b] x_a y_b``.

    ``x`` and ``y`` have shapes ``(..., a)`` and ``(..., b)``; e.g. the se(3) bracket with the
    structure constants of :func:`pinflex.lie.bracket`.
    """
    nz = np.nonzero(np.any(structure != 0.0, axis=0))
    a_idx, b_idx = nz
    prods = _mul(x[..., a_idx], y[..., b_idx])  # shape (..., npairs)
    S = structure[:, a_idx, b_idx]  # (c, npairs)
    return Poly(x.basis, np.einsum("cp,...pm->...cm", S, prods.coeffs))


def stack(polys: Sequence[Poly], axis: int = 0) -> Poly:
    """Stack polynomials on one basis along a new value axis."""
    b = polys[0].basis
    if any(p.basis is not b for p in polys):
        raise ValueError("cannot stack polynomials on different bases")
    ax = axis if axis >= 0 else axis - 1
    return Poly(b, np.stack([p.coeffs for p in polys], axis=ax))
