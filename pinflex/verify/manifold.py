"""`pinflex verify manifold`: static-manifold closure and potential consistency (paper Sec. 7.2).

For the paper's Table 1 cantilever (15 elements, 3 retained bending modes; the condensed basis is
the complete set of 16 second- and third-order modal derivatives, the paper uses 15 directions) the homological equations are solved through degree 3; the study reports the
closures ``c_2, c_3`` (eq:closure_metric), the common-order identity of the ``H_2`` and
``H_2 + H_3`` potentials (eq:potential_consistency), and, as an independent check, the distance
of the manifold from exact static condensation of the full-order beam (Newton on
``g_y(q, y) = 0`` with the exact nodal forces) at decreasing amplitudes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import beam as bm
from .. import lie
from .. import reduction as rd
from .beam import table1_section
from .gates import Check, Relation, gate_entries

__all__ = ["LIMITS", "ManifoldLimits", "ManifoldStudyOptions", "exact_condensation", "run_manifold_study"]


@dataclass(frozen=True)
class ManifoldLimits:
    """Gates of the manifold study (the limits of ``tests/test_reduction.py``).

    Attributes
    ----------
    closure : float
        Largest closure ``c_2``, ``c_3`` (eq:closure_metric).
    potential_consistency : float
        Largest relative common-order difference of the ``H2`` and ``H2+H3`` potentials.
    slope_H2, slope_H2H3 : float
        Smallest log-log slope of the distance to exact condensation against the amplitude
        (``O(q^3)`` expected for ``H2``, ``O(q^4)`` or better for ``H2+H3``).
    H2H3_over_H2 : float
        Largest ratio of the ``H2+H3`` and ``H2`` distances at the smallest amplitude.
    """

    closure: float = 1e-12
    potential_consistency: float = 1e-10
    slope_H2: float = 2.7
    slope_H2H3: float = 3.8
    H2H3_over_H2: float = 0.1


LIMITS = ManifoldLimits()
"""The gates :func:`run_manifold_study` applies when its options name none."""


@dataclass(frozen=True)
class ManifoldStudyOptions:
    """Fixture of the manifold study: 15 elements, 3 retained modes, condensed basis of
    :func:`pinflex.reduction.reduction_bases` (``condensed=None``: all 16 modal derivatives),
    the amplitudes of the check against exact condensation and the gates."""

    elements: int = 15
    retained: int = 3
    condensed: int | None = None
    kind: rd.CondensedBasisKind = rd.CondensedBasisKind.MODAL_DERIVATIVES
    amplitudes: tuple[float, ...] = (0.01, 0.005, 0.0025, 0.00125)
    limits: ManifoldLimits | None = None
    """Gates of the study; ``None``: the module's :data:`LIMITS` at run time."""


