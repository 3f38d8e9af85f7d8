"""Seeing the aircraft: scene frames of a run, the meshcat view, the self-contained HTML animation, plots.

A run is seen through :class:`SceneFrames` (Data) over a :class:`SceneLayout` (Model): at every
recorded instant the world positions of the vortex-lattice nodes (the aerodynamic surfaces as the
UVLM sees them) with the pressure jump of each panel, the deformed beam reference lines with their
section frames, the wake, the placements of the rigid bodies' visual shapes and of the joint axes.
:class:`FrameRecorder` is an observer of :func:`pinflex.sim.simulate` that fills them; they are
saved next to the results (``frames.npz``) so that ``pinflex view DIR`` can replay a run and
export it later.

Three ways to look at frames:

* :class:`MeshcatScene`: the meshcat viewer (a local server on 127.0.0.1), live during
  ``pinflex simulate --view`` or replayed by ``pinflex view DIR``.
* :func:`export_html`: one HTML file that plays offline. meshcat's recorded animations move
  transforms and properties but not vertices, so the file carries meshcat's viewer bundle (three.js
  and the scene GUI), the frames as base64 float32 arrays and a small player that rewrites the
  surface, beam and wake vertex buffers and the body transforms at each frame, with play, pause and a
  time slider, a pressure legend, and ``#t=SECONDS`` in the address to open at a given time.
* :func:`write_plots`: PNG figures of tip deflection, fold angles, joint torques, lift and the
  aerodynamic generalized forces against time.

Bodies are drawn from the Pinocchio visual geometry of the model file (``<visual>`` boxes,
cylinders, spheres and capsules); a link with mass and no visual is drawn as a sphere at its centre of
mass sized by its mass, so a model without meshes is still seen.
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import assembly as asm
from . import lie
from .aero import lattice as la
from .aero import uvlm as uv
from .errors import InputError

__all__ = [
    "VizError",
    "BodyVisual",
    "SceneLayout",
    "SceneFrames",
    "FrameRecorder",
    "scene_layout",
    "reference_frames",
    "camera_view",
    "pressure_range",
    "load_frames",
    "pressure_colors",
    "legend_png",
    "MeshcatScene",
    "export_html",
    "write_plots",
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
        return SceneFrames(
            layout=layout, t=z["t"], nodes=z["nodes"], pressure=z["pressure"],
            beam_nodes=[z[f"beam_nodes_{i}"] for i in range(nb)], beam_frames=[z[f"beam_frames_{i}"] for i in range(nb)],
            body_poses=z["body_poses"], joint_poses=z["joint_poses"], wake=z["wake"],
        )  # fmt: skip
    except (KeyError, ValueError, OSError) as exc:
        raise VizError(f"{p}: not a pinflex frames file ({type(exc).__name__}: {exc})") from None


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
            if f.parentJoint == j and f.type == pin.FrameType.BODY and f.name not in seen and f.name not in beams_on:
                if inertia.mass > 0:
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
                states = [uv.SurfaceState(x=snap.nodal[self._comp_of[b]], B=B[self._comp_of[b]]) for _, b in self._surf]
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

    from . import sim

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


# ---------------------------------------------------------------------------------------------
# colours
# ---------------------------------------------------------------------------------------------

_MAP = np.array([[0.23, 0.30, 0.75], [0.87, 0.87, 0.87], [0.71, 0.02, 0.15]])  # cool-warm, 0 in the middle


def pressure_range(frames: SceneFrames) -> float:
    """Symmetric colour range (Pa): the 99th percentile of |pressure jump| over the run (1 Pa if there is none),
    so that the impulsive start does not wash out the rest of the run."""
    p = np.abs(frames.pressure)
    return float(max(np.percentile(p, 99) if p.size else 0.0, 1e-3))


def camera_view(frames: SceneFrames) -> tuple[np.ndarray, np.ndarray]:
    """``(target, offset)`` (m, world): the centre of the box the aircraft sweeps over the run and a camera
    offset ahead of, beside and above it that frames the whole box."""
    pts = [frames.nodes.reshape(-1, 3)] + [b.reshape(-1, 3) for b in frames.beam_nodes]
    pts += [frames.body_poses[:, :, :3, 3].reshape(-1, 3)]
    P = np.concatenate([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 3))
    lo, hi = P.min(axis=0), P.max(axis=0)
    size = max(float(np.linalg.norm(hi - lo)), 0.5)
    return 0.5 * (lo + hi), size * np.array([-0.9, -0.9, 0.7])


def legend_png(p_max: float) -> bytes:
    """A PNG of the pressure colour bar over ``[-p_max, p_max]`` Pa (the meshcat view's legend)."""
    import io as _io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.0, 0.95), dpi=100)
    ramp = pressure_colors(np.linspace(-p_max, p_max, 256), p_max)[None]
    ax.imshow(ramp, aspect="auto", extent=(-p_max, p_max, 0, 1))
    ax.set_yticks([])
    ax.set_xticks([-p_max, 0.0, p_max])
    ax.set_xticklabels([f"{-p_max:.3g}", "0", f"+{p_max:.3g}"])
    ax.set_title("pressure jump p_lower - p_upper (Pa)", fontsize=10)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def pressure_colors(p: np.ndarray, p_max: float) -> np.ndarray:
    """RGB ``(..., 3)`` of pressure jumps ``p`` on a diverging map over ``[-p_max, p_max]`` (blue-grey-red)."""
    s = np.clip(np.asarray(p, dtype=float) / p_max, -1.0, 1.0)
    lo = _MAP[0] + (s[..., None] + 1.0) * (_MAP[1] - _MAP[0])
    hi = _MAP[1] + s[..., None] * (_MAP[2] - _MAP[1])
    return np.where(s[..., None] < 0, lo, hi)


