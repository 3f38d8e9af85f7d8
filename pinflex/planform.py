"""Lifting-surface reference geometry from planform data (stations, chords, sweep, dihedral, twist, camber).

Frame and parameters. Everything is expressed in the component frame: ``x`` streamwise aft, ``y`` spanwise
from root to tip (for a right wing), ``z`` up; lengths in metres, angles given in degrees. A surface has
``k >= 2`` spanwise stations and ``k - 1`` patches; patch ``j`` spans stations ``j`` and ``j + 1``. On a patch
the surface parameters are the chord fraction ``u`` (``u = 0`` leading edge, ``u = 1`` trailing edge) and the
spanwise fraction ``v`` (``v = 0`` at station ``j``, ``v = 1`` at station ``j + 1``).

Stations. The untwisted leading edges are built outward from the root::

    LE_0     = origin
    LE_{j+1} = LE_j + (y_{j+1} - y_j) * (tan(sweep_j), 1, tan(dihedral_j))

so only differences of the station coordinates ``y`` matter (the root leading edge sits at ``origin`` whatever
``y_0`` is), ``y`` is the projected (horizontal) span and sweep and dihedral are those of the leading edge of
each patch. The reference point of station ``j`` (the point about which the section twists, e.g. the quarter
chord for ``x_ref = 0.25``) is ``P_j = LE_j + (x_ref c_j, 0, 0)``; twist does not move it.

Surface. Inside patch ``j`` the leading edge ``LE(v)``, the chord ``c(v)``, the twist ``theta(v)`` (radians,
nose-up positive) and, for per-station cambers, the mean-line ordinate ``zc(u, v)`` are interpolated linearly
in ``v`` between the two stations, always in the form ``(1 - v) a_j + v a_{j+1}``. With the untwisted
reference point ``Pu(v) = LE(v) + (x_ref c(v), 0, 0)`` the surface point is::

    X0(u, v) = Pu(v) + R_y(theta(v)) @ ((u - x_ref) c(v), 0, zc(u, v) c(v)),

    R_y(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]     (right-handed rotation about +y)

``R_y(a) @ (-1, 0, 0) = (-cos a, 0, sin a)``: a positive (nose-up) twist raises the leading edge and lowers
the trailing edge. The reference axis ``Pu(v)`` is straight inside each patch and ``X0(x_ref, v) = Pu(v)``
wherever the camber ordinate vanishes. :meth:`Planform.leading_edges` returns the untwisted construction
points ``LE_j``; the leading edge of a twisted section is ``X0(0, v)``.

Patches share edges exactly: ``X0(patch j, u, v = 1) == X0(patch j + 1, u, v = 0)`` bit for bit, because
``(1 - 1) a_j + 1 a_{j+1}`` and ``1 a_{j+1} + 0 a_{j+2}`` both reduce to the station value ``a_{j+1}`` and the
rest of the formula is the same. The tangents ``X0_u`` and ``X0_v`` are the exact analytic derivatives of
``X0`` (including ``dc/dv``, ``dtheta/dv``, the camber interpolation and the chain through ``R_y``).

Extension. ``u`` and ``v`` must be finite; values outside ``[0, 1]`` are accepted and evaluate the analytic
extension of the patch (linear in ``v``; in ``u`` the fore branch of the NACA mean line continues below 0 and
the aft branch beyond 1). Use it for small overshoots only; it is not a model of anything beyond the patch.

Camber. :class:`Camber` holds a NACA 4-digit code of which only the mean line is used (maximum camber
``m = d1 / 100`` at ``p = d2 / 10`` chords); ordinates are per unit chord.

Panel grids. :meth:`Planform.grid` gives node parameters with a :class:`Spacing` in each direction:
``UNIFORM`` ``t_i = i / n``; ``COSINE`` ``t_i = (1 - cos(pi i / n)) / 2`` (clustered at both ends, the usual
chordwise choice); ``HALF_COSINE`` ``t_i = sin(pi i / (2 n))`` (clustered at ``t = 1``: toward the tip
spanwise, toward the trailing edge chordwise).
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

__all__ = ["PlanformError", "Spacing", "Camber", "Planform"]

_MAX_ANGLE_DEG = 89.0


class PlanformError(InputError):
    """Invalid planform data or query (the message names the surface, the field or parameter, the station or
    patch index and the bad value)."""


# --------------------------------------------------------------------------------------------
# spacing
# --------------------------------------------------------------------------------------------


class Spacing(enum.Enum):
    """Node distribution of ``n`` intervals on ``[0, 1]`` (see the module docstring)."""

    UNIFORM = "uniform"
    COSINE = "cosine"
    HALF_COSINE = "half_cosine"

    def nodes(self, n: int) -> np.ndarray:
        """Node parameters ``t_0 = 0 < t_1 < ... < t_n = 1``.

        Parameters
        ----------
        n : int
            Number of intervals, ``>= 1``.

        Returns
        -------
        ndarray, shape (n + 1,)
            ``UNIFORM``: ``i / n``; ``COSINE``: ``(1 - cos(pi i / n)) / 2``; ``HALF_COSINE``:
            ``sin(pi i / (2 n))``. The end values are exactly 0 and 1.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise PlanformError(f"spacing {self.value!r}: number of intervals must be an integer >= 1, got {n!r}")
        i = np.arange(n + 1, dtype=float)
        if self is Spacing.UNIFORM:
            t = i / n
        elif self is Spacing.COSINE:
            t = 0.5 * (1.0 - np.cos(np.pi * i / n))
        else:
            t = np.sin(0.5 * np.pi * i / n)
        t[0], t[-1] = 0.0, 1.0
        return t


