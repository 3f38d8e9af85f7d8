"""Aeroelastic stability: the coupled system linearized about a static state, its eigenvalues against
flight speed, flutter and divergence.

Linearization. About the linearization point ``u*`` (the static aeroelastic equilibrium at the speed,
:func:`pinflex.sim.static.static_equilibrium`, or the undeformed reference) with the joints held at
their angles, the structure's equations on its unknowns ``u`` (the elastic coordinates of each route, or
every nodal coordinate at full order, and the free and spring joints) are

    M u'' + C u' + K u = f_air,

``M = T^T M_z T`` the reduced mass of the state there, ``K`` the static residual's tangent without air
by forward differences (the geometric stiffness of the deformed state and gravity's, where on,
included), ``C`` the joints' dampers. The air is Theodorsen's strip theory with Jones's lag states
(:mod:`pinflex.aero.theodorsen`), on the strips of :mod:`pinflex.aero.strip` at the linearization point;
its kinematic maps are the strips' points moved by each coordinate (central differences of the
attachment's map, so loads pull back through the same maps). Linear about ``u*``: the steady lift's
rotation with the deformation (a follower term, zero about the flat reference) is left out.

First order, ``w = (u, u', y)``:

    [I    0     0] w' = [   0        I       0 ] w
    [0  M+M_a   0]      [-(K+K_a) -(C+C_a)  B_y]
    [0    0     I]      [  F_u      F_v      E ]

With the vortex lattice (:attr:`StabilityAero.UVLM`) the air is the discrete wake state space of
:func:`pinflex.aero.statespace.linearize` on the surfaces at ``u*`` (its frozen wake of ``rows`` rows of
``U dt``), its input the normal wash ``b = B_u u + B_v u'`` at the operator sites and its outputs the
pressure's generalized forces ``W pi`` on ``u``, both by differences of the lattice's geometry. The
structure steps by Newmark's average acceleration as in the simulator, the air taken at the step's end
(``y_{n+1} = C x_{n+1} + D b_{n+1} + D_bdot b_dot_{n+1}``, ``x_{n+1} = A x_n + B b_n``), so the coupled step
is linear in ``(u, u', u'', x, b_{n-1})``; its eigenvalues ``z`` give ``lambda = log(z) / dt``.

Eigenvalues ``lambda = sigma + i omega`` of the system per speed: frequency ``|omega|`` (rad/s), damping
ratio ``-sigma / |lambda|``. Flutter: the least speed at which an oscillatory eigenvalue crosses into the
right half plane, bracketed on the sweep and refined by bisection to a relative width of
``options.refine``; divergence: the least speed at which ``K + K_a(U)`` at zero frequency, ``K - q A``
(``C(0) = 1``), is singular, the generalized eigenvalue ``q`` of ``K x = q A x``: no sweep needed.
"""

from __future__ import annotations

import enum
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .. import assembly as asm
from ..aero import strip as sp
from ..aero import theodorsen as th
from ..errors import InputError, InputWarning
from . import static as st
from .model import SimulationError
from .state import extended_state, surface_states

__all__ = [
    "StabilityAero",
    "LinearizationPoint",
    "StabilityOptions",
    "LinearAeroelastic",
    "LatticeAeroelastic",
    "linearize_lattice",
    "StabilityResult",
    "STABILITY_KEYS",
    "UNSTABLE_DAMPING",
    "linearize",
    "stability",
]


class StabilityAero(enum.Enum):
    """The unsteady aerodynamics of a stability analysis."""

    STRIP = "strip"
    """Theodorsen's strip theory with Jones's approximation of ``C(k)`` (:mod:`pinflex.aero.theodorsen`)."""
    UVLM = "uvlm"
    """The vortex lattice's discrete wake state space on its frozen wake (:mod:`pinflex.aero.statespace`),
    the structure stepped by Newmark's average acceleration as in the simulator: eigenvalues of the
    coupled step, ``log(z) / dt``."""