def exact_condensation(model: bm.BeamModel, bases: rd.ReductionBases, q: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """``y`` with ``Psi^T grad U(Phi q + Psi y) = 0`` for the full-order beam (Newton, central-difference Jacobian).

    ``grad_x U = dexp_{-x_k}^T f_k`` node by node, with ``f`` the exact internal force in right
    increments: no polynomial expansion is involved.
    """

    def g(y):
        x = bases.phi @ q + bases.psi @ y
        xk = np.concatenate([np.zeros(6), x]).reshape(-1, 6)
        f = bm.internal_force(model, bm.poses_from_coordinates(model, xk))
        grad = np.einsum("kji,kj->ki", lie.dexp(-xk), f).reshape(-1)[6:]
        return bases.psi.T @ grad

    y = np.array(y0, dtype=float)
    r0 = np.linalg.norm(g(np.zeros_like(y)))
    eps = 1e-6 * max(np.abs(q).max(), np.abs(y).max())
    for _ in range(30):
        r = g(y)
        if np.linalg.norm(r) < 1e-13 * r0:
            break
        J = np.stack([(g(y + eps * e) - g(y - eps * e)) / (2 * eps) for e in np.eye(len(y))], axis=1)
        y = y + np.linalg.solve(J, -r)
    return y


def run_manifold_study(options: ManifoldStudyOptions = ManifoldStudyOptions()) -> dict:
    """Closure, potential consistency and distance to exact condensation; JSON dictionary.

    The dictionary carries ``passed`` and ``checks`` (:func:`pinflex.verify.gates.gate_entries`)
    with the gates of ``options.limits`` (:class:`ManifoldLimits`).
    """
    t0 = time.perf_counter()
    o = options
    model = bm.straight_beam("table1", 1.0, o.elements, table1_section())
    bases = rd.reduction_bases(model, o.retained, o.condensed, o.kind)
    manifold = rd.static_manifold(model, bases, degree=3)
    c = manifold.closures
    rng = np.random.default_rng(3)
    qbar = rng.normal(size=o.retained)
    # modal amplitudes scaled so that the largest nodal coordinate of Phi q equals the amplitude (m, rad)
    qbar *= 1.0 / np.abs(bases.phi @ qbar).max()
    errors = {"H2": [], "H2+H3": []}
    for a in o.amplitudes:
        q = a * qbar
        y_exact = exact_condensation(model, bases, q, manifold.h()(q))
        errors["H2"].append(float(np.linalg.norm(manifold.h(2)(q) - y_exact)))
        errors["H2+H3"].append(float(np.linalg.norm(manifold.h(3)(q) - y_exact)))
    amps = np.asarray(o.amplitudes)
    slopes = {k: float(np.polyfit(np.log(amps), np.log(v), 1)[0]) for k, v in errors.items()}
    lim = LIMITS if o.limits is None else o.limits
    consistency = rd.potential_consistency(model, manifold)
    e2, e3 = errors["H2"][-1], errors["H2+H3"][-1]
    checks = [
        Check("c2", c[0], lim.closure, what="closure of the degree-2 homological equation"),
        Check("c3", c[1], lim.closure, what="closure of the degree-3 homological equation"),
        Check.holds(
            "closure_denominators_positive",
            all(d > 0 for d in manifold.denominators),
            what="every closure denominator is positive (the closures are defined)",
        ),
        Check(
            "potential_consistency_max_rel",
            consistency,
            lim.potential_consistency,
            what="common-order difference of the H2 and H2+H3 potentials",
        ),
        Check(
            "exact_condensation_slope_H2",
            slopes["H2"],
            lim.slope_H2,
            Relation.AT_LEAST,
            what="order of the H2 distance to exact static condensation (3 expected)",
        ),
        Check(
            "exact_condensation_slope_H2H3",
            slopes["H2+H3"],
            lim.slope_H2H3,
            Relation.AT_LEAST,
            what="order of the H2+H3 distance to exact static condensation (at least 4 expected)",
        ),
        Check(
            "exact_condensation_H2H3_over_H2",
            e3 / e2 if e2 > 0 else float("nan"),
            lim.H2H3_over_H2,
            what="H2+H3 over H2 distance at the smallest amplitude",
        ),
    ]
    return {
        "c2": c[0],
        "c3": c[1],
        "closure_denominators": manifold.denominators,
        "closure_numerators": manifold.residual_norms,
        "potential_consistency_max_rel": consistency,
        "exact_condensation": {
            "max_nodal_coordinate": list(o.amplitudes),
            "error": errors,
            "slopes": slopes,
            "expected_min_slopes": {"H2": 3, "H2+H3": 4},
        },
        "retained_frequencies_hz": bases.frequencies_hz.tolist(),
        "fixture": {
            "elements": o.elements,
            "retained": o.retained,
            "condensed": int(bases.psi.shape[1]),
            "condensed_basis": o.kind.value,
        },
        "wall_s": time.perf_counter() - t0,
        **gate_entries(checks),
    }
