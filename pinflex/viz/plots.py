"""The matplotlib figures of a run: PNG plots of tip deflection, joint angles and torques, lift and
the aerodynamic generalized forces against time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import assembly as asm
from .scene import VizError

__all__ = ["write_plots", "plot_static", "plot_stability", "plot_fold_map"]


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


def _save(fig, path) -> Path:
    """Lay out ``fig``, write it to ``path`` (its folder made) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_static(result, path) -> Path:
    """Front and top views of a static equilibrium (:class:`pinflex.sim.static.StaticResult`): every
    component's nodes deformed (solid) and undeformed at the same joint angles (dashed), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    deformed, undeformed = result.node_positions()
    s = result.summary()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for (i, j, label), ax in zip(((1, 2, "front view: y, z (m)"), (1, 0, "top view: y, x (m)")), axes):
        for k, (Pd, Pu) in enumerate(zip(deformed, undeformed)):
            line = ax.plot(Pd[:, i], Pd[:, j], "-o", ms=2, label=result.problem.model.comps[k].name)[0]
            ax.plot(Pu[:, i], Pu[:, j], "--", color=line.get_color(), lw=0.8)
        ax.set_title(label)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{s['model']}: {s['aero']} at q = {s['dynamic_pressure_Pa']:.4g} Pa, lift {s['lift_N']:.4g} N, "
        f"root bending {s['root_bending_moment_Nm']:.4g} N m",
        fontsize=9,
    )
    return _save(fig, path)


def plot_stability(result, path, modes: int = 6) -> Path:
    """V-g, V-omega and root-locus plots of a stability analysis (:class:`pinflex.sim.stability.StabilityResult`):
    the damping ratio and frequency against speed of the oscillatory eigenvalues below the ``modes``-th
    natural frequency's band, the flutter and divergence speeds marked, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary()
    omega_n = np.asarray(s["natural_frequencies_rad_s"])
    top = 1.5 * float(omega_n[min(modes, len(omega_n)) - 1]) if len(omega_n) else np.inf
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), dpi=110)
    for U, lam in zip(s["speeds"], s["eigenvalues"]):
        lam = np.array(lam).reshape(-1, 2)
        keep = lam[:, 1] <= top
        sigma, omega = lam[keep, 0], lam[keep, 1]
        zeta = -sigma / np.hypot(sigma, omega)
        axes[0].plot(np.full(len(zeta), U), zeta, "o", ms=3, color="C0")
        axes[1].plot(np.full(len(omega), U), omega, "o", ms=3, color="C0")
        axes[2].plot(
            sigma, omega, ".", ms=3, color=plt.cm.viridis((U - s["speeds"][0]) / max(np.ptp(s["speeds"]), 1e-12))
        )
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[2].axvline(0.0, color="k", lw=0.8)
    for ax in axes[:2]:
        for speed, style, label in ((s["flutter_speed"], "--", "flutter"), (s["divergence_speed"], ":", "divergence")):
            if speed is not None and speed <= s["speeds"][-1]:
                ax.axvline(speed, color="C3", ls=style, lw=1, label=f"{label} {speed:.4g} m/s")
        ax.set_xlabel("speed (m/s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("damping ratio")
    axes[1].set_ylabel("frequency (rad/s)")
    axes[2].set_xlabel("sigma (1/s)")
    axes[2].set_ylabel("omega (rad/s)")
    axes[2].set_title("root locus (colour: speed)", fontsize=9)
    axes[2].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    flutter = (
        "none in the sweep"
        if s["flutter_speed"] is None
        else (f"{s['flutter_speed']:.4g} m/s at {s['flutter_frequency_rad_s']:.4g} rad/s")
    )
    fig.suptitle(f"{s['model']}: {s['aero']} about the {s['about']}, flutter {flutter}", fontsize=9)
    return _save(fig, path)


def plot_fold_map(result, path) -> Path:
    """A fold-angle stability map (:class:`pinflex.sim.fold_map.FoldMapResult`): flutter and divergence
    speed against fold angle, locked and (where mapped) sprung, and the flutter frequency; an angle with
    no flutter or divergence in the sweep is drawn as an open marker at the sweep's top speed, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary()
    angles = np.asarray(s["angles"])
    top = s["speeds"][-1]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    cases = [("locked", s, "C0")]
    if s["spring"] is not None:
        cases.append((f"spring {s['spring']['stiffness_Nm_rad']:.4g} N m/rad", s["spring"], "C1"))
    for label, col, colour in cases:
        flutter, freq, divergence = col["flutter_speed"], col["flutter_frequency_rad_s"], col["divergence_speed"]
        below = np.asarray(col["flutter_below_swept"], dtype=bool)
        if below.any():  # unstable at the first speed: an upper bound, drawn pointing down
            axes[0].plot(angles[below], np.full(below.sum(), s["speeds"][0]), "v", ms=9, color=colour)
        for values, marker, what in ((flutter, "o", "flutter"), (divergence, "s", "divergence")):
            v = np.array([np.nan if x is None else x for x in values], dtype=float)
            ls = "-" if what == "flutter" else ":"
            axes[0].plot(angles, v, ls, marker=marker, color=colour, label=f"{what}, {label}")
            none = np.isnan(v)
            if none.any():
                axes[0].plot(angles[none], np.full(none.sum(), top), marker, mfc="none", color=colour)
        f = np.array([np.nan if x is None else x for x in freq], dtype=float)
        axes[1].plot(angles, f, "-o", color=colour, label=label)
    axes[0].set_ylabel("speed (m/s)")
    axes[0].set_title(f"open markers: none up to {top:.4g} m/s; triangles: below {s['speeds'][0]:.4g} m/s", fontsize=9)
    axes[1].set_ylabel("flutter frequency (rad/s)")
    for ax in axes:
        ax.set_xlabel(f"fold angle of {', '.join(s['joints'])} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{s['model']}: {s['aero']} about the {s['about']}, {s['panels']} panels", fontsize=9)
    return _save(fig, path)