class LinearizationPoint(enum.Enum):
    """Where the coupled system is linearized."""

    EQUILIBRIUM = "equilibrium"
    """The static aeroelastic equilibrium at each speed (strip theory, the model's incidence, gravity
    as the options have it)."""
    REFERENCE = "reference"
    """The undeformed structure at the joints' angles (the published linear flutter analyses' point)."""


@dataclass(frozen=True)
class StabilityOptions:
    """Options of :func:`stability`.

    Attributes
    ----------
    aero : StabilityAero
    about : LinearizationPoint
    full_order : bool
        Every component on its nodal coordinates instead of its route.
    angles : dict of joint name -> float
        Joints held at these angles (rad); the other joints as in a static solve.
    gravity : bool
        Gravity in the equilibrium and in the stiffness (:attr:`LinearizationPoint.EQUILIBRIUM` only).
    density : float or None
        kg/m^3; default the model file's.
    strip : pinflex.aero.strip.StripOptions
        The lift slope and the aerodynamic centre's chord fraction.
    refine : float
        Relative width to which bisection brackets the flutter speed.
    oscillatory : float
        An eigenvalue with ``|omega|`` above this fraction of the structure's least natural frequency
        is oscillatory (the lag states' and a divergence's are real).
    dt : float or None
        The lattice's time step (s); default ``lattice_step`` of the smallest panel chord over the speed.
    lattice_step : float
        The default step's wake row, in panel chords.
    wake_length : float or None
        The lattice's frozen wake (m); default 20 of the largest chords.
    rom : int or None
        With the lattice: the wake states kept by its balanced truncation on the normal wash the structure
        makes (:func:`pinflex.aero.statespace.balanced_on_inputs`); ``None`` keeps the full wake.
    """

    aero: StabilityAero = StabilityAero.STRIP
    about: LinearizationPoint = LinearizationPoint.EQUILIBRIUM
    full_order: bool = False
    angles: dict = field(default_factory=dict)
    gravity: bool = False
    density: float | None = None
    strip: sp.StripOptions = field(default_factory=sp.StripOptions)
    refine: float = 1e-3
    oscillatory: float = 0.05
    dt: float | None = None
    lattice_step: float = 2.0
    wake_length: float | None = None
    rom: int | None = None

    def __post_init__(self):
        if not (np.isfinite(self.refine) and 0 < self.refine < 1):
            raise InputError(f"stability: refine must be in (0, 1), got {self.refine}")
        if self.rom is not None and (self.aero is not StabilityAero.UVLM or int(self.rom) < 1):
            raise InputError(
                f"stability: --rom {self.rom} reduces the lattice's wake: it needs --aero uvlm and an order >= 1"
            )


STABILITY_KEYS: dict[str, str] = {
    "model": "the model's name",
    "aero": "'strip' (Theodorsen with Jones's lag states) or 'uvlm' (the lattice's discrete wake state space)",
    "about": "'equilibrium' or 'reference': the linearization point",
    "panels": "strips (spanwise panels) of strip theory, or the lattice's rings",
    "coordinates": "the structure's unknowns (elastic coordinates and free joints)",
    "angles_deg": "the held joint angles (deg)",
    "flutter_speed": "the least speed (m/s) at which an oscillatory eigenvalue crosses into the right half plane, or null",
    "flutter_frequency_rad_s": "the crossing eigenvalue's frequency (rad/s), or null",
    "flutter_below_swept": "true where the first speed is unstable already: flutter_speed is then that speed, an "
    "upper bound",
    "divergence_speed": "the least speed (m/s) at which the quasi-steady stiffness is singular, or null",
    "speeds": "the swept speeds (m/s)",
    "eigenvalues": "per speed, the oscillatory eigenvalues [sigma, omega] (1/s, rad/s), omega > 0, by frequency",
    "damping_ratio": "per speed, -sigma/|lambda| of the same eigenvalues",
    "frequency_rad_s": "per speed, omega of the same eigenvalues (rad/s)",
    "natural_frequencies_rad_s": "the structure's natural frequencies in vacuum at the first speed's point (rad/s)",
    "stopped_because": "why the sweep ended before its last speed (no equilibrium to linearize about), or null",
    "rom": "the wake states kept by balanced truncation (--rom), or null for the full wake (or strip theory)",
}
"""The keys of ``pinflex stability --json`` and :meth:`StabilityResult.summary`, with their units."""


