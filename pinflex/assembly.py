"""Components on the Pinocchio tree: root poses and twists, and the cotangent pullback of loads (paper Sec. 2.1, 7.1, App. E).

A flexible component is mounted on a link of the model file: the link's body frame is its root
pose ``B_i`` (eq:root_pose), and the frame's body velocity is its root twist; Pinocchio's frame
Jacobian in the LOCAL frame is the root-twist recursion (eq:root_twist) written as one map,
``V_Bi = J_i(q) v``. Loads reach the tree's generalized forces by the transposed maps
(eq:graph_pullback): a root wrench ``w_i`` (body frame, ``[f; m]``, eq:pairing) contributes
``J_i^T w_i``. The same covector can be accumulated joint by joint: with ``w_j^loc`` the wrench
of everything mounted on joint ``j``'s body, expressed in the joint frame, the subtree wrenches are

    ``W_j = w_j^loc + sum_{children c} Ad_{(jMc)^-1}^T W_c``   (eq:W3, eq:W2, eq:W1)

and the joint generalized force is ``Q_j = S_j^T W_j`` (eq:joint_forces_three): a proximal joint
receives the wrench of its whole subtree, a distal one only its own.

This module is the first part of the assembly: the component graph and the load pullback. The
coupled equations of motion build on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from . import element as el
from . import lie
from .errors import InputError
from .kernels import kernel, se3
from .kernels.section import section_kernel, section_kernel_parallel
from .kernels.threads import kernel_region
from .spec import JointLaw, JointLawKind, ModelSpec, RootKind

__all__ = [
    "AssemblyError",
    "Component",
    "Port",
    "System",
    "build_system",
    "JointRole",
    "joint_roles",
    "joint_angle",
    "set_joint_angle",
    "extended_state",
    "root_poses",
    "root_jacobians",
    "root_twists",
    "RootKinematics",
    "root_kinematics",
    "pullback_root_wrenches",
    "external_forces",
    "subtree_wrenches",
    "joint_forces",
    "port_powers",
    "component_inertia",
    "elastic_sizes",
    "system_mass_matrix",
    "system_bias_forces",
    "system_inertial_terms",
    "system_loaded_terms",
    "kinetic_energy",
    "gravity_forces",
    "gravity_wrench",
]


class AssemblyError(InputError):
    """A system that cannot be assembled (names the component, link or joint)."""


@dataclass(frozen=True, eq=False)
class Component:
    """A flexible component on a link: ``frame`` is the link's body frame in the Pinocchio model, ``joint`` its parent joint."""

    name: str
    link: str
    frame: int
    joint: int


@dataclass(frozen=True, eq=False)
class Port:
    """A joint carried by the distal section of a flexible component (a serial flexible chain, App. E).

    In the extended tree it hangs from a 6-DoF port joint whose configuration is the tip section's
    nodal pose ``Exp(x_N)`` relative to its reference, so the joint and everything beyond it move
    with the component's elastic coordinates.

    Attributes
    ----------
    component : int
        Index of the carrying component in ``System.components``.
    joint : int
        The port joint in the extended model.
    """

    component: int
    joint: int


@dataclass(frozen=True, eq=False)
class System:
    """The Pinocchio tree of a model file with its flexible components (Model).

    Attributes
    ----------
    spec : pinflex.spec.ModelSpec
        What the model file declares (:func:`pinflex.io.load_model` fills it).
    model : pinocchio.Model
        The extended tree: the file's tree with a 6-DoF port joint between every flexible link and
        the joints it carries (identical to ``tree`` when no joint hangs from a flexible link). The
        functions of this module take its configuration ``q``, velocity ``v`` (``nq``, ``nv``).
    components : tuple of Component
        One per beam of the file, in file order (frames of ``model``).
    tree : pinocchio.Model
        The file's joint tree (the user's coordinates; :func:`extended_state` maps them to ``model``'s).
    ports : tuple of Port
    joint_map : tuple of int
        ``joint_map[j]``: the extended model's joint for the tree's joint ``j``.
    """

    spec: ModelSpec
    model: object
    components: tuple
    tree: object = None
    ports: tuple = ()
    joint_map: tuple = ()

    def data(self):
        """A fresh ``pinocchio.Data`` of the extended model (the Data of the Model/Data split)."""
        return self.model.createData()


def _extended_tree(spec: ModelSpec):
    """The file's tree with port joints: every joint whose parent link carries a beam hangs from that beam's tip.

    Returns ``(model, ports, joint_map)``; ports as ``(beam name, port joint)``.
    """
    import pinocchio as pin

    tree = spec.pin_model
    beam_on_body = {}
    for name, beam in spec.beams.items():
        if tree.existFrame(beam.link, pin.FrameType.BODY):
            beam_on_body[tree.getFrameId(beam.link, pin.FrameType.BODY)] = name
    joint_frame = {f.parentJoint: i for i, f in enumerate(tree.frames) if f.type == pin.FrameType.JOINT}
    ext = pin.Model()
    ext.name = tree.name
    ext.gravity = tree.gravity
    jmap = [0]
    port_of = {}
    for j in range(1, tree.njoints):
        parent = jmap[tree.parents[j]]
        placement = tree.jointPlacements[j]
        body = tree.frames[joint_frame[j]].parentFrame if j in joint_frame else -1
        if body in beam_on_body:
            beam = beam_on_body[body]
            jMtip = tree.frames[body].placement * pin.SE3(spec.beams[beam].model.reference_poses[-1])
            if beam not in port_of:
                port_of[beam] = ext.addJoint(parent, pin.JointModelFreeFlyer(), jMtip, f"port_{beam}")
            parent, placement = port_of[beam], jMtip.inverse() * placement
        jid = ext.addJoint(parent, tree.joints[j], placement, tree.names[j])
        ext.appendBodyToJoint(jid, tree.inertias[j], pin.SE3.Identity())
        jmap.append(jid)
    for f in list(tree.frames)[1:]:
        ext.addFrame(pin.Frame(f.name, jmap[f.parentJoint], f.parentFrame, f.placement, f.type, f.inertia), False)
    return ext, port_of, tuple(jmap)


def build_system(spec: ModelSpec) -> System:
    """Mount every beam of the model file on its link's body frame; joints carried by a flexible link hang from its tip.

    Raises
    ------
    AssemblyError
        A beam on a link that the Pinocchio model does not have as a body frame.
    """
    import pinocchio as pin

    for name, beam in spec.beams.items():
        if not spec.pin_model.existFrame(beam.link, pin.FrameType.BODY):
            raise AssemblyError(f"{spec.path}: beam {name!r}: link {beam.link!r} has no body frame in the joint tree")
    model, port_of, jmap = _extended_tree(spec)
    comps = []
    for name, beam in spec.beams.items():
        fid = model.getFrameId(beam.link, pin.FrameType.BODY)
        comps.append(Component(name=name, link=beam.link, frame=fid, joint=int(model.frames[fid].parentJoint)))
    index = {c.name: k for k, c in enumerate(comps)}
    ports = tuple(Port(component=index[b], joint=j) for b, j in port_of.items())
    return System(spec=spec, model=model, components=tuple(comps), tree=spec.pin_model, ports=ports, joint_map=jmap)


