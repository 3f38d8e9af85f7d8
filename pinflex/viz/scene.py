"""Scene frames of a run: the scene's topology (Model), its recorded instants (Data), their file.

A run is seen through :class:`SceneFrames` (Data) over a :class:`SceneLayout` (Model): at every
recorded instant the world positions of the vortex-lattice nodes (the aerodynamic surfaces as the
UVLM sees them) with the pressure jump of each panel, the deformed beam reference lines with their
section frames, the wake, the placements of the rigid bodies' visual shapes and of the joint axes.
:class:`FrameRecorder` is an observer of :func:`pinflex.sim.simulate` that fills them; they are
saved next to the results (``frames.npz``, :meth:`SceneFrames.save` and :func:`load_frames`) so that
``pinflex view DIR`` can replay a run and export it later. :func:`reference_frames` is the one frame
of a model at rest (``pinflex view MODEL``).

Bodies are drawn from the Pinocchio visual geometry of the model file (``<visual>`` boxes,
cylinders, spheres and capsules); a link with mass and no visual is drawn as a sphere at its centre of
mass sized by its mass, so a model without meshes is still seen.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import assembly as asm
from .. import lie
from ..aero import lattice as la
from ..aero import uvlm as uv
from ..errors import InputError

__all__ = [
    "BodyVisual",
    "FrameRecorder",
    "SceneFrames",
    "SceneLayout",
    "VizError",
    "load_frames",
    "reference_frames",
    "scene_layout",
]


class VizError(InputError):
    """Frames or a results folder that cannot be shown (names the file and what is missing)."""


@dataclass(frozen=True)
class BodyVisual:
    """A primitive shape on a link: ``kind`` in box / cylinder / sphere / capsule, ``size`` (m):
    box ``(lx, ly, lz)``, cylinder and capsule ``(radius, length)`` along the local z axis, sphere ``(radius,)``;
    ``placement (4, 4)`` in the link frame; ``color`` RGBA in [0, 1]."""

    name: str
    link: str
    kind: str
    size: tuple
    placement: np.ndarray
    color: tuple = (0.75, 0.75, 0.78, 1.0)


@dataclass
class SceneLayout:
    """Topology of the scene (Model).

    Attributes
    ----------
    triangles : ndarray of int, shape (2 R, 3)
        Lattice-node indices of two triangles per vortex ring.
    n_nodes, n_rings : int
    surface_of_ring : ndarray of int, shape (R,)
    wake_segments : ndarray of int, shape (T, 2)
        Trailing-edge node pairs (into the wake's ``Nt`` nodes) of the wake strips.
    beams : list of str
    beam_nodes : list of int
    bodies : list of BodyVisual
    joints : list of (str, ndarray (3,))
        The revolute joints of the file's tree and their axes in the joint frame.
    surfaces : list of str
    """

    triangles: np.ndarray
    n_nodes: int
    n_rings: int
    surface_of_ring: np.ndarray
    wake_segments: np.ndarray
    beams: list
    beam_nodes: list
    bodies: list
    joints: list
    surfaces: list = field(default_factory=list)


@dataclass
class SceneFrames:
    """Recorded instants of a run (Data); float32 arrays, first axis the frame.

    Attributes
    ----------
    t : ndarray, shape (k,)
    nodes : ndarray, shape (k, n_nodes, 3)
        World positions of the lattice nodes (m).
    pressure : ndarray, shape (k, R)
        Pressure jump ``p_lower - p_upper`` of each panel (Pa).
    beam_nodes, beam_frames : lists of ndarray, shapes (k, N, 3) and (k, N, 3, 3)
        World node positions and section frames (columns: section axes) of each beam.
    body_poses : ndarray, shape (k, n_bodies, 4, 4)
    joint_poses : ndarray, shape (k, n_joints, 4, 4)
    wake : ndarray, shape (k, rows + 1, Nt, 3)
        Wake node lines, padded with the trailing edge where the wake is shorter.
    """

    layout: SceneLayout
    t: np.ndarray
    nodes: np.ndarray
    pressure: np.ndarray
    beam_nodes: list
    beam_frames: list
    body_poses: np.ndarray
    joint_poses: np.ndarray
    wake: np.ndarray

    @property
    def n_frames(self) -> int:
        """The number of recorded instants."""
        return len(self.t)

    def save(self, path) -> None:
        """Write the frames to ``path`` (``.npz``), layout included."""
        L = self.layout
        meta = {
            "beams": L.beams, "beam_nodes": [int(n) for n in L.beam_nodes], "surfaces": L.surfaces,
            "bodies": [{"name": b.name, "link": b.link, "kind": b.kind, "size": list(b.size),
                        "placement": np.asarray(b.placement).tolist(), "color": list(b.color)} for b in L.bodies],
            "joints": [{"name": n, "axis": np.asarray(a).tolist()} for n, a in L.joints],
            "n_nodes": int(L.n_nodes), "n_rings": int(L.n_rings),
        }  # fmt: skip
        arrays = {f"beam_nodes_{i}": a for i, a in enumerate(self.beam_nodes)}
        arrays.update({f"beam_frames_{i}": a for i, a in enumerate(self.beam_frames)})
        np.savez_compressed(
            path, meta=np.array(json.dumps(meta)), triangles=L.triangles, surface_of_ring=L.surface_of_ring,
            wake_segments=L.wake_segments, t=self.t, nodes=self.nodes, pressure=self.pressure,
            body_poses=self.body_poses, joint_poses=self.joint_poses, wake=self.wake, **arrays,
        )  # fmt: skip


def load_frames(path) -> SceneFrames:
    """Read frames written by :meth:`SceneFrames.save` (a ``frames.npz`` file or a results folder)."""
    p = Path(path)
    if p.is_dir():
        p = p / "frames.npz"
    if not p.is_file():
        raise VizError(f"{p}: no recorded frames (run `pinflex simulate MODEL --out DIR` first)")
    try:
        z = np.load(p, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        layout = SceneLayout(
            triangles=z["triangles"], n_nodes=meta["n_nodes"], n_rings=meta["n_rings"],
            surface_of_ring=z["surface_of_ring"], wake_segments=z["wake_segments"], beams=meta["beams"],
            beam_nodes=meta["beam_nodes"], surfaces=meta["surfaces"],
            bodies=[BodyVisual(b["name"], b["link"], b["kind"], tuple(b["size"]), np.array(b["placement"]),
                               tuple(b["color"])) for b in meta["bodies"]],
            joints=[(j["name"], np.array(j["axis"])) for j in meta["joints"]],
        )  # fmt: skip
        nb = len(layout.beams)
        frames = SceneFrames(
            layout=layout, t=z["t"], nodes=z["nodes"], pressure=z["pressure"],
            beam_nodes=[z[f"beam_nodes_{i}"] for i in range(nb)], beam_frames=[z[f"beam_frames_{i}"] for i in range(nb)],
            body_poses=z["body_poses"], joint_poses=z["joint_poses"], wake=z["wake"],
        )  # fmt: skip
    except (KeyError, ValueError, OSError, EOFError, TypeError, RecursionError, MemoryError, zipfile.BadZipFile) as exc:
        raise VizError(f"{p}: not a pinflex frames file ({type(exc).__name__}: {exc})") from None
    _check_frames(p, frames)
    return frames


def _check_frames(path: Path, frames: SceneFrames) -> None:
    """A frames file whose histories disagree on the number of frames, or whose times are not finite and
    increasing, is refused by name (a truncated or edited file)."""
    n = len(frames.t)
    members = {"nodes": frames.nodes, "pressure": frames.pressure, "body_poses": frames.body_poses,
               "joint_poses": frames.joint_poses, "wake": frames.wake}  # fmt: skip
    members.update({f"beam_nodes_{i}": a for i, a in enumerate(frames.beam_nodes)})
    members.update({f"beam_frames_{i}": a for i, a in enumerate(frames.beam_frames)})
    arrays = dict(members, t=frames.t, triangles=frames.layout.triangles, wake_segments=frames.layout.wake_segments)
    for name, a in arrays.items():
        if (
            not isinstance(a, np.ndarray)
            or a.dtype.kind not in "fiu"
            or (a.dtype.kind == "f" and not np.isfinite(a).all())
        ):
            raise VizError(f"{path}: not a pinflex frames file (member {name!r} must hold finite numbers)")
    if n == 0 or frames.t.ndim != 1 or np.any(np.diff(frames.t) < 0):
        raise VizError(f"{path}: not a pinflex frames file (member 't' must be finite, increasing times)")
    L = frames.layout
    counts = [L.n_nodes, L.n_rings, *L.beam_nodes]
    if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts):
        raise VizError(f"{path}: not a pinflex frames file (node and ring counts must be integers, got {counts[:4]})")
    for name, axis in L.joints:
        if axis.dtype.kind not in "fiu" or axis.shape != (3,) or not np.isfinite(axis).all():
            raise VizError(f"{path}: not a pinflex frames file (joint {name!r} has the axis {axis.tolist()!r})")
    expected = {"nodes": (L.n_nodes, 3), "body_poses": (len(L.bodies), 4, 4), "joint_poses": (len(L.joints), 4, 4)}
    expected.update({f"beam_nodes_{i}": (m, 3) for i, m in enumerate(L.beam_nodes)})
    expected.update({f"beam_frames_{i}": (m, 3, 3) for i, m in enumerate(L.beam_nodes)})
    for name, shape in expected.items():
        a = members[name]
        if a.shape[1:] != tuple(shape):
            raise VizError(
                f"{path}: not a pinflex frames file (member {name!r} has shape {a.shape}, expected (n, *{shape}))"
            )
    if L.triangles.size and (L.triangles.min() < 0 or L.triangles.max() >= L.n_nodes):
        raise VizError(f"{path}: not a pinflex frames file (triangle indices outside the {L.n_nodes} nodes)")
    if frames.wake.ndim != 4 or frames.wake.shape[3] != 3:
        raise VizError(f"{path}: not a pinflex frames file (member 'wake' has shape {frames.wake.shape})")
    for b in L.bodies:
        if np.shape(b.placement) != (4, 4):
            raise VizError(
                f"{path}: not a pinflex frames file (body {b.name!r} has a placement of shape {np.shape(b.placement)})"
            )
    for name, a in members.items():
        if np.ndim(a) == 0 or len(a) != n:
            raise VizError(
                f"{path}: not a pinflex frames file (member {name!r} has {np.shape(a)[:1]} frames, 't' has {n})"
            )


# ---------------------------------------------------------------------------------------------
# layout and recording
# ---------------------------------------------------------------------------------------------


def _visual_bodies(system: asm.System) -> list[BodyVisual]:
    """Primitive visuals of the file's links from Pinocchio's visual geometry, else mass spheres."""
    import pinocchio as pin

    spec, tree = system.spec, system.tree
    out = []
    try:
        text = Path(spec.path).read_text()
        geom = pin.buildGeomFromUrdfString(tree, text, pin.GeometryType.VISUAL)
        objects = list(geom.geometryObjects)
    except Exception:  # noqa: BLE001 - no visual geometry (or no file): stand-ins below
        objects = []
    seen = set()
    for o in objects:
        g, kind = o.geometry, type(o.geometry).__name__.lower()
        if kind == "box":
            size = tuple(float(2 * h) for h in g.halfSide)
        elif kind in ("cylinder", "capsule"):
            size = (float(g.radius), float(2 * g.halfLength))
        elif kind == "sphere":
            size = (float(g.radius),)
        else:  # meshes and other shapes: a small marker keeps the link visible
            kind, size = "sphere", (0.02,)
        link = tree.frames[o.parentFrame].name
        seen.add(link)
        color = tuple(float(c) for c in o.meshColor)
        out.append(BodyVisual(o.name, link, kind, size, o.placement.homogeneous.copy(), color))
    beams_on = {b.link for b in spec.beams.values()}
    for j in range(1, tree.njoints):
        inertia = tree.inertias[j]
        for f in tree.frames:
            body = f.parentJoint == j and f.type == pin.FrameType.BODY
            if body and f.name not in seen and f.name not in beams_on and inertia.mass > 0:
                H = np.eye(4)
                H[:3, 3] = inertia.lever
                r = 0.05 * float(np.cbrt(inertia.mass))
                out.append(BodyVisual(f"{f.name}_mass", f.name, "sphere", (r,), H))
    return out


def scene_layout(system: asm.System, lat: la.Lattice | None) -> SceneLayout:
    """The scene's topology for ``system`` with its lattice ``lat`` (None: no surfaces)."""
    if lat is not None:
        rings = lat.rings
        tri = np.concatenate([rings[:, [0, 1, 2]], rings[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
        n_nodes, n_rings, sor, wake_seg = lat.nodes.u.shape[0], rings.shape[0], lat.ring_surface, lat.te_segment_nodes
    else:
        tri, n_nodes, n_rings = np.zeros((0, 3), int), 0, 0
        sor, wake_seg = np.zeros(0, int), np.zeros((0, 2), int)
    tree = system.tree
    joints = []
    for j in range(1, tree.njoints):
        sc = tree.joints[j].shortname()
        if sc.startswith("JointModelR"):
            axis = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}.get(sc[-1])
            if axis is None:  # JointModelRevoluteUnaligned
                axis = tuple(np.asarray(tree.joints[j].extract().axis, dtype=float))
            joints.append((tree.names[j], np.array(axis)))
    return SceneLayout(
        triangles=np.asarray(tri, dtype=np.int32), n_nodes=int(n_nodes), n_rings=int(n_rings),
        surface_of_ring=np.asarray(sor, dtype=np.int32), wake_segments=np.asarray(wake_seg, dtype=np.int32),
        beams=[c.name for c in system.components], beam_nodes=[system.spec.beams[c.name].model.n_nodes for c in system.components],
        bodies=_visual_bodies(system), joints=joints, surfaces=list(system.spec.surfaces),
    )  # fmt: skip


class FrameRecorder:
    """Observer of :func:`pinflex.sim.simulate` that records :class:`SceneFrames`.

    Parameters
    ----------
    system : pinflex.assembly.System
    every : int
        Record every ``every``-th instant (the first and, by :meth:`frames`, the last are kept).
    on_frame : callable ``(SceneFrames, k) -> None``, optional
        Called after each recorded frame (the live view).
    """

    def __init__(self, system: asm.System, *, every: int = 1, on_frame=None):
        import pinocchio as pin

        if int(every) < 1:
            raise VizError(f"record every must be a positive integer, got {every}")
        self.system, self.every, self.on_frame = system, int(every), on_frame
        self._pin = pin
        self._data = system.data()
        surf = list(system.spec.surfaces.values())
        self._comp_of = {c.name: k for k, c in enumerate(system.components)}
        self._surf = surf
        q0 = pin.neutral(system.model)
        if surf:
            B0 = asm.root_poses(system, self._data, q0)
            self.lattice = la.build_lattice([a for a, _ in surf], root_poses=[B0[self._comp_of[b]] for _, b in surf])
        else:
            self.lattice = None
        self.layout = scene_layout(system, self.lattice)
        self._body_frames = [system.model.getFrameId(b.link) for b in self.layout.bodies]
        self._joint_ids = [system.model.getJointId(n) for n, _ in self.layout.joints]
        self._rows = 1
        self._buf = {k: [] for k in ("t", "nodes", "pressure", "body", "joint", "wake")}
        self._beam_nodes = [[] for _ in system.components]
        self._beam_frames = [[] for _ in system.components]
        beams = [system.spec.beams[c.name].model for c in system.components]
        # every component's nodes in one batch: reference poses stacked, offsets per component
        self._reference_poses = np.concatenate([b.reference_poses for b in beams]) if beams else np.zeros((0, 4, 4))
        self._node_offsets = np.cumsum([0] + [b.n_nodes for b in beams])
        self._count = 0
        self._pending = None

    def __call__(self, snap) -> None:
        k = self._count
        self._count += 1
        if k % self.every:
            self._pending = snap  # the last instant is kept even off the stride
            return
        self._pending = None
        self._record(snap)

    def _record(self, snap) -> None:
        pin, system, data = self._pin, self.system, self._data
        B = getattr(snap, "root_poses", None)
        B = asm.root_poses(system, data, snap.q_ext) if B is None else B
        if system.components:  # G_k = B G0_k Exp(x_k) (bm.poses_from_coordinates), all components at once
            local = self._reference_poses @ lie.exp(np.concatenate(snap.nodal))
            offs = self._node_offsets
            for i in range(len(system.components)):
                G = (B[i] @ local[offs[i] : offs[i + 1]]).astype(np.float32)
                self._beam_nodes[i].append(G[:, :3, 3].copy())
                self._beam_frames[i].append(G[:, :3, :3].copy())
        if self.lattice is not None:
            if snap.loads is not None and snap.loads.geometry is not None:
                nodes, p = snap.loads.geometry.nodes, snap.loads.pi * self._density()
            else:
                laws = self.system.spec.morphing  # a morphing surface at its parameter's value then
                states = [uv.SurfaceState(x=snap.nodal[self._comp_of[b]], B=B[self._comp_of[b]],
                                          alpha=laws[name].value(snap.t)[0] if name in laws else 0.0)
                          for name, (_, b) in zip(self.system.spec.surfaces, self._surf)]  # fmt: skip
                nodes, p = uv.lattice_geometry(self.lattice, states).nodes, np.zeros(self.lattice.rings.shape[0])
            self._buf["nodes"].append(nodes.astype(np.float32))
            self._buf["pressure"].append(np.asarray(p, dtype=np.float32))
            Nt = len(self.lattice.te_nodes)
            w = np.repeat(nodes[self.lattice.te_nodes][None], 1, axis=0)
            if snap.wake is not None and snap.wake.rows > 0:
                w = snap.wake.nodes
            self._rows = max(self._rows, w.shape[0] - 1)
            self._buf["wake"].append(w.reshape(-1, Nt, 3).astype(np.float32))
        pin.forwardKinematics(system.model, data, snap.q_ext)
        pin.updateFramePlacements(system.model, data)
        self._buf["body"].append(
            np.array([data.oMf[f].homogeneous @ b.placement for f, b in zip(self._body_frames, self.layout.bodies)])
            .reshape(-1, 4, 4).astype(np.float32)
        )  # fmt: skip
        self._buf["joint"].append(
            np.array([data.oMi[j].homogeneous for j in self._joint_ids]).reshape(-1, 4, 4).astype(np.float32)
        )
        self._buf["t"].append(snap.t)
        if self.on_frame is not None:
            self.on_frame(self, len(self._buf["t"]) - 1)

    def _density(self) -> float:
        return self.system.spec.flight.density

    def frames(self) -> SceneFrames:
        """The frames recorded so far (the last instant included)."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self._record(pending)
        return self._stack(0)

    def last_frame(self) -> SceneFrames:
        """The latest recorded frame alone (the live view redraws it)."""
        return self._stack(len(self._buf["t"]) - 1)

    def _stack(self, first: int) -> SceneFrames:
        buf = {key: val[first:] for key, val in self._buf.items()}
        k = len(buf["t"])
        if self.lattice is not None:
            Nt = len(self.lattice.te_nodes)
            wake = np.empty((k, self._rows + 1, Nt, 3), dtype=np.float32)
            for i, w in enumerate(buf["wake"]):
                wake[i, : w.shape[0]] = w
                wake[i, w.shape[0] :] = w[-1]  # pad: collapse onto the last line
            nodes, pressure = np.array(buf["nodes"]), np.array(buf["pressure"])
        else:
            wake = np.zeros((k, 1, 0, 3), np.float32)
            nodes, pressure = np.zeros((k, 0, 3), np.float32), np.zeros((k, 0), np.float32)
        return SceneFrames(
            layout=self.layout, t=np.array(buf["t"]), nodes=nodes, pressure=pressure,
            beam_nodes=[np.array(b[first:]) for b in self._beam_nodes],
            beam_frames=[np.array(b[first:]) for b in self._beam_frames],
            body_poses=np.array(buf["body"]).reshape(k, -1, 4, 4),
            joint_poses=np.array(buf["joint"]).reshape(k, -1, 4, 4), wake=wake,
        )  # fmt: skip


def reference_frames(system: asm.System) -> SceneFrames:
    """One frame of ``system`` at rest: the tree at its neutral configuration, the joints with a law at
    their start angle, every component undeformed (``pinflex view MODEL``)."""
    import pinocchio as pin

    from .. import sim

    q = pin.neutral(system.tree)
    for role in asm.joint_roles(system):
        if role.law is not None and system.tree.joints[role.joint].nv == 1:
            asm.set_joint_angle(system.tree, q, role.joint, role.law.start_angle)
    nodal = [np.zeros((system.spec.beams[c.name].model.n_nodes, 6)) for c in system.components]
    q_ext = asm.extended_state(system, q, np.zeros(system.tree.nv), [x[1:] for x in nodal],
                               [x[1:] for x in nodal])[0]  # fmt: skip
    rec = FrameRecorder(system)
    rec(sim.StepSnapshot(t=0.0, q_ext=q_ext, nodal=nodal))
    return rec.frames()
