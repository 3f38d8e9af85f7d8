"""`pinflex verify element`: the campaign's JSON contract and the issue's acceptance figures.

The full campaign (32 cases, about 40 s on 2 cores) runs once per test session through the
command line, exactly as a user runs it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import mpmath as mp
import numpy as np
import pytest

from pinflex import element as el
from pinflex import lie
from pinflex.verify import reference

REQUIRED_KEYS = [
    "paper_case",
    "d_slopes",
    "sigma_slopes",
    "d_action_slopes",
    "rigid_reference_max_error",
    "endpoint_identity_max_error",
    "oracle_max_coefficient_difference",
    "n_cases",
]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify_element")
    js, png = out / "element.json", out / "element.png"
    proc = subprocess.run(
        [sys.executable, "-m", "pinflex.cli", "verify", "element", "--json", str(js), "--plot", str(png)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(js.read_text()), png, proc.stdout


def test_contract_keys(campaign):
    data, _, _ = campaign
    for key in REQUIRED_KEYS:
        assert key in data, key
    assert set(data["paper_case"]["slopes"]) == {"1", "2", "3", "4", "5"}
    for key in ("d_slopes", "sigma_slopes", "d_action_slopes"):
        assert set(data[key]) == {"1", "2", "3", "4", "5"}


def test_campaign_size(campaign):
    data, _, _ = campaign
    assert data["n_cases"] >= 32
    assert len({c["geometry"] for c in data["cases"]}) >= 8
    assert max(np.linalg.norm(c["d0"][3:]) for c in data["cases"]) >= 1.0 - 1e-12
    assert data["lambdas"] == [0.25, 0.5, 0.75]
    assert data["h_range"] == pytest.approx([0.12, 0.021])
    for n in "12345":
        assert len(data["d_slopes"][n]) == data["n_cases"]
        assert len(data["d_action_slopes"][n]) == data["n_cases"]
        assert len(data["sigma_slopes"][n]) == 3 * data["n_cases"]


def test_paper_case_slopes(campaign):
    data, _, _ = campaign
    for n, s in data["paper_case"]["slopes"].items():
        assert abs(s - (int(n) + 1)) < 0.01, (n, s)


@pytest.mark.parametrize(
    "key, offset", [("d_slopes", 1), ("sigma_slopes", 1), ("d_action_slopes", 0), ("sigma_action_slopes", 0)]
)
def test_every_slope_is_the_expected_order(campaign, key, offset):
    data, _, _ = campaign
    for n, slopes in data[key].items():
        assert all(s is not None for s in slopes), f"{key}[{n}] has a case below round-off"
        worst = max(abs(s - (int(n) + offset)) for s in slopes)
        assert worst < 0.05, (key, n, worst)


@pytest.mark.parametrize("key, offset", [("d", 2), ("sigma", 2), ("d_action", 1), ("sigma_action", 1)])
def test_complementary_parity_part_is_one_order_higher(campaign, key, offset):
    # a wrong coefficient of degree <= N with the other parity would show up here with a low slope
    data, _, _ = campaign
    for n, slopes in data[f"{key}_slopes_next"].items():
        measured = [s for s in slopes if s is not None]  # None: the part is below round-off
        assert len(measured) >= len(slopes) // 2, (key, n)
        assert min(measured) > int(n) + offset - 0.15, (key, n, min(measured))


def test_every_gate_holds_and_the_command_exits_0(campaign):
    data, _, stdout = campaign  # the fixture asserts the exit status 0
    assert data["passed"] is True
    assert all(c["passed"] for c in data["checks"].values()), data["checks"]
    assert {"paper_case_slope_max_deviation", "d_slopes_max_deviation", "oracle_max_coefficient_difference"} <= set(
        data["checks"]
    )
    assert f"gates: all {len(data['checks'])} passed" in stdout


def test_identities_and_oracle(campaign):
    data, _, _ = campaign
    assert data["rigid_reference_max_error"] < 1e-13
    assert data["endpoint_identity_max_error"] < 1e-13
    assert data["oracle_max_coefficient_difference"] < 1e-12  # the issue asks for 1e-10; measured ~1e-14


def test_plot_and_summary_are_written(campaign):
    data, png, stdout = campaign
    assert png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "32 cases" in stdout and "paper case slopes" in stdout
    assert data["summary"]["d_slopes"]["5"]["expected"] == 6


def test_mp_reference_against_general_matrix_functions():
    # the closed forms of pinflex.verify.reference against mpmath's general expm/logm
    with mp.workdps(reference.DIGITS):
        for x in ([0.1, -0.2, 0.3, 0.4, -0.5, 0.6], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.2, 0.1, 0.0, 1e-30, 0.0, 2e-30]):
            xm = [mp.mpf(c) for c in x]
            H = reference.mp_exp(xm)
            X = mp.matrix(lie.hat(np.array(x)).tolist())
            assert mp.norm(H - mp.expm(X)) < mp.mpf(10) ** -35
            assert max(abs(a - b) for a, b in zip(reference.mp_log(H), xm)) < mp.mpf(10) ** -35


def test_mp_reference_parts_match_double_precision_maps(rng):
    d0 = np.array([0.2, 0.03, -0.02, 0.3, -0.5, 0.7])
    z = 0.1 * rng.normal(size=(3, 12))
    dz = rng.normal(size=12)
    qa, qb = z[:, :6], el.endpoints_from_chart(d0, z[:, :6], z[:, 6:])
    even, odd = reference.exact_parity_parts(d0, z)
    np.testing.assert_allclose(even + odd, el.relative_log(d0, qa, qb) - d0, atol=1e-15)
    np.testing.assert_allclose(reference.exact_values(d0, z), even + odd, atol=1e-17)
    even_m, odd_m = reference.exact_parity_parts(d0, -z)
    np.testing.assert_allclose(even_m, even, atol=1e-17)
    np.testing.assert_allclose(odd_m, -odd, atol=1e-17)
    np.testing.assert_allclose(reference.exact_values(d0, z, 0.3), el.section_coordinate(d0, qa, qb, 0.3), atol=1e-15)
    e, o = reference.exact_parity_parts(d0, z, 0.3, direction=dz)
    J, _ = el.section_coordinate_jacobian(d0, qa, qb, 0.3)
    np.testing.assert_allclose(e + o, (J @ el.chart_jacobian(d0)) @ dz, atol=1e-13)


def test_parity_split_detects_a_wrong_low_degree_coefficient():
    # a card with one corrupted degree-2 coefficient must fail the order test of degree 3
    from pinflex.verify.element import _poly_parity_split, _slope

    d0 = np.array([0.25, 0.0, 0.0, 0.0, 0.0, 0.3])
    card = el.build_card(d0, 3)
    bad = card.delta_d.copy()
    bad.coeffs[2, card.basis.offsets[2] + 5] += 1e-4
    rng = np.random.default_rng(3)
    zbar = rng.normal(size=12)
    zbar /= np.linalg.norm(zbar)
    h = np.geomspace(0.12, 0.021, 8)
    z = h[:, None] * zbar
    even_x, odd_x = reference.exact_parity_parts(d0, z)
    even_p, odd_p = _poly_parity_split(bad)
    lead = np.linalg.norm(even_p(z) - even_x, axis=-1)  # N = 3: lead parity 4 (even)
    assert _slope(h, lead) < 3.5  # the correct card gives 4.000
    assert math.isnan(_slope(h, lead, floor=1.0))


def test_json_without_oracle_is_valid_json():
    from pinflex.verify.element import ElementStudyOptions, run_element_study

    result = run_element_study(ElementStudyOptions(directions_per_geometry=1, n_h=4, max_degree=2, oracle=False))
    text = json.dumps(result.to_json(), allow_nan=False)
    data = json.loads(text)
    assert data["oracle_max_coefficient_difference"] is None
    assert data["n_cases"] == 8
    assert "oracle_max_coefficient_difference" not in data["checks"]  # not compared: no gate (and no NaN)
    assert isinstance(data["passed"], bool)
