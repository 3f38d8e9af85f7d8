"""The ``pinflex`` command (``docs/design.md`` section 5). Every study writes JSON with ``--json PATH``
and figures with ``--plot PATH``; the JSON keys named by the issues are a stable contract."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .errors import InputError, InputWarning


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _write_json(data: dict, path: str | None) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as f:
            json.dump(data, f, indent=1, allow_nan=False)


def _verify_exit(data: dict, study: str) -> int:
    """Exit status of `pinflex verify <study>`: 1 when a gate of ``data["checks"]`` fails (listed on stderr)."""
    from .verify.gates import exit_status

    return exit_status(data, f"pinflex verify {study}")


def _cmd_verify_element(args: argparse.Namespace) -> int:
    from .verify.element import ElementStudyOptions, plot_element_study, run_element_study

    opts = ElementStudyOptions(directions_per_geometry=args.directions, oracle=not args.no_oracle)
    result = run_element_study(opts, progress=lambda msg: print(f"[verify element] {msg}", file=sys.stderr))
    data = result.to_json()
    _write_json(data, args.json)
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_element_study(result, args.plot)
    summary = data["summary"]
    print(f"pinflex verify element: {data['n_cases']} cases in {result.wall_s:.1f} s")
    print("  paper case slopes:", ", ".join(f"N={n}: {s:.3f}" for n, s in data["paper_case"]["slopes"].items()))

    def fmt(v):
        if v["min"] is None:
            return "below round-off"
        return f"[{v['min']:.3f}, {v['max']:.3f}]" + (
            f" ({v['below_round_off']} at round-off)" if v["below_round_off"] else ""
        )

    print("  slope ranges over all cases (lead: parity-resolved leading part; plain: raw error)")
    for q in ("d", "sigma", "d_action", "sigma_action"):
        for key in (f"{q}_slopes", f"{q}_slopes_plain"):
            row = summary[key]
            print(f"  {key:25s} " + "  ".join(f"N={n}: {fmt(v)}" for n, v in row.items()))
    print(f"  rigid_reference_max_error          {data['rigid_reference_max_error']:.2e}")
    print(f"  endpoint_identity_max_error        {data['endpoint_identity_max_error']:.2e}")
    if not args.no_oracle:
        print(f"  oracle_max_coefficient_difference  {data['oracle_max_coefficient_difference']:.2e} (relative)")
    if args.json:
        print(f"  JSON: {args.json}")
    if args.plot:
        print(f"  plot: {args.plot}")
    return _verify_exit(data, "element")


def _cmd_verify_beam(args: argparse.Namespace) -> int:
    from .verify.beam import BeamStudyOptions, plot_beam_study, run_beam_study

    data = run_beam_study(BeamStudyOptions(), progress=lambda msg: print(f"[verify beam] {msg}", file=sys.stderr))
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_beam_study(data, args.plot)
    hist = data.pop("_histories")
    data["tip_histories"] = {k: np.asarray(v).tolist() for k, v in hist.items()}
    _write_json(data, args.json)
    print(f"pinflex verify beam ({data['wall_s']:.0f} s)")
    for r in data["elastica"]:
        print(
            f"  elastica k={r['k']:<4g} w/L {r['w_over_L']:.6f} (ref {r['w_ref']:.6f})  u/L {r['u_over_L']:.6f} (ref {r['u_ref']:.6f})"
        )
    print(f"  end_moment_circle_error  {data['end_moment_circle_error']:.2e}")
    b, b8 = data["bend45"], data["bend45_8"]
    print(
        f"  bend45 ({b['elements']} el)  radial {b['radial']:.3f}  tangential {b['tangential']:.3f}  out of plane {b['out_of_plane']:.3f}"
    )
    print(
        f"  bend45_8          radial {b8['radial']:.3f}  tangential {b8['tangential']:.3f}  out of plane {b8['out_of_plane']:.3f}"
    )
    fr = data["frequencies_hz"]
    print(f"  frequencies 15 el {np.round(fr['15'], 3).tolist()}  converged {np.round(fr['converged'], 3).tolist()} Hz")
    print(f"  energy_drift {data['energy_drift']:.2e}   rigid_limit_rel_error {data['rigid_limit_rel_error']:.2e}")
    print("  mesh_convergence " + ", ".join(f"{k}: {v:.2e}" for k, v in data["mesh_convergence"].items()))
    return _verify_exit(data, "beam")


def _cmd_verify_manifold(args: argparse.Namespace) -> int:
    from .verify.manifold import run_manifold_study

    data = run_manifold_study()
    _write_json(data, args.json)
    ex = data["exact_condensation"]
    print(f"pinflex verify manifold ({data['wall_s']:.1f} s, {data['fixture']})")
    print(f"  c2 {data['c2']:.2e}  c3 {data['c3']:.2e}  denominators {np.array(data['closure_denominators'])}")
    print(f"  potential_consistency_max_rel {data['potential_consistency_max_rel']:.2e}")
    print(
        f"  distance to exact condensation: slopes H2 {ex['slopes']['H2']:.2f} (expected 3), H2+H3 {ex['slopes']['H2+H3']:.2f} (expected at least 4)"
    )
    return _verify_exit(data, "manifold")


def _cmd_verify_cantilever(args: argparse.Namespace) -> int:
    from .reduction import CondensedBasisKind
    from .verify.cantilever import CantileverStudyOptions, plot_cantilever_study, run_cantilever_study

    opts = CantileverStudyOptions(
        follower=args.load == "follower",
        reference_elements=args.reference_elements,
        reduced_elements=args.reduced_elements,
        condensed=args.condensed,
        condensed_basis=CondensedBasisKind(args.condensed_basis),
    )
    data = run_cantilever_study(
        opts, csv_dir=args.csv_dir, progress=lambda m: print(f"[verify cantilever] {m}", file=sys.stderr)
    )
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_cantilever_study(data, args.plot)
    _write_json(data, args.json)
    print(f"pinflex verify cantilever ({data['wall_s']:.0f} s, {data['fixture']['load']} load)")
    for c in data["cases"]:
        print(
            f"  eta {c['eta']:.2f}  e2 "
            + "  ".join(f"{k} {v:.4f}" for k, v in c["e2"].items())
            + "   eA "
            + "  ".join(f"{k} {v:.4f}" for k, v in c["eA"].items())
        )
    for key in ("paper4", "all5"):
        print(f"  mean e2 {key}: " + "  ".join(f"{k} {v:.4f}" for k, v in data["mean_e2"][key].items()))
    print("  step_cost_ratio " + "  ".join(f"{k} {v:.1f}" for k, v in data["step_cost_ratio"].items()))
    return _verify_exit(data, "cantilever")


def _cmd_bench_beam(args: argparse.Namespace) -> int:
    from .bench import BeamBenchOptions, bench_beam

    data = bench_beam(BeamBenchOptions(n_elements=args.n_elements, repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench beam: assembly_speedup {data['assembly_speedup']:.1f}x ({data['n_elements']} elements, "
        f"vectorized vs per-element loop), scaling_exponent {data['scaling_exponent']:.3f}"
    )
    return 0


def _cmd_verify_attachment(args: argparse.Namespace) -> int:
    from .verify.attachment import AttachmentStudyOptions, run_attachment_study

    data = run_attachment_study(AttachmentStudyOptions(cases=args.cases, seed=args.seed))
    _write_json(data, args.json)
    print(f"pinflex verify attachment ({data['wall_s']:.1f} s, {data['n_random_cases']} random cases)")
    print(f"  reference_identity_max_error {data['reference_identity_max_error']:.2e} m")
    print(f"  duality_max_rel_error {data['duality_max_rel_error']:.2e} (sliding attachment included)")
    print(
        f"  jacobian_fd_max_rel_error {data['jacobian_fd_max_rel_error']:.2e}  "
        + "  ".join(f"{k} {v:.1e}" for k, v in data["jacobian_fd_by_quantity"].items())
    )
    print(
        f"  normal_orientation_ok {data['normal_orientation_ok']}  station_bound_holds {data['station_bound_holds']}  "
        f"min_norm_point_residual {data['min_norm_point_residual']:.2e}"
    )
    return _verify_exit(data, "attachment")


def _cmd_bench_attachment(args: argparse.Namespace) -> int:
    from .bench import AttachmentBenchOptions, bench_attachment

    data = bench_attachment(AttachmentBenchOptions(n_points=args.n_points, n_loop=args.n_loop, repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench attachment: speedup {data['speedup']:.1f}x ({data['n_points']} points with Jacobians in one "
        f"call, {data['batched_s'] * 1e3:.1f} ms, against a per-point loop)"
    )
    return 0


def _cmd_verify_aero(args: argparse.Namespace) -> int:
    from .verify.aero import AeroStudyOptions, plot_aero_study, run_aero_study

    data = run_aero_study(AeroStudyOptions(), progress=lambda m: print(f"[verify aero] {m}", file=sys.stderr))
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_aero_study(data, args.plot)
    _write_json(data, args.json)
    print(f"pinflex verify aero ({data['wall_s']:.1f} s)")
    for r in data["steady"]:
        print(
            f"  steady AR {r['AR']:g} alpha {r['alpha_deg']:g}: CL {r['CL']:.5f}, CL_alpha {r['CL_alpha']:.4f} "
            f"({100 * r['rel_error_vs_reference']:+.2f}% against {data['steady_reference']['values'][str(int(r['AR']))]:.4f})"
        )
    print(f"  Wagner: max |CL/CL_ss - phi(s)| for s >= 2: {data['wagner']['max_abs_error_s_ge_2']:.4f}")
    for r in data["theodorsen"]:
        print(
            f"  Theodorsen k {r['k']}: amplitude ratio {r['amplitude_ratio']:.4f}, phase error {r['phase_error_deg']:+.2f} deg"
        )
    print(f"  Küssner: max |CL/CL_ss - psi(s)| for s >= 2: {data['kussner_max_abs_error']:.4f}")
    for r in data["sears"]:
        print(
            f"  Sears k {r['k']}: amplitude ratio {r['amplitude_ratio']:.4f}, phase error {r['phase_error_deg']:+.2f} deg"
        )
    print(
        f"  bernoulli_vs_kp_rigid {data['bernoulli_vs_kp_rigid']:.1e}, deformed {data['bernoulli_vs_kp_deformed']:.3f}; "
        f"power_identity_rel_error {data['power_identity_rel_error']:.1e}"
    )
    return _verify_exit(data, "aero")


def _cmd_bench_uvlm(args: argparse.Namespace) -> int:
    from .bench import UVLMBenchOptions, bench_uvlm

    data = bench_uvlm(UVLMBenchOptions(repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench uvlm: kernel_segments_per_s {data['kernel_segments_per_s']:.3g}, step_s {data['step_s']:.3f} "
        f"({data['step_bound_panels']} bound, 10,000 wake panels), scaling_exponent {data['scaling_exponent']:.2f}"
    )
    print(
        f"  impulsive start (AR 8, 384 panels, 100 steps): prescribed {data['impulsive_prescribed_s']:.2f} s, "
        f"free {data['impulsive_free_s']:.2f} s (compile_s {data['compile_s']:.1f}); final CL {data['impulsive_CL'][-1]:.4f}"
    )
    return 0


def _cmd_verify_rom(args: argparse.Namespace) -> int:
    from .verify.rom import RomStudyOptions, plot_rom_study, run_rom_study

    data = run_rom_study(RomStudyOptions(), progress=lambda m: print(f"[verify rom] {m}", file=sys.stderr))
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_rom_study(data, args.plot)
    _write_json(data, args.json)
    print(f"pinflex verify rom ({data['wall_s']:.1f} s, three-segment folding wing)")
    print(
        f"  order_full {data['order_full']}, order_reduced {data['order_reduced']} "
        f"({100 * data['reduced_fraction']:.1f}%), hinf_error_rel {data['hinf_error_rel']:.2e} <= bound_rel {data['bound_rel']:.2e}, "
        f"direct_preserved {data['direct_preserved']}"
    )
    print(
        f"  linear_vs_nonlinear_rel {data['linear_vs_nonlinear_rel']:.2e}, theodorsen_max_rel {data['theodorsen_max_rel']:.4f}, "
        f"output_aware_gain {data['output_aware_gain']:.2f}"
    )
    return _verify_exit(data, "rom")


def _cmd_verify_coupled(args: argparse.Namespace) -> int:
    from .verify.coupled import CoupledStudyOptions, plot_coupled_study, run_coupled_study

    o = CoupledStudyOptions(t_end=args.t_end, probe_time=min(0.5, args.t_end), dt_levels=args.dt_levels,
                            panel_levels=args.panel_levels, full_order=not args.no_full_order)  # fmt: skip
    if args.model:
        o = dataclasses.replace(o, model=args.model)
    data = run_coupled_study(o, progress=lambda m: print(f"[verify coupled] {m}", file=sys.stderr))
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_coupled_study(data, args.plot)
    _write_json(data, args.json)

    def fmt(x):
        return "n/a" if x is None else f"{x:.2f}"

    print(f"pinflex verify coupled ({data['wall_s']:.1f} s, {Path(data['model']).name})")
    print(f"  dt_order {fmt(data['dt_order'])}, panel_order {fmt(data['panel_order'])}, "
          f"default_error_rel {data['default_error_rel']:.2e}")  # fmt: skip
    if "route_vs_full_max_rel" in data:
        print(
            f"  route_vs_full_max_rel {data['route_vs_full_max_rel']:.2e}, route_cost_ratio {data['route_cost_ratio']:.2f}"
        )
    return _verify_exit(data, "coupled")


def _cmd_bench_stability(args: argparse.Namespace) -> int:
    from .bench import StabilityBenchOptions, bench_stability

    data = bench_stability(StabilityBenchOptions(model=args.model, steps=args.steps, repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench stability: one linearization with its eigenvalues {data['linearization_strip_s']:.3f} s (strip), "
        f"{data['linearization_uvlm_s']:.2f} s (uvlm, {data['linearization_states_uvlm']} states) on "
        f"{data['linearization_model']}; linear_step_speedup {data['linear_step_speedup']:.0f}x "
        f"({data['nonlinear_step_s'] * 1e3:.2f} ms -> {data['rom_step_s'] * 1e6:.1f} us per step, "
        f"{data['rom_wake_states']} of {data['full_wake_states']} wake states; increments within "
        f"{100 * data['rom_increment_error_rel']:.2f}% of the nonlinear run's)"
    )
    return 0


def _cmd_bench_threads(args: argparse.Namespace) -> int:
    from .bench import ThreadsBenchOptions, bench_threads

    data = bench_threads(ThreadsBenchOptions(repeat=args.repeat))
    _write_json(data, args.json)
    print(f"pinflex bench threads: {data['threads']} threads against one (speedup, per size of work)")
    for name, k in data["kernels"].items():
        pays = "never in this range" if k["pays_from"] is None else f"from {k['pays_from']:,}"
        cells = ", ".join(f"{size:,}: {g:.2f}" for size, g in zip(k["sizes"], k["speedup"]))
        print(f"  {name}: {cells}; {data['gain']:g}x {pays} (policy: from {data['parallel_work'][name]:,})")
    return 0


def _cmd_bench_contention(args: argparse.Namespace) -> int:
    from .bench import ContentionBenchOptions, bench_contention

    data = bench_contention(ContentionBenchOptions(model=args.model, repeat=args.repeat))
    _write_json(data, args.json)
    idle, busy = data["idle_median_s"], data["loaded_median_s"]
    print(
        f"pinflex bench contention ({data['cores']} cores, {data['competitors']} CPU-bound competitors): "
        f"slowdown_under_load {data['slowdown_under_load']:.2f} (default, {data['threads_default']} threads: "
        f"{idle['default']:.2f} s idle, {busy['default']:.2f} s loaded), one thread "
        f"{data['slowdown_under_load_one_thread']:.2f} ({idle['one_thread']:.2f} s, {busy['one_thread']:.2f} s)"
    )
    return 0


def _cmd_bench_sweep(args: argparse.Namespace) -> int:
    from .bench import SweepBenchOptions, bench_sweep

    data = bench_sweep(SweepBenchOptions(model=args.model, points=args.points, loaded=not args.idle_only))
    _write_json(data, args.json)
    ser, par = data["serial"], data["parallel"]
    line = (
        f"pinflex bench sweep ({data['points']} simulate points, {data['cores']} cores): parallel_speedup "
        f"{data['parallel_speedup']:.2f} ({ser['points_s']:.1f} s on 1 worker x {ser['threads_per_worker']} threads, "
        f"{par['points_s']:.1f} s on {data['workers']} x {par['threads_per_worker']}; cluster start "
        f"{par['cluster_start_s']:.1f} s; with it {data['parallel_speedup_with_start']:.2f})"
    )
    if "parallel_speedup_loaded" in data:
        line += f"; loaded {data['parallel_speedup_loaded']:.2f}"
    print(line)
    return 0


def _cmd_bench_coupled(args: argparse.Namespace) -> int:
    from .bench import CoupledBenchOptions, bench_coupled

    data = bench_coupled(CoupledBenchOptions(model=args.model, steps=args.steps))
    _write_json(data, args.json)
    print(
        f"pinflex bench coupled {Path(data['model']).name}: {data['panels']:,} panels, {data['wake_rings']:,} wake "
        f"rings: {data['steps_per_s']:.3g} steps/s (realtime factor {data['realtime_factor']:.3g}), peak memory "
        f"{data['peak_rss_MiB']:.0f} MiB, static start {data['start_s']:.1f} s; scaling_exponent "
        f"{data['scaling_exponent']:.2f} over {data['panel_range']:.1f}x the panels"
    )
    for r in data["sizes"]:
        print(f"  {r['panels']:>5} panels, {r['wake_rings']:>6} wake rings: step {r['step_s']:.3f} s, "
              f"{r['peak_rss_MiB']:.0f} MiB")  # fmt: skip
    return 0


def _cmd_bench_first_run(args: argparse.Namespace) -> int:
    from .bench import FirstRunBenchOptions, bench_first_run

    data = bench_first_run(FirstRunBenchOptions(model=args.model, warm_runs=args.warm_runs))
    _write_json(data, args.json)
    print(
        f"pinflex bench first-run: first_run_s {data['first_run_s']:.1f} (empty numba and route caches) against "
        f"{data['warm_run_s']:.1f} s warm: {data['first_run_excess_s']:.1f} s of compilation and set-up"
    )
    return 0


def _bench_threads_parsers(bench) -> None:
    """``pinflex bench threads``, ``contention``, ``sweep`` and ``coupled``."""
    p = bench.add_parser("threads", help="each parallel kernel on one thread and on the process's, over sizes")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--repeat", type=_positive_int, default=20, help="best of this many timings")
    p.set_defaults(func=_cmd_bench_threads)
    p = bench.add_parser("contention", help="the default run idle and with a CPU-bound process per core")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--model", metavar="MODEL", help="model file (default: the shipped default model)")
    p.add_argument("--repeat", type=_positive_int, default=3, help="runs of each setting, idle and loaded")
    p.set_defaults(func=_cmd_bench_contention)
    p = bench.add_parser("sweep", help="one simulate sweep on one local Dask worker and on two")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--model", metavar="MODEL", help="model file (default: the shipped default model)")
    p.add_argument("--points", type=_positive_int, default=12, help="points of the sweep (at least 8; default 12)")
    p.add_argument("--idle-only", action="store_true", help="skip the sweeps with a CPU-bound process per core")
    p.set_defaults(func=_cmd_bench_sweep)
    p = bench.add_parser("coupled", help="the full configuration's coupled step against panel count, and memory")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--model", metavar="MODEL", help="model file (default models/folding_aircraft.urdf)")
    p.add_argument("--steps", type=_positive_int, default=8, help="steps timed at each size (default 8; at least 3)")
    p.set_defaults(func=_cmd_bench_coupled)
    p = bench.add_parser("first-run", help="the default run with empty numba and route caches, then warm")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--model", metavar="MODEL", help="model file (default: the shipped default model)")
    p.add_argument("--warm-runs", type=_positive_int, default=2, help="warm runs after the first (default 2)")
    p.set_defaults(func=_cmd_bench_first_run)


def _bench_stability_parser(bench) -> None:
    """``pinflex bench stability``'s arguments."""
    p = bench.add_parser(
        "stability", help="one linearization with its eigenvalues; a --aero rom step against a nonlinear one"
    )
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--model", help="the linearization's model file (default models/hale_wing.urdf)")
    p.add_argument("--steps", type=_positive_int, default=80, help="steps of the compared runs (default 80)")
    p.add_argument("--repeat", type=_positive_int, default=3)
    p.set_defaults(func=_cmd_bench_stability)


