"""Continuous morphing in coupled runs (eq:sliding_attachment): the model file's <pinflex:morphing>, the sliding
chart, the transport term in the surface velocity and the load pullback, and the air's work on the morphing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly, io, sim
from pinflex import attachment as at
from pinflex.sim import static as st

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "telescoping_wing.urdf"
TEXT = MODEL.read_text()


def _model(text: str):
    return io.loads_model(text, str(MODEL))


# ------------------------------------------------------------------------------------------------ the chart


def test_a_span_morphing_stretches_the_stations_along_the_beam_and_a_chord_morphing_the_chord_aft():
    three = TEXT.replace('<pinflex:station y="0.4" chord="0.3"/>',
                         '<pinflex:station y="0.2" chord="0.25"/><pinflex:station y="0.4" chord="0.2"/>')  # fmt: skip
    base = _model(three).surfaces["tip"].attachment.chart
    s0 = np.asarray(base.s)
    span = at.morphing_chart(base, "span", 0.2)
    s1 = s0 + np.asarray(span.s_rate)
    # the stations move in proportion to their distance from the root station, the outermost by 0.2 m
    assert np.allclose(s1[:, 0, :], s0[:, 0, :] * 1.5) and np.isclose(s1[-1, 0, 1], s0[-1, 0, 1] + 0.2)
    assert np.allclose(s1[0, :, 1], s1[1, :, 0])  # a shared station moves alike on both patches
    chord = at.morphing_chart(base, "chord", 0.1)
    w0 = np.asarray(base.upsilon)
    w1 = w0 + np.asarray(chord.upsilon_rate)
    assert np.allclose(w1[:, 0, :], w0[:, 0, :])  # the leading edge stays
    assert np.allclose(w1[:, 1, :] - w1[:, 0, :], np.array([[0.3, 0.25], [0.25, 0.2]]) + 0.1)  # chord + 0.1 m
    with pytest.raises(at.AttachmentError, match="'span' or 'chord'"):
        at.morphing_chart(base, "sweep", 0.1)


def test_the_model_file_declares_a_morphing_surface_and_names_what_it_cannot_do():
    spec = _model(TEXT)
    law = spec.morphing["tip"]
    assert law.kind.value == "span" and law.amount == 0.2 and (law.start, law.duration) == (0.1, 0.5)
    assert law.value(0.0) == (0.0, 0.0, 0.0) and law.value(0.35)[0] == pytest.approx(0.5)
    assert law.value(0.35)[1] == pytest.approx(1.875 / 0.5)  # S'(1/2) = 15/8, over the duration
    assert spec.surfaces["tip"].attachment.chart.morphing and not spec.surfaces["inner_wing"].attachment.chart.morphing
    for change, match in [
        ('amount="0.2"', r"surface 'tip' at alpha=1.*beyond|surface 'tip'.*beam"),
        ('surface="tip"', "no <pinflex:surface> named 'wing9'"),
        ('kind="span"', "kind must be one of span, chord"),
        ('amount="0.2"', "amount=0 moves nothing"),
    ]:
        bad = {
            "no <pinflex:surface> named 'wing9'": TEXT.replace(change, 'surface="wing9"'),
            "kind must be one of span, chord": TEXT.replace(change, 'kind="sweep"'),
            "amount=0 moves nothing": TEXT.replace(change, 'amount="0"'),
        }.get(match, TEXT.replace(change, 'amount="0.3"'))
        with pytest.raises(io.ModelFileError, match=match) as err:
            _model(bad)
        assert "telescoping_wing.urdf" in str(err.value) and "<pinflex:morphing" in str(err.value)
    cambered = TEXT.replace(
        '<pinflex:station y="0.4" chord="0.3"/>', '<pinflex:station y="0.4" chord="0.3" camber="2412"/>'
    )
    with pytest.raises(io.ModelFileError, match="flat stations only"):
        _model(cambered.replace('kind="span" amount="0.2"', 'kind="chord" amount="0.05"'))


# ------------------------------------------------------------------------------------------------ a run


def _run(transport: bool):
    system = assembly.build_system(_model(TEXT))
    snaps = []

    def observe(s):
        if s.loads is not None:
            g = s.loads.geometry
            snaps.append((s.t, s.loads.forces.copy(), g.X_P.copy(), g.V_P.copy()))

    res = sim.simulate(system, sim.SimulationOptions(t_end=0.8, morphing_transport=transport), observer=observe)
    return res, snaps


def _panel_work(snaps) -> float:
    """The air's work on the surfaces measured at the panels, sum of f . dX_P (trapezoidal in f): the
    points' own motion, shared with no pullback or velocity map."""
    return sum(0.5 * float(((f0 + f1) * (x1 - x0)).sum()) for (_, f0, x0, _), (_, f1, x1, _) in zip(snaps, snaps[1:]))


def _velocity_error(snaps, t: float) -> float:
    k = next(i for i, s in enumerate(snaps) if abs(s[0] - t) < 1e-9)
    fd = (snaps[k + 1][2] - snaps[k - 1][2]) / (snaps[k + 1][0] - snaps[k - 1][0])
    return float(np.abs(snaps[k][3] - fd).max() / np.abs(fd).max())


