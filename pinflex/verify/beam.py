"""`pinflex verify beam`: the full-order beam against closed forms and published data.

Studies: the inextensible elastica under a dead tip load (shooting reference); the end moment
that rolls a cantilever into a circle; the Bathe-Bolourchi 45-degree bend; the linear
frequencies of the paper's Table 1 cantilever against Euler-Bernoulli; energy conservation of
free vibration; mesh and time-step convergence of the Table 1 forced response; the rigid limit
of the component mass against ``pin.Inertia``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import beam
from .gates import Check, Relation, gate_entries, worst

__all__ = [
    "LIMITS",
    "BeamLimits",
    "BeamStudyOptions",
    "elastica_reference",
    "plot_beam_study",
    "run_beam_study",
    "table1_load",
    "table1_section",
]

F_REF = 113.4
"""Reference force of the paper's Table 1 (N)."""
F1_LOAD_LAW = 4.935
"""First bending frequency used in the Table 1 load law (Hz), fixed for every model."""
EULER_BERNOULLI_HZ = (4.935, 30.93, 86.60)
BEND45_LITERATURE = {"radial": 13.72, "tangential": 23.65, "out_of_plane": 53.58}
BEND45_BATHE_8 = {"radial": 13.4, "tangential": 23.5, "out_of_plane": 53.4}
PAPER_15_ELEMENT_HZ = (4.939, 31.108, 87.813)


@dataclass(frozen=True)
class BeamLimits:
    """Gates of the beam campaign (the limits of ``tests/test_beam.py`` unless noted).

    Attributes
    ----------
    elastica : float
        Largest relative error of the tip ``w/L`` and ``u/L`` against the shooting reference
        (the 32-element limit; the study's mesh is finer).
    end_moment_circle : float
        Largest distance of the tip from the root when the end moment closes the circle (m).
    bend45 : float
        Largest relative difference of the 45-degree bend's tip displacements from the
        literature values: the spread of the published solutions (Bathe-Bolourchi's 8-element
        values lie up to 2.3 % from them).
    frequencies_15_hz : float
        Largest difference of the 15-element thickness frequencies from the paper's (Hz).
    frequencies_euler_bernoulli : float
        Largest relative difference of the converged frequencies from Euler-Bernoulli.
    energy : float
        Largest relative deviation of the total energy in free vibration (drift and maximum).
    mesh_order : float
        Smallest observed order of the Table 1 response between successive meshes (the
        constant-strain elements converge as ``O(h^2)``).
    rigid_limit : float
        Largest relative difference of the rigid-limit mass from ``pin.Inertia``.
    """

    elastica: float = 5e-4
    end_moment_circle: float = 1e-9
    bend45: float = 0.02
    frequencies_15_hz: float = 1.5e-3
    frequencies_euler_bernoulli: float = 2e-3
    energy: float = 1e-8
    mesh_order: float = 1.5
    rigid_limit: float = 1e-12


LIMITS = BeamLimits()
"""The gates :func:`run_beam_study` applies when its options name none."""


@dataclass(frozen=True)
class BeamStudyOptions:
    """Sizes of the beam campaign.

    Attributes
    ----------
    elastica_elements, bend45_elements, converged_frequency_elements : int
        Meshes of the converged static and modal results.
    drift_periods : float
        Free-vibration length in first-mode periods for the energy drift.
    dt : float
        Time step of the dynamic studies (s); the time-step check also runs ``dt / 2``.
    t_end : float
        Length of the Table 1 record (s).
    mesh_elements : tuple of int
        Meshes of the dynamic convergence study.
    limits : BeamLimits or None
        Gates of the campaign; ``None``: the module's :data:`LIMITS` at run time.
    """

    elastica_elements: int = 64
    bend45_elements: int = 64
    converged_frequency_elements: int = 80
    drift_periods: float = 10.0
    dt: float = 1e-3
    t_end: float = 2.5
    mesh_elements: tuple[int, ...] = (15, 30, 60)
    limits: BeamLimits | None = None


def table1_section() -> beam.Section:
    """The aluminium strip of the paper's Table 1 (b = 0.03 m, h = 0.006 m, E = 70 GPa, nu = 0.33)."""
    b, h = 0.03, 0.006
    a, c = b / 2, h / 2
    J = a * c**3 * (16 / 3 - 3.36 * c / a * (1 - c**4 / (12 * a**4)))  # Roark, thin rectangle
    return beam.Section.from_properties(
        E=70e9, nu=0.33, A=b * h, Iy=b * h**3 / 12, Iz=h * b**3 / 12, J=J, rho=2700.0, ky=5 / 6, kz=5 / 6
    )


