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

__all__ = [
    "LieBenchOptions",
    "bench_lie",
    "BeamBenchOptions",
    "bench_beam",
    "AttachmentBenchOptions",
    "bench_attachment",
    "StabilityBenchOptions",
    "bench_stability",
    "ThreadsBenchOptions",
    "bench_threads",
    "ContentionBenchOptions",
    "bench_contention",
    "SweepBenchOptions",
    "bench_sweep",
    "CoupledBenchOptions",
    "bench_coupled",
    "FirstRunBenchOptions",
    "bench_first_run",
]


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


@dataclass(frozen=True)
class BeamBenchOptions:
    """Sizes of the beam assembly benchmark."""

    n_elements: int = 1000
    scaling_elements: tuple[int, ...] = (250, 500, 1000, 2000, 4000)
    repeat: int = 3
    seed: int = 11


def bench_beam(options: BeamBenchOptions = BeamBenchOptions()) -> dict:
    """Internal force plus tangent stiffness of a beam: vectorized against a per-element loop.

    The loop calls the same per-element formulas (:func:`pinflex.beam.element_forces`, the
    geometric blocks and the assembly) one element at a time, as code without batching would.
    ``scaling_exponent`` is the log-log slope of the vectorized cost over ``scaling_elements``.
    Returns ``assembly_speedup``, ``scaling_exponent`` and the raw timings.
    """
    import scipy.sparse as sp

    from . import beam

    o = options
    rng = np.random.default_rng(o.seed)
    sec = beam.Section.from_properties(E=70e9, nu=0.33, A=1.8e-4, Iy=5.4e-10, Iz=1.35e-8, J=2e-9, rho=2700.0)

    def state(n):
        m = beam.arc_beam("bench", 10.0, 2.0, n, sec)
        return m, m.reference_poses @ lie.exp(1e-3 * rng.normal(size=(m.n_nodes, 6)))

    def vectorized(m, P):
        return beam.internal_force(m, P), beam.tangent_stiffness(m, P)

    def loop(m, P):
        f = np.zeros((m.n_nodes, 6))
        rows, cols, vals = [], [], []
        for e in range(m.n_elements):
            d = lie.log(lie.inverse(P[e]) @ P[e + 1])[None]
            sub = beam.BeamModel(
                name=m.name,
                reference_poses=m.reference_poses[e : e + 2],
                s=m.s[e : e + 2],
                d0=m.d0[e : e + 1],
                lengths=m.lengths[e : e + 1],
                stiffness=m.stiffness[e : e + 1],
                mass=m.mass[e : e + 1],
            )
            Ja, Jb, g = beam.element_forces(sub, d)
            f[e] += Ja[0].T @ g[0]
            f[e + 1] += Jb[0].T @ g[0]
            J = np.concatenate([Ja[0], Jb[0]], axis=-1)
            H = J.T @ sub.stiffness[0] @ J / sub.lengths[0] + beam.geometric_blocks(d, g)[0]
            dof = 6 * e + np.arange(12)
            rows.append(np.repeat(dof, 12))
            cols.append(np.tile(dof, 12))
            vals.append(H.reshape(-1))
        K = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(6 * m.n_nodes,) * 2
        )
        return f, K

    m, P = state(o.n_elements)
    fv, Kv = vectorized(m, P)
    fl, Kl = loop(m, P)
    agree = float(max(np.abs(fv - fl).max() / np.abs(fv).max(), abs(Kv - Kl).max() / abs(Kv).max()))
    t_vec = _best(lambda: vectorized(m, P), o.repeat)
    t_loop = _best(lambda: loop(m, P), 1)
    sizes, times = [], []
    for n in o.scaling_elements:
        mn, Pn = state(n)
        vectorized(mn, Pn)
        sizes.append(n)
        times.append(_best(lambda: vectorized(mn, Pn), o.repeat))
    slope = float(np.polyfit(np.log(sizes), np.log(times), 1)[0])
    return {
        "assembly_speedup": t_loop / t_vec,
        "scaling_exponent": slope,
        "n_elements": o.n_elements,
        "vectorized_s": t_vec,
        "loop_s": t_loop,
        "loop_vs_vectorized_max_rel_difference": agree,
        "scaling_elements": sizes,
        "scaling_s": times,
        "numpy_version": np.__version__,
        "machine": platform.machine(),
    }


@dataclass(frozen=True)
class AttachmentBenchOptions:
    """Sizes of the attachment benchmark."""

    n_points: int = 10_000
    n_loop: int = 1_000
    repeat: int = 3
    seed: int = 5


