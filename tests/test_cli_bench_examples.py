"""The `pinflex` command, `pinflex bench lie`, and every script in examples/."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinflex.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def test_help_and_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert "pinflex" in capsys.readouterr().out
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["verify", "nonsense"])
    with pytest.raises(SystemExit):
        parser.parse_args(["verify", "element", "--directions", "0"])
    assert "positive integer" in capsys.readouterr().err


def test_console_script_is_installed():
    proc = subprocess.run([sys.executable, "-m", "pinflex.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "verify" in proc.stdout and "bench" in proc.stdout


def test_bench_lie_contract(tmp_path):
    out = tmp_path / "bench.json"
    assert (
        main(["bench", "lie", "--json", str(out), "--n-twists", "20000", "--n-card-points", "2000", "--repeat", "1"])
        == 0
    )
    data = json.loads(out.read_text())
    for key in ("speedup_exp", "speedup_log", "card_build_s", "card_eval_10k_s"):
        assert key in data and data[key] > 0
    assert data["n_twists"] == 20000


@pytest.mark.parametrize("script", sorted((ROOT / "examples").glob("*.py")), ids=lambda p: p.name)
def test_example_runs(script, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("PINFLEX_T_END", "0.02")  # the folding-wing runs: a few steps
    monkeypatch.setenv("PINFLEX_OUT", str(tmp_path))  # examples that write files write them here
    monkeypatch.setenv("PINFLEX_QUICK", "1")  # the studies among them: their smallest case
    runpy.run_path(str(script), run_name="__main__")
    assert capsys.readouterr().out


def test_bench_beam_contract(tmp_path):
    from pinflex.bench import BeamBenchOptions, bench_beam

    data = bench_beam(BeamBenchOptions(n_elements=60, scaling_elements=(30, 60, 120), repeat=1))
    for key in ("assembly_speedup", "scaling_exponent"):
        assert key in data and np.isfinite(data[key])
    assert data["loop_vs_vectorized_max_rel_difference"] < 1e-12  # the loop runs the same formulas
    assert data["assembly_speedup"] > 1.0


def test_attachment_commands_contract(tmp_path, capsys):
    out = tmp_path / "att.json"
    assert main(["verify", "attachment", "--json", str(out), "--cases", "26"]) == 0
    data = json.loads(out.read_text())
    for key in (
        "reference_identity_max_error",
        "duality_max_rel_error",
        "jacobian_fd_max_rel_error",
        "normal_orientation_ok",
        "station_bound_holds",
        "min_norm_point_residual",
        "n_random_cases",
    ):
        assert key in data
    assert data["n_random_cases"] >= 200
    assert data["passed"] is True and data["checks"]["duality_max_rel_error"]["passed"]
    bench = tmp_path / "batt.json"
    assert (
        main(["bench", "attachment", "--json", str(bench), "--n-points", "400", "--n-loop", "20", "--repeat", "1"]) == 0
    )
    b = json.loads(bench.read_text())
    assert b["n_points"] == 400 and b["speedup"] > 1.0 and b["loop_vs_batched_max_difference"] < 1e-12
    assert "speedup" in capsys.readouterr().out


def test_bench_uvlm_contract(tmp_path):
    from pinflex.bench import UVLMBenchOptions, bench_uvlm

    data = bench_uvlm(UVLMBenchOptions(step_bound=(4, 20), step_wake_rows=(5, 10, 20), impulsive_steps=10, repeat=1))
    for key in ("kernel_segments_per_s", "step_s", "impulsive_prescribed_s", "impulsive_free_s", "compile_s"):
        assert key in data and np.isfinite(data[key]) and data[key] > 0
    assert np.isfinite(data["scaling_exponent"])  # tiny sizes here: the slope itself is measured by the command
    assert len(data["impulsive_CL"]) == 10 and data["impulsive_CL"][-1] > 0


def test_bench_rom_contract():
    from pinflex.bench import RomBenchOptions, bench_rom

    data = bench_rom(RomBenchOptions(steps=200, repeat=1))
    assert data["step_speedup"] > 1.0 and data["order_reduced"] < data["order_full"]


def test_bench_stability_contract(tmp_path, capsys):
    out = tmp_path / "stability.json"
    assert main(["bench", "stability", "--steps", "60", "--repeat", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in (
        "linearization_strip_s",
        "linearization_uvlm_s",
        "linear_step_speedup",
        "nonlinear_step_s",
        "rom_step_s",
    ):
        assert np.isfinite(data[key]) and data[key] > 0, key
    assert data["rom_wake_states"] < data["full_wake_states"] and data["run_steps"] == 60
    # the folds reach their half degree at t = 0.25 s: the reduced run follows the nonlinear one to 0.3 s
    assert data["rom_increment_error_rel"] < 0.02
    assert "linear_step_speedup" in capsys.readouterr().out


def test_simulate_command(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        ["simulate", str(ROOT / "models" / "folding_wing.urdf"), "--t-end", "0.01", "--dt", "0.005", "--out", str(out)]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["stopped_because"] == "t_end reached"
    assert "realtime factor" in capsys.readouterr().out
    assert main(["simulate", str(ROOT / "models" / "nope.urdf")]) == 2


def test_bench_coupled_contract(tmp_path, capsys):
    from pinflex.bench import scaled_panels

    path = ROOT / "models" / "folding_aircraft.urdf"
    small = tmp_path / "aircraft_small.urdf"
    small.write_text(scaled_panels(path.read_text(), str(path), 0.25)[0])
    out = tmp_path / "coupled.json"
    assert main(["bench", "coupled", "--model", str(small), "--steps", "3", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("steps_per_s", "realtime_factor", "peak_rss_MiB", "step_s", "start_s"):
        assert np.isfinite(data[key]) and data[key] > 0, key
    assert np.isfinite(data["scaling_exponent"])  # its sign needs more panels than so small a model has
    assert all(r["rss_imported_MiB"] < r["peak_rss_MiB"] < 4096 for r in data["sizes"])  # the child's own
    assert len(data["sizes"]) == 3 and data["panel_range"] > 2.5  # rounding on so few panels: 4 on the model
    assert [r["panels"] for r in data["sizes"]] == sorted(r["panels"] for r in data["sizes"])
    assert all(r["steps"] == 3 and r["stopped_because"] == "t_end reached" for r in data["sizes"])
    assert "scaling_exponent" in capsys.readouterr().out


def test_bench_first_run_contract(tmp_path, capsys):
    """The first run compiles every kernel into an empty numba cache (about 40 s on 2 cores)."""
    out = tmp_path / "first.json"
    model = str(ROOT / "models" / "cantilever.urdf")
    assert main(["bench", "first-run", "--model", model, "--warm-runs", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["first_run_s"] > data["warm_run_s"] > 0 and len(data["warm_runs_s"]) == 1
    assert data["first_run_excess_s"] == pytest.approx(data["first_run_s"] - data["warm_run_s"])
    assert data["first_run_excess_s"] > 5.0  # the compilation a warm cache saves
    assert "first_run_s" in capsys.readouterr().out
