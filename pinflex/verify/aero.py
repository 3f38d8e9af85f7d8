"""`pinflex verify aero`: the vortex lattice against lifting-surface theory, Wagner, Theodorsen, Küssner and Sears
(paper Sec. 6).

* steady: flat rectangular wings (AR 4, 8, 16; alpha 2 and 5 deg) on a sequence of panelings, the
  lift slope against linear lifting-surface theory computed here independently of the lattice
  (:func:`lifting_surface_reference`: a planar horseshoe-vortex lattice written with its own
  closed-form Biot-Savart terms, Richardson-extrapolated in both panel counts);
* Wagner: the impulsive start of a flat plate of aspect ratio 200 (uniform spanwise panels five
  chords wide: its mid-span section is two-dimensional to a few parts in a thousand), the mid-span
  section lift over its steady value against Jones' approximation of Wagner's function;
* Theodorsen: harmonic plunge of the same plate at reduced frequencies 0.1, 0.5, 1.0, the first
  harmonic of the mid-span section lift against Theodorsen's function (apparent mass included);
* Küssner: the plate in a sharp-edged gust (uniform panels, the front passing one collocation point a
  step), the mid-span section lift over its steady value at the gust's incidence against Küssner's
  function (:func:`kussner_function`, synthesized from Sears' function);
* Sears: the plate in sinusoidal gusts at reduced frequencies 0.1, 0.5, 1.0, the first harmonic of the
  mid-span section lift, referred to the gust at mid-chord, against Sears' function;
* the moving-surface Bernoulli pressure against the Katz-Plotkin panel form on a rigid planar
  wing (equal on an orthogonal grid) and on a curved deforming wing (the metric terms);
* the power identity: generalized-force power of the pulled-back panel forces against the
  pressure power ``sum f . X_dot`` (eq:aero_power_identity).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import attachment as at
from .. import beam as bm
from ..aero import gust as gu
from ..aero import lattice as la
from ..aero import uvlm as uv
from ..planform import Planform, Spacing
from .gates import Check, gate_entries, worst

__all__ = [
    "LIMITS",
    "AeroLimits",
    "AeroStudyOptions",
    "jones_wagner",
    "kussner_function",
    "lifting_surface_reference",
    "plot_aero_study",
    "rectangular_wing",
    "run_aero_study",
    "sears_function",
    "theodorsen_plunge",
]

SECTION = bm.Section.from_properties(E=70e9, G=26e9, A=2e-3, Iy=4e-7, Iz=6e-6, J=1e-6, rho=2700.0)


def rectangular_wing(
    AR: float, nu: int, nv: int, chord: float = 1.0, spacing=(Spacing.UNIFORM, Spacing.COSINE), te_offset=None
):
    """Flat rectangular wing spanning ``y in [-b/2, b/2]`` (one patch) on a rigid spar, as a lattice.

    ``te_offset`` (chords) places the trailing-edge rings' rear segment (see :class:`LatticeOptions`).
    """
    b = AR * chord
    pf = Planform(f"rect_AR{AR:g}", y=(-b / 2, b / 2), chord=(chord, chord), x_ref=0.25)
    att = at.attach(pf, at.wing_beam(pf, SECTION, 2), panels=(nu, nv), spacing=spacing)
    return la.build_lattice(att, la.LatticeOptions(te_offset=te_offset))


# --------------------------------------------------------------------------------------------
# independent references
# --------------------------------------------------------------------------------------------


def _horseshoe_slope(AR: float, M: int, N: int) -> float:
    """Linear-theory lift slope of a flat rectangular wing by a planar horseshoe lattice (half span, symmetry).

    Bound vortices on the panels' quarter chords, trailing legs to downstream infinity in the wing
    plane, control points at three quarters and mid-span, uniform panels; ``w = -U alpha``.
    """
    b, c = AR, 1.0
    y = np.linspace(0.0, b / 2, N + 1)
    x = np.linspace(0.0, c, M + 1)
    xb = x[:-1] + 0.25 * np.diff(x)
    xc = x[:-1] + 0.75 * np.diff(x)
    Yc = 0.5 * (y[:-1] + y[1:])
    XC, YC = np.meshgrid(xc, Yc, indexing="ij")
    XB, YA = np.meshgrid(xb, y[:-1], indexing="ij")
    _, YB = np.meshgrid(xb, y[1:], indexing="ij")
    P = np.stack([XC.ravel(), YC.ravel()], 1)  # control points (z = 0)
    A = np.stack([XB.ravel(), YA.ravel()], 1)
    B = np.stack([XB.ravel(), YB.ravel()], 1)

    def w_horseshoe(P, A, B):
        """Normal velocity (z) at in-plane points P of unit horseshoes: leg from +x infinity to A, bound A -> B (+y), leg B to +x infinity."""
        px, py = P[:, None, 0], P[:, None, 1]
        ax, ay, by = A[None, :, 0], A[None, :, 1], B[None, :, 1]
        dx = px - ax
        ra, rb = np.hypot(dx, py - ay), np.hypot(dx, py - by)
        w_bound = -((py - ay) / ra - (py - by) / rb) / (4 * np.pi * dx)  # (cos t1 - cos t2) / (4 pi h), downwash behind
        w_leg_a = -(1.0 + dx / ra) / (4 * np.pi * (py - ay))
        w_leg_b = (1.0 + dx / rb) / (4 * np.pi * (py - by))
        return w_bound + w_leg_a + w_leg_b

    # the right half and its mirror image (bound -B' -> -A' keeps the bound vortex along +y)
    W = w_horseshoe(P, A, B) + w_horseshoe(P, B * np.array([1.0, -1.0]), A * np.array([1.0, -1.0]))
    gamma = np.linalg.solve(W, -np.ones(len(P)))  # w = -U alpha with U alpha = 1
    dy = np.tile(np.diff(y), M)
    return float(4.0 * np.sum(gamma * dy) / (b * c))  # CL / alpha = 2 rho U sum(Gamma dy) 2 / (q b c)


def lifting_surface_reference(AR: float, M: tuple = (4, 8), N: tuple = (32, 64, 128)) -> dict:
    """Lift slope of linear lifting-surface theory for a flat rectangular wing, with its extrapolation.

    ``CL_alpha(M, N) = CL_alpha + a / N + b / M^2`` (the spanwise error of uniform horseshoe lattices
    is first order, the chordwise one second order): Richardson in ``N`` at each ``M``, then in ``M``.
    The two spanwise extrapolations from three ``N`` give the uncertainty.
    """
    table = {m: [_horseshoe_slope(AR, m, n) for n in N] for m in M}
    ext_N = {m: 2 * v[-1] - v[-2] for m, v in table.items()}
    ext_N_prev = {m: 2 * v[-2] - v[-3] for m, v in table.items()}
    m1, m2 = M[-2], M[-1]
    r = (m2 / m1) ** 2
    value = (r * ext_N[m2] - ext_N[m1]) / (r - 1)
    value_prev = (r * ext_N_prev[m2] - ext_N_prev[m1]) / (r - 1)
    return {
        "CL_alpha": float(value),
        "uncertainty": float(abs(value - value_prev)),
        "table": {str(m): v for m, v in table.items()},
        "M": list(M),
        "N_half_span": list(N),
    }


def jones_wagner(s) -> np.ndarray:
    """Jones' approximation of Wagner's function, ``1 - 0.165 e^{-0.0455 s} - 0.335 e^{-0.3 s}`` (s in semichords)."""
    s = np.asarray(s, dtype=float)
    return 1.0 - 0.165 * np.exp(-0.0455 * s) - 0.335 * np.exp(-0.3 * s)


def theodorsen_plunge(k: float) -> complex:
    """Section lift coefficient per unit plunge amplitude over the semichord, ``CL / (z0 / b)``.

    Plunge ``z = z0 e^{i omega t}`` positive up, ``k = omega b / U``, ``CL = L / (rho U^2 b)``:
    ``CL / (z0 / b) = pi k^2 - 2 pi i k C(k)`` (apparent mass and circulatory lift), with
    ``C(k) = H1^(2)(k) / (H1^(2)(k) + i H0^(2)(k))``.
    """
    from scipy.special import hankel2

    C = hankel2(1, k) / (hankel2(1, k) + 1j * hankel2(0, k))
    return complex(np.pi * k**2 - 2j * np.pi * k * C)


def sears_function(k) -> np.ndarray:
    """Sears' function ``S(k) = (J0(k) - i J1(k)) C(k) + i J1(k)``, the thin aerofoil's lift in a sinusoidal
    gust referred to the gust at mid-chord: ``L = 2 pi rho U b w0 S(k) e^{i omega t}`` for the upwash
    ``w0 e^{i omega (t - x / U)}`` with ``x`` from mid-chord, ``k = omega b / U`` (``k > 0``; ``S -> 1`` as
    ``k -> 0``)."""
    from scipy.special import hankel2, j0, j1

    k = np.asarray(k, dtype=float)
    C = hankel2(1, k) / (hankel2(1, k) + 1j * hankel2(0, k))
    return (j0(k) - 1j * j1(k)) * C + 1j * j1(k)


def kussner_function(s) -> np.ndarray:
    """Küssner's function ``psi(s)``: the thin aerofoil's lift after a sharp-edged gust's front passed its
    leading edge ``s`` semichords ago, over the steady lift at the gust's incidence.

    Computed here, not approximated: the step response of the causal transfer function ``S(k) e^{-ik}``
    (Sears' function referred to the leading edge), ``psi(s) = (2 / pi) int_0^inf Re[S(k) e^{-ik}] sin(ks) / k dk``
    (the same synthesis from Theodorsen's ``C(k)`` gives Wagner's function within 0.006 of Jones'
    approximation, ``tests/test_aero.py``); Sears and Sparks' exponential fit is within 0.015 of it for
    ``s >= 0.25``, Jones' ``1 - 0.5 e^{-0.13 s} - 0.5 e^{-s}`` within 0.04 for ``s >= 1`` (0.09 at 0.25).
    """
    from scipy import integrate

    def re(k):
        k = max(k, 1e-14)
        return float(np.real(sears_function(k) * np.exp(-1j * k))) / k

    out = []
    for si in np.atleast_1d(np.asarray(s, dtype=float)):
        if si <= 0:
            out.append(0.0)
            continue
        head = integrate.quad(lambda k: re(k) * np.sin(k * si), 0.0, 60.0, limit=2000)[0]
        tail = integrate.quad(re, 60.0, np.inf, weight="sin", wvar=si, limlst=200)[0]
        out.append(2.0 / np.pi * (head + tail))
    return np.array(out)


# --------------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AeroLimits:
    """Gates of the aerodynamic verification (the limits of ``tests/test_aero.py``).

    Attributes
    ----------
    steady_rel_error : float
        Largest ``|CL_alpha / CL_alpha_ref - 1|`` of the finest paneling against lifting-surface theory.
    steady_paneling_change : float
        Largest relative change of ``CL`` between the two finest panelings.
    wagner : float
        Largest ``|CL / CL_ss - phi(s)|`` for ``s >= 2`` against Jones' approximation of Wagner's function.
    theodorsen_amplitude : float
        Largest ``|amplitude ratio - 1|`` of the harmonic-plunge lift against Theodorsen's function.
    theodorsen_phase_deg : float
        Largest ``|phase error|`` against Theodorsen's function (deg).
    kussner : float
        Largest ``|CL / CL_ss - psi(s)|`` for ``s >= 2`` against Küssner's function (sharp-edged gust).
    sears_amplitude : float
        Largest ``|amplitude ratio - 1|`` of the sinusoidal-gust lift against Sears' function.
    sears_phase_deg : float
        Largest ``|phase error|`` against Sears' function (deg).
    bernoulli_vs_kp_rigid : float
        Largest relative difference of the Bernoulli and Katz-Plotkin pressures on the rigid planar wing.
    power_identity : float
        Relative mismatch of the generalized-force and pressure powers (eq:aero_power_identity).
    """

    steady_rel_error: float = 0.01
    steady_paneling_change: float = 2e-3
    wagner: float = 0.02
    theodorsen_amplitude: float = 0.03
    theodorsen_phase_deg: float = 3.0
    kussner: float = 0.02
    sears_amplitude: float = 0.03
    sears_phase_deg: float = 3.0
    bernoulli_vs_kp_rigid: float = 1e-8
    power_identity: float = 1e-10


LIMITS = AeroLimits()
"""The gates :func:`run_aero_study` applies when its options name none."""


@dataclass(frozen=True)
class AeroStudyOptions:
    """Sizes of the aerodynamic verification and its gates."""

    steady_panels: tuple = ((4, 16), (8, 32), (16, 64))
    strip_AR: float = 200.0
    """Aspect ratio of the plate whose mid-span section stands in for the two-dimensional strip."""
    strip_panels: tuple = (24, 40)
    """Chordwise (half-cosine, clustered at the trailing edge) and spanwise (uniform) panels of the strip.

    The wake is shed as in Katz and Plotkin (:data:`pinflex.aero.uvlm.SHED_LEAD` = 0); with the shed
    vorticity moved half a step further, to its mean shedding time, the lattice is of second order in
    ``dt`` at fixed panels but the plunge amplitude at ``k = 1`` converges to several per cent above
    Theodorsen's (1.065, 1.113, 1.130 at 80, 160, 320 steps a period on 24 panels)."""
    wagner_s_end: float = 20.0
    """Semichords travelled in the impulsive start and after the sharp-edged gust's front."""
    theodorsen_k: tuple = (0.1, 0.5, 1.0)
    theodorsen_steps_per_period: int = 80
    theodorsen_cycles: int = 3
    gust_strip_panels: tuple = (48, 8)
    """Chordwise and spanwise panels (both uniform) of the strip in the sharp-edged gust, run at ``U dt`` equal
    to the chordwise panel: the front then passes one collocation point a step. On the half-cosine strip the
    front crosses the large leading-edge panels over several steps and the lift jumps each time it passes a
    collocation point (the ratio swings by 0.5 for ``s < 1.2`` and is 0.049 off Küssner's at ``s = 2``). The
    error is largest at ``s = 2``, where the front leaves the trailing edge, and falls with the panel (24 and 48
    panels: 0.023, 0.014)."""
    sears_k: tuple = (0.1, 0.5, 1.0)
    """Reduced frequencies of the sinusoidal gusts (steps a period and cycles as for Theodorsen)."""
    wake_length_chords: float = 40.0
    limits: AeroLimits | None = None
    """Gates of the study; ``None``: the module's :data:`LIMITS` at run time."""


def _steady(o: AeroStudyOptions, say) -> tuple[list, dict]:
    rows, ref = [], {}
    for AR in (4.0, 8.0, 16.0):
        ref[str(int(AR))] = lifting_surface_reference(AR)
        for alpha_deg in (2.0, 5.0):
            a = np.deg2rad(alpha_deg)
            flight = uv.FlightCondition(velocity=(10 * np.cos(a), 0.0, 10 * np.sin(a)), density=1.0)
            conv = []
            for nu, nv in o.steady_panels:
                lat = rectangular_wing(AR, nu, nv)
                L = uv.solve_steady(lat, flight)
                CL = float(L.total_force @ np.array([-np.sin(a), 0.0, np.cos(a)]) / (0.5 * 100.0 * AR))
                conv.append({"panels_chordwise": nu, "panels_spanwise": nv, "CL": CL})
            CL = conv[-1]["CL"]
            rows.append(
                {
                    "AR": AR,
                    "alpha_deg": alpha_deg,
                    "panels_chordwise": conv[-1]["panels_chordwise"],
                    "panels_spanwise": conv[-1]["panels_spanwise"],
                    "CL": CL,
                    # the complete force (suction included) of a plate at incidence: CL = CL_alpha sin(a) in
                    # linear theory (the pressure force alone gives CL_alpha sin(a) cos(a))
                    "CL_alpha": CL / np.sin(a),
                    "CL_alpha_secant": CL / a,
                    "convergence": conv,
                    "rel_error_vs_reference": CL / np.sin(a) / ref[str(int(AR))]["CL_alpha"] - 1.0,
                }
            )
            say(
                f"steady AR {AR:g} alpha {alpha_deg:g}: CL_alpha {rows[-1]['CL_alpha']:.4f} (reference {ref[str(int(AR))]['CL_alpha']:.4f})"
            )
    return rows, ref


def _strip(o: AeroStudyOptions, V: float, dt: float, c: float = 1.0) -> la.Lattice:
    """The high-aspect-ratio plate; its trailing-edge rings close 0.25 U dt behind the edge (Katz-Plotkin)."""
    nu, nv = o.strip_panels
    return rectangular_wing(o.strip_AR, nu, nv, c, (Spacing.HALF_COSINE, Spacing.UNIFORM), te_offset=0.25 * V * dt / c)


def _midspan_lift(lat: la.Lattice, forces: np.ndarray, lift_dir: np.ndarray, span: float) -> np.ndarray:
    """Section lift per unit span of the two central columns, ``forces (steps, R, 3) -> (steps,)``."""
    nv = lat.surfaces[0].panels[0][1]
    mid = [nv // 2 - 1, nv // 2]
    sel = np.isin(lat.ring_col, mid)
    width = np.diff(lat.surfaces[0].grid(0)[1][0])[mid].sum() * span
    return (forces[:, sel] @ lift_dir).sum(axis=1) / width


def _first_harmonic(phase: np.ndarray, y: np.ndarray) -> complex:
    """``H`` with ``y = Im(H e^{i phase}) + mean = Re H sin(phase) + Im H cos(phase) + mean`` (least squares)."""
    basis = np.column_stack([np.sin(phase), np.cos(phase), np.ones(len(phase))])
    cs, cc, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(cs, cc)


def _wagner(o: AeroStudyOptions, say) -> dict:
    a, V, c = np.deg2rad(1.0), 10.0, 1.0
    dt = c / (o.strip_panels[0] * V)
    lat = _strip(o, V, dt, c)
    flight = uv.FlightCondition(velocity=(V * np.cos(a), 0.0, V * np.sin(a)), density=1.0)
    n = int(np.ceil(o.wagner_s_end * 0.5 * c / (V * dt)))
    res = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], n, uv.UVLMOptions(dt=dt), keep_loads=True)
    lift_dir = np.array([-np.sin(a), 0.0, np.cos(a)])
    span = o.strip_AR * c
    sec = _midspan_lift(lat, np.array([L.forces for L in res.loads]), lift_dir, span)
    sec_ss = _midspan_lift(lat, uv.solve_steady(lat, flight).forces[None], lift_dir, span)[0]
    s = 2 * V * res.t / c
    ratio = sec / sec_ss
    ref = jones_wagner(s)
    sel = s >= 2.0
    err = float(np.abs(ratio[sel] - ref[sel]).max())
    say(f"Wagner: max |CL/CL_ss - phi| for s >= 2: {err:.4f}")
    return {"s": s.tolist(), "CL_ratio": ratio.tolist(), "jones": ref.tolist(), "max_abs_error_s_ge_2": err,
            "AR": o.strip_AR, "panels": list(o.strip_panels), "section": "mid-span", "dt": dt}  # fmt: skip