# ---------------------------------------------------------------------------------------------
# joints: what a run does with each, and their angles
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JointRole:
    """What a run does with one joint of the file's tree.

    ``driven``: its motion is imposed (prescribed law, locked, or no law: locked at its neutral angle)
    and its row gives the actuator torque; otherwise its accelerations are unknowns, with a
    spring-damper ``stiffness`` (N m/rad), ``damping`` (N m s/rad) about ``rest`` (rad) when declared,
    and rotation stops at ``lower`` and ``upper`` (rad; infinite: none) with their own stiffness and
    damping (:meth:`stop_torque`).
    """

    joint: int
    name: str
    driven: bool
    law: JointLaw | None = None
    stiffness: float = 0.0
    damping: float = 0.0
    rest: float = 0.0
    lower: float = -np.inf
    upper: float = np.inf
    stop_stiffness: float = 0.0
    stop_damping: float = 0.0

    @property
    def spring(self) -> bool:
        """Whether the joint carries a spring or a damper."""
        return self.stiffness > 0 or self.damping > 0

    @property
    def stopped(self) -> bool:
        """Whether the joint has a rotation stop (an unknown joint with a finite ``lower`` or ``upper``)."""
        return not self.driven and bool(np.isfinite(self.lower) or np.isfinite(self.upper))

    def stop_torque(self, angle: float, rate: float) -> tuple[float, float, float]:
        """The stops' torque on the joint at ``angle`` (rad) and ``rate`` (rad/s): a penalty stop, zero inside
        ``[lower, upper]``; at a depth ``d`` past a stop the spring's magnitude is ``k_s d^2 / (2 w)`` up to the
        onset ``w`` (:data:`STOP_ONSET`) and ``k_s (d - w / 2)`` beyond, pushing back inside, and the damping
        ``-c_s min(d / w, 1) rate``.

        Returns
        -------
        torque : float
            N m (positive along the joint's axis).
        stiffness, damping : float
            ``-d torque / d angle`` (N m/rad; the damping's change with depth left out) and
            ``-d torque / d rate`` (N m s/rad) there: ``k_s`` and ``c_s`` times ``min(d / w, 1)``, zero inside.
        """
        past = angle - self.upper if angle > self.upper else (angle - self.lower if angle < self.lower else 0.0)
        if past == 0.0:
            return 0.0, 0.0, 0.0
        d, w, k = abs(past), STOP_ONSET, self.stop_stiffness
        ramp = min(d / w, 1.0)  # the stiffness rises linearly over the onset: the torque is smooth at contact
        spring = k * (0.5 * d * d / w if d < w else d - 0.5 * w)
        c = self.stop_damping * ramp
        return -np.sign(past) * spring - c * rate, k * ramp, c


STOP_ONSET = 0.01
"""rad: the depth past a rotation stop over which the stop's stiffness (and damping) rises from zero to its
full value (:meth:`JointRole.stop_torque`): the torque is continuously differentiable in the angle, so the
step's Newton iteration sees a continuous tangent at contact. A hard stop still needs short steps: a stop's
impact excites the wing's fast modes (the work-energy balance of a wingtip dropped onto a stop from 20 deg,
``tests/test_hinge.py``, is 1.4e-4 at 2 ms with 50 N m/rad, 4.4e-3 with 200 N m/rad and 1.4e-3 at 1 ms)."""


def joint_roles(system: System) -> tuple[JointRole, ...]:
    """One :class:`JointRole` per joint of the file's tree (joint 0, the universe, excluded).

    A free-flying root is free; a joint with a law follows it (:class:`pinflex.spec.JointLawKind`).

    Raises
    ------
    AssemblyError
        A law on a free-flying root, or a joint that is neither 1-DoF nor a free-flying root.
    """
    model, spec = system.tree, system.spec
    roles = []
    for j in range(1, model.njoints):
        name = model.names[j]
        law = spec.joint_laws.get(name)
        nv = model.joints[j].nv
        if nv == 6 and not (j == 1 and spec.root is RootKind.FREE):
            raise AssemblyError(
                f"{spec.path}: joint {name!r}: a floating joint inside the tree is not supported (only the root "
                'flies free: <pinflex:root type="free"/>)'
            )
        if nv == 6:
            if law is not None:
                raise AssemblyError(f"{spec.path}: joint {name!r}: a free-flying root takes no law")
            roles.append(JointRole(j, name, driven=False))
        elif nv != 1:
            raise AssemblyError(f"{spec.path}: joint {name!r}: only 1-DoF joints and a free-flying root are supported")
        elif law is None or law.kind.driven:
            roles.append(JointRole(j, name, driven=True, law=law))
        else:
            sprung = law.kind is JointLawKind.SPRING_DAMPER
            roles.append(
                JointRole(j, name, False, law, law.stiffness if sprung else 0.0, law.damping if sprung else 0.0,
                          law.rest if sprung else 0.0, law.lower, law.upper, law.stop_stiffness, law.stop_damping)
            )  # fmt: skip
    return tuple(roles)


def set_joint_angle(model, q: np.ndarray, joint: int, angle: float) -> None:
    """Write a 1-DoF joint's angle (rad) into the configuration ``q`` in place (revolute: ``angle``;
    continuous: ``(cos, sin)``)."""
    iq, nq = model.joints[joint].idx_q, model.joints[joint].nq
    if nq == 1:
        q[iq] = angle
    else:
        q[iq : iq + 2] = np.cos(angle), np.sin(angle)


def joint_angle(model, q: np.ndarray, joint: int) -> float:
    """A 1-DoF joint's angle (rad) in the configuration ``q`` (continuous joints by ``atan2``)."""
    iq, nq = model.joints[joint].idx_q, model.joints[joint].nq
    return float(q[iq]) if nq == 1 else float(np.arctan2(q[iq + 1], q[iq]))


def extended_state(system: System, q, v, xs, xdots, *, maps: bool = True):
    """The extended tree's state from the file tree's ``(q, v)`` and the components' nodal state.

    A port joint's configuration is ``Exp(x_N)`` of its component's tip node and its velocity the
    tip's body twist ``dexp_{-x_N} x_N_dot`` (eq:root_twist through the chain).

    Parameters
    ----------
    q, v : ndarray (tree.nq,), (tree.nv,)
    xs, xdots : list of ndarray (N_i - 1, 6)
        Free-node coordinates and rates of every component.
    maps : bool
        Also ``T`` and ``T_dot_z_dot``; without them both are ``None``.

    Returns
    -------
    q_ext (model.nq,), v_ext (model.nv,)
    T : ndarray (model.nv, tree.nv + sum 6 (N_i - 1))
        ``v_ext = T [v; x_dot]``.
    T_dot_z_dot : ndarray (model.nv,)
        ``(dT/dt) [v; x_dot]`` (a central difference of ``dexp`` along ``x_dot``).
    """

    tree, model = system.tree, system.model
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    if q.shape != (tree.nq,) or v.shape != (tree.nv,) or not (np.isfinite(q).all() and np.isfinite(v).all()):
        raise AssemblyError(
            f"{system.spec.path}: the tree's configuration and velocity must be {tree.nq} and {tree.nv} finite numbers"
        )
    qsrc, qdst, vsrc, vdst, cols, n_cols = _extended_layout(system)
    q_ext, v_ext = np.zeros(model.nq), np.zeros(model.nv)
    T = np.zeros((model.nv, n_cols)) if maps else None
    tdot = np.zeros(model.nv) if maps else None
    q_ext[qdst], v_ext[vdst] = q[qsrc], v[vsrc]
    if maps:
        T[vdst, vsrc] = 1.0
    if system.ports:
        xN = np.array([np.asarray(xs[p.component], dtype=float).reshape(-1, 6)[-1] for p in system.ports])
        xdN = np.array([np.asarray(xdots[p.component], dtype=float).reshape(-1, 6)[-1] for p in system.ports])
        P = len(system.ports)
        qp, vp, Dp, tp = np.empty((P, 7)), np.empty((P, 6)), np.empty((P, 6, 6)), np.zeros((P, 6))
        _port_kernel(xN, xdN, maps, qp, vp, Dp, tp)
        port_q, port_v, port_cols = _port_layout(system)
        q_ext[port_q], v_ext[port_v] = qp, vp
        if maps:
            T[port_v[:, :, None], port_cols[:, None, :]] = Dp
            tdot[port_v] = tp
    return q_ext, v_ext, T, tdot


def _port_layout(system: System):
    """Each port joint's configuration and velocity indices in the extended tree, ``(P, 7)`` and ``(P, 6)``,
    and its tip's columns of ``T``, ``(P, 6)`` (cached)."""
    cached = system.__dict__.get("_port_layout_cache")
    if cached is None:
        joints = [system.model.joints[p.joint] for p in system.ports]
        cols = _extended_layout(system)[4]
        cached = (
            np.array([np.arange(b.idx_q, b.idx_q + 7) for b in joints], dtype=int).reshape(-1, 7),
            np.array([np.arange(b.idx_v, b.idx_v + 6) for b in joints], dtype=int).reshape(-1, 6),
            (np.asarray(cols, dtype=int)[:, None] + np.arange(6)).reshape(-1, 6),
        )
        object.__setattr__(system, "_port_layout_cache", cached)
    return cached


