"""`pinflex simulate` against bad flags and paths, signals, odd names, and a run that fails at once: named errors,
exit codes, valid JSON, and the rows kept."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pinflex import assembly as asm
from pinflex import cli, errors, io, sim

ROOT = Path(__file__).resolve().parents[1]
WING = ROOT / "models" / "folding_wing.urdf"


def _strict_json(path: Path):
    def refuse(token):
        raise AssertionError(f"{path} holds {token}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--dt", "0"], r"argument --dt: must be a positive, finite number of seconds, got '0'"),
        (["--dt", "nan"], r"argument --dt: must be a positive, finite number of seconds, got 'nan'"),
        (["--dt", "fast"], r"argument --dt: must be a number of seconds, got 'fast'"),
        (["--t-end", "inf"], r"argument --t-end: must be a positive, finite number of seconds, got 'inf'"),
        (["--t-end", "-1"], r"argument --t-end: must be a positive, finite number of seconds, got '-1'"),
        (["--record-every", "-1"], r"argument --record-every: must be at least 1, got '-1'"),
        (["--record-every", "0"], r"argument --record-every: must be at least 1, got '0'"),
    ],
)
def test_bad_flag_values_exit_2_naming_the_flag(flags, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", str(WING), *flags])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_output_paths_and_a_step_above_the_end_exit_2_before_the_run(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [
        (["--dt", "2"], "--dt (2.0 s) is larger than --t-end (1.0 s): the run would take no step"),
        (["--out", str(a_file)], f"--out {a_file}: exists and is not a folder"),
        (["--out", str(a_file / "sub")], f"--out {a_file / 'sub'}: cannot create the folder"),
        (["--html", str(tmp_path)], f"--html {tmp_path}: is a folder, not a file"),
    ]
    for flags, message in cases:
        assert cli.main(["simulate", str(WING), *flags]) == 2
        err = capsys.readouterr().err
        assert message in err, (flags, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing was run or written


def test_the_simulator_refuses_a_step_above_the_end_and_non_finite_times():
    system = asm.build_system(io.load_model(WING))
    for opts, message in [
        (sim.SimulationOptions(dt=0.5, t_end=0.1), r"dt \(0.5 s\) must not exceed t_end \(0.1 s\)"),
        (sim.SimulationOptions(t_end=float("inf")), "must be finite"),
    ]:
        with pytest.raises(sim.SimulationError, match=message):
            sim.simulate(system, opts)


def test_a_run_that_fails_at_once_writes_valid_json_and_exits_1(tmp_path, monkeypatch, capsys):
    def failing(model):
        raise sim.SingularStepError("the mass matrix on the unknowns at t = 0 is singular (test)")

    monkeypatch.setattr(sim.run, "initial_state", failing)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(WING), "--out", str(out), "--html", str(out / "a.html"), "--no-plots"]) == 1
    s = _strict_json(out / "summary.json")
    assert s["steps"] == 0 and s["energy_residual_rel"] is None and s["interrupted"] is None
    assert s["stopped_because"].startswith("stopped at t = 0 s: SingularStepError: the mass matrix")
    assert (out / "history.csv").read_text().startswith("t,q_fold1,q_fold2,")
    err = capsys.readouterr().err
    assert "no animation: the run recorded no instant" in err and "Traceback" not in err


def test_history_csv_quotes_names_with_commas_and_quotes(tmp_path):
    # (a line break in a name is refused when the model is read: XML and Pinocchio would read it differently)
    text = WING.read_text().replace('name="fold1"', 'name="fold,1 &quot;left&quot;"')
    system = asm.build_system(io.loads_model(text, str(tmp_path / "odd.urdf")))
    sim.simulate(system, sim.SimulationOptions(t_end=0.01), out=str(tmp_path))
    with open(tmp_path / "history.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert 'q_fold,1 "left"' in header and 'torque_fold,1 "left"_Nm' in header
    assert len(rows) == 4 and all(len(r) == len(header) for r in rows)  # the header and t = 0, 0.005, 0.01
    assert float(rows[-1][header.index("t")]) == pytest.approx(0.01)


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_the_run_at_a_step_with_everything_written(tmp_path, sig, code):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "pinflex.cli", "simulate", str(WING), "--t-end", "30", "--out", str(out),
           "--html", str(out / "run.html"), "--no-plots"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    history = out / "history.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and (not history.exists() or len(history.read_text().splitlines()) < 4):
        time.sleep(0.1)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    s = _strict_json(out / "summary.json")
    name = signal.Signals(sig).name
    assert s["interrupted"] == name and s["stopped_because"].startswith(f"interrupted by {name} at t = ")
    rows = history.read_text().splitlines()
    assert len(rows) == s["steps"] + 2 and 3 <= s["steps"] < 6000  # every recorded instant kept, header included
    assert (out / "frames.npz").is_file() and (out / "run.html").stat().st_size > 1e5
    assert os.path.getsize(out / "summary.json") > 0 and issubclass(sim.SingularStepError, errors.NumericalFailure)


def test_a_damaged_frames_file_is_refused_by_name(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["simulate", str(WING), "--t-end", "0.02", "--out", str(out), "--no-plots"]) == 0
    good = (out / "frames.npz").read_bytes()
    assert cli.main(["view", str(out), "--html", str(tmp_path / "ok.html")]) == 0
    import numpy as np

    with np.load(out / "frames.npz", allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    cases = {
        "truncated": good[: len(good) // 2],
        "garbage": b"PK\x03\x04 not a zip",
        "empty": b"",
    }
    for name, data in cases.items():
        (out / "frames.npz").write_bytes(data)
        assert cli.main(["view", str(out), "--html", str(tmp_path / f"{name}.html")]) == 2, name
        err = capsys.readouterr().err
        assert f"{out / 'frames.npz'}: not a pinflex frames file" in err and "Traceback" not in err, (name, err)
    edited = dict(members, t=members["t"][:2])  # fewer times than frames
    np.savez(out / "frames.npz", **edited)
    assert cli.main(["view", str(out), "--html", str(tmp_path / "edited.html")]) == 2
    assert "member 'nodes' has (5,) frames, 't' has 2" in capsys.readouterr().err
    assert not any((tmp_path / f"{n}.html").exists() for n in (*cases, "edited"))


MASSLESS = """<?xml version="1.0"?>
<robot name="massless" xmlns:pinflex="https://pinflex.dev/schema/1">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tip"/>
  <joint name="hinge" type="revolute">
    <parent link="base"/><child link="tip"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <pinflex:joint name="hinge" law="free"/>
</robot>
"""


def test_a_singular_step_names_its_joint_and_link(tmp_path, capsys):
    model_file = tmp_path / "massless.urdf"
    model_file.write_text(MASSLESS)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(model_file), "--t-end", "0.02", "--out", str(out)]) == 1
    s = _strict_json(out / "summary.json")
    assert s["stopped_because"] == (
        "stopped at t = 0 s: SingularStepError: the mass matrix on the unknowns at t = 0 is singular "
        "(Singular matrix); the singular direction is on joint 'hinge' (link 'tip')"
    )
    assert "Traceback" not in capsys.readouterr().err
    # the names of the other unknowns: a component's elastic coordinates
    model = sim.build_model(asm.build_system(io.load_model(WING)), sim.SimulationOptions())
    assert [sim.solver.unknown_name(model, i) for i in (0, 7, 14)] == [
        "beam 'spar1' elastic coordinate 0",
        "beam 'spar2' elastic coordinate 1",
        "beam 'spar3' elastic coordinate 2",
    ]
