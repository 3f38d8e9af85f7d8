"""pinflex.aero.theodorsen and pinflex.sim.stability: Theodorsen's strip theory in state space, flutter and
divergence against published and closed-form values (issue 21)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.special as sps

from pinflex import assembly as asm
from pinflex import io, sim
from pinflex.aero import theodorsen as th
from pinflex.errors import InputError
from pinflex.sim import stability as sb

MODELS = Path(__file__).resolve().parents[1] / "models"


def theodorsen_function(k):
    """Theodorsen's C(k) from the Hankel functions (the exact function Jones's lags approximate)."""
    H1, H0 = sps.hankel2(1, k), sps.hankel2(0, k)
    return H1 / (H1 + 1j * H0)


def test_jones_lags_approximate_theodorsens_function_within_two_and_a_half_percent():
    k = np.geomspace(1e-3, 10.0, 400)
    exact, jones = theodorsen_function(k), th.jones_lift_deficiency(k)
    rel = np.abs(jones - exact) / np.abs(exact)
    assert rel.max() < 0.025 and 0.3 < k[np.argmax(rel)] < 0.8  # measured 2.34% at k = 0.56
    assert th.jones_lift_deficiency(0.0) == pytest.approx(1.0)  # steady: C(0) = 1
    assert th.jones_lift_deficiency(1e6) == pytest.approx(0.5, abs=1e-6)  # C(oo) = 1/2


@pytest.mark.parametrize("a", [-0.4, 0.0, 0.3])
def test_the_state_space_strip_has_theodorsens_lift_and_moment_in_harmonic_motion(a):
    # one strip in pitch and plunge about its elastic axis at x = b (1 + a) from the leading edge;
    # coordinates (h up, alpha nose up), generalized forces (lift up, moment about the axis nose up),
    # against the textbook form (Fung, h positive down) with Jones's C(k)
    b, U, rho = 0.7, 30.0, 1.1
    kin = th.StripKinematics(
        z_le=np.array([[1.0, b * (1 + a)]]),
        z_ac=np.array([[1.0, b * (1 + a) - b / 2]]),
        z_te=np.array([[1.0, -b * (1 - a)]]),
        chord=np.array([2 * b]), width=np.array([1.0]), speed=np.array([1.0]),
    )  # fmt: skip
    air = th.unsteady_strip_loads(kin, U, rho, 2 * np.pi)
    for k in (0.05, 0.3, 1.2):
        w = k * U / b
        for u_hat in (np.array([0.01, 0.0]), np.array([0.0, 0.02])):
            y = np.linalg.solve(1j * w * np.eye(2) - air.E, (air.F_u + 1j * w * air.F_v) @ u_hat)
            f = -(-(w**2) * air.M_a + 1j * w * air.C_a + air.K_a) @ u_hat + air.B_y @ y
            h_d, al = -u_hat[0], u_hat[1]  # h positive down in Fung's form
            hd, hdd, ad, add = 1j * w * h_d, -(w**2) * h_d, 1j * w * al, -(w**2) * al
            C = th.jones_lift_deficiency(k)
            Q = hd + U * al + b * (0.5 - a) * ad
            L = np.pi * rho * b**2 * (hdd + U * ad - b * a * add) + 2 * np.pi * rho * U * b * C * Q
            M = np.pi * rho * b**2 * (b * a * hdd - U * b * (0.5 - a) * ad - b**2 * (1 / 8 + a**2) * add)
            M += 2 * np.pi * rho * U * b**2 * (a + 0.5) * C * Q
            np.testing.assert_allclose(f, [L, M], rtol=1e-12, atol=1e-12 * abs(L))


def test_hale_wing_flutter_and_divergence_match_patil_hodges_cesnik_with_strip_theory():
    # Patil, Hodges and Cesnik (2001), the linear analysis about the undeformed wing with finite-state
    # strip aerodynamics: flutter 32.21 m/s at 22.61 rad/s, divergence 37.29 m/s. Measured here with
    # Theodorsen-Jones strips: 32.68 m/s at 22.09 rad/s, divergence 37.19 m/s, the same on the file's
    # route (three flap and two torsion modes) and at full order; the natural frequencies are theirs
    # (2.24, 14.1, 31.0 torsion, 31.6 chordwise, 39.8 rad/s)
    system = asm.build_system(io.load_model(MODELS / "hale_wing.urdf"))
    speeds = np.linspace(20.0, 40.0, 11)
    for full in (False, True):
        opts = sb.StabilityOptions(about=sb.LinearizationPoint.REFERENCE, full_order=full)
        s = sb.stability(system, speeds, opts).summary()
        assert s["flutter_speed"] == pytest.approx(32.21, rel=0.05)
        assert s["flutter_frequency_rad_s"] == pytest.approx(22.61, rel=0.05)
        assert s["divergence_speed"] == pytest.approx(37.29, rel=0.05)
        # the strip theory's closed form for a uniform clamped wing: q_D = pi^2 GJ / (4 L^2 c e a0)
        q_D = np.pi**2 * 1e4 / (4 * 16.0**2 * 1.0 * 0.25 * 2 * np.pi)
        assert s["divergence_speed"] == pytest.approx(np.sqrt(2 * q_D / 0.0889), rel=3e-3)
        omega = s["natural_frequencies_rad_s"]
        for ref in (2.24, 14.1, 31.0, 39.8):
            assert min(abs(w - ref) for w in omega) < 0.01 * ref
        # below the flutter speed every oscillatory eigenvalue is damped, above it one grows
        zeta = [min(z) for z in s["damping_ratio"]]
        below = [z for U, z in zip(speeds, zeta) if U < 0.99 * s["flutter_speed"]]
        above = [z for U, z in zip(speeds, zeta) if U > 1.01 * s["flutter_speed"]]
        assert min(below) > -1e-7 and max(above) < -1e-3


def test_goland_wing_flutter_matches_goland_with_strip_theory():
    # Goland (1945): 137.2 m/s at 70.7 rad/s for strip theory on the exact beam; measured 138.3 m/s at
    # 67.6 rad/s, as an independent Rayleigh-Ritz k-method with the exact Theodorsen function on the same
    # data (138.3 m/s, 68.1 rad/s); divergence against the strip closed form pi^2 GJ / (4 L^2 c e a0)
    system = asm.build_system(io.load_model(MODELS / "goland_wing.urdf"))
    opts = sb.StabilityOptions(about=sb.LinearizationPoint.REFERENCE)
    s = sb.stability(system, np.linspace(100.0, 200.0, 11), opts).summary()
    assert s["flutter_speed"] == pytest.approx(137.2, rel=0.05)
    assert s["flutter_frequency_rad_s"] == pytest.approx(70.7, rel=0.05)
    assert s["flutter_speed"] == pytest.approx(138.3, rel=0.01)  # the independent k-method
    c, L = 1.8288, 6.096
    q_D = np.pi**2 * 0.99e6 / (4 * L**2 * c * (0.33 - 0.25) * c * 2 * np.pi)
    assert s["divergence_speed"] == pytest.approx(np.sqrt(2 * q_D / 1.02), rel=3e-3)
    # coupled bending-torsion frequencies of the same data by Rayleigh-Ritz (8 + 8 polynomials)
    for ref in (48.08, 89.23, 233.4):
        assert min(abs(w - ref) for w in s["natural_frequencies_rad_s"]) < 0.005 * ref


def test_the_mass_centre_is_ahead_or_behind_as_declared():
    # the mass centre behind the elastic axis drives flutter; moved ahead of it, the wing does not flutter
    text = (MODELS / "goland_wing.urdf").read_text()
    assert 'mass_centre="-0.18288 0"' in text
    ahead = io.loads_model(text.replace('mass_centre="-0.18288 0"', 'mass_centre="0.18288 0"'), "ahead.urdf")
    opts = sb.StabilityOptions(about=sb.LinearizationPoint.REFERENCE)
    assert sb.stability(asm.build_system(ahead), np.linspace(100.0, 250.0, 7), opts).flutter_speed is None


def test_the_stability_command_writes_every_key_and_refuses_bad_speeds(tmp_path, capsys):
    from pinflex.cli import main

    out = tmp_path / "hale.json"
    argv = ["stability", str(MODELS / "hale_wing.urdf"), "--speeds", "20:40:6", "--about", "reference"]
    assert main(argv + ["--json", str(out), "--plot", str(tmp_path / "hale.png")]) == 0
    s = json.loads(out.read_text())
    assert set(sb.STABILITY_KEYS) <= set(s)
    for key in (
        "flutter_speed",
        "flutter_frequency_rad_s",
        "divergence_speed",
        "speeds",
        "eigenvalues",
        "aero",
        "panels",
    ):
        assert key in s
    assert s["aero"] == "strip" and s["panels"] == 16 and len(s["eigenvalues"]) == 6
    assert s["flutter_speed"] == pytest.approx(32.68, rel=2e-3)  # the sweep's bracket refined to 0.1%
    assert (tmp_path / "hale.png").stat().st_size > 10_000
    assert "flutter 32.6" in capsys.readouterr().out and s["flutter_below_swept"] is False
    # a sweep that starts past the flutter speed says so: the first speed is an upper bound
    assert main(["stability", str(MODELS / "hale_wing.urdf"), "--speeds", "34:40:2", "--about", "reference",
                 "--json", str(out)]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert s["flutter_below_swept"] is True and s["flutter_speed"] == 34.0
    assert "flutter below 34 m/s" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["stability", str(MODELS / "hale_wing.urdf"), "--speeds", "0:40:6"])
    assert exc.value.code == 2
    assert main(["stability", str(MODELS / "cantilever.urdf"), "--speeds", "10:20:3"]) == 2
    assert "needs a lifting surface" in capsys.readouterr().err


def test_linearized_about_its_equilibrium_a_deflected_hale_wing_flutters_earlier_and_its_route_with_full_order():
    # Patil, Hodges and Cesnik: the flutter speed falls as the wing bends up; here without gravity at its
    # file's 2 degrees the equilibrium's tip rises with speed and flutter comes below the undeformed 32.7 m/s.
    # Measured (strip theory): full order 19.98 m/s at 15.1 rad/s; the file's route (three flap, two torsion
    # modes and the chordwise mode, which enters linearly) 19.93 m/s at 15.6 rad/s; the same route without
    # the chordwise coordinate 20.7 m/s at 15.9 rad/s: the bent wing's flutter moves its in-plane bending,
    # which that route holds on its static manifold without inertia
    path = MODELS / "hale_wing.urdf"
    system = asm.build_system(io.load_model(path))
    s = sb.stability(system, np.array([19.0, 21.0]), sb.StabilityOptions(refine=2e-3)).summary()
    full = sb.stability(system, np.array([19.0, 21.0]), sb.StabilityOptions(refine=2e-3, full_order=True)).summary()
    text = path.read_text()
    assert ' chordwise="1"' in text
    flap_torsion = asm.build_system(io.loads_model(text.replace(' chordwise="1"', ""), str(path)))
    no_lag = sb.stability(flap_torsion, np.array([19.0, 21.0]), sb.StabilityOptions(refine=2e-3)).summary()
    assert s["about"] == "equilibrium" and (s["coordinates"], no_lag["coordinates"]) == (6, 5)
    assert full["flutter_speed"] < 0.9 * 32.68
    assert s["flutter_speed"] == pytest.approx(full["flutter_speed"], rel=0.01)
    assert s["flutter_frequency_rad_s"] == pytest.approx(full["flutter_frequency_rad_s"], rel=0.05)
    assert no_lag["flutter_speed"] > 1.025 * full["flutter_speed"]


def _level_hale(speed: float | None = None):
    """The HALE wing at zero incidence (its file's 2 degrees taken out), at ``speed`` along x."""
    text = (MODELS / "hale_wing.urdf").read_text().replace('rpy="0 0.0349066 0"', 'rpy="0 0 0"')
    if speed is not None:
        text = text.replace('velocity="25 0 0"', f'velocity="{speed!r} 0 0"')
    return asm.build_system(io.loads_model(text, "hale_level.urdf"))


def _oscillation(t, w, after):
    """Growth rate (1/s) and frequency (rad/s) of the oscillation in ``w(t)`` after ``after`` s, from its
    half peak-to-trough amplitudes (blind to a slow drift of the mean)."""
    d = np.diff(w)
    ext = np.flatnonzero(np.sign(d[1:]) != np.sign(d[:-1])) + 1
    ext = ext[t[ext] > after]
    amp = 0.5 * np.abs(np.diff(w[ext]))
    sigma = np.polyfit(0.5 * (t[ext][1:] + t[ext][:-1]), np.log(amp), 1)[0]
    return float(sigma), float(np.pi / np.mean(np.diff(t[ext])))


def test_the_lattice_linearization_predicts_the_nonlinear_runs_growth_and_decay_around_flutter():
    # the vortex lattice's discrete wake state space coupled with the structure's Newmark step, at the
    # step and wake rows of the nonlinear run; the runs released from a small twist 3% below and above
    # the predicted flutter speed decay and grow at the predicted rates and frequency. Measured: flutter
    # 30.73 m/s at 24.00 rad/s (U dt two panel chords, 60 rows); at 0.97 U_F sigma -0.1396 (predicted
    # -0.1356) 1/s at 24.50 (24.45) rad/s, at 1.03 U_F +0.1718 (+0.1747) at 23.46 (23.53) rad/s
    opts = sb.StabilityOptions(aero=sb.StabilityAero.UVLM, about=sb.LinearizationPoint.REFERENCE)
    res = sb.stability(_level_hale(), np.array([28.0, 30.0, 32.0]), opts)
    U_F = res.flutter_speed
    assert U_F == pytest.approx(30.73, rel=0.01)  # regression guard; the runs below are its check
    for factor, grows in ((0.97, False), (1.03, True)):
        lin = sb.linearize_lattice(_level_hale(), opts, factor * U_F, (1.0, 0.0, 0.0))
        lam = lin.eigenvalues()
        osc = lam[lam.imag > 1.0]
        # the flutter branch: the chordwise mode is as lightly damped (undamped: the level wing's air does not
        # move it) but at 31.6 rad/s
        k = np.argmin(np.abs(osc.imag - res.flutter_frequency))
        twist = np.zeros(6)
        twist[3] = 0.01  # the route's first torsion coordinate
        so = sim.SimulationOptions(dt=lin.dt, t_end=round(3.0 / lin.dt) * lin.dt, wake_rows=lin.rows, gravity=False,
                                   initial_coordinates={"spar": twist})  # fmt: skip
        run = sim.simulate(_level_hale(factor * U_F), so)
        assert run.summary["stopped_because"] == "t_end reached"
        w = np.array(run.wing_tip_displacement)[:, 2]
        sigma, omega = _oscillation(lin.dt * np.arange(len(w)), w, after=1.0)
        assert (sigma > 0) == grows and (osc[k].real > 0) == grows
        assert sigma == pytest.approx(osc[k].real, rel=0.05)
        assert omega == pytest.approx(osc[k].imag, rel=0.02)


def test_the_wakes_balanced_truncation_keeps_the_lattices_flutter_speed():
    system = _level_hale()
    base = sb.StabilityOptions(aero=sb.StabilityAero.UVLM, refine=1e-2)
    full = sb.stability(system, [29.0, 31.0], base).summary()
    reduced = sb.stability(system, [29.0, 31.0], sb.StabilityOptions(**{**base.__dict__, "rom": 20})).summary()
    assert reduced["rom"] == 20 and full["rom"] is None
    assert 29.0 < full["flutter_speed"] < 31.0  # 30.7 m/s (README)
    assert reduced["flutter_speed"] == pytest.approx(full["flutter_speed"], rel=2e-3)
    assert reduced["flutter_frequency_rad_s"] == pytest.approx(full["flutter_frequency_rad_s"], rel=2e-3)
    with pytest.raises(InputError, match="needs --aero uvlm"):
        sb.StabilityOptions(rom=20)
