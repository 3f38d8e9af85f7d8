"""`pinflex verify gust`: gust load alleviation by a flared hinged wingtip.

On ``models/hinged_wingtip.urdf`` (a flexible wing at incidence whose outer quarter hangs on a hinge flared
from the free stream) the study flies one-minus-cosine gusts (:mod:`pinflex.aero.gust`) of several gradients
``H``, with the design velocity scaled as CS-25.341(a) scales it, ``W = W_ref (H / H_ref)^(1/6)``, through the
coupled run (:func:`pinflex.sim.simulate`) from the static aeroelastic equilibrium, with the hinge

* locked at the fold angle ``locked_angle`` (the reference wing),
* free (with the URDF ``<limit>`` stops), and
* sprung (a spring-damper at rest at ``locked_angle``, same stops).

For each run: the peak incremental root bending moment (the largest ``|M(t) - M(0)|`` of the history's
``root_bending_moment_Nm``), the peak hinge rotation from the start angle, the peak incremental wing-tip
displacement (normal to the free stream, up), and the alleviation ratio: the peak incremental root
bending moment over the locked hinge's in the same gust.

Gates: every run reaches its end with its work-energy balance (gust work included) within
``energy_residual``; the locked wing in the longest gust, whose time scale is long against the wing's
first bending period, reaches the quasi-steady increment: the static aeroelastic equilibrium
(:func:`pinflex.sim.static_equilibrium`, which shares no time integration, wake or gust field with the
run) with the air's velocity turned by the gust's peak, within ``quasi_steady_rel``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import assembly as asm
from .. import io
from ..aero.gust import Gust, GustKind
from ..spec import JointLaw, JointLawKind
from .gates import Check, gate_entries

__all__ = [
    "DEFAULT_MODEL",
    "GustLimits",
    "GustStudyOptions",
    "HINGE_CASES",
    "LIMITS",
    "plot_gust_study",
    "run_gust_study",
]

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "hinged_wingtip.urdf"

HINGE_CASES = ("locked", "free", "sprung")
"""The hinge laws the study compares, in its order (the first is the reference of the alleviation ratio)."""


@dataclass(frozen=True)
class GustLimits:
    """Gates of the study.

    Attributes
    ----------
    energy_residual : float
        Largest ``energy_residual_rel`` of any run (the work-energy balance with the gust's work).
    quasi_steady_rel : float
        Largest ``|peak / quasi-steady - 1|`` of the locked wing's incremental root bending moment in the
        longest gust: the first-bending dynamic overshoot and the lattice's lag of a gust 2 H long are a few
        per cent there, a wrong gust amplitude, sign or carriage is tens.
    """

    energy_residual: float = 1e-3
    quasi_steady_rel: float = 0.05


LIMITS = GustLimits()


@dataclass(frozen=True)
class GustStudyOptions:
    """What the study flies.

    Attributes
    ----------
    model : str
        The model file (default ``models/hinged_wingtip.urdf``).
    hinge : str
        The hinge joint of the model (1-DoF).
    gradients : tuple of float
        Gust gradients ``H`` (m); each gust is ``2 H`` long.
    design_velocity, reference_gradient : float
        ``W_ref`` (m/s) at ``H_ref`` (m): the gust's peak is ``W_ref (H / H_ref)^(1/6)``.
    locked_angle : float
        The locked hinge's angle and the spring's rest angle (rad).
    spring_stiffness, spring_damping : float
        The sprung hinge (N m/rad, N m s/rad).
    dt : float
        The runs' time step (s).
    gust_start : float
        When the gust's front reaches the wing's root leading edge (s).
    tail : float
        How long each run goes on after the gust's end has reached the root's leading edge (s): long
        enough for the gust to cross the wing and for the peaks of the response to pass.
    limits : GustLimits or None
        ``None``: the module's :data:`LIMITS`.
    """

    model: str = str(DEFAULT_MODEL)
    hinge: str = "hinge"
    gradients: tuple = (0.5, 1.0, 2.0, 4.0, 8.0)
    design_velocity: float = 1.5
    reference_gradient: float = 8.0
    locked_angle: float = 0.0
    spring_stiffness: float = 10.0
    spring_damping: float = 0.05
    dt: float = 0.005
    gust_start: float = 0.02
    tail: float = 0.3
    limits: GustLimits | None = None

    def gust_velocity(self, gradient: float) -> float:
        """The gust's peak ``W_ref (H / H_ref)^(1/6)`` (m/s) for gradient ``H`` (m)."""
        return float(self.design_velocity * (gradient / self.reference_gradient) ** (1.0 / 6.0))


def _hinge_system(spec, options: GustStudyOptions, case: str) -> asm.System:
    """The model with its hinge on the case's law (the file's stops kept on the free and sprung ones)."""
    base = spec.joint_laws.get(options.hinge)
    stops = {}
    if base is not None:
        stops = dict(lower=base.lower, upper=base.upper, stop_stiffness=base.stop_stiffness,
                     stop_damping=base.stop_damping)  # fmt: skip
    a = options.locked_angle
    if case == "locked":
        law = JointLaw(options.hinge, JointLawKind.LOCKED, start_angle=a, end_angle=a)
    elif case == "free":
        law = JointLaw(options.hinge, JointLawKind.FREE, start_angle=a, end_angle=a, **stops)
    else:
        law = JointLaw(options.hinge, JointLawKind.SPRING_DAMPER, start_angle=a, end_angle=a,
                       stiffness=options.spring_stiffness, damping=options.spring_damping, rest=a, **stops)  # fmt: skip
    return asm.build_system(dataclasses.replace(spec, joint_laws={**spec.joint_laws, options.hinge: law}))


def _run(system: asm.System, options: GustStudyOptions, gradient: float) -> dict:
    from .. import sim

    spec = system.spec
    U = np.asarray(spec.flight.velocity, dtype=float)
    W = options.gust_velocity(gradient)
    gust = Gust(GustKind.ONE_MINUS_COSINE, W, length=gradient, start=options.gust_start, free_stream=tuple(U))
    t_end = options.gust_start + 2 * gradient / float(np.linalg.norm(U)) + options.tail
    t_end = options.dt * np.ceil(t_end / options.dt)
    res = sim.simulate(system, sim.SimulationOptions(dt=options.dt, t_end=t_end, gust=gust))
    hinge = system.tree.getJointId(options.hinge)
    iq = system.tree.joints[hinge].idx_q
    q = np.array([qq[iq] for qq in res.q_pin])
    M = np.array(res.root_bending_moment)
    up = -np.asarray(spec.flight.gravity, dtype=float)
    up = up if np.linalg.norm(up) > 0 else np.array([0.0, 0.0, 1.0])
    up = up - (up @ U) / (U @ U) * U
    tip = np.array(res.wing_tip_displacement) @ (up / np.linalg.norm(up))
    return {
        "gradient_m": gradient,
        "gust_velocity_m_s": W,
        "t_end_s": float(t_end),
        "stopped_because": res.summary["stopped_because"],
        "energy_residual_rel": res.summary["energy_residual_rel"],
        "start_angle_deg": float(np.rad2deg(q[0])),
        "root_bending_moment_start_Nm": float(M[0]),
        "peak_incremental_root_bending_moment_Nm": float(np.abs(M - M[0]).max()),
        "peak_hinge_rotation_deg": float(np.rad2deg(np.abs(q - q[0]).max())),
        "peak_hinge_angle_deg": float(np.rad2deg(q.max())),
        "peak_incremental_tip_displacement_m": float(np.abs(tip - tip[0]).max()),
        "peak_tip_displacement_m": float(np.abs(tip).max()),
        "wall_s": res.summary["wall_s"],
    }


def _quasi_steady(spec, options: GustStudyOptions, gradient: float) -> dict:
    """The locked wing's root bending moment at rest in the air turned by the gust's peak, less at rest."""
    from ..sim import static

    system = _hinge_system(spec, options, "locked")
    U = np.asarray(spec.flight.velocity, dtype=float)
    W = options.gust_velocity(gradient)
    lift_dir = np.array([0.0, 0.0, 1.0])
    M = []
    for w in (0.0, W):
        st = static.static_equilibrium(system, static.StaticOptions(velocity=tuple(U + w * lift_dir)))
        M.append(float(st.summary()["root_bending_moment_Nm"]))
    return {"gradient_m": gradient, "gust_velocity_m_s": W, "root_bending_moment_Nm": M,
            "increment_Nm": M[1] - M[0]}  # fmt: skip


def run_gust_study(options: GustStudyOptions = GustStudyOptions(), progress=None) -> dict:
    """Fly the study (module notes); returns the JSON dictionary with ``passed`` and ``checks``."""
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    spec = io.load_model(options.model)
    if options.hinge not in spec.joint_laws and not spec.pin_model.existJointName(options.hinge):
        raise io.ModelFileError(f"{options.model}: no joint {options.hinge!r} to hinge the wingtip on")
    runs = {case: [] for case in HINGE_CASES}
    for case in HINGE_CASES:
        system = _hinge_system(spec, options, case)
        for H in options.gradients:
            r = _run(system, options, H)
            runs[case].append(r)
            say(f"{case} H {H:g} m (W {r['gust_velocity_m_s']:.3g} m/s): dM {r['peak_incremental_root_bending_moment_Nm']:.3f}"
                f" N m, hinge {r['peak_hinge_rotation_deg']:.2f} deg, tip {r['peak_incremental_tip_displacement_m']:.4f} m "
                f"({r['stopped_because']}, energy {r['energy_residual_rel']:.1e})")  # fmt: skip
    locked = [r["peak_incremental_root_bending_moment_Nm"] for r in runs["locked"]]
    ratios = {case: [r["peak_incremental_root_bending_moment_Nm"] / m for r, m in zip(runs[case], locked)]
              for case in HINGE_CASES[1:]}  # fmt: skip
    longest = int(np.argmax(options.gradients))
    qs = _quasi_steady(spec, options, options.gradients[longest])
    qs_rel = locked[longest] / qs["increment_Nm"] - 1.0
    say(f"quasi-steady increment at H {options.gradients[longest]:g} m: {qs['increment_Nm']:.3f} N m, locked peak "
        f"{locked[longest]:.3f} N m ({qs_rel:+.1%})")  # fmt: skip
    lim = LIMITS if options.limits is None else options.limits
    everything = [r for case in HINGE_CASES for r in runs[case]]
    checks = [
        Check.holds("all_runs_complete", all(r["stopped_because"] == "t_end reached" for r in everything),
                    what="every run reaches its t_end"),  # fmt: skip
        Check("energy_residual_max_rel", max(float(r["energy_residual_rel"]) for r in everything),
              lim.energy_residual, what="largest work-energy residual of a run (gust work included)"),  # fmt: skip
        Check("locked_quasi_steady_rel", abs(qs_rel), lim.quasi_steady_rel,
              what="locked wing, longest gust: |peak incremental root moment / quasi-steady static increment - 1|"),
    ]  # fmt: skip
    return {
        "model": str(options.model),
        "hinge": options.hinge,
        "gradients_m": list(options.gradients),
        "gust_velocity_m_s": [options.gust_velocity(H) for H in options.gradients],
        "spring_stiffness_Nm_rad": options.spring_stiffness,
        "spring_damping_Nm_s_rad": options.spring_damping,
        "locked_angle_deg": float(np.rad2deg(options.locked_angle)),
        "runs": runs,
        "alleviation_ratio": ratios,
        "peak_incremental_root_bending_moment_Nm": {
            case: [r["peak_incremental_root_bending_moment_Nm"] for r in runs[case]] for case in HINGE_CASES
        },
        "peak_hinge_rotation_deg": {case: [r["peak_hinge_rotation_deg"] for r in runs[case]] for case in HINGE_CASES},
        "peak_incremental_tip_displacement_m": {
            case: [r["peak_incremental_tip_displacement_m"] for r in runs[case]] for case in HINGE_CASES
        },
        "quasi_steady": {**qs, "locked_peak_Nm": locked[longest], "rel": qs_rel},
        "wall_s": time.perf_counter() - t0,
        **gate_entries(checks),
    }


def plot_gust_study(data: dict, path: str) -> None:
    """Peak incremental root bending moment, alleviation ratio, hinge rotation and tip displacement against
    the gust gradient, one line per hinge law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H = data["gradients_m"]
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.6))
    panels = (
        ("peak_incremental_root_bending_moment_Nm", "peak incremental root moment (N m)", HINGE_CASES),
        ("alleviation_ratio", "alleviation ratio (against locked)", HINGE_CASES[1:]),
        ("peak_hinge_rotation_deg", "peak hinge rotation (deg)", HINGE_CASES[1:]),
        ("peak_incremental_tip_displacement_m", "peak incremental tip displacement (m)", HINGE_CASES),
    )
    colour = dict(zip(HINGE_CASES, ("tab:blue", "tab:orange", "tab:green")))
    for a, (key, label, cases) in zip(ax, panels):
        for case in cases:
            a.semilogx(H, data[key][case], "o-", label=case, color=colour[case])
        a.set_xticks(H, [f"{h:g}" for h in H])
        a.minorticks_off()
        a.set_xlabel("gust gradient H (m)")
        a.set_title(label, fontsize=9)
        a.legend(fontsize=8)
    ax[1].axhline(1.0, color="k", lw=0.7, ls="--")
    fig.suptitle(f"{Path(data['model']).name}: one-minus-cosine gusts, hinge locked, free and sprung", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
