"""Error budgets by source (paper Section 8, eq:error_decomposition): swap one map for a refined counterpart at a
time, the others fixed, and measure how a quantity of interest moves.

The quantities (:data:`QUANTITY_KEYS`): the generalized forces on the 1-DoF joints (the fold hinges) and the
root bending moment at the static aeroelastic state (:func:`pinflex.sim.static.static_equilibrium`, joints
held at their law's start or at ``--angle``), and the peaks and end values of the same over a short run from
that state (:func:`pinflex.sim.simulate`). All are in N m.

Each swap's value is ``Q(refined) - Q(coarse)``. Where the model as run uses the coarse map (the route, the
panels, the time step, the one-point load), the value is the term's contribution to the model's error and the
terms of eq:error_decomposition add up; where the model already uses the refined map (its loads pulled back
at their own material points, the no-penetration velocity at the operator site, a nonlinear lattice with no
wake reduction), its contribution is zero and the swap measures what the coarser map (a station proxy, a
truncated wake) would cost. The terms:

* ``attachment`` (eq:error_decomposition's Delta Q_A): a refined surface motion, where the model declares one;
  a model that declares none reports ``null`` (its attachment is the only surface kinematics it has);
* ``structure``: ``route_vs_full`` every component at full order; ``degree`` (a part of it, not added again)
  every route one degree up (linear -> H2 -> H2+H3);
* ``aero``: ``panels`` (``panel_factor`` times the chordwise and spanwise panels), ``wake`` (the static wake row
  ``static_wake_factor`` times longer; the run's wake ``wake_factor`` times more rows), ``dt`` (the run's step
  times ``dt_factor``);
* ``equivalent_load`` (eq:residual_couple): ``quadrature`` (each ring's load integrated along its bound vortex
  by ``quadrature`` Gauss points, the resultant at its pressure site), ``residual_couple`` (that resultant's
  couple about the site kept) and ``spread`` (the Gauss forces at their own points against their resultant
  and couple at the site); :mod:`pinflex.aero.load_transfer`;
* ``station_proxy``: ``station`` (eq:station_error: loads at their sections' origins, moments dropped) and
  ``rhs`` (eq:rhs_proxy_error: the no-penetration velocity at the operator sites' sections), proxies the model
  does not use;
* ``dynamic_reduction``: the run linearized about the static start with the balanced-truncated wake
  (:attr:`pinflex.sim.AeroModel.ROM`) against the full linear wake; the nonlinear run reduces no wake. A static
  state has no dynamic states: zero there.

``total_measured`` is ``Q`` with every refinement the model's contributions come from applied at once, less the
model's ``Q``; ``interaction_rel = |total_measured - sum| / |total_measured|`` is what one-at-a-time swaps miss
(the terms are not independent: the air loads a finer structure differently, and so on).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from defusedxml import ElementTree as SafeET

from . import sweep as sw
from .aero.load_transfer import LoadTransfer
from .errors import InputError, InputWarning, NumericalFailure

__all__ = [
    "BudgetError",
    "BudgetOptions",
    "Variant",
    "Swap",
    "TERMS",
    "EXPLANATIONS",
    "BUDGET_KEYS",
    "QUANTITY_KEYS",
    "swaps",
    "model_variant_text",
    "budget",
    "plot_budget",
]

TERMS = ("attachment", "structure", "aero", "equivalent_load", "station_proxy", "dynamic_reduction")
"""The terms of eq:error_decomposition, in its order."""

BUDGET_KEYS: dict[str, str] = {
    "contributions": "term -> its contribution to the primary quantity (N m; null where not measured)",
    "sum": "the contributions' sum (N m)",
    "total_measured": "the primary quantity with every contributing refinement at once, less the model's (N m)",
    "interaction_rel": "|total_measured - sum| / |total_measured| (null where the total is zero)",
    "quantity": "the primary quantity: name, what it is, where, unit, the model's value",
    "quantities": "every quantity's budget: value, contributions, parts, sum, total_measured, interaction_rel",
    "swaps": "every swap: term, what it refines, whether the model uses its coarse map, its explanation, values",
    "failures": "variant -> why it could not be evaluated",
    "identically_zero": "the quantities that are exactly zero in the model (a free joint's moment), not budgeted",
    "explanations": "term -> what its swaps measure, and why a term is zero or not measured",
    "refined_static": "the static variant of total_measured (every contributing refinement at once)",
    "refined_run": "the run's variant of total_measured, or null without a run",
    "model": "the model file",
    "options": "the budget's options",
    "wall_s": "the budget's wall time (s)",
}
"""The keys of ``pinflex budget --json``."""

QUANTITY_KEYS: dict[str, str] = {
    "static.hinge_moment.JOINT": "the torque that holds JOINT at the static aeroelastic state (N m)",
    "static.root_bending_moment": "the flap bending moment at the first component's root at the static state (N m)",
    "run.peak_torque.JOINT": "the largest |torque| on JOINT over the short run (N m)",
    "run.peak_root_bending_moment": "the largest |root bending moment| over the short run (N m)",
    "run.end_torque.JOINT": "JOINT's torque at the end of the short run (N m)",
    "run.end_root_bending_moment": "the root bending moment at the end of the short run (N m)",
}


EXPLANATIONS: dict[str, str] = {
    "attachment": "the beam-section attachment against a refined surface motion the model declares; a model that "
    "declares none (a second attachment offset, a chordwise-flexible skin) has no other surface kinematics: not measured",
    "structure": "full order against the routes (modal and static-manifold truncation); the route degree is a part of it",
    "aero": "the lattice's panels, the wake's length and the run's time step, each refined alone; the sum of the three",
    "equivalent_load": "each ring's load integrated along its bound vortex by Gauss points: the quadrature of its "
    "resultant, the residual couple about its pressure site kept, and the load spread over the sections it spans",
    "station_proxy": "zero: the model pulls every load back at its own material point and takes the no-penetration "
    "velocity at the operator site; the swaps give what the proxies would change",
    "dynamic_reduction": "zero: the nonlinear lattice reduces no wake state; the swap gives what the balanced "
    "truncation changes on the run linearized about the static start",
}
"""Per term: what its swaps measure, and why a term is zero or not measured (``explanations`` in the JSON)."""


class BudgetError(InputError):
    """A budget that cannot be computed as asked (names the option or the model file)."""


@dataclass(frozen=True)
class BudgetOptions:
    """Options of :func:`budget`.

    Attributes
    ----------
    angles : dict of joint name -> float
        Joints held at these angles (rad) at the static state (default their law's start).
    t_end : float
        The short run's length (s); 0 measures the static state only.
    panel_factor : int
        The refined lattice's chordwise and spanwise panels are this many times the model's.
    static_wake_factor, wake_factor, dt_factor : float
        The refined static wake row's length, the run's wake rows and the run's time step, over the model's.
    quadrature : int
        Gauss points along each ring's bound vortex in the refined equivalent load.
    quantity : str or None
        The primary quantity (a key of the quantities); default the first joint's static hinge moment that
        is not identically zero (a held or spring joint's), else the static root bending moment.
    """

    angles: dict = field(default_factory=dict)
    t_end: float = 0.25
    panel_factor: int = 2
    static_wake_factor: float = 10.0
    wake_factor: float = 2.0
    dt_factor: float = 0.5
    quadrature: int = 3
    quantity: str | None = None

    def __post_init__(self):
        if not (math.isfinite(self.t_end) and self.t_end >= 0.0):
            raise BudgetError(f"--t-end must be a finite time >= 0 s, got {self.t_end}")
        if isinstance(self.panel_factor, bool) or int(self.panel_factor) != self.panel_factor or self.panel_factor < 2:
            raise BudgetError(f"--panel-factor must be an integer >= 2, got {self.panel_factor}")
        for name in ("static_wake_factor", "wake_factor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 1.0):
                raise BudgetError(f"{name} must be > 1 (a longer wake), got {v}")
        if not (math.isfinite(self.dt_factor) and 0.0 < self.dt_factor < 1.0):
            raise BudgetError(f"dt_factor must be in (0, 1) (a shorter step), got {self.dt_factor}")
        q = self.quadrature
        if isinstance(q, bool) or int(q) != q or not 2 <= q <= 8:
            raise BudgetError(f"--quadrature must be 2 to 8 Gauss points along each bound vortex, got {q}")


@dataclass(frozen=True)
class Variant:
    """One evaluation: the model's maps with some swapped (the default is the model as run)."""

    full_order: bool = False
    degree_up: bool = False
    panel_factor: int = 1
    static_wake_factor: float = 1.0
    wake_factor: float = 1.0
    dt_factor: float = 1.0
    load_transfer: LoadTransfer = field(default_factory=LoadTransfer)
    aero: str = "uvlm"  # the run's air: "uvlm", "linear" or "rom"

    def merged(self, other: Variant) -> Variant:
        """Every refinement of ``self`` and ``other`` at once (their non-default fields; ``other`` wins)."""
        base = Variant()
        kw = {}
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            kw[f.name] = b if b != getattr(base, f.name) else a
        if kw["load_transfer"] != base.load_transfer:
            lt_a, lt_b = self.load_transfer, other.load_transfer
            kw["load_transfer"] = LoadTransfer(
                quadrature=max(lt_a.quadrature, lt_b.quadrature), couple=lt_a.couple or lt_b.couple,
                spread=lt_a.spread or lt_b.spread,
                station_proxy=lt_a.station_proxy or lt_b.station_proxy,
                rhs_station_proxy=lt_a.rhs_station_proxy or lt_b.rhs_station_proxy,
            )  # fmt: skip
        return Variant(**kw)

    def label(self) -> str:
        base, parts = Variant(), []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v != getattr(base, f.name):
                parts.append(f"{f.name}={v}")
        return ", ".join(parts) or "the model as run"


@dataclass(frozen=True)
class Swap:
    """One map swapped: ``value = Q(refined) - Q(coarse)`` on the static state and over the run.

    ``in_model``: the model as run uses the coarse map, so the value is its contribution; otherwise it
    uses the refined one already and the value is the cost of the coarse map. ``additive``: summed into its
    term (``False``: a part of another swap of the term, reported, not added again). ``static`` or ``run``
    ``None``: the swap does not apply there (its value is zero, ``zero_because``).
    """

    name: str
    term: str
    refines: str
    explanation: str
    in_model: bool
    additive: bool
    static: tuple | None  # (coarse, refined) Variants
    run: tuple | None
    zero_because: str = ""


def swaps(options: BudgetOptions) -> list[Swap]:
    """The swaps of a budget (module notes), in the order of :data:`TERMS`."""
    base = Variant()
    g = int(options.quadrature)
    q_only = Variant(load_transfer=LoadTransfer(quadrature=g))
    q_couple = Variant(load_transfer=LoadTransfer(quadrature=g, couple=True))
    q_spread = Variant(load_transfer=LoadTransfer(quadrature=g, spread=True))
    full = Variant(full_order=True)
    up = Variant(degree_up=True)
    panels = Variant(panel_factor=int(options.panel_factor))
    wake_s = Variant(static_wake_factor=float(options.static_wake_factor))
    wake_r = Variant(wake_factor=float(options.wake_factor))
    dt = Variant(dt_factor=float(options.dt_factor))
    station = Variant(load_transfer=LoadTransfer(station_proxy=True))
    rhs = Variant(load_transfer=LoadTransfer(rhs_station_proxy=True))
    return [
        Swap("structure.route_vs_full", "structure", "every component at full order (nodal coordinates)",
             "modal truncation and static-manifold truncation of the routes (eq:H2, eq:H23)", True, True,
             (base, full), (base, full)),
        Swap("structure.degree", "structure", "every route one degree up (linear -> H2 -> H2+H3)",
             "the static manifold's truncation alone; part of route_vs_full, not added again", True, False,
             (base, up), (base, up)),
        Swap("aero.panels", "aero", f"{options.panel_factor} x the chordwise and spanwise panels",
             "panel resolution of the lattice", True, True, (base, panels), (base, panels)),
        Swap("aero.wake", "aero",
             f"the static wake row {options.static_wake_factor:g} x longer; the run's wake {options.wake_factor:g} x the rows",
             "the wake's truncation", True, True, (base, wake_s), (base, wake_r)),
        Swap("aero.dt", "aero", f"the run's time step x {options.dt_factor:g}", "time discretization of the run",
             True, True, None, (base, dt), "a static state has no time step"),
        Swap("equivalent_load.quadrature", "equivalent_load",
             f"each ring's load integrated along its bound vortex by {g} Gauss points, at its pressure site",
             "pressure quadrature order (eq:panel_resultants)", True, True, (base, q_only), (base, q_only)),
        Swap("equivalent_load.residual_couple", "equivalent_load",
             "the Gauss forces' residual couple about the pressure site kept, on the site's section",
             "the couple a force at X_L leaves (eq:residual_couple)", True, True,
             (q_only, q_couple), (q_only, q_couple)),
        Swap("equivalent_load.spread", "equivalent_load",
             "the Gauss forces at their own points instead of their resultant and couple at the pressure site",
             "how the sections a ring spans share its load (eq:force_pullback)", True, True,
             (q_couple, q_spread), (q_couple, q_spread)),
        Swap("station_proxy.station", "station_proxy",
             "loads pulled back at their own material points instead of at their sections' origins",
             "the moment a station proxy drops (eq:station_error); the model pulls loads back where they act",
             False, True, (station, base), (station, base)),
        Swap("station_proxy.rhs", "station_proxy",
             "the no-penetration velocity at the operator sites instead of at their sections' origins",
             "the kinematic defect of a right-hand-side proxy (eq:rhs_proxy_error); the model uses X_O itself",
             False, True, (rhs, base), (rhs, base)),
        Swap("dynamic_reduction.wake_rom", "dynamic_reduction",
             "the full linear wake instead of its balanced truncation, on the run linearized about the static start",
             "wake states truncated (balanced truncation); the nonlinear run reduces no wake", False, True,
             None, (Variant(aero="rom"), Variant(aero="linear")), "a static state has no dynamic states"),
    ]  # fmt: skip


# --------------------------------------------------------------------------------------- the model variants


def model_variant_text(text: str, path: str, variant: Variant) -> str:
    """The model file ``text`` with ``variant``'s file-level changes (panels, route degree) applied."""
    if variant.panel_factor == 1 and not variant.degree_up:
        return text
    from .reduction import RouteKind

    try:
        root = SafeET.fromstring(text)
    except SafeET.ParseError as exc:
        raise BudgetError(f"{path}: not well-formed XML ({exc})") from None
    ns = "{" + sw.PINFLEX_NS + "}"
    for el in root.iter(ns + "surface"):
        for attr in ("chordwise", "spanwise"):
            if el.get(attr) is not None:
                el.set(attr, str(int(el.get(attr)) * int(variant.panel_factor)))
    if variant.degree_up:
        for el in root.iter(ns + "reduction"):
            try:
                kind = RouteKind(el.get("route", "H2"))
            except ValueError:
                continue  # the loader names a bad route
            if kind.degree is not None and kind.degree < 3:
                el.set("route", RouteKind.of_degree(kind.degree + 1).value)
    return ET.tostring(root, encoding="unicode")


def _system(text: str, path: str):
    from . import assembly, io

    return assembly.build_system(io.loads_model(text, path))


def _static_values(text: str, path: str, variant: Variant, options: BudgetOptions) -> dict:
    from .sim import static

    system = _system(model_variant_text(text, path, variant), path)
    so = static.StaticOptions(
        angles=dict(options.angles), full_order=variant.full_order, load_transfer=variant.load_transfer,
        steady_wake_length=static.StaticOptions().steady_wake_length * variant.static_wake_factor,
    )  # fmt: skip
    s = static.static_equilibrium(system, so).summary()
    out = {f"static.hinge_moment.{j}": float(v) for j, v in s["hinge_moments_Nm"].items()}
    out["static.root_bending_moment"] = float(s["root_bending_moment_Nm"])
    return out


def _run_values(text: str, path: str, variant: Variant, options: BudgetOptions, base_rows: int | None) -> dict:
    from . import sim

    system = _system(model_variant_text(text, path, variant), path)
    dt = sim.SimulationOptions().dt * variant.dt_factor
    rows = None
    if variant.wake_factor != 1.0:
        if base_rows is None:
            raise BudgetError("the wake swap needs the model's own run first (its wake rows)")
        rows = max(1, round(base_rows * variant.wake_factor / variant.dt_factor))
    so = sim.SimulationOptions(
        dt=dt, t_end=float(options.t_end), full_order=variant.full_order, wake_rows=rows,
        load_transfer=variant.load_transfer, aero_model=sim.AeroModel(variant.aero),
    )  # fmt: skip
    result = sim.simulate(system, so)
    s = result.summary
    if s.get("stopped_because") != "t_end reached":
        raise NumericalFailure(f"the run stopped early: {s.get('stopped_because')}")
    tree = system.tree
    out = {"run.wake_rows": s.get("wake_rows")}
    tau = np.asarray(result.joint_torques)
    for j, v in s["joint_torque_peak_Nm"].items():
        out[f"run.peak_torque.{j}"] = float(v)
        out[f"run.end_torque.{j}"] = float(tau[-1, tree.joints[tree.getJointId(j)].idx_v])
    out["run.peak_root_bending_moment"] = float(s["root_bending_moment_peak_Nm"])
    out["run.end_root_bending_moment"] = float(result.root_bending_moment[-1])
    return out


class _Evaluations:
    """Every variant evaluated once (static and run), its failures kept by name."""

    def __init__(self, text: str, path: str, options: BudgetOptions, progress):
        self.text, self.path, self.options, self.progress = text, path, options, progress
        self.static: dict = {}
        self.run: dict = {}
        self.failures: dict = {}
        self.base_rows = None

    def _eval(self, kind: str, variant: Variant):
        store = self.static if kind == "static" else self.run
        if variant in store:
            return store[variant]
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", InputWarning)
                if kind == "static":
                    values = _static_values(self.text, self.path, variant, self.options)
                else:
                    values = _run_values(self.text, self.path, variant, self.options, self.base_rows)
        except Exception as exc:  # noqa: BLE001 -- a variant's failure is data: the budget names it and goes on
            values = None
            self.failures[f"{kind}: {variant.label()}"] = f"{type(exc).__name__}: {exc}"
        store[variant] = values
        if self.progress is not None:
            self.progress(f"{kind} {variant.label()}: {time.perf_counter() - t0:.1f} s")
        return values

    def static_values(self, variant: Variant):
        return self._eval("static", variant)

    def run_values(self, variant: Variant):
        values = self._eval("run", variant)
        if variant == Variant() and values is not None:
            self.base_rows = values.get("run.wake_rows")
        return values


# --------------------------------------------------------------------------------------------- the budget


def _difference(a: dict | None, b: dict | None, names) -> dict:
    """``a - b`` on ``names`` (``None`` where either is missing)."""
    return {n: (None if a is None or b is None or a.get(n) is None or b.get(n) is None else a[n] - b[n]) for n in names}


def _quantity_budget(name: str, value, swap_values: dict, swap_list, total) -> dict:
    """One quantity's budget: the terms' contributions (in-model additive swaps), the parts, sum, total."""
    kind = name.split(".", 1)[0]
    contributions, parts = {}, {}
    for term in TERMS:
        mine = [s for s in swap_list if s.term == term]
        if not mine:
            contributions[term] = None  # attachment: not declared
            continue
        acc, missing = 0.0, False
        for s in mine:
            v = swap_values[s.name].get(name)
            if (s.static if kind == "static" else s.run) is None:
                v = 0.0  # the swap does not apply here
            parts[s.name] = v
            if s.in_model and s.additive:
                if v is None:
                    missing = True
                else:
                    acc += v
        contributions[term] = None if missing else acc
    known = [v for v in contributions.values() if v is not None]
    total_sum = float(sum(known))
    t = total.get(name) if total is not None else None
    incomplete = any(contributions[term] is None for term in TERMS if any(s.term == term for s in swap_list))
    # a term not measured leaves the sum short of what the total holds: no interaction to report
    inter = None if t is None or t == 0.0 or incomplete else abs(t - total_sum) / abs(t)
    return {"value": value, "contributions": contributions, "parts": parts, "sum": total_sum, "total_measured": t,
            "interaction_rel": inter}  # fmt: skip


def _describe(name: str, value) -> dict:
    kind, what = name.split(".", 1)
    joint = what.split(".", 1)[1] if "." in what else None
    key = f"{kind}.{what.split('.', 1)[0]}" + (".JOINT" if joint else "")
    text = QUANTITY_KEYS[key].replace("JOINT", joint or "")
    where = "the static aeroelastic state" if kind == "static" else "the short run from the static state"
    return {"name": name, "description": text, "where": where, "unit": "N m", "value": value}


def budget(model_path: str, options: BudgetOptions = BudgetOptions(), progress=None) -> dict:
    """The error budget of ``model_path`` (module notes): the JSON of ``pinflex budget`` (:data:`BUDGET_KEYS`).

    Raises
    ------
    BudgetError
        A model file that cannot be read, a model whose own static state (or run) fails, an unknown quantity.
    """
    t0 = time.perf_counter()
    try:
        text = Path(model_path).read_text()
    except OSError as exc:
        raise BudgetError(f"{model_path}: cannot be read ({exc.strerror or exc})") from None
    ev = _Evaluations(text, str(model_path), options, progress)
    base_static = ev.static_values(Variant())
    if base_static is None:
        raise BudgetError(f"{model_path}: the model's own static state fails: {next(iter(ev.failures.values()))}")
    base_run = ev.run_values(Variant()) if options.t_end > 0 else None
    if options.t_end > 0 and base_run is None:
        raise BudgetError(f"{model_path}: the model's own run fails: {list(ev.failures.values())[-1]}")
    values = dict(base_static) | ({k: v for k, v in base_run.items() if k != "run.wake_rows"} if base_run else {})
    zero = [n for n, v in values.items() if v == 0.0]  # a free joint's moment: no error to budget
    values = {n: v for n, v in values.items() if v != 0.0}
    names = list(values)
    if not names:
        raise BudgetError(
            f"{model_path}: every quantity is exactly zero at its static state and over its run ({', '.join(zero)}): "
            "the model carries no load to budget (no incidence and no gravity?)"
        )
    swap_list = swaps(options)
    swap_values, merged = {}, {"static": Variant(), "run": Variant()}
    for s in swap_list:
        sv = {}
        for kind, pair in (("static", s.static), ("run", s.run if options.t_end > 0 else None)):
            if pair is None:
                continue
            get = ev.static_values if kind == "static" else ev.run_values
            coarse, refined = get(pair[0]), get(pair[1])
            sv |= _difference(refined, coarse, [n for n in names if n.startswith(kind + ".")])
            if s.in_model and s.additive:
                merged[kind] = merged[kind].merged(pair[1])
        swap_values[s.name] = sv
    total = dict(
        _difference(ev.static_values(merged["static"]), base_static, [n for n in names if n.startswith("static.")])
    )
    if options.t_end > 0:
        total |= _difference(ev.run_values(merged["run"]), base_run, [n for n in names if n.startswith("run.")])
    quantities = {n: _quantity_budget(n, values[n], swap_values, swap_list, total) for n in names}
    hinges = [n for n in names if n.startswith("static.hinge_moment.")]
    primary = options.quantity or (hinges[0] if hinges else "static.root_bending_moment")
    if primary not in quantities:
        raise BudgetError(f"--quantity {primary}: not a quantity of this model (known: {', '.join(names)})")
    q = quantities[primary]
    return sw.json_safe({
        "contributions": q["contributions"], "sum": q["sum"], "total_measured": q["total_measured"],
        "interaction_rel": q["interaction_rel"], "quantity": _describe(primary, values[primary]),
        "quantities": quantities,
        "swaps": {
            s.name: {"term": s.term, "refines": s.refines, "explanation": s.explanation, "in_model": s.in_model,
                     "additive": s.additive, "zero_because": s.zero_because or None, "values": swap_values[s.name]}
            for s in swap_list
        },
        "explanations": dict(EXPLANATIONS),
        "refined_static": merged["static"].label(), "refined_run": merged["run"].label() if options.t_end > 0 else None,
        "failures": ev.failures, "identically_zero": zero, "model": str(model_path),
        "options": {k: (v if not isinstance(v, dict) else {j: math.degrees(a) for j, a in v.items()})
                    for k, v in dataclasses.asdict(options).items()},
        "wall_s": time.perf_counter() - t0,
    })  # fmt: skip


# --------------------------------------------------------------------------------------------- the figure


def plot_budget(result: dict, path: str) -> Path:
    """The budget's figure (PNG): for every quantity, its terms' contributions, their sum and the measured total
    (bars, N m), and beside them the cost of the proxies the model does not use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = result["quantities"]
    names = list(qs)
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 1.9 * len(names) + 0.6), squeeze=False)
    proxies = [n for n, s in result["swaps"].items() if not s["in_model"]]
    for row, name in zip(axes, names):
        b = qs[name]
        labels = [*TERMS, "sum", "total"]
        vals = [b["contributions"][t] for t in TERMS] + [b["sum"], b["total_measured"]]
        y = np.arange(len(labels))
        row[0].barh(y, [0.0 if v is None else v for v in vals],
                    color=["C0"] * len(TERMS) + ["C1", "C3"])  # fmt: skip
        for i, v in enumerate(vals):
            if v is None:
                row[0].text(0.0, i, " not measured", va="center", fontsize=7, color="0.4")
        row[0].set_yticks(y, labels, fontsize=7)
        inter = b["interaction_rel"]
        row[0].set_title(f"{name} = {b['value']:.4g} N m (interaction {inter if inter is None else f'{inter:.2g}'})",
                         fontsize=8)  # fmt: skip
        pv = [b["parts"].get(p) for p in proxies]
        row[1].barh(np.arange(len(proxies)), [0.0 if v is None else v for v in pv], color="C2")
        row[1].set_yticks(np.arange(len(proxies)), proxies, fontsize=7)
        row[1].set_title("the error of a coarser map the model does not use (refined - coarse, N m)", fontsize=8)
        for ax in row:
            ax.axvline(0.0, color="k", lw=0.5)
            ax.tick_params(axis="x", labelsize=7)
    fig.suptitle(f"error budget of {Path(result['model']).name} (eq:error_decomposition)", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.35 / fig.get_figheight()))
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