@dataclass(frozen=True, eq=False)
class LinearAeroelastic:
    """The coupled system linearized at one point (Model): the structure's ``M, C, K`` on its unknowns,
    the strips' kinematics, the air's density and flow direction."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    strips: th.StripKinematics
    density: float
    lift_slope: float
    u: np.ndarray

    @property
    def n(self) -> int:
        return self.M.shape[0]

    @property
    def panels(self) -> int:
        return self.strips.n_strips

    def natural_frequencies(self) -> np.ndarray:
        """The structure's natural frequencies in vacuum (rad/s), ascending."""
        lam = sla.eigh(self.K, self.M, eigvals_only=True)
        return np.sqrt(np.maximum(lam, 0.0))

    def state_matrix(self, speed: float) -> np.ndarray:
        """The first-order system's matrix ``(2 n + 2 S, 2 n + 2 S)`` at flight speed ``speed`` (m/s)."""
        air = th.unsteady_strip_loads(self.strips, speed, self.density, self.lift_slope)
        n, m = self.n, air.E.shape[0]
        Minv = np.linalg.inv(self.M + air.M_a)
        A = np.zeros((2 * n + m, 2 * n + m))
        A[:n, n : 2 * n] = np.eye(n)
        A[n : 2 * n, :n] = -Minv @ (self.K + air.K_a)
        A[n : 2 * n, n : 2 * n] = -Minv @ (self.C + air.C_a)
        A[n : 2 * n, 2 * n :] = Minv @ air.B_y
        A[2 * n :, :n], A[2 * n :, n : 2 * n], A[2 * n :, 2 * n :] = air.F_u, air.F_v, air.E
        return A

    def eigenvalues(self, speed: float) -> np.ndarray:
        """The system's eigenvalues at ``speed`` (1/s)."""
        return np.linalg.eigvals(self.state_matrix(speed))

    def divergence_speed(self) -> float:
        """The least speed at which ``K + K_a`` is singular (m/s; ``inf`` where none is): with the
        air's quasi-steady stiffness ``K_a = -q A`` (``C(0) = 1``), the least positive ``q`` of
        ``K x = q A x``."""
        air = th.unsteady_strip_loads(self.strips, np.sqrt(2.0 / self.density), self.density, self.lift_slope)
        steady_lag = air.B_y @ np.linalg.solve(-air.E, air.F_u)  # y at steady state: -E^-1 F_u u
        A = -(air.K_a - steady_lag)  # the quasi-steady stiffness per pascal, sign as K's
        mu, X = sla.eig(self.K, A)
        # a mode the air's stiffness reaches above its round-off (a zero direction of A gives q at noise)
        reached = np.linalg.norm(A @ X, axis=0) > 1e-9 * np.linalg.norm(A, 2) * np.linalg.norm(X, axis=0)
        real = mu[np.isfinite(mu) & (np.abs(mu.imag) <= 1e-6 * np.abs(mu.real)) & (mu.real > 0) & reached].real
        return float(np.sqrt(2.0 * real.min() / self.density)) if real.size else float("inf")


def _point_maps(problem: st.StaticProblem, strips: sp.StripModel, u: np.ndarray):
    """The strips' point positions at ``u`` ``(3 S, 3)``, their normals and chords, and the positions'
    derivatives ``(3 S, 3, n)`` by central differences of the attachment's map."""
    import pinflex.attachment as at

    model = problem.model

    def positions(uu):
        q, r = st.configuration(problem, uu)
        zeros_v, zeros_r = np.zeros(model.nv), np.zeros(model.nr)
        ext = extended_state(model, q, zeros_v, r, zeros_r, state_only=True)
        kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
        states = surface_states(model, ext, kin, t=0.0)
        return at.evaluate_points(strips.points, [s.x for s in states], [s.B for s in states])

    ev = positions(u)
    X = ev.X.copy()
    n = len(u)
    D = np.empty(X.shape + (n,))
    h = 1e-6 * np.maximum(1.0, np.abs(u))
    for i in range(n):  # one evaluation of the points per unknown and side
        e = np.zeros(n)
        e[i] = h[i]
        D[..., i] = (positions(u + e).X - positions(u - e).X) / (2.0 * h[i])
    return X, ev, D


