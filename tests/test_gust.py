"""Frozen gust fields (pinflex.aero.gust) and the vortex lattice in them."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate, signal
from test_aero import rectangular

from pinflex.aero import gust as gu
from pinflex.aero import uvlm as uv

U = (20.0, 0.0, 0.0)


def test_the_front_reaches_each_point_at_its_own_time_and_the_profiles_are_the_declared_ones():
    g = gu.Gust(gu.GustKind.ONE_MINUS_COSINE, 3.0, 10.0, start=0.5, origin=(1.0, 0.0, 0.0), free_stream=U)
    x = np.array([[1.0, 0.0, 0.0], [3.0, 5.0, -2.0], [0.0, 0.0, 0.0]])
    # the front at origin at t = start; 2 m downstream 0.1 s later; 1 m upstream 0.05 s earlier
    np.testing.assert_allclose(g.penetration(x, 0.5), [0.0, -2.0, 1.0], atol=1e-12)
    s = np.linspace(-5.0, 25.0, 301)
    expected = np.where((s >= 0) & (s <= 20.0), 1.5 * (1.0 - np.cos(np.pi * s / 10.0)), 0.0)
    np.testing.assert_allclose(g.profile(s), expected, atol=1e-12)
    assert g.profile(10.0) == pytest.approx(3.0)  # the peak at the gradient distance
    w = g.velocity_at(x, 0.5 + 10.0 / 20.0)
    np.testing.assert_allclose(w[:, [0, 1]], 0.0)
    assert w[0, 2] == pytest.approx(3.0)
    sharp = gu.Gust("sharp-edged", 2.0, free_stream=U)
    np.testing.assert_array_equal(sharp.profile(np.array([-1e-9, 0.0, 1e3])), [0.0, 2.0, 2.0])
    sine = gu.Gust("sinusoidal", 1.5, 8.0, free_stream=U, direction=(0.0, 0.0, 2.0))
    assert sine.direction == (0.0, 0.0, 1.0)
    np.testing.assert_allclose(sine.profile(np.array([-2.0, 2.0, 4.0, 6.0])), [0.0, 1.5, 0.0, -1.5], atol=1e-12)


def test_cs25_scales_the_design_velocity_with_the_sixth_root_of_the_gradient():
    # CS-25.341(a)(5): U_ds = U_ref F_g (H / 107)^(1/6); at H = 107 m it is U_ref F_g, at 9 m 0.662 of it
    assert gu.Gust.cs25(107.0, 17.07, 0.8, free_stream=U).velocity == pytest.approx(17.07 * 0.8)
    assert gu.Gust.cs25(9.0, 10.0, free_stream=U).velocity == pytest.approx(10.0 * (9.0 / 107.0) ** (1 / 6))
    assert gu.Gust.cs25(9.0, 10.0, free_stream=U).velocity == pytest.approx(6.62, abs=5e-3)
    with pytest.raises(gu.GustError, match="from 9 to 107 m, got 120"):
        gu.Gust.cs25(120.0, 10.0, free_stream=U)


def test_the_von_karman_sample_has_its_intensity_and_spectrum():
    # the rational filter's shape against the von Karman spectrum (both normalized at zero frequency), and a
    # long seeded sample's variance and Welch spectrum against sigma^2 and Phi
    L, sigma = 10.0, 2.0
    w = np.logspace(-3, 1, 40) / L
    shape = gu._filter_psd(w, L) / gu._filter_psd(0.0, L)
    exact = gu.von_karman_psd(w, 1.0, L) / gu.von_karman_psd(0.0, 1.0, L)
    assert np.abs(shape / exact - 1.0).max() < 0.05  # the third-order approximation: 4.4% at L omega = 4
    assert np.abs(shape / exact - 1.0)[w * L < 0.3].max() < 0.01
    assert integrate.quad(lambda om: gu.von_karman_psd(om, sigma, L), 0, np.inf, limit=200)[0] == pytest.approx(
        sigma**2, rel=2e-5
    )  # 1.339 is the rounded constant of the exact spectrum
    g = gu.Gust("von-karman", sigma, L, free_stream=U, extent=4e4, seed=7)
    ds, values = g._sample
    assert values.std() == pytest.approx(sigma, rel=0.05)
    f, P = signal.welch(values, fs=1.0 / ds, nperseg=2048)
    om, phi = 2.0 * np.pi * f, P / (2.0 * np.pi)  # one-sided per rad/m
    band = (om * L > 0.05) & (om * L < 5.0)
    ratio = phi[band] / gu.von_karman_psd(om[band], sigma, L)
    assert np.median(ratio) == pytest.approx(1.0, abs=0.1)
    again = gu.Gust("von-karman", sigma, L, free_stream=U, extent=4e4, seed=7)
    np.testing.assert_array_equal(again._sample[1], values)  # seeded: the same sample
    assert not np.array_equal(gu.Gust("von-karman", sigma, L, free_stream=U, extent=4e4, seed=8)._sample[1], values)
    with pytest.raises(gu.GustError, match="past the sample's extent"):
        g.profile(np.array([5e4]))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"kind": "gale", "velocity": 1.0}, "kind 'gale' is not one of sharp-edged, one-minus-cosine"),
        ({"kind": "one-minus-cosine", "velocity": 1.0}, "length \\(gradient H, m\\) must be positive, got None"),
        ({"kind": "sinusoidal", "velocity": 1.0, "length": -2.0}, "length \\(wavelength, m\\) must be positive"),
        ({"kind": "sharp-edged", "velocity": float("nan")}, "velocity must be finite"),
        ({"kind": "sharp-edged", "velocity": 1.0, "direction": (0, 0, 0)}, "direction must not be zero"),
        ({"kind": "sharp-edged", "velocity": 1.0, "free_stream": (0, 0, 0)}, "a frozen gust needs a flight speed"),
        ({"kind": "sharp-edged", "velocity": 1.0, "origin": (0, 0)}, "origin must be 3 finite numbers"),
    ],
)
def test_a_gust_that_cannot_be_built_says_which_field(kwargs, message):
    kwargs.setdefault("free_stream", U)
    with pytest.raises(gu.GustError, match=message):
        gu.Gust(**kwargs)


def test_a_wing_in_a_sharp_edged_gust_tends_to_the_steady_lift_at_the_equivalent_incidence():
    # aspect ratio 6, 4 x 12 panels; W / U = 0.02: twenty chords after the front reaches the leading edge the
    # lift along the equivalent incidence's lift direction is within 1% of the steady lattice's with the
    # air at (U, 0, W) (measured 0.9984; 0.858 after two chords, 0.965 after five)
    lat = rectangular(6, 4, 12)
    V, W, c = 10.0, 0.2, 1.0
    flight = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.0)
    dt = c / (4 * V)
    g = gu.Gust(gu.GustKind.SHARP_EDGED, W, start=0.5, origin=(-0.01, 0.0, 0.0), free_stream=flight.velocity)
    n = int(round((0.5 + 20.5 * c / V) / dt))
    res = uv.simulate_uvlm(lat, flight, lambda t: [uv.SurfaceState()], n, uv.UVLMOptions(dt=dt), gust=g)
    steady = uv.solve_steady(lat, uv.FlightCondition(velocity=(V, 0.0, W), density=1.0)).total_force
    lift_dir = np.array([-W, 0.0, V]) / np.hypot(V, W)
    lift = res.force @ lift_dir
    assert np.abs(lift[res.t < 0.5 - dt]).max() < 1e-9 * abs(steady @ lift_dir)  # before the front: no load
    k = np.searchsorted(res.t, 0.5 + 20.0 * c / V - 1e-9)
    assert lift[k] / (steady @ lift_dir) == pytest.approx(1.0, abs=0.01)
    assert 0.8 < lift[np.searchsorted(res.t, 0.5 + 2.0 * c / V - 1e-9)] / (steady @ lift_dir) < 0.95  # the lag


def test_a_gust_across_a_symmetry_plane_is_refused():
    from test_aero import SEC

    from pinflex import attachment as at
    from pinflex.aero import lattice as la
    from pinflex.planform import Planform

    pf = Planform("half", y=(0.0, 3.0), chord=(1.0, 1.0), x_ref=0.25)
    lat = la.build_lattice(
        at.attach(pf, at.wing_beam(pf, SEC, 2), panels=(2, 4)), la.LatticeOptions(symmetry=la.SymmetryPlane.XZ)
    )
    side = gu.Gust("sharp-edged", 1.0, free_stream=(10.0, 0.0, 0.0), direction=(0.0, 1.0, 1.0))
    with pytest.raises(uv.AeroError, match="the gust's direction .* crosses it"):
        uv.simulate_uvlm(lat, uv.FlightCondition(), lambda t: [uv.SurfaceState()], 2, uv.UVLMOptions(), gust=side)


def _folding_wing_runs(gust, t_end=0.25):
    from pinflex import assembly as asm
    from pinflex import io, sim

    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    return [sim.simulate(system, sim.SimulationOptions(t_end=t_end, gust=g)) for g in (None, gust)]


MODELS = __import__("pathlib").Path(__file__).resolve().parents[1] / "models"


def test_a_coupled_run_meets_the_gust_at_its_front_keeps_its_energy_balance_and_records_lift_and_gust():
    # the main job's wing at 20 m/s: a one-minus-cosine gust of 1 m/s over H = 2 m whose front reaches the
    # world origin at 0.1 s. Ahead of the front the run is the gust-free run to round-off; then the lift rises
    # by 19.9 N (measured) against the 2-D quasi-steady 2 pi alpha_g q S = 41.6 N on the 1.8 m x 0.3 m wing at
    # alpha_g = 0.05 rad: below it by the finite span's lift slope, the lag of the lift behind a gust 13
    # chords long and the flexible wing's relief; the balance of the coupled run holds with the gust's work
    # inside the air's (measured 9.5e-6)
    g = gu.Gust("one-minus-cosine", 1.0, 2.0, start=0.1)
    calm, gusty = _folding_wing_runs(g)
    t = np.array(gusty.t)
    front = np.array(gusty.gust_velocity)
    arrive = t[np.argmax(front > 0)]
    assert 0.09 < arrive < 0.11 and front.max() == pytest.approx(1.0, abs=0.02)
    before = t < arrive - 1e-9
    np.testing.assert_allclose(np.array(gusty.lift)[before], np.array(calm.lift)[before], rtol=1e-9)
    rise = np.max(np.array(gusty.lift) - np.array(calm.lift))
    qs = 2 * np.pi * (1.0 / 20.0) * 0.5 * 1.225 * 20.0**2 * 1.8 * 0.3
    assert 0.35 * qs < rise < 0.7 * qs
    s = gusty.summary
    assert s["energy_residual_rel"] < 1e-3 and s["stopped_because"] == "t_end reached"
    assert (
        s["lift_peak_N"] == pytest.approx(np.abs(gusty.lift).max()) and s["lift_peak_N"] > calm.summary["lift_peak_N"]
    )
    assert s["gust"]["kind"] == "one-minus-cosine" and calm.summary["gust"] is None
    assert s["root_bending_moment_peak_Nm"] > calm.summary["root_bending_moment_peak_Nm"]


def test_the_model_file_declares_a_gust_and_the_command_line_replaces_it(tmp_path, capsys):
    from pinflex import cli, io

    text = (MODELS / "folding_wing.urdf").read_text()
    decl = '<pinflex:gust kind="one-minus-cosine" reference_velocity="10" length="9" start="0.1" origin="-1 0 0"/>'
    spec = io.loads_model(text.replace("</robot>", f"  {decl}\n</robot>"), "g.urdf")
    assert spec.gust.kind is gu.GustKind.ONE_MINUS_COSINE and spec.gust.length == 9.0
    assert spec.gust.velocity == pytest.approx(10.0 * (9.0 / 107.0) ** (1 / 6))  # the CS-25 design velocity
    assert spec.gust.origin == (-1.0, 0.0, 0.0) and spec.gust.free_stream == tuple(spec.flight.velocity)
    for bad, message in [
        ('kind="gale" velocity="1"', "kind must be one of sharp-edged"),
        ('kind="sharp-edged"', "give velocity .* exactly one"),
        ('kind="sharp-edged" reference_velocity="3"', "design velocity of a one-minus-cosine gust, not of sharp"),
        ('kind="one-minus-cosine" reference_velocity="17" length="150"', "from 9 to 107 m, got 150"),
        ('kind="sharp-edged" velocity="1" colour="red"', "unknown attribute 'colour'"),
    ]:
        with pytest.raises(io.ModelFileError, match=f"g.urdf: <pinflex:gust>: .*{message}"):
            io.loads_model(text.replace("</robot>", f"  <pinflex:gust {bad}/>\n</robot>"), "g.urdf")
    out = tmp_path / "run"
    args = ["simulate", str(MODELS / "folding_wing.urdf"), "--t-end", "0.15", "--gust", "sharp-edged",
            "--gust-velocity", "0.5", "--gust-start", "0.1", "--out", str(out), "--no-plots"]  # fmt: skip
    assert cli.main(args) == 0
    import csv
    import json

    rows = list(csv.DictReader(open(out / "history.csv")))
    assert {"lift_N", "gust_velocity_m_s", "root_bending_moment_Nm"} <= set(rows[0])
    w = [float(r["gust_velocity_m_s"]) for r in rows]
    assert w[0] == 0.0 and w[-1] == 0.5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gust"]["velocity_m_s"] == 0.5 and summary["lift_peak_N"] > 0
    capsys.readouterr()
    for argv, message in [
        (["--gust-length", "2"], "--gust-length without --gust"),
        (["--gust", "sinusoidal", "--gust-velocity", "1"], "length \\(wavelength, m\\) must be positive"),
        (["--gust", "sharp-edged"], "needs --gust-velocity"),
        (["--gust", "sharp-edged", "--gust-velocity", "1", "--gust-start", "-1"], "front is .* m into the lattice"),
        (["--gust", "sharp-edged", "--gust-velocity", "1", "--aero", "rom"], "runs without gusts"),
    ]:
        assert cli.main(["simulate", str(MODELS / "folding_wing.urdf"), *argv]) == 2
        assert __import__("re").search(message, capsys.readouterr().err)


def test_a_turbulence_sample_shorter_than_the_run_is_refused_before_it_starts():
    from pinflex import assembly as asm
    from pinflex import io, sim

    system = asm.build_system(io.load_model(MODELS / "folding_wing.urdf"))
    short = gu.Gust("von-karman", 0.5, 1.0, start=0.1, extent=10.0)  # 10 m of air; the run flies 20 m in 1 s
    assert short.sample_extent == pytest.approx(10.0, abs=0.05)
    with pytest.raises(
        sim.SimulationError, match="sample ends at 10 m of penetration, the run reaches 17.98\\d* m by t_end = 1 s"
    ):
        sim.build_model(system, sim.SimulationOptions(t_end=1.0, gust=short))
    long = sim.build_model(system, sim.SimulationOptions(t_end=1.0, gust=replace(short, extent=40.0)))
    assert long.gust.free_stream == (20.0, 0.0, 0.0) and long.gust.sample_extent >= 40.0
