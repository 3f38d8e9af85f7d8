"""The simulation model: everything fixed for a run, built once from a System and options (the Model).

See :mod:`pinflex.sim` for the coupled step it describes.
"""

from __future__ import annotations

import enum
import warnings as _warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .. import assembly as asm
from .. import beam as bm
from .. import reduction as rd
from .. import routes
from ..aero import lattice as la
from ..aero import uvlm as uv
from ..aero.gust import Gust
from ..aero.load_transfer import LoadTransfer
from ..errors import InputError, InputWarning
from ..routes import ElasticCoordinates, expand_all
from ..spec import JointLawKind

__all__ = [
    "SimulationError",
    "SimulationOptions",
    "StartKind",
    "AeroModel",
    "SimulationModel",
    "build_model",
    "elastic_coordinates",
    "driven_motion",
    "apply_driven",
    "initial_tree",
    "initial_coordinates",
    "input_warnings",
    "lift_direction",
    "MAX_STEPS",
    "MACH_LIMIT",
    "MOTION_STEPS",
    "WAKE_CHORDS",
    "mean_aerodynamic_chord",
    "WAKE_SPANS",
]


MAX_STEPS = 10**7
"""The most steps a run may ask for (``t_end / dt``): about a day of wall time at the shipped models' pace."""


WAKE_CHORDS = 20.0
"""The default wake's least length in mean aerodynamic chords of the lattice (:func:`mean_aerodynamic_chord`,
:attr:`SimulationOptions.wake_rows`): the chord of the surfaces that carry the lift, which a long
lightly loaded body (an aircraft's fuselage) does not stretch."""

WAKE_SPANS = 1.5
"""The default wake's least length in spans across the flow, the mirror image included
(:func:`pinflex.aero.lattice.span_across`). A truncated wake's trailing vortices end, and its last
row closes them, ``L`` behind the wing: the steady lift's deficit against a 1 km wake falls about as
``(b / L)^2``. At 1.5 spans it is 0.22% on the HALE wing (20 chords, 0.6 spans, left 1.05%, and its
tip 7% low: there lift and weight nearly cancel) and 0.27% on the folding wing, whose 20 chords are
1.7 spans."""


class SimulationError(InputError):
    """A system or options the simulator cannot run as declared (names the joint or component)."""


class StartKind(enum.Enum):
    """How a run starts (:attr:`SimulationOptions.start`, ``pinflex simulate --start``)."""

    AUTO = "auto"
    STATIC = "static"
    REST = "rest"


class AeroModel(enum.Enum):
    """The air of a run (:attr:`SimulationOptions.aero_model`, ``pinflex simulate --aero``)."""

    UVLM = "uvlm"
    """The nonlinear vortex lattice on the moving, deforming surface (the coupled step)."""
    LINEAR = "linear"
    """The coupled system linearized about the static start with the lattice's discrete wake state space
    (:mod:`pinflex.sim.linear`): small perturbations (control inputs) only."""
    ROM = "rom"
    """As ``LINEAR`` with the wake state balanced and truncated (``rom_order`` states)."""