_POINT_TOLERANCE = 1e-6
"""The equilibrium linearized about holds to this part of its largest force term: far inside what the
linear model neglects (the steady lift's rotation), and reached at full order, whose forward-difference
tangent stalls near 1e-8 on a strongly bent wing."""


def _structure_at(system: asm.System, options: StabilityOptions, velocity, aero: st.StaticAero):
    """The structure's static problem without air, the linearization point ``u*`` (the equilibrium with
    ``aero`` at ``velocity``, or the reference), ``M, C, K`` there and the air's density."""
    spec = system.spec
    if not spec.surfaces:
        raise SimulationError(f"{spec.path}: a stability analysis needs a lifting surface (none in the model)")
    rho = spec.flight.density if options.density is None else float(options.density)
    if not (np.isfinite(rho) and rho > 0):
        raise SimulationError(f"{spec.path}: the air's density must be positive, got {rho}")
    base = st.StaticOptions(
        aero=st.StaticAero.NONE, gravity=options.gravity, full_order=options.full_order,
        angles=dict(options.angles), density=rho, strip=options.strip,
    )  # fmt: skip
    structure = st.static_problem(system, base)
    u = np.zeros(structure.n_unknowns)
    if options.about is LinearizationPoint.EQUILIBRIUM:
        V = spec.flight.velocity if velocity is None else velocity
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", InputWarning)
            eq = st.static_equilibrium(
                system,
                st.StaticOptions(
                    **{
                        **base.__dict__,
                        "aero": aero,
                        "velocity": tuple(V),
                        "tolerance": _POINT_TOLERANCE,
                    }
                ),
            )
        u = eq.u
    rows = structure.rows
    K = st.tangent(structure, u)
    ev = st.evaluate_static(structure, u)
    T = ev.extended.T
    M = (T.T @ ev.residual.mass @ T)[np.ix_(rows, rows)]
    M = 0.5 * (M + M.T)
    C = np.diag(np.concatenate([structure.model.damping_v, np.zeros(structure.model.nr)]))[np.ix_(rows, rows)]
    return structure, u, M, C, K, rho


def linearize(system: asm.System, options: StabilityOptions = StabilityOptions(), velocity=None) -> LinearAeroelastic:
    """The coupled system linearized at ``options.about`` (at flight ``velocity`` ``(3,)`` m/s for an
    equilibrium; default the model file's).

    Raises
    ------
    SimulationError
        No lifting surface, a free root, or a joint name the model lacks.
    pinflex.sim.static.StaticEquilibriumError
        No static equilibrium at the speed (past divergence).
    """
    spec = system.spec
    structure, u, M, C, K, rho = _structure_at(system, options, velocity, st.StaticAero.STRIP)
    strips = sp.strip_model([s.attachment for s in spec.surfaces.values()], options.strip)
    X, pev, D = _point_maps(structure, strips, u)
    S = strips.n_strips
    Xs = X.reshape(S, 3, 3)
    Ds = D.reshape(S, 3, 3, -1)
    t = Xs[:, 2] - Xs[:, 0]
    chord = np.linalg.norm(t, axis=1)
    nrm = np.cross(t, pev.X_v[1::3])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    z = np.einsum("sk,spkn->spn", nrm, Ds)  # normal displacement of LE, AC, TE per coordinate
    area = pev.area_density[1::3] * strips.dv
    V = np.asarray(spec.flight.velocity if velocity is None else velocity, dtype=float)
    e_V = V / np.linalg.norm(V)
    kin = th.StripKinematics(
        z_le=z[:, 0], z_ac=z[:, 1], z_te=z[:, 2], chord=chord, width=area / chord, speed=(t @ e_V) / chord
    )
    if np.any(kin.speed <= 0):
        raise SimulationError(
            f"{spec.path}: a strip's chord does not run downstream (leading edge behind its trailing edge)"
        )
    return LinearAeroelastic(M, C, K, kin, rho, options.strip.lift_slope, u)


