"""Pass/fail gates of the verification studies (`pinflex verify ...`).

Every study turns the quantities it compares with an independent reference into a list of
:class:`Check` and adds :func:`gate_entries` of that list to its JSON: ``passed`` (True iff every
gate holds) and ``checks`` (``name -> {"value", "limit", "relation", "passed", "what"}``). The
command exits with status 1 when a gate fails (:func:`exit_status`).

A value that is not finite (NaN, infinity, a quantity below round-off that the study reports as
``None``) never passes a gate and is written as JSON ``null``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import TextIO

import numpy as np

__all__ = ["Check", "Relation", "exit_status", "failed_checks", "gate_entries", "worst"]


class Relation(str, Enum):
    """How a gate compares its value with its limit."""

    AT_MOST = "<="
    """The gate holds for ``value <= limit`` (errors, residuals, deviations)."""
    AT_LEAST = ">="
    """The gate holds for ``value >= limit`` (convergence orders, gains, flags)."""


@dataclass(frozen=True)
class Check:
    """One gate of a study.

    Attributes
    ----------
    name : str
        Key of the gate in the JSON ``checks`` object (unique within a study).
    value : float
        The measured quantity; ``None`` or a non-finite value fails the gate.
    limit : float
        The acceptance limit (finite).
    relation : Relation
        ``AT_MOST`` (``value <= limit``) or ``AT_LEAST`` (``value >= limit``).
    what : str
        A short description of the quantity, written to the JSON.
    """

    name: str
    value: float
    limit: float
    relation: Relation = Relation.AT_MOST
    what: str = ""

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("a gate needs a name")
        value = float("nan") if self.value is None else float(self.value)
        limit = float(self.limit)
        if not math.isfinite(limit):
            raise ValueError(f"gate {self.name!r}: the limit must be finite, got {self.limit!r}")
        object.__setattr__(self, "value", value)
        object.__setattr__(self, "limit", limit)
        object.__setattr__(self, "relation", Relation(self.relation))

    @classmethod
    def holds(cls, name: str, condition: bool, what: str = "") -> Check:
        """A yes/no gate: value 1 when ``condition`` holds, 0 otherwise, limit ``>= 1``."""
        return cls(name, 1.0 if bool(condition) else 0.0, 1.0, Relation.AT_LEAST, what)

    @property
    def passed(self) -> bool:
        """True iff the value is finite and on the right side of the limit (the limit itself passes)."""
        if not math.isfinite(self.value):
            return False
        if self.relation is Relation.AT_MOST:
            return self.value <= self.limit
        return self.value >= self.limit

    def to_json(self) -> dict:
        """``{"value", "limit", "relation", "passed", "what"}``; a non-finite value is ``None``."""
        return {
            "value": self.value if math.isfinite(self.value) else None,
            "limit": self.limit,
            "relation": self.relation.value,
            "passed": self.passed,
            "what": self.what,
        }


def worst(values: Iterable[float | None], relation: Relation = Relation.AT_MOST) -> float:
    """The value that decides a gate over many: the largest for ``AT_MOST``, the smallest for ``AT_LEAST``.

    NaN (or ``None``) as soon as one value is not finite, so that the gate fails; NaN for no values.
    """
    v = np.asarray([np.nan if x is None else x for x in values], dtype=float)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return float("nan")
    return float(v.max() if relation is Relation.AT_MOST else v.min())


def gate_entries(checks: Iterable[Check]) -> dict:
    """The two JSON entries of a study's gates: ``{"passed": bool, "checks": {name: entry}}``.

    Raises
    ------
    ValueError
        For no checks at all or a name used twice.
    """
    out: dict[str, dict] = {}
    for c in checks:
        if c.name in out:
            raise ValueError(f"gate {c.name!r} is defined twice")
        out[c.name] = c.to_json()
    if not out:
        raise ValueError("a study needs at least one gate")
    return {"passed": all(e["passed"] for e in out.values()), "checks": out}


def failed_checks(data: Mapping) -> list[str]:
    """One line per failed gate of a study's JSON dictionary: name, value and limit."""
    lines = []
    for name, e in data["checks"].items():
        if not e["passed"]:
            value = "null (not finite)" if e["value"] is None else f"{e['value']:.6g}"
            lines.append(f"{name} = {value}, limit {e['relation']} {e['limit']:.6g}")
    return lines


def exit_status(data: Mapping, prog: str, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Print the gate summary (``out``, default stdout) and every failed gate (``err``, default stderr).

    Returns
    -------
    int
        0 when all gates of ``data`` pass, 1 otherwise.
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    n = len(data["checks"])
    failed = failed_checks(data)
    if data["passed"] and not failed:
        print(f"  gates: all {n} passed", file=out)
        return 0
    print(f"  gates: {len(failed)} of {n} FAILED", file=out)
    for line in failed:
        print(f"{prog}: gate failed: {line}", file=err)
    return 1
