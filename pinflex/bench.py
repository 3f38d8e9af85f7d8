"""`pinflex bench`: performance benchmarks; every ratio is measured within one run.

Timings are wall-clock best-of-``repeat`` with :func:`time.perf_counter`. The Python-loop
baselines call Pinocchio once per item, as user code without pinflex would.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import element as el
from . import lie

__all__ = ["LieBenchOptions", "bench_lie"]


@dataclass(frozen=True)
class LieBenchOptions:
    """Sizes of the Lie-toolkit benchmark."""

    n_twists: int = 100_000
    n_card_points: int = 10_000
    card_degree: int = 5
    repeat: int = 3
    seed: int = 7


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_lie(options: LieBenchOptions = LieBenchOptions()) -> dict:
    """Batched ``exp``/``log`` against a Python loop over ``pin.exp6``/``pin.log6``; card build and eval.

    Returns the JSON contract keys ``speedup_exp``, ``speedup_log``, ``card_build_s`` (best of
    repeated degree-5 builds of one element, monomial tables cached) and ``card_eval_10k_s``
    (one card at 10,000 perturbations, batched), plus the raw timings and
    ``card_build_first_s`` (the first build in the process, tables included).
    """
    import pinocchio as pin

    o = options
    rng = np.random.default_rng(o.seed)
    x = rng.normal(size=(o.n_twists, 6))
    x[:, 3:] *= rng.uniform(0.0, 3.0, size=(o.n_twists, 1)) / np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
    H = lie.exp(x)
    lie.log(H[:10])  # load the compiled kernels before timing
    pin.log6(H[0])

    t_exp_batched = _best(lambda: lie.exp(x), o.repeat)
    t_exp_loop = _best(lambda: [pin.exp6(xi).homogeneous for xi in x], o.repeat)
    t_log_batched = _best(lambda: lie.log(H), o.repeat)
    t_log_loop = _best(lambda: [pin.log6(Hi).vector for Hi in H], o.repeat)

    d0 = np.array([0.25, 0.0, 0.0, 0.2, -0.3, 0.4])
    t0 = time.perf_counter()
    card = el.build_card(d0, o.card_degree)  # first build in this process: includes basis tables
    card_build_first = time.perf_counter() - t0
    card_build = _best(lambda: el.build_card(d0, o.card_degree), max(2, o.repeat))
    z = 0.05 * rng.normal(size=(o.n_card_points, 12))
    card_eval = _best(lambda: card.delta_d(z), o.repeat)

    return {
        "speedup_exp": t_exp_loop / t_exp_batched,
        "speedup_log": t_log_loop / t_log_batched,
        "card_build_s": card_build,
        "card_build_first_s": card_build_first,
        "card_eval_10k_s": card_eval * 10_000 / o.n_card_points,
        "exp_batched_s": t_exp_batched,
        "exp_pinocchio_loop_s": t_exp_loop,
        "log_batched_s": t_log_batched,
        "log_pinocchio_loop_s": t_log_loop,
        "n_twists": o.n_twists,
        "n_card_points": o.n_card_points,
        "card_degree": o.card_degree,
        "card_monomials": card.basis.size,
        "pinocchio_version": pin.__version__,
        "numpy_version": np.__version__,
        "machine": platform.machine(),
        "python": platform.python_version(),
    }