@dataclass(frozen=True)
class SimulationOptions:
    """Time stepping and physics switches.

    Attributes
    ----------
    dt, t_end : float
        Time step and end time (s).
    aero : bool
        Couple the UVLM (prescribed wake).
    gravity : bool
        Apply the model file's gravity (``<pinflex:flight gravity=...>``) to the tree and the components.
    full_order : bool
        Ignore the model file's reduction routes and integrate every component in its nodal coordinates.
    wake_rows : int or None
        Wake truncation (rows); default the longer of :data:`WAKE_CHORDS` mean aerodynamic chords and
        :data:`WAKE_SPANS` spans, in rows of ``U dt``. A run from rest sheds one row a step, so its wake reaches the
        truncation only after that many steps; a static start begins with the whole truncated wake.
    tolerance : float
        The step's equations hold to this fraction of their largest force term (inertial, elastic,
        aerodynamic, gravity, joint); with aerodynamics the loads are those of the same iterate, so the
        coupling converges to the same tolerance.
    max_iterations : int
        Residual evaluations per step (each one UVLM step with aerodynamics on).
    initial_coordinates : dict of component name -> ndarray
        Initial elastic coordinates (e.g. a deflected state to release): nodal ``(N - 1, 6)`` for a
        full-order component, the route's ``(m,)`` retained coordinates otherwise.
    accept_estimated : bool
        Accept a step's first quasi-Newton correction without evaluating the residual there where
        the contraction measured on recent steps puts that residual within the tolerance (see the
        module notes); ``False`` evaluates every accepted iterate.
    start : StartKind
        How the run starts: ``STATIC`` from the static aeroelastic equilibrium at its initial joint
        angles with the steady wake (:mod:`pinflex.sim.start`), ``REST`` undeformed at rest with the
        air switched on at ``t = 0`` (an impulsive start), ``AUTO`` (default) static where the root is
        fixed, air or gravity load the structure and no initial coordinates are given, rest otherwise.
    aero_model : AeroModel
        The nonlinear lattice (default), or the linear run about the static start.
    rom_order : int or None
        The wake states an :attr:`AeroModel.ROM` run keeps; default those whose Hankel singular values
        are above :data:`pinflex.sim.linear.ROM_TOLERANCE` of the largest.
    gust : pinflex.aero.gust.Gust or None
        A frozen gust for the run, in place of the model file's ``<pinflex:gust>`` (carried by the file's
        flight velocity whatever its own ``free_stream``); ``None`` runs the file's, if any.
    morphing_transport : bool
        The transport term of a morphing surface's sliding chart (eq:sliding_attachment) in its surface
        velocity, its virtual map and its load pullback; ``False`` drops it (the parameter still moves
        the surface): a check that the term matters, not a model.
    load_transfer : pinflex.aero.load_transfer.LoadTransfer
        How the panel loads reach the structure; the default is the model's own map (loads at their
        pressure sites, pulled back there). The refined and proxy maps are the error budget's swaps
        (:mod:`pinflex.budget`); the run's recorded aerodynamic force stays the lattice's. Linear and ROM
        runs take the model's own map only.
    """

    dt: float = 0.005
    t_end: float = 1.0
    aero: bool = True
    gravity: bool = True
    full_order: bool = False
    wake_rows: int | None = None
    tolerance: float = 1e-6
    max_iterations: int = 30
    initial_coordinates: dict = field(default_factory=dict)
    accept_estimated: bool = True
    start: StartKind = StartKind.AUTO
    aero_model: AeroModel = AeroModel.UVLM
    rom_order: int | None = None
    gust: Gust | None = None
    morphing_transport: bool = True
    load_transfer: LoadTransfer = field(default_factory=LoadTransfer)


# ---------------------------------------------------------------------------------------------
def mean_aerodynamic_chord(planforms) -> float:
    """m: the mean aerodynamic chord of several planforms together, ``sum int c^2 dy / sum int c dy`` over
    their stations (the chord varying linearly between stations); a rectangular surface's chord."""
    chords = np.concatenate([np.asarray(p.chord, dtype=float) for p in planforms])
    if np.all(chords == chords[0]):
        return float(chords[0])  # exactly, so that the wake's rows do not move by round-off
    num = den = 0.0
    for p in planforms:
        y, c = np.asarray(p.y, dtype=float), np.asarray(p.chord, dtype=float)
        dy = np.abs(np.diff(y))
        den += float(np.sum(dy * (c[:-1] + c[1:]) / 2.0))
        num += float(np.sum(dy * (c[:-1] ** 2 + c[:-1] * c[1:] + c[1:] ** 2) / 3.0))
    return num / den


# the simulation model: everything fixed for a run, built once (Model)
# ---------------------------------------------------------------------------------------------