def _surface_states_at(problem: st.StaticProblem, u: np.ndarray, v: np.ndarray) -> list:
    """The surfaces' states at the unknowns ``u`` with the rates ``v`` (the joints held)."""
    model = problem.model
    q, r = st.configuration(problem, u)
    nj = len(problem.joint_unknowns)
    vq = np.zeros(model.nv)
    vq[problem.joint_unknowns] = v[:nj]
    ext = extended_state(model, q, vq, r, v[nj:], state_only=True)
    kin = asm.root_kinematics(model.system, model.data, ext.q_ext, ext.v_ext)
    return surface_states(model, ext, kin, t=0.0)


def _differences(f, u: np.ndarray) -> np.ndarray:
    """``df/du`` ``(shape of f, n)`` by central differences (one pair of evaluations per unknown)."""
    n = len(u)
    h = 1e-6 * np.maximum(1.0, np.abs(u))
    cols = []
    for i in range(n):  # a model-sized loop of geometry evaluations, at the linearization only
        e = np.zeros(n)
        e[i] = h[i]
        cols.append((f(u + e) - f(u - e)) / (2.0 * h[i]))
    return np.stack(cols, axis=-1)


@dataclass(frozen=True, eq=False)
class LatticeAeroelastic:
    """The coupled system with the vortex lattice, linearized at one speed (Model): the structure's
    ``M, C, K``, the lattice's discrete wake state space (:func:`pinflex.aero.statespace.linearize`, its
    frozen wake of ``rows`` rows of ``U dt``), the normal wash's maps ``b = B_u u + B_v u'`` and the
    step matrix of the coupled discrete system (Newmark's average acceleration, as the simulator)."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    speed: float
    dt: float
    rows: int
    step_matrix: np.ndarray
    steady_air_stiffness: np.ndarray
    panels: int
    u: np.ndarray
    density: float

    @property
    def n(self) -> int:
        return self.M.shape[0]

    def natural_frequencies(self) -> np.ndarray:
        """The structure's natural frequencies in vacuum (rad/s), ascending."""
        lam = sla.eigh(self.K, self.M, eigvals_only=True)
        return np.sqrt(np.maximum(lam, 0.0))

    def eigenvalues(self, speed: float | None = None) -> np.ndarray:
        """The continuous equivalents ``log(z) / dt`` of the step matrix's eigenvalues ``z`` (1/s); the
        linearization's own speed (``speed`` is checked against it)."""
        if speed is not None and abs(speed - self.speed) > 1e-9 * self.speed:
            raise ValueError(f"this linearization is at {self.speed} m/s, not {speed}")
        z = np.linalg.eigvals(self.step_matrix)
        z = z[np.abs(z) > 1e-12]  # the wake's shift has zero eigenvalues: no continuous equivalent
        return np.log(z.astype(complex)) / self.dt

    def divergence_speed(self) -> float:
        """The least speed at which the quasi-steady stiffness ``K - q A`` is singular (m/s; ``inf`` where
        none is), ``A`` the lattice's steady stiffness on its truncated wake per pascal."""
        A = self.steady_air_stiffness
        mu, X = sla.eig(self.K, A)
        reached = np.linalg.norm(A @ X, axis=0) > 1e-9 * np.linalg.norm(A, 2) * np.linalg.norm(X, axis=0)
        real = mu[np.isfinite(mu) & (np.abs(mu.imag) <= 1e-6 * np.abs(mu.real)) & (mu.real > 0) & reached].real
        return float(np.sqrt(2.0 * real.min() / self.density)) if real.size else float("inf")