@kernel("f2 f2 ? f2 f2 f3 f2")
def _port_kernel(xN, xdN, maps, q, v, D, tdot):
    """Port by port from its component's tip node ``x_N`` and rate: the configuration ``Exp(x_N)`` as
    Pinocchio's ``XYZQUAT`` (the quaternion of Eigen's rotation-matrix conversion, equal to
    ``pin.SE3ToXYZQUAT`` to round-off), the right Jacobian ``D = dexp_{-x_N}``, the velocity
    ``D x_N_dot`` and, with ``maps``, ``(dD/dt) x_N_dot`` by the central difference of ``dexp`` at
    ``x_N +- h x_N_dot``, ``h = 1e-5 / max |x_N_dot|`` (zero at rest)."""
    S, H, Dp, Dm, t = np.empty((11, 3, 3)), np.empty((4, 4)), np.empty((6, 6)), np.empty((6, 6)), np.empty(6)
    for i in range(xN.shape[0]):
        for k in range(6):
            t[k] = xN[i, k]
        se3.exp_into(t, H)
        q[i, 0], q[i, 1], q[i, 2] = H[0, 3], H[1, 3], H[2, 3]
        tr = H[0, 0] + H[1, 1] + H[2, 2]
        if tr > 0.0:  # Eigen's quaternion of a rotation matrix, (x, y, z, w)
            r = np.sqrt(tr + 1.0)
            q[i, 6] = 0.5 * r
            r = 0.5 / r
            q[i, 3], q[i, 4], q[i, 5] = (H[2, 1] - H[1, 2]) * r, (H[0, 2] - H[2, 0]) * r, (H[1, 0] - H[0, 1]) * r
        else:
            a = 0
            if H[1, 1] > H[0, 0]:
                a = 1
            if H[2, 2] > H[a, a]:
                a = 2
            b, c = (a + 1) % 3, (a + 2) % 3
            r = np.sqrt(H[a, a] - H[b, b] - H[c, c] + 1.0)
            q[i, 3 + a] = 0.5 * r
            r = 0.5 / r
            q[i, 6] = (H[c, b] - H[b, c]) * r
            q[i, 3 + b] = (H[b, a] + H[a, b]) * r
            q[i, 3 + c] = (H[c, a] + H[a, c]) * r
        for k in range(6):
            t[k] = -xN[i, k]
        se3.dexp_into(t, D[i], False, S)
        size = 0.0
        for k in range(6):
            acc = 0.0
            for j in range(6):
                acc += D[i, k, j] * xdN[i, j]
            v[i, k] = acc
            size = max(size, abs(xdN[i, k]))
        if maps and size > 0:
            h = 1e-5 / size
            for k in range(6):
                t[k] = -(xN[i, k] + h * xdN[i, k])
            se3.dexp_into(t, Dp, False, S)
            for k in range(6):
                t[k] = -(xN[i, k] - h * xdN[i, k])
            se3.dexp_into(t, Dm, False, S)
            for k in range(6):
                acc = 0.0
                for j in range(6):
                    acc += (Dp[k, j] - Dm[k, j]) * xdN[i, j]
                tdot[i, k] = acc / (2.0 * h)


def _extended_layout(system: System):
    """Index maps of the file tree's coordinates into the extended tree's, each port's tip columns and the
    number of columns of ``T`` (cached)."""
    cached = system.__dict__.get("_extended_layout_cache")
    if cached is not None:
        return cached
    tree, model = system.tree, system.model
    qsrc, qdst, vsrc, vdst = [], [], [], []
    for j in range(1, tree.njoints):
        a, b = tree.joints[j], model.joints[system.joint_map[j]]
        qsrc += range(a.idx_q, a.idx_q + a.nq)
        qdst += range(b.idx_q, b.idx_q + b.nq)
        vsrc += range(a.idx_v, a.idx_v + a.nv)
        vdst += range(b.idx_v, b.idx_v + b.nv)
    offs = np.cumsum([0] + elastic_sizes(system))
    cols = [tree.nv + int(offs[p.component + 1]) - 6 for p in system.ports]
    cached = (*(np.array(a_, dtype=int) for a_ in (qsrc, qdst, vsrc, vdst, cols)), tree.nv + int(offs[-1]))
    object.__setattr__(system, "_extended_layout_cache", cached)
    return cached


def _check(system: System, q, v=None):
    model = system.model
    q = np.asarray(q, dtype=float)
    if q.shape != (model.nq,) or not np.isfinite(q).all():
        what = f"shape {q.shape}" if q.shape != (model.nq,) else "a value that is not finite"
        raise AssemblyError(f"{system.spec.path}: configuration must be {model.nq} finite numbers, got {what}")
    if v is not None:
        v = np.asarray(v, dtype=float)
        if v.shape != (model.nv,) or not np.isfinite(v).all():
            what = f"shape {v.shape}" if v.shape != (model.nv,) else "a value that is not finite"
            raise AssemblyError(f"{system.spec.path}: velocity must be {model.nv} finite numbers, got {what}")
    return q, v


def root_poses(system: System, data, q) -> np.ndarray:
    """World poses ``B_i`` of the components' roots (eq:root_pose), ``(n_components, 4, 4)``."""
    import pinocchio as pin

    q, _ = _check(system, q)
    pin.framesForwardKinematics(system.model, data, q)
    return np.array([data.oMf[c.frame].homogeneous for c in system.components])


def root_jacobians(system: System, data, q) -> np.ndarray:
    """Body-frame (LOCAL) Jacobians ``J_i`` with ``V_Bi = J_i v`` (eq:root_twist), ``(n_components, 6, nv)``."""
    import pinocchio as pin

    q, _ = _check(system, q)
    if system.model.nv == 0:  # a tree without joints: Pinocchio's 6 x 0 frame Jacobian is not safe to request
        return np.zeros((len(system.components), 6, 0))
    pin.computeJointJacobians(system.model, data, q)
    pin.updateFramePlacements(system.model, data)
    return np.array(
        [pin.getFrameJacobian(system.model, data, c.frame, pin.ReferenceFrame.LOCAL) for c in system.components]
    )


def root_twists(system: System, data, q, v) -> np.ndarray:
    """Root body twists ``V_Bi = B_i^-1 B_i_dot`` by Pinocchio's recursion, ``(n_components, 6)``."""
    import pinocchio as pin

    q, v = _check(system, q, v)
    pin.forwardKinematics(system.model, data, q, v)
    pin.updateFramePlacements(system.model, data)
    return np.array(
        [pin.getFrameVelocity(system.model, data, c.frame, pin.ReferenceFrame.LOCAL).vector for c in system.components]
    )


@dataclass(frozen=True)
class RootKinematics:
    """The components' root frames at one state of the extended tree (Data; :func:`root_kinematics`).

    Attributes
    ----------
    poses : ndarray (n_components, 4, 4)
        ``B_i`` in the world (eq:root_pose).
    twists : ndarray (n_components, 6)
        Body twists ``V_Bi = J_i v`` (eq:root_twist).
    jacobians : ndarray (n_components, 6, nv)
        LOCAL frame Jacobians ``J_i``.
    bias_accelerations : ndarray (n_components, 6)
        ``J_i_dot v``: the roots' body accelerations at zero joint acceleration.
    """

    poses: np.ndarray
    twists: np.ndarray
    jacobians: np.ndarray
    bias_accelerations: np.ndarray


def root_kinematics(system: System, data, q, v) -> RootKinematics:
    """:func:`root_poses`, :func:`root_twists`, :func:`root_jacobians` and the roots' ``J_dot v`` from one
    forward-kinematics pass (``q``, ``v``, zero acceleration) and one Jacobian pass of Pinocchio."""
    import pinocchio as pin

    q, v = _check(system, q, v)
    model = system.model
    n = len(system.components)
    if not n:
        return RootKinematics(np.zeros((0, 4, 4)), np.zeros((0, 6)), np.zeros((0, 6, model.nv)), np.zeros((0, 6)))
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    local = pin.ReferenceFrame.LOCAL
    frames = [c.frame for c in system.components]
    poses = np.array([data.oMf[f].homogeneous for f in frames])
    twists = np.array([pin.getFrameVelocity(model, data, f, local).vector for f in frames])
    acc = np.array([pin.getFrameAcceleration(model, data, f, local).vector for f in frames])
    if model.nv == 0:
        J = np.zeros((n, 6, 0))
    else:
        pin.computeJointJacobians(model, data, q)
        J = np.array([pin.getFrameJacobian(model, data, f, local) for f in frames])
    return RootKinematics(poses=poses, twists=twists, jacobians=J, bias_accelerations=acc)


