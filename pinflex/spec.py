"""The typed model spec: what a model file declares, as dataclasses and enums (the Model of the Model/Data split).

:mod:`pinflex.io` parses XML into these types and does nothing else; :mod:`pinflex.assembly` and
:mod:`pinflex.sim` read them. No kind here is a string: a joint's law is a :class:`JointLawKind`,
a component's reduction route a :class:`pinflex.reduction.RouteKind` (which knows its degree), the
tree's root a :class:`RootKind`. Units are SI and radians throughout (``io`` converts the file's
declared units); the schema is ``docs/design.md`` section 4.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import attachment as at
from . import beam as bm
from .aero.gust import Gust
from .aero.lattice import SymmetryPlane
from .reduction import RouteKind, TipStatics

__all__ = [
    "RootKind",
    "RouteKind",
    "TipStatics",
    "JointLawKind",
    "JointLaw",
    "smooth_step",
    "MorphingKind",
    "MorphingLaw",
    "STOP_STIFFNESS",
    "BeamSpec",
    "SurfaceSpec",
    "FlightSpec",
    "SymmetryPlane",
    "ModelSpec",
    "ModelLimits",
    "LIMITS",
]


class RootKind(enum.Enum):
    """The tree's root: clamped to the world (a wind tunnel) or a free-flying joint."""

    FIXED = "fixed"
    FREE = "free"


class JointLawKind(enum.Enum):
    """A joint's morphing law: a prescribed angle history, locked at its angle, free, or a spring-damper."""

    PRESCRIBED = "prescribed"
    LOCKED = "locked"
    FREE = "free"
    SPRING_DAMPER = "spring_damper"

    @property
    def driven(self) -> bool:
        """Whether the law imposes the joint's motion (its row then gives the actuator torque)."""
        return self in (JointLawKind.PRESCRIBED, JointLawKind.LOCKED)


STOP_STIFFNESS = 1.0e3
"""A rotation stop's default stiffness (N m/rad): ``stop_stiffness=`` of ``<pinflex:joint>`` sets it per joint."""


@dataclass(frozen=True)
class JointLaw:
    """The morphing law of a joint (angles in rad, times in s, N m/rad, N m s/rad).

    ``PRESCRIBED``: ``q(t) = a + (b - a) S((t - start) / duration)`` with the quintic smooth step
    ``S(s) = 10 s^3 - 15 s^4 + 6 s^5`` (zero rate and acceleration at both ends).

    ``lower``, ``upper`` (rad): the rotation stops of a ``FREE`` or ``SPRING_DAMPER`` joint (the URDF
    joint's ``<limit>``; infinite without one). Past a stop the joint feels a penalty torque of stiffness
    ``stop_stiffness`` and damping ``stop_damping``, both rising over the first
    :data:`pinflex.assembly.STOP_ONSET` past the stop (:meth:`pinflex.assembly.JointRole.stop_torque`).
    """

    joint: str
    kind: JointLawKind
    start_angle: float = 0.0
    end_angle: float = 0.0
    start: float = 0.0
    duration: float = 1.0
    stiffness: float = 0.0
    damping: float = 0.0
    rest: float = 0.0
    lower: float = -np.inf
    upper: float = np.inf
    stop_stiffness: float = STOP_STIFFNESS
    stop_damping: float = 0.0

    def angle(self, t: float) -> tuple[float, float, float]:
        """``(q, q_dot, q_ddot)`` of a prescribed law at time ``t`` (rad, rad/s, rad/s^2); constant
        ``start_angle`` otherwise."""
        if self.kind is not JointLawKind.PRESCRIBED:
            return self.start_angle, 0.0, 0.0
        return smooth_step(t, self.start_angle, self.end_angle, self.start, self.duration)


def smooth_step(t: float, a: float, b: float, start: float, duration: float) -> tuple[float, float, float]:
    """``(f, f_dot, f_ddot)`` of ``f(t) = a + (b - a) S((t - start) / duration)``, the quintic smooth step
    ``S(s) = 10 s^3 - 15 s^4 + 6 s^5`` clamped to ``[0, 1]`` (zero rate and acceleration at both ends)."""
    s = min(max((t - start) / duration, 0.0), 1.0)
    d = b - a
    S, dS, ddS = (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )
    inside = 0.0 < (t - start) / duration < 1.0
    return a + d * S, d * dS / duration if inside else 0.0, d * ddS / duration**2 if inside else 0.0


class MorphingKind(enum.Enum):
    """How a surface's morphing parameter moves its attachment chart (eq:sliding_attachment).

    ``SPAN``: the surface stretches along its beam, its stations' material coordinates ``s`` moving
    away from its root station in proportion, its outermost by ``amount`` per unit of the parameter
    (span extension: the surface slides out over the beam's section field). ``CHORD``: the chord
    grows aft, the trailing edge's section coordinate ``upsilon`` moving by ``amount`` per unit and
    every chordwise point in proportion (a trailing-edge extension); the leading edge stays.
    """

    SPAN = "span"
    CHORD = "chord"