# --------------------------------------------------------------------------------------------
# camber
# --------------------------------------------------------------------------------------------


def _mean_line(m: np.ndarray, p: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NACA 4-digit mean line ``(z, dz/dx)`` per unit chord, broadcasting ``m``, ``p`` and ``x``.

    Fore branch (``x < p``): ``z = m / p^2 (2 p x - x^2)``; aft branch (``x >= p``):
    ``z = m / (1 - p)^2 (1 - 2 p + 2 p x - x^2)``. Rows with ``m == 0`` are flat whatever ``p`` is.
    """
    m, p, x = np.broadcast_arrays(np.asarray(m, dtype=float), np.asarray(p, dtype=float), np.asarray(x, dtype=float))
    ps = np.where(m > 0.0, p, 0.5)  # keeps the flat rows (p may be 0) away from a division by zero
    fore = x < ps
    den = np.where(fore, ps * ps, (1.0 - ps) ** 2)
    poly = np.where(fore, 0.0, 1.0 - 2.0 * ps) + (2.0 * ps - x) * x
    return m / den * poly, 2.0 * m / den * (ps - x)


@dataclass(frozen=True)
class Camber:
    """Section mean line from a NACA 4-digit code (only the camber digits are used).

    Attributes
    ----------
    naca : str
        Four decimal digits ``d1 d2 d3 d4``: maximum camber ``m = d1 / 100`` (per unit chord) at the chord
        fraction ``p = d2 / 10``; the thickness digits ``d3 d4`` are ignored. ``"0000"`` (or any ``m = 0``)
        is a flat mean line; ``m > 0`` requires ``0 < p < 1``.
    """

    naca: str = "0000"

    def __post_init__(self):
        if not isinstance(self.naca, str) or re.fullmatch(r"[0-9]{4}", self.naca) is None:
            raise PlanformError(f"camber naca must be a string of 4 decimal digits, got {self.naca!r}")
        if self.m > 0.0 and not 0.0 < self.p < 1.0:
            raise PlanformError(
                f"camber naca {self.naca!r}: a cambered mean line (m = {self.m}) needs 0 < p < 1, got p = {self.p}"
            )

    @property
    def m(self) -> float:
        """Maximum camber per unit chord, ``d1 / 100``."""
        return int(self.naca[0]) / 100.0

    @property
    def p(self) -> float:
        """Chord fraction of the maximum camber, ``d2 / 10``."""
        return int(self.naca[1]) / 10.0

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        bad = ~np.isfinite(x)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise PlanformError(f"camber naca {self.naca!r}: chord fraction x must be finite, got {x[idx]} at {idx}")
        return x

    def z(self, x) -> np.ndarray:
        """Mean-line ordinate per unit chord.

        Parameters
        ----------
        x : array_like, shape (...)
            Chord fraction (0 leading edge, 1 trailing edge), finite; outside ``[0, 1]`` the fore / aft
            polynomial branch is extended.

        Returns
        -------
        ndarray, shape (...)
            ``z / c``; ``z(0) = z(1) = 0`` and ``z(p) = m``.
        """
        return _mean_line(self.m, self.p, self._check(x))[0]

    def dz(self, x) -> np.ndarray:
        """Mean-line slope ``d(z/c) / d(x/c)``, shape of ``x`` (continuous, zero at ``x = p``)."""
        return _mean_line(self.m, self.p, self._check(x))[1]


# --------------------------------------------------------------------------------------------
# planform
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Stations:
    """Station arrays derived from a :class:`Planform` (read-only)."""

    le: np.ndarray  # (k, 3) untwisted leading edges (m)
    chord: np.ndarray  # (k,) (m)
    theta: np.ndarray  # (k,) twist (rad)
    cam_m: np.ndarray | None  # (k,) per-station camber m, None for one camber
    cam_p: np.ndarray | None  # (k,)


def _freeze(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Planform:
    """Piecewise-linear lifting surface described by spanwise stations (geometry in the module docstring).

    Attributes
    ----------
    name : str
        Surface name, used in error messages.
    y : tuple of float, shape (k,)
        Span coordinates of the stations (m), strictly increasing, ``k >= 2``; only differences matter.
    chord : tuple of float, shape (k,)
        Chords (m), ``> 0``.
    sweep_deg : float or tuple of float, shape (k - 1,)
        Leading-edge sweep of each patch (degrees, positive aft), ``|.| < 89``; a scalar applies to all.
    dihedral_deg : float or tuple of float, shape (k - 1,)
        Dihedral of each patch (degrees, positive tip up), ``|.| < 89``; a scalar applies to all.
    twist_deg : float or tuple of float, shape (k,)
        Twist of each station about its reference point (degrees, nose-up positive); a scalar applies to all.
    camber : Camber or tuple of Camber, shape (k,)
        One mean line for the whole surface, or one per station (ordinate interpolated linearly in ``v``).
    x_ref : float
        Reference-axis (twist-axis) location as a chord fraction in ``[0, 1]``.
    origin : tuple of float, shape (3,)
        Root leading edge ``LE_0`` (m).

    Sequences are stored as tuples of float; invalid data raises :class:`PlanformError`.
    """

    name: str
    y: tuple[float, ...]
    chord: tuple[float, ...]
    sweep_deg: float | tuple[float, ...] = 0.0
    dihedral_deg: float | tuple[float, ...] = 0.0
    twist_deg: float | tuple[float, ...] = 0.0
    camber: Camber | tuple[Camber, ...] = Camber()
    x_ref: float = 0.25
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _st: _Stations = field(init=False, repr=False, compare=False)

    # ---------------------------------------------------------------- validation

    def _err(self, msg: str) -> PlanformError:
        return PlanformError(f"planform {self.name!r}: {msg}")

    def _vector(self, fname: str, value, length: int | None, scalar_ok: bool, what: str) -> np.ndarray:
        """``value`` as a finite float array: shape ``(length,)`` or, with ``scalar_ok``, a 0-d array."""
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise self._err(f"{fname} must be {what}, got {value!r}") from None
        if a.ndim == 0 and scalar_ok:
            if not np.isfinite(a):
                raise self._err(f"{fname} must be finite, got {float(a)!r}")
            return a
        if a.ndim != 1 or (length is not None and a.shape[0] != length):
            raise self._err(f"{fname} must be {what}, got shape {a.shape}: {value!r}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise self._err(f"{fname}[{bad[0]}] must be finite, got {float(a[bad[0]])!r}")
        return a

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise PlanformError(f"planform name must be a non-empty string, got {self.name!r}")
        y = self._vector("y", self.y, None, False, "a sequence of k >= 2 station span coordinates")
        k = y.shape[0]
        if k < 2:
            raise self._err(f"y needs k >= 2 stations, got {k}: {self.y!r}")
        dy = np.diff(y)
        bad = np.flatnonzero(~(dy > 0.0))
        if bad.size:
            j = int(bad[0])
            raise self._err(
                f"y must be strictly increasing, got y[{j}] = {float(y[j])!r} and y[{j + 1}] = {float(y[j + 1])!r}"
            )
        chord = self._vector("chord", self.chord, k, False, f"a sequence of k = {k} chords")
        bad = np.flatnonzero(~(chord > 0.0))
        if bad.size:
            raise self._err(f"chord[{bad[0]}] must be > 0, got {float(chord[bad[0]])!r}")

        angles = {}
        for fname, n, what in (
            ("sweep_deg", k - 1, f"a scalar or a sequence of k - 1 = {k - 1} patch angles"),
            ("dihedral_deg", k - 1, f"a scalar or a sequence of k - 1 = {k - 1} patch angles"),
        ):
            a = self._vector(fname, getattr(self, fname), n, True, what)
            full = np.broadcast_to(a, (n,))
            bad = np.flatnonzero(~(np.abs(full) < _MAX_ANGLE_DEG))
            if bad.size:
                where = f"{fname}[{bad[0]}]" if a.ndim else fname
                raise self._err(f"{where} must satisfy |.| < {_MAX_ANGLE_DEG:g} deg, got {float(full[bad[0]])!r}")
            angles[fname] = a
        twist = self._vector("twist_deg", self.twist_deg, k, True, f"a scalar or a sequence of k = {k} station twists")

        camber = self.camber
        if isinstance(camber, Camber):
            cam_m = cam_p = None
        else:
            if not isinstance(camber, (tuple, list)) or len(camber) != k:
                raise self._err(f"camber must be a Camber or a sequence of k = {k} Camber, got {camber!r}")
            for i, cb in enumerate(camber):
                if not isinstance(cb, Camber):
                    raise self._err(f"camber[{i}] must be a Camber (e.g. Camber('2412')), got {cb!r}")
            camber = tuple(camber)
            cam_m = _freeze(np.array([cb.m for cb in camber]))
            cam_p = _freeze(np.array([cb.p for cb in camber]))

        try:
            x_ref = float(self.x_ref)
        except (TypeError, ValueError):
            raise self._err(f"x_ref must be a chord fraction in [0, 1], got {self.x_ref!r}") from None
        if not 0.0 <= x_ref <= 1.0:
            raise self._err(f"x_ref must be a chord fraction in [0, 1], got {x_ref!r}")
        origin = self._vector("origin", self.origin, 3, False, "a point (x, y, z)")

        def store(a: np.ndarray):
            return float(a) if a.ndim == 0 else tuple(float(t) for t in a)

        object.__setattr__(self, "y", store(y))
        object.__setattr__(self, "chord", store(chord))
        object.__setattr__(self, "sweep_deg", store(angles["sweep_deg"]))
        object.__setattr__(self, "dihedral_deg", store(angles["dihedral_deg"]))
        object.__setattr__(self, "twist_deg", store(twist))
        object.__setattr__(self, "camber", camber)
        object.__setattr__(self, "x_ref", x_ref)
        object.__setattr__(self, "origin", store(origin))

        step = np.empty((k - 1, 3))
        step[:, 0] = dy * np.tan(np.deg2rad(np.broadcast_to(angles["sweep_deg"], (k - 1,))))
        step[:, 1] = dy
        step[:, 2] = dy * np.tan(np.deg2rad(np.broadcast_to(angles["dihedral_deg"], (k - 1,))))
        le = np.cumsum(np.concatenate([origin[None, :], step], axis=0), axis=0)  # LE_{j+1} = LE_j + step_j
        theta = np.deg2rad(np.broadcast_to(twist, (k,))).astype(float)
        st = _Stations(le=_freeze(le), chord=_freeze(chord), theta=_freeze(theta), cam_m=cam_m, cam_p=cam_p)
        object.__setattr__(self, "_st", st)

    # ---------------------------------------------------------------- stations

    @property
    def n_stations(self) -> int:
        """Number of stations ``k``."""
        return len(self.y)

    @property
    def n_patches(self) -> int:
        """Number of patches ``k - 1``."""
        return len(self.y) - 1

    def leading_edges(self) -> np.ndarray:
        """Untwisted station leading edges ``LE_j`` (m), shape ``(k, 3)`` (a fresh array)."""
        return self._st.le.copy()

    def reference_points(self) -> np.ndarray:
        """Station reference (twist-axis) points ``P_j = LE_j + (x_ref c_j, 0, 0)`` (m), shape ``(k, 3)``.

        Equal to :meth:`surface` at ``u = x_ref`` on the station wherever the camber ordinate there is zero.
        """
        P = self._st.le.copy()
        P[:, 0] += self.x_ref * self._st.chord
        return P

    # ---------------------------------------------------------------- evaluation

    def _check_patch(self, patch) -> np.ndarray:
        j = np.asarray(patch)
        if j.dtype.kind not in "iu":
            raise self._err(f"patch index must be an integer (array), got {patch!r} of dtype {j.dtype}")
        bad = (j < 0) | (j >= self.n_patches)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise self._err(f"patch index must be in [0, {self.n_patches - 1}], got {int(j[idx])}")
        return j.astype(np.intp)

    def _check_params(self, patch, u, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        j = self._check_patch(patch)
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        for pname, a in (("u", u), ("v", v)):
            bad = ~np.isfinite(a)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise self._err(f"surface parameter {pname} must be finite, got {a[idx]} at index {idx}")
        try:
            j, u, v = np.broadcast_arrays(j, u, v)
        except ValueError:
            raise self._err(
                f"patch, u and v must broadcast together, got shapes {j.shape}, {u.shape}, {v.shape}"
            ) from None
        return j, u, v

    def _camber(self, j, u, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camber ordinate ``zc``, ``d zc / du`` and ``d zc / dv`` per unit chord, each shape of ``u``."""
        st = self._st
        if st.cam_m is None:
            z, dz = _mean_line(self.camber.m, self.camber.p, u)
            return z, dz, np.zeros_like(u)
        z0, dz0 = _mean_line(st.cam_m[j], st.cam_p[j], u)
        z1, dz1 = _mean_line(st.cam_m[j + 1], st.cam_p[j + 1], u)
        w = 1.0 - v
        return w * z0 + v * z1, w * dz0 + v * dz1, z1 - z0

    def _evaluate(self, patch, u, v, tangents: bool):
        j, u, v = self._check_params(patch, u, v)
        st, xr = self._st, self.x_ref
        w = 1.0 - v
        c0, c1 = st.chord[j], st.chord[j + 1]
        le0, le1 = st.le[j], st.le[j + 1]
        c = w * c0 + v * c1
        th = w * st.theta[j] + v * st.theta[j + 1]
        le = w[..., None] * le0 + v[..., None] * le1
        zc, zc_u, zc_v = self._camber(j, u, v)
        cs, sn = np.cos(th), np.sin(th)
        a1 = (u - xr) * c  # section offset from the reference point, before twist (x, z components)
        a3 = zc * c
        X = le
        X[..., 0] += xr * c + (cs * a1 + sn * a3)
        X[..., 2] += -sn * a1 + cs * a3
        if not tangents:
            return X
        Xu = np.zeros(X.shape)
        b3 = zc_u * c
        Xu[..., 0] = cs * c + sn * b3
        Xu[..., 1] = 0.0
        Xu[..., 2] = -sn * c + cs * b3
        dc = c1 - c0
        dth = st.theta[j + 1] - st.theta[j]
        e1 = (u - xr) * dc  # d(a1, a3)/dv
        e3 = zc_v * c + zc * dc
        Xv = le1 - le0
        Xv[..., 0] += xr * dc + dth * (-sn * a1 + cs * a3) + (cs * e1 + sn * e3)
        Xv[..., 2] += dth * (-cs * a1 - sn * a3) + (-sn * e1 + cs * e3)
        return Xu, Xv

    def surface(self, patch, u, v) -> np.ndarray:
        """Reference-surface points ``X0(u, v)``.

        Parameters
        ----------
        patch : int or array_like of int
            Patch indices in ``[0, k - 2]``.
        u : array_like of float
            Chord fractions (0 leading edge, 1 trailing edge); finite, extended analytically outside ``[0, 1]``.
        v : array_like of float
            Spanwise fractions across the patch (0 inner station, 1 outer); finite, extended linearly.

        Returns
        -------
        ndarray, shape (..., 3)
            Points in the component frame (m); ``...`` is the broadcast shape of ``patch``, ``u`` and ``v``.
        """
        return self._evaluate(patch, u, v, tangents=False)

    def tangents(self, patch, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Exact parametric derivatives of :meth:`surface`.

        Parameters
        ----------
        patch, u, v : array_like
            As in :meth:`surface`.

        Returns
        -------
        X0_u : ndarray, shape (..., 3)
            ``d X0 / d u`` (m per unit chord fraction): ``R_y(theta) @ (c, 0, zc_u c)``.
        X0_v : ndarray, shape (..., 3)
            ``d X0 / d v`` (m per unit span fraction), including the variation of chord, twist and camber.
        """
        return self._evaluate(patch, u, v, tangents=True)

    def grid(
        self,
        patch: int,
        nu: int,
        nv: int,
        spacing_u: Spacing | str = Spacing.COSINE,
        spacing_v: Spacing | str = Spacing.UNIFORM,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Node parameters of an ``nu x nv`` panel grid on one patch.

        Parameters
        ----------
        patch : int
            Patch index in ``[0, k - 2]``.
        nu, nv : int
            Numbers of chordwise and spanwise panels, ``>= 1``.
        spacing_u, spacing_v : Spacing or str
            Node distributions in ``u`` (default cosine: clustered at leading and trailing edge) and in ``v``
            (default uniform). ``HALF_COSINE`` clusters toward ``t = 1``: the outer station (tip) in ``v``, the
            trailing edge in ``u``.

        Returns
        -------
        u, v : ndarray, shape (nu + 1, nv + 1)
            ``u[i, l] = tu[i]`` and ``v[i, l] = tv[l]`` (``indexing="ij"``); evaluate with
            ``surface(patch, u, v)``.
        """
        if np.ndim(patch) != 0:
            raise self._err(f"grid needs a single patch index, got {patch!r}")
        self._check_patch(patch)
        nodes = []
        for pname, n, sp in (("nu", nu, spacing_u), ("nv", nv, spacing_v)):
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise self._err(f"grid {pname} must be an integer >= 1, got {n!r}")
            try:
                sp = Spacing(sp)
            except ValueError:
                choices = [s.value for s in Spacing]
                raise self._err(f"grid spacing for {pname} must be one of {choices}, got {sp!r}") from None
            nodes.append(sp.nodes(int(n)))
        u, v = np.meshgrid(nodes[0], nodes[1], indexing="ij")
        return u, v
