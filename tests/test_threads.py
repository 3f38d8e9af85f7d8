"""The thread policy of the compiled kernels and BLAS (pinflex.kernels.threads) and `pinflex bench threads` /
`pinflex bench contention`."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from threadpoolctl import threadpool_info

import pinflex
from pinflex.aero import biot_savart as bs
from pinflex.cli import main
from pinflex.kernels import threads as policy


@pytest.fixture
def restore_threads():
    before = policy.threads()
    yield
    policy.set_threads(before)


def test_one_setting_drives_numba_and_blas(restore_threads):
    assert pinflex.set_threads is policy.set_threads and pinflex.threads() == policy.threads()
    assert policy.set_threads(1) == 1 and numba.get_num_threads() == 1
    blas = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert blas and set(blas) == {1}
    pool = numba.config.NUMBA_NUM_THREADS
    assert policy.set_threads(10 * pool) == pool  # cut to numba's pool
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ValueError, match="positive integer"):
            policy.set_threads(bad)


def _child(code: str, value: str | None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop(policy.THREADS_ENV, None)
    if value is not None:
        env[policy.THREADS_ENV] = value
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)


def test_the_environment_sets_the_process_and_a_bad_value_is_reported_not_fatal():
    code = "import numba, pinflex; print(pinflex.threads(), numba.get_num_threads())"
    assert _child(code, "1").stdout.split() == ["1", "1"]
    cores = min(len(os.sched_getaffinity(0)), numba.config.NUMBA_NUM_THREADS)
    assert _child(code, None).stdout.split() == [str(cores)] * 2
    bad = _child(code, "many")
    assert bad.returncode == 0 and bad.stdout.split() == [str(cores)] * 2
    assert "PINFLEX_THREADS='many': the number of threads must be a positive integer" in bad.stderr


def test_a_kernel_below_its_size_runs_on_one_thread_and_above_it_on_the_faster(restore_threads, monkeypatch):
    policy.set_threads(2)
    if policy.threads() < 2:
        pytest.skip("numba's pool has one thread")
    small = policy.PARALLEL_WORK["rows_velocity"] - 1
    with policy.kernel_region("rows_velocity", small) as n:
        assert n == 1 and numba.get_num_threads() == 1
    # above it: the threads first, then one thread, then the faster of the two, probing the other
    clock = iter(np.arange(0.0, 1e3, 1.0))
    work = 4 * policy.PARALLEL_WORK["rows_velocity"]
    chosen = []
    monkeypatch.setattr(policy.time, "perf_counter", lambda: next(clock))
    for _ in range(2 * policy.PROBE_EVERY):
        with policy.kernel_region("rows_velocity", work) as n:
            chosen.append(n)
            assert numba.get_num_threads() == n
            if n == 2:  # the threads take three ticks, one thread one: one thread is faster
                next(clock), next(clock)
    assert chosen[:2] == [2, 1]
    probes = [i for i, n in enumerate(chosen[2:], start=3) if n == 2]
    assert probes == [policy.PROBE_EVERY, 2 * policy.PROBE_EVERY]  # the rest on one thread
    policy.set_threads(2)  # a new setting forgets the timings
    with policy.kernel_region("rows_velocity", work) as n:
        assert n == 2


def test_the_wake_velocity_is_the_same_on_one_thread_and_on_two(restore_threads):
    rng = np.random.default_rng(4)
    R, N = 30, 41
    nodes = np.stack([np.column_stack([np.full(N, 1.0 + 0.1 * r), np.linspace(-2, 2, N), 0.01 * rng.random(N)])
                      for r in range(R)])  # fmt: skip
    ends = np.column_stack([np.arange(N - 1), np.arange(1, N)])
    sg, cg = rng.standard_normal((R, N - 1)), rng.standard_normal((R - 1, N))
    x = rng.standard_normal((400, 3))
    policy.set_threads(1)
    one = bs.rows_velocity(x, nodes, sg, cg, ends, 1e-3)
    policy.set_threads(2)
    with policy.forced_threads(2) as n:
        two = [bs.rows_velocity(x, nodes, sg, cg, ends, 1e-3) for _ in range(2)]
    assert n == min(2, numba.config.NUMBA_NUM_THREADS)
    with pytest.raises(ValueError, match="positive integer"):
        with policy.forced_threads(0):
            pass
    for u in two:
        np.testing.assert_allclose(u, one, rtol=1e-12, atol=1e-14 * np.abs(one).max())


def test_bench_threads_and_contention_write_their_keys(tmp_path, capsys):
    from pinflex.bench import ContentionBenchOptions, ThreadsBenchOptions, bench_contention, bench_threads

    data = bench_threads(ThreadsBenchOptions(works=(10_000, 100_000), sections=(64, 256), repeat=2))
    assert set(data["kernels"]) == set(policy.PARALLEL_WORK) and data["parallel_work"] == policy.PARALLEL_WORK
    for k in data["kernels"].values():
        assert len(k["speedup"]) == 2 and all(s > 0 for s in k["speedup"])
    # the contention benchmark on 0.1 s runs with one competitor
    c = bench_contention(ContentionBenchOptions(repeat=1, competitors=1, t_end=0.1))
    for key in ("slowdown_under_load", "slowdown_under_load_one_thread", "idle_s", "loaded_s", "cores"):
        assert key in c
    assert c["competitors"] == 1 and c["slowdown_under_load"] > 0 and len(c["idle_s"]["default"]) == 1
    out = tmp_path / "threads.json"
    assert main(["bench", "threads", "--repeat", "1", "--json", str(out)]) == 0
    assert (
        "rows_velocity" in json.loads(out.read_text())["kernels"] and "pinflex bench threads" in capsys.readouterr().out
    )