# ---------------------------------------------------------------------------------------------
# the meshcat viewer
# ---------------------------------------------------------------------------------------------


class MeshcatScene:
    """The scene in a meshcat viewer; :meth:`show` draws frame ``k``.

    Parameters
    ----------
    vis : meshcat.Visualizer, optional
        Default: a new local server on 127.0.0.1 (its address is :attr:`url`).
    """

    def __init__(self, vis=None):
        if vis is None:
            import meshcat

            vis = meshcat.Visualizer(zmq_url=None)
        self.vis = vis
        self._drawn = False
        self._legend_range = None
        self._running_range = 0.0

    def _legend(self, frames: SceneFrames, k: int, p_max: float) -> None:
        """The pressure colour bar as a textured panel beside the aircraft (redrawn when its range changes)."""
        import meshcat.geometry as g

        if self._legend_range is not None and abs(p_max - self._legend_range) <= 0.25 * self._legend_range:
            return
        self._legend_range = p_max
        target, offset = camera_view(frames)
        size = float(np.linalg.norm(offset)) / 1.47
        w, h = 0.5 * size, 0.12 * size
        tex = g.ImageTexture(g.PngImage(legend_png(p_max)))
        self.vis["pinflex"]["legend"].set_object(g.Box([w, 1e-3, h]), g.MeshBasicMaterial(map=tex))
        # the panel's -y face towards the camera, its x along the screen's horizontal
        n = -offset / np.linalg.norm(offset)
        ex = np.cross(n, [0.0, 0.0, 1.0])
        ex /= np.linalg.norm(ex)
        H = np.eye(4)
        H[:3, :3] = np.column_stack([ex, n, np.cross(ex, n)])
        H[:3, 3] = target + 0.45 * size * np.cross(ex, n) - 0.2 * size * ex
        self.vis["pinflex"]["legend"].set_transform(H)

    @property
    def url(self) -> str:
        return self.vis.url()

    def _static(self, layout: SceneLayout):
        import meshcat.geometry as g

        root = self.vis["pinflex"]
        for i, b in enumerate(layout.bodies):
            color = int(255 * b.color[0]) << 16 | int(255 * b.color[1]) << 8 | int(255 * b.color[2])
            mat = g.MeshLambertMaterial(color=color, opacity=b.color[3], transparent=b.color[3] < 1)
            shape = {
                "box": lambda s: g.Box(list(s)),
                "sphere": lambda s: g.Sphere(s[0]),
                "cylinder": lambda s: g.Cylinder(s[1], s[0]),
                "capsule": lambda s: g.Cylinder(s[1] + 2 * s[0], s[0]),
            }[b.kind](b.size)
            root["bodies"][f"{i}_{b.name}"].set_object(shape, mat)
        for n, _ in layout.joints:
            root["joints"][n].set_object(g.Cylinder(0.2, 0.006), g.MeshLambertMaterial(color=0x202020))

    def show(self, frames: SceneFrames, k: int, p_max: float | None = None) -> None:
        """Draw frame ``k`` of ``frames`` (surfaces recoloured by their pressure jump over ``+-p_max``)."""
        import meshcat.geometry as g

        L = frames.layout
        if not self._drawn:
            self._static(L)
            target, offset = camera_view(frames)  # the view of the HTML player
            H = np.eye(4)
            H[:3, 3] = target
            self.vis["/Cameras/default"].set_transform(H)
            pos = [float(offset[0]), float(offset[2]), float(-offset[1])]  # the camera frame is y-up
            self.vis["/Cameras/default/rotated/<object>"].set_property("position", pos)
            self._drawn = True
        root = self.vis["pinflex"]
        if p_max is None:  # live: the range grows with the run
            p = np.abs(frames.pressure[k])
            self._running_range = max(self._running_range, float(np.percentile(p, 99)) if p.size else 0.0)
            p_max = max(self._running_range, 1e-3)
        if L.n_rings:
            self._legend(frames, k, p_max)
            X = frames.nodes[k].astype(float)
            verts = X[L.triangles].reshape(-1, 3)
            col = np.repeat(pressure_colors(frames.pressure[k], p_max), 6, axis=0)
            faces = np.arange(len(verts)).reshape(-1, 3)
            root["surfaces"].set_object(
                g.TriangularMeshGeometry(verts, faces, color=col),
                g.MeshLambertMaterial(vertexColors=True, side=2),
            )
            W = frames.wake[k].astype(float)
            a, b = L.wake_segments[:, 0], L.wake_segments[:, 1]
            quads = np.stack([W[:-1, a], W[:-1, b], W[1:, b], W[1:, a]], axis=2).reshape(-1, 4, 3)
            if len(quads):
                wv = quads[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3)
                root["wake"].set_object(
                    g.TriangularMeshGeometry(wv, np.arange(len(wv)).reshape(-1, 3)),
                    g.MeshBasicMaterial(color=0x4060A0, opacity=0.25, transparent=True, side=2),
                )
        for i, name in enumerate(L.beams):
            P = frames.beam_nodes[i][k].astype(float)
            R = frames.beam_frames[i][k].astype(float)
            root["beams"][name]["line"].set_object(
                g.Line(g.PointsGeometry(P.T), g.LineBasicMaterial(color=0x000000, linewidth=3))
            )
            ticks = np.concatenate([np.stack([P, P + 0.04 * R[:, :, a]], 1) for a in range(3)]).reshape(-1, 3)
            tick_col = np.repeat(np.eye(3), 2 * len(P), axis=0)
            root["beams"][name]["frames"].set_object(
                g.LineSegments(g.PointsGeometry(ticks.T, color=tick_col.T), g.LineBasicMaterial(vertexColors=True))
            )
        for i, b in enumerate(L.bodies):
            root["bodies"][f"{i}_{b.name}"].set_transform(_meshcat_pose(frames.body_poses[k, i], b.kind))
        for i, (n, axis) in enumerate(L.joints):
            H = frames.joint_poses[k, i].astype(float) @ _align_y(axis)
            root["joints"][n].set_transform(H)

    def replay(self, frames: SceneFrames, *, speed: float = 1.0, loops: int | None = None) -> None:
        """Play the frames in real time (times ``speed``), ``loops`` times (None: until interrupted)."""
        p_max = pressure_range(frames)
        n = 0
        while loops is None or n < loops:
            t0 = time.perf_counter()
            for k in range(frames.n_frames):
                self.show(frames, k, p_max)
                wait = (frames.t[k] - frames.t[0]) / speed - (time.perf_counter() - t0)
                if wait > 0:
                    time.sleep(wait)
            n += 1