def _theodorsen(o: AeroStudyOptions, say) -> list:
    out = []
    V, c = 10.0, 1.0
    b = c / 2
    flight = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0)
    for k in o.theodorsen_k:
        w = k * V / b
        period = 2 * np.pi / w
        dt = period / o.theodorsen_steps_per_period
        lat = _strip(o, V, dt, c)
        z0 = 0.01 * b
        n = o.theodorsen_cycles * o.theodorsen_steps_per_period

        def kin(t, w=w, z0=z0):
            B = np.eye(4)
            B[2, 3] = z0 * np.sin(w * t)
            return [uv.SurfaceState(B=B, V_B=np.array([0.0, 0.0, z0 * w * np.cos(w * t), 0.0, 0.0, 0.0]))]

        rows = int(np.ceil(o.wake_length_chords * c / (V * dt)))
        res = uv.simulate_uvlm(lat, flight, kin, n, uv.UVLMOptions(dt=dt, max_wake_rows=rows), keep_loads=True)
        sec = _midspan_lift(lat, np.array([L.forces for L in res.loads]), np.array([0.0, 0.0, 1.0]), o.strip_AR * c)
        t = res.t
        last = t > t[-1] - period * (o.theodorsen_cycles - 1) + 1e-12  # all but the first cycle
        # first harmonic of CL = L / (rho U^2 b) against z / b = Im((z0 / b) e^{i w t})
        CL = sec[last] / (flight.density * V**2 * b)
        H = _first_harmonic(w * t[last], CL) / (z0 / b)
        T = theodorsen_plunge(k)
        amp = abs(H) / abs(T)
        phase = float(np.rad2deg(np.angle(H / T)))
        out.append({"k": k, "amplitude_ratio": amp, "phase_error_deg": phase, "uvlm": [H.real, H.imag],
                    "theodorsen": [T.real, T.imag], "dt": dt, "steps": n, "wake_rows": rows})  # fmt: skip
        say(f"Theodorsen k {k}: amplitude ratio {amp:.4f}, phase error {phase:+.2f} deg")
    return out


