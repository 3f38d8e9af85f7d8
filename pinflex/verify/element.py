"""`pinflex verify element`: convergence campaign of the reference-anchored cards (paper Sec. 7.1).

The paper's baseline (one ``d0``, one direction, ``h`` from 0.12 to 0.021, eq:d_error) is
reproduced as ``paper_case``, then extended as the paper asks: several reference geometries
(straight, curved, twisted, rotations up to 1 rad), several perturbation directions each, for
``d`` and for ``sigma`` at ``lam in {0.25, 0.5, 0.75}``, values and directional derivatives
(eq:action_order), rigid motions, endpoint identities, and the coefficient-by-coefficient
comparison with the independent truncated-power-series oracle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import element as el
from ..poly import Poly
from .gates import Check, Relation, gate_entries, worst
from .oracle import oracle_delta_d, oracle_sigma
from .reference import DIGITS, exact_parity_parts

PAPER_CASE_GEOMETRY = 5
"""Index of the reference geometry whose first direction is the paper-style baseline."""

__all__ = [
    "LIMITS",
    "ElementLimits",
    "ElementStudyOptions",
    "ReferenceGeometry",
    "plot_element_study",
    "reference_geometries",
    "run_element_study",
]


@dataclass(frozen=True)
class ReferenceGeometry:
    """One element reference: ``d0 = L_e * (strain of the reference)``, m and rad."""

    name: str
    d0: tuple[float, float, float, float, float, float]


def reference_geometries() -> list[ReferenceGeometry]:
    """The campaign's reference elements (rotation angles 0 to 1 rad)."""
    u = np.array([0.6, 0.48, 0.64])
    u = u / np.linalg.norm(u)
    return [
        ReferenceGeometry("straight", (0.25, 0.0, 0.0, 0.0, 0.0, 0.0)),
        ReferenceGeometry("curved_inplane_0.3rad", (0.25, 0.0, 0.0, 0.0, 0.0, 0.3)),
        ReferenceGeometry("curved_outofplane_0.6rad", (0.25, 0.0, 0.0, 0.0, 0.6, 0.0)),
        ReferenceGeometry("pretwisted_0.5rad", (0.25, 0.0, 0.0, 0.5, 0.0, 0.0)),
        ReferenceGeometry("helix_0.89rad", (0.25, 0.0, 0.0, 0.4, 0.0, 0.8)),
        ReferenceGeometry("sheared_curved_twisted", (0.2, 0.03, -0.02, 0.2, -0.3, 0.4)),
        ReferenceGeometry("oblique_1rad", (0.3, 0.0, 0.0, *(1.0 * u))),
        ReferenceGeometry("long_bend_1rad", (0.5, 0.0, 0.0, 0.0, 0.0, 1.0)),
    ]


@dataclass(frozen=True)
class ElementLimits:
    """Gates of the element campaign (the limits of ``tests/test_verify_element.py``).

    Attributes
    ----------
    paper_slope : float
        Largest ``|slope - (N + 1)|`` of the paper case's raw ``d`` errors over ``N``.
    lead_slope : float
        Largest ``|slope - expected|`` of the parity-resolved leading part, per quantity, over
        every case and degree (a case below round-off fails).
    next_slope_shortfall : float
        Largest amount by which a measured slope of the complementary parity part falls short of
        its expected order (one above the leading part), per quantity.
    next_measured_fraction : float
        Smallest fraction of the cases whose complementary part is above round-off, per degree.
    rigid_reference, endpoint_identity : float
        Largest error of the rigid-motion and endpoint identities.
    oracle : float
        Largest relative coefficient difference from the truncated-power-series oracle
        (the issue asks for 1e-10).
    """

    paper_slope: float = 0.01
    lead_slope: float = 0.05
    next_slope_shortfall: float = 0.15
    next_measured_fraction: float = 0.5
    rigid_reference: float = 1e-13
    endpoint_identity: float = 1e-13
    oracle: float = 1e-12


LIMITS = ElementLimits()
"""The gates :func:`run_element_study` applies when its options name none."""


