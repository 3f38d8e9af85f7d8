"""`pinflex verify coupled`: convergence of the coupled aeroelastic answer in time step and panels.

The aerodynamic mesh-convergence study of the main job (`models/folding_wing.urdf` by default): the
run is repeated with the time step halved ``dt_levels - 1`` times (four by default; the wake keeps
its length in chords, so its rows double with each halving) and with the panels doubled chordwise and spanwise
``panel_levels - 1`` times, each refinement alone. For each quantity -- the fold joints' peak torques,
the peak wing-tip displacement (``z``, root frame) and the lift at ``probe_time`` -- the three finest
levels of a sequence of ratio 2 give the observed order ``p = log2(|f_1 - f_2| / |f_2 - f_3|)`` and
Richardson's extrapolated value ``f_3 + (f_3 - f_2) / (2^p - 1)``; the default run's error is its
distance to the extrapolated values, relative, the time-step and the panel parts added. The route is
compared with ``--full-order`` over the whole default run (wing tip, hinge torques, aerodynamic
force: the largest difference over the run relative to the largest full-order value), and their
costs per simulated second are compared.

Orders the scheme should show: 1 in the time step at fixed panels and 2 in the panels. Newmark's average
acceleration and the second-order backward difference of ``dGamma/dt`` are of second order, but the wake
is shed as in Katz and Plotkin (:data:`pinflex.aero.uvlm.SHED_LEAD` = 0): its vorticity lags half a step
behind where the flow carried it, which continues the bound lattice's quarter-point arrangement into the
wake when ``U dt`` is the chordwise panel and is of first order in ``dt`` at fixed panels (the lattice
converges where the step and the panels are refined together; ``pinflex.aero.uvlm``, module notes, 2). In
the panels 2 (cosine spanwise spacing with mid-angle sites, each panel's load on its bound vortex; with
the loads at the panel centres, before, 0.8: the pitching moment converged at first order and the default
run was 30% from its converged hinge torques). The peaks sit at the static start, the same at every step
(a difference at round-off has no order).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import assembly as asm
from .. import io
from .gates import Check, Relation, gate_entries

__all__ = [
    "CoupledStudyOptions",
    "CoupledLimits",
    "LIMITS",
    "observed_order",
    "run_coupled_study",
    "plot_coupled_study",
]

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "folding_wing.urdf"


@dataclass(frozen=True)
class CoupledLimits:
    """Gates of the study: the observed orders within ``order_band`` of the scheme's (1 in the time step at
    fixed panels, 2 in the panels), the route within ``route_vs_full`` of full order."""

    order_band: float = 0.3
    dt_order_expected: float = 1.0
    panel_order_expected: float = 2.0
    route_vs_full: float = 0.01


LIMITS = CoupledLimits()


@dataclass(frozen=True)
class CoupledStudyOptions:
    """What the study runs: the model, the run's length and step, the refinement levels, the probe time."""

    model: str = str(DEFAULT_MODEL)
    t_end: float = 1.0
    dt: float = 0.005
    dt_levels: int = 5
    panel_levels: int = 3
    probe_time: float = 0.5
    full_order: bool = True
    limits: CoupledLimits | None = None


def observed_order(f1: float, f2: float, f3: float) -> tuple[float | None, float | None]:
    """``(p, extrapolated)`` of a sequence refined by 2 from ``f1`` (coarsest) to ``f3`` (finest); ``(None,
    f3)`` where the differences do not shrink (no asymptotic range: the order is not defined)."""
    d12, d23 = f1 - f2, f2 - f3
    noise = 1e-12 * max(abs(f1), abs(f2), abs(f3))  # differences at round-off: the quantity does not change
    if abs(d23) <= noise or abs(d12) <= noise or np.sign(d12) != np.sign(d23) or abs(d23) >= abs(d12):
        return None, f3
    p = float(np.log2(abs(d12) / abs(d23)))
    return p, float(f3 + (f3 - f2) / (2.0**p - 1.0))


def _refined_text(text: str, factor: int) -> str:
    """The model file with every surface's ``chordwise`` and ``spanwise`` panel counts times ``factor``."""

    def times(match):
        return f'{match.group(1)}="{int(match.group(2)) * factor}"'

    return re.sub(r'\b(chordwise|spanwise)="(\d+)"', times, text)


def _quantities(res, probe_time: float) -> dict:
    """The study's quantities of one run (see the module notes)."""
    out = {f"torque_peak_{name}_Nm": float(v) for name, v in res.summary["joint_torque_peak_Nm"].items()}
    tip = np.array(res.wing_tip_displacement)
    out["wing_tip_z_peak_m"] = float(tip[np.argmax(np.abs(tip[:, 2])), 2])
    k = int(np.argmin(np.abs(np.array(res.t) - probe_time)))
    out["lift_at_probe_N"] = float(np.array(res.aero_force)[k, 2])
    return out


def _run(system, options, sim):
    t0 = time.perf_counter()
    res = sim.simulate(system, options)
    if res.summary["stopped_because"] != "t_end reached":
        raise RuntimeError(f"verify coupled: a run stopped early: {res.summary['stopped_because']}")
    return res, time.perf_counter() - t0