def _kussner(o: AeroStudyOptions, say) -> dict:
    """The strip in a sharp-edged gust whose front reaches the leading edge at ``t = 0``: the mid-span section
    lift over its steady value at the gust's incidence against Küssner's function."""
    V, c, W = 10.0, 1.0, 0.1
    nu, nv = o.gust_strip_panels
    dt = c / (nu * V)
    lat = rectangular_wing(o.strip_AR, nu, nv, c, (Spacing.UNIFORM, Spacing.UNIFORM), te_offset=0.25 * V * dt / c)
    flight = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0)
    gust = gu.Gust(gu.GustKind.SHARP_EDGED, W, start=0.0, origin=(0.0, 0.0, 0.0), free_stream=flight.velocity)
    n = int(np.ceil(o.wagner_s_end * 0.5 * c / (V * dt)))
    res = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], n, uv.UVLMOptions(dt=dt), keep_loads=True,
                           gust=gust)  # fmt: skip
    span = o.strip_AR * c
    up = np.array([0.0, 0.0, 1.0])
    sec = _midspan_lift(lat, np.array([L.forces for L in res.loads]), up, span)
    # the steady lift at the gust's incidence, in the lattice's own steady solution (lift normal to the
    # relative wind, which the gust tilts by W / V)
    a = np.arctan2(W, V)
    steady = uv.solve_steady(lat, uv.FlightCondition(velocity=(V, 0.0, W), density=1.0))
    sec_ss = _midspan_lift(lat, steady.forces[None], np.array([-np.sin(a), 0.0, np.cos(a)]), span)[0]
    s = 2 * V * res.t / c
    ratio = sec / sec_ss
    ref = kussner_function(s)
    sel = s >= 2.0
    err = float(np.abs(ratio[sel] - ref[sel]).max())
    say(f"Küssner: max |CL/CL_ss - psi| for s >= 2: {err:.4f}")
    return {"s": s.tolist(), "CL_ratio": ratio.tolist(), "kussner": ref.tolist(), "max_abs_error_s_ge_2": err,
            "AR": o.strip_AR, "panels": list(o.gust_strip_panels), "spacing": "uniform", "section": "mid-span", "dt": dt,
            "gust_velocity": W, "free_stream": V}  # fmt: skip