def pullback_root_wrenches(system: System, data, q, wrenches) -> np.ndarray:
    """``Q = sum_i J_i^T w_i`` for root wrenches ``w_i (n_components, 6)`` in the roots' body frames (eq:graph_pullback)."""
    w = np.asarray(wrenches, dtype=float)
    if w.shape != (len(system.components), 6) or not np.isfinite(w).all():
        raise AssemblyError(f"{system.spec.path}: need one finite wrench (6,) per component, got shape {w.shape}")
    J = root_jacobians(system, data, q)
    return np.einsum("kij,ki->j", J, w)


def external_forces(system: System, data, q, wrenches):
    """The root wrenches as Pinocchio's ``fext``: one ``pin.Force`` per joint, in the joint's local frame.

    ``pin.rnea(model, data, q, 0, 0, fext)`` is then ``-pullback_root_wrenches`` (with gravity off).
    """
    import pinocchio as pin

    _check(system, q)
    fext = pin.StdVec_Force()
    for _ in range(system.model.njoints):
        fext.append(pin.Force.Zero())
    for c, w in zip(system.components, np.asarray(wrenches, dtype=float)):
        jMf = system.model.frames[c.frame].placement
        fext[c.joint] += jMf.act(pin.Force(w))  # the wrench moved from the frame to the joint frame
    return fext


def subtree_wrenches(system: System, data, q, wrenches) -> np.ndarray:
    """``W_j`` of every joint (joint frame) by the leaf-to-root recursion eq:W3 to eq:W1, ``(njoints, 6)``."""
    import pinocchio as pin

    q, _ = _check(system, q)
    model = system.model
    pin.forwardKinematics(model, data, q)
    local = external_forces(system, data, q, wrenches)
    W = [pin.Force(local[j]) for j in range(model.njoints)]
    for j in range(model.njoints - 1, 0, -1):  # joints are numbered parents first: one pass over the tree
        p = model.parents[j]
        if p > 0:
            W[p] = W[p] + data.liMi[j].act(W[j])
    return np.array([f.vector for f in W])


def joint_forces(system: System, data, q, wrenches) -> np.ndarray:
    """``Q_j = S_j^T W_j`` for every joint (eq:joint_forces_three), stacked as the tree's ``(nv,)``."""
    import pinocchio as pin

    model = system.model
    W = subtree_wrenches(system, data, q, wrenches)
    pin.computeJointJacobians(model, data, np.asarray(q, dtype=float))
    Q = np.zeros(model.nv)
    for j in range(1, model.njoints):
        S = _motion_subspace(model, data, j)
        idx = model.joints[j].idx_v
        Q[idx : idx + model.joints[j].nv] = S.T @ W[j]
    return Q


def _motion_subspace(model, data, j: int) -> np.ndarray:
    """``S_j (6, nv_j)``: the joint's motion subspace in its own frame (from the LOCAL joint Jacobian)."""
    import pinocchio as pin

    J = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.LOCAL)
    idx = model.joints[j].idx_v
    return J[:, idx : idx + model.joints[j].nv]


def port_powers(system: System, data, q, v, wrenches) -> tuple[np.ndarray, np.ndarray]:
    """Powers at every joint's port: the child side ``W_j . V_j`` and the parent side.

    The parent side is ``-(Ad_{jMp}^T W_j) . V_p`` (the opposite wrench on the parent's port, at the
    parent's velocity). Their sum is the joint's power ``Q_j . v_j``: internal port powers cancel
    when the joint does not move.
    """
    import pinocchio as pin

    q, v = _check(system, q, v)
    model = system.model
    W = subtree_wrenches(system, data, q, wrenches)
    pin.forwardKinematics(model, data, q, v)
    child = np.zeros(model.njoints)
    parent = np.zeros(model.njoints)
    for j in range(1, model.njoints):
        Vj = data.v[j].vector
        child[j] = W[j] @ Vj
        p = model.parents[j]
        Vp_at_j = data.liMi[j].actInv(data.v[p]).vector  # the parent's motion seen at the child's joint frame
        parent[j] = -W[j] @ Vp_at_j
    return child, parent


# --------------------------------------------------------------------------------------------
# inertia of the flexible components on the tree (full-order nodal coordinates)
# --------------------------------------------------------------------------------------------

_XG, _WG = np.polynomial.legendre.leggauss(4)
_LAMBDA, _WEIGHT = 0.5 * (_XG + 1.0), 0.5 * _WG


def _sections(beam, x):
    """Section poses ``G (..., E, g, 4, 4)``, coordinate Jacobians ``Y (..., E, g, 6, 12)`` and weights ``(E, g)``.

    ``x`` has shape ``(..., N, 6)``: several states of the same beam are evaluated in one batch.
    """
    E, g = beam.n_elements, len(_LAMBDA)
    lead = x.shape[:-2]
    shape = lead + (E, g, 6)
    d0 = np.broadcast_to(beam.d0[:, None], shape)
    xa = np.broadcast_to(x[..., :-1, None, :], shape)
    xb = np.broadcast_to(x[..., 1:, None, :], shape)
    lam = np.broadcast_to(_LAMBDA, lead + (E, g))
    _, sig, _, Y = el.section_state(d0, xa, xb, lam)
    G = beam.reference_poses[:-1, None] @ lie.exp(lam[..., None] * d0) @ lie.exp(sig)
    return G, Y, _WEIGHT[None, :] * beam.lengths[:, None]