def bench_attachment(options: AttachmentBenchOptions = AttachmentBenchOptions()) -> dict:
    """Points, tangents, normals and Jacobians of surface points: one batched call against a per-point loop.

    Both sides call :func:`pinflex.attachment.evaluate_surface` with ``jacobians=True`` on the twisted
    wing of ``pinflex verify attachment`` in a deformed state; the loop makes one call per point
    over ``n_loop`` points and its cost is scaled to ``n_points`` (it is linear in the points).
    Returns ``speedup`` and the raw timings.
    """
    from . import attachment as at
    from .verify.attachment import configurations, random_points, random_state

    o = options
    rng = np.random.default_rng(o.seed)
    att = configurations()["twisted"]
    x, B, _ = random_state(att, rng)
    patch, u, v = random_points(att, rng, o.n_points)
    batched = at.evaluate_surface(att, patch, u, v, x, B, jacobians=True)
    k = min(o.n_loop, o.n_points)

    def loop():
        return [at.evaluate_surface(att, patch[i], u[i], v[i], x, B, jacobians=True) for i in range(k)]

    pts = loop()
    agree = max(
        float(np.abs(np.concatenate([p.X for p in pts]) - batched.X[:k]).max()),
        float(np.abs(np.concatenate([p.J_x for p in pts]) - batched.J_x[:k]).max() / np.abs(batched.J_x).max()),
    )
    t_batched = _best(lambda: at.evaluate_surface(att, patch, u, v, x, B, jacobians=True), o.repeat)
    t_loop = _best(loop, 1) * o.n_points / k
    return {
        "speedup": t_loop / t_batched,
        "n_points": o.n_points,
        "batched_s": t_batched,
        "loop_s_scaled": t_loop,
        "loop_points_timed": k,
        "loop_vs_batched_max_difference": agree,
        "points_per_s": o.n_points / t_batched,
        "numpy_version": np.__version__,
        "machine": platform.machine(),
    }


@dataclass(frozen=True)
class UVLMBenchOptions:
    """Sizes of the UVLM benchmark."""

    kernel_points: int = 4_000
    kernel_segments: int = 20_000
    step_bound: tuple = (10, 100)
    step_wake_rows: tuple = (25, 50, 100, 200)
    impulsive_steps: int = 100
    repeat: int = 3
    seed: int = 3


