"""`pinflex verify beam`: the contract keys on a reduced campaign (the full one runs for minutes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinflex.verify.beam import BeamStudyOptions, elastica_reference, plot_beam_study, run_beam_study

REQUIRED = [
    "elastica",
    "end_moment_circle_error",
    "bend45",
    "bend45_8",
    "frequencies_hz",
    "energy_drift",
    "mesh_convergence",
    "rigid_limit_rel_error",
]


@pytest.fixture(scope="module")
def small_study():
    opts = BeamStudyOptions(
        elastica_elements=16,
        bend45_elements=8,
        converged_frequency_elements=30,
        drift_periods=0.25,
        dt=1e-3,
        t_end=0.05,
        mesh_elements=(4, 8),
    )
    return run_beam_study(opts)


def test_contract_keys_and_shapes(small_study, tmp_path):
    d = small_study
    for key in REQUIRED:
        assert key in d, key
    assert [r["k"] for r in d["elastica"]] == [1.0, 2.0, 5.0, 10.0]
    assert set(d["elastica"][0]) >= {"k", "w_over_L", "u_over_L", "w_ref", "u_ref", "elements"}
    assert set(d["bend45"]) >= {"radial", "tangential", "out_of_plane", "elements"}
    assert set(d["frequencies_hz"]) >= {"15", "converged"} and len(d["frequencies_hz"]["15"]) == 3
    plot_beam_study(d, str(tmp_path / "beam.png"))
    assert (tmp_path / "beam.png").stat().st_size > 10_000
    d = dict(d)
    d.pop("_histories")
    json.dumps(d, allow_nan=False)


def test_small_campaign_figures(small_study):
    d = small_study
    assert max(r["w_rel_error"] for r in d["elastica"]) < 2e-3  # 16 elements
    assert d["end_moment_circle_error"] < 1e-9
    np.testing.assert_allclose(d["frequencies_hz"]["15"], [4.939, 31.108, 87.813], atol=1.5e-3)
    assert d["energy_drift"] < 1e-8
    assert d["rigid_limit_rel_error"] < 1e-12


def test_gates_of_the_small_campaign(small_study):
    checks = small_study["checks"]
    assert isinstance(small_study["passed"], bool)
    for name in ("end_moment_circle_error", "frequencies_15_max_abs_error_hz", "energy_drift", "rigid_limit_rel_error"):
        assert checks[name]["passed"], name
    assert not checks["elastica_max_rel_error"]["passed"]  # 16 elements: coarser than the gate's 32
    assert "mesh_convergence_min_order" not in checks  # two meshes give one difference, no order
    assert all(set(c) >= {"value", "limit", "relation", "passed"} for c in checks.values())


def test_elastica_reference_against_published_values():
    # Mattiasson's elliptic-integral tables for the dead-loaded cantilever
    w, u = elastica_reference(1.0)
    assert w == pytest.approx(0.30172, abs=2e-5) and u == pytest.approx(0.05643, abs=2e-5)
    w, u = elastica_reference(10.0)
    assert w == pytest.approx(0.81061, abs=2e-5) and u == pytest.approx(0.55500, abs=2e-5)