@dataclass(frozen=True)
class ElementStudyOptions:
    """Options of the element campaign.

    Attributes
    ----------
    h_max, h_min, n_h
        Perturbation scales ``h`` (geometric, the paper's 0.12 to 0.021 by default).
    directions_per_geometry
        Random unit chart directions ``zbar`` per reference geometry (each a case).
    lambdas
        Element coordinates at which ``sigma`` is checked.
    max_degree
        Cards of degrees ``1..max_degree`` are built and checked.
    seed
        Seed of the direction generator (the campaign is reproducible).
    oracle
        Compare the top-degree cards with the truncated-power-series oracle.
    limits
        Gates of the campaign; ``None``: the module's :data:`LIMITS` at run time.
    """

    h_max: float = 0.12
    h_min: float = 0.021
    n_h: int = 8
    directions_per_geometry: int = 4
    lambdas: tuple[float, ...] = (0.25, 0.5, 0.75)
    max_degree: int = 5
    seed: int = 20261212
    oracle: bool = True
    limits: ElementLimits | None = None


QUANTITIES = ("d", "sigma", "d_action", "sigma_action")
"""Measured quantities: values of ``delta d`` and ``sigma`` (error ``O(h^(N+1))``) and their
directional derivatives (eq:action_order, error ``O(h^N)``)."""

_LEAD_OFFSET = {"d": 1, "sigma": 1, "d_action": 0, "sigma_action": 0}