def _sears(o: AeroStudyOptions, say) -> list:
    """The strip in sinusoidal gusts: the first harmonic of the mid-span section lift, referred to the gust at
    mid-chord, against Sears' function."""
    out = []
    V, c, W = 10.0, 1.0, 0.1
    b = c / 2
    flight = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0)
    for k in o.sears_k:
        w = k * V / b
        period = 2 * np.pi / w
        dt = period / o.theodorsen_steps_per_period
        lat = _strip(o, V, dt, c)
        gust = gu.Gust(gu.GustKind.SINUSOIDAL, W, length=V * period, start=0.0, origin=(0.0, 0.0, 0.0),
                       free_stream=flight.velocity)  # fmt: skip
        n = o.theodorsen_cycles * o.theodorsen_steps_per_period
        rows = int(np.ceil(o.wake_length_chords * c / (V * dt)))
        res = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], n,
                               uv.UVLMOptions(dt=dt, max_wake_rows=rows), keep_loads=True, gust=gust)  # fmt: skip
        sec = _midspan_lift(lat, np.array([L.forces for L in res.loads]), np.array([0.0, 0.0, 1.0]), o.strip_AR * c)
        t = res.t
        last = t > t[-1] - period * (o.theodorsen_cycles - 1) + 1e-12  # all but the first cycle
        # the upwash at mid-chord is W sin(w (t - t_m)); L = Im(2 pi rho U b W S e^{i w (t - t_m)})
        H = _first_harmonic(w * (t[last] - 0.5 * c / V), sec[last]) / (2 * np.pi * flight.density * V * b * W)
        S = complex(sears_function(k))
        amp = abs(H) / abs(S)
        err = float(np.rad2deg(np.angle(H / S)))
        out.append({"k": k, "amplitude_ratio": amp, "phase_error_deg": err, "uvlm": [H.real, H.imag],
                    "sears": [S.real, S.imag], "dt": dt, "steps": n, "wake_rows": rows})  # fmt: skip
        say(f"Sears k {k}: amplitude ratio {amp:.4f}, phase error {err:+.2f} deg")
    return out


