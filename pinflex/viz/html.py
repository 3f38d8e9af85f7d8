"""The self-contained HTML animation: one file that plays a run's frames offline.

meshcat's recorded animations move transforms and properties but not vertices, so the file carries
meshcat's viewer bundle (three.js and the scene GUI), the frames as base64 float32 arrays and a small
player that rewrites the surface, beam and wake vertex buffers and the body transforms at each frame,
with play, pause and a time slider, a pressure legend, and ``#t=SECONDS`` in the address to open at a
given time.

The page and its player are package data (``player.html``, ``player.js`` in :mod:`pinflex.viz`),
read at run time; the page's placeholders ``__PLAYER__``, ``__TITLE__``, ``__BUNDLE__`` and
``__DATA__`` are replaced, in that order, by the player's script, the title, meshcat's bundle and the
frames.
"""

from __future__ import annotations

import base64
import json
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from .scene import SceneFrames, VizError
from .style import align_y, camera_view, meshcat_pose, pressure_range

__all__ = ["export_html", "html_document", "player_template"]

PLAYER_FILES = ("player.html", "player.js")
"""The package data files of the player: the page (with ``__PLAYER__`` where its script goes) and the script."""


@cache
def player_template() -> str:
    """The player page with its script inlined, read from the package data files :data:`PLAYER_FILES`.

    Returns
    -------
    str
        The page with the placeholders ``__TITLE__``, ``__BUNDLE__`` and ``__DATA__`` still to fill.

    Raises
    ------
    VizError
        If a data file is missing from the installed package.
    """
    root = resources.files(__package__)
    page, script = (root.joinpath(name) for name in PLAYER_FILES)
    for f in (page, script):
        if not f.is_file():
            raise VizError(f"{f}: the HTML player is missing from the installed pinflex package")
    return page.read_text(encoding="utf-8").replace("__PLAYER__", script.read_text(encoding="utf-8"))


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
            np.array([[meshcat_pose(frames.body_poses[k, i], b.kind) for i, b in enumerate(L.bodies)] for k in idx])
        ) if L.bodies else "",
        "joints": [n for n, _ in L.joints],
        "joint_poses": _b64(
            np.array([[frames.joint_poses[k, i].astype(float) @ align_y(ax) for i, (_, ax) in enumerate(L.joints)]
                      for k in idx])
        ) if L.joints else "",
    }  # fmt: skip
    payload = json.dumps(data, separators=(",", ":"))
    bundle = _meshcat_bundle().replace("</script", "<\\/script")
    return (
        player_template()
        .replace("__TITLE__", _escape(title))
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
