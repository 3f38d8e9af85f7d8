"""`pinflex verify cantilever`: the contract on a short record (the full study runs for minutes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinflex.verify.cantilever import CantileverStudyOptions, plot_cantilever_study, run_cantilever_study


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("cantilever")
    opts = CantileverStudyOptions(etas=(0.10, 0.25), reduced_elements=8, reference_elements=8, condensed=10, t_end=0.25)
    return run_cantilever_study(opts, csv_dir=str(out)), out


def test_contract_keys_csv_and_plot(short_study):
    data, out = short_study
    assert [c["eta"] for c in data["cases"]] == [0.10, 0.25]
    for c in data["cases"]:
        assert set(c["e2"]) == {"linear", "H2", "H2+H3"} and set(c["eA"]) == {"linear", "H2", "H2+H3"}
    assert set(data["mean_e2"]) == {"paper4", "all5"} and set(data["mean_eA"]) == {"paper4", "all5"}
    assert len(data["f_hz"]) == 3 and set(data["step_cost_ratio"]) == {"linear", "H2", "H2+H3"}
    csv = np.loadtxt(out / "eta0.10.csv", delimiter=",", skiprows=1)
    header = (out / "eta0.10.csv").read_text().splitlines()[0]
    assert header == "t,w_full,u_full,w_linear,w_H2,w_H2H3"
    assert np.max(np.diff(csv[:, 0])) <= 1e-3 + 1e-12 and csv.shape[1] == 6
    assert "kinetic_map_effect" in data["cases"][1]
    plot_cantilever_study(data, str(out / "fig.png"))
    assert (out / "fig.png").stat().st_size > 10_000
    json.dumps(data, allow_nan=False)


def test_reduced_routes_track_the_full_model_on_the_same_mesh(short_study):
    data, _ = short_study
    for c in data["cases"]:
        assert all(s == "completed" for s in c["route_status"].values())
        assert max(c["e2"].values()) < 0.05  # same mesh, three retained modes, 0.25 s of record
    for name in ("runs_completed", "e2_max_H2", "e2_max_H2H3"):
        assert data["checks"][name]["passed"], name
    assert set(data["checks"]) == {"runs_completed", "e2_max_H2", "e2_max_H2H3", "mean_e2_H2H3_over_linear"}
    assert isinstance(data["passed"], bool)