def elastica_reference(k: float) -> tuple[float, float]:
    """Tip ``(w/L, u/L)`` of the inextensible elastica under a dead tip load ``k = P L^2 / EI``.

    ``theta'' = -k cos(theta)``, ``theta(0) = 0``, ``theta'(1) = 0``, solved by shooting on
    ``theta'(0)`` with adaptive Runge-Kutta at ``rtol = 1e-12``.
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    def shoot(c):
        return solve_ivp(
            lambda s, y: [y[1], -k * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])],
            (0, 1),
            [0, c, 0, 0],
            rtol=1e-12,
            atol=1e-13,
        )

    c = brentq(lambda c: shoot(c).y[1, -1], 0.0, k, xtol=1e-14)
    y = shoot(c).y[:, -1]
    return float(y[3]), float(1.0 - y[2])


def _thickness_modes(modes: beam.Modes, count: int = 3) -> list[float]:
    """Frequencies of the modes that bend in the thickness direction (z), lowest first."""
    out = [f for f, s in zip(modes.frequencies_hz, modes.shapes) if np.abs(s[:, 2]).max() > np.abs(s[:, 1]).max()]
    return [float(f) for f in out[:count]]


def table1_load(F0: float, elements: int):
    """The Table 1 dead tip load history along the thickness direction."""

    def history(t: float):
        f = F0 * np.sin(2 * np.pi * 0.7 * F1_LOAD_LAW * t) * min(t / (2.0 / F1_LOAD_LAW), 1.0)
        return [beam.NodalLoad(elements, force=(0.0, 0.0, f))]

    return history


def _rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def run_beam_study(options: BeamStudyOptions = BeamStudyOptions(), progress=None) -> dict:
    """Run every study; returns the JSON dictionary of the contract (see the issue).

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`BeamLimits`).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    o = options
    out: dict = {}
    stiff_shear = np.diag([1e7, 1e7, 1e7, 1.0, 1.0, 1.0])  # EI = GJ = 1, axial and shear 1e7 x stiffer

    say("elastica")
    rows = []
    n = o.elastica_elements
    for k in (1.0, 2.0, 5.0, 10.0):
        w_ref, u_ref = elastica_reference(k)
        m = beam.straight_beam("elastica", 1.0, n, beam.Section(stiff_shear))
        r = beam.solve_static(m, [beam.NodalLoad(n, force=(0.0, k, 0.0))], beam.StaticOptions(initial_steps=4))
        tip = r.poses[-1, :3, 3]
        w, u = float(tip[1]), float(1.0 - tip[0])
        rows.append(
            {
                "k": k,
                "w_over_L": w,
                "u_over_L": u,
                "w_ref": w_ref,
                "u_ref": u_ref,
                "elements": n,
                "w_rel_error": abs(w - w_ref) / w_ref,
                "u_rel_error": abs(u - u_ref) / u_ref,
            }
        )
    out["elastica"] = rows

    say("end moment")
    m = beam.straight_beam("circle", 1.0, 8, beam.Section(stiff_shear))
    r = beam.solve_static(m, [beam.NodalLoad(8, moment=(0.0, 0.0, 2 * np.pi))], beam.StaticOptions(initial_steps=8))
    out["end_moment_circle_error"] = float(np.linalg.norm(r.poses[-1, :3, 3]))
    out["end_moment_circle_elements"] = 8

    say("45-degree bend")
    sec45 = beam.Section(np.diag([1e7, 4.1667e6, 4.1667e6, 8.333e5, 1e7 / 12, 1e7 / 12]))

    def bend(n):
        m = beam.arc_beam("bend45", 100.0, np.pi / 4, n, sec45)
        r = beam.solve_static(m, [beam.NodalLoad(n, force=(0.0, 0.0, 600.0))], beam.StaticOptions(initial_steps=4))
        dx, dy, dz = r.poses[-1, :3, 3] - m.reference_poses[-1, :3, 3]
        # root frame: tangent x at the root, centre of the arc on +y, load along z
        return {
            "radial": float(abs(dy)),
            "tangential": float(abs(dx)),
            "out_of_plane": float(abs(dz)),
            "elements": n,
            "displacement_xyz": [float(dx), float(dy), float(dz)],
        }

    out["bend45"] = bend(o.bend45_elements)
    out["bend45"]["rel_error_vs_literature"] = {k: abs(out["bend45"][k] - v) / v for k, v in BEND45_LITERATURE.items()}
    out["bend45_literature"] = BEND45_LITERATURE
    out["bend45_8"] = bend(8)
    out["bend45_8_bathe_bolourchi"] = BEND45_BATHE_8

    say("frequencies")
    sec = table1_section()
    f15 = _thickness_modes(beam.linear_modes(beam.straight_beam("table1", 1.0, 15, sec), n_modes=10))
    fc = _thickness_modes(
        beam.linear_modes(beam.straight_beam("table1", 1.0, o.converged_frequency_elements, sec), n_modes=10)
    )
    out["frequencies_hz"] = {"15": f15, "converged": fc, "converged_elements": o.converged_frequency_elements}
    out["frequencies_reference_hz"] = {
        "euler_bernoulli": list(EULER_BERNOULLI_HZ),
        "paper_15_elements": list(PAPER_15_ELEMENT_HZ),
    }
    out["frequencies_rel_error_vs_euler_bernoulli"] = [abs(a - b) / b for a, b in zip(fc, EULER_BERNOULLI_HZ)]

    say("energy drift")
    m15 = beam.straight_beam("table1", 1.0, 15, sec)
    F = 0.3 * 3 * sec.stiffness[4, 4]  # about 0.3 L of tip deflection
    for _ in range(20):  # secant on the load for a 0.3 L static tip deflection
        w = beam.solve_static(
            m15, [beam.NodalLoad(15, force=(0.0, 0.0, F))], beam.StaticOptions(initial_steps=2)
        ).poses[-1, 2, 3]
        if abs(w - 0.3) < 1e-6:
            break
        F *= 0.3 / w
    P0 = beam.solve_static(m15, [beam.NodalLoad(15, force=(0.0, 0.0, F))], beam.StaticOptions(initial_steps=2)).poses
    T1 = 1.0 / f15[0]
    free = beam.simulate_dynamics(
        m15, lambda t: [], beam.DynamicOptions(dt=o.dt, t_end=o.drift_periods * T1), initial_poses=P0
    )
    E = free.kinetic + free.strain
    out["energy_drift"] = float(abs(E[-1] - E[0]) / E[0])
    out["energy_max_deviation"] = float(np.abs(E - E[0]).max() / E[0])
    out["energy_drift_setup"] = {
        "elements": 15,
        "dt": o.dt,
        "periods": o.drift_periods,
        "tip_deflection_over_L": float(P0[-1, 2, 3]),
    }

    say("mesh convergence")
    F0 = 0.25 * F_REF
    histories = {}
    grid = None
    for n in o.mesh_elements:
        m = beam.straight_beam("table1", 1.0, n, sec)
        res = beam.simulate_dynamics(m, table1_load(F0, n), beam.DynamicOptions(dt=o.dt, t_end=o.t_end))
        histories[n] = res.poses[:, -1, 2, 3]
        grid = res.t
        say(f"  {n} elements done")
    mid = o.mesh_elements[len(o.mesh_elements) // 2]
    m = beam.straight_beam("table1", 1.0, mid, sec)
    fine = beam.simulate_dynamics(
        m, table1_load(F0, mid), beam.DynamicOptions(dt=o.dt / 2, t_end=o.t_end, record_every=2)
    )
    e = o.mesh_elements
    out["mesh_convergence"] = {
        f"{e[i]}_vs_{e[i + 1]}": _rel_l2(histories[e[i]], histories[e[i + 1]]) for i in range(len(e) - 1)
    }
    out["mesh_convergence"][f"dt_{o.dt:g}_vs_{o.dt / 2:g}_at_{mid}"] = _rel_l2(histories[mid], fine.poses[:, -1, 2, 3])
    out["mesh_convergence_setup"] = {"eta": 0.25, "F0": F0, "f1_load_law_hz": F1_LOAD_LAW, "t_end": o.t_end, "dt": o.dt}
    out["_histories"] = {"t": grid, **{str(n): histories[n] for n in o.mesh_elements}}

    say("rigid limit")
    import pinocchio as pin

    K6 = sec.stiffness * 1e6
    stiff = beam.straight_beam("rigid", 1.0, 15, beam.Section(K6, sec.mass))
    rho, A, L = 2700.0, 0.03 * 0.006, 1.0
    mass = rho * A * L
    I_com = np.diag([sec.mass[4, 4] + sec.mass[5, 5], mass * (L**2 + 0.006**2) / 12, mass * (L**2 + 0.03**2) / 12])
    I_com[0, 0] *= L
    ref = pin.Inertia(mass, np.array([L / 2, 0.0, 0.0]), I_com).matrix()
    Mr = beam.rigid_body_mass(stiff)
    out["rigid_limit_rel_error"] = float(np.abs(Mr - ref).max() / np.abs(ref).max())
    out["wall_s"] = time.perf_counter() - t0
    out.update(gate_entries(_checks(out, o, LIMITS if o.limits is None else o.limits)))
    return out


def _checks(out: dict, o: BeamStudyOptions, lim: BeamLimits) -> list[Check]:
    """The campaign's gates from its results."""
    e = o.mesh_elements
    diffs = [out["mesh_convergence"][f"{e[i]}_vs_{e[i + 1]}"] for i in range(len(e) - 1)]
    # observed order between successive meshes: log(d_i / d_(i+1)) / log(n_(i+1) / n_i) of the differences
    orders = [
        float(np.log(diffs[i] / diffs[i + 1]) / np.log(e[i + 1] / e[i])) if diffs[i] > 0 and diffs[i + 1] > 0 else None
        for i in range(len(diffs) - 1)
    ]
    fr = out["frequencies_hz"]
    checks = [
        Check(
            "elastica_max_rel_error",
            worst(max(r["w_rel_error"], r["u_rel_error"]) for r in out["elastica"]),
            lim.elastica,
            what="tip w/L and u/L under a dead tip load against the shooting elastica, k = 1, 2, 5, 10",
        ),
        Check(
            "end_moment_circle_error",
            out["end_moment_circle_error"],
            lim.end_moment_circle,
            what="tip distance from the root when the end moment 2 pi EI / L rolls the beam into a circle (m)",
        ),
        Check(
            "bend45_max_rel_error_vs_literature",
            worst(out["bend45"]["rel_error_vs_literature"].values()),
            lim.bend45,
            what="Bathe-Bolourchi 45-degree bend: tip displacements against the literature values",
        ),
        Check(
            "frequencies_15_max_abs_error_hz",
            worst(abs(a - b) for a, b in zip(fr["15"], PAPER_15_ELEMENT_HZ))
            if len(fr["15"]) == len(PAPER_15_ELEMENT_HZ)
            else float("nan"),
            lim.frequencies_15_hz,
            what="first three thickness frequencies of the 15-element Table 1 beam against the paper (Hz)",
        ),
        Check(
            "frequencies_converged_max_rel_error_vs_euler_bernoulli",
            worst(out["frequencies_rel_error_vs_euler_bernoulli"]),
            lim.frequencies_euler_bernoulli,
            what="converged thickness frequencies against Euler-Bernoulli",
        ),
        Check(
            "energy_drift",
            out["energy_drift"],
            lim.energy,
            what="relative change of the total energy over the free vibration",
        ),
        Check(
            "energy_max_deviation",
            out["energy_max_deviation"],
            lim.energy,
            what="largest relative deviation of the total energy during the free vibration",
        ),
        Check(
            "rigid_limit_rel_error",
            out["rigid_limit_rel_error"],
            lim.rigid_limit,
            what="rigid-limit mass of the stiffened beam against pin.Inertia",
        ),
    ]
    if orders:  # two mesh differences at least
        checks.append(
            Check(
                "mesh_convergence_min_order",
                worst(orders, Relation.AT_LEAST),
                lim.mesh_order,
                Relation.AT_LEAST,
                what="observed order of the Table 1 tip history between successive meshes (2 expected)",
            )
        )
    return checks


def plot_beam_study(data: dict, path: str) -> None:
    """Elastica tips against the reference and the Table 1 tip histories for each mesh."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    k = [r["k"] for r in data["elastica"]]
    ax.plot(k, [r["w_ref"] for r in data["elastica"]], "k-", label="elastica w/L (reference)")
    ax.plot(k, [r["u_ref"] for r in data["elastica"]], "k--", label="elastica u/L (reference)")
    ax.plot(k, [r["w_over_L"] for r in data["elastica"]], "o", label="pinflex w/L")
    ax.plot(k, [r["u_over_L"] for r in data["elastica"]], "s", label="pinflex u/L")
    ax.set_xlabel("k = P L^2 / EI")
    ax.set_title(f"cantilever under a dead tip load ({data['elastica'][0]['elements']} elements)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax = axes[1]
    hist = data["_histories"]
    for key, w in hist.items():
        if key != "t":
            ax.plot(hist["t"], w, lw=1.0, label=f"{key} elements")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tip w (m)")
    ax.set_title("Table 1 load history, eta = 0.25")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
