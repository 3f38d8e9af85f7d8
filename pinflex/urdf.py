"""The URDF joint graph, checked before Pinocchio reads the text.

Pinocchio's URDF builder trusts its input: a joint cycle or a chain of a few thousand joints ends the
process (SIGSEGV in ``pinocchio.buildModelFromXML``), a zero joint axis or an inertia no body can have
is taken as written. :func:`check_tree` reads the ``<link>`` and ``<joint>`` elements of a parsed
``<robot>`` and refuses, with an :class:`UrdfTreeError` naming the file, the element and the value,
anything but one tree within the stated limits (:class:`pinflex.spec.ModelLimits`):

* unique link and joint names; every joint's ``parent`` and ``child`` a link of the file, distinct;
* every link the child of at most one joint, exactly one root link, every link reached from it once
  (no cycle, no second tree), no path longer than ``tree_depth`` joints;
* a known joint ``type``; a non-zero, finite ``<axis>`` on revolute, continuous and prismatic joints;
* ``<inertial>``: a finite mass ``>= 0`` and a symmetric inertia whose principal moments are
  non-negative and obey the triangle inequality ``I_1 <= I_2 + I_3`` (the moments of a rigid body).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .errors import InputError
from .spec import LIMITS, ModelLimits

__all__ = ["UrdfTreeError", "UrdfTree", "check_tree", "JOINT_TYPES"]

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
_AXIS_TYPES = ("revolute", "continuous", "prismatic")
_INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


class UrdfTreeError(InputError):
    """A URDF ``<link>``/``<joint>`` graph that is not one tree within the limits, or a joint or link Pinocchio
    would take as written though no mechanism has it; the message names the file, the element and the value."""


class UrdfTree(NamedTuple):
    """The checked graph: the root link, link names in file order, joint name -> type, joint name -> (parent, child)."""

    root: str
    links: tuple
    joint_types: dict
    joint_links: dict


def _where(path: str, kind: str, name) -> str:
    return f"{path}: <{kind}" + (f" name={name!r}" if name is not None else "") + ">"


def _numbers(path: str, kind: str, name, el, attr: str, n: int) -> np.ndarray:
    text = el.get(attr)
    parts = text.split() if text is not None else []
    try:
        x = np.array([float(p) for p in parts])
    except ValueError:
        x = np.array([])
    if len(x) != n or not np.all(np.isfinite(x)):
        raise UrdfTreeError(f"{_where(path, kind, name)}: <{el.tag} {attr}=> needs {n} finite numbers, got {text!r}")
    return x


def _check_inertial(path: str, name: str, link) -> None:
    inertial = link.find("inertial")
    if inertial is None:
        return
    mass_el = inertial.find("mass")
    if mass_el is not None:
        (mass,) = _numbers(path, "link", name, mass_el, "value", 1)
        if mass < 0:
            raise UrdfTreeError(f"{_where(path, 'link', name)}: negative mass {mass:g} kg")
    inertia = inertial.find("inertia")
    if inertia is None:
        return
    v = {}
    for k in _INERTIA:
        v[k] = _numbers(path, "link", name, inertia, k, 1)[0] if inertia.get(k) is not None else 0.0
    Ic = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]])
    lam = np.linalg.eigvalsh(Ic)
    tol = 1e-9 * max(float(np.abs(lam).max()), np.finfo(float).tiny)
    moments = ", ".join(f"{x:.6g}" for x in lam)
    if lam[0] < -tol:
        raise UrdfTreeError(
            f"{_where(path, 'link', name)}: the <inertia> is not positive semi-definite "
            f"(principal moments {moments} kg m^2)"
        )
    if lam[2] > lam[0] + lam[1] + tol:
        raise UrdfTreeError(
            f"{_where(path, 'link', name)}: the <inertia> breaks the triangle inequality I_3 <= I_1 + I_2 "
            f"(principal moments {moments} kg m^2): no rigid body has it"
        )


def _cycle_through(start: str, parent_of: dict, joint_of: dict) -> list:
    """The joints of the cycle reached by following parents from ``start`` (every link on it has a parent),
    in file order (``joint_of`` was filled in file order)."""
    seen, link = [], start
    while link not in seen:
        seen.append(link)
        link = parent_of[link]
    loop = {joint_of[k] for k in seen[seen.index(link) :]}
    return [j for j in joint_of.values() if j in loop]  # in file order


def _named(path: str, robot, kind: str, limit: int) -> list:
    """``(element, name)`` of the ``<kind>`` elements, at most ``limit`` of them, each named once."""
    elements = robot.findall(kind)
    if len(elements) > limit:
        raise UrdfTreeError(f"{path}: {len(elements)} <{kind}> elements, above the limit of {limit}")
    seen, out = set(), []
    for el in elements:
        name = el.get("name")
        if not name:
            raise UrdfTreeError(f"{_where(path, kind, None)}: missing attribute 'name'")
        if not name.isprintable() or name != name.strip():
            raise UrdfTreeError(f"{_where(path, kind, name)}: a name with a control character or outer spaces")
        if name in seen:
            raise UrdfTreeError(f"{_where(path, kind, name)}: duplicate {kind} name")
        seen.add(name)
        out.append((el, name))
    return out


def _links(path: str, robot, limits: ModelLimits) -> list:
    named = _named(path, robot, "link", limits.links)
    if not named:
        raise UrdfTreeError(f"{path}: the <robot> has no <link>")
    for el, name in named:
        _check_inertial(path, name, el)
    return [name for _, name in named]


def _joints(path: str, robot, links: list, limits: ModelLimits) -> tuple[dict, dict]:
    known = set(links)
    types, ends = {}, {}
    for el, name in _named(path, robot, "joint", limits.joints):
        jt = el.get("type")
        if jt not in JOINT_TYPES:
            raise UrdfTreeError(
                f"{_where(path, 'joint', name)}: type must be one of {', '.join(JOINT_TYPES)}, got {jt!r}"
            )
        pair = []
        for side in ("parent", "child"):
            s = el.find(side)
            link = None if s is None else s.get("link")
            if link is None:
                raise UrdfTreeError(f"{_where(path, 'joint', name)}: missing <{side} link=...>")
            if link not in known:
                raise UrdfTreeError(f"{_where(path, 'joint', name)}: {side} link {link!r} is not a <link> of the file")
            pair.append(link)
        if el.find("mimic") is not None:
            raise UrdfTreeError(
                f"{_where(path, 'joint', name)}: <mimic> joints are not supported (give each joint its law)"
            )
        if pair[0] == pair[1]:
            raise UrdfTreeError(f"{_where(path, 'joint', name)}: joins link {pair[0]!r} to itself")
        if jt in _AXIS_TYPES and el.find("axis") is not None:
            axis = _numbers(path, "joint", name, el.find("axis"), "xyz", 3)
            if not np.linalg.norm(axis) > 1e-12:
                raise UrdfTreeError(f"{_where(path, 'joint', name)}: zero <axis xyz={el.find('axis').get('xyz')!r}>")
        types[name], ends[name] = jt, tuple(pair)
    return types, ends


def check_tree(robot, path: str = "<string>", limits: ModelLimits = LIMITS) -> UrdfTree:
    """Check the ``<link>``/``<joint>`` graph of a parsed URDF ``<robot>`` element (see the module notes).

    Parameters
    ----------
    robot : xml.etree.ElementTree.Element
        The ``<robot>`` element (parsed with defusedxml).
    path : str
        The file, named in every message.
    limits : ModelLimits

    Raises
    ------
    UrdfTreeError
    """
    links = _links(path, robot, limits)
    types, ends = _joints(path, robot, links, limits)
    parent_of, joint_of = {}, {}
    for name, (parent, child) in ends.items():
        if child in parent_of:
            raise UrdfTreeError(
                f"{_where(path, 'joint', name)}: link {child!r} is already the child of joint {joint_of[child]!r} "
                "(a link has one parent joint; a closed loop is not a tree)"
            )
        parent_of[child], joint_of[child] = parent, name
    roots = [k for k in links if k not in parent_of]
    if not roots:
        cycle = _cycle_through(links[0], parent_of, joint_of)
        raise UrdfTreeError(f"{path}: no root link: the joints {', '.join(map(repr, cycle))} close a loop")
    if len(roots) > 1:
        raise UrdfTreeError(
            f"{path}: {len(roots)} root links ({', '.join(map(repr, roots[:5]))}{', ...' if len(roots) > 5 else ''}): "
            "the joints must join every link into one tree"
        )
    children = {k: [] for k in links}
    for child, parent in parent_of.items():
        children[parent].append(child)
    depth, level, frontier = {roots[0]: 0}, 0, [roots[0]]
    while frontier:
        level += 1
        frontier = [c for k in frontier for c in children[k]]
        if frontier and level > limits.tree_depth:
            raise UrdfTreeError(
                f"{_where(path, 'link', frontier[0])}: {level} joints below the root, above the depth limit of "
                f"{limits.tree_depth}"
            )
        depth.update((c, level) for c in frontier)
    unreached = [k for k in links if k not in depth]
    if unreached:
        cycle = _cycle_through(unreached[0], parent_of, joint_of)
        raise UrdfTreeError(
            f"{path}: link {unreached[0]!r} is not reached from the root {roots[0]!r}: the joints "
            f"{', '.join(map(repr, cycle))} close a loop"
        )
    return UrdfTree(root=roots[0], links=tuple(links), joint_types=types, joint_links=ends)