def _orders(levels: list[dict]) -> dict:
    """Per quantity: the values by level, the observed order and the extrapolated value (three finest)."""
    out = {}
    for key in levels[0]:
        values = [lv[key] for lv in levels]
        p, ext = observed_order(*values[-3:]) if len(values) >= 3 else (None, values[-1])
        out[key] = {"values": values, "order": p, "extrapolated": ext}
    return out


def _median_order(orders: dict) -> float | None:
    ps = [v["order"] for v in orders.values() if v["order"] is not None]
    return float(np.median(ps)) if ps else None


def run_coupled_study(options: CoupledStudyOptions = CoupledStudyOptions(), progress=None) -> dict:
    """Run the study (module notes); the dictionary carries its figures and its gates (``passed``, ``checks``)."""
    from .. import sim

    o = options
    say = progress or (lambda m: None)
    wall0 = time.perf_counter()
    path = Path(o.model)
    text = path.read_text()
    base = sim.SimulationOptions(t_end=o.t_end, dt=o.dt)
    system = asm.build_system(io.loads_model(text, str(path)))
    default, default_wall = _run(system, base, sim)
    q0 = _quantities(default, o.probe_time)
    dt_runs = [q0]
    for lv in range(1, o.dt_levels):
        say(f"dt = {o.dt / 2**lv:.6g} s")
        dt_runs.append(_quantities(_run(system, replace(base, dt=o.dt / 2**lv), sim)[0], o.probe_time))
    panel_runs = [q0]
    for lv in range(1, o.panel_levels):
        say(f"panels x {2**lv} chordwise and spanwise")
        refined = asm.build_system(io.loads_model(_refined_text(text, 2**lv), str(path)))
        panel_runs.append(_quantities(_run(refined, base, sim)[0], o.probe_time))
    dt_orders, panel_orders = _orders(dt_runs), _orders(panel_runs)
    errors = {}
    for key, value in q0.items():
        e_dt = abs(value - dt_orders[key]["extrapolated"])
        e_panel = abs(value - panel_orders[key]["extrapolated"])
        scale = max(abs(dt_orders[key]["extrapolated"]), 1e-300)
        errors[key] = {"dt": e_dt / scale, "panels": e_panel / scale, "total": (e_dt + e_panel) / scale}
    data = {
        "model": str(path),
        "t_end": o.t_end,
        "dt": o.dt,
        "probe_time": o.probe_time,
        "default": q0,
        "dt_levels": [o.dt / 2**k for k in range(o.dt_levels)],
        "panel_factors": [2**k for k in range(o.panel_levels)],
        "dt_study": dt_orders,
        "panel_study": panel_orders,
        "dt_order": _median_order(dt_orders),
        "panel_order": _median_order(panel_orders),
        "default_errors_rel": errors,
        "default_error_rel": max(v["total"] for v in errors.values()),
        "route_wall_s": default_wall,
    }
    if o.full_order:
        say("full order")
        full, full_wall = _run(system, replace(base, full_order=True), sim)
        dev = {}
        for name, col in (("wing_tip_displacement", 2), ("joint_torques", None), ("aero_force", None)):
            a, b = np.array(getattr(default, name)), np.array(getattr(full, name))
            a, b = (a[:, col], b[:, col]) if col is not None else (a, b)
            dev[name] = float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))
        data.update(
            route_vs_full=dev,
            route_vs_full_max_rel=max(dev.values()),
            full_wall_s=full_wall,
            route_cost_ratio=full_wall / default_wall,
        )
    data["wall_s"] = time.perf_counter() - wall0
    data.update(gate_entries(_checks(data, LIMITS if o.limits is None else o.limits)))
    return data


def _checks(data: dict, lim: CoupledLimits) -> list[Check]:
    def off(p, expected):
        return None if p is None else abs(p - expected)

    checks = [
        Check("dt_order", off(data["dt_order"], lim.dt_order_expected), lim.order_band, Relation.AT_MOST,
              f"|observed time-step order - {lim.dt_order_expected:g}| (median over the quantities)"),
        Check("panel_order", off(data["panel_order"], lim.panel_order_expected), lim.order_band, Relation.AT_MOST,
              f"|observed panel order - {lim.panel_order_expected:g}| (median over the quantities)"),
    ]  # fmt: skip
    if "route_vs_full_max_rel" in data:
        checks.append(Check("route_vs_full_max_rel", data["route_vs_full_max_rel"], lim.route_vs_full,
                            Relation.AT_MOST, "route against full order over the whole run"))  # fmt: skip
    return checks


def plot_coupled_study(data: dict, path: str) -> None:
    """Each quantity against the time step and against the panel factor, with the extrapolated value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(data["default"])
    fig, ax = plt.subplots(2, len(keys), figsize=(3.6 * len(keys), 6.5), squeeze=False)
    for j, key in enumerate(keys):
        for i, (study, x, label) in enumerate(
            (("dt_study", data["dt_levels"], "dt (s)"), ("panel_study", data["panel_factors"], "panel factor"))
        ):
            s = data[study][key]
            ax[i, j].semilogx(x, s["values"], "o-")
            ax[i, j].axhline(s["extrapolated"], color="k", lw=0.7, ls="--")
            p = s["order"]
            ax[i, j].set_title(f"{key}\norder {p:.2f}" if p is not None else f"{key}\norder n/a", fontsize=8)
            ax[i, j].set_xlabel(label)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