@dataclass(frozen=True)
class MorphingLaw:
    """The morphing parameter ``alpha(t)`` of a surface (dimensionless; the chart moves by ``amount`` m per
    unit): ``alpha = a + (b - a) S((t - start) / duration)`` with the quintic smooth step of
    :func:`smooth_step` (``start_value`` ``a``, ``end_value`` ``b``), prescribed like a joint's angle."""

    surface: str
    kind: MorphingKind
    amount: float
    start_value: float = 0.0
    end_value: float = 1.0
    start: float = 0.0
    duration: float = 1.0

    def value(self, t: float) -> tuple[float, float, float]:
        """``(alpha, alpha_dot, alpha_ddot)`` at time ``t`` (1, 1/s, 1/s^2)."""
        return smooth_step(t, self.start_value, self.end_value, self.start, self.duration)


@dataclass(frozen=True, eq=False)
class BeamSpec:
    """A beam component: the beam model (link frame), its link and its reduction route.

    ``retained``: the route's retained bending modes; ``torsion``: its torsion modes; ``chordwise``: its
    chordwise bending modes; ``band``: instead of those, every mode with its natural frequency in
    ``[low, high]`` rad/s; ``statics``: the
    tip statics it retains besides; ``condensed``: its condensed directions (``None``: the default
    basis of modal derivatives, :func:`pinflex.reduction.reduction_bases`).
    """

    name: str
    link: str
    model: bm.BeamModel
    route: RouteKind = RouteKind.FULL
    retained: int = 3
    condensed: int | None = None
    torsion: int = 0
    statics: TipStatics = TipStatics.NONE
    chordwise: int = 0
    band: tuple | None = None


class SurfaceSpec(NamedTuple):
    """A lifting surface: its attachment to a beam's sections and the beam's name (unpacks as a pair)."""

    attachment: at.Attachment
    beam: str


@dataclass(frozen=True, eq=False)
class FlightSpec:
    """The flight condition: the air's velocity in the world frame ``(3,)`` (m/s; the air moves, the root
    does not), its density (kg/m^3), gravity ``(3,)`` (m/s^2) and the aerodynamic symmetry plane
    (:class:`pinflex.aero.lattice.SymmetryPlane`; ``XZ``: the plane ``y = 0`` of the world frame a mirror)."""

    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    density: float = 1.225
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    symmetry: SymmetryPlane = SymmetryPlane.NONE

    def __post_init__(self):
        object.__setattr__(self, "velocity", np.array(self.velocity, dtype=float).reshape(3))
        object.__setattr__(self, "gravity", np.array(self.gravity, dtype=float).reshape(3))
        object.__setattr__(self, "density", float(self.density))


@dataclass(frozen=True, eq=False)
class ModelSpec:
    """Everything a model file declares: the Pinocchio tree and the pinflex components.

    Attributes
    ----------
    name, path : str
        The model's name and the file it was read from (named in every error message).
    pin_model : pinocchio.Model
        The joint tree (with a free-flyer root when ``root is RootKind.FREE``).
    root : RootKind
    sections : dict of str -> pinflex.beam.Section
    beams : dict of str -> BeamSpec
        In file order (the order of the system's components).
    surfaces : dict of str -> SurfaceSpec
    joint_laws : dict of str -> JointLaw
        By joint name; a joint without a law is locked at its neutral angle.
    flight : FlightSpec
    gust : pinflex.aero.gust.Gust or None
        The file's ``<pinflex:gust>``, carried by the flight velocity; ``None`` without one.
    morphing : dict of str -> MorphingLaw
        By surface name: the surfaces whose attachment chart slides with a prescribed parameter.
    """

    name: str
    path: str
    pin_model: object
    root: RootKind
    sections: dict
    beams: dict
    surfaces: dict
    joint_laws: dict
    flight: FlightSpec = field(default_factory=FlightSpec)
    gust: Gust | None = None
    morphing: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ModelLimits:
    """The stated size limits of a model, checked before anything is allocated (docs/design.md section 4).

    Each bounds what a run on a workstation can hold and do in reasonable time; a model file above one
    is an :class:`pinflex.io.ModelFileError` naming the element, the value and the limit.

    Attributes
    ----------
    file_bytes : int
        A model file's size.
    links, joints : int
        URDF ``<link>`` and ``<joint>`` elements (Pinocchio's URDF builder recurses once per joint).
    tree_depth : int
        Joints on the longest path from the root link.
    elements_per_beam, elements : int
        Beam elements of one beam (``elements`` times its segments) and of the whole model.
    points_per_beam, stations_per_surface : int
        ``<pinflex:point>`` of a beam and ``<pinflex:station>`` of a surface.
    retained, retained_quadratic, retained_cubic : int
        Retained modes of a ``linear``, ``H2`` and ``H2+H3`` route: building the static manifold costs a
        static solve per quadratic (``m (m+1) / 2``) and cubic (``m (m+1) (m+2) / 6``) direction and
        polynomial cards in ``m`` variables, minutes above these; also at most the beam's free
        coordinates, ``6 * elements``.
    chordwise, spanwise : int
        Panels per patch in each direction.
    panels : int
        Bound vortex rings of the whole model (the influence matrix is dense: ``panels**2`` doubles).
    """

    file_bytes: int = 8 * 2**20
    links: int = 257
    joints: int = 256
    tree_depth: int = 256
    elements_per_beam: int = 200
    elements: int = 800
    points_per_beam: int = 256
    stations_per_surface: int = 256
    retained: int = 8
    retained_quadratic: int = 6
    retained_cubic: int = 4
    chordwise: int = 64
    spanwise: int = 1024
    panels: int = 2048


LIMITS = ModelLimits()