@dataclass
class ElementStudyResult:
    """Everything the campaign computed; :meth:`to_json` gives the contract keys.

    ``slopes[quantity][kind][N]`` lists one slope per case (per case and ``lam`` for sigma), with
    ``kind`` one of ``"lead"`` (parity-resolved leading part, the contract slopes), ``"next"``
    (the complementary part, expected one order higher) and ``"plain"`` (least squares on the
    raw error, as the paper's Fig. 1). ``limits`` are the gates of :meth:`checks` (``None``: the
    module's :data:`LIMITS`); the oracle gate exists only when the oracle was compared.
    """

    h: np.ndarray
    paper_errors: dict[int, np.ndarray]
    paper_slopes: dict[int, float]
    paper_lead_slopes: dict[int, float]
    slopes: dict[str, dict[str, dict[int, list[float]]]]
    case_errors: dict[int, list[np.ndarray]]
    rigid_reference_max_error: float
    endpoint_identity_max_error: float
    oracle_max_coefficient_difference: float
    oracle_max_abs_coefficient_difference: float
    oracle_max_elementwise_rel_significant: float
    cases: list[dict]
    lambdas: tuple[float, ...]
    wall_s: float = 0.0
    limits: ElementLimits | None = None
    oracle_compared: bool = True

    def checks(self) -> list[Check]:
        """The campaign's gates (:class:`ElementLimits`)."""
        lim = LIMITS if self.limits is None else self.limits
        out = [
            Check(
                "paper_case_slope_max_deviation",
                worst(abs(v - (n + 1)) for n, v in self.paper_slopes.items()),
                lim.paper_slope,
                what="max over N of |slope - (N + 1)| of the paper case's raw d error",
            )
        ]
        fractions = []
        for q in QUANTITIES:
            expected = _LEAD_OFFSET[q]
            out.append(
                Check(
                    f"{q}_slopes_max_deviation",
                    worst(abs(v - (n + expected)) for n, vals in self.slopes[q]["lead"].items() for v in vals),
                    lim.lead_slope,
                    what=f"max |slope - (N + {expected})| of the leading parity part over all cases and N",
                )
            )
            shortfall = []
            for n, vals in self.slopes[q]["next"].items():
                v = np.asarray(vals, dtype=float)
                fin = v[np.isfinite(v)]  # a part below round-off has no slope
                fractions.append(fin.size / v.size if v.size else float("nan"))
                shortfall.append(float((n + expected + 1) - fin.min()) if fin.size else float("nan"))
            out.append(
                Check(
                    f"{q}_slopes_next_max_shortfall",
                    worst(shortfall),
                    lim.next_slope_shortfall,
                    what=f"max of (N + {expected + 1}) - slope of the complementary parity part",
                )
            )
        out += [
            Check(
                "next_slopes_min_measured_fraction",
                worst(fractions, Relation.AT_LEAST),
                lim.next_measured_fraction,
                Relation.AT_LEAST,
                what="smallest fraction of cases with the complementary part above round-off",
            ),
            Check(
                "rigid_reference_max_error",
                self.rigid_reference_max_error,
                lim.rigid_reference,
                what="rigid motions of the reference element: d = d0 and sigma = Ad(Exp(-lam d0)) q_a",
            ),
            Check(
                "endpoint_identity_max_error",
                self.endpoint_identity_max_error,
                lim.endpoint_identity,
                what="sigma(0) = q_a and sigma(1) = q_b for the cards and the exact map",
            ),
        ]
        if self.oracle_compared:
            out.append(
                Check(
                    "oracle_max_coefficient_difference",
                    self.oracle_max_coefficient_difference,
                    lim.oracle,
                    what="relative coefficient difference of the top-degree cards from the oracle",
                )
            )
        return out

    def to_json(self) -> dict:
        def clean(v):
            return None if v is None or not np.isfinite(v) else float(v)

        def k(dct):
            return {str(n): clean(v) for n, v in dct.items()}

        summary = {}
        for q in QUANTITIES:
            for kind in ("lead", "next", "plain"):
                key = f"{q}_slopes" if kind == "lead" else f"{q}_slopes_{kind}"
                summary[key] = {}
                expected_offset = _LEAD_OFFSET[q] + (1 if kind == "next" else 0)
                for n, vals in self.slopes[q][kind].items():
                    v = np.asarray(vals, dtype=float)
                    fin = v[np.isfinite(v)]
                    summary[key][str(n)] = {
                        "expected": n + expected_offset,
                        "min": clean(fin.min()) if fin.size else None,
                        "max": clean(fin.max()) if fin.size else None,
                        "max_abs_deviation": clean(np.abs(fin - n - expected_offset).max()) if fin.size else None,
                        "count": int(v.size),
                        "below_round_off": int(v.size - fin.size),
                    }
        out = {
            "summary": summary,
            "paper_case": {
                "d0": list(reference_geometries()[PAPER_CASE_GEOMETRY].d0),
                "h": self.h.tolist(),
                "errors": {str(n): e.tolist() for n, e in self.paper_errors.items()},
                "slopes": k(self.paper_slopes),
                "lead_slopes": k(self.paper_lead_slopes),
            },
        }
        for q in QUANTITIES:
            out[f"{q}_slopes"] = {str(n): [clean(x) for x in v] for n, v in self.slopes[q]["lead"].items()}
            for kind in ("next", "plain"):
                out[f"{q}_slopes_{kind}"] = {str(n): [clean(x) for x in v] for n, v in self.slopes[q][kind].items()}
        out.update(
            {
                "slope_method": (
                    "least squares of log error against log h over the points above the round-off floor "
                    "(100 eps max|part|, at least 3 points, else null). The error e(h) along +-h zbar is "
                    "split by parity: lead = |e(h) + (-1)^p e(-h)|/2 holds the degrees p, p+2, ... with "
                    "p = N+1 for values and N for actions (the contract slopes); next = the complementary "
                    "part (degrees p+1, p+3, ...), expected one order higher. For values the exact parts are "
                    "formed in 40-digit arithmetic and the card's even and odd parts evaluated separately, so "
                    "each part is accurate to its own size. plain = the raw error, as the paper (same floor)."
                ),
                "rigid_reference_max_error": self.rigid_reference_max_error,
                "endpoint_identity_max_error": self.endpoint_identity_max_error,
                "oracle_max_coefficient_difference": clean(self.oracle_max_coefficient_difference),
                "oracle_max_abs_coefficient_difference": clean(self.oracle_max_abs_coefficient_difference),
                "oracle_max_elementwise_rel_significant": clean(self.oracle_max_elementwise_rel_significant),
                "oracle_relative_measure": (
                    "max over coefficients of |c_card - c_oracle| / max |c_oracle| over the coefficients of the "
                    "same total degree (all six outputs), or over the linear part's scale for a degree that is "
                    "structurally zero (all oracle coefficients below 1e-12 of it, as the constant term); the "
                    "elementwise value is |dc|/|c| over coefficients with |c| >= 1e-3 of their degree's scale"
                ),
                "n_cases": len(self.cases),
                "lambdas": list(self.lambdas),
                "h_range": [float(self.h[0]), float(self.h[-1])],
                "reference_precision_digits": DIGITS,
                "cases": self.cases,
                "wall_s": self.wall_s,
                **gate_entries(self.checks()),
            }
        )
        return out