def component_inertia(beam, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inertia blocks of a beam mounted on its root frame, for nodal coordinates ``x (N, 6)``.

    With the section twist ``xi = Ad(G_S^-1) V_B + Y x_dot`` (``G_S`` from the exact sigma,
    eq:sigma_exact), ``T = 1/2 int xi^T M xi ds`` gives ``M_BB = int A^T M A``,
    ``M_Bx = int A^T M Y`` and ``M_xx = int Y^T M Y`` (``A = Ad(G_S^-1)``, 4-point Gauss per element).

    Returns
    -------
    M_BB (6, 6), M_Bx (6, 6N), M_xx (6N, 6N)
    """
    G, Y, w = _sections(beam, x)
    return _inertia_blocks(beam, G, Y, w)


def _inertia_blocks(beam, G, Y, w):
    """:func:`component_inertia` from the section poses, Jacobians and weights of :func:`_sections`."""
    A = lie.Ad(lie.inverse(G))  # (E, g, 6, 6)
    M = beam.mass[:, None]  # (E, 1, 6, 6)
    MA, MY = M @ A, M @ Y
    At, Yt = np.swapaxes(A, -1, -2) * w[..., None, None], np.swapaxes(Y, -1, -2) * w[..., None, None]
    N = beam.n_nodes
    M_BB = (At @ MA).sum(axis=(0, 1))
    Bx = (At @ MY).sum(axis=1)  # (E, 6, 12): element blocks on the nodes (a, b)
    xx = (Yt @ MY).sum(axis=1)  # (E, 12, 12)
    dof = 6 * np.arange(N - 1)[:, None] + np.arange(12)[None, :]  # (E, 12)
    M_Bx = np.zeros((6, 6 * N))
    np.add.at(M_Bx, (slice(None), dof), np.swapaxes(Bx, 0, 1))
    M_xx = np.zeros((6 * N, 6 * N))
    np.add.at(M_xx, (dof[:, :, None], dof[:, None, :]), xx)
    return 0.5 * (M_BB + M_BB.T), M_Bx, 0.5 * (M_xx + M_xx.T)


def _rigid_tree(system: System):
    """The tree without gravity and its data (bias forces here are inertial; gravity is a load), built once."""
    import pinocchio as pin

    cached = system.__dict__.get("_rigid_tree_cache")
    if cached is None or cached[0] is not system.model:
        m = pin.Model(system.model)
        m.gravity = pin.Motion.Zero()
        cached = (system.model, m, m.createData())
        object.__setattr__(system, "_rigid_tree_cache", cached)
    return cached[1], cached[2]


def elastic_sizes(system: System) -> list[int]:
    """Number of elastic coordinates of each component: the nodal coordinates of its free nodes (node 0 clamped)."""
    return [6 * (system.spec.beams[c.name].model.n_nodes - 1) for c in system.components]


def _split(system: System, xs):
    """Every component's nodal coordinates with its root node (zeros) in front, checked."""
    out = []
    for c, x in zip(system.components, xs):
        beam = system.spec.beams[c.name].model
        x = np.asarray(x, dtype=float).reshape(-1, 6)
        if x.shape != (beam.n_nodes - 1, 6) or not np.isfinite(x).all():
            raise AssemblyError(
                f"{system.spec.path}: component {c.name!r} needs {beam.n_nodes - 1} finite nodal coordinates (6,)"
            )
        out.append(x)
    return out


def _stacked(system: System, xs) -> np.ndarray:
    """The components' nodal coordinates stacked ``(sum N_i, 6)``, root nodes (zeros) included, checked."""
    batch = _section_batch(system)
    offs = batch.node_offsets
    X = np.zeros((int(offs[-1]), 6))
    try:  # the common case at once: one (N_k - 1, 6) array per component, checked as one stack
        if len(xs) != len(system.components):
            raise ValueError
        for k, x in enumerate(xs):
            if np.shape(x) != (offs[k + 1] - offs[k] - 1, 6):
                raise ValueError
            X[offs[k] + 1 : offs[k + 1]] = x
    except (ValueError, TypeError):
        pass
    else:
        if np.isfinite(X).all():
            return X
    for k, x in enumerate(_split(system, xs)):
        X[offs[k] + 1 : offs[k + 1]] = x
    return X


@dataclass(frozen=True, eq=False)
class _SectionBatch:
    """Every component's quadrature sections as one flat batch ``S`` (built once per System).

    Sections run component by component, element by element, Gauss point by Gauss point; nodes are
    the components' nodal arrays stacked (root nodes included).
    """

    comp: np.ndarray  # (S,) component of each section
    start: np.ndarray  # (n_comp,) first section of each component (for np.add.reduceat)
    node_a: np.ndarray  # (S,) stacked index of the section's element start node (end node: + 1)
    d0: np.ndarray  # (S, 6) reference relative logs
    lam: np.ndarray  # (S,) element coordinates
    G_ref: np.ndarray  # (S, 4, 4) reference section poses G_a^0 Exp(lam d0) in the component frame
    mass: np.ndarray  # (S, 6, 6) section mass matrices
    weight: np.ndarray  # (S,) quadrature weights (m)
    dof: np.ndarray  # (S, 12) stacked nodal coordinates of the section's element
    node_offsets: np.ndarray  # (n_comp + 1,)
    free: np.ndarray  # stacked indices of the free nodes (every node but each component's root), in order
    element_free: np.ndarray  # (E, 12) each element coordinate's index among the free ones (-1: a root node)


def _section_batch(system: System) -> _SectionBatch:
    cached = system.__dict__.get("_section_batch_cache")
    if cached is not None:
        return cached
    beams = [system.spec.beams[c.name].model for c in system.components]
    g = len(_LAMBDA)
    node_offsets = np.cumsum([0] + [b.n_nodes for b in beams])
    comp, node_a, d0, lam, G_ref, mass, weight = [], [], [], [], [], [], []
    for k, beam in enumerate(beams):
        E = beam.n_elements
        comp.append(np.full(E * g, k))
        node_a.append(np.repeat(node_offsets[k] + np.arange(E), g))
        d0.append(np.repeat(beam.d0, g, axis=0))
        lam.append(np.tile(_LAMBDA, E))
        G_ref.append(
            (beam.reference_poses[:-1, None] @ lie.exp(_LAMBDA[None, :, None] * beam.d0[:, None])).reshape(-1, 4, 4)
        )
        mass.append(np.repeat(beam.mass, g, axis=0))
        weight.append((_WEIGHT[None, :] * beam.lengths[:, None]).reshape(-1))
    comp = np.concatenate(comp) if beams else np.zeros(0, dtype=int)
    node_a = np.concatenate(node_a) if beams else np.zeros(0, dtype=int)
    counts = np.bincount(comp, minlength=len(beams)) if beams else np.zeros(0, dtype=int)
    free = np.setdiff1d(np.arange(node_offsets[-1]), node_offsets[:-1])
    position = np.full(6 * int(node_offsets[-1]), -1)  # each stacked nodal coordinate among the free ones
    position[(6 * free[:, None] + np.arange(6)).reshape(-1)] = np.arange(6 * len(free))
    dof = 6 * node_a[:, None] + np.arange(12)[None, :]
    col = position[dof[::g]]  # (E, 12)
    batch = _SectionBatch(
        comp=comp,
        start=np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int),
        node_a=node_a,
        d0=np.concatenate(d0) if beams else np.zeros((0, 6)),
        lam=np.concatenate(lam) if beams else np.zeros(0),
        G_ref=np.concatenate(G_ref) if beams else np.zeros((0, 4, 4)),
        mass=np.concatenate(mass) if beams else np.zeros((0, 6, 6)),
        weight=np.concatenate(weight) if beams else np.zeros(0),
        dof=dof,
        node_offsets=node_offsets,
        free=free,
        element_free=col,
    )
    for arr in vars(batch).values():
        arr.flags.writeable = False
    object.__setattr__(system, "_section_batch_cache", batch)
    return batch


def _batch_sections(batch: _SectionBatch, X):
    """Section coordinates ``sigma (S, 6)`` (state 0) and Jacobians ``Y (n, S, 6, 12)`` of stacked nodal
    states ``X (n, Ntot, 6)``."""
    n, S = X.shape[0], len(batch.lam)
    d0, lam = _tiled_references(batch, n)
    m = n * S
    qa, qb, d, sig, Y = np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6)), np.empty((m, 6, 12))
    status, info = np.zeros(m, dtype=np.int8), np.zeros(m)
    with kernel_region("sections", m) as threads:
        _sections_kernel(
            np.require(X, np.float64, ("C", "W")),
            batch.node_a,
            d0,
            lam,
            min(threads, m),
            qa,
            qb,
            d,
            sig,
            Y,
            status,
            info,
        )
    if status.any():
        el.raise_section_failure(status, info)
    return sig[:S], Y.reshape(n, S, 6, 12)


@kernel("f3 i1r f2 f1 i f2 f2 f2 f2 f3 b1 f1")
def _sections_kernel(X, node_a, d0, lam, chunks, qa, qb, d, sig, Y, status, info):
    """The section kernel (:func:`pinflex.element.section_batch` without ``sigma_q``) of every state
    ``X[j] (Ntot, 6)`` on the batch's sections: their end nodes gathered into ``qa, qb`` state by state."""
    S = node_a.shape[0]
    for j in range(X.shape[0]):
        for s in range(S):
            a = node_a[s]
            for c in range(6):
                qa[j * S + s, c], qb[j * S + s, c] = X[j, a, c], X[j, a + 1, c]
    sig_q = np.empty((0, 6, 12))
    if chunks > 1:
        section_kernel_parallel(d0, qa, qb, lam, d, sig, sig_q, Y, status, info, chunks)
    else:
        section_kernel(
            d0, qa, qb, lam, d, sig, sig_q, Y, status, info, np.int64(0), qa.shape[0]
        )  # int64, not a literal


def _tiled_references(batch: _SectionBatch, n: int):
    """The batch's reference logs and element coordinates repeated for ``n`` states, ``(n S, 6), (n S,)``
    (cached per ``n``; private writable arrays, as the section kernels take them, never written)."""
    cache = batch.__dict__.setdefault("_tiled_cache", {})
    if n not in cache:
        cache[n] = (
            np.array(np.broadcast_to(batch.d0, (n,) + batch.d0.shape).reshape(-1, 6)),  # copies: writable
            np.array(np.broadcast_to(batch.lam, (n,) + batch.lam.shape).reshape(-1)),
        )
    return cache[n]