def elastic_coordinates(system: asm.System, *, full_order: bool = False) -> tuple[ElasticCoordinates, ...]:
    """The elastic coordinates of every component as its model file's ``<pinflex:reduction>`` declares
    (:func:`pinflex.routes.component_coordinates`); nodal for every component with ``full_order``.

    Raises
    ------
    SimulationError
        A route that cannot be built (names the file, the beam and the route).
    """
    out = []
    for c in system.components:
        spec = system.spec.beams[c.name]
        kind = rd.RouteKind.FULL if full_order else spec.route
        try:
            out.append(routes.component_coordinates(c.name, spec.model, kind, spec.retained, spec.condensed,
                                                    spec.torsion, spec.statics, spec.chordwise, spec.band))  # fmt: skip
        except rd.ReductionError as exc:
            said = str(exc).removeprefix(f"beam {c.name!r}: ")  # the route's own message names the beam
            raise SimulationError(f"{system.spec.path}: beam {c.name!r}: route {kind.value}: {said}") from exc
        except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:  # the beam's own matrices refuse
            hint = "; a reduced route needs a beam with mass and well-conditioned stiffness" if isinstance(
                exc, np.linalg.LinAlgError) else ""  # fmt: skip
            raise SimulationError(
                f"{system.spec.path}: beam {c.name!r}: route {kind.value} cannot be built ({type(exc).__name__}: {exc}){hint}"
            ) from exc
    return tuple(out)


@dataclass(frozen=True, eq=False)
class SimulationModel:
    """A run's fixed description (the Model of Pinocchio's Model/Data split): built once by
    :func:`build_model`, read by every step, never changed.

    Attributes
    ----------
    system : pinflex.assembly.System
    options : SimulationOptions
    data : pinocchio.Data
        Scratch buffers of the extended tree for Pinocchio's algorithms (no state is carried in them
        from one call to the next).
    roles : tuple of pinflex.assembly.JointRole
        One per joint of the file's tree.
    comps : tuple of ElasticCoordinates
        One per component, in the system's order.
    strain : pinflex.beam.StrainBatch
        Every component's elements, for the strain-energy gradient.
    r_offsets, n_offsets : ndarray (n_components + 1,)
        Offsets of each component's elastic coordinates in ``r`` and of its nodal coordinates in ``x``.
    nv, nv_ext, nr, nx : int
        Velocity sizes of the file's tree and the extended tree, elastic coordinates, nodal coordinates.
    driven_v, free_v : ndarray of int
        Velocity indices of the driven joints and of the free (unknown) tree coordinates.
    unknown : ndarray of int
        Rows of ``[v; r_dot]`` whose accelerations the step solves for (``free_v``, then every ``r``).
    stiffness_v, damping_v : ndarray (nv,)
        Spring-damper joints' stiffness (N m/rad) and damping (N m s/rad) by velocity index.
    one_dof : tuple of JointRole
        The 1-DoF joints (the history's and summary's torque columns).
    springs : tuple of JointRole
        The joints with a spring or a damper.
    stops : tuple of JointRole
        The unknown joints with a rotation stop (a finite URDF ``<limit>`` on a free or spring joint).
    gravity : ndarray (3,) or None
        Gravity (m/s^2) where the run applies it.
    lattice : pinflex.aero.lattice.Lattice or None
        One lattice over every surface, each on its beam's component; ``None`` without aerodynamics.
    surface_components : tuple of int
        The component of each surface (the lattice's order).
    flight : pinflex.aero.uvlm.FlightCondition
    gust : pinflex.aero.gust.Gust or None
        The run's gust (the options', else the file's), carried by ``flight``'s velocity.
    morphing : tuple of (pinflex.spec.MorphingLaw or None)
        Each surface's morphing law (the lattice's order; :func:`pinflex.sim.state.morphing_parameter`).
    gust_point : ndarray (3,)
        Where the history's ``gust_velocity_m_s`` is read: the lattice's node the gust's front reaches
        first, at the start (m, world frame).
    wake_rows : int or None
    uvlm_options : pinflex.aero.uvlm.UVLMOptions
    tips : tuple of ndarray (4, 4)
        Each component's tip reference pose (beam frame).
    round_off : float
        The elastic forces' round-off floor (N): a strain of 100 ulp times the largest stiffness.
    n_steps : int
    outermost : int or None
        The component whose tip lies farthest from the root at the initial joint angles, undeformed
        (its tip is the wing tip of ``wing_tip_displacement_m``); None without components.
    rigid_data : pinocchio.Data
        A second Data of the extended tree, for the undeformed configuration at the current angles.
    warnings : tuple of str
        What :func:`input_warnings` found suspect in the system and options (also issued as
        :class:`pinflex.errors.InputWarning` by :func:`build_model`).
    """

    system: asm.System
    options: SimulationOptions
    data: object
    roles: tuple
    comps: tuple
    strain: bm.StrainBatch
    r_offsets: np.ndarray
    n_offsets: np.ndarray
    nv: int
    nv_ext: int
    nr: int
    nx: int
    driven_v: np.ndarray
    free_v: np.ndarray
    unknown: np.ndarray
    stiffness_v: np.ndarray
    damping_v: np.ndarray
    one_dof: tuple
    springs: tuple
    gravity: np.ndarray | None
    lattice: object
    surface_components: tuple
    flight: uv.FlightCondition
    wake_rows: int | None
    uvlm_options: uv.UVLMOptions | None
    tips: tuple
    round_off: float
    n_steps: int
    warnings: tuple = ()
    outermost: int | None = None
    rigid_data: object = None
    gust: Gust | None = None
    gust_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    stops: tuple = ()
    morphing: tuple = ()

    @property
    def lift(self) -> np.ndarray:
        """The run's lift direction ``(3,)``: upward (against the file's gravity, else ``z``) and normal to the
        flight velocity (:func:`lift_direction`)."""
        return lift_direction(self.flight.velocity, self.system.spec.flight.gravity)

    @property
    def tree(self):
        """The file's joint tree (``pinocchio.Model``): the user's coordinates ``q, v``."""
        return self.system.tree

    @property
    def n_free(self) -> int:
        """The number of free tree coordinates among the unknowns."""
        return len(self.free_v)

    def split(self, r: np.ndarray) -> list[np.ndarray]:
        """``r`` (nr,) as each component's coordinates."""
        o = self.r_offsets
        return [r[o[k] : o[k + 1]] for k in range(len(self.comps))]