def test_a_morphing_run_keeps_the_work_of_the_air_on_the_structure_and_on_the_morphing():
    """eq:aero_power_identity with eq:sliding_attachment: the air's work at the panels is its work on the
    structure (the ledger's aero) plus its work on the morphing parameter (work_morphing_J, what the
    morphing actuator does the negative of); dropping the transport term from the velocity and the
    virtual map loses the sliding work and the sliding velocity."""
    res, snaps = _run(True)
    s = res.summary
    assert s["stopped_because"] == "t_end reached" and s["energy_residual_rel"] < 1e-6
    assert s["morphing"] == {"tip": {"kind": "span", "amount_m": 0.2, "from": 0.0, "to": 1.0, "start_s": 0.1,
                                     "duration_s": 0.5}}  # fmt: skip
    W = _panel_work(snaps)
    aero = res.work_aero[-1] - res.work_aero[1]  # from the first step's loads, where the panel sum starts
    morph = res.work_morphing[-1] - res.work_morphing[1]
    assert s["work_morphing_J"] == pytest.approx(res.work_morphing[-1]) and abs(morph) > 0.2 * abs(W)  # it matters
    assert abs(W - aero - morph) < 1e-3 * abs(W)  # measured 4e-6
    assert _velocity_error(snaps, 0.35) < 2e-3  # the velocity map against the points' motion (measured 2.7e-4)

    broken, snaps_b = _run(False)
    Wb = _panel_work(snaps_b)
    assert broken.summary["work_morphing_J"] == 0.0
    assert abs(Wb - (broken.work_aero[-1] - broken.work_aero[1])) > 0.2 * abs(Wb)  # measured 0.44
    assert _velocity_error(snaps_b, 0.35) > 0.5  # the sliding velocity is missing (measured 1.0)


def test_the_extended_wing_settles_on_the_static_equilibrium_of_the_wing_built_at_full_span():
    """Independent of the morphing: 0.6 s after its tip stops sliding, the run's lift and wing tip are the
    static equilibrium of the file with the tip's station at the spar's end and no morphing; at t = 0
    the static start is that of the file as written (the parameter at its start value)."""
    res, _ = _run(True)
    full = TEXT.replace('<pinflex:station y="0.4" chord="0.3"/>', '<pinflex:station y="0.6" chord="0.3"/>')
    full = "\n".join(line for line in full.splitlines() if "pinflex:morphing" not in line)
    ref = st.static_equilibrium(assembly.build_system(_model(full)), st.StaticOptions()).summary()
    res12 = sim.simulate(assembly.build_system(_model(TEXT)), sim.SimulationOptions(t_end=1.2))
    assert res12.lift[-1] == pytest.approx(ref["lift_N"], rel=5e-3)  # measured 0.16%
    assert res12.wing_tip_displacement[-1][2] == pytest.approx(ref["wing_tip_displacement_m"][2], rel=5e-3)
    start = st.static_equilibrium(assembly.build_system(_model(TEXT)), st.StaticOptions()).summary()
    assert res.lift[0] == pytest.approx(start["lift_N"], rel=2e-3) and start["lift_N"] < 0.85 * ref["lift_N"]


def test_a_linear_run_refuses_a_surface_that_morphs():
    system = assembly.build_system(_model(TEXT))
    with pytest.raises(sim.SimulationError, match="surface 'tip' morphs during the run"):
        sim.simulate(system, sim.SimulationOptions(t_end=0.05, aero_model=sim.AeroModel.LINEAR))


def test_the_recorded_frames_show_the_surface_sliding_out():
    from pinflex import viz

    system = assembly.build_system(_model(TEXT))
    rec = viz.FrameRecorder(system)
    sim.simulate(system, sim.SimulationOptions(t_end=0.7), observer=rec)
    nodes = rec.frames().nodes
    span = nodes[:, :, 1].max(axis=1)  # the lattice's outermost node, along the span
    assert span[0] == pytest.approx(1.0, abs=2e-3) and span[-1] == pytest.approx(1.2, abs=2e-3)
    assert np.all(np.diff(span) > -1e-4)  # out, never back


def test_a_morphing_surface_may_share_only_an_edge_its_chart_keeps():
    """The lattice merges shared nodes at the reference and one surface owns each: the telescoping tip
    shares its root station, which a span morphing keeps; a chord morphing of the tip, or a span morphing
    of the inner wing (whose tip station is shared), would tear the sheet and is refused before the run."""
    sim.build_model(assembly.build_system(_model(TEXT)), sim.SimulationOptions(t_end=0.01))
    chord = TEXT.replace('kind="span" amount="0.2"', 'kind="chord" amount="0.05"')
    inner = TEXT.replace('<pinflex:morphing surface="tip"', '<pinflex:morphing surface="inner_wing"')
    inner = inner.replace('kind="span" amount="0.2"', 'kind="span" amount="-0.1"')
    for text, name, other in ((chord, "tip", "inner_wing"), (inner, "inner_wing", "tip")):
        with pytest.raises(sim.SimulationError, match=rf"surface='{name}'>: its chart moves a node it shares with "
                                                      rf"surface '{other}'"):  # fmt: skip
            sim.build_model(assembly.build_system(_model(text)), sim.SimulationOptions(t_end=0.01))