@numba.njit(cache=True, fastmath=True, inline="always")
def _section_gravity(A, aG, mass, w, Y, col, nv, ag, fg, root, bg):
    """One section's gravity wrench, pulled back: ``A^T fg`` into its root's ``root (6,)`` and ``Y^T fg`` into
    ``bg`` on its element's free coordinates ``col (12,)`` (after the tree's ``nv`` rows).

    A uniform field is the roots' acceleration ``aG = [-R^T g; 0]`` (body frame) that every section
    feels, so the section's gravity wrench is ``fg = -w M A aG`` (``[m g_S; c x m g_S]``, ``g_S`` the
    field in the section frame), pulled back as the inertial force is."""
    for i in range(6):
        acc_ = 0.0
        for j in range(6):
            acc_ += A[i, j] * aG[j]
        ag[i] = acc_
    for i in range(6):
        acc_ = 0.0
        for j in range(6):
            acc_ += mass[i, j] * ag[j]
        fg[i] = -w * acc_
    for j in range(6):
        acc_ = 0.0
        for i in range(6):
            acc_ += A[i, j] * fg[i]
        root[j] += acc_
    for c in range(12):
        pc = col[c]
        if pc >= 0:
            acc_ = 0.0
            for i in range(6):
                acc_ += Y[i, c] * fg[i]
            bg[nv + pc] += acc_


@numba.njit(cache=True, fastmath=True, inline="always")
def _through_jacobians(J, root, out):
    """``out[:nv] += sum_k J_k^T root_k``: the roots' wrenches ``root (n_comp, 6)`` on the tree's rows."""
    for k in range(J.shape[0]):
        for j in range(J.shape[2]):
            acc_ = 0.0
            for i in range(6):
                acc_ += J[k, i, j] * root[k, i]
            out[j] += acc_


@kernel("f3r f2 f3 f3 f3 f1 f3r f1r i1r i1r i i2r f3 f2 f2 f2 ? f2 f1 f2 f1", fastmath=True)
def _section_terms(G_ref, sig, Y, Yp, Ym, inv2h, mass, weight, comp, node_a, g, col, J, VB, aB, XD, with_mass, M, b,
                   aG, bg):  # fmt: skip
    """Section by section: the pose ``G = G_ref Exp(sigma)``, ``A = Ad(G^-1)``, the inertia sums
    ``w A^T M A`` (per component) and, on the free coordinates, ``w J^T A^T M Y`` and ``w Y^T M Y``, and
    the Euler-Poincare force (eq:EP) ``f = w (M xi_dot - ad_xi^T M xi)`` with ``xi = A V_B + Y x_e``,
    ``xi_dot = A a_B - ad_{Y x_e} A V_B + (Y_+ - Y_-) x_e / (2 h)``, pulled back to the root
    (``A^T f``, per component) and to the element's free coordinates (``Y^T f``). Adds into ``b (nv + nf)``
    and, ``with_mass``, ``M (nv + nf, nv + nf)`` on ``(v, free nodal coordinates)``: the root blocks through
    each component's Jacobian ``J (n_comp, 6, nv)``, ``J^T sym(M_BB) J`` and ``J^T A^T f``.
    With rows in ``aG (n_comp, 6)``, the components' gravity forces into ``bg`` (:func:`_section_gravity`)."""
    nv = J.shape[2]
    M_BB, root = np.zeros((J.shape[0], 6, 6)), np.zeros((J.shape[0], 6))
    weigh = aG.shape[0] == J.shape[0] and J.shape[0] > 0
    root_g, fg, ag = np.zeros((J.shape[0], 6)), np.empty(6), np.empty(6)
    E, G, A = np.empty((4, 4)), np.empty((4, 4)), np.zeros((6, 6))
    MA, MY, AMY, YMY = np.empty((6, 6)), np.empty((6, 12)), np.empty((6, 12)), np.empty((12, 12))
    xe, rel, AV, xi, acc, Mxi, f = (np.empty(12), np.empty(6), np.empty(6), np.empty(6), np.empty(6),
                                    np.empty(6), np.empty(6))  # fmt: skip
    for s in range(sig.shape[0]):
        k, e, na, w = comp[s], s // g, node_a[s], weight[s]
        se3.exp_into(sig[s], E)
        se3.compose_into(G_ref[s], E, G)
        se3.adjoint_inverse_into(G, A)
        if with_mass:  # the mass sums (the force below needs none of them)
            for i in range(6):
                for j in range(6):
                    acc_ = 0.0
                    for m in range(6):
                        acc_ += mass[s, i, m] * A[m, j]
                    MA[i, j] = acc_
                for j in range(12):
                    acc_ = 0.0
                    for m in range(6):
                        acc_ += mass[s, i, m] * Y[s, m, j]
                    MY[i, j] = acc_
            if s % g == 0:  # the element's sums start
                AMY[:, :] = 0.0
                YMY[:, :] = 0.0
            for i in range(6):
                for j in range(6):
                    acc_ = 0.0
                    for m in range(6):
                        acc_ += A[m, i] * MA[m, j]
                    M_BB[k, i, j] += w * acc_
                for j in range(12):
                    acc_ = 0.0
                    for m in range(6):
                        acc_ += A[m, i] * MY[m, j]
                    AMY[i, j] += w * acc_
            for i in range(12):  # Y^T M Y is symmetric: its upper triangle, mirrored (M_xx exactly symmetric)
                for j in range(i, 12):
                    acc_ = 0.0
                    for m in range(6):
                        acc_ += Y[s, m, i] * MY[m, j]
                    YMY[i, j] += w * acc_
                    if j > i:
                        YMY[j, i] = YMY[i, j]
            if s % g == g - 1:  # the element's sums are complete: onto the free coordinates
                for c in range(12):
                    pc = col[e, c]
                    if pc < 0:
                        continue
                    for j in range(nv):
                        acc_ = 0.0
                        for i in range(6):
                            acc_ += AMY[i, c] * J[k, i, j]
                        M[nv + pc, j] += acc_
                    for c2 in range(12):
                        p2_ = col[e, c2]
                        if p2_ >= 0:
                            M[nv + pc, nv + p2_] += YMY[c, c2]
        # the Euler-Poincare force of the section
        for j in range(6):
            xe[j], xe[j + 6] = XD[na, j], XD[na + 1, j]
        for i in range(6):
            r_, d_, av, ab = 0.0, 0.0, 0.0, 0.0
            for j in range(12):
                r_ += Y[s, i, j] * xe[j]
                d_ += (Yp[s, i, j] - Ym[s, i, j]) * xe[j]
            for j in range(6):
                av += A[i, j] * VB[k, j]
                ab += A[i, j] * aB[k, j]
            rel[i], AV[i] = r_, av
            acc[i] = ab + d_ * inv2h[k]
        for i in range(6):
            xi[i] = AV[i] + rel[i]
        # - ad_rel AV = -[w_r x AV_v + v_r x AV_w; w_r x AV_w]
        acc[0] -= rel[4] * AV[2] - rel[5] * AV[1] + rel[1] * AV[5] - rel[2] * AV[4]
        acc[1] -= rel[5] * AV[0] - rel[3] * AV[2] + rel[2] * AV[3] - rel[0] * AV[5]
        acc[2] -= rel[3] * AV[1] - rel[4] * AV[0] + rel[0] * AV[4] - rel[1] * AV[3]
        acc[3] -= rel[4] * AV[5] - rel[5] * AV[4]
        acc[4] -= rel[5] * AV[3] - rel[3] * AV[5]
        acc[5] -= rel[3] * AV[4] - rel[4] * AV[3]
        for i in range(6):
            m1, m2 = 0.0, 0.0
            for j in range(6):
                m1 += mass[s, i, j] * xi[j]
                m2 += mass[s, i, j] * acc[j]
            Mxi[i], f[i] = m1, m2
        # - ad_xi^T M xi = [w x m_v; v x m_v + w x m_w]
        f[0] += xi[4] * Mxi[2] - xi[5] * Mxi[1]
        f[1] += xi[5] * Mxi[0] - xi[3] * Mxi[2]
        f[2] += xi[3] * Mxi[1] - xi[4] * Mxi[0]
        f[3] += xi[1] * Mxi[2] - xi[2] * Mxi[1] + xi[4] * Mxi[5] - xi[5] * Mxi[4]
        f[4] += xi[2] * Mxi[0] - xi[0] * Mxi[2] + xi[5] * Mxi[3] - xi[3] * Mxi[5]
        f[5] += xi[0] * Mxi[1] - xi[1] * Mxi[0] + xi[3] * Mxi[4] - xi[4] * Mxi[3]
        for i in range(6):
            f[i] *= w
        for j in range(6):
            acc_ = 0.0
            for i in range(6):
                acc_ += A[i, j] * f[i]
            root[k, j] += acc_
        for c in range(12):
            pc = col[e, c]
            if pc >= 0:
                acc_ = 0.0
                for i in range(6):
                    acc_ += Y[s, i, c] * f[i]
                b[nv + pc] += acc_
        if weigh:  # the section's gravity wrench -w M A aG, pulled back as f
            _section_gravity(A, aG[k], mass[s], w, Y[s], col[e], nv, ag, fg, root_g[k], bg)
    if weigh:
        _through_jacobians(J, root_g, bg)
    JM = np.empty(6)
    for k in range(J.shape[0]):  # the roots' blocks through each component's Jacobian
        for j in range(nv):
            acc_ = 0.0
            for i in range(6):
                acc_ += J[k, i, j] * root[k, i]
            b[j] += acc_
        if with_mass:
            for i in range(6):
                for j in range(i + 1, 6):
                    M_BB[k, i, j] = M_BB[k, j, i] = 0.5 * (M_BB[k, i, j] + M_BB[k, j, i])
            for a in range(nv):
                for c in range(6):
                    acc_ = 0.0
                    for i in range(6):
                        acc_ += J[k, i, a] * M_BB[k, i, c]
                    JM[c] = acc_
                for j in range(nv):
                    acc_ = 0.0
                    for c in range(6):
                        acc_ += JM[c] * J[k, c, j]
                    M[a, j] += acc_
    if with_mass:
        for i in range(M.shape[0] - nv):
            for j in range(nv):
                M[j, nv + i] = M[nv + i, j]


