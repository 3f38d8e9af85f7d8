"""`pinflex verify cantilever`: linear, H2 and H2+H3 routes against the full-order beam (paper Sec. 7.3).

The fixture of the paper's Table 1: the aluminium strip, a tip force along the thickness direction
with ``F(t) = F0 sin(2 pi 0.7 f1 t) min(t / (2 / f1), 1)``, ``F0 = eta * 113.4 N`` and the fixed
``f1 = 4.935 Hz``, ``T = 2.5 s``, no damping. The reference is the full-order beam of
:mod:`pinflex.beam` on its converged mesh (30 elements), and the reduced routes condense that same
mesh (3 retained bending modes; condensed basis: the 16 second- and third-order modal derivatives,
the paper uses 15 directions), so that ``e2`` measures the reduction alone. Each route's tip
displacement is the position of its tip node (:meth:`pinflex.reduction.ReducedRoute.node_position`),
the same quantity as the reference's. Errors are eq:beam_errors on the common time grid.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from .. import beam as bm
from .. import reduction as rd
from .beam import F1_LOAD_LAW, F_REF, table1_section
from .gates import Check, gate_entries, worst

__all__ = ["LIMITS", "CantileverLimits", "CantileverStudyOptions", "plot_cantilever_study", "run_cantilever_study"]

PAPER_MEAN_E2 = {"H2": 0.479, "H2+H3": 0.255, "linear": 0.4667}
ROUTES = ("linear", "H2", "H2+H3")


@dataclass(frozen=True)
class CantileverLimits:
    """Gates of the cantilever comparison.

    Attributes
    ----------
    e2_nonlinear : float
        Largest ``e2`` of the ``H2`` and ``H2+H3`` routes over the load ratios (the reduced routes
        condense the reference's own mesh; the limit of ``tests/test_verify_cantilever.py``).
    H2H3_over_linear : float
        Largest ratio of the mean ``e2`` of ``H2+H3`` to that of the linear route over all load
        ratios: the improvement of the paper's Table 2 (``0.255 / 0.4667``) at least.
    """

    e2_nonlinear: float = 0.05
    H2H3_over_linear: float = PAPER_MEAN_E2["H2+H3"] / PAPER_MEAN_E2["linear"]


LIMITS = CantileverLimits()
"""The gates :func:`run_cantilever_study` applies when its options name none."""


@dataclass(frozen=True)
class CantileverStudyOptions:
    """Fixture of the cantilever comparison.

    Attributes
    ----------
    etas : tuple of float
        Load ratios ``F0 / 113.4 N``; the paper's four completed cases and 0.30.
    follower : bool
        Tip force normal to the tip section (follower) instead of fixed in direction (dead).
    reduced_elements, reference_elements : int
        Meshes of the reduced routes and of the full-order reference.
    retained, condensed, condensed_basis
        Retained modes, number and kind of condensed directions (:func:`pinflex.reduction.reduction_bases`).
    dt, t_end : float
        Time step and record length (s).
    limits : CantileverLimits or None
        Gates of the study; ``None``: the module's :data:`LIMITS` at run time.
    """

    etas: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25, 0.30)
    follower: bool = False
    reduced_elements: int = 30
    reference_elements: int = 30
    retained: int = 3
    condensed: int | None = None
    condensed_basis: rd.CondensedBasisKind = rd.CondensedBasisKind.MODAL_DERIVATIVES
    dt: float = 1e-3
    t_end: float = 2.5
    limits: CantileverLimits | None = None


def _load(F0: float, node: int, follower: bool):
    def history(t):
        f = F0 * np.sin(2 * np.pi * 0.7 * F1_LOAD_LAW * t) * min(t / (2.0 / F1_LOAD_LAW), 1.0)
        return [bm.NodalLoad(node, force=(0.0, 0.0, f), follower=follower)]

    return history


def _errors(w: np.ndarray, w_ref: np.ndarray) -> tuple[float, float]:
    e2 = float(np.linalg.norm(w - w_ref) / np.linalg.norm(w_ref))
    A, A_ref = np.abs(w).max(), np.abs(w_ref).max()
    return e2, float(abs(A - A_ref) / A_ref)


def run_cantilever_study(
    options: CantileverStudyOptions = CantileverStudyOptions(), csv_dir: str | None = None, progress=None
) -> dict:
    """Run the comparison; returns the JSON dictionary (and writes one CSV per eta to ``csv_dir``).

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`CantileverLimits`).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    o = options
    sec = table1_section()
    red_model = bm.straight_beam("table1", 1.0, o.reduced_elements, sec)
    bases = rd.reduction_bases(red_model, o.retained, o.condensed, o.condensed_basis)
    manifold = rd.static_manifold(red_model, bases, degree=3)
    routes = {}
    for upto in (1, 2, 3):
        r = rd.reduced_route(red_model, manifold, bases, upto)
        routes[r.name] = (r, rd.reduced_mass_polynomial(r))
    # kinetic map without the manifold correction (linear tangent Phi) on the H2+H3 potential
    r3 = routes["H2+H3"][0]
    lin_kin = rd.ReducedRoute(
        model=red_model,
        chart=r3.chart,
        tangent=routes["linear"][0].tangent,
        potential=r3.potential,
        name="H2+H3, linear kinetic map",
    )
    M_lin = rd.reduced_mass_polynomial(lin_kin)
    ref_model = bm.straight_beam("table1", 1.0, o.reference_elements, sec)
    tip_position = {name: r.node_position(o.reduced_elements) for name, (r, _) in routes.items()}
    tip_position[lin_kin.name] = lin_kin.node_position(o.reduced_elements)
    cases, costs = [], {k: [] for k in ROUTES}
    ref_cost = []
    if csv_dir:
        os.makedirs(csv_dir, exist_ok=True)
    for eta in o.etas:
        F0 = eta * F_REF
        say(f"eta = {eta:.2f}: full-order reference ({o.reference_elements} elements)")
        tic = time.perf_counter()
        try:
            full = bm.simulate_dynamics(
                ref_model, _load(F0, o.reference_elements, o.follower), bm.DynamicOptions(dt=o.dt, t_end=o.t_end)
            )
            full_note = "completed"
        except bm.DynamicsDivergenceError as exc:
            full, full_note = exc.result, f"stopped: {exc}"
        ref_cost.append((time.perf_counter() - tic) / max(full.t[-1], 1e-12))
        w_full = full.poses[:, -1, 2, 3]
        u_full = full.poses[:, -1, 0, 3] - 1.0
        n = len(w_full)
        case = {"eta": eta, "F0": F0, "reference": full_note, "e2": {}, "eA": {}, "route_status": {}}
        columns = {"t": full.t, "w_full": w_full, "u_full": u_full}
        for name in ROUTES:
            route, M = routes[name]
            tic = time.perf_counter()
            try:
                res = rd.simulate_reduced(route, _load(F0, o.reduced_elements, o.follower), o.dt, o.t_end, mass=M)
                status = "completed"
            except rd.ReducedDivergenceError as exc:
                res, status = exc.result, f"stopped: {exc}"
            costs[name].append((time.perf_counter() - tic) / max(res.t[-1], 1e-12))
            w = tip_position[name](res.q)[:, 2]
            k = min(len(w), n)
            case["e2"][name], case["eA"][name] = _errors(w[:k], w_full[:k])
            case["route_status"][name] = status
            columns[f"w_{name.replace('+', '')}"] = np.pad(w, (0, n - len(w)), constant_values=np.nan)[:n]
        say("  e2: " + ", ".join(f"{k} {v:.3f}" for k, v in case["e2"].items()))
        if abs(eta - 0.25) < 1e-12:
            res = rd.simulate_reduced(lin_kin, _load(F0, o.reduced_elements, o.follower), o.dt, o.t_end, mass=M_lin)
            w_lin_kin = tip_position[lin_kin.name](res.q)[:, 2]
            w_h23 = columns["w_H2H3"]
            case["kinetic_map_effect"] = {
                "e2_without_manifold_correction": _errors(w_lin_kin, w_full)[0],
                "rel_change_of_response": float(np.linalg.norm(w_lin_kin - w_h23) / np.linalg.norm(w_h23)),
            }
            case["tip_histories"] = {
                "t": full.t.tolist(),
                "full": w_full.tolist(),
                **{k: columns[f"w_{k.replace('+', '')}"].tolist() for k in ROUTES},
            }
        if csv_dir:
            header = "t,w_full,u_full,w_linear,w_H2,w_H2H3"
            data = np.column_stack([columns[c] for c in header.split(",")])
            np.savetxt(os.path.join(csv_dir, f"eta{eta:.2f}.csv"), data, delimiter=",", header=header, comments="")
        cases.append(case)

    def mean(key, etas):
        sel = [c for c in cases if any(abs(c["eta"] - e) < 1e-12 for e in etas)]
        return {k: float(np.mean([c[key][k] for c in sel])) for k in ROUTES} if sel else {}

    paper4 = (0.10, 0.15, 0.20, 0.25)
    lim = LIMITS if o.limits is None else o.limits
    mean_all = mean("e2", o.etas)
    completed = all(
        c["reference"] == "completed" and all(v == "completed" for v in c["route_status"].values()) for c in cases
    )
    checks = [
        Check.holds(
            "runs_completed",
            completed,
            what="the full-order reference and every route ran to t_end at every load ratio",
        ),
        *(
            Check(
                f"e2_max_{name.replace('+', '')}",
                worst(c["e2"][name] for c in cases),
                lim.e2_nonlinear,
                what=f"largest relative trajectory error e2 of the {name} route against the full-order beam",
            )
            for name in ("H2", "H2+H3")
        ),
        Check(
            "mean_e2_H2H3_over_linear",
            mean_all["H2+H3"] / mean_all["linear"] if mean_all and mean_all["linear"] > 0 else float("nan"),
            lim.H2H3_over_linear,
            what="mean e2 of H2+H3 over that of the linear route, all load ratios",
        ),
    ]
    return {
        "cases": cases,
        "mean_e2": {"paper4": mean("e2", paper4), "all5": mean_all},
        "mean_eA": {"paper4": mean("eA", paper4), "all5": mean("eA", o.etas)},
        "paper_mean_e2": PAPER_MEAN_E2,
        "f_hz": bases.frequencies_hz.tolist(),
        "step_cost_ratio": {k: float(np.mean(ref_cost) / np.mean(v)) for k, v in costs.items()},
        "fixture": {
            "reduced_elements": o.reduced_elements,
            "reference_elements": o.reference_elements,
            "retained": o.retained,
            "condensed": int(bases.psi.shape[1]),
            "dt": o.dt,
            "t_end": o.t_end,
            "load": "follower" if o.follower else "dead",
            "condensed_basis": bases.kind.value,
            "f1_load_law_hz": F1_LOAD_LAW,
        },
        "wall_s": time.perf_counter() - t0,
        **gate_entries(checks),
    }


def plot_cantilever_study(data: dict, path: str) -> None:
    """Paper Fig. 2: tip displacement at eta = 0.25 for all routes, and e2 against eta."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    case = next((c for c in data["cases"] if "tip_histories" in c), None)
    ax = axes[0]
    if case:
        h = case["tip_histories"]
        ax.plot(h["t"], h["full"], "k-", lw=1.6, label="full order")
        for k, style in zip(ROUTES, ("--", "-.", ":")):
            ax.plot(h["t"], h[k], style, lw=1.1, label=k)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tip w (m)")
    ax.set_title("(a) tip displacement, eta = 0.25")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax = axes[1]
    etas = [c["eta"] for c in data["cases"]]
    for k, mk in zip(ROUTES, ("o", "s", "^")):
        ax.plot(etas, [c["e2"][k] for c in data["cases"]], mk + "-", label=k)
    ax.set_xlabel("eta")
    ax.set_ylabel("e2")
    ax.set_title("(b) relative trajectory error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