def build_model(system: asm.System, options: SimulationOptions = SimulationOptions()) -> SimulationModel:
    """The :class:`SimulationModel` of ``system`` under ``options`` (routes built or read from the cache,
    the lattice on the surfaces at the initial configuration, index maps).

    Raises
    ------
    SimulationError
        Options or a system the simulator cannot run (names the file, joint or component).
    """
    o = options
    if not (o.dt > 0 and o.t_end > 0):
        raise SimulationError(f"dt and t_end must be positive, got {o.dt}, {o.t_end}")
    if not (np.isfinite(o.dt) and np.isfinite(o.t_end)):
        raise SimulationError(f"dt and t_end must be finite, got {o.dt}, {o.t_end}")
    if o.dt > o.t_end:
        raise SimulationError(f"dt ({o.dt} s) must not exceed t_end ({o.t_end} s): the run would take no step")
    if o.t_end / o.dt > MAX_STEPS:
        raise SimulationError(
            f"t_end / dt = {o.t_end / o.dt:.3g} steps, above the limit of {MAX_STEPS:.0e} (t_end {o.t_end} s, dt {o.dt} s)"
        )
    if o.aero_model is not AeroModel.UVLM and not o.aero:
        raise SimulationError(f"{system.spec.path}: --aero {o.aero_model.value} linearizes the air: the run has none")
    if o.rom_order is not None and not (isinstance(o.rom_order, (int, np.integer)) and o.rom_order >= 1):
        raise SimulationError(f"{system.spec.path}: --rom must be a positive number of wake states, got {o.rom_order}")
    model, spec = system.tree, system.spec
    try:
        roles = asm.joint_roles(system)
    except asm.AssemblyError as exc:
        raise SimulationError(str(exc)) from exc
    comps = elastic_coordinates(system, full_order=o.full_order)
    names = [ec.name for ec in comps]
    for k in o.initial_coordinates:
        if k not in names:
            raise SimulationError(f"{spec.path}: initial coordinates for unknown component {k!r}")
    nv = model.nv
    roffs = np.cumsum([0] + [ec.size for ec in comps])
    noffs = np.cumsum([0] + [ec.n_nodal for ec in comps])
    nr = int(roffs[-1])
    driven_v = np.array([model.joints[r_.joint].idx_v for r_ in roles if r_.driven], dtype=int)
    free_v = np.array(
        [model.joints[r_.joint].idx_v + i for r_ in roles if not r_.driven for i in range(model.joints[r_.joint].nv)],
        dtype=int,
    )
    k_v, c_v = np.zeros(nv), np.zeros(nv)
    for r_ in roles:
        if r_.spring:
            k_v[model.joints[r_.joint].idx_v] = r_.stiffness
            c_v[model.joints[r_.joint].idx_v] = r_.damping
    g_vec = spec.flight.gravity
    partial = dict(
        system=system, options=o, data=system.data(), roles=roles, comps=comps,
        strain=bm.strain_batch([ec.beam for ec in comps], names), r_offsets=roffs, n_offsets=noffs,
        nv=nv, nv_ext=system.model.nv, nr=nr, nx=int(noffs[-1]), driven_v=driven_v, free_v=free_v,
        unknown=np.concatenate([free_v, nv + np.arange(nr)]).astype(int), stiffness_v=k_v, damping_v=c_v,
        one_dof=tuple(r_ for r_ in roles if model.joints[r_.joint].nv == 1),
        springs=tuple(r_ for r_ in roles if r_.spring),
        stops=tuple(r_ for r_ in roles if r_.stopped),
        gravity=g_vec if (o.gravity and np.any(g_vec)) else None,
        tips=tuple(ec.beam.reference_poses[-1] for ec in comps),
        # the elastic forces' round-off floor: a strain of one ulp times the largest stiffness (N)
        round_off=100 * np.finfo(float).eps * max([float(np.abs(ec.beam.stiffness).max()) for ec in comps] + [1.0]),
        n_steps=int(round(o.t_end / o.dt)),
        warnings=input_warnings(system, o),
        outermost=_outermost(system, roles, comps),
        rigid_data=system.data(),
    )  # fmt: skip
    for w in partial["warnings"]:
        _warnings.warn(w, InputWarning, stacklevel=2)
    return SimulationModel(**partial, **_aerodynamics(system, o, comps, roles, roffs))


