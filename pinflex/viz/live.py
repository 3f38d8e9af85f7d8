"""The live meshcat viewer: a local server on 127.0.0.1 that draws scene frames.

:class:`MeshcatScene` is the view of ``pinflex simulate --view`` (a :class:`pinflex.viz.FrameRecorder`
hands it each recorded frame while the run goes, the pressure range growing with the run) and of
``pinflex view DIR`` (:meth:`MeshcatScene.replay` plays saved frames in real time).
"""

from __future__ import annotations

import time

import numpy as np

from .scene import SceneFrames, SceneLayout
from .server import LoopbackServer
from .style import align_y, camera_view, legend_png, meshcat_pose, pressure_colors, pressure_range

__all__ = ["MeshcatScene"]


def _loopback_visualizer(timeout_s: float = 10.0):
    """A meshcat visualizer on a :class:`LoopbackServer` (both on 127.0.0.1), whose requests give up after
    ``timeout_s`` instead of waiting forever on a server that is gone."""
    import contextlib
    import io

    import meshcat
    import zmq
    from meshcat.visualizer import ViewerWindow

    server = LoopbackServer()
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its address; the caller does
            window = ViewerWindow(zmq_url=server.zmq_url, start_server=False, server_args=[])
        for opt, value in (
            (zmq.RCVTIMEO, int(1000 * timeout_s)),
            (zmq.SNDTIMEO, int(1000 * timeout_s)),
            (zmq.LINGER, 0),
        ):
            window.zmq_socket.setsockopt(opt, value)
    except BaseException:
        server.close()
        raise
    return meshcat.Visualizer(window=window), server


class MeshcatScene:
    """The scene in a meshcat viewer; :meth:`show` draws frame ``k``.

    Parameters
    ----------
    vis : meshcat.Visualizer, optional
        Default: a new :class:`pinflex.viz.server.LoopbackServer` on 127.0.0.1 (its address is :attr:`url`),
        stopped by :meth:`close` (or on leaving a ``with`` block).
    """

    def __init__(self, vis=None):
        self.server = None
        if vis is None:
            vis, self.server = _loopback_visualizer()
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

    def close(self) -> None:
        """Stop the viewer's server (when this scene started it); safe to call twice."""
        if self.server is not None:
            self.server.close()

    def __enter__(self) -> MeshcatScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def url(self) -> str:
        """The viewer's address on 127.0.0.1 (open it in a browser)."""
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
            root["bodies"][f"{i}_{b.name}"].set_transform(meshcat_pose(frames.body_poses[k, i], b.kind))
        for i, (n, axis) in enumerate(L.joints):
            H = frames.joint_poses[k, i].astype(float) @ align_y(axis)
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