def _slope(h: np.ndarray, err: np.ndarray, floor: float = 0.0) -> float:
    """Least-squares slope of ``log err`` against ``log h`` over the points above ``floor``."""
    keep = np.isfinite(err) & (err > floor)
    if keep.sum() < 3:
        return float("nan")
    return float(np.polyfit(np.log(h[keep]), np.log(err[keep]), 1)[0])


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def _poly_parity_split(p: Poly) -> tuple[Poly, Poly]:
    """The even-degree and odd-degree parts of a polynomial map."""
    even, odd = p.coeffs.copy(), p.coeffs.copy()
    for k in range(p.basis.degree + 1):
        (odd if k % 2 == 0 else even)[..., p.basis.block(k)] = 0.0
    return Poly(p.basis, even), Poly(p.basis, odd)


def _directional_derivative(p: Poly, dz: np.ndarray) -> Poly:
    """The polynomial map ``z -> Dp(z)[dz]``."""
    return Poly(p.basis, np.einsum("ijm,j->im", p.jacobian().coeffs, dz))


def _coefficient_differences(card, oracle) -> tuple[float, float, float]:
    """Differences of two polynomial maps, coefficient by coefficient, per total degree ``k``.

    Returns ``(relative, absolute, elementwise)``: ``relative`` is the largest ``|c_card - c_oracle|``
    over the largest ``|c_oracle|`` of the same degree (all six outputs), or over the linear part's
    scale for a degree whose oracle coefficients are all below 1e-12 of it (structurally zero, as
    the constant term); ``elementwise`` is the largest ``|dc| / |c_oracle|`` over coefficients at
    least 1e-3 of their degree's scale.
    """
    b = card.basis
    linear_scale = float(np.abs(oracle.coeffs[..., b.block(1)]).max())
    worst_rel, worst_abs, worst_elem = 0.0, 0.0, 0.0
    for k in range(b.degree + 1):
        s = b.block(k)
        c, o = card.coeffs[..., s], oracle.coeffs[..., s]
        diff = np.abs(c - o)
        scale = float(np.abs(o).max())
        worst_abs = max(worst_abs, float(diff.max()))
        if scale <= 1e-12 * linear_scale:  # structurally zero degree (e.g. the constant term)
            worst_rel = max(worst_rel, float(diff.max()) / linear_scale)
            continue
        worst_rel = max(worst_rel, float(diff.max()) / scale)
        significant = np.abs(o) >= 1e-3 * scale
        worst_elem = max(worst_elem, float((diff[significant] / np.abs(o[significant])).max()))
    return worst_rel, worst_abs, worst_elem