def _align_y(axis) -> np.ndarray:
    """A rotation taking meshcat's cylinder axis (local y) onto ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    y = np.array([0.0, 1.0, 0.0])
    v, c = np.cross(y, a), float(y @ a)
    H = np.eye(4)
    if np.linalg.norm(v) < 1e-12:
        H[:3, :3] = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return H
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    H[:3, :3] = np.eye(3) + K + K @ K / (1.0 + c)
    return H


def _meshcat_pose(H, kind: str) -> np.ndarray:
    """URDF cylinders and capsules lie along local z; meshcat's along local y."""
    H = np.asarray(H, dtype=float)
    if kind in ("cylinder", "capsule"):
        return H @ _align_y([0.0, 0.0, 1.0]).T
    return H


# ---------------------------------------------------------------------------------------------
# self-contained HTML
# ---------------------------------------------------------------------------------------------


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f4").tobytes()).decode("ascii")


def _meshcat_bundle() -> str:
    import meshcat

    path = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    if not path.is_file():
        raise VizError(f"{path}: meshcat's viewer bundle is missing from the installed meshcat package")
    return path.read_text(encoding="utf-8")


def html_document(frames: SceneFrames, *, title: str = "pinflex", max_frames: int = 400) -> str:
    """The self-contained HTML animation of ``frames`` as a string (see :func:`export_html`)."""
    if frames.n_frames == 0:
        raise VizError("no frames to export")
    idx = np.unique(np.round(np.linspace(0, frames.n_frames - 1, min(frames.n_frames, max_frames))).astype(int))
    L = frames.layout
    p_max = pressure_range(frames)
    data = {
        "title": title,
        "camera": {"target": camera_view(frames)[0].tolist(), "offset": camera_view(frames)[1].tolist()},
        "t": frames.t[idx].tolist(),
        "p_max": p_max,
        "triangles": L.triangles.astype(int).ravel().tolist(),
        "n_nodes": L.n_nodes,
        "nodes": _b64(frames.nodes[idx]),
        "pressure": _b64(frames.pressure[idx]),
        "wake_shape": list(frames.wake.shape[1:3]),
        "wake_segments": L.wake_segments.astype(int).ravel().tolist(),
        "wake": _b64(frames.wake[idx]),
        "beams": [
            {"name": n, "n": int(frames.beam_nodes[i].shape[1]), "nodes": _b64(frames.beam_nodes[i][idx]),
             "frames": _b64(frames.beam_frames[i][idx])}
            for i, n in enumerate(L.beams)
        ],
        "bodies": [{"name": b.name, "kind": b.kind, "size": list(b.size), "color": list(b.color)} for b in L.bodies],
        "body_poses": _b64(
            np.array([[_meshcat_pose(frames.body_poses[k, i], b.kind) for i, b in enumerate(L.bodies)] for k in idx])
        ) if L.bodies else "",
        "joints": [n for n, _ in L.joints],
        "joint_poses": _b64(
            np.array([[frames.joint_poses[k, i].astype(float) @ _align_y(ax) for i, (_, ax) in enumerate(L.joints)]
                      for k in idx])
        ) if L.joints else "",
    }  # fmt: skip
    payload = json.dumps(data, separators=(",", ":"))
    bundle = _meshcat_bundle().replace("</script", "<\\/script")
    return (
        _TEMPLATE.replace("__TITLE__", _escape(title))
        .replace("__BUNDLE__", bundle)
        .replace("__DATA__", payload.replace("</", "<\\/"))
    )


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def export_html(frames: SceneFrames, path, *, title: str = "pinflex", max_frames: int = 400) -> Path:
    """Write a self-contained HTML animation of ``frames`` to ``path`` and return the path.

    The file references no external URL: meshcat's viewer bundle and the frames (float32, base64)
    are inside it. At most ``max_frames`` frames are kept (evenly spaced). The page has play/pause,
    a time slider, a pressure legend and the meshcat scene controls; ``FILE.html#t=0.5`` opens paused
    at t = 0.5 s, and ``window.pinflex.seek(t)`` moves to a time from a script.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html_document(frames, title=title, max_frames=max_frames), encoding="utf-8")
    return path


_TEMPLATE = r"""<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  body { margin: 0; font-family: sans-serif; }
  #meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
  #pf-bar { position: absolute; left: 12px; right: 260px; bottom: 12px; display: flex; gap: 10px;
            align-items: center; background: rgba(255,255,255,0.85); padding: 6px 10px; border-radius: 6px; }
  #pf-slider { flex: 1; }
  #pf-legend { position: absolute; left: 12px; top: 12px; background: rgba(255,255,255,0.85); padding: 6px 10px;
               border-radius: 6px; font-size: 12px; }
  #pf-ramp { width: 180px; height: 12px; margin: 4px 0;
             background: linear-gradient(to right, rgb(59,77,191), rgb(222,222,222), rgb(181,5,38)); }
  #pf-ticks { display: flex; justify-content: space-between; }
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="pf-legend"><div id="pf-title"></div>pressure jump p_lower - p_upper (Pa)<div id="pf-ramp"></div>
  <div id="pf-ticks"><span id="pf-lo"></span><span>0</span><span id="pf-hi"></span></div></div>
