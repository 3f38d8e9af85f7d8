"""Gates of `pinflex verify ...`: the helper of :mod:`pinflex.verify.gates` and the command's exit status."""

from __future__ import annotations

import io
import json
import math

import pytest

from pinflex.cli import main
from pinflex.verify import attachment
from pinflex.verify.gates import Check, Relation, exit_status, failed_checks, gate_entries, worst

# ---------------------------------------------------------------- the helper


@pytest.mark.parametrize("relation", list(Relation))
def test_a_value_exactly_at_the_limit_passes(relation):
    assert Check("g", 0.25, 0.25, relation).passed


def test_both_relations():
    assert Check("g", 0.1, 0.2).passed and not Check("g", 0.3, 0.2).passed  # default: value <= limit
    assert Check("g", 0.3, 0.2, Relation.AT_LEAST).passed and not Check("g", 0.1, 0.2, Relation.AT_LEAST).passed
    assert Check("g", -1.0, 0.0).passed and not Check("g", -1.0, 0.0, Relation.AT_LEAST).passed


@pytest.mark.parametrize("relation", list(Relation))
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, None])
def test_a_value_that_is_not_finite_fails_and_is_written_as_null(relation, value):
    c = Check("g", value, 1.0, relation)
    assert not c.passed
    entry = c.to_json()
    assert entry["value"] is None and entry["passed"] is False and entry["limit"] == 1.0
    assert entry["relation"] == relation.value


def test_yes_no_gates():
    assert Check.holds("ok", True).passed and not Check.holds("ok", False).passed
    assert Check.holds("ok", True).to_json()["relation"] == ">="


def test_worst_of_many_values():
    assert worst([1.0, 3.0, 2.0]) == 3.0 and worst([1.0, 3.0, 2.0], Relation.AT_LEAST) == 1.0
    for values in ([1.0, math.nan], [None, 1.0], []):
        assert math.isnan(worst(values)) and math.isnan(worst(values, Relation.AT_LEAST))


def test_gate_entries_are_valid_json_and_fail_on_any_failed_gate():
    good = [Check("a", 1e-14, 1e-12), Check("b", 4.0, 3.8, Relation.AT_LEAST, "an order")]
    data = gate_entries(good)
    assert data["passed"] is True and list(data["checks"]) == ["a", "b"]
    assert data["checks"]["b"] == {"value": 4.0, "limit": 3.8, "relation": ">=", "passed": True, "what": "an order"}
    bad = gate_entries([*good, Check("c", math.nan, 1.0)])
    assert bad["passed"] is False
    assert json.loads(json.dumps(bad, allow_nan=False))["checks"]["c"]["value"] is None
    assert failed_checks(bad) == ["c = null (not finite), limit <= 1"]


def test_gate_entries_reject_duplicates_and_no_gates():
    with pytest.raises(ValueError, match="twice"):
        gate_entries([Check("a", 0.0, 1.0), Check("a", 0.0, 1.0)])
    with pytest.raises(ValueError, match="at least one"):
        gate_entries([])
    with pytest.raises(ValueError, match="finite"):
        Check("a", 0.0, math.nan)


def test_exit_status_prints_the_failed_gates():
    out, err = io.StringIO(), io.StringIO()
    data = gate_entries([Check("small", 2e-12, 1e-12), Check("order", 4.2, 3.8, Relation.AT_LEAST)])
    assert exit_status(data, "pinflex verify x", out, err) == 1
    assert "1 of 2 FAILED" in out.getvalue()
    assert err.getvalue().strip() == "pinflex verify x: gate failed: small = 2e-12, limit <= 1e-12"
    out, err = io.StringIO(), io.StringIO()
    assert exit_status(gate_entries([Check("order", 4.2, 3.8, Relation.AT_LEAST)]), "p", out, err) == 0
    assert "all 1 passed" in out.getvalue() and err.getvalue() == ""


# ---------------------------------------------------------------- the command (the attachment study: well under 1 s)


def test_passing_gates_exit_0(tmp_path, capsys):
    path = tmp_path / "attachment.json"
    assert main(["verify", "attachment", "--json", str(path), "--cases", "8"]) == 0
    data = json.loads(path.read_text())
    assert data["passed"] is True and all(c["passed"] for c in data["checks"].values())
    assert set(data["checks"]) >= {"reference_identity_max_error", "duality_max_rel_error", "jacobian_fd_max_rel_error"}
    captured = capsys.readouterr()
    assert "gates: all" in captured.out and "gate failed" not in captured.err


def test_a_failed_gate_exits_1_and_is_named_on_stderr(tmp_path, capsys, monkeypatch):
    # tighten one limit below what central differences can reach: the study's documented gates
    monkeypatch.setattr(attachment, "LIMITS", attachment.AttachmentLimits(jacobian_fd=1e-15))
    path = tmp_path / "attachment.json"
    assert main(["verify", "attachment", "--json", str(path), "--cases", "8"]) == 1
    data = json.loads(path.read_text())
    assert data["passed"] is False
    failed = [name for name, c in data["checks"].items() if not c["passed"]]
    assert failed == ["jacobian_fd_max_rel_error"]
    assert data["checks"]["jacobian_fd_max_rel_error"]["limit"] == 1e-15
    err = capsys.readouterr().err
    assert "gate failed: jacobian_fd_max_rel_error = " in err and "limit <= 1e-15" in err


def test_limits_given_in_the_options_override_the_module_limits():
    tight = attachment.AttachmentLimits(duality=0.0, station_bound_ratio=0.5)
    data = attachment.run_attachment_study(attachment.AttachmentStudyOptions(cases=4, limits=tight))
    assert not data["passed"]
    assert not data["checks"]["station_bound_worst_ratio"]["passed"]
    assert data["checks"]["duality_max_rel_error"]["limit"] == 0.0
