"""How the views draw the frames, shared by the meshcat viewer and the HTML player.

The pressure colour map (cool-warm, 0 in the middle) and its range over a run, the legend image of
the meshcat view, the camera that frames the aircraft, and meshcat's shape axes (its cylinders lie
along local y, the model file's along local z).
"""

from __future__ import annotations

from io import BytesIO

import numpy as np

from .scene import SceneFrames

__all__ = ["align_y", "camera_view", "legend_png", "meshcat_pose", "pressure_colors", "pressure_range"]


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
    buf = BytesIO()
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
# meshcat's shape axes
# ---------------------------------------------------------------------------------------------


def align_y(axis) -> np.ndarray:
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


def meshcat_pose(H, kind: str) -> np.ndarray:
    """URDF cylinders and capsules lie along local z; meshcat's along local y."""
    H = np.asarray(H, dtype=float)
    if kind in ("cylinder", "capsule"):
        return H @ align_y([0.0, 0.0, 1.0]).T
    return H