def _batch_terms(system: System, batch: _SectionBatch, sig, Ys, inv2h, VB, aB, XD, J, with_mass: bool, aG=None):
    """``(M or None, b, bg or None)`` of the components (the tree's own links excluded) from the section
    batch; ``bg`` the gravity forces where the roots' gravity accelerations ``aG (n_comp, 6)`` are given."""
    nv = system.model.nv
    S, E = len(batch.lam), len(batch.element_free)
    n = nv + 6 * len(batch.free)
    M, b = np.zeros((n, n) if with_mass else (0, 0)), np.zeros(n)
    bg = np.zeros(n if aG is not None else 0)
    aG = np.zeros((0, 6)) if aG is None else np.ascontiguousarray(aG, dtype=np.float64)
    Y = Ys[0]
    Yp, Ym = (Ys[1], Ys[2]) if len(Ys) == 3 else (Y, Y)
    _section_terms(
        batch.G_ref, np.ascontiguousarray(sig), Y, Yp, Ym, inv2h, batch.mass, batch.weight, batch.comp,
        batch.node_a, S // max(E, 1), batch.element_free, np.ascontiguousarray(J), VB, aB, XD, with_mass, M, b,
        aG, bg,
    )  # fmt: skip
    return (M if with_mass else None), b, (bg if len(bg) else None)


def system_mass_matrix(system: System, data, q, xs) -> np.ndarray:
    """Mass matrix of ``z = (q_pin, x_1, ..., x_m)`` (free-node coordinates of each component).

    ``M = M_tree + sum_i [[J_i^T M_BB J_i, J_i^T M_Bx], [M_xB J_i, M_xx]]`` with the tree's own
    links from ``pin.crba`` and the components' blocks of :func:`component_inertia` (all components'
    sections in one batch).
    """

    q, _ = _check(system, q)
    batch = _section_batch(system)
    J = root_jacobians(system, data, q)
    if not system.components:
        return _with_tree_mass(system, data, q, np.zeros((system.model.nv,) * 2))
    X = _stacked(system, xs)
    sig, Ys = _batch_sections(batch, X[None])
    zero = np.zeros((len(system.components), 6))
    M, _, _ = _batch_terms(
        system, batch, sig, Ys, np.zeros(len(system.components)), zero, zero, np.zeros_like(X), J, True
    )
    return _with_tree_mass(system, data, q, M)


@lru_cache(maxsize=None)
def _upper_triangle(n: int):
    """Row and column indices of the strict upper triangle of an ``n x n`` matrix (``np.triu_indices``, cached)."""
    rows, cols = np.triu_indices(n, 1)
    rows.flags.writeable = cols.flags.writeable = False
    return rows, cols


def _with_tree_mass(system: System, data, q, M):
    """``M`` plus the tree's own links (``pin.crba``, upper triangle mirrored), in place."""
    import pinocchio as pin

    nv = system.model.nv
    Mt = np.array(pin.crba(system.model, data, q))  # a copy: Pinocchio may hand out data.M itself
    rows, cols = _upper_triangle(nv)
    Mt[cols, rows] = Mt[rows, cols]
    M[:nv, :nv] += Mt
    return M


def system_bias_forces(system: System, data, q, v, xs, xdots, *, fd_step: float = 1e-5) -> np.ndarray:
    """Velocity-dependent inertial forces ``b(z, z_dot)`` (``M z_ddot + b`` is the inertial force), gravity off.

    Per section point, ``xi = A J v + Y x_dot`` and its acceleration at ``z_ddot = 0``,
    ``A (J_dot v) - ad_{Y x_dot} A J v + (dY/dt) x_dot``, enter the Euler-Poincare force
    ``M xi_dot - ad_xi^T M xi`` (eq:EP), pulled back by ``[A J, Y]^T``. ``J_dot v`` is Pinocchio's
    frame acceleration at zero joint acceleration; ``(dY/dt) x_dot`` is a central difference of the
    section Jacobian along ``x_dot`` (step ``fd_step`` of the largest nodal rate). The tree's own
    links come from ``pin.rnea(q, v, 0)``.
    """
    return _bias_forces(system, data, q, v, xs, xdots, fd_step, with_mass=False)[0]


def system_inertial_terms(system: System, data, q, v, xs, xdots, *, fd_step: float = 1e-5, kinematics=None):
    """``(M, b)``: :func:`system_mass_matrix` and :func:`system_bias_forces` at one state, sharing
    the section evaluation (the coupled step needs both at every iterate); ``kinematics`` is
    :func:`root_kinematics` of the same ``(q, v)`` if already computed."""
    b, M, _ = _bias_forces(system, data, q, v, xs, xdots, fd_step, with_mass=True, kin=kinematics)
    return M, b


def system_loaded_terms(system: System, data, q, v, xs, xdots, gravity, *, fd_step: float = 1e-5, kinematics=None):
    """``(M, b, G)``: :func:`system_inertial_terms` and :func:`gravity_forces` for the field ``gravity (3,)``
    (m/s^2, world) from the same section evaluation: the field is the roots' uniform acceleration
    ``-g`` that every section feels, its wrench ``-w M A a_g`` pulled back as the inertial force is
    (equal to :func:`gravity_forces` to round-off, in one compiled pass)."""
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise AssemblyError(f"{system.spec.path}: gravity must be 3 finite numbers, got {gravity}")
    b, M, G = _bias_forces(system, data, q, v, xs, xdots, fd_step, with_mass=True, kin=kinematics, gravity=g)
    return M, b, G


def _gravity_tree(system: System, g: np.ndarray):
    """The tree with the field ``g`` and its data, built once per field."""
    import pinocchio as pin

    cached = system.__dict__.get("_gravity_tree_cache")
    if cached is None or cached[0] is not system.model or not np.array_equal(cached[1], g):
        m = pin.Model(system.model)
        m.gravity = pin.Motion(g, np.zeros(3))
        cached = (system.model, g.copy(), m, m.createData())
        object.__setattr__(system, "_gravity_tree_cache", cached)
    return cached[2], cached[3]


