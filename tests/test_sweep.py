"""Campaigns on Dask (pinflex.sweep, `pinflex sweep`): parameters, model values, points, envelopes, and sweeps
on a local cluster that survive a killed worker and an interrupt."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from pinflex import assembly, io
from pinflex import sweep as sw
from pinflex.sim import stability as stab
from pinflex.sim import static

ROOT = Path(__file__).resolve().parents[1]
FOLDING = str(ROOT / "models" / "folding_wing.urdf")
FLUTTER = str(ROOT / "models" / "folding_wing_flutter.urdf")
HINGED = str(ROOT / "models" / "hinged_wingtip.urdf")


# ------------------------------------------------------------------------------------------------ parameters


def test_parameters_parse_ranges_lists_and_shared_names():
    p = sw.parse_parameter("fold1.to=0:60:4")
    assert p.names == ("fold1.to",) and p.values == (0.0, 20.0, 40.0, 60.0)
    p = sw.parse_parameter("hinge.law=locked,spring_damper")
    assert p.values == ("locked", "spring_damper")
    p = sw.parse_parameter("angle.fold1, angle.fold2=0,30")
    assert (
        p.names == ("angle.fold1", "angle.fold2") and p.values == (0.0, 30.0) and p.label == "angle.fold1,angle.fold2"
    )
    assert sw.parse_parameter("flight.velocity=20 0 0").values == ("20 0 0",)
    assert sw.parse_parameter("speed=25").values == (25.0,)
    for bad, match in [
        ("fold1.to", "NAME=START"),
        ("=1,2", "NAME=START"),
        ("velocity=1,2", "neither ELEMENT.ATTRIBUTE nor a run option"),
        ("fold1.to=0:60:x", "whole count"),
        ("fold1.to=0:60:0", "N >= 1"),
        ("fold1.to=5:5:3", "START != STOP"),
        ("fold1.to=1,,2", "empty value"),
        ("fold1.to=1,1", "given twice"),
    ]:
        with pytest.raises(sw.SweepError, match=match):
            sw.parse_parameter(bad)


def test_points_are_the_product_keyed_by_run_model_and_values():
    text = Path(FOLDING).read_text()
    params = (sw.parse_parameter("fold1.to=0:60:3"), sw.parse_parameter("speed=15,20"))
    pts = sw.sweep_points(text, sw.RunKind.SIMULATE, params)
    assert len(pts) == 6 and len({p.key for p in pts}) == 6
    assert [p.values for p in pts[:2]] == [{"fold1.to": 0.0, "speed": 15.0}, {"fold1.to": 0.0, "speed": 20.0}]
    assert [p.key for p in sw.sweep_points(text, sw.RunKind.SIMULATE, params)] == [p.key for p in pts]  # stable
    assert sw.sweep_points(text, sw.RunKind.STATIC, params)[0].key != pts[0].key
    assert sw.sweep_points(text + " ", sw.RunKind.SIMULATE, params)[0].key != pts[0].key  # the model's bytes


def test_model_values_set_attributes_a_beam_its_own_section_and_a_law_only_what_it_reads():
    text = Path(FOLDING).read_text()
    new, dropped = sw.point_model_text(text, FOLDING, {"fold1.to": 30.0, "spar2.E": 35e9, "flight.density": 1.0})
    spec = io.loads_model(new, FOLDING)
    assert dropped == []
    laws = spec.joint_laws
    assert np.isclose(laws["fold1"].end_angle, np.deg2rad(30)) and np.isclose(laws["fold2"].end_angle, np.deg2rad(60))
    EA = {name: b.model.stiffness[:, 0, 0].mean() for name, b in spec.beams.items()}
    # only spar2's copy of the shared section changed: its axial stiffness halves
    assert EA["spar2"] / EA["spar1"] == pytest.approx(0.5) and EA["spar3"] == EA["spar1"]
    assert EA["spar1"] == pytest.approx(70e9 * 1.2e-4)
    assert spec.flight.density == 1.0
    new, _ = sw.point_model_text(text, FOLDING, {"spar.E": 35e9})  # the section itself: every beam
    EA = [b.model.stiffness[:, 0, 0].mean() for b in io.loads_model(new, FOLDING).beams.values()]
    assert np.allclose(EA, 35e9 * 1.2e-4)

    hinged = Path(HINGED).read_text()
    new, dropped = sw.point_model_text(hinged, HINGED, {"hinge.law": "locked", "hinge.from": 10.0})
    assert dropped == ["hinge.stop_damping", "hinge.stop_stiffness"]
    law = io.loads_model(new, HINGED).joint_laws["hinge"]
    assert law.kind.value == "locked" and np.isclose(law.start_angle, np.deg2rad(10))
    assert sw.point_model_text(text, FOLDING, {"speed": 3.0, "angle.fold1": 1.0}) == (text, [])  # run options only

    with pytest.raises(sw.SweepError, match=r"folding_wing.urdf has no pinflex element named 'fold9'"):
        sw.point_model_text(text, FOLDING, {"fold9.to": 1.0})
    with pytest.raises(sw.SweepError, match=r"3 <pinflex:surface> elements: name one"):
        sw.point_model_text(text, FOLDING, {"surface.chordwise": 2.0})


def test_simulate_points_take_the_speed_and_the_gust_as_run_options():
    text = Path(FOLDING).read_text()
    spec = io.loads_model(text, FOLDING)
    gust = sw.point_gust(spec, {"gust": "one-minus-cosine", "gust_velocity": 1.5, "gust_length": 3.0})
    assert gust.kind.value == "one-minus-cosine" and gust.velocity == 1.5 and gust.length == 3.0
    assert gust.free_stream == (20.0, 0.0, 0.0) and sw.point_gust(spec, {"speed": 3.0}) is None
    with pytest.raises(sw.SweepError, match="has no <pinflex:gust>"):
        sw.point_gust(spec, {"gust_length": 3.0})
    hinged = io.load_model(HINGED)  # the file's gust with its gradient changed, the rest kept
    g = sw.point_gust(hinged, {"gust_length": 8.0})
    assert (g.kind, g.velocity, g.start, g.length) == (hinged.gust.kind, hinged.gust.velocity, hinged.gust.start, 8.0)
    # the speed scales the file's flight velocity: the static start's lift goes with the dynamic pressure
    lift = {}
    for speed in (16.0, 20.0):
        r = sw.run_point(text, FOLDING, "simulate", {"speed": speed, "t_end": 0.005}, 1)
        assert r["status"] == "ok", r.get("reason")
        lift[speed] = r["result"]["lift_peak_N"]
    assert lift[16.0] / lift[20.0] == pytest.approx((16 / 20) ** 2, rel=0.02)


# ------------------------------------------------------------------------------------------------ envelopes


def _record(index, values, result):
    return {"index": index, "key": str(index), "values": values, "status": "ok", "result": result}


def test_envelope_takes_each_quantitys_largest_magnitude_and_its_critical_point():
    pts = [
        _record(0, {"a": 1.0}, {"root_bending_moment_peak_Nm": 10.0, "joint_torque_peak_Nm": {"h": -4.0},
                                "max_tip_deflection_m": 0.1, "wing_tip_displacement_m": [0, 0, 0.3]}),
        _record(1, {"a": 2.0}, {"root_bending_moment_peak_Nm": -12.0, "joint_torque_peak_Nm": {"h": 3.0},
                                "max_tip_deflection_m": 0.2, "wing_tip_displacement_m": [0.4, 0, 0.3]}),
    ]  # fmt: skip
    env = sw.envelope(pts)
    assert env["root_bending_moment_peak_Nm"] == {"value": -12.0, "index": 1, "values": {"a": 2.0}}
    assert env["joint_torque_peak_Nm.h"]["value"] == -4.0 and env["joint_torque_peak_Nm.h"]["index"] == 0
    assert env["max_tip_deflection_m"]["index"] == 1
    assert env["wing_tip_displacement_norm_m"]["value"] == pytest.approx(0.5)


def test_flutter_boundary_is_the_zero_of_the_least_damping_between_the_bracketing_speeds():
    params = (sw.parse_parameter("angle.f=0,30"), sw.parse_parameter("speed=10:40:4"))
    pts = []
    for i, (a, zeta_of) in enumerate([(0.0, lambda U: 0.05 - 0.002 * U), (30.0, lambda U: 0.01)]):
        for j, U in enumerate((10.0, 20.0, 30.0, 40.0)):
            z = zeta_of(U)
            pts.append(_record(4 * i + j, {"angle.f": a, "speed": U},
                               {"least_damping_ratio": z, "grows": z < -1e-7, "divergence_speed": 80.0 + a}))  # fmt: skip
    fb = sw.flutter_boundary(pts, params)
    assert fb[0]["values"] == {"angle.f": 0.0} and fb[0]["flutter_speed"] == pytest.approx(25.0)  # 0.05 - 0.002 U = 0
    assert fb[0]["divergence_speed"] == 80.0 and not fb[0]["flutter_below_swept"]
    assert fb[1]["flutter_speed"] is None


def test_flutter_boundary_follows_the_growing_mode_not_an_undamped_one_at_zero():
    """An undamped mode the air does not touch holds the least damping ratio at zero below flutter; the
    crossing is that of the mode that grows, found at the lower speed by its frequency."""
    params = (sw.parse_parameter("speed=40,45"),)
    pts = [
        _record(0, {"speed": 40.0}, {"least_damping_ratio": 0.0, "grows": False, "least_damped_frequency_rad_s": 319.0,
                                     "frequency_rad_s": [[77.0, 110.0, 319.0]], "damping_ratio": [[0.6, 0.12, 0.0]]}),
        _record(1, {"speed": 45.0}, {"least_damping_ratio": -0.03, "grows": True, "least_damped_frequency_rad_s": 101.0,
                                     "frequency_rad_s": [[86.0, 101.0, 319.0]], "damping_ratio": [[0.7, -0.03, 0.0]]}),
    ]  # fmt: skip
    fb = sw.flutter_boundary(pts, params)
    assert fb[0]["flutter_speed"] == pytest.approx(40.0 + 5.0 * 0.12 / 0.15)  # 44, not 40


def test_heat_map_keeps_the_worst_value_over_the_other_parameters():
    summary = {"run": "simulate", "parameters": {"x": [1.0, 2.0], "y": ["a", "b"], "z": [0.0, 1.0]}, "points": []}
    for i, (x, y, z) in enumerate([(x, y, z) for x in (1.0, 2.0) for y in ("a", "b") for z in (0.0, 1.0)]):
        summary["points"].append(_record(i, {"x": x, "y": y, "z": z}, {"root_bending_moment_peak_Nm": x * (1 + z)}))
    hm = sw.heat_map(summary, ("x", "y"))
    assert hm["grid"] == [[2.0, 4.0], [2.0, 4.0]] and hm["y_values"] == ["a", "b"]
    with pytest.raises(sw.SweepError, match="two of the swept parameters"):
        sw.heat_map(summary, ("x", "w"))


# ------------------------------------------------------------------------------------------------ on a cluster


def test_a_static_sweep_on_two_local_workers_matches_direct_runs_and_a_rerun_computes_nothing(tmp_path):
    params = (sw.parse_parameter("angle.fold1,angle.fold2=0,60"), sw.parse_parameter("speed=15,20"),
              sw.parse_parameter("spar1.E=70e9,-1"))  # fmt: skip
    opts = sw.SweepOptions(sw.RunKind.STATIC, params, str(tmp_path / "out"), workers=2, progress=False)
    s = sw.run_sweep(FOLDING, opts).summary()
    assert s["workers"] == 2 and s["threads_per_worker"] == 1 and s["computed"] == 8 and s["skipped"] == 0
    assert len(s["points"]) == 4 and len(s["failed"]) == 4  # the negative modulus: recorded, the sweep went on
    assert all(f["values"]["spar1.E"] == -1 and "E" in f["reason"] for f in s["failed"])
    lift = {(p["values"]["angle.fold1"], p["values"]["speed"]): p["result"]["lift_N"] for p in s["points"]}
    # the same point run directly, in this process
    system = assembly.build_system(io.load_model(FOLDING))
    direct = static.static_equilibrium(system, static.StaticOptions(
        angles={"fold1": np.deg2rad(60), "fold2": np.deg2rad(60)}, velocity=(15.0, 0.0, 0.0))).summary()  # fmt: skip
    assert lift[(60.0, 15.0)] == pytest.approx(direct["lift_N"], rel=1e-9)
    # independent: the lift goes with the dynamic pressure (the elastic twist and gravity change it < 1%)
    for angle in (0.0, 60.0):
        assert lift[(angle, 15.0)] / lift[(angle, 20.0)] == pytest.approx((15 / 20) ** 2, rel=0.01)
    assert lift[(60.0, 20.0)] < 0.6 * lift[(0.0, 20.0)]  # folded, the outer segments lift less
    out = tmp_path / "out"
    assert len(list((out / "points").glob("*.json"))) == 8
    rows = (out / "sweep.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[0].startswith("index,key,status,angle.fold1,speed,spar1.E")
    assert json.loads((out / "sweep.json").read_text())["computed"] == 8
    again = sw.run_sweep(FOLDING, opts).summary()
    assert again["computed"] == 0 and again["skipped"] == 8
    assert [p["result"]["lift_N"] for p in again["points"]] == [p["result"]["lift_N"] for p in s["points"]]


def test_a_stability_sweep_brackets_the_flutter_speed_the_direct_search_refines(tmp_path):
    params = (sw.parse_parameter("angle.fold1,angle.fold2=30"), sw.parse_parameter("speed=5:25:5"))
    s = sw.run_sweep(FLUTTER, sw.SweepOptions(sw.RunKind.STABILITY, params, str(tmp_path), workers=2,
                                              progress=False)).summary()  # fmt: skip
    assert len(s["points"]) == 5 and not s["failed"]
    system = assembly.build_system(io.load_model(FLUTTER))
    opts = stab.StabilityOptions(angles={"fold1": np.deg2rad(30), "fold2": np.deg2rad(30)})
    direct = stab.stability(system, np.linspace(5, 25, 5), opts)
    for k, p in enumerate(s["points"]):
        assert p["result"]["least_damping_ratio"] == pytest.approx(direct.least_damping(k)[0], rel=1e-6, abs=1e-9)
    fb = s["flutter_boundary"][0]["flutter_speed"]
    # the growing mode's damping, linear between swept speeds 5 m/s apart, against the bisection's refined value
    assert direct.flutter_speed is not None and abs(fb - direct.flutter_speed) < 1.0


def test_a_sweep_runs_on_an_existing_scheduler(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
        params = (sw.parse_parameter("speed=15,20"),)
        opts = sw.SweepOptions(sw.RunKind.STATIC, params, str(tmp_path), scheduler=cluster.scheduler_address,
                               progress=False)  # fmt: skip
        s = sw.run_sweep(FOLDING, opts).summary()
        assert cluster.workers  # the cluster is the caller's: the sweep left it running
    assert s["workers"] == 1 and len(s["points"]) == 2 and not s["failed"]
    lift = [p["result"]["lift_N"] for p in s["points"]]
    assert lift[0] / lift[1] == pytest.approx((15 / 20) ** 2, rel=0.01)
    with pytest.raises(sw.SweepError, match="cannot connect"):
        sw.run_sweep(FOLDING, sw.SweepOptions(sw.RunKind.STATIC, params, str(tmp_path / "b"),
                                              scheduler="tcp://127.0.0.1:1", progress=False, connect_timeout=2.0))  # fmt: skip


def _sweep_command(out: Path, *params: str, run: str = "simulate", model: str = FOLDING) -> list:
    cmd = [sys.executable, "-m", "pinflex.cli", "sweep", model, "--run", run, "--out", str(out), "--workers", "2"]
    return cmd + [a for p in params for a in ("--param", p)]


def _wait_for_points(out: Path, n: int, proc, timeout: float = 240.0) -> list:
    t0 = time.time()
    while time.time() - t0 < timeout:
        files = list((out / "points").glob("*.json")) if (out / "points").exists() else []
        if len(files) >= n:
            return files
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError(f"no {n} points within {timeout} s")


def _workers_of(proc) -> list:
    children = psutil.Process(proc.pid).children(recursive=True)
    return [
        c for c in children if "spawn_main" in " ".join(c.cmdline()) and "resource_tracker" not in " ".join(c.cmdline())
    ]


def test_killing_a_worker_mid_sweep_loses_no_finished_point_and_the_sweep_completes(tmp_path):
    out = tmp_path / "kill"
    cmd = _sweep_command(out, "fold1.from=0:50:6", "t_end=0.25")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    first = _wait_for_points(out, 1, proc)
    before = {f.name: f.read_text() for f in first}
    workers = _workers_of(proc)
    assert len(workers) == 2
    workers[0].send_signal(signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    s = json.loads((out / "sweep.json").read_text())
    assert len(s["points"]) == 6 and not s["failed"] and s["computed"] == 6
    for name, text in before.items():
        assert (out / "points" / name).read_text() == text  # written once, kept
    peaks = [p["result"]["joint_torque_peak_Nm"]["fold1"] for p in s["points"]]
    assert all(np.isfinite(peaks)) and len(set(peaks)) == 6


def test_an_interrupted_sweep_started_again_redoes_only_the_unfinished_points(tmp_path):
    out = tmp_path / "int"
    cmd = _sweep_command(out, "speed=12:22:16", "angle.fold1=20", run="static")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    _wait_for_points(out, 2, proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted by SIGINT" in stderr
    done = {f.name: f.read_text() for f in (out / "points").glob("*.json")}
    s = json.loads((out / "sweep.json").read_text())
    assert s["interrupted"] == "SIGINT" and 2 <= len(done) < 16 and len(s["points"]) == len(done)
    assert not s["failed"] and "failed" not in stderr  # the signal is not a point's failure
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert again.returncode == 0, again.stderr
    s = json.loads((out / "sweep.json").read_text())
    assert s["skipped"] == len(done) and s["computed"] == 16 - len(done) and len(s["points"]) == 16
    for name, text in done.items():
        assert (out / "points" / name).read_text() == text


def test_sweep_cli_names_bad_input(tmp_path, capsys):
    from pinflex.cli import main

    assert main(["sweep", FOLDING, "--run", "static", "--out", str(tmp_path), "--param", "fold9.to=1,2"]) == 2
    assert "no pinflex element named 'fold9'" in capsys.readouterr().err
    assert main(["sweep", FOLDING, "--run", "static", "--out", str(tmp_path), "--param", "speed=a:b:c"]) == 2
    assert "START:STOP:N" in capsys.readouterr().err
    assert main(["sweep", FOLDING, "--run", "static", "--out", str(tmp_path), "--param", "speed=1,2",
                 "--param", "speed=3"]) == 2  # fmt: skip
    assert "speed: given twice" in capsys.readouterr().err
    for run, param, said in [
        ("stability", "angle.fold1=0,30", "a stability sweep needs the parameter speed"),
        ("simulate", "angle.fold1=0,30", "a simulate sweep sets the joint's law"),
        ("static", "angle.fold9=0,30", "has no URDF <joint> named 'fold9'"),
        ("static", "gust_length=2,4", "belongs to a simulate sweep"),
    ]:
        assert main(["sweep", FOLDING, "--run", run, "--out", str(tmp_path), "--param", param]) == 2
        assert said in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "points")
