"""`pinflex verify coupled`: the coupled answer's convergence study (issue 20, item 6)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinflex.cli import main
from pinflex.verify import coupled


@pytest.mark.parametrize("p", [1.0, 2.0, 3.5])
def test_observed_order_and_richardson_are_exact_for_a_power_law(p):
    # f(h) = f0 + C h^p on h, h/2, h/4: the observed order is p and the extrapolated value f0, exactly
    f0, C, h = 1.7, -0.3, 0.01
    f = [f0 + C * (h / 2**k) ** p for k in range(3)]
    order, ext = coupled.observed_order(*f)
    assert order == pytest.approx(p, rel=1e-6) and ext == pytest.approx(f0, rel=1e-12)  # (round-off in the differences)


def test_no_order_outside_the_asymptotic_range():
    assert coupled.observed_order(1.0, 2.0, 1.0) == (None, 1.0)  # the differences change sign
    assert coupled.observed_order(1.0, 1.1, 1.3) == (None, 1.3)  # they grow
    assert coupled.observed_order(1.0, 1.0, 1.0) == (None, 1.0)  # converged to the last digit
    # differences at round-off: a quantity the refinement does not change (a static start's peak) has no order
    assert coupled.observed_order(17.0, 17.0 + 4e-14, 17.0 + 5e-14) == (None, 17.0 + 5e-14)


def test_refined_model_text_multiplies_every_panel_count():
    text = '<pinflex:surface name="a" chordwise="4" spanwise="6" x_ref="0.25"/><x chordwise="3" spanwise="10"/>'
    out = coupled._refined_text(text, 4)
    assert 'chordwise="16" spanwise="24"' in out and 'chordwise="12" spanwise="40"' in out and 'x_ref="0.25"' in out


def test_a_reduced_campaign_writes_every_key_and_gates_its_route(tmp_path, capsys):
    # 0.05 s of the main job: three time steps, two panel levels (no panel order then), and full order
    out = tmp_path / "coupled.json"
    args = ["verify", "coupled", "--t-end", "0.05", "--dt-levels", "3", "--panel-levels", "2", "--json", str(out)]
    code = main(args + ["--plot", str(tmp_path / "coupled.png")])
    data = json.loads(out.read_text())
    for key in ("dt_order", "panel_order", "default_error_rel", "route_vs_full_max_rel", "route_cost_ratio"):
        assert key in data, key
    assert data["panel_order"] is None and data["checks"]["panel_order"]["passed"] is False  # two levels only
    assert code == 1 and "gate failed: panel_order" in capsys.readouterr().err
    assert data["route_vs_full_max_rel"] < 0.01 and data["route_cost_ratio"] > 0
    assert data["checks"]["route_vs_full_max_rel"]["passed"] is True
    levels = data["dt_study"]["torque_peak_fold1_Nm"]["values"]
    assert len(levels) == 3 and np.all(np.isfinite(levels)) and levels[0] == data["default"]["torque_peak_fold1_Nm"]
    assert data["default_error_rel"] >= 0 and (tmp_path / "coupled.png").stat().st_size > 1e4