def linearize_lattice(system: asm.System, options: StabilityOptions, speed: float, direction) -> LatticeAeroelastic:
    """The coupled system with the vortex lattice linearized at ``options.about`` at flight ``speed`` (m/s)
    along ``direction``: the discrete step matrix of ``(u, u', u'', x, b_prev)``.

    Raises
    ------
    SimulationError
        No lifting surface.
    """
    from ..aero import statespace as ss
    from ..aero import uvlm as uv

    spec = system.spec
    V = speed * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    structure, u, M, C_s, K, rho = _structure_at(system, options, V, st.StaticAero.UVLM)
    air = st.static_problem(system, st.StaticOptions(aero=st.StaticAero.UVLM, full_order=options.full_order,
                                                      angles=dict(options.angles), velocity=tuple(V), density=rho))  # fmt: skip
    lat, flight = air.lattice, air.flight
    panel = min(  # the smallest mean panel chord
        float(np.min(s.attachment.planform.chord)) / max(p[0] for p in s.attachment.panels)
        for s in spec.surfaces.values()
    )
    dt = options.lattice_step * panel / speed if options.dt is None else float(options.dt)
    length = options.wake_length
    if length is None:
        chord = max(float(np.max(s.attachment.planform.chord)) for s in spec.surfaces.values())
        length = 20.0 * chord
    rows = max(2, int(np.ceil(length / (speed * dt) - 1e-9)))
    n = len(u)
    zero = np.zeros(n)
    states = _surface_states_at(structure, u, zero)
    B_u = _differences(lambda uu: ss.normalwash(lat, flight, _surface_states_at(structure, uu, zero)), u)
    B_v = _differences(lambda vv: ss.normalwash(lat, flight, _surface_states_at(structure, u, vv)), zero)
    dX = _differences(lambda uu: uv.lattice_geometry(lat, _surface_states_at(structure, uu, zero)).X_P, u)
    geom = uv.lattice_geometry(lat, states)
    unit = rho * geom.n_P * geom.dA[:, None]  # the pressure's force per unit pi at each ring (R, 3)
    W = np.einsum("rkn,rk->nr", dX, unit)  # generalized force on u per unit pi (n, R)
    outputs = ss.OutputMap(W=W, names=tuple(f"u{i}" for i in range(n)))
    wss = ss.linearize(lat, flight, dt, rows, outputs=outputs, states=states)
    if options.rom is not None:
        try:
            wss = ss.balanced_on_inputs(wss, np.hstack([B_u, B_v]), int(options.rom))
        except uv.AeroError as exc:
            raise SimulationError(f"{spec.path}: --rom {options.rom}: {exc}") from exc
    # Newmark's average acceleration with the air of the step's end: a_1 = L z, z = (u, v, a, x, b_prev)
    A, B, Cy, D, Dd = wss.A, wss.B, wss.C, wss.D, wss.D_bdot
    nx, R = A.shape[0], B.shape[1]
    beta, gamma = 0.25 * dt**2, 0.5 * dt
    N = 3 * n + nx + R
    iu, iv, ia = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)
    ix, ib = slice(3 * n, 3 * n + nx), slice(3 * n + nx, N)
    I = np.eye(N)
    u_pred = I[iu] + dt * I[iv] + beta * I[ia]  # (n, N): u_1 without a_1
    v_pred = I[iv] + gamma * I[ia]
    b_now = B_u @ I[iu] + B_v @ I[iv]  # b_n from the state
    x_new = A @ I[ix] + B @ b_now
    Dfull = D + 1.5 / dt * Dd
    b_pred = B_u @ u_pred + B_v @ v_pred
    E_a = beta * B_u + gamma * B_v
    lhs = M + gamma * C_s + beta * K - Dfull @ E_a
    rhs = Cy @ x_new + Dfull @ b_pred - Dd @ (2.0 * b_now - 0.5 * I[ib]) / dt - C_s @ v_pred - K @ u_pred
    L = np.linalg.solve(lhs, rhs)  # (n, N)
    Phi = np.zeros((N, N))
    Phi[iu] = u_pred + beta * L
    Phi[iv] = v_pred + gamma * L
    Phi[ia] = L
    Phi[ix] = x_new
    Phi[ib] = b_now
    steady = Cy @ np.linalg.solve(np.eye(nx) - A, B) + D  # generalized force per unit normal wash, steady
    q = 0.5 * rho * speed**2
    return LatticeAeroelastic(
        M=M, C=C_s, K=K, speed=float(speed), dt=float(dt), rows=rows, step_matrix=Phi,
        steady_air_stiffness=(steady @ B_u) / q, panels=lat.n_rings, u=u, density=rho,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class StabilityResult:
    """Eigenvalues against speed, flutter and divergence (:data:`STABILITY_KEYS`)."""

    name: str
    options: StabilityOptions
    speeds: np.ndarray
    eigenvalues: list
    flutter_speed: float | None
    flutter_frequency: float | None
    divergence_speed: float | None
    natural_frequencies: np.ndarray
    panels: int
    coordinates: int
    stopped_because: str | None = None

    def least_damping(self, k: int) -> tuple[float, float]:
        """At the ``k``-th swept speed, the least damping ratio of the oscillatory eigenvalues (those above
        ``options.oscillatory`` times the least natural frequency, as the flutter search takes them) and
        that eigenvalue's frequency (rad/s); the mode grows where the ratio is below ``-UNSTABLE_DAMPING``."""
        omega = self.natural_frequencies
        floor = self.options.oscillatory * (float(omega[omega > 0].min()) if np.any(omega > 0) else 1.0)
        return _growth(np.asarray(self.eigenvalues[k]), floor)

    @property
    def flutter_below_swept(self) -> bool:
        """The first speed swept is unstable already (``flutter_speed`` is that speed, an upper bound)."""
        return self.flutter_speed is not None and len(self.speeds) > 0 and self.flutter_speed == float(self.speeds[0])

    def summary(self) -> dict:
        """The :data:`STABILITY_KEYS` of the analysis."""
        osc = [lam[lam.imag > 0] for lam in self.eigenvalues]
        osc = [lam[np.argsort(lam.imag)] for lam in osc]
        return {
            "model": self.name,
            "aero": self.options.aero.value,
            "about": self.options.about.value,
            "panels": self.panels,
            "coordinates": self.coordinates,
            "angles_deg": {k: float(np.rad2deg(v)) for k, v in self.options.angles.items()},
            "flutter_speed": self.flutter_speed,
            "flutter_frequency_rad_s": self.flutter_frequency,
            "flutter_below_swept": self.flutter_below_swept,
            "divergence_speed": self.divergence_speed,
            "speeds": [float(s) for s in self.speeds],
            "eigenvalues": [[[float(x.real), float(x.imag)] for x in lam] for lam in osc],
            "damping_ratio": [[float(-x.real / abs(x)) for x in lam] for lam in osc],
            "frequency_rad_s": [[float(x.imag) for x in lam] for lam in osc],
            "natural_frequencies_rad_s": [float(w) for w in self.natural_frequencies],
            "stopped_because": self.stopped_because,
            "rom": self.options.rom,
        }


UNSTABLE_DAMPING = 1e-7
"""An oscillatory eigenvalue grows where its damping ratio is below minus this: an undamped structural
mode the air does not touch (a full-order beam's axial and shear modes, 1e4 rad/s) keeps ``sigma`` at
the eigensolver's round-off, about ``1e-16 |A|``."""


def _growth(lam: np.ndarray, floor: float) -> tuple[float, float]:
    """The least damping ratio of the oscillatory eigenvalues ``lam`` (``omega > floor``) and that
    eigenvalue's frequency (rad/s)."""
    osc = lam[lam.imag > floor]
    zeta = -osc.real / np.abs(osc)
    k = int(np.argmin(zeta))
    return float(zeta[k]), float(osc.imag[k])


def stability(system: asm.System, speeds, options: StabilityOptions = StabilityOptions()) -> StabilityResult:
    """Eigenvalues at each of ``speeds`` (m/s, ascending, positive), the flutter speed refined by bisection
    between the swept speeds that bracket the first crossing, and the divergence speed.

    About :attr:`LinearizationPoint.EQUILIBRIUM` each speed is linearized at its own equilibrium (the
    bisection too); the divergence speed is that of the linearization at the last speed swept. Where a
    speed has no equilibrium (past divergence, or Newton did not find it), the sweep ends there and
    ``stopped_because`` says so, the speeds before it kept.

    Raises
    ------
    SimulationError
        Speeds that are not positive and ascending, or a model :func:`linearize` refuses.
    pinflex.sim.static.StaticEquilibriumError
        No equilibrium at the first speed.
    """
    spec = system.spec
    speeds = np.asarray(speeds, dtype=float)
    if speeds.ndim != 1 or not len(speeds) or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
        raise SimulationError(f"{spec.path}: the speeds must be positive and finite, got {speeds.tolist()}")
    if np.any(np.diff(speeds) <= 0):
        raise SimulationError(f"{spec.path}: the speeds must ascend, got {speeds.tolist()}")
    direction = np.asarray(spec.flight.velocity, dtype=float)
    if not np.linalg.norm(direction) > 0:
        direction = np.array([1.0, 0.0, 0.0])
    direction = direction / np.linalg.norm(direction)
    lattice = options.aero is StabilityAero.UVLM
    fixed = options.about is LinearizationPoint.REFERENCE and not lattice
    cache: dict = {}

    def at(speed):
        if lattice:
            return linearize_lattice(system, options, speed, direction)
        if fixed:
            if "ref" not in cache:
                cache["ref"] = linearize(system, options, direction)
            return cache["ref"]
        return linearize(system, options, speed * direction)

    first = at(float(speeds[0]))
    omega = first.natural_frequencies()
    floor = options.oscillatory * (float(omega[omega > 0].min()) if np.any(omega > 0) else 1.0)
    eigs, growth, stopped = [], [], None
    divergence = first.divergence_speed()
    for U in speeds:
        try:
            lin = at(float(U))
        except st.StaticEquilibriumError as exc:  # past divergence, or Newton did not find the equilibrium
            stopped = f"no static equilibrium at {U:.6g} m/s to linearize about ({exc})"
            break
        if not fixed:
            divergence = lin.divergence_speed()
        lam = lin.eigenvalues(float(U))
        eigs.append(lam)
        growth.append(_growth(lam, floor))
    swept = speeds[: len(eigs)]
    flutter = frequency = None
    for k in range(len(growth)):
        if growth[k][0] < -UNSTABLE_DAMPING:
            if k == 0:
                flutter, frequency = float(swept[0]), growth[0][1]  # unstable at the first speed already
                break
            lo, hi = float(swept[k - 1]), float(swept[k])
            while hi - lo > options.refine * hi:
                mid = 0.5 * (lo + hi)
                try:
                    grows = _growth(at(mid).eigenvalues(mid), floor)[0] < -UNSTABLE_DAMPING
                except st.StaticEquilibriumError as exc:  # the bracket as refined so far
                    stopped = (
                        f"flutter refined to [{lo:.6g}, {hi:.6g}] m/s: no static equilibrium at {mid:.6g} m/s ({exc})"
                    )
                    break
                hi, lo = (mid, lo) if grows else (hi, mid)
            flutter = 0.5 * (lo + hi)
            crossing = _growth(at(hi).eigenvalues(hi), floor)[1]  # the growing mode, above the crossing
            lam = at(flutter).eigenvalues(flutter)
            frequency = float(lam.imag[np.argmin(np.abs(lam - 1j * crossing))])
            break
    return StabilityResult(
        name=spec.name, options=options, speeds=swept, eigenvalues=eigs, flutter_speed=flutter,
        flutter_frequency=frequency, divergence_speed=float(divergence) if np.isfinite(divergence) else None,
        natural_frequencies=omega, panels=first.panels, coordinates=first.n, stopped_because=stopped,
    )  # fmt: skip