def run_element_study(options: ElementStudyOptions = ElementStudyOptions(), progress=None) -> ElementStudyResult:
    """Run the campaign; ``progress(msg)`` is called per geometry when given."""
    t0 = time.perf_counter()
    opts = options
    if opts.directions_per_geometry < 1 or opts.n_h < 3 or not (0 < opts.h_min < opts.h_max):
        raise ValueError(f"invalid element study options: {opts}")
    h = np.geomspace(opts.h_max, opts.h_min, opts.n_h)
    degrees = list(range(1, opts.max_degree + 1))
    rng = np.random.default_rng(opts.seed)
    geoms = reference_geometries()

    slopes = {q: {kind: {n: [] for n in degrees} for kind in ("lead", "next", "plain")} for q in QUANTITIES}
    case_errors = {n: [] for n in degrees}
    paper_errors, paper_slopes, paper_lead = {}, {}, {}
    rigid_err = 0.0
    endpoint_err = 0.0
    oracle_block, oracle_abs, oracle_elem = 0.0, 0.0, 0.0
    cases = []
    eps = np.finfo(float).eps

    def record(q, n, parts, case_key):
        """Slopes of one quantity for one degree from the (even, odd) parts of approximation and exact
        values; returns the raw error norms."""
        (a_even, a_odd), (x_even, x_odd) = parts
        e_even, e_odd = a_even - x_even, a_odd - x_odd
        lead_is_even = (n + _LEAD_OFFSET[q]) % 2 == 0
        e_lead, e_next = (e_even, e_odd) if lead_is_even else (e_odd, e_even)
        x_lead, x_next = (x_even, x_odd) if lead_is_even else (x_odd, x_even)
        plain = np.linalg.norm(e_even + e_odd, axis=-1)
        for kind, e, x in (("lead", e_lead, x_lead), ("next", e_next, x_next)):
            floor = 100.0 * eps * float(np.abs(x).max())
            slopes[q][kind][n].append(_slope(h, np.linalg.norm(e, axis=-1), floor))
        plain_floor = 100.0 * eps * float(np.abs(x_even + x_odd).max())
        slopes[q]["plain"][n].append(_slope(h, plain, plain_floor))
        if case_key is not None:
            lead_slope = slopes[q]["lead"][n][-1]
            case_key.setdefault(str(n), []).append(lead_slope if np.isfinite(lead_slope) else None)
        return plain

    for gi, g in enumerate(geoms):
        if progress:
            progress(f"geometry {gi + 1}/{len(geoms)}: {g.name}")
        d0 = np.array(g.d0)
        cards = {n: el.build_card(d0, n) for n in degrees}
        sig = {(n, lam): cards[n].sigma(lam) for n in degrees for lam in opts.lambdas}
        split = {
            key: _poly_parity_split(p)
            for key, p in [((n, None), cards[n].delta_d) for n in degrees] + list(sig.items())
        }
        dirs = [_unit(rng, 12) for _ in range(opts.directions_per_geometry)]
        for di, zbar in enumerate(dirs):
            dz = _unit(rng, 12)
            z = h[:, None] * zbar[None, :]
            case = {
                "geometry": g.name,
                "d0": list(g.d0),
                "direction": zbar.tolist(),
                "action_direction": dz.tolist(),
                "d_slopes": {},
                "sigma_slopes": {},
                "d_errors": {},
                "sigma_errors": {},
            }
            for lam in (None,) + tuple(opts.lambdas):
                exact = exact_parity_parts(d0, z, lam)
                exact_act = exact_parity_parts(d0, z, lam, direction=dz)
                for n in degrees:
                    p_even, p_odd = split[(n, lam)]
                    p = cards[n].delta_d if lam is None else sig[(n, lam)]
                    a_even, a_odd = _poly_parity_split(_directional_derivative(p, dz))
                    card_act = (a_even(z), a_odd(z))
                    if lam is None:
                        plain = record("d", n, ((p_even(z), p_odd(z)), exact), case["d_slopes"])
                        case["d_errors"][str(n)] = plain.tolist()
                        case_errors[n].append(plain)
                        record("d_action", n, (card_act, exact_act), None)
                        if gi == PAPER_CASE_GEOMETRY and di == 0:
                            paper_errors[n] = plain
                            paper_slopes[n] = _slope(h, plain)
                            paper_lead[n] = slopes["d"]["lead"][n][-1]
                    else:
                        plain = record("sigma", n, ((p_even(z), p_odd(z)), exact), case["sigma_slopes"])
                        case["sigma_errors"].setdefault(str(n), []).append(plain.tolist())
                        record("sigma_action", n, (card_act, exact_act), None)
            cases.append(case)

        # rigid motions of the reference element: r = 0 gives d = d0 and sigma = Ad(Exp(-lam d0)) q_a exactly
        qa = 0.12 * np.stack([_unit(rng, 6) for _ in range(8)])
        z0 = np.concatenate([qa, np.zeros_like(qa)], axis=-1)
        for n in degrees:
            rigid_err = max(rigid_err, float(np.max(np.abs(cards[n].delta_d(z0)))))
            for lam in opts.lambdas:
                exact = qa @ el.lie.Ad(el.lie.exp(-lam * d0)).T
                rigid_err = max(rigid_err, float(np.max(np.abs(sig[(n, lam)](z0) - exact))))
        # endpoint identities sigma(0) = q_a, sigma(1) = q_b, for the cards and the exact map
        zs = 0.12 * np.stack([_unit(rng, 12) for _ in range(8)])
        qb = el.endpoints_from_chart(d0, zs[:, :6], zs[:, 6:])
        for n in degrees:
            endpoint_err = max(endpoint_err, float(np.max(np.abs(cards[n].sigma(0.0)(zs) - zs[:, :6]))))
            endpoint_err = max(endpoint_err, float(np.max(np.abs(cards[n].sigma(1.0)(zs) - qb))))
        endpoint_err = max(
            endpoint_err, float(np.max(np.abs(el.section_coordinate(d0, zs[:, :6], qb, 0.0) - zs[:, :6])))
        )
        endpoint_err = max(endpoint_err, float(np.max(np.abs(el.section_coordinate(d0, zs[:, :6], qb, 1.0) - qb))))
        # independent oracle, coefficient by coefficient, through the top degree
        if opts.oracle:
            top = opts.max_degree
            pairs = [(cards[top].delta_d, oracle_delta_d(d0, top))]
            pairs += [(sig[(top, lam)], oracle_sigma(d0, lam, top)) for lam in opts.lambdas]
            for card_poly, oracle_poly in pairs:
                blk, ab, elem = _coefficient_differences(card_poly, oracle_poly)
                oracle_block, oracle_abs, oracle_elem = (
                    max(oracle_block, blk),
                    max(oracle_abs, ab),
                    max(oracle_elem, elem),
                )

    return ElementStudyResult(
        h=h,
        paper_errors=paper_errors,
        paper_slopes=paper_slopes,
        paper_lead_slopes=paper_lead,
        slopes=slopes,
        case_errors=case_errors,
        rigid_reference_max_error=rigid_err,
        endpoint_identity_max_error=endpoint_err,
        oracle_max_coefficient_difference=oracle_block if opts.oracle else float("nan"),
        oracle_max_abs_coefficient_difference=oracle_abs if opts.oracle else float("nan"),
        oracle_max_elementwise_rel_significant=oracle_elem if opts.oracle else float("nan"),
        cases=cases,
        lambdas=tuple(opts.lambdas),
        wall_s=time.perf_counter() - t0,
        limits=LIMITS if opts.limits is None else opts.limits,
        oracle_compared=opts.oracle,
    )


def plot_element_study(result: ElementStudyResult, path: str) -> None:
    """Error against ``h`` on log-log axes, one line per degree (paper Fig. 1), plus all cases."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(result.paper_errors)))
    ax = axes[0]
    for c, (n, e) in zip(colors, result.paper_errors.items()):
        ax.loglog(result.h, e, "o-", color=c, label=f"$N_d={n}$, slope {result.paper_slopes[n]:.3f}")
    ax.set_xlabel("perturbation scale $h$")
    ax.set_ylabel(r"$e_{d,N_d}(h)=\|\delta d^{[N_d]}-\delta d_{\rm exact}\|_2$")
    ax.set_title("paper case: one $d_0$, one direction")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax = axes[1]
    for c, (n, errs) in zip(colors, result.case_errors.items()):
        for i, e in enumerate(errs):
            ax.loglog(result.h, e, "-", color=c, alpha=0.35, lw=0.8, label=f"$N_d={n}$" if i == 0 else None)
    ax.set_xlabel("perturbation scale $h$")
    ax.set_title(f"all {len(result.cases)} cases (8 references x directions)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