def bench_uvlm(options: UVLMBenchOptions = UVLMBenchOptions()) -> dict:
    """Biot-Savart kernel rate, the cost of one unsteady step against wake size, and the standard impulsive start.

    * ``kernel_segments_per_s``: segment-point interactions per second of the compiled kernel;
    * ``step_s``: one UVLM step (prescribed wake) of a wing with ``10 x 100 = 1,000`` bound and
      ``100 x 100 = 10,000`` wake panels, restarted from a frozen wake: the marginal cost of a step
      (six steps minus one, over five, so that the once-per-run geometry and AIC factorization of
      a rigid wing are not counted);
      ``scaling_exponent``: log-log slope of the step cost over ``step_wake_rows``;
    * the impulsive start users compare against other UVLM codes: flat rectangular wing, AR 8,
      chord 1 m, 8 x 48 uniform panels (24 spanwise per half span), alpha 5 deg, V = 10 m/s,
      ``dt = c / (8 V)``, 100 steps from rest, prescribed and free wake: ``impulsive_prescribed_s``,
      ``impulsive_free_s`` (wall time of the solve), ``compile_s`` (first-call compilation and
      cache loading, apart) and ``impulsive_CL`` (the prescribed run's CL history).
    """
    from .aero import biot_savart as bs
    from .aero import uvlm as uv
    from .planform import Spacing
    from .verify.aero import rectangular_wing

    o = options
    rng = np.random.default_rng(o.seed)
    t0 = time.perf_counter()
    bs.segment_velocity(np.zeros((2, 3)), np.ones((2, 3)), 2 * np.ones((2, 3)), np.ones(2), 1e-6)
    bs.segment_velocity(np.zeros((2, 3)), np.ones((2, 3)), 2 * np.ones((2, 3)), np.ones(2), 1e-6, single=True)
    tiny = rectangular_wing(2.0, 2, 2)
    uv.simulate_uvlm(tiny, uv.FlightCondition(), lambda t: [uv.SurfaceState()], 3, uv.UVLMOptions(dt=0.01))
    uv.simulate_uvlm(
        tiny, uv.FlightCondition(), lambda t: [uv.SurfaceState()], 3, uv.UVLMOptions(dt=0.01, wake=uv.WakeModel.FREE)
    )
    compile_s = time.perf_counter() - t0

    x = rng.normal(size=(o.kernel_points, 3))
    a = rng.normal(size=(o.kernel_segments, 3))
    b = a + 0.1 * rng.normal(size=a.shape)
    g = rng.normal(size=o.kernel_segments)
    t_kernel = _best(lambda: bs.segment_velocity(x, a, b, g, 1e-6), o.repeat)

    V, alpha = 10.0, np.deg2rad(5.0)
    flight = uv.FlightCondition(velocity=(V * np.cos(alpha), 0.0, V * np.sin(alpha)), density=1.225)
    nu, nv = o.step_bound
    lat = rectangular_wing(20.0, nu, nv)
    dt = 1.0 / (nu * V)
    still = lambda t: [uv.SurfaceState()]  # noqa: E731
    sizes, times = [], []
    for rows in o.step_wake_rows:
        te = uv.lattice_geometry(lat).nodes[lat.te_nodes]
        nodes = te[None] + (uv.wake_row_distances(rows)[:, None, None] * V * dt) * np.array(
            [np.cos(alpha), 0.0, np.sin(alpha)]
        )
        wake = uv.Wake(nodes=nodes, gamma=np.full((rows, len(lat.te_rings)), 0.1))
        gamma0 = np.full(lat.n_rings, 0.1)

        def run(k, wake=wake, gamma0=gamma0):
            return uv.simulate_uvlm(lat, flight, still, k, uv.UVLMOptions(dt=dt), restart=(wake, gamma0))

        run(1)
        sizes.append(rows * len(lat.te_rings))
        # the marginal cost of a step in a running simulation: setup (geometry, AIC factor) differenced out
        times.append(max((_best(lambda: run(6), o.repeat) - _best(lambda: run(1), o.repeat)) / 5.0, 1e-7))
    slope = float(np.polyfit(np.log(sizes), np.log(times), 1)[0])
    step_s = float(np.interp(10_000, sizes, times))

    imp = rectangular_wing(8.0, 8, 48, spacing=(Spacing.UNIFORM, Spacing.UNIFORM))
    dt = 1.0 / (8 * V)
    out = {}
    for wake_model in (uv.WakeModel.PRESCRIBED, uv.WakeModel.FREE):
        tic = time.perf_counter()
        res = uv.simulate_uvlm(imp, flight, still, o.impulsive_steps, uv.UVLMOptions(dt=dt, wake=wake_model))
        out[wake_model] = (time.perf_counter() - tic, res)
    lift = np.array([-np.sin(alpha), 0.0, np.cos(alpha)])
    q = 0.5 * flight.density * V**2 * 8.0
    CL = out[uv.WakeModel.PRESCRIBED][1].force @ lift / q
    CL_free = out[uv.WakeModel.FREE][1].force @ lift / q
    return {
        "kernel_segments_per_s": o.kernel_points * o.kernel_segments / t_kernel,
        "step_s": step_s,
        "scaling_exponent": slope,
        "step_wake_panels": sizes,
        "step_times_s": times,
        "step_bound_panels": lat.n_rings,
        "impulsive_prescribed_s": out[uv.WakeModel.PRESCRIBED][0],
        "impulsive_free_s": out[uv.WakeModel.FREE][0],
        "compile_s": compile_s,
        "impulsive_CL": CL.tolist(),
        "impulsive_CL_free": CL_free.tolist(),
        "impulsive_setup": {
            "AR": 8,
            "chord_m": 1.0,
            "panels": [8, 48],
            "alpha_deg": 5.0,
            "V": V,
            "dt": dt,
            "steps": o.impulsive_steps,
        },  # fmt: skip
        "reference_timings_s": {"PteraSoftware 5.1.0 prescribed": 20.0, "PteraSoftware 5.1.0 free": 46.0},
        "numpy_version": np.__version__,
        "machine": platform.machine(),
    }


@dataclass(frozen=True)
class RomBenchOptions:
    """Sizes of the wake-ROM benchmark."""

    steps: int = 2_000
    repeat: int = 3
    seed: int = 9