def _pressure_forms(say) -> dict:
    """Bernoulli against Katz-Plotkin: rigid planar wing, then a curved deforming wing."""
    from .attachment import configurations, random_state

    out = {}
    V = 10.0
    flight = uv.FlightCondition(velocity=(V, 0.0, 1.0), density=1.2)
    lat = rectangular_wing(6.0, 6, 16)
    rng = np.random.default_rng(3)
    for label, lattice, state in (("rigid", lat, lambda t: [uv.SurfaceState()]), ("deformed", None, None)):
        if lattice is None:
            att = configurations()["twisted"]
            lattice = la.build_lattice(at.attach(att.planform, att.beam, panels=(6, 8), spacing=att.spacing))
            x, B, _ = random_state(att, rng)
            xd = 0.2 * rng.standard_normal(x.shape)
            xd[0] = 0.0

            def state(t, x=x, xd=xd, B=B):
                return [uv.SurfaceState(x=x + t * xd, x_dot=xd, B=B)]

        res = {}
        for form in uv.PressureForm:
            r = uv.simulate_uvlm(lattice, flight, state, 6, uv.UVLMOptions(dt=0.02, pressure=form))
            res[form] = r.loads[-1].pi
        a, b = res[uv.PressureForm.BERNOULLI], res[uv.PressureForm.KATZ_PLOTKIN]
        out[label] = float(np.abs(a - b).max() / np.abs(b).max())
        say(f"Bernoulli vs Katz-Plotkin ({label}): {out[label]:.2e}")
    return out