@kernel("f2 f2 i1r f f3 f1")
def _rate_neighbours(X, XD, node_offsets, fd_step, states, inv2h):
    """``states = [X, X + h XD, X - h XD]`` with each component's step ``h = fd_step / max |x_dot|`` (zero for
    a component at rest) and ``inv2h = 1 / (2 h)`` (zero at rest); returns whether any component moves."""
    moving = False
    for k in range(node_offsets.shape[0] - 1):
        lo, hi = node_offsets[k], node_offsets[k + 1]
        rate = 0.0
        for n in range(lo, hi):
            for j in range(6):
                rate = max(rate, abs(XD[n, j]))
        h = fd_step / rate if rate > 0 else 0.0
        inv2h[k] = 0.5 / h if rate > 0 else 0.0
        moving = moving or rate > 0
        for n in range(lo, hi):
            for j in range(6):
                step = h * XD[n, j]
                states[0, n, j], states[1, n, j], states[2, n, j] = X[n, j], X[n, j] + step, X[n, j] - step
    return moving


def _bias_forces(system: System, data, q, v, xs, xdots, fd_step, with_mass, kin=None, gravity=None):
    """``(b, M or None, G or None)``: every component's sections in one batch, with each moving component's
    two neighbours along its ``x_dot`` for the central difference of ``Y``; ``G`` the gravity forces of
    the field ``gravity`` where given."""
    import pinocchio as pin

    q, v = _check(system, q, v)
    model = system.model
    nv = model.nv
    tree, tdata = _rigid_tree(system)
    batch = _section_batch(system)
    b = np.zeros(nv + 6 * len(batch.free))
    b[:nv] = pin.rnea(tree, tdata, q, v, np.zeros(nv))
    kin = root_kinematics(system, data, q, v) if kin is None else kin
    J = kin.jacobians
    G = None
    if gravity is not None:
        gtree, gdata = _gravity_tree(system, gravity)
        G = np.zeros(len(b))
        G[:nv] = -pin.computeGeneralizedGravity(gtree, gdata, q)
    if not system.components:
        return b, (_with_tree_mass(system, data, q, np.zeros((len(b), len(b)))) if with_mass else None), G
    X, XD = _stacked(system, xs), _stacked(system, xdots)
    states = np.empty((3,) + X.shape)
    inv2h = np.empty(len(system.components))  # per component
    if _rate_neighbours(X, XD, batch.node_offsets, float(fd_step), states, inv2h):
        sig, Ys = _batch_sections(batch, states)
    else:
        sig, Ys = _batch_sections(batch, X[None])
    VB, aB = J @ v, kin.bias_accelerations  # J_dot v
    aG = None
    if gravity is not None:  # the field as the roots' acceleration -g, in each root's body frame
        aG = np.zeros((len(system.components), 6))
        aG[:, :3] = -np.einsum("kji,j->ki", kin.poses[:, :3, :3], gravity)
    M, bc, bg = _batch_terms(system, batch, sig, Ys, inv2h, VB, aB, XD, J, with_mass, aG)
    b += bc
    if G is not None:
        G += bg
    return b, (_with_tree_mass(system, data, q, M) if with_mass else None), G


def kinetic_energy(system: System, data, q, v, xs, xdots) -> float:
    """``T = 1/2 z_dot^T M(z) z_dot`` of the tree and its components (J)."""
    zd = np.concatenate([np.asarray(v, dtype=float)] + [np.asarray(x, dtype=float).reshape(-1) for x in xdots])
    return float(0.5 * zd @ system_mass_matrix(system, data, q, xs) @ zd)


def gravity_forces(system: System, data, q, xs, gravity) -> np.ndarray:
    """Generalized gravity forces on ``z = (q_pin, x_1, ..., x_m)`` for a uniform field ``gravity (3,)`` (m/s^2, world).

    The tree's own links: ``-g(q)`` of ``pin.computeGeneralizedGravity``. A component's section at
    the quadrature points carries ``m g`` at its mass centre ``c`` (from the section mass matrix):
    the section wrench ``[R^T m g; c x R^T m g]`` (eq:section_wrench) is pulled back by
    ``[Ad(G_S^-1) J, Y]^T`` like every other load (eq:graph_pullback).
    """
    import pinocchio as pin

    q, _ = _check(system, q)
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise AssemblyError(f"{system.spec.path}: gravity must be 3 finite numbers, got {gravity}")
    model = system.model
    nv = model.nv
    tree = pin.Model(model)
    tree.gravity = pin.Motion(g, np.zeros(3))
    out = np.zeros(nv + sum(elastic_sizes(system)))
    out[:nv] = -pin.computeGeneralizedGravity(tree, tree.createData(), q)
    B = root_poses(system, data, q)
    J = root_jacobians(system, data, q)
    off = nv
    for k, (c, x) in enumerate(zip(system.components, _split(system, xs))):
        x = np.concatenate([np.zeros((1, 6)), x])  # the root node in front
        beam = system.spec.beams[c.name].model
        G, Y, w = _sections(beam, x)
        m = beam.mass[:, 0, 0]
        centre = lie.unskew(beam.mass[:, 3:, :3]) / np.where(m > 0, m, 1.0)[:, None]  # (E, 3)
        R = B[k][:3, :3] @ G[..., :3, :3]  # section rotation in the world, (E, g, 3, 3)
        f = np.einsum("egji,j->egi", R, g) * m[:, None, None]
        wrench = np.concatenate([f, np.cross(np.broadcast_to(centre[:, None], f.shape), f)], axis=-1) * w[..., None]
        A = lie.Ad(lie.inverse(G))
        out[:nv] += J[k].T @ np.einsum("egji,egj->i", A, wrench)
        fe = np.einsum("egji,egj->ei", Y, wrench)
        fx = np.zeros((beam.n_nodes, 6))
        np.add.at(fx, np.arange(beam.n_elements), fe[:, :6])
        np.add.at(fx, np.arange(1, beam.n_nodes), fe[:, 6:])
        n = 6 * (beam.n_nodes - 1)
        out[off : off + n] = fx[1:].reshape(-1)
        off += n
    return out


def gravity_wrench(system: System, data, q, xs, gravity, point) -> tuple[np.ndarray, np.ndarray]:
    """The resultant of gravity on the whole system and its moment about ``point (3,)`` (world; N, N m).

    The tree's links carry ``m g`` at their centres of mass (Pinocchio's inertias at ``q``); a component's
    sections at the quadrature points of :func:`gravity_forces` carry ``m g w`` at their mass centres.
    The virtual work of a rigid rotation ``delta theta`` of everything about ``point`` is
    ``delta theta . moment``: the gravity share of a clamped root's reaction.
    """
    import pinocchio as pin

    q, _ = _check(system, q)
    g = np.asarray(gravity, dtype=float)
    p0 = np.asarray(point, dtype=float)
    model = system.model
    pin.forwardKinematics(model, data, q)
    force, moment = np.zeros(3), np.zeros(3)
    for j in range(1, model.njoints):  # one small sum per link, not a hot path
        m = model.inertias[j].mass
        c = data.oMi[j].act(model.inertias[j].lever)
        force += m * g
        moment += np.cross(c - p0, m * g)
    B = root_poses(system, data, q)
    for k, (comp, x) in enumerate(zip(system.components, _split(system, xs))):
        x = np.concatenate([np.zeros((1, 6)), x])
        beam = system.spec.beams[comp.name].model
        G, _, w = _sections(beam, x)
        m = beam.mass[:, 0, 0]
        centre = lie.unskew(beam.mass[:, 3:, :3]) / np.where(m > 0, m, 1.0)[:, None]
        H = B[k] @ G  # (E, g, 4, 4)
        X = np.einsum("egij,ej->egi", H[..., :3, :3], centre) + H[..., :3, 3]
        mw = m[:, None] * w  # (E, g)
        force += mw.sum() * g
        moment += np.cross((mw[..., None] * (X - p0)).sum((0, 1)), g)
    return force, moment