<div id="pf-bar"><button id="pf-play">pause</button><input id="pf-slider" type="range" min="0" value="0" step="1">
  <span id="pf-time">t = 0.000 s</span></div>
<script>__BUNDLE__</script>
<script id="pf-data" type="application/json">__DATA__</script>
<script>
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("pf-data").textContent);
  var THREE = MeshCat.THREE;
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  // orbit about the aircraft: move the camera's pivot there (meshcat's camera frame is y-up, rotated about x)
  var CT = D.camera.target, CO = D.camera.offset;
  viewer.set_transform(["Cameras", "default"], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, CT[0], CT[1], CT[2], 1]);
  viewer.set_property(["Cameras", "default", "rotated", "<object>"], "position", [CO[0], CO[2], -CO[1]]);
  function f32(s) {
    if (!s) return new Float32Array(0);
    var b = atob(s), u = new Uint8Array(b.length);
    for (var i = 0; i < b.length; i++) u[i] = b.charCodeAt(i);
    return new Float32Array(u.buffer);
  }
  var K = D.t.length, NN = D.n_nodes, tri = D.triangles, nT = tri.length / 3;
  var nodes = f32(D.nodes), pressure = f32(D.pressure), wake = f32(D.wake);
  var nR = NN ? pressure.length / K : 0;
  document.getElementById("pf-title").textContent = D.title;
  document.getElementById("pf-lo").textContent = (-D.p_max).toPrecision(3);
  document.getElementById("pf-hi").textContent = "+" + D.p_max.toPrecision(3);
  function colour(p, out, o) {
    var s = Math.max(-1, Math.min(1, p / D.p_max)), a, b, w;
    var c0 = [0.23, 0.30, 0.75], c1 = [0.87, 0.87, 0.87], c2 = [0.71, 0.02, 0.15];
    if (s < 0) { a = c0; b = c1; w = s + 1; } else { a = c1; b = c2; w = s; }
    for (var j = 0; j < 3; j++) out[o + j] = a[j] + w * (b[j] - a[j]);
  }
  // surfaces: two triangles per vortex ring, flat-coloured by the ring's pressure jump
  var surf = null, surfPos = null, surfCol = null;
  if (NN) {
    var g = new THREE.BufferGeometry();
    surfPos = new Float32Array(nT * 9); surfCol = new Float32Array(nT * 9);
    g.setAttribute("position", new THREE.BufferAttribute(surfPos, 3));
    g.setAttribute("color", new THREE.BufferAttribute(surfCol, 3));
    surf = new THREE.Mesh(g, new THREE.MeshLambertMaterial({vertexColors: true, side: THREE.DoubleSide}));
    viewer.set_object(["pinflex", "surfaces"], surf);
  }
  // wake: translucent quads between its node lines
  var WR = D.wake_shape[0], WN = D.wake_shape[1], ws = D.wake_segments, nWS = ws.length / 2;
  var wakeMesh = null, wakePos = null;
  if (NN && WR > 1 && nWS) {
    var gw = new THREE.BufferGeometry();
    wakePos = new Float32Array((WR - 1) * nWS * 18);
    gw.setAttribute("position", new THREE.BufferAttribute(wakePos, 3));
    wakeMesh = new THREE.Mesh(gw, new THREE.MeshBasicMaterial({color: 0x4060a0, transparent: true, opacity: 0.25,
                                                               side: THREE.DoubleSide, depthWrite: false}));
    viewer.set_object(["pinflex", "wake"], wakeMesh);
  }
  // beams: reference line and section-frame ticks
  var beams = D.beams.map(function (b) {
    var n = b.n, gl = new THREE.BufferGeometry(), pos = new Float32Array(n * 3);
    gl.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    var line = new THREE.Line(gl, new THREE.LineBasicMaterial({color: 0x000000}));
    var gt = new THREE.BufferGeometry(), tpos = new Float32Array(n * 18), tcol = new Float32Array(n * 18);
    for (var i = 0; i < n; i++) for (var a = 0; a < 3; a++) for (var e = 0; e < 2; e++)
      tcol[(i * 6 + a * 2 + e) * 3 + a] = 1;
    gt.setAttribute("position", new THREE.BufferAttribute(tpos, 3));
    gt.setAttribute("color", new THREE.BufferAttribute(tcol, 3));
    var ticks = new THREE.LineSegments(gt, new THREE.LineBasicMaterial({vertexColors: true}));
    viewer.set_object(["pinflex", "beams", b.name, "line"], line);
    viewer.set_object(["pinflex", "beams", b.name, "frames"], ticks);
    return {n: n, nodes: f32(b.nodes), frames: f32(b.frames), line: line, pos: pos, ticks: ticks, tpos: tpos};
  });
  // rigid bodies and joint axes: shapes moved by their world transforms
  function placed(obj, path) {
    obj.matrixAutoUpdate = false;
    viewer.set_object(path, obj);
    return obj;
  }
  var bodyPoses = f32(D.body_poses), bodies = D.bodies.map(function (b, i) {
    var s = b.size, geo = b.kind === "box" ? new THREE.BoxGeometry(s[0], s[1], s[2])
      : b.kind === "sphere" ? new THREE.SphereGeometry(s[0], 24, 16)
      : new THREE.CylinderGeometry(s[0], s[0], b.kind === "capsule" ? s[1] + 2 * s[0] : s[1], 24);
    var col = new THREE.Color(b.color[0], b.color[1], b.color[2]);
    var m = new THREE.MeshLambertMaterial({color: col, transparent: b.color[3] < 1, opacity: b.color[3]});
    return placed(new THREE.Mesh(geo, m), ["pinflex", "bodies", i + "_" + b.name]);
  });
  var jointPoses = f32(D.joint_poses), joints = D.joints.map(function (n) {
    return placed(new THREE.Mesh(new THREE.CylinderGeometry(0.006, 0.006, 0.2, 12),
                                 new THREE.MeshLambertMaterial({color: 0x202020})), ["pinflex", "joints", n]);
  });
  function setMatrix(obj, arr, o) {  // row-major 4x4 -> three.js
    obj.matrix.set(arr[o], arr[o + 1], arr[o + 2], arr[o + 3], arr[o + 4], arr[o + 5], arr[o + 6], arr[o + 7],
                   arr[o + 8], arr[o + 9], arr[o + 10], arr[o + 11], arr[o + 12], arr[o + 13], arr[o + 14], arr[o + 15]);
    obj.matrixWorldNeedsUpdate = true;
  }
  var current = 0;
  function show(k) {
    k = Math.max(0, Math.min(K - 1, k | 0));
    current = k;
    if (surf) {
      var o = k * NN * 3, po = k * nR;
      for (var t = 0; t < nT; t++) {
        var ring = (t / 2) | 0;
        for (var v = 0; v < 3; v++) {
          var n = tri[3 * t + v], d = (t * 3 + v) * 3;
          surfPos[d] = nodes[o + 3 * n]; surfPos[d + 1] = nodes[o + 3 * n + 1]; surfPos[d + 2] = nodes[o + 3 * n + 2];
          colour(pressure[po + ring], surfCol, d);
        }
      }
      surf.geometry.attributes.position.needsUpdate = true;
      surf.geometry.attributes.color.needsUpdate = true;
      surf.geometry.computeVertexNormals();
      surf.geometry.computeBoundingSphere();
    }
    if (wakeMesh) {
      var wo = k * WR * WN * 3, q = 0, order = [0, 1, 2, 0, 2, 3];
      for (var r = 0; r < WR - 1; r++) for (var s = 0; s < nWS; s++) {
        var a = ws[2 * s], b = ws[2 * s + 1];
        var c = [r * WN + a, r * WN + b, (r + 1) * WN + b, (r + 1) * WN + a];
        for (var j = 0; j < 6; j++) {
          var m = wo + 3 * c[order[j]];
          wakePos[q++] = wake[m]; wakePos[q++] = wake[m + 1]; wakePos[q++] = wake[m + 2];
        }
      }
      wakeMesh.geometry.attributes.position.needsUpdate = true;
      wakeMesh.geometry.computeBoundingSphere();
    }
    beams.forEach(function (b) {
      var o = k * b.n * 3, fo = k * b.n * 9;
      for (var i = 0; i < b.n; i++) {
        for (var j = 0; j < 3; j++) b.pos[3 * i + j] = b.nodes[o + 3 * i + j];
        for (var a = 0; a < 3; a++) for (var j2 = 0; j2 < 3; j2++) {
          var p = b.nodes[o + 3 * i + j2], d = b.frames[fo + 9 * i + 3 * j2 + a] * 0.04;
          b.tpos[(i * 6 + a * 2) * 3 + j2] = p; b.tpos[(i * 6 + a * 2 + 1) * 3 + j2] = p + d;
        }
      }
      b.line.geometry.attributes.position.needsUpdate = true;
      b.line.geometry.computeBoundingSphere();
      b.ticks.geometry.attributes.position.needsUpdate = true;
      b.ticks.geometry.computeBoundingSphere();
    });
    bodies.forEach(function (obj, i) { setMatrix(obj, bodyPoses, (k * bodies.length + i) * 16); });
    joints.forEach(function (obj, i) { setMatrix(obj, jointPoses, (k * joints.length + i) * 16); });
    slider.value = k;
    document.getElementById("pf-time").textContent = "t = " + D.t[k].toFixed(3) + " s";
    viewer.set_dirty();
  }
  var slider = document.getElementById("pf-slider"), button = document.getElementById("pf-play");
  slider.max = K - 1;
  var playing = true, t0 = null, start = 0;
  function frameAt(t) {
    var lo = 0, hi = K - 1;
    while (lo < hi) { var mid = (lo + hi + 1) >> 1; if (D.t[mid] <= t + 1e-12) lo = mid; else hi = mid - 1; }
    return lo;
  }
  function setPlaying(on) { playing = on; t0 = null; start = current; button.textContent = on ? "pause" : "play"; }
  button.onclick = function () { setPlaying(!playing); };
  slider.oninput = function () { setPlaying(false); show(+slider.value); };
  function tick(now) {
    if (playing && K > 1) {
      if (t0 === null) t0 = now;
      var span = D.t[K - 1] - D.t[0], t = D.t[start] + (now - t0) / 1000;
      if (t > D.t[K - 1]) { t0 = now; start = 0; t = D.t[0]; }
      show(frameAt(t));
    }
    requestAnimationFrame(tick);
  }
  var m = /[#&]t=([0-9.eE+-]+)/.exec(location.hash);
  window.pinflex = {
    frames: K, times: D.t,
    seek: function (t) { setPlaying(false); show(frameAt(t)); return D.t[current]; },
    play: function () { setPlaying(true); },
    frame: function () { return current; },
    setVisible: function (on) { viewer.set_property(["pinflex"], "visible", !!on); viewer.set_dirty(); },
    ready: true
  };
  show(0);
  if (m) window.pinflex.seek(parseFloat(m[1]));
  requestAnimationFrame(tick);
})();
</script>
</body>
</html>
"""


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------


def write_plots(result, system: asm.System, outdir) -> list[Path]:
    """PNG figures of a :class:`pinflex.sim.SimulationResult` in ``outdir``; returns their paths.

    ``tip_deflection.png``, ``fold_angles.png`` (every one-degree-of-freedom joint),
    ``joint_torques.png``, ``lift.png`` (the aerodynamic resultant's components) and
    ``generalized_forces.png`` (the aerodynamic generalized forces on the joints and elastic coordinates).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    t = np.asarray(result.t)
    if len(t) == 0:
        raise VizError("the result has no recorded steps to plot")
    tree = system.tree
    one_dof = [j for j in range(1, tree.njoints) if tree.joints[j].nv == 1]
    q = np.asarray(result.q_pin)
    tau = np.asarray(result.joint_torques)
    paths = []

    def figure(name, ylabel, series, title):
        fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
        for label, y in series:
            ax.plot(t, y, label=label)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if len(series) > 1 or (series and series[0][0]):
            ax.legend(fontsize=8, ncol=2)
        fig.tight_layout()
        p = outdir / name
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)

    figure("tip_deflection.png", "largest tip deflection (m)", [("", np.asarray(result.tip_deflection))],
           f"{system.spec.name}: tip deflection")  # fmt: skip
    figure("fold_angles.png", "joint angle (deg)",
           [(tree.names[j], np.rad2deg(q[:, tree.joints[j].idx_q])) for j in one_dof], "joint angles")  # fmt: skip
    figure("joint_torques.png", "torque (N m)",
           [(tree.names[j], tau[:, tree.joints[j].idx_v]) for j in one_dof], "joint torques")  # fmt: skip
    F = np.asarray(result.aero_force) if len(result.aero_force) else np.zeros((len(t), 3))
    figure("lift.png", "aerodynamic force (N)", [(f"F_{c}", F[:, i]) for i, c in enumerate("xyz")],
           "aerodynamic resultant (world axes; F_z is the lift)")  # fmt: skip
    Q = np.asarray(result.generalized_aero) if len(result.generalized_aero) else np.zeros((len(t), 0))
    names = [f"v_{tree.names[j]}" for j in one_dof] + [f"r_{i}" for i in range(Q.shape[1] - tree.nv)]
    cols = [tree.joints[j].idx_v for j in one_dof] + list(range(tree.nv, Q.shape[1]))
    figure("generalized_forces.png", "generalized force (N, N m)", [(n, Q[:, c]) for n, c in zip(names, cols)],
           "aerodynamic generalized forces")  # fmt: skip
    return paths
