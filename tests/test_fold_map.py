"""Stability maps over fold angle (pinflex.sim.fold_map, ``pinflex stability --fold``)."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly as asm
from pinflex import cli, io
from pinflex.errors import InputError
from pinflex.sim import fold_map as fm
from pinflex.sim import stability as sb
from pinflex.sim import static as st

MODELS = Path(__file__).resolve().parents[1] / "models"
WING = MODELS / "folding_wing_flutter.urdf"
REFERENCE = sb.StabilityOptions(about=sb.LinearizationPoint.REFERENCE, angles={"fold1": 0.0})


def _strip_divergence(span: float) -> float:
    """A uniform clamped wing's divergence speed in strip theory (Bisplinghoff, Ashley and Halfman):
    ``q_D = (pi / 2 L)^2 GJ / (e c a)`` with the file's GJ 150 N m^2, chord 0.3 m, the elastic axis 0.1 chord
    behind the quarter chord and ``a = 2 pi``, at density 1.225."""
    q = (np.pi / (2.0 * span)) ** 2 * 150.0 / (0.03 * 0.3 * 2.0 * np.pi)
    return float(np.sqrt(2.0 * q / 1.225))


@pytest.fixture(scope="module")
def strip_map():
    system = asm.build_system(io.load_model(WING))
    speeds = np.linspace(15.0, 95.0, 17)
    return fm.fold_map(system, speeds, fm.FoldMapOptions(("fold2",), (0.0, np.pi / 2), fm.HingeSpring(20.0), REFERENCE))


def test_the_folded_wings_divergence_is_the_clamped_wings_of_its_unfolded_span(strip_map):
    s = strip_map.summary()
    # folds at 0: one clamped wing of 1.8 m (57.43 m/s); the tip folded up by 90 deg lifts across the flow, so the
    # inner 1.2 m diverge alone (86.1 m/s)
    assert s["divergence_speed"][0] == pytest.approx(_strip_divergence(1.8), rel=2e-3)
    assert s["divergence_speed"][1] == pytest.approx(_strip_divergence(1.2), rel=5e-3)
    # the mass centre behind the spar: bending-torsion flutter below divergence at both angles
    for k in range(2):
        assert 20.0 < s["flutter_speed"][k] < s["divergence_speed"][k] and not s["flutter_below_swept"][k]
    # folding the tip lowers the flutter speed (README map): measured 44.0 and 25.8 m/s
    assert (
        s["flutter_speed"][0] == pytest.approx(44.0, rel=3e-3) and s["flutter_speed"][1] < 0.7 * s["flutter_speed"][0]
    )


def test_a_sprung_hinge_is_one_more_coordinate_and_a_stiff_spring_flutters_as_the_locked_hinge(strip_map):
    s = strip_map.summary()
    locked, sprung = s["locked"][0], s["spring"]["points"][0]
    assert sprung["coordinates"] == locked["coordinates"] + 1
    assert s["spring"]["stiffness_Nm_rad"] == 20.0
    # at zero lift the hinge's rotation about the stream changes no incidence: the same divergence
    assert s["spring"]["divergence_speed"][0] == pytest.approx(s["divergence_speed"][0], rel=1e-6)
    system = asm.build_system(io.load_model(WING))
    stiff = fm.fold_map(system, np.linspace(30.0, 60.0, 7), fm.FoldMapOptions(("fold2",), (0.0,), fm.HingeSpring(1e7),
                                                                               REFERENCE))  # fmt: skip
    assert stiff.summary()["spring"]["flutter_speed"][0] == pytest.approx(s["flutter_speed"][0], rel=2e-3)


def test_below_divergence_the_unsymmetric_air_stiffness_leaves_a_static_equilibrium():
    """The air's stiffness of a wing with its mass centre behind the spar is unsymmetric: at 45 m/s (divergence
    57.4 m/s) two of the tangent's real eigenvalues are negative and its determinant keeps the structure's sign."""
    system = asm.build_system(io.load_model(WING))
    options = st.StaticOptions(aero=st.StaticAero.STRIP, gravity=False, angles={"fold1": 0.0, "fold2": 0.0},
                               velocity=(45.0, 0.0, 0.0))  # fmt: skip
    result = st.static_equilibrium(system, options)
    assert result.summary()["least_tangent_eigenvalue"] < 0
    with pytest.raises(st.StaticEquilibriumError, match="past divergence"):
        st.static_equilibrium(system, st.StaticOptions(**{**options.__dict__, "velocity": (60.0, 0.0, 0.0)}))


def test_the_lattice_linearizes_a_sprung_hinge_as_a_coordinate():
    system = asm.build_system(io.load_model(WING))
    opts = sb.StabilityOptions(aero=sb.StabilityAero.UVLM, angles={"fold1": 0.0, "fold2": 0.5})
    locked = sb.linearize_lattice(system, opts, 30.0, (1.0, 0.0, 0.0))
    result = fm.fold_map(system, [30.0, 31.0], fm.FoldMapOptions(("fold2",), (0.5,), fm.HingeSpring(20.0),
                                                                  sb.StabilityOptions(aero=sb.StabilityAero.UVLM,
                                                                                      angles={"fold1": 0.0})))  # fmt: skip
    point = result.summary()["spring"]["points"][0]
    assert point["coordinates"] == locked.n + 1 and point["aero"] == "uvlm"
    assert point["panels"] == locked.panels == 72


def test_the_fold_map_command_writes_its_keys_and_plot_and_refuses_bad_input(tmp_path, capsys):
    out, png = tmp_path / "map.json", tmp_path / "map.png"
    args = ["stability", str(WING), "--speeds", "30:60:4", "--about", "reference", "--angle", "fold1=0",
            "--fold", "fold2=0:90:2", "--json", str(out), "--plot", str(png)]  # fmt: skip
    assert cli.main(args) == 0
    s = json.loads(out.read_text())
    assert set(fm.FOLD_MAP_KEYS) <= set(s) and s["angles"] == [0.0, 90.0] and s["spring"] is None
    assert set(sb.STABILITY_KEYS) <= set(s["locked"][0])
    assert s["flutter_below_swept"] == [False, True]  # folded, it flutters at 25.8 m/s, below the sweep's 30
    assert png.stat().st_size > 10_000
    assert "fold map of fold2" in capsys.readouterr().out
    assert cli.main(["stability", str(WING), "--speeds", "30:60:4", "--hinge-stiffness", "20"]) == 2
    assert "give --fold" in capsys.readouterr().err
    assert cli.main(["stability", str(WING), "--speeds", "30:60:4", "--fold", "nope=0:90:3"]) == 2
    assert "no 1-DoF joint" in capsys.readouterr().err
    assert (
        cli.main(["stability", str(WING), "--speeds", "30:60:4", "--fold", "fold2=0:90:3", "--angle", "fold2=5"]) == 2
    )
    assert "also held" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["stability", str(WING), "--speeds", "30:60:4", "--fold", "fold2=90:0:3"])
    with pytest.raises(InputError, match="stiffness must be positive"):
        fm.HingeSpring(0.0)


def test_a_folded_segments_route_keeps_its_in_plane_tip_response_and_flutters_with_full_order():
    """Folded by 15 degrees, the outer segments' in-plane bending couples into the flutter: the shipped routes
    (statics="tip+in-plane") flutter about the bent equilibrium within 1% of full order (20.4 m/s), while the
    same routes with the out-of-plane tip statics alone flutter about twice as fast, a locking error."""
    options = sb.StabilityOptions(angles={"fold1": 0.0, "fold2": np.radians(15.0)}, refine=2e-3)
    speeds = np.linspace(15.0, 45.0, 7)
    spec = io.load_model(WING)
    full = sb.stability(asm.build_system(spec), speeds, replace(options, full_order=True)).summary()
    route = sb.stability(asm.build_system(spec), speeds, options).summary()
    out_of_plane = io.loads_model(WING.read_text().replace('statics="tip+in-plane"', 'statics="tip"'), str(WING))
    locking = sb.stability(asm.build_system(out_of_plane), speeds, options).summary()
    assert 19.0 < full["flutter_speed"] < 22.0
    assert route["flutter_speed"] == pytest.approx(full["flutter_speed"], rel=0.01)
    assert route["flutter_frequency_rad_s"] == pytest.approx(full["flutter_frequency_rad_s"], rel=0.01)
    assert locking["flutter_speed"] is None or locking["flutter_speed"] > 1.5 * full["flutter_speed"]