def _power_identity(say) -> float:
    """``Q . z_dot`` of the pulled-back panel forces against ``sum f . X_dot`` at the pressure sites."""
    from .attachment import configurations, random_state, sliding

    att = sliding(configurations()["swept"])
    lattice = la.build_lattice(att)
    rng = np.random.default_rng(4)
    x, B, a = random_state(att, rng)
    xd = rng.standard_normal(x.shape)
    xd[0] = 0.0
    VB, ad = rng.standard_normal(6), 0.3
    st = uv.SurfaceState(x=x, x_dot=xd, B=B, V_B=VB, alpha=a, alpha_dot=ad)
    flight = uv.FlightCondition(velocity=(12.0, 0.5, 1.5), density=1.2)
    loads = uv.solve_steady(lattice, flight, [st])
    geom = uv.lattice_geometry(lattice, [st])
    p_pressure = float(np.sum(loads.forces * geom.V_P))
    Q = loads.generalized()[0]
    p_gen = float(Q.root @ VB + np.sum(Q.nodal * xd) + Q.alpha * ad)
    err = abs(p_gen - p_pressure) / float(np.sum(np.abs(np.einsum("ri,ri->r", loads.forces, geom.V_P))))
    say(f"power identity: {err:.2e}")
    return err


def _paneling_change(row: dict) -> float:
    """Relative change of ``CL`` between the two finest panelings of a steady row (NaN without two)."""
    conv = [c["CL"] for c in row["convergence"]]
    if len(conv) < 2 or conv[-1] == 0.0:
        return float("nan")
    return abs(conv[-1] - conv[-2]) / abs(conv[-1])