def _cmd_bench_rom(args: argparse.Namespace) -> int:
    from .bench import RomBenchOptions, bench_rom

    data = bench_rom(RomBenchOptions(repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench rom: step_speedup {data['step_speedup']:.0f}x (order {data['order_full']} -> {data['order_reduced']}, "
        f"{data['full_step_s'] * 1e6:.1f} us -> {data['reduced_step_s'] * 1e6:.1f} us per step)"
    )
    return 0


def _cmd_verify_gust(args: argparse.Namespace) -> int:
    from .verify.gust import HINGE_CASES, GustStudyOptions, plot_gust_study, run_gust_study

    o = GustStudyOptions()
    if args.model:
        o = dataclasses.replace(o, model=args.model)
    if args.gradients:
        o = dataclasses.replace(o, gradients=tuple(args.gradients))
    if args.spring is not None:
        o = dataclasses.replace(o, spring_stiffness=args.spring)
    data = run_gust_study(o, progress=lambda m: print(f"[verify gust] {m}", file=sys.stderr))
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_gust_study(data, args.plot)
    _write_json(data, args.json)
    print(f"pinflex verify gust ({data['wall_s']:.1f} s, {Path(data['model']).name}, hinge {data['hinge']!r}, "
          f"spring {data['spring_stiffness_Nm_rad']:g} N m/rad)")  # fmt: skip
    print("  H (m)   W (m/s) " + "".join(f"  dM {c:>6} (N m)" for c in HINGE_CASES) + "   ratio free  ratio sprung")
    dM = data["peak_incremental_root_bending_moment_Nm"]
    for i, H in enumerate(data["gradients_m"]):
        print(f"  {H:5.3g}   {data['gust_velocity_m_s'][i]:7.3f} " + "".join(f"  {dM[c][i]:15.3f}" for c in HINGE_CASES)
              + f"   {data['alleviation_ratio']['free'][i]:10.3f}  {data['alleviation_ratio']['sprung'][i]:12.3f}")  # fmt: skip
    qs = data["quasi_steady"]
    print(f"  locked, longest gust: peak {qs['locked_peak_Nm']:.3f} N m against the quasi-steady {qs['increment_Nm']:.3f} N m "
          f"({qs['rel']:+.2%})")  # fmt: skip
    return _verify_exit(data, "gust")


def _verify_gust_parser(verify) -> None:
    """`pinflex verify gust`'s arguments."""
    p = verify.add_parser(
        "gust", help="gust load alleviation by a flared hinged wingtip: locked, free and sprung, several gradients"
    )
    p.add_argument("--model", help="model file (default: models/hinged_wingtip.urdf)")
    p.add_argument("--gradients", type=_positive_length, nargs="+", metavar="H",
                   help="gust gradients (m; default 0.5 1 2 4 8)")  # fmt: skip
    p.add_argument("--spring", type=_positive_stiffness, metavar="K",
                   help="the sprung hinge's stiffness (N m/rad; default 10)")  # fmt: skip
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.set_defaults(func=_cmd_verify_gust)


def _positive_seconds(text: str) -> float:
    """An argparse type: a positive, finite time in seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite number of seconds, got {text!r}")
    return value


def _number_type(accept, what: str):
    """An argparse type: a float for which ``accept(value)`` holds, else ``must be {what}``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (np.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


_positive_speed = _number_type(lambda v: v > 0, "a positive, finite speed in m/s")
_positive_length = _number_type(lambda v: v > 0, "a positive, finite length in m")
_finite_number = _number_type(lambda v: True, "a finite number")
_positive_stiffness = _number_type(lambda v: v > 0, "a positive, finite stiffness in N m/rad")


def _at_least_zero(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


_finite_degrees = _number_type(lambda v: abs(v) < 90, "an angle in degrees between -90 and 90")


def _non_negative_int(text: str) -> int:
    """An argparse type: an integer of at least 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {text!r}")
    return value


def _at_least_one(text: str) -> int:
    """An argparse type: an integer of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return value


def _output_problem(args: argparse.Namespace) -> str | None:
    """Why ``--out`` or ``--html`` cannot be written (checked before the run starts), or None."""
    from .sim.model import MAX_STEPS

    if args.dt > args.t_end:
        return f"--dt ({args.dt} s) is larger than --t-end ({args.t_end} s): the run would take no step"
    if args.t_end / args.dt > MAX_STEPS:
        return (f"--t-end {args.t_end} s over --dt {args.dt} s is {args.t_end / args.dt:.3g} steps, above the limit "
                f"of {MAX_STEPS:.0e}")  # fmt: skip
    for flag, value in (("--out", args.out), ("--html", args.html)):
        try:
            if value and Path(value).is_symlink() and not Path(value).exists():
                return f"{flag} {value}: a symbolic link to nothing"
            if value:
                Path(value).exists()
        except OSError as exc:  # a name too long, a loop of links
            return f"{flag} {value[:80]}{'...' if len(value) > 80 else ''}: cannot be used ({exc.strerror or exc})"
    try:
        return _path_problem(args)
    except OSError as exc:  # a device, a race
        return f"an output path cannot be used ({exc.strerror or exc}: {exc.filename})"


def _path_problem(args: argparse.Namespace) -> str | None:
    import os

    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            return f"--out {args.out}: exists and is not a folder"
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return f"--out {args.out}: cannot create the folder ({exc.strerror or exc})"
        if not os.access(out, os.W_OK | os.X_OK):
            return f"--out {args.out}: the folder is not writable"
    if args.html:
        html = Path(args.html)
        if html.is_dir():
            return f"--html {args.html}: is a folder, not a file"
        try:
            html.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return f"--html {args.html}: cannot create its folder ({exc.strerror or exc})"
        if not os.access(html.parent, os.W_OK | os.X_OK) or (html.exists() and not os.access(html, os.W_OK)):
            return f"--html {args.html}: cannot be written"
        if html.exists() and html.is_file() and not html.suffix.lower() in (".html", ".htm"):
            return f"--html {args.html}: exists and is not an HTML file (it would be overwritten)"
        taken = [Path(args.model)] + (
            [Path(args.out) / n for n in ("summary.json", "history.csv", "frames.npz")] if args.out else []
        )
        if any(html.resolve() == t.resolve() for t in taken):
            return f"--html {args.html}: is an input or another result of the run"
    return None


@contextlib.contextmanager
def _printed_warnings(prefix: str, bar=None):
    """Print each :class:`pinflex.errors.InputWarning` at once on stderr as ``prefix: warning: ...`` (above
    the progress bar), every time it is issued."""
    shown_before = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, InputWarning):
            return shown_before(message, category, filename, lineno, file, line)
        text = f"{prefix}: warning: {message}"
        if bar is not None:
            bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("always", InputWarning)
        warnings.showwarning = show
        yield


_SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143}  # 128 + the signal's number, as shells report it


def _cmd_simulate(args: argparse.Namespace) -> int:
    from . import assembly, io, sim, viz

    problem = _output_problem(args)
    if problem:
        print(f"pinflex simulate: {problem}", file=sys.stderr)
        return 2
    try:
        spec = io.load_model(args.model)
        system = assembly.build_system(spec)
        opts = sim.SimulationOptions(
            dt=args.dt, t_end=args.t_end, aero=not args.no_aero, gravity=not args.no_gravity,
            full_order=args.full_order, start=sim.StartKind(args.start),
            aero_model=sim.AeroModel(args.aero), rom_order=args.rom, gust=_gust_option(args, spec),
        )  # fmt: skip
    except InputError as exc:  # a model file, system or options that cannot run, named
        print(f"pinflex simulate: {exc}", file=sys.stderr)
        return 2
    with _sigterm_raises(), viz.MeshcatScene() if args.view else contextlib.nullcontext() as scene:
        if scene is not None:
            print(f"pinflex simulate: live view at {scene.url}, on this machine only", file=sys.stderr)
        try:
            return _run_and_report(args, spec.name, system, opts, scene)
        except _Terminated:  # after the run (during it, SIGTERM ends the run at a step boundary)
            return _SIGNAL_EXIT["SIGTERM"]


def _gust_option(args: argparse.Namespace, spec):
    """The ``--gust`` options as a :class:`pinflex.aero.gust.Gust` (``None`` without ``--gust``); raises
    :class:`pinflex.aero.gust.GustError` for options that make none."""
    from .aero import gust as gu

    given = [f"--gust-{n}" for n in ("velocity", "length") if getattr(args, f"gust_{n}") is not None]
    if args.gust is None:
        if given:
            raise gu.GustError(f"{', '.join(given)} without --gust: give the gust's kind")
        return None
    if args.gust_velocity is None:
        raise gu.GustError(f"--gust {args.gust} needs --gust-velocity (m/s)")
    velocity = spec.flight.velocity if np.any(spec.flight.velocity) else (1.0, 0.0, 0.0)  # checked by the run
    return gu.Gust(args.gust, args.gust_velocity, args.gust_length, start=args.gust_start, seed=args.gust_seed,
                   free_stream=tuple(velocity))  # fmt: skip


def _run_and_report(args: argparse.Namespace, name: str, system, opts, scene) -> int:
    """Run ``system`` with a progress bar (and the live ``scene``), report, and return the exit status."""
    from tqdm import tqdm

    from . import sim, viz

    n_steps = int(round(opts.t_end / opts.dt))
    every = args.record_every or max(1, n_steps // 400)
    recorder = None
    try:
        if args.out or args.html or scene is not None:
            recorder = viz.FrameRecorder(
                system,
                every=every,
                on_frame=None if scene is None else (lambda rec, k: scene.show(rec.last_frame(), 0)),
            )
    except InputError as exc:
        print(f"pinflex simulate: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=n_steps, unit="step", desc=name, file=sys.stderr, leave=True)

    def progress(k, n):
        bar.update(k - bar.n)

    try:
        with _printed_warnings("pinflex simulate", bar):
            res = sim.simulate(system, opts, out=args.out, progress=progress, observer=recorder)
    except InputError as exc:
        bar.close()
        print(f"pinflex simulate: {exc}", file=sys.stderr)
        return 2
    bar.close()
    try:
        _report_run(args, name, system, res, recorder)
    except OSError as exc:
        print(f"pinflex simulate: cannot write the results ({exc.strerror or exc}: {exc.filename})", file=sys.stderr)
        return 2
    s = res.summary
    if s.get("interrupted") in _SIGNAL_EXIT:
        return _SIGNAL_EXIT[s["interrupted"]]
    return 0 if s["stopped_because"] == "t_end reached" else 1


def _report_run(args: argparse.Namespace, name: str, system, res, recorder) -> None:
    """Print a run's summary and write its frames, plots and animation where asked."""
    from . import viz

    s = res.summary
    fmt = lambda v, f: "n/a" if v is None or not np.isfinite(v) else format(v, f)  # noqa: E731
    print(
        f"pinflex simulate {name}: {s['steps']} steps to t = {s['t_end']:.3f} s in {s['wall_s']:.1f} s "
        f"(realtime factor {s['realtime_factor']:.3f}); max tip deflection {s['max_tip_deflection_m']:.4f} m; "
        f"energy_residual_rel {fmt(s['energy_residual_rel'], '.2e')}; {s['stopped_because']}"
    )
    frames = recorder.frames() if recorder is not None and res.t else None
    if args.out:
        out = Path(args.out)
        written = ["summary.json", "history.csv"]
        if frames is not None:
            frames.save(out / "frames.npz")
            written.append("frames.npz")
        if not args.no_plots and res.t:
            plots = viz.write_plots(res, system, out / "plots")
            written.append(f"plots/ ({len(plots)} PNG)")
        print(f"  results in {args.out}/: {', '.join(written)}")
    if args.html and frames is not None:
        path = viz.export_html(frames, args.html, title=f"{name} (pinflex)")
        print(f"  animation: {path} ({path.stat().st_size / 1e6:.1f} MB, plays offline)")
    elif args.html:
        print("  no animation: the run recorded no instant", file=sys.stderr)


def _cmd_view(args: argparse.Namespace) -> int:
    from . import assembly, io, viz

    target = Path(args.target)
    try:
        exists = target.exists()
    except OSError as exc:
        print(f"pinflex view: {args.target}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if not exists:
        print(f"pinflex view: {target}: no such results folder or model file", file=sys.stderr)
        return 2
    try:
        if target.is_dir():
            frames = viz.load_frames(target)
        else:
            system = assembly.build_system(io.load_model(str(target)))
            frames = viz.reference_frames(system)
    except InputError as exc:
        print(f"pinflex view: {exc}", file=sys.stderr)
        return 2
    if args.html:
        html = Path(args.html)
        inputs = [target, target / "frames.npz"] if target.is_dir() else [target]
        try:
            if html.is_dir() or any(html.resolve() == p.resolve() for p in inputs):
                print(f"pinflex view: --html {args.html}: is a folder or the input itself", file=sys.stderr)
                return 2
            path = viz.export_html(frames, args.html, title=f"{target.name} (pinflex)")
        except OSError as exc:
            print(f"pinflex view: --html {args.html}: cannot be written ({exc.strerror or exc})", file=sys.stderr)
            return 2
        print(f"pinflex view: {frames.n_frames} frames -> {path} ({path.stat().st_size / 1e6:.1f} MB, plays offline)")
        return 0
    with _sigterm_raises(), viz.MeshcatScene() as scene:
        print(f"pinflex view: {frames.n_frames} frames at {scene.url}, on this machine only (Ctrl-C to stop)",
              file=sys.stderr)  # fmt: skip
        try:
            if frames.n_frames == 1:
                scene.show(frames, 0)
                if args.loops is None:
                    while True:
                        time.sleep(1.0)
            else:
                scene.replay(frames, speed=args.speed, loops=args.loops)
        except KeyboardInterrupt:
            pass
        except _Terminated:
            return _SIGNAL_EXIT["SIGTERM"]
    return 0


class _Terminated(Exception):
    """SIGTERM received while the viewer serves (raised by :func:`_sigterm_raises`)."""


@contextlib.contextmanager
def _sigterm_raises():
    """While the block runs (in the main thread), SIGTERM raises :class:`_Terminated`, so that ``finally``
    blocks (the viewer's server) run; the previous handler comes back after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_terminated(signum, frame):
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _joint_angle(text: str) -> tuple[str, float]:
    """An argparse type: ``JOINT=DEG``."""
    name, sep, value = text.partition("=")
    try:
        angle = float(value)
    except ValueError:
        angle = float("nan")
    if not sep or not name or not np.isfinite(angle):
        raise argparse.ArgumentTypeError(f"must be JOINT=DEG with a finite angle in degrees, got {text!r}")
    return name, np.deg2rad(angle)


def _angles_and_outputs_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with ``--angle`` (a joint given twice) and the ``--json``/``--plot`` paths (a folder,
    or a folder that cannot be written), or ``None``."""
    names = [name for name, _ in args.angle or []]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        return f"--angle {twice[0]}: given twice"
    for flag, value in (("--json", args.json), ("--plot", args.plot)):
        parent = Path(value).parent if value else None
        if value and (Path(value).is_dir() or (parent.exists() and not os.access(parent, os.W_OK | os.X_OK))):
            return f"{flag} {value}: is a folder or cannot be written"
    return None


def _cmd_static(args: argparse.Namespace) -> int:
    from . import assembly, io, viz
    from .sim import static

    problem = _angles_and_outputs_problem(args)
    if problem:
        print(f"pinflex static: {problem}", file=sys.stderr)
        return 2
    try:
        spec = io.load_model(args.model)
        system = assembly.build_system(spec)
        if args.alpha is not None and not spec.surfaces:
            print(f"pinflex static: --alpha: {args.model} has no lifting surface", file=sys.stderr)
            return 2
        V = np.asarray(spec.flight.velocity, dtype=float)
        if args.alpha is not None:
            V = np.linalg.norm(V) * np.array([np.cos(np.deg2rad(args.alpha)), 0.0, np.sin(np.deg2rad(args.alpha))])
        if args.velocity is not None:
            direction = V / np.linalg.norm(V) if np.any(V) else np.array([1.0, 0.0, 0.0])
            V = args.velocity * direction
        opts = static.StaticOptions(
            aero=static.StaticAero(args.aero), gravity=not args.no_gravity, full_order=args.full_order,
            angles=dict(args.angle or []), velocity=tuple(V.tolist()),
        )  # fmt: skip
        with _printed_warnings("pinflex static"):
            result = static.static_equilibrium(system, opts)
    except InputError as exc:
        print(f"pinflex static: {exc}", file=sys.stderr)
        return 2
    except static.StaticEquilibriumError as exc:
        print(f"pinflex static: {exc}", file=sys.stderr)
        return 1
    s = result.summary()
    _write_json(s, args.json)
    if args.plot:
        viz.plot_static(result, args.plot)
    tip = s["wing_tip_displacement_m"]
    print(
        f"pinflex static {s['model']} ({s['aero']}, q = {s['dynamic_pressure_Pa']:.4g} Pa): lift {s['lift_N']:.4g} N "
        f"(CL {s['CL']:.4f}), wing tip [{tip[0]:.4f}, {tip[1]:.4f}, {tip[2]:.4f}] m, tip twist "
        f"{s['tip_twist_deg']:.3f} deg, root bending {s['root_bending_moment_Nm']:.4g} N m; "
        + "".join(f"{k} {v:.4g} N m; " for k, v in s["hinge_moments_Nm"].items())
        + f"{s['iterations']} Newton iterations, residual {s['residual']:.1e}"
    )
    return 0


def _speed_range(text: str) -> np.ndarray:
    """An argparse type: ``START:STOP:N`` speeds (m/s), positive, ascending, at least two."""
    parts = text.split(":")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except (ValueError, IndexError):
        lo = hi = float("nan")
        n = 0
    if len(parts) != 3 or not (np.isfinite([lo, hi]).all() and 0 < lo < hi) or n < 2:
        raise argparse.ArgumentTypeError(f"must be START:STOP:N with 0 < START < STOP (m/s) and N >= 2, got {text!r}")
    return np.linspace(lo, hi, n)


def _fold_range(text: str) -> tuple[tuple[str, ...], np.ndarray]:
    """An argparse type: ``JOINT[,JOINT...]=START:STOP:N`` fold angles (deg, N >= 2) -> ``(joints, rad)``."""
    names, sep, rng = text.partition("=")
    parts = rng.split(":")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except (ValueError, IndexError):
        lo = hi = float("nan")
        n = 0
    joints = tuple(j.strip() for j in names.split(",") if j.strip())
    if not sep or not joints or len(parts) != 3 or not np.isfinite([lo, hi]).all() or not lo < hi or n < 2:
        raise argparse.ArgumentTypeError(
            f"must be JOINT[,JOINT...]=START:STOP:N with START < STOP (deg) and N >= 2, got {text!r}"
        )
    return joints, np.deg2rad(np.linspace(lo, hi, n))


def _cmd_fold_map(args: argparse.Namespace, system, opts) -> int:
    """``pinflex stability --fold``: the map, its JSON and plot, a table."""
    from . import viz
    from .sim import fold_map as fm

    joints, angles = args.fold
    spring = None if args.hinge_stiffness is None else fm.HingeSpring(args.hinge_stiffness, args.hinge_damping)
    with _printed_warnings("pinflex stability"):
        result = fm.fold_map(system, args.speeds, fm.FoldMapOptions(joints, tuple(angles), spring, opts))
    s = result.summary()
    _write_json(s, args.json)
    if args.plot:
        viz.plot_fold_map(result, args.plot)
    fmt = lambda v: "none" if v is None else f"{v:.4g}"  # noqa: E731
    print(f"pinflex stability {s['model']}: fold map of {','.join(s['joints'])} ({s['aero']} about the {s['about']}, "
          f"speeds {s['speeds'][0]:.4g} to {s['speeds'][-1]:.4g} m/s)")  # fmt: skip
    sprung = s["spring"]
    print(
        "  angle (deg)  flutter (m/s)  at (rad/s)  divergence (m/s)"
        + ("  | sprung: flutter  at  divergence" if sprung else "")
    )
    below = lambda col, k: ("<" if col["flutter_below_swept"][k] else "") + fmt(col["flutter_speed"][k])  # noqa: E731
    failed = 0
    for k, a in enumerate(s["angles"]):
        row = f"  {a:11.4g}  {below(s, k):>13}  {fmt(s['flutter_frequency_rad_s'][k]):>10}  {fmt(s['divergence_speed'][k]):>16}"
        if sprung:
            row += f"  | {below(sprung, k)}  {fmt(sprung['flutter_frequency_rad_s'][k])}  {fmt(sprung['divergence_speed'][k])}"
        print(row)
        for col in [s["locked"]] + ([sprung["points"]] if sprung else []):
            if "failed" in col[k]:
                failed += 1
                print(f"pinflex stability: at {a:.4g} deg: {col[k]['failed']}", file=sys.stderr)
    return 1 if failed else 0


def _cmd_stability(args: argparse.Namespace) -> int:
    from . import assembly, io, viz
    from .sim import stability, static

    problem = _angles_and_outputs_problem(args)
    if problem:
        print(f"pinflex stability: {problem}", file=sys.stderr)
        return 2
    if args.hinge_stiffness is not None and not args.fold:
        print("pinflex stability: --hinge-stiffness springs the --fold joints: give --fold", file=sys.stderr)
        return 2
    try:
        system = assembly.build_system(io.load_model(args.model))
        opts = stability.StabilityOptions(
            aero=stability.StabilityAero(args.aero), about=stability.LinearizationPoint(args.about),
            full_order=args.full_order, angles=dict(args.angle or []), gravity=args.gravity, rom=args.rom,
        )  # fmt: skip
        if args.fold:
            return _cmd_fold_map(args, system, opts)
        with _printed_warnings("pinflex stability"):
            result = stability.stability(system, args.speeds, opts)
    except InputError as exc:
        print(f"pinflex stability: {exc}", file=sys.stderr)
        return 2
    except static.StaticEquilibriumError as exc:
        print(f"pinflex stability: {exc}", file=sys.stderr)
        return 1
    s = result.summary()
    _write_json(s, args.json)
    if args.plot:
        viz.plot_stability(result, args.plot)
    flutter = "no flutter in the sweep" if s["flutter_speed"] is None else (
        f"flutter {'below ' if s['flutter_below_swept'] else ''}{s['flutter_speed']:.4g} m/s "
        f"at {s['flutter_frequency_rad_s']:.4g} rad/s"
    )  # fmt: skip
    divergence = "no divergence" if s["divergence_speed"] is None else f"divergence {s['divergence_speed']:.4g} m/s"
    print(
        f"pinflex stability {s['model']} ({s['aero']} about the {s['about']}, {s['coordinates']} coordinates, "
        f"{s['panels']} {'strips' if s['aero'] == 'strip' else 'rings'}, {len(s['speeds'])} speeds "
        f"{s['speeds'][0]:.4g} to {s['speeds'][-1]:.4g} m/s): "
        f"{flutter}; {divergence}"
    )
    if s["stopped_because"]:
        print(f"pinflex stability: stopped early: {s['stopped_because']}", file=sys.stderr)
        return 1
    return 0


def _cmd_bench_lie(args: argparse.Namespace) -> int:
    from .bench import LieBenchOptions, bench_lie

    data = bench_lie(LieBenchOptions(n_twists=args.n_twists, n_card_points=args.n_card_points, repeat=args.repeat))
    _write_json(data, args.json)
    print(
        f"pinflex bench lie: speedup_exp {data['speedup_exp']:.1f}x, speedup_log {data['speedup_log']:.1f}x "
        f"({data['n_twists']} twists vs a loop over pin.exp6/pin.log6); "
        f"card_build_s {data['card_build_s']:.3f}, card_eval_10k_s {data['card_eval_10k_s']:.3f}"
    )
    return 0


def _stability_parser(sub) -> None:
    """``pinflex stability``'s arguments."""
    p = sub.add_parser("stability", help="flutter and divergence: eigenvalues of the linearized aeroelastic system")
    p.add_argument("model", help="model file")
    p.add_argument("--speeds", type=_speed_range, required=True, metavar="START:STOP:N", help="swept speeds (m/s)")
    p.add_argument("--angle", type=_joint_angle, action="append", metavar="JOINT=DEG",
                   help="hold a joint at this angle (repeatable)")  # fmt: skip
    p.add_argument("--aero", choices=["strip", "uvlm"], default="strip",
                   help="strip: Theodorsen with Jones's lags (default); uvlm: the lattice's discrete wake state space")  # fmt: skip
    p.add_argument("--about", choices=["equilibrium", "reference"], default="equilibrium",
                   help="linearize about the static equilibrium at each speed (default) or the undeformed wing")  # fmt: skip
    p.add_argument("--gravity", action="store_true", help="gravity in the equilibrium (default off)")
    p.add_argument("--full-order", action="store_true", help="every component on its nodal coordinates")
    p.add_argument("--rom", type=_at_least_one, metavar="ORDER",
                   help="with --aero uvlm: the wake's balanced truncation to ORDER states")  # fmt: skip
    p.add_argument("--fold", type=_fold_range, metavar="JOINT[,JOINT]=START:STOP:N",
                   help="a stability map: the joints set to each fold angle (deg), locked")  # fmt: skip
    p.add_argument("--hinge-stiffness", type=float, metavar="NM_PER_RAD",
                   help="with --fold: the map also with the joints on springs at rest at each angle")  # fmt: skip
    p.add_argument("--hinge-damping", type=float, default=0.0, metavar="NMS_PER_RAD", help="the hinge springs' damping")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write V-g, V-omega and root-locus plots (PNG)")
    p.set_defaults(func=_cmd_stability)


GUST_KINDS = ("sharp-edged", "one-minus-cosine", "sinusoidal", "von-karman")
"""``pinflex simulate --gust``'s choices: the values of :class:`pinflex.aero.gust.GustKind`."""

AERO_MODELS = ("uvlm", "linear", "rom")
"""``pinflex simulate --aero``'s choices: the values of :class:`pinflex.sim.AeroModel` (the parser is built
without importing the simulator)."""


def _simulate_parser(sub) -> None:
    """``pinflex simulate``'s arguments."""
    p = sub.add_parser("simulate", help="coupled aeroelastic simulation of a model file (the main job)")
    p.add_argument("model", help="model file (URDF with pinflex elements)")
    p.add_argument("--t-end", type=_positive_seconds, default=1.0, help="end time (s)")
    p.add_argument("--dt", type=_positive_seconds, default=0.005, help="time step (s)")
    p.add_argument("--out", metavar="DIR", help="write summary.json and history.csv here")
    p.add_argument("--html", metavar="FILE", help="write a self-contained HTML animation of the run (plays offline)")
    p.add_argument("--view", action="store_true", help="live meshcat view on 127.0.0.1 while the run goes")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots into DIR/plots")
    p.add_argument(
        "--record-every",
        type=_at_least_one,
        metavar="N",
        help="record every N-th step for views (default: <= 400 frames)",
    )
    p.add_argument("--no-aero", action="store_true", help="structure and joints only")
    p.add_argument(
        "--aero",
        choices=AERO_MODELS,
        default="uvlm",
        help="uvlm (default): the nonlinear vortex lattice; linear: the coupled system linearized about the static "
        "start with the lattice's wake state space (small perturbations: the driven joints' law less its start); "
        "rom: the same with the wake balanced and truncated",
    )
    p.add_argument(
        "--rom",
        type=_at_least_one,
        metavar="ORDER",
        help="wake states of --aero rom (default: by the Hankel singular values)",
    )
    p.add_argument("--no-gravity", action="store_true", help="ignore the model file's gravity")
    p.add_argument(
        "--full-order", action="store_true", help="ignore the reduction routes: every beam in nodal coordinates"
    )
    g = p.add_argument_group("gust (in place of the model file's <pinflex:gust>; SI, carried by the flight velocity)")
    g.add_argument("--gust", choices=GUST_KINDS, help="a frozen gust of this kind")
    g.add_argument("--gust-velocity", type=_finite_number, metavar="W",
                   help="amplitude (m/s): the one-minus-cosine peak, the von Karman intensity")  # fmt: skip
    g.add_argument("--gust-length", type=_positive_length, metavar="M",
                   help="one-minus-cosine gradient H, sinusoid wavelength, von Karman scale (m)")  # fmt: skip
    g.add_argument("--gust-start", type=_finite_number, default=0.0, metavar="S",
                   help="when the front reaches the world origin (s, default 0)")  # fmt: skip
    g.add_argument("--gust-seed", type=_at_least_zero, default=0, metavar="N", help="von Karman sample seed")
    p.add_argument(
        "--start",
        choices=["auto", "static", "rest"],
        default="auto",
        help="static: from the static aeroelastic equilibrium at the initial joint angles with the steady wake; "
        "rest: undeformed, the air switched on at t = 0 (impulsive); auto (default): static where the root is "
        "fixed and the air or gravity loads the structure",
    )
    p.set_defaults(func=_cmd_simulate)


def _point_values(values: dict, varied: set | None = None) -> str:
    """``name = value, ...`` of a sweep point (only the names in ``varied`` where given)."""
    return ", ".join(
        f"{k} = {format(v, '.6g') if isinstance(v, float) else v}"
        for k, v in values.items()
        if varied is None or k in varied
    )


def _cmd_budget(args: argparse.Namespace) -> int:
    from . import budget as bd

    problem = _angles_and_outputs_problem(args)
    if problem:
        print(f"pinflex budget: {problem}", file=sys.stderr)
        return 2
    try:
        opts = bd.BudgetOptions(
            angles=dict(args.angle or []), t_end=args.t_end, panel_factor=args.panel_factor, quantity=args.quantity,
            quadrature=args.quadrature,
        )  # fmt: skip
        progress = None if args.quiet else (lambda line: print(f"  {line}", file=sys.stderr, flush=True))
        with _printed_warnings("pinflex budget"):
            result = bd.budget(args.model, opts, progress)
    except InputError as exc:
        print(f"pinflex budget: {exc}", file=sys.stderr)
        return 2
    _write_json(result, args.json)
    if args.plot:
        bd.plot_budget(result, args.plot)
    q = result["quantity"]
    print(f"pinflex budget {args.model}: {q['name']} = {q['value']:.6g} N m ({q['description']})")
    for term, v in result["contributions"].items():
        print(f"  {term:18s} {'not measured' if v is None else f'{v:+.4g} N m'}")
    inter = result["interaction_rel"]
    print(f"  sum {result['sum']:+.4g} N m, total measured "
          f"{'n/a' if result['total_measured'] is None else format(result['total_measured'], '+.4g')} N m, "
          f"interaction {'n/a' if inter is None else format(inter, '.3g')}")  # fmt: skip
    for what, why in result["failures"].items():
        print(f"  not evaluated: {what}: {why}", file=sys.stderr)
    return 0


def _budget_parser(sub) -> None:
    p = sub.add_parser("budget", help="error budget by source: one map swapped for a refined one at a time")
    p.add_argument("model", help="model file")
    p.add_argument("--angle", type=_joint_angle, action="append", metavar="JOINT=DEG",
                   help="hold a joint at this angle at the static state (repeatable)")  # fmt: skip
    p.add_argument("--t-end", type=float, default=0.25, metavar="S", help="the short run's length (s; 0: static only)")
    p.add_argument("--panel-factor", type=int, default=2, metavar="N", help="refined panels per model panel, each way")
    p.add_argument("--quadrature", type=int, default=3, metavar="G", help="Gauss points along each bound vortex")
    p.add_argument("--quantity", metavar="NAME", help="the primary quantity (default the first joint's static moment)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", metavar="PATH", help="write the budget as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the budget's bars (PNG)")
    p.set_defaults(func=_cmd_budget)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from . import sweep as sw

    try:
        params = tuple(sw.parse_parameter(t) for t in args.param)
        axes = None
        if args.heatmap:
            axes = tuple(a.strip() for a in args.heatmap.split(","))
            if len(axes) != 2:
                raise sw.SweepError(f"--heatmap {args.heatmap!r}: must be two swept parameter names, X,Y")
        opts = sw.SweepOptions(run=sw.RunKind(args.run), parameters=params, out=args.out, workers=args.workers,
                               scheduler=args.scheduler, retry_failed=args.retry_failed)  # fmt: skip
        result = sw.run_sweep(args.model, opts)
        s = result.summary()
        _write_json(s, args.json)
        if args.plot:
            sw.plot_sweep(s, args.plot, axes, args.quantity)
    except InputError as exc:
        print(f"pinflex sweep: {exc}", file=sys.stderr)
        return 2
    where = (
        f"on {s['workers']} workers x {s['threads_per_worker']} threads" if s["computed"] else "nothing left to compute"
    )
    print(
        f"pinflex sweep {Path(args.model).name} ({s['run']}): {len(s['points'])} points finished, "
        f"{len(s['failed'])} failed, {s['computed']} computed now and {s['skipped']} before, {where}, in "
        f"{s['wall_s']:.1f} s; results in {args.out}/"
    )
    varied = {n for label, v in s["parameters"].items() if len(v) > 1 for n in label.split(",")}
    for name, e in (s.get("envelope") or {}).items():
        print(f"  envelope {name}: {e['value']:.5g} at {_point_values(e['values'], varied) or 'every point'}")
    for b in s.get("flutter_boundary") or []:
        fl = "none in the swept speeds" if b["flutter_speed"] is None else f"{b['flutter_speed']:.4g} m/s"
        print(f"  flutter at {_point_values(b['values']) or 'every point'}: {fl}")
    for f in s["failed"][:10]:
        print(
            f"pinflex sweep: point {f['index']} ({_point_values(f['values'])}) failed: {f['reason']}", file=sys.stderr
        )
    if len(s["failed"]) > 10:
        print(f"pinflex sweep: {len(s['failed']) - 10} more failed points in {args.out}/sweep.csv", file=sys.stderr)
    if s["interrupted"]:
        print(
            f"pinflex sweep: interrupted by {s['interrupted']}; run the same command again to finish", file=sys.stderr
        )
        return _SIGNAL_EXIT.get(s["interrupted"], 130)
    return 1 if s["failed"] else 0


def _sweep_parser(sub) -> None:
    """``pinflex sweep``'s arguments."""
    p = sub.add_parser("sweep", help="a campaign: one run per combination of parameter values, on Dask workers")
    p.add_argument("model", help="model file")
    p.add_argument("--run", choices=["simulate", "static", "stability"], required=True, help="what each point runs")
    p.add_argument("--param", action="append", required=True, metavar="NAME=START:STOP:N|NAME=V1,V2,...",
                   help="a swept parameter (repeatable): ELEMENT.ATTRIBUTE of the model file in its units, or a run "
                   "option: speed (m/s), t_end, dt (s), aero, angle.JOINT (deg), gust, gust_velocity (m/s), "
                   "gust_length (m), gust_start (s); NAME,NAME shares the values")  # fmt: skip
    p.add_argument("--workers", type=_positive_int, default=2, help="local cluster workers (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler instead of a local cluster")
    p.add_argument("--out", required=True, metavar="DIR", help="one JSON per point, sweep.csv and sweep.json")
    p.add_argument("--retry-failed", action="store_true", help="compute again the points recorded as failed")
    p.add_argument("--json", metavar="PATH", help="write the sweep's summary as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the heat map (and flutter boundary) as PNG")
    p.add_argument("--heatmap", metavar="X,Y", help="the heat map's two parameters (default the first two varied)")
    p.add_argument("--quantity", help="the heat map's quantity (default the peak root bending moment; the least "
                   "damping ratio for stability)")  # fmt: skip
    p.set_defaults(func=_cmd_sweep)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pinflex", description=__doc__)
    from . import __version__

    parser.add_argument("--version", action="version", version=f"pinflex {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    _simulate_parser(sub)

    p = sub.add_parser("static", help="static aeroelastic equilibrium (steady air loads on the deformed surface)")
    p.add_argument("model", help="model file")
    p.add_argument("--angle", type=_joint_angle, action="append", metavar="JOINT=DEG",
                   help="hold a joint at this angle (repeatable); others at their law's start or own equilibrium")  # fmt: skip
    p.add_argument(
        "--velocity", type=_positive_speed, metavar="V", help="air speed (m/s) along the model's flight direction"
    )
    p.add_argument("--alpha", type=_finite_degrees, metavar="DEG", help="flow incidence: the air at (cos, 0, sin) DEG")
    p.add_argument(
        "--aero", choices=["uvlm", "strip", "none"], default="uvlm", help="steady aerodynamics (default uvlm)"
    )
    p.add_argument("--no-gravity", action="store_true", help="ignore the model file's gravity")
    p.add_argument("--full-order", action="store_true", help="every component on its nodal coordinates")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write front and top views (PNG)")
    p.set_defaults(func=_cmd_static)

    _stability_parser(sub)
    _sweep_parser(sub)
    _budget_parser(sub)

    p = sub.add_parser("view", help="meshcat view on 127.0.0.1 of a results folder (replay) or a model file")
    p.add_argument("target", metavar="MODEL-or-RESULTS", help="a results folder of `pinflex simulate --out` or a model")
    p.add_argument("--html", metavar="FILE", help="write the self-contained HTML animation instead of serving")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed (1 = real time)")
    p.add_argument("--loops", type=int, help="replay this many times, then exit (default: until Ctrl-C)")
    p.set_defaults(func=_cmd_view)

    verify = sub.add_parser("verify", help="verification studies").add_subparsers(dest="study", required=True)
    p = verify.add_parser("element", help="relative-log and section-coordinate convergence campaign")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the convergence figure (PNG)")
    p.add_argument("--directions", type=_positive_int, default=4, help="perturbation directions per reference geometry")
    p.add_argument("--no-oracle", action="store_true", help="skip the coefficient comparison with the oracle")
    p.set_defaults(func=_cmd_verify_element)

    p = verify.add_parser("beam", help="full-order beam statics and dynamics against closed forms (several minutes)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.set_defaults(func=_cmd_verify_beam)

    p = verify.add_parser("manifold", help="static-manifold closure and potential consistency (paper Sec. 7.2)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.set_defaults(func=_cmd_verify_manifold)

    p = verify.add_parser(
        "cantilever", help="linear / H2 / H2+H3 routes against the full-order beam (paper Table 2, Fig. 2)"
    )
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.add_argument("--csv-dir", metavar="DIR", help="write one CSV of tip histories per eta")
    p.add_argument(
        "--load", choices=("dead", "follower"), default="dead", help="tip force fixed in direction or normal to the tip"
    )
    p.add_argument("--reference-elements", type=_positive_int, default=30, help="mesh of the full-order reference")
    p.add_argument(
        "--reduced-elements",
        type=_positive_int,
        default=30,
        help="mesh the reduced routes condense (default: the reference's)",
    )
    p.add_argument(
        "--condensed",
        type=_positive_int,
        default=None,
        help="number of condensed directions (default: all 16 second- and third-order modal derivatives)",
    )
    from .reduction import CondensedBasisKind

    p.add_argument(
        "--condensed-basis",
        choices=[k.value for k in CondensedBasisKind],
        default=CondensedBasisKind.MODAL_DERIVATIVES.value,
        help="construction of Psi",
    )
    p.set_defaults(func=_cmd_verify_cantilever)

    p = verify.add_parser("attachment", help="attachment identities, duality, derivatives and site errors (Sec. 5)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--cases", type=_positive_int, default=64, help="random cases per configuration and chart")
    p.add_argument("--seed", type=_non_negative_int, default=20261212)
    p.set_defaults(func=_cmd_verify_attachment)

    p = verify.add_parser("aero", help="vortex lattice against lifting-surface theory, Wagner and Theodorsen (Sec. 6)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.set_defaults(func=_cmd_verify_aero)

    p = verify.add_parser("rom", help="wake state space and balanced truncation on the three-segment wing (Sec. 7.2)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.set_defaults(func=_cmd_verify_rom)

    p = verify.add_parser(
        "coupled", help="the coupled answer's convergence in time step and panels, route against full order"
    )
    p.add_argument("--model", help="model file (default: the main job, models/folding_wing.urdf)")
    p.add_argument("--t-end", type=_positive_seconds, default=1.0, help="length of each run (s)")
    p.add_argument("--dt-levels", type=_positive_int, default=5, help="time steps: dt, dt/2, ... (default 5)")
    p.add_argument("--panel-levels", type=_positive_int, default=3, help="panel factors 1, 2, 4, ... (default 3)")
    p.add_argument("--no-full-order", action="store_true", help="skip the route against full order")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot", metavar="PATH", help="write the figure (PNG)")
    p.set_defaults(func=_cmd_verify_coupled)

    _verify_gust_parser(verify)

    bench = sub.add_parser("bench", help="performance benchmarks").add_subparsers(dest="bench", required=True)
    _bench_stability_parser(bench)
    _bench_threads_parsers(bench)
    p = bench.add_parser("rom", help="one step of the full linear wake model against its balanced truncation")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--repeat", type=_positive_int, default=3)
    p.set_defaults(func=_cmd_bench_rom)
    p = bench.add_parser("uvlm", help="Biot-Savart kernel, UVLM step against wake size, standard impulsive start")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--repeat", type=_positive_int, default=3)
    p.set_defaults(func=_cmd_bench_uvlm)
    p = bench.add_parser("attachment", help="surface points, normals and Jacobians: batched against a per-point loop")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--n-points", type=_positive_int, default=10_000)
    p.add_argument("--n-loop", type=_positive_int, default=1_000, help="points timed in the per-point loop")
    p.add_argument("--repeat", type=_positive_int, default=3)
    p.set_defaults(func=_cmd_bench_attachment)
    p = bench.add_parser("beam", help="internal force and tangent stiffness: vectorized against a loop; scaling")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--n-elements", type=_positive_int, default=1000)
    p.add_argument("--repeat", type=_positive_int, default=3)
    p.set_defaults(func=_cmd_bench_beam)
    p = bench.add_parser("lie", help="batched exp/log against Pinocchio loops; card build and evaluation")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--n-twists", type=_positive_int, default=100_000, help="twists per batched call")
    p.add_argument("--n-card-points", type=_positive_int, default=10_000, help="points of the card evaluation")
    p.add_argument("--repeat", type=_positive_int, default=3, help="best of this many timings")
    p.set_defaults(func=_cmd_bench_lie)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except OSError as exc:  # an output file that cannot be written after the work is done
        print(f"pinflex: cannot write {exc.filename or 'an output'}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
