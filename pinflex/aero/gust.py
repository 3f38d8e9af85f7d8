"""Frozen gust fields: the air's velocity added to the free stream at any point and time.

A frozen gust is a velocity field fixed in the air, carried with the free stream ``U``. At a point ``x`` and
time ``t`` its penetration coordinate (m) is

    s(x, t) = |U| (t - start) - (x - origin) . U / |U|,

the distance the gust's front has travelled past ``x``: the front reaches ``origin`` at ``t = start`` and a
point further downstream later. The field is ``w(x, t) = direction * profile(s)``, zero for ``s < 0``:

    sharp-edged          profile = W
    one-minus-cosine     profile = W / 2 (1 - cos(pi s / H))  for 0 <= s <= 2 H, zero beyond (gradient H,
                         gust length 2 H); CS-25.341(a): ``W = U_ref F_g (H / 107 m)^(1/6)``, H from 9 to 107 m
                         (:meth:`Gust.cs25`)
    sinusoidal           profile = W sin(2 pi s / lambda)     (wavelength lambda)
    von Karman           profile = a seeded sample of the vertical von Karman spectrum of intensity
                         ``sigma = W`` and scale ``L``, from a rational shaping filter (:func:`von_karman_psd`)

Every point sees the gust at its own position: the lattice's collocation and pressure points and the wake
nodes it convects (:func:`pinflex.aero.uvlm.simulate_uvlm`). The field is uniform across the stream, so a
symmetry plane that contains the free stream and the gust direction mirrors it into itself.

The gust's work on the structure is the work of the air loads it changes: it is part of the coupled run's
``work_aero_J`` (the energy balance of :mod:`pinflex.sim.run`), as the free stream's is.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = [
    "GustKind",
    "Gust",
    "GustError",
    "CS25_GRADIENTS_M",
    "von_karman_psd",
    "VON_KARMAN_FILTER",
]

CS25_GRADIENTS_M = (9.0, 107.0)
"""The gust gradients (m) CS-25.341(a) asks for, shortest and longest."""

VON_KARMAN_FILTER = ((0.3398, 2.7478, 1.0), (0.1539, 1.9754, 2.9958, 1.0))
"""Numerator and denominator (descending powers of ``L p``, ``p`` the Laplace variable in distance, 1/m) of
the third-order rational approximation of the vertical von Karman gust filter (Campbell's); its shape is
within 4.4% of the spectrum up to ``L omega = 10`` (``tests/test_gust.py``), and its gain is set so that the
sample's variance is ``sigma^2`` exactly in the continuum."""


class GustError(InputError):
    """A gust that cannot be built as declared (names the field and the value)."""


class GustKind(enum.Enum):
    SHARP_EDGED = "sharp-edged"
    ONE_MINUS_COSINE = "one-minus-cosine"
    SINUSOIDAL = "sinusoidal"
    VON_KARMAN = "von-karman"


def von_karman_psd(omega, sigma: float, scale: float) -> np.ndarray:
    """The vertical von Karman spectrum, one-sided in the spatial frequency ``omega`` (rad/m):

    ``Phi(omega) = sigma^2 L / pi (1 + 8/3 (1.339 L omega)^2) / (1 + (1.339 L omega)^2)^(11/6)``,

    whose integral over ``omega`` from 0 to infinity is ``sigma^2`` (m^2/s^2 per rad/m)."""
    a = 1.339 * scale * np.asarray(omega, dtype=float)
    return sigma**2 * scale / np.pi * (1.0 + 8.0 / 3.0 * a**2) / (1.0 + a**2) ** (11.0 / 6.0)


def _filter_psd(omega, scale: float) -> np.ndarray:
    """``|H(i omega)|^2`` of :data:`VON_KARMAN_FILTER` at unit gain."""
    p = 1j * scale * np.asarray(omega, dtype=float)
    num, den = VON_KARMAN_FILTER
    return np.abs(np.polyval(num, p) / np.polyval(den, p)) ** 2


@dataclass(frozen=True)
class Gust:
    """A frozen gust carried by the free stream (module notes).

    Attributes
    ----------
    kind : GustKind
    velocity : float
        ``W`` (m/s): the sharp-edged and sinusoidal amplitude, the one-minus-cosine peak (the design velocity
        ``U_ds``), the von Karman intensity ``sigma``.
    length : float or None
        m: the one-minus-cosine gradient ``H`` (the gust is ``2 H`` long), the sinusoid's wavelength, the von
        Karman scale ``L``; not used by the sharp-edged gust.
    start : float
        s: the time the front reaches ``origin``.
    origin : tuple of 3 floats
        m, world frame: where the front is at ``start`` (default the world origin).
    direction : tuple of 3 floats
        The gust velocity's direction, normalized (default up, ``+z``).
    free_stream : tuple of 3 floats
        m/s, world frame: the velocity of the air that carries the gust (the run's flight velocity).
    seed : int
        The von Karman sample's seed.
    extent : float or None
        m: the length of the von Karman sample (default 200 scales); the field past it is refused.
    """

    kind: GustKind
    velocity: float
    length: float | None = None
    start: float = 0.0
    origin: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, 1.0)
    free_stream: tuple = (10.0, 0.0, 0.0)
    seed: int = 0
    extent: float | None = None
    _sample: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        kind = self.kind
        if not isinstance(kind, GustKind):
            try:
                kind = GustKind(kind)
            except ValueError:
                raise GustError(
                    f"gust: kind {self.kind!r} is not one of {', '.join(k.value for k in GustKind)}"
                ) from None
            object.__setattr__(self, "kind", kind)
        if not np.isfinite(self.velocity):
            raise GustError(f"gust: velocity must be finite (m/s), got {self.velocity}")
        object.__setattr__(self, "velocity", float(self.velocity))
        if kind is not GustKind.SHARP_EDGED:
            if self.length is None or not (np.isfinite(self.length) and self.length > 0):
                what = {GustKind.ONE_MINUS_COSINE: "gradient H", GustKind.SINUSOIDAL: "wavelength",
                        GustKind.VON_KARMAN: "scale L"}[kind]  # fmt: skip
                raise GustError(f"gust {kind.value}: length ({what}, m) must be positive, got {self.length}")
        if not np.isfinite(self.start):
            raise GustError(f"gust: start must be finite (s), got {self.start}")
        for name in ("origin", "direction", "free_stream"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise GustError(f"gust: {name} must be 3 finite numbers, got {getattr(self, name)}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        d = np.asarray(self.direction, dtype=float)
        if np.linalg.norm(d) == 0:
            raise GustError("gust: direction must not be zero")
        U = np.asarray(self.free_stream, dtype=float)
        if np.linalg.norm(U) == 0:
            raise GustError("gust: the free stream that carries it is zero (a frozen gust needs a flight speed)")
        object.__setattr__(self, "direction", tuple(float(x) for x in d / np.linalg.norm(d)))
        if kind is GustKind.VON_KARMAN:
            object.__setattr__(self, "_sample", self._von_karman_sample())

    @classmethod
    def cs25(cls, gradient: float, reference_velocity: float, flight_profile_alleviation: float = 1.0, **kwargs):
        """The one-minus-cosine gust of CS-25.341(a): gradient ``H`` (m, 9 to 107), design velocity
        ``U_ds = U_ref F_g (H / 107)^(1/6)`` from the reference gust velocity ``U_ref`` (m/s, EAS) and the flight
        profile alleviation factor ``F_g``."""
        lo, hi = CS25_GRADIENTS_M
        if not (np.isfinite(gradient) and lo <= gradient <= hi):
            raise GustError(f"gust one-minus-cosine: CS-25 gradient H must be from {lo:g} to {hi:g} m, got {gradient}")
        w = reference_velocity * flight_profile_alleviation * (gradient / hi) ** (1.0 / 6.0)
        return cls(GustKind.ONE_MINUS_COSINE, w, gradient, **kwargs)

    @property
    def speed(self) -> float:
        """|U| (m/s), the speed the gust is carried at."""
        return float(np.linalg.norm(self.free_stream))

    @property
    def sample_extent(self) -> float | None:
        """m: the penetration up to which the von Karman sample reaches (``None`` for the other kinds)."""
        if not self._sample:
            return None
        ds, values = self._sample
        return ds * (len(values) - 1)

    def penetration(self, points, t: float) -> np.ndarray:
        """``s(x, t)`` (m) at ``points (..., 3)`` (module notes), shape ``(...)``."""
        U = np.asarray(self.free_stream, dtype=float)
        e = U / np.linalg.norm(U)
        x = np.asarray(points, dtype=float) - np.asarray(self.origin, dtype=float)
        return self.speed * (t - self.start) - x @ e

    def profile(self, s) -> np.ndarray:
        """The gust's magnitude (m/s) at penetration ``s`` (m), zero ahead of the front."""
        s = np.asarray(s, dtype=float)
        W, k = float(self.velocity), self.kind
        on = s >= 0.0
        if k is GustKind.SHARP_EDGED:
            return np.where(on, W, 0.0)
        if k is GustKind.ONE_MINUS_COSINE:
            H = float(self.length)
            return np.where(on & (s <= 2.0 * H), 0.5 * W * (1.0 - np.cos(np.pi * s / H)), 0.0)
        if k is GustKind.SINUSOIDAL:
            return np.where(on, W * np.sin(2.0 * np.pi * s / float(self.length)), 0.0)
        grid_step, values = self._sample
        top = grid_step * (len(values) - 1)
        if np.any(s > top):
            raise GustError(
                f"gust von-karman: penetration {float(np.max(s)):.6g} m is past the sample's extent {top:.6g} m "
                "(give a longer extent)"
            )
        return np.where(on, np.interp(s, np.arange(len(values)) * grid_step, values), 0.0)

    def velocity_at(self, points, t: float) -> np.ndarray:
        """The gust's velocity (m/s, world frame) at ``points (..., 3)`` and time ``t`` (s), ``(..., 3)``."""
        w = self.profile(self.penetration(points, t))
        return w[..., None] * np.asarray(self.direction, dtype=float)

    def _von_karman_sample(self) -> tuple[float, np.ndarray]:
        """``(ds, values)``: the seeded sample on a uniform grid of penetration from 0, by the shaping filter
        of :data:`VON_KARMAN_FILTER` driven by white noise (exact discretization of its state space)."""
        from scipy import integrate, signal

        L = float(self.length)
        extent = 200.0 * L if self.extent is None else float(self.extent)
        if not (np.isfinite(extent) and extent > 0):
            raise GustError(f"gust von-karman: extent must be positive (m), got {self.extent}")
        ds = L / 20.0
        n = int(np.ceil(extent / ds)) + 1
        if n > 1 << 22:
            raise GustError(f"gust von-karman: extent {extent:g} m is {n} samples of L/20, above 4194304")
        # the unit-gain filter's variance under white noise of unit two-sided intensity; the gain makes it sigma^2
        var = integrate.quad(lambda w: _filter_psd(w, L), 0.0, np.inf, limit=200)[0] / np.pi
        num, den = VON_KARMAN_FILTER
        ss = signal.cont2discrete(signal.tf2ss(np.array(num) * L ** np.arange(2, -1, -1),
                                               np.array(den) * L ** np.arange(3, -1, -1)), ds, method="zoh")  # fmt: skip
        A, B, C, D = ss[:4]
        rng = np.random.default_rng(self.seed)
        # white noise of unit intensity held over each ds: variance 1/ds per sample
        u = rng.standard_normal(n) / np.sqrt(ds)
        # start the filter in its stationary state: run it over a lead of 20 scales, then keep the rest
        lead = int(np.ceil(20.0 * L / ds))
        u_lead = rng.standard_normal(lead) / np.sqrt(ds)
        y = signal.dlsim((A, B, C, D, ds), np.concatenate([u_lead, u]))[1]
        values = float(self.velocity) / np.sqrt(var) * np.asarray(y).reshape(-1)[lead:]
        return ds, values