def run_aero_study(options: AeroStudyOptions = AeroStudyOptions(), progress=None) -> dict:
    """Run the aerodynamic verification; returns the JSON dictionary.

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`AeroLimits`).
    """
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    steady, ref = _steady(options, say)
    wagner = _wagner(options, say)
    theo = _theodorsen(options, say)
    kussner = _kussner(options, say)
    sears = _sears(options, say)
    forms = _pressure_forms(say)
    power = _power_identity(say)
    lim = LIMITS if options.limits is None else options.limits
    checks = [
        Check(
            "steady_max_abs_rel_error",
            worst(abs(r["rel_error_vs_reference"]) for r in steady),
            lim.steady_rel_error,
            what="lift slope of AR 4, 8, 16 at 2 and 5 deg against linear lifting-surface theory",
        ),
        Check(
            "steady_paneling_max_rel_change",
            worst(_paneling_change(r) for r in steady),
            lim.steady_paneling_change,
            what="relative change of CL between the two finest panelings",
        ),
        Check(
            "wagner_max_abs_error_s_ge_2",
            wagner["max_abs_error_s_ge_2"],
            lim.wagner,
            what="max |CL/CL_ss - phi(s)| for s >= 2 against Jones' Wagner function",
        ),
        Check(
            "theodorsen_amplitude_max_deviation",
            worst(abs(r["amplitude_ratio"] - 1.0) for r in theo),
            lim.theodorsen_amplitude,
            what="max |amplitude ratio - 1| of the plunge lift against Theodorsen, k = 0.1, 0.5, 1",
        ),
        Check(
            "theodorsen_phase_max_abs_error_deg",
            worst(abs(r["phase_error_deg"]) for r in theo),
            lim.theodorsen_phase_deg,
            what="max |phase error| against Theodorsen (deg)",
        ),
        Check(
            "kussner_max_abs_error",
            kussner["max_abs_error_s_ge_2"],
            lim.kussner,
            what="max |CL/CL_ss - psi(s)| for s >= 2 in a sharp-edged gust against Küssner's function",
        ),
        Check(
            "sears_amplitude_max_rel",
            worst(abs(r["amplitude_ratio"] - 1.0) for r in sears),
            lim.sears_amplitude,
            what="max |amplitude ratio - 1| of the sinusoidal-gust lift against Sears, k = 0.1, 0.5, 1",
        ),
        Check(
            "sears_phase_max_deg",
            worst(abs(r["phase_error_deg"]) for r in sears),
            lim.sears_phase_deg,
            what="max |phase error| against Sears (deg), the gust referred to mid-chord",
        ),
        Check(
            "bernoulli_vs_kp_rigid",
            forms["rigid"],
            lim.bernoulli_vs_kp_rigid,
            what="Bernoulli against Katz-Plotkin pressure on a rigid planar wing (equal there)",
        ),
        Check(
            "power_identity_rel_error",
            power,
            lim.power_identity,
            what="generalized-force power against the pressure power (eq:aero_power_identity)",
        ),
    ]
    return {
        "steady": steady,
        "steady_reference": {
            "name": "linear lifting-surface theory: planar horseshoe-vortex lattice with closed-form Biot-Savart terms "
            "(pinflex.verify.aero.lifting_surface_reference), Richardson-extrapolated in the spanwise and chordwise counts",
            "values": {k: v["CL_alpha"] for k, v in ref.items()},
            "uncertainty": {k: v["uncertainty"] for k, v in ref.items()},
            "detail": ref,
        },
        "wagner": wagner,
        "theodorsen": theo,
        "theodorsen_max_rel": max(
            max(abs(r["amplitude_ratio"] - 1.0), abs(np.deg2rad(r["phase_error_deg"]))) for r in theo
        ),
        "kussner": kussner,
        "kussner_max_abs_error": kussner["max_abs_error_s_ge_2"],
        "sears": sears,
        "sears_amplitude_max_rel": worst(abs(r["amplitude_ratio"] - 1.0) for r in sears),
        "sears_phase_max_deg": worst(abs(r["phase_error_deg"]) for r in sears),
        "bernoulli_vs_kp_rigid": forms["rigid"],
        "bernoulli_vs_kp_deformed": forms["deformed"],
        "power_identity_rel_error": power,
        "wall_s": time.perf_counter() - t0,
        **gate_entries(checks),
    }