def bench_rom(options: RomBenchOptions = RomBenchOptions()) -> dict:
    """One step of the full linear wake model against its balanced truncation (the three-segment wing).

    The full model and the reduced order are those of ``pinflex verify rom`` (the smallest even
    order within 1% of the peak gain on the frequency grid). A step is
    ``y = C x + D b + D_bdot b_dot; x <- A x + B b`` with dense matrices; ``step_speedup`` is the
    ratio of the per-step times over ``steps`` random inputs.
    """
    from .aero import statespace as ss
    from .aero import uvlm as uv
    from .verify.rom import bending_modes, folding_wing

    o = options
    lat, joints = folding_wing()
    V, chord = 10.0, 0.3
    nu = lat.surfaces[0].panels[0][0]
    dt = chord / (nu * V)
    flight = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.225)
    modes = {si: bending_modes(a.beam) for si, a in enumerate(lat.surfaces)}
    full = ss.linearize(lat, flight, dt, 10 * nu, ss.generalized_force_outputs(lat, flight, modes=modes, joints=joints))
    bal = ss.balance(full)
    omega = np.concatenate([[0.0], np.geomspace(1e-3, np.pi, 80)]) / dt
    Gf = ss.frequency_response(full, omega)
    peak = max(np.linalg.norm(np.concatenate([g, full.D_bdot], axis=1), 2) for g in Gf)
    order = None
    for r in range(2, full.order // 10 + 1, 2):
        red = bal.reduce(r)
        Gr = ss.frequency_response(red, omega)
        if max(np.linalg.norm(a - b, 2) for a, b in zip(Gf, Gr)) / peak < 0.01:
            order = r
            break
    red = bal.reduce(order or full.order // 10)
    rng = np.random.default_rng(o.seed)
    b = rng.normal(size=(o.steps, full.B.shape[1]))
    bd = ss.discrete_rate(b, dt)
    t_full = _best(lambda: ss.simulate_linear(full, b, bd), o.repeat) / o.steps
    t_red = _best(lambda: ss.simulate_linear(red, b, bd), o.repeat) / o.steps
    return {
        "step_speedup": t_full / t_red,
        "full_step_s": t_full,
        "reduced_step_s": t_red,
        "order_full": full.order,
        "order_reduced": red.order,
        "inputs": full.B.shape[1],
        "outputs": full.C.shape[0],
        "numpy_version": np.__version__,
        "machine": platform.machine(),
    }


@dataclass(frozen=True)
class StabilityBenchOptions:
    """Sizes of the stability benchmark.

    Attributes
    ----------
    model : str or None
        The linearization's model file; default ``models/hale_wing.urdf`` at its flight speed.
    run_model : str or None
        The linear run's model file; default ``models/folding_wing.urdf`` with both folds moved from 0 to
        half a degree over 0.2 s from t = 0.05 s.
    steps : int
        Steps of the runs compared (nonlinear and ``--aero rom``).
    repeat : int
    """

    model: str | None = None
    run_model: str | None = None
    steps: int = 80
    repeat: int = 3


def _half_degree_fold_model():
    """The main job with its folds moved by half a degree (a small perturbation about where it flies)."""
    from pathlib import Path

    from . import assembly as asm
    from . import io

    path = Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf"
    text = path.read_text().replace(
        'from="0" to="60" start="0" duration="1"', 'from="0" to="0.5" start="0.05" duration="0.2"'
    )
    return asm.build_system(io.loads_model(text, str(path)))


def bench_stability(options: StabilityBenchOptions = StabilityBenchOptions()) -> dict:
    """One linearization with its eigen-analysis (strip theory and the lattice), and a linear run's step
    against the nonlinear one on the same run.

    ``linear_step_speedup`` is the nonlinear coupled step's wall time (:func:`pinflex.sim.step`, the
    steps after the static start) over the ``--aero rom`` run's (its march, per step), both over
    ``steps`` steps of the same run; ``rom_increment_error_rel`` is the largest difference of their
    hinge torques' and root bending moment's changes from t = 0, over the nonlinear change.
    """
    from pathlib import Path

    from . import assembly as asm
    from . import io, sim
    from .sim import linear as ln
    from .sim import stability as sb

    o = options
    path = Path(o.model) if o.model else Path(__file__).resolve().parents[1] / "models" / "hale_wing.urdf"
    system = asm.build_system(io.load_model(path))
    speed = float(np.linalg.norm(system.spec.flight.velocity))
    direction = np.asarray(system.spec.flight.velocity, dtype=float) / speed
    strip = sb.StabilityOptions()
    lattice = sb.StabilityOptions(aero=sb.StabilityAero.UVLM)
    t_strip = _best(lambda: sb.linearize(system, strip, speed * direction).eigenvalues(speed), o.repeat)
    lin = sb.linearize_lattice(system, lattice, speed, direction)
    t_lattice = _best(lambda: sb.linearize_lattice(system, lattice, speed, direction).eigenvalues(), 1)
    run = asm.build_system(io.load_model(o.run_model)) if o.run_model else _half_degree_fold_model()
    options = sim.SimulationOptions(t_end=o.steps * 0.005)
    model = sim.build_model(run, options)
    state = sim.initial_state(model)
    histories = [[float(state.record.root_bending_moment), *state.record.torques[model.driven_v]]]
    t0 = time.perf_counter()
    for _ in range(model.n_steps):
        state, rec = sim.step(model, state)
        histories.append([float(rec.root_bending_moment), *rec.torques[model.driven_v]])
    t_nonlinear = (time.perf_counter() - t0) / model.n_steps
    rom_model = sim.build_model(run, sim.SimulationOptions(t_end=options.t_end, aero_model=sim.AeroModel.ROM))
    t0 = time.perf_counter()
    rom = ln.linear_run_model(rom_model, sim.initial_state(rom_model))
    t_build = time.perf_counter() - t0
    ln.linear_histories(rom, 2)  # the march compiled (or loaded from the cache) before it is timed
    walls, y = [], None
    for _ in range(o.repeat):
        _, y, wall = ln.linear_histories(rom, model.n_steps)
        walls.append(wall / model.n_steps)
    t_rom = min(walls)
    nl = np.array(histories)
    out = rom.outputs
    tau = y[:, out["torques"]][:, model.driven_v]
    lin_hist = np.column_stack([y[:, out["root_moment"]][:, 0], tau])
    change = nl - nl[0]
    err = float(
        max(np.abs(lin_hist[:, k] - change[:, k]).max() / np.abs(change[:, k]).max() for k in range(nl.shape[1]))
    )
    return {
        "linearization_strip_s": t_strip,
        "linearization_uvlm_s": t_lattice,
        "linearization_model": system.spec.name,
        "linearization_speed_m_s": speed,
        "linearization_coordinates": lin.n,
        "linearization_rings": lin.panels,
        "linearization_states_uvlm": int(lin.step_matrix.shape[0]),
        "linear_step_speedup": t_nonlinear / t_rom,
        "nonlinear_step_s": t_nonlinear,
        "rom_step_s": t_rom,
        "rom_build_s": t_build,
        "rom_wake_states": rom.wake_order,
        "full_wake_states": rom.wake_order_full,
        "rom_increment_error_rel": err,
        "run_model": run.spec.name,
        "run_steps": model.n_steps,
        "numpy_version": np.__version__,
        "machine": platform.machine(),
    }


@dataclass(frozen=True)
class ThreadsBenchOptions:
    """Sizes of the thread-policy benchmark (``pinflex bench threads``)."""

    works: tuple = (10_000, 30_000, 100_000, 300_000, 1_000_000, 3_000_000)
    """Target-segment pairs of the Biot-Savart kernels' calls."""
    sections: tuple = (32, 64, 128, 256, 512, 1024, 2048, 4096)
    """Sections of the section kernel's calls."""
    gain: float = 1.05
    """The speedup of the process's threads over one from which a kernel counts as paying for its threads
    (``pays_from``, to compare with :data:`pinflex.kernels.threads.PARALLEL_WORK`)."""
    repeat: int = 20
    seed: int = 3


def _kernel_calls(kernel: str, size: int, rng) -> Callable[[], object]:
    """One call of ``kernel`` through its public entry with ``size`` of work (:data:`PARALLEL_WORK`'s units)."""
    from .aero import biot_savart as bs

    if kernel == "sections":
        d0 = np.ascontiguousarray(np.broadcast_to([0.0, 0.0, 0.0, 0.1, 0.0, 0.0], (size, 6)))
        qa, qb = (np.ascontiguousarray(0.1 * rng.standard_normal((size, 6))) for _ in range(2))
        lam = rng.uniform(size=size)
        return lambda: el.section_batch(d0, qa, qb, lam, sigma_q=False)
    S = 1000
    P = max(1, size // S)
    x = rng.standard_normal((P, 3))
    if kernel == "rows_velocity":
        R, N = 20, 26  # 20 rows of 25 spanwise and 26 streamwise segments: about 1,000 segments
        nodes = np.stack([np.column_stack([np.full(N, 1.0 + 0.1 * r), np.linspace(-2, 2, N), np.zeros(N)])
                          for r in range(R)])  # fmt: skip
        ends = np.column_stack([np.arange(N - 1), np.arange(1, N)])
        sg, cg = rng.standard_normal((R, N - 1)), rng.standard_normal((R - 1, N))
        return lambda: bs.rows_velocity(x, nodes, sg, cg, ends, 1e-3)
    A, B = rng.standard_normal((S, 3)), rng.standard_normal((S, 3))
    if kernel == "normalwash":
        nrm = np.tile([0.0, 0.0, 1.0], (P, 1))
        own = np.column_stack([np.arange(S) % 50, np.full(S, -1)])
        sign = np.ones((S, 2))
        return lambda: bs.segment_normalwash_matrix(x, nrm, A, B, own, sign, 50, 1e-3)
    g = rng.standard_normal(S)
    return lambda: bs.segment_velocity(x, A, B, g, 1e-3)


def bench_threads(options: ThreadsBenchOptions = ThreadsBenchOptions()) -> dict:
    """Each parallel kernel on one thread and on the process's threads, over sizes of work; the sizes from
    which the threads pay (``gain``), against the policy's :data:`pinflex.kernels.threads.PARALLEL_WORK`.

    Returns ``kernels`` (name -> sizes, one-thread and many-thread seconds, speedups,
    ``pays_from``), ``threads`` and ``parallel_work`` (the thresholds in use).
    """
    from .kernels import threads as policy

    rng = np.random.default_rng(options.seed)
    many = policy.threads()
    out = {}
    for kernel in policy.PARALLEL_WORK:
        sizes = options.sections if kernel == "sections" else options.works
        rows = {"sizes": list(sizes), "one_s": [], "many_s": [], "speedup": []}
        for size in sizes:
            call = _kernel_calls(kernel, size, rng)
            call()
            with policy.forced_threads(1):
                one = _best(call, options.repeat)
            with policy.forced_threads(many):
                par = _best(call, options.repeat)
            rows["one_s"].append(one)
            rows["many_s"].append(par)
            rows["speedup"].append(one / par)
        pays = [s for s, g in zip(sizes, rows["speedup"]) if g >= options.gain]
        rows["pays_from"] = pays[0] if pays and many > 1 else None
        out[kernel] = rows
    return {"threads": many, "gain": options.gain, "parallel_work": dict(policy.PARALLEL_WORK), "kernels": out,
            "machine": platform.processor() or platform.machine()}  # fmt: skip


@dataclass(frozen=True)
class ContentionBenchOptions:
    """The contention benchmark (``pinflex bench contention``): the default run idle and under load."""

    model: str | None = None
    """The model file; ``None``: the shipped default model (``models/folding_wing.urdf``)."""
    repeat: int = 3
    """Runs of each setting, idle and loaded, alternating (the medians are compared)."""
    competitors: int | None = None
    """CPU-bound competing processes; ``None``: one per core the process may run on."""
    t_end: float | None = None
    """s: the runs' length; ``None``: the model's default run."""


_TIMED_RUN = """
import json, sys, time
from pinflex import assembly as asm, io, sim
system = asm.build_system(io.load_model(sys.argv[1]))
sim.simulate(system, sim.SimulationOptions(t_end=0.05))  # the kernels loaded, the route built
options = sim.SimulationOptions() if sys.argv[2] == "default" else sim.SimulationOptions(t_end=float(sys.argv[2]))
t0 = time.perf_counter()
res = sim.simulate(system, options)
print(json.dumps({"wall_s": time.perf_counter() - t0, "t_end": res.summary["t_end"]}))
"""


def _timed_default_run(model: str, threads: int | None, t_end: float | None = None) -> float:
    """Wall time (s) of the model's default run (or one ``t_end`` long) in a fresh process with
    ``PINFLEX_THREADS`` (``None``: unset)."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env.pop("PINFLEX_THREADS", None)
    if threads is not None:
        env["PINFLEX_THREADS"] = str(threads)
    length = "default" if t_end is None else repr(float(t_end))
    out = subprocess.run([sys.executable, "-c", _TIMED_RUN, model, length], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"bench contention: the timed run failed:\n{out.stderr[-2000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["wall_s"])


def bench_contention(options: ContentionBenchOptions = ContentionBenchOptions()) -> dict:
    """The default run idle and with CPU-bound competing processes, for the default thread setting and for one
    thread, alternating in one benchmark run; ``slowdown_under_load`` is the loaded over the idle median wall
    time of the default setting (``slowdown_under_load_one_thread`` that of one thread)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from .kernels import threads as policy

    model = options.model or str(Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n_comp = cores if options.competitors is None else int(options.competitors)
    settings = {"default": None, "one_thread": 1}
    idle = {k: [] for k in settings}
    loaded = {k: [] for k in settings}
    for _ in range(options.repeat):
        for name, threads in settings.items():
            idle[name].append(_timed_default_run(model, threads, options.t_end))
        burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n_comp)]
        try:
            for name, threads in settings.items():
                loaded[name].append(_timed_default_run(model, threads, options.t_end))
        finally:
            for b in burners:
                b.kill()
            for b in burners:
                b.wait()
    med = {k: (float(np.median(idle[k])), float(np.median(loaded[k]))) for k in settings}
    return {
        "model": model,
        "t_end": options.t_end,
        "cores": cores,
        "competitors": n_comp,
        "threads_default": policy.default_threads(),
        "idle_s": idle,
        "loaded_s": loaded,
        "idle_median_s": {k: v[0] for k, v in med.items()},
        "loaded_median_s": {k: v[1] for k, v in med.items()},
        "slowdown_under_load": med["default"][1] / med["default"][0],
        "slowdown_under_load_one_thread": med["one_thread"][1] / med["one_thread"][0],
        "idle_default_over_one_thread": med["default"][0] / med["one_thread"][0],
    }


@dataclass(frozen=True)
class SweepBenchOptions:
    """The sweep benchmark (``pinflex bench sweep``): one sweep on one worker and on several."""

    model: str | None = None
    """The model file; ``None``: the shipped default model (``models/folding_wing.urdf``)."""
    points: int = 12
    """Points of the swept run (``fold1.to`` from 0 to 60 degrees), at least 8."""
    t_end: float = 0.4
    """s: each point's simulated time."""
    workers: int = 2
    """Workers of the parallel sweep."""
    loaded: bool = True
    """Also run both sweeps with a CPU-bound competing process per core."""


def _burners(n: int) -> list:
    import subprocess
    import sys

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _stop(burners: list) -> None:
    for b in burners:
        b.kill()
    for b in burners:
        b.wait()


def bench_sweep(options: SweepBenchOptions = SweepBenchOptions()) -> dict:
    """The same simulate sweep (``options.points`` values of ``fold1.to``, each run ``t_end`` long) on one
    local worker with every core's threads (serially) and on ``options.workers`` workers of one thread
    each, in one benchmark run, idle (and with a CPU-bound process per core where ``options.loaded``).

    ``parallel_speedup`` is the serial over the parallel wall time of the points (each sweep's cluster
    start, reported as ``cluster_start_s``, left out: it does not grow with the sweep);
    ``parallel_speedup_with_start`` counts it in.
    """
    import os
    import tempfile
    from pathlib import Path

    from . import sweep as sw

    if options.points < 8:
        raise sw.SweepError(f"bench sweep: --points {options.points}: at least 8")
    model = options.model or str(Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf")
    params = (sw.parse_parameter(f"fold1.to=0:60:{options.points}"), sw.parse_parameter(f"t_end={options.t_end!r}"))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

    def one(workers: int) -> dict:
        with tempfile.TemporaryDirectory(prefix="pinflex-bench-sweep-") as out:
            s = sw.run_sweep(model, sw.SweepOptions(sw.RunKind.SIMULATE, params, out, workers=workers,
                                                     progress=False)).summary()  # fmt: skip
        if s["failed"]:
            raise RuntimeError(f"bench sweep: a point failed: {s['failed'][0]['reason']}")
        return {"wall_s": s["wall_s"], "cluster_start_s": s["cluster_start_s"],
                "points_s": s["wall_s"] - s["cluster_start_s"], "threads_per_worker": s["threads_per_worker"]}  # fmt: skip

    one(options.workers)  # numba's cache written by the workers, the files in the page cache
    idle = {"serial": one(1), "parallel": one(options.workers)}
    data = {
        "model": model,
        "points": options.points,
        "t_end": options.t_end,
        "cores": cores,
        "workers": options.workers,
        "serial": idle["serial"],
        "parallel": idle["parallel"],
        "parallel_speedup": idle["serial"]["points_s"] / idle["parallel"]["points_s"],
        "parallel_speedup_with_start": idle["serial"]["wall_s"] / idle["parallel"]["wall_s"],
        "per_point_s": idle["parallel"]["points_s"] / options.points,
    }
    if options.loaded:
        burners = _burners(cores)
        try:
            busy = {"serial": one(1), "parallel": one(options.workers)}
        finally:
            _stop(burners)
        data |= {
            "loaded_serial": busy["serial"],
            "loaded_parallel": busy["parallel"],
            "parallel_speedup_loaded": busy["serial"]["points_s"] / busy["parallel"]["points_s"],
        }
    return data


@dataclass(frozen=True)
class CoupledBenchOptions:
    """The aircraft-size benchmark (``pinflex bench coupled``): the coupled step against panel count."""

    model: str | None = None
    """The model file; ``None``: the shipped full configuration (``models/folding_aircraft.urdf``)."""
    steps: int = 8
    """Steps of the default run timed at each size (after its static start; the first step left out)."""
    scales: tuple = (0.5, 0.7071, 1.0)
    """Factors on every surface's chordwise and spanwise panel counts (the model's own at 1): panel
    counts over a range of ``(max / min)^2``, at least 4."""


_COUPLED_RUN = """
import json, resource, sys, time
from dataclasses import replace
from pinflex import assembly as asm, io, sim

def peak_kib():  # this process's own peak (VmHWM: ru_maxrss would keep the forking parent's)
    try:
        with open("/proc/self/status") as fh:
            return float(next(line.split()[1] for line in fh if line.startswith("VmHWM:")))
    except (OSError, StopIteration):
        return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)

path, steps = sys.argv[1], int(sys.argv[2])
text = sys.stdin.read()
rss_imported = peak_kib()
t0 = time.perf_counter()
system = asm.build_system(io.loads_model(text, path))
stamps = []
options = sim.SimulationOptions()
options = replace(options, t_end=steps * options.dt)
res = sim.simulate(system, options, observer=lambda snapshot: stamps.append(time.perf_counter()))
s = res.summary
print(json.dumps({"start_s": stamps[0] - t0, "step_s": (stamps[-1] - stamps[1]) / (len(stamps) - 2),
                  "steps": len(stamps) - 1, "dt": s["dt"], "wake_rows": s["wake_rows"],
                  "stopped_because": s["stopped_because"],
                  "rss_imported_MiB": rss_imported / 1024.0,
                  "peak_rss_MiB": peak_kib() / 1024.0}))
"""


def scaled_panels(text: str, path: str, scale: float) -> tuple[str, int, int]:
    """The model text with every surface's panel counts times ``scale`` (rounded, at least 1), its panel
    count and its spanwise panels (the wake's width in rings)."""
    from defusedxml import ElementTree as SafeET

    from . import sweep as sw

    root = SafeET.fromstring(text)
    values, panels, span = {}, 0, 0
    for surface in root.iter():
        if isinstance(surface.tag, str) and surface.tag.endswith("}surface"):
            c = max(1, round(int(surface.get("chordwise")) * scale))
            n = max(1, round(int(surface.get("spanwise")) * scale))
            name = surface.get("name")
            values[f"{name}.chordwise"], values[f"{name}.spanwise"] = c, n
            panels, span = panels + c * n, span + n
    new, _ = sw.point_model_text(text, path, values)
    return new, panels, span


def bench_coupled(options: CoupledBenchOptions = CoupledBenchOptions()) -> dict:
    """The full configuration's default run at several panel counts, each in a fresh process: its coupled
    step's wall time (the mean over ``options.steps`` steps after the first, the wake at its full length
    from the static start), steps per second and realtime factor, peak memory, and the growth of the
    step's cost with panel count (``scaling_exponent``: the slope of ``log step_s`` on ``log panels``).

    The figures of the model's own panel counts are the top-level ``steps_per_s``, ``realtime_factor``,
    ``peak_rss_MiB`` and ``panels``.
    """
    import json
    import subprocess
    import sys
    from pathlib import Path

    from . import sweep as sw

    if options.steps < 3:
        raise sw.SweepError(f"bench coupled: --steps {options.steps}: at least 3 (the first is left out)")
    model = options.model or str(Path(__file__).resolve().parents[1] / "models" / "folding_aircraft.urdf")
    text = Path(model).read_text()
    sizes = []
    for scale in sorted(options.scales):
        scaled, panels, span = scaled_panels(text, model, scale)
        out = subprocess.run([sys.executable, "-c", _COUPLED_RUN, model, str(options.steps)], input=scaled,
                             capture_output=True, text=True)  # fmt: skip
        if out.returncode != 0:
            raise RuntimeError(f"bench coupled: the run at scale {scale} failed:\n{out.stderr[-2000:]}")
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r |= {"scale": scale, "panels": panels, "wake_rings": r["wake_rows"] * span,
              "steps_per_s": 1.0 / r["step_s"], "realtime_factor": r["dt"] / r["step_s"]}  # fmt: skip
        sizes.append(r)
    panels = np.array([r["panels"] for r in sizes], dtype=float)
    cost = np.array([r["step_s"] for r in sizes])
    own = next((r for r in sizes if r["scale"] == 1.0), sizes[-1])
    return {
        "model": model,
        "panels": own["panels"],
        "wake_rings": own["wake_rings"],
        "steps_per_s": own["steps_per_s"],
        "realtime_factor": own["realtime_factor"],
        "step_s": own["step_s"],
        "start_s": own["start_s"],
        "peak_rss_MiB": own["peak_rss_MiB"],
        "scaling_exponent": float(np.polyfit(np.log(panels), np.log(cost), 1)[0]),
        "panel_range": float(panels.max() / panels.min()),
        "sizes": sizes,
    }


@dataclass(frozen=True)
class FirstRunBenchOptions:
    """The first-run benchmark (``pinflex bench first-run``): the default run after an empty cache."""

    model: str | None = None
    """The model file; ``None``: the shipped default model (``models/folding_wing.urdf``)."""
    warm_runs: int = 2
    """Warm runs after the first (the median is compared)."""


def _timed_command(args: list, env: dict) -> tuple[float, dict]:
    """Wall time (s) of ``python -m pinflex.cli ARGS`` in a fresh process, and its ``summary.json``."""
    import json
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="pinflex-bench-run-") as out:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pinflex.cli", *args, "--out", out, "--no-plots"], env=env,
                              capture_output=True, text=True)  # fmt: skip
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"bench first-run: the run failed:\n{done.stderr[-2000:]}")
        return wall, json.loads((Path(out) / "summary.json").read_text())