def _outermost(system: asm.System, roles, comps) -> int | None:
    """The component whose undeformed tip lies farthest from the root at the initial joint angles."""
    if not comps:
        return None
    q, v, _ = initial_tree(system.tree, roles)
    zeros = [np.zeros((ec.n_nodal // 6, 6)) for ec in comps]
    q_e = asm.extended_state(system, q, v, zeros, zeros, maps=False)[0]
    B = asm.root_poses(system, system.data(), q_e)
    return int(np.argmax([np.linalg.norm((B[k] @ ec.beam.reference_poses[-1])[:3, 3]) for k, ec in enumerate(comps)]))


SEA_LEVEL_SOUND_SPEED = 340.29  # m/s, ISA at sea level
MACH_LIMIT = 0.3  # the vortex lattice is incompressible; above this its loads are off by more than ~5 %
MOTION_STEPS = 4  # a prescribed motion over fewer steps is an impulse the time step cannot resolve


def input_warnings(system: asm.System, options: SimulationOptions) -> tuple[str, ...]:
    """What can run but is suspect: a flight Mach number above :data:`MACH_LIMIT` with aerodynamics on
    (at the sea-level speed of sound), a prescribed motion shorter than :data:`MOTION_STEPS` steps, or one
    that starts after ``t_end``. Each message names the file, the element and the value."""
    spec, o = system.spec, options
    found = []
    speed = float(np.linalg.norm(spec.flight.velocity))
    if o.aero and spec.surfaces and speed / SEA_LEVEL_SOUND_SPEED > MACH_LIMIT:
        found.append(
            f"{spec.path}: <pinflex:flight>: {speed:.6g} m/s is Mach {speed / SEA_LEVEL_SOUND_SPEED:.3g} at "
            f"sea level; the vortex lattice is incompressible, its loads are not valid above Mach {MACH_LIMIT}"
        )
    for law in spec.joint_laws.values():
        if law.kind is not JointLawKind.PRESCRIBED or law.end_angle == law.start_angle:
            continue
        where = f"{spec.path}: <pinflex:joint name={law.joint!r}>"
        if law.duration < MOTION_STEPS * o.dt:
            found.append(
                f"{where}: a motion of {np.rad2deg(law.end_angle - law.start_angle):.6g} deg in {law.duration:.6g} s, "
                f"under {MOTION_STEPS} steps of dt = {o.dt:.6g} s: the step cannot resolve it (an impulse)"
            )
        if law.start >= o.t_end:
            found.append(f"{where}: the motion starts at {law.start:.6g} s, not before t_end = {o.t_end:.6g} s")
    found += _urdf_warnings(system)
    found += _rigid_children(system)
    steps = o.t_end / o.dt
    if abs(steps - round(steps)) > 1e-9 * max(steps, 1.0):
        found.append(
            f"t_end = {o.t_end:.6g} s is not a whole number of steps of dt = {o.dt:.6g} s: the run ends at "
            f"{round(steps) * o.dt:.6g} s"
        )
    return tuple(found)


def _rigid_children(system: asm.System) -> list:
    """A beam on a link joined by a ``fixed`` joint to a link that carries a beam: it stays on that link's
    rigid frame and its loads bypass that beam (a joint of another type rides on the beam's tip)."""
    spec, model = system.spec, system.spec.pin_model
    carried = {b.link: b.name for b in spec.beams.values()}
    out = []
    for frame in model.frames:
        if str(frame.type) != "BODY" or frame.name not in carried:
            continue
        joint = model.frames[frame.parentFrame]
        parent = model.frames[joint.parentFrame]
        if str(joint.type) == "FIXED_JOINT" and parent.name in carried and parent.name != frame.name:
            out.append(
                f"{spec.path}: <joint name={joint.name!r}>: fixed joint from link {parent.name!r} (beam "
                f"{carried[parent.name]!r}): beam {carried[frame.name]!r} stays on that link's rigid frame, its "
                "loads do not pass through the beam; a revolute joint with law='locked' carries it on the beam's tip"
            )
    return out


def _urdf_warnings(system: asm.System) -> list:
    """URDF content pinflex does not apply: a driven law's angle outside the joint's ``<limit>`` (the stops act on
    free and spring joints only, and the model file refuses those outside), and
    ``<dynamics damping= friction=>`` (joint damping is a ``spring_damper`` law)."""
    spec, tree = system.spec, system.tree
    out = []
    for law in spec.joint_laws.values():
        j = tree.getJointId(law.joint)
        if tree.joints[j].nq != 1:
            continue
        lo, hi = (
            float(tree.lowerPositionLimit[tree.joints[j].idx_q]),
            float(tree.upperPositionLimit[tree.joints[j].idx_q]),
        )
        angles = [law.start_angle, law.end_angle] if law.kind is JointLawKind.PRESCRIBED else [law.start_angle]
        if law.kind is JointLawKind.SPRING_DAMPER:
            angles.append(law.rest)
        bad = [a_ for a_ in angles if not lo - 1e-12 <= a_ <= hi + 1e-12]
        if bad and np.isfinite([lo, hi]).all() and hi > lo:
            out.append(
                f"{spec.path}: <joint name={law.joint!r}>: the law reaches {np.rad2deg(bad[0]):.6g} deg, outside its "
                f"URDF <limit> [{np.rad2deg(lo):.6g}, {np.rad2deg(hi):.6g}] deg, which a driven law is not held to"
            )
    for j in range(1, tree.njoints):
        sl = slice(tree.joints[j].idx_v, tree.joints[j].idx_v + tree.joints[j].nv)
        if np.any(tree.damping[sl] != 0) or np.any(tree.friction[sl] != 0):
            out.append(
                f"{spec.path}: <joint name={tree.names[j]!r}>: URDF <dynamics damping= friction=> is not applied "
                "(give the joint a spring_damper law)"
            )
    return out


def _check_shared_morphing(spec, lat, surf, poses, laws) -> None:
    """Refuse a morphing surface whose chart moves a node it shares with another surface: the lattice merges
    shared nodes at the reference and one surface owns each, so the other side would not follow the chart
    (a span morphing may share its root station, which does not move)."""
    if all(law is None for law in laws):
        return
    ring_surface = np.asarray(lat.operator.surface)
    users: dict = {}
    for ring, corners in enumerate(np.asarray(lat.rings)):
        for node in corners:
            users.setdefault(int(node), set()).add(int(ring_surface[ring]))
    for si, law in enumerate(laws):
        if law is None:
            continue
        shared = [n for n, who in users.items() if si in who and len(who) > 1]
        if not shared:
            continue
        att = surf[si].attachment
        alone = la.build_lattice([att], la.LatticeOptions(), root_poses=[poses[si]])
        X_all = uv.lattice_geometry(lat, [uv.SurfaceState(B=B) for B in poses]).nodes
        X_own = uv.lattice_geometry(alone, [uv.SurfaceState(B=poses[si])]).nodes
        tol = 1e-9 * max(float(np.ptp(X_all, axis=0).max()), 1e-300)
        for n in shared:
            k = int(np.argmin(np.linalg.norm(X_own - X_all[n], axis=1)))
            mp = alone.nodes
            rate = att.chart.evaluate(np.array([mp.patch[k]]), np.array([mp.u[k]]), np.array([mp.v[k]]), 0.0)[3]
            if np.linalg.norm(X_own[k] - X_all[n]) <= tol and np.abs(rate).max() > 0.0:
                others = sorted(users[n] - {si})
                raise SimulationError(
                    f"{spec.path}: <pinflex:morphing surface={law.surface!r}>: its chart moves a node it shares "
                    f"with surface {surf[others[0]].attachment.name!r} (at {np.round(X_all[n], 6).tolist()} m), "
                    "which would not follow it; a morphing surface may share only an edge its chart keeps"
                )


def _aerodynamics(system, o: SimulationOptions, comps, roles, roffs) -> dict:
    """The lattice (at the initial configuration), flight condition, wake rows and UVLM options of a run."""
    spec = system.spec
    surf = list(spec.surfaces.values())
    comp_of = {ec.name: k for k, ec in enumerate(comps)}
    flight = uv.FlightCondition(velocity=tuple(spec.flight.velocity), density=spec.flight.density)
    out = dict(lattice=None, surface_components=tuple(comp_of[s.beam] for s in surf), flight=flight,
               wake_rows=o.wake_rows, uvlm_options=None,
               morphing=tuple(spec.morphing.get(name) for name in spec.surfaces))  # fmt: skip
    if not (o.aero and surf):
        if o.gust is not None:
            raise SimulationError(f"{spec.path}: a gust needs the air: the run has no aerodynamics (or no surface)")
        return out
    q, v, _ = initial_tree(system.tree, roles)
    r = np.concatenate(initial_coordinates(spec.path, comps, o)) if comps else np.zeros(0)
    xs = [r[roffs[k] : roffs[k + 1]] for k in range(len(comps))]
    parts = expand_all(comps, xs, [np.zeros_like(x) for x in xs], curvature=False)
    q_e = asm.extended_state(system, q, v, [p_[0] for p_ in parts], [p_[1] for p_ in parts], maps=False)[0]
    B0 = asm.root_poses(system, system.data(), q_e)
    try:
        lat = la.build_lattice(
            [s.attachment for s in surf],
            la.LatticeOptions(symmetry=spec.flight.symmetry, rhs_at_station=o.load_transfer.rhs_station_proxy),
            root_poses=[B0[comp_of[s.beam]] for s in surf],
        )  # fmt: skip
    except la.LatticeError as exc:
        names = ", ".join(repr(s.attachment.name) for s in surf)
        raise SimulationError(
            f"{spec.path}: the surfaces {names} do not make one lattice: {exc} (surfaces overlap?)"
        ) from exc
    if not np.linalg.norm(flight.velocity) > 1e-6:
        raise SimulationError(
            f"{spec.path}: aerodynamics on but the flight velocity is zero (or below 1e-6 m/s): {list(flight.velocity)}"
        )
    _check_shared_morphing(spec, lat, surf, [B0[comp_of[s.beam]] for s in surf], out["morphing"])
    rows = o.wake_rows
    if rows is None:  # the longer of WAKE_CHORDS chords and WAKE_SPANS spans
        chord = mean_aerodynamic_chord([s.attachment.planform for s in surf])
        span = la.span_across(lat, flight.velocity, [B0[comp_of[s.beam]] for s in surf])
        length = max(WAKE_CHORDS * chord, WAKE_SPANS * span)
        rows = int(np.ceil(length / (np.linalg.norm(flight.velocity) * o.dt) - 1e-9))
    out.update(lattice=lat, wake_rows=rows, uvlm_options=uv.UVLMOptions(dt=o.dt, max_wake_rows=rows))
    out.update(_gust(spec, o, lat, flight))
    return out


def lift_direction(velocity, gravity) -> np.ndarray:
    """The unit lift direction ``(3,)``: upward (against ``gravity``, else world ``z``) and normal to the air's
    ``velocity`` (m/s, world frame); the upward direction itself where the air is still."""
    g = np.asarray(gravity, dtype=float)
    z = -g / np.linalg.norm(g) if np.any(g) else np.array([0.0, 0.0, 1.0])
    V = np.asarray(velocity, dtype=float)
    if not np.any(V):
        return z
    v = V / np.linalg.norm(V)
    e = z - (z @ v) * v
    return e / np.linalg.norm(e)


def _gust(spec, o: SimulationOptions, lat, flight: uv.FlightCondition) -> dict:
    """The run's gust carried by its flight velocity and the point its history column reads (the lattice's
    node the front reaches first); refused where its front is on the lattice at the start (the run starts
    from a gust-free state) or where the run is a linear one."""
    gust = o.gust if o.gust is not None else spec.gust
    if gust is None:
        return dict(gust=None)
    gust = replace(gust, free_stream=tuple(float(u) for u in flight.velocity))
    if o.aero_model is not AeroModel.UVLM:
        raise SimulationError(
            f"{spec.path}: --aero {o.aero_model.value} runs without gusts (the linear runs take the structure's "
            "inputs only): run the gust with --aero uvlm"
        )
    nodes = uv.lattice_geometry(lat).nodes
    s0 = gust.penetration(nodes, 0.0)
    if s0.max() > 0:
        raise SimulationError(
            f"{spec.path}: the {gust.kind.value} gust's front is {s0.max():.6g} m into the lattice at the start "
            "(t = 0): start it later or further upstream (the gust's start and origin); a run starts gust-free"
        )
    reach = float(np.max(gust.penetration(nodes, o.t_end)))
    if gust.sample_extent is not None and reach > gust.sample_extent:
        raise SimulationError(
            f"{spec.path}: the von-karman gust's sample ends at {gust.sample_extent:.6g} m of penetration, the run "
            f"reaches {reach:.6g} m by t_end = {o.t_end:g} s: give the gust a longer extent"
        )
    return dict(gust=gust, gust_point=np.array(nodes[int(np.argmax(s0))], dtype=float))


def initial_coordinates(path: str, comps, o: SimulationOptions) -> list[np.ndarray]:
    """Each component's initial elastic coordinates (``options.initial_coordinates``, zeros elsewhere)."""
    parts = []
    for ec in comps:
        r0 = np.asarray(o.initial_coordinates.get(ec.name, np.zeros(ec.size)), dtype=float).reshape(-1)
        if r0.shape != (ec.size,) or not np.isfinite(r0).all():
            what = "nodal coordinates (N - 1, 6)" if ec.route is None else f"route {ec.route.name} coordinates"
            raise SimulationError(
                f"{path}: initial coordinates of {ec.name!r} must be {ec.size} finite {what}, got shape {r0.shape}"
            )
        parts.append(r0)
    return parts


def initial_tree(model, roles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tree's ``(q, v, a)`` at ``t = 0``: neutral, each joint with a law at its start angle, the
    driven joints' motion at ``t = 0``."""
    import pinocchio as pin

    q = pin.neutral(model)
    for r_ in roles:
        if model.joints[r_.joint].nv == 1 and r_.law is not None:
            asm.set_joint_angle(model, q, r_.joint, r_.law.start_angle)
    v, a = np.zeros(model.nv), np.zeros(model.nv)
    apply_driven(model, driven_motion(roles, model, 0.0), q, v, a)
    return q, v, a


def driven_motion(roles, model, t: float) -> list[tuple[int, int, float, float, float]]:
    """The driven joints' ``(joint, velocity index, angle, rate, acceleration)`` at time ``t`` (rad, rad/s,
    rad/s^2); a driven joint without a law is locked at zero."""
    return [
        (r_.joint, model.joints[r_.joint].idx_v, *(r_.law.angle(t) if r_.law is not None else (0.0, 0.0, 0.0)))
        for r_ in roles
        if r_.driven
    ]


def apply_driven(model, motion, q, v, a) -> None:
    """Write a :func:`driven_motion` into ``(q, v, a)`` (in place)."""
    for j, i, th, dth, ddth in motion:
        asm.set_joint_angle(model, q, j, th)
        v[i], a[i] = dth, ddth
