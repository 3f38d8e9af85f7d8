"""Stability maps over fold angle (``pinflex stability MODEL --fold JOINTS=START:STOP:N``).

A folding wing's flutter and divergence speeds are functions of its fold angles. A map sets the fold
joints to each angle of the sweep and runs :func:`pinflex.sim.stability.stability` there, twice where a
hinge spring is given:

* locked: the joints held at the angle (:attr:`StabilityOptions.angles`), as a locked or actuated hinge;
* spring: each joint's law replaced by a spring-damper at rest at the angle (the hinge's own stiffness
  and damping, :class:`HingeSpring`), the joint a coordinate of the analysis: its static equilibrium
  under the air at each speed, and its rotation in the eigenvalues.

The other joints stay as the options hold them. An angle whose analysis cannot start (no equilibrium at
the first speed, a model the lattice refuses there) is kept in the map with its reason.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .. import assembly as asm
from ..aero import lattice as la
from ..aero import uvlm as uv
from ..errors import InputError, NumericalFailure
from ..spec import JointLaw, JointLawKind
from .model import SimulationError
from .stability import StabilityOptions, StabilityResult, stability

__all__ = ["HingeSpring", "FoldMapOptions", "FoldMapResult", "FOLD_MAP_KEYS", "fold_map"]


@dataclass(frozen=True)
class HingeSpring:
    """A fold hinge's spring (N m/rad) and damper (N m s/rad), at rest at the map's angle."""

    stiffness: float
    damping: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.stiffness) and self.stiffness > 0):
            raise InputError(f"fold map: the hinge stiffness must be positive (N m/rad), got {self.stiffness}")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise InputError(f"fold map: the hinge damping must be non-negative (N m s/rad), got {self.damping}")


@dataclass(frozen=True)
class FoldMapOptions:
    """Options of :func:`fold_map`.

    Attributes
    ----------
    joints : tuple of str
        The fold joints set to each angle (1-DoF joints of the model).
    angles : tuple of float
        The fold angles (rad).
    spring : HingeSpring or None
        Also map the joints sprung (``None``: locked only).
    stability : StabilityOptions
        The analysis at each angle (its ``angles`` hold the other joints).
    """

    joints: tuple
    angles: tuple
    spring: HingeSpring | None = None
    stability: StabilityOptions = field(default_factory=StabilityOptions)


FOLD_MAP_KEYS: dict[str, str] = {
    "model": "the model's name",
    "joints": "the fold joints set to each angle",
    "angles": "the fold angles (deg)",
    "aero": "'strip' or 'uvlm'",
    "about": "'equilibrium' or 'reference'",
    "panels": "strips or rings",
    "speeds": "the swept speeds (m/s)",
    "flutter_speed": "per angle, the locked hinge's flutter speed (m/s) or null",
    "flutter_frequency_rad_s": "per angle, its frequency (rad/s) or null",
    "divergence_speed": "per angle, the locked hinge's divergence speed (m/s) or null",
    "flutter_below_swept": "per angle, true where the first speed is unstable already (flutter_speed then bounds it)",
    "locked": "per angle, the locked hinge's analysis (pinflex.sim.stability.STABILITY_KEYS), or {'failed': reason}",
    "spring": "null, or the sprung hinge's stiffness_Nm_rad, damping_Nm_s_rad and per angle flutter_speed, "
    "flutter_frequency_rad_s, flutter_below_swept, divergence_speed and the analysis",
}
"""The keys of ``pinflex stability --fold ... --json`` and :meth:`FoldMapResult.summary`."""


@dataclass(frozen=True, eq=False)
class FoldMapResult:
    """Per angle the locked (and sprung) analyses: a :class:`StabilityResult`, or the reason it failed."""

    name: str
    options: FoldMapOptions
    speeds: np.ndarray
    locked: list
    spring: list | None
    panels: int

    def summary(self) -> dict:
        """The :data:`FOLD_MAP_KEYS` of the map."""

        def column(results):
            rows = [r.summary() if isinstance(r, StabilityResult) else {"failed": r} for r in results]
            return {
                "flutter_speed": [r.get("flutter_speed") for r in rows],
                "flutter_frequency_rad_s": [r.get("flutter_frequency_rad_s") for r in rows],
                "flutter_below_swept": [bool(r.get("flutter_below_swept")) for r in rows],
                "divergence_speed": [r.get("divergence_speed") for r in rows],
                "points": rows,
            }

        locked = column(self.locked)
        spring = None
        if self.spring is not None:
            spring = {"stiffness_Nm_rad": self.options.spring.stiffness,
                      "damping_Nm_s_rad": self.options.spring.damping, **column(self.spring)}  # fmt: skip
        o = self.options.stability
        return {
            "model": self.name,
            "joints": list(self.options.joints),
            "angles": [float(np.rad2deg(a)) for a in self.options.angles],
            "aero": o.aero.value,
            "about": o.about.value,
            "panels": self.panels,
            "speeds": [float(s) for s in self.speeds],
            "flutter_speed": locked["flutter_speed"],
            "flutter_frequency_rad_s": locked["flutter_frequency_rad_s"],
            "flutter_below_swept": locked["flutter_below_swept"],
            "divergence_speed": locked["divergence_speed"],
            "locked": locked["points"],
            "spring": spring,
        }


def _sprung(system: asm.System, joints, angle: float, spring: HingeSpring) -> asm.System:
    """``system`` with each of ``joints`` on a spring-damper law at rest at ``angle``."""
    spec = system.spec
    laws = dict(spec.joint_laws)
    for j in joints:
        laws[j] = JointLaw(j, JointLawKind.SPRING_DAMPER, start_angle=angle, end_angle=angle,
                           stiffness=spring.stiffness, damping=spring.damping, rest=angle)  # fmt: skip
    return asm.build_system(dataclasses.replace(spec, joint_laws=laws))


def _one(system, speeds, options):
    try:
        return stability(system, speeds, options)
    except (NumericalFailure, la.LatticeError, uv.AeroError) as exc:  # this angle cannot start: kept, with why
        return f"{type(exc).__name__}: {exc}"


def fold_map(system: asm.System, speeds, options: FoldMapOptions) -> FoldMapResult:
    """Flutter and divergence speeds against fold angle (see the module notes).

    Raises
    ------
    SimulationError
        No joints or angles, a joint the model lacks or that is not a 1-DoF joint, a fold joint also
        held by ``options.stability.angles``, or speeds :func:`stability` refuses.
    """
    spec, tree = system.spec, system.tree
    joints, angles = tuple(options.joints), tuple(float(a) for a in options.angles)
    if not joints or not angles:
        raise SimulationError(f"{spec.path}: a fold map needs joints and angles, got {joints} and {angles}")
    for j in joints:
        if not tree.existJointName(j) or tree.joints[tree.getJointId(j)].nv != 1:
            raise SimulationError(f"{spec.path}: --fold {j}: no 1-DoF joint of that name")
        if j in options.stability.angles:
            raise SimulationError(f"{spec.path}: --fold {j}: the joint is also held by --angle")
    if not np.all(np.isfinite(angles)):
        raise SimulationError(f"{spec.path}: --fold: the angles must be finite, got {angles}")
    v = np.asarray(speeds, dtype=float)
    if v.ndim != 1 or not len(v) or not np.all(np.isfinite(v)) or np.any(v <= 0) or np.any(np.diff(v) <= 0):
        raise SimulationError(f"{spec.path}: the speeds must be positive, finite and ascending, got {v.tolist()}")
    base = options.stability
    locked, sprung, panels = [], [] if options.spring is not None else None, 0
    for a in angles:  # one analysis per angle (and hinge): each its own sweep of equilibria
        held = dataclasses.replace(base, angles={**base.angles, **{j: a for j in joints}})
        locked.append(_one(system, speeds, held))
        if sprung is not None:
            sprung.append(_one(_sprung(system, joints, a, options.spring), speeds, base))
    for r in locked + (sprung or []):
        if isinstance(r, StabilityResult):
            panels = r.panels
            break
    return FoldMapResult(spec.name, options, np.asarray(speeds, dtype=float), locked, sprung, panels)