def bench_first_run(options: FirstRunBenchOptions = FirstRunBenchOptions()) -> dict:
    """``pinflex simulate`` of the default run in a fresh process with an empty numba cache and an empty route
    cache (what the first run after installing does: compile the kernels, build the routes), then warm
    runs in fresh processes on the caches it filled. ``first_run_s`` and ``warm_run_s`` are the whole
    commands' wall times (import, compilation, set-up and the run); ``first_run_excess_s`` their
    difference, what the first run waits for."""
    import os
    import tempfile
    from pathlib import Path

    model = options.model or str(Path(__file__).resolve().parents[1] / "models" / "folding_wing.urdf")
    with tempfile.TemporaryDirectory(prefix="pinflex-bench-cache-") as cache:
        env = dict(
            os.environ, NUMBA_CACHE_DIR=str(Path(cache) / "numba"), PINFLEX_CACHE_DIR=str(Path(cache) / "routes")
        )
        first, s_first = _timed_command(["simulate", model], env)
        warm = [_timed_command(["simulate", model], env) for _ in range(max(1, options.warm_runs))]
    warm_s = float(np.median([w for w, _ in warm]))
    return {
        "model": model,
        "first_run_s": first,
        "warm_run_s": warm_s,
        "warm_runs_s": [w for w, _ in warm],
        "first_run_excess_s": first - warm_s,
        "first_run_simulate_wall_s": s_first["wall_s"],
        "warm_run_simulate_wall_s": float(np.median([s["wall_s"] for _, s in warm])),
    }
