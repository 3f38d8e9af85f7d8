"""`pinflex verify rom`: the wake state space and its balanced truncation on the three-segment folding wing (Sec. 7.2).

The wing of Appendix E, built in code: three flat segments (chord 0.3 m, 0.6 m each) on their own
spars, meeting at two fold lines that share the lattice nodes. Outputs are generalized forces
(eq:selected_outputs): each segment's root wrench, its first two bending-mode forces, and the two
fold-joint torques. Checks: Hankel singular values, the error of the truncated model against the
a-priori bound on a frequency grid, exact preservation of ``D`` and ``D_bdot``, full against reduced
in time, the linear model against the nonlinear UVLM for a 0.1 deg pitch oscillation, Theodorsen's
function from the linear model of a two-dimensional strip, and the output-aware comparison:
balancing against panel pressures versus against the generalized forces, measured on the
joint-force error at equal order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import attachment as at
from .. import beam as bm
from .. import reduction as rd
from ..aero import lattice as la
from ..aero import statespace as ss
from ..aero import uvlm as uv
from ..planform import Planform, Spacing
from .aero import SECTION, AeroStudyOptions, rectangular_wing, theodorsen_plunge
from .gates import Check, Relation, gate_entries

__all__ = [
    "LIMITS",
    "bending_modes",
    "RomLimits",
    "RomStudyOptions",
    "folding_wing",
    "harmonic_response",
    "plot_rom_study",
    "run_rom_study",
]


def folding_wing(chord: float = 0.3, segment: float = 0.6, panels=(4, 6)) -> tuple[la.Lattice, list]:
    """The three-segment folding wing (flat reference), its lattice and the fold joints ``(name, point, axis, surfaces)``."""
    atts = []
    for k in range(3):
        pf = Planform(f"segment{k + 1}", y=(k * segment, (k + 1) * segment), chord=(chord, chord), x_ref=0.25,
                      origin=(0.0, k * segment, 0.0))  # fmt: skip
        atts.append(
            at.attach(pf, at.wing_beam(pf, SECTION, 4), panels=panels, spacing=(Spacing.UNIFORM, Spacing.COSINE))
        )
    joints = [
        ("fold1", (0.25 * chord, segment, 0.0), (1.0, 0.0, 0.0), (1, 2)),
        ("fold2", (0.25 * chord, 2 * segment, 0.0), (1.0, 0.0, 0.0), (2,)),
    ]
    return la.build_lattice(atts), joints


def bending_modes(beam: bm.BeamModel, m: int = 2) -> np.ndarray:
    """The first ``m`` mass-normalized bending modes of a clamped beam on all its nodes, root included,
    ``(6 n_nodes, m)`` (the study's surface motions)."""
    phi = rd.reduction_bases(beam, m, 1, rd.CondensedBasisKind.MODES).phi
    return np.concatenate([np.zeros((6, m)), phi])  # node 0 is the clamped root


def harmonic_response(lat, flight, dt: float, rows: int, W: np.ndarray, b: np.ndarray, omega: float) -> np.ndarray:
    """Steady harmonic output amplitude ``y`` of the linear wake model for ``b_n = b e^{i w n dt}``.

    Uses the shift structure of the frozen wake: in the harmonic steady state the wake rows are
    ``x_r = z^{-r} x_0`` (``z = e^{i w dt}``), so only the first row is unknown:
    ``(z I + K A_b^-1 A_w(z)) x_0 = K A_b^-1 b`` with ``A_w(z) = sum_r z^{-r} A_{w,r}``; then
    ``Gamma_b = A_b^-1 (b - A_w(z) x_0)``, ``Gamma_dot = beta(z) Gamma_b`` with the realization's
    backward difference ``beta = (3 - 4/z + 1/z^2) / (2 dt)``, and ``y = W pi``. It equals
    ``C (zI - A)^-1 B b + D b + D_bdot beta b`` of :func:`pinflex.aero.statespace.linearize`
    without forming the ``(rows + 2) T`` states.
    """
    import scipy.linalg as sla

    from ..aero.uvlm import bound_aic, lattice_geometry

    geom = lattice_geometry(lat)
    U = np.asarray(flight.velocity, dtype=float)
    T = lat.te_segment_nodes.shape[0]
    Aw = ss.frozen_wake_aic(lat, geom, U, dt, rows).reshape(lat.n_rings, rows, T)
    z = np.exp(1j * omega * dt)
    Awz = np.einsum("rkt,k->rt", Aw, z ** -np.arange(rows))
    lu = sla.lu_factor(bound_aic(lat, geom))
    K = np.zeros((T, lat.n_rings))
    K[np.arange(T), lat.te_rings] = 1.0
    x0 = np.linalg.solve(z * np.eye(T) + K @ sla.lu_solve(lu, Awz), K @ sla.lu_solve(lu, b.astype(complex)))
    gamma = sla.lu_solve(lu, b - Awz @ x0)
    beta = (3.0 - 4.0 / z + 1.0 / z**2) / (2.0 * dt)
    # the pressure operator of the realization, applied to the harmonic circulation
    pi = _pressure_operator(lat, flight, dt)(gamma, beta * gamma)
    return W @ pi


def _pressure_operator(lat, flight, dt):
    """``(Gamma, Gamma_dot) -> pi`` in the frozen-reference form of :func:`pinflex.aero.statespace.linearize`."""
    from ..aero.uvlm import lattice_geometry, solve_steady

    geom = lattice_geometry(lat)
    U = np.asarray(flight.velocity, dtype=float)
    steady = solve_steady(lat, flight)
    c0 = np.einsum("rai,ri->ra", geom.dual, ss.reference_u_bar(lat, geom, steady.gamma, U, dt) - geom.V_P)
    up, root, o = lat.upstream, lat.rootward, lat.options.ring_offset

    def apply(g, gd):
        gu = np.where(up >= 0, g[np.maximum(up, 0)], 0.0)
        gr = np.where(root >= 0, g[np.maximum(root, 0)], 0.0)
        gdu = np.where(up >= 0, gd[np.maximum(up, 0)], 0.0)
        return (1 - o) * gd + o * gdu + c0[:, 0] * (g - gu) / lat.panel_du + c0[:, 1] * (g - gr) / lat.panel_dv

    return apply


@dataclass(frozen=True)
class RomLimits:
    """Gates of the wake-ROM verification (the limits of ``tests/test_rom.py``).

    Attributes
    ----------
    hinf_error_rel : float
        Largest H-infinity error of the truncated model on the frequency grid, over the full model's peak gain.
    error_over_bound : float
        Largest ratio of that error to the a-priori balanced-truncation bound.
    reduced_fraction : float
        Largest reduced order as a fraction of the wake states.
    linear_vs_nonlinear : float
        Largest relative difference of the linear model and the nonlinear UVLM (0.1 deg pitch oscillation).
    theodorsen : float
        Largest ``|H / C_Theodorsen - 1|`` of the linear model's two-dimensional strip.
    output_aware_gain : float
        Smallest ratio of the joint-force errors of pressure and generalized-force balancing at equal order.
    """

    hinf_error_rel: float = 0.01
    error_over_bound: float = 1.0
    reduced_fraction: float = 0.10
    linear_vs_nonlinear: float = 0.005
    theodorsen: float = 0.03
    output_aware_gain: float = 1.0


LIMITS = RomLimits()
"""The gates :func:`run_rom_study` applies when its options name none."""


@dataclass(frozen=True)
class RomStudyOptions:
    """Sizes of the wake-ROM verification and its gates."""

    speed: float = 10.0
    wake_chords: float = 10.0
    target_error: float = 0.01
    max_fraction: float = 0.10
    n_frequencies: int = 160
    pitch_deg: float = 0.1
    pitch_k: float = 0.3
    pitch_periods: int = 3
    theodorsen_k: tuple = (0.1, 0.5, 1.0)
    limits: RomLimits | None = None
    """Gates of the study; ``None``: the module's :data:`LIMITS` at run time."""


def _hinf(Gf, Dbd, red, omega, p_rows=None):
    """Peak over the grid of the largest singular value of ``G_full - G_red`` (b channel) and the full model's peak.

    ``Gf`` is the full model's response on ``omega``; the full peak gain counts the input-rate channel
    ``[G(z), D_bdot]``.
    """
    rows = slice(None) if p_rows is None else p_rows
    G = Gf[:, rows]
    peak = max(np.linalg.norm(np.concatenate([g, Dbd[rows]], axis=1), 2) for g in G)
    if red is None:
        return 0.0, float(peak)
    Gr = ss.frequency_response(red, omega)[:, rows]
    return float(max(np.linalg.norm(a - b, 2) for a, b in zip(G, Gr))), float(peak)


def _theodorsen_linear(o: RomStudyOptions, say) -> list:
    """Theodorsen's function from the linear model of the two-dimensional strip (harmonic steady state), on
    the aerodynamic study's strip and steps (:class:`pinflex.verify.aero.AeroStudyOptions`)."""
    theo = []
    aero = AeroStudyOptions()  # the strip and its steps as the aerodynamic study's
    for k in o.theodorsen_k:
        V, c = 10.0, 1.0
        b_semi = c / 2
        wk = k * V / b_semi
        dtk = 2 * np.pi / wk / aero.theodorsen_steps_per_period
        nu, nv = aero.strip_panels
        strip = rectangular_wing(
            aero.strip_AR, nu, nv, c, (Spacing.HALF_COSINE, Spacing.UNIFORM), te_offset=0.25 * V * dtk / c
        )
        fl = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0)
        mid = [nv // 2 - 1, nv // 2]
        sel = np.isin(strip.ring_col, mid)
        width = np.diff(strip.surfaces[0].grid(0)[1][0])[mid].sum() * aero.strip_AR
        geom = uv.lattice_geometry(strip)
        Wm = np.zeros((1, strip.n_rings))
        Wm[0, sel] = fl.density * geom.n_P[sel, 2] * geom.dA[sel] / width
        z0 = 0.01 * b_semi
        # plunge z = z0 e^{iwt}: normal-wash b = n . X_dot = i w z0 at every operator site
        y = harmonic_response(
            strip,
            fl,
            dtk,
            int(np.ceil(aero.wake_length_chords * c / (V * dtk))),
            Wm,
            np.full(strip.n_rings, 1j * wk * z0),
            wk,
        )
        H = y[0] / (fl.density * V**2 * b_semi) / (z0 / b_semi)
        T = theodorsen_plunge(k)
        theo.append({"k": k, "rel_error": float(abs(H / T - 1.0)), "amplitude_ratio": float(abs(H) / abs(T)),
                     "phase_error_deg": float(np.rad2deg(np.angle(H / T)))})  # fmt: skip
        say(f"Theodorsen (linear model) k {k}: |H/T - 1| = {theo[-1]['rel_error']:.4f}")
    return theo


def run_rom_study(options: RomStudyOptions = RomStudyOptions(), progress=None) -> dict:
    """Run the study; returns the JSON dictionary.

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`RomLimits`).
    """
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    o = options
    lat, joints = folding_wing()
    chord = 0.3
    nu = lat.surfaces[0].panels[0][0]
    dt = chord / (nu * o.speed)
    rows = int(round(o.wake_chords * nu))
    flight = uv.FlightCondition(velocity=(o.speed, 0.0, 0.0), density=1.225)
    modes = {si: bending_modes(a.beam) for si, a in enumerate(lat.surfaces)}
    gf = ss.generalized_force_outputs(lat, flight, modes=modes, joints=joints)
    full = ss.linearize(lat, flight, dt, rows, gf)
    n_wake = full.order
    say(f"full model: {n_wake} wake states, {full.B.shape[1]} inputs, {full.C.shape[0]} generalized-force outputs")
    omega = np.concatenate([[0.0], np.geomspace(1e-3, np.pi, o.n_frequencies - 1)]) / dt
    # balanced truncation: the smallest order within the target, up to max_fraction of the states
    bal = ss.balance(full)
    hsv = bal.hsv
    Gf = ss.frequency_response(full, omega)
    _, peak = _hinf(Gf, full.D_bdot, None, omega)
    r_max = max(1, int(np.floor(o.max_fraction * n_wake)))
    chosen = None
    for r in range(2, r_max + 1, 2):
        red = bal.reduce(r)
        err, _ = _hinf(Gf, full.D_bdot, red, omega)
        if err / peak < o.target_error:
            chosen = (r, red, err)
            break
    if chosen is None:
        red = bal.reduce(r_max)
        chosen = (r_max, red, _hinf(Gf, full.D_bdot, red, omega)[0])
    r, red, err = chosen
    say(
        f"reduced order {r} ({100 * r / n_wake:.1f}% of the wake states): H-inf error {err / peak:.2e} of the peak gain, bound {red.error_bound() / peak:.2e}"
    )
    direct = bool(np.array_equal(red.D, full.D) and np.array_equal(red.D_bdot, full.D_bdot))
    # time domain: 0.1 deg pitch oscillation about the root quarter-chord line, nonlinear UVLM and both linear models
    w = o.pitch_k * 2 * o.speed / chord
    theta0 = np.deg2rad(o.pitch_deg)
    n_steps = int(round(o.pitch_periods * 2 * np.pi / w / dt))
    pivot = np.array([0.25 * chord, 0.0, 0.0])

    def pose(t):
        th, thd = theta0 * np.sin(w * t), theta0 * w * np.cos(w * t)
        c, s = np.cos(th), np.sin(th)
        B = np.eye(4)
        B[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        B[:3, 3] = pivot - B[:3, :3] @ pivot
        VB = np.zeros(6)
        VB[4] = thd
        VB[:3] = -np.cross(VB[3:], pivot)  # body twist of a rotation about the pivot (body frame = rotated root)
        return [uv.SurfaceState(B=B, V_B=VB) for _ in lat.surfaces]

    nl = uv.simulate_uvlm(lat, flight, pose, n_steps, uv.UVLMOptions(dt=dt, max_wake_rows=rows), keep_loads=True)
    b_ref = ss.normalwash(lat, flight)
    b = np.array([ss.normalwash(lat, flight, pose(t)) for t in nl.t]) - b_ref
    pi_nl = np.array([L.pi for L in nl.loads])
    y_nl = pi_nl @ gf.W.T
    y_lin = ss.simulate_linear(full, b)
    y_red = ss.simulate_linear(red, b)
    last = nl.t > nl.t[-1] - 2 * (2 * np.pi / w)
    lin_vs_nl = float(np.linalg.norm(y_lin[last] - y_nl[last]) / np.linalg.norm(y_nl[last]))
    red_vs_full = float(np.linalg.norm(y_red[last] - y_lin[last]) / np.linalg.norm(y_lin[last]))
    say(f"0.1 deg pitch oscillation: linear vs nonlinear {lin_vs_nl:.2e}, reduced vs full {red_vs_full:.2e}")
    theo = _theodorsen_linear(o, say)
    # output awareness: balance against panel pressures instead of generalized forces, same order
    pressure = ss.linearize(lat, flight, dt, rows, ss.panel_pressure_outputs(lat))
    r_cmp = max(2, r // 2)
    jrows = [i for i, nm in enumerate(gf.names) if nm.startswith("joint.")]
    red_gf = bal.reduce(r_cmp)
    red_p = ss.balanced_truncation(full, r_cmp, C=pressure.C)
    e_gf, jpeak = _hinf(Gf, full.D_bdot, red_gf, omega, jrows)
    e_p, _ = _hinf(Gf, full.D_bdot, red_p, omega, jrows)
    say(
        f"output awareness at order {r_cmp}: joint-force error {e_p / jpeak:.2e} (pressure balancing) vs {e_gf / jpeak:.2e} (generalized forces)"
    )
    hist = {"t": nl.t.tolist(), "names": list(gf.names), "joint_rows": jrows,
            "nonlinear": y_nl[:, jrows].tolist(), "linear": y_lin[:, jrows].tolist(), "reduced": y_red[:, jrows].tolist()}  # fmt: skip
    Gj = Gf[:, jrows[0]]
    Gr = ss.frequency_response(red, omega)[:, jrows[0]]
    bound = red.error_bound()
    data = {
        "order_full": n_wake,
        "order_reduced": r,
        "reduced_fraction": r / n_wake,
        "hsv": hsv.tolist(),
        "hinf_error_rel": err / peak,
        "bound_rel": bound / peak,
        "direct_preserved": direct,
        "linear_vs_nonlinear_rel": lin_vs_nl,
        "reduced_vs_full_time_rel": red_vs_full,
        "theodorsen": theo,
        "theodorsen_max_rel": max(t["rel_error"] for t in theo),
        "output_aware_gain": e_p / e_gf,
        "output_aware": {
            "order": r_cmp,
            "joint_error_pressure_balanced": e_p / jpeak,
            "joint_error_gf_balanced": e_gf / jpeak,
        },
        "outputs": list(gf.names),
        "linearization_point": full.point,
        "dt": dt,
        "wake_rows": rows,
        "frequency_grid_rad_s": [float(omega[1]), float(omega[-1])],
        "histories": hist,
        "frequency_response_joint": {
            "omega": omega.tolist(),
            "full": np.abs(Gj).max(axis=1).tolist(),
            "reduced": np.abs(Gr).max(axis=1).tolist(),
        },
        "wall_s": time.perf_counter() - t0,
    }
    data.update(gate_entries(_checks(data, LIMITS if o.limits is None else o.limits)))
    return data


def _checks(data: dict, lim: RomLimits) -> list[Check]:
    """The study's gates from its JSON dictionary."""
    return [
        Check(
            "hinf_error_rel",
            data["hinf_error_rel"],
            lim.hinf_error_rel,
            what="H-infinity error of the truncated model on the grid over the full model's peak gain",
        ),
        Check(
            "hinf_error_over_bound",
            data["hinf_error_rel"] / data["bound_rel"] if data["bound_rel"] > 0 else float("nan"),
            lim.error_over_bound,
            what="that error over the a-priori balanced-truncation bound",
        ),
        Check(
            "reduced_fraction",
            data["reduced_fraction"],
            lim.reduced_fraction,
            what="reduced order over the wake states",
        ),
        Check.holds(
            "direct_preserved",
            data["direct_preserved"],
            what="D and D_bdot of the reduced model equal the full model's",
        ),
        Check(
            "linear_vs_nonlinear_rel",
            data["linear_vs_nonlinear_rel"],
            lim.linear_vs_nonlinear,
            what="linear model against the nonlinear UVLM, 0.1 deg pitch oscillation (generalized-force outputs)",
        ),
        Check(
            "theodorsen_max_rel",
            data["theodorsen_max_rel"],
            lim.theodorsen,
            what="max |H / C(k) - 1| of the linear model's strip against Theodorsen, k = 0.1, 0.5, 1",
        ),
        Check(
            "output_aware_gain",
            data["output_aware_gain"],
            lim.output_aware_gain,
            Relation.AT_LEAST,
            what="joint-force error of pressure balancing over generalized-force balancing at equal order",
        ),
    ]


def plot_rom_study(data: dict, path: str) -> None:
    """Hankel singular values, joint frequency response full vs reduced, pitch-oscillation joint torques."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    hsv = np.array(data["hsv"])
    ax[0].semilogy(hsv / hsv[0], ".")
    ax[0].axvline(data["order_reduced"], color="k", lw=0.6)
    ax[0].set_title("Hankel singular values (normalized)")
    f = data["frequency_response_joint"]
    ax[1].loglog(f["omega"][1:], f["full"][1:], label="full")
    ax[1].loglog(f["omega"][1:], f["reduced"][1:], "--", label=f"reduced (r = {data['order_reduced']})")
    ax[1].set_xlabel("omega (rad/s)")
    ax[1].set_title("fold-1 torque per unit normal-wash (max over inputs)")
    ax[1].legend(fontsize=8)
    h = data["histories"]
    t = np.array(h["t"])
    ax[2].plot(t, np.array(h["nonlinear"])[:, 0], "k-", label="nonlinear UVLM")
    ax[2].plot(t, np.array(h["linear"])[:, 0], "--", label="linear")
    ax[2].plot(t, np.array(h["reduced"])[:, 0], ":", label="reduced")
    ax[2].set_xlabel("t (s)")
    ax[2].set_title("fold-1 torque, 0.1 deg pitch oscillation")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