def plot_aero_study(data: dict, path: str) -> None:
    """Steady convergence, Wagner, Theodorsen, Küssner and Sears panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    ax = axes.ravel()
    for row in data["steady"]:
        if row["alpha_deg"] != 2.0:
            continue
        n = [c["panels_spanwise"] * c["panels_chordwise"] for c in row["convergence"]]
        a = np.deg2rad(row["alpha_deg"])
        ax[0].semilogx(n, [c["CL"] / np.sin(a) for c in row["convergence"]], "o-", label=f"AR {row['AR']:g}")
        ax[0].axhline(data["steady_reference"]["values"][str(int(row["AR"]))], color="k", lw=0.6, ls="--")
    ax[0].set_xlabel("panels")
    ax[0].set_ylabel("CL_alpha (1/rad)")
    ax[0].set_title("steady lift slope (dashed: reference)")
    ax[0].legend(fontsize=8)
    w = data["wagner"]
    ax[1].plot(w["s"], w["CL_ratio"], label="UVLM mid-span")
    ax[1].plot(w["s"], w["jones"], "k--", label="Wagner (Jones)")
    ax[1].set_ylim(0.3, 1.1)
    ax[1].set_xlabel("s (semichords)")
    ax[1].set_title("impulsive start")
    ax[1].legend(fontsize=8)
    ks = [r["k"] for r in data["theodorsen"]]
    ax[2].plot(ks, [r["amplitude_ratio"] for r in data["theodorsen"]], "o-", label="amplitude ratio")
    ax2 = ax[2].twinx()
    ax2.plot(ks, [r["phase_error_deg"] for r in data["theodorsen"]], "s--", color="C1", label="phase error (deg)")
    ax[2].set_xlabel("k")
    ax[2].set_title("harmonic plunge vs Theodorsen")
    ax[2].legend(fontsize=8, loc="upper left")
    ax2.legend(fontsize=8, loc="lower right")
    if "kussner" in data:
        g = data["kussner"]
        ax[3].plot(g["s"], g["CL_ratio"], label="UVLM mid-span")
        ax[3].plot(g["s"], g["kussner"], "k--", label="Küssner")
        ax[3].set_ylim(0.0, 1.1)
        ax[3].set_xlabel("s (semichords since the front passed the leading edge)")
        ax[3].set_title("sharp-edged gust")
        ax[3].legend(fontsize=8)
    if "sears" in data:
        ks = [r["k"] for r in data["sears"]]
        ax[4].plot(ks, [r["amplitude_ratio"] for r in data["sears"]], "o-", label="amplitude ratio")
        ax4 = ax[4].twinx()
        ax4.plot(ks, [r["phase_error_deg"] for r in data["sears"]], "s--", color="C1", label="phase error (deg)")
        ax[4].set_xlabel("k")
        ax[4].set_title("sinusoidal gust vs Sears")
        ax[4].legend(fontsize=8, loc="upper left")
        ax4.legend(fontsize=8, loc="lower right")
    ax[5].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
