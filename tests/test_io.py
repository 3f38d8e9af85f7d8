"""pinflex.io: model files, their error table and a fuzz of the loader (issue 8, part 1)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pinflex import io
from pinflex.aero.lattice import SymmetryPlane

MODELS = Path(__file__).resolve().parents[1] / "models"
# the level wing with the plain declaration of three flap modes on each segment (the cases edit it)
WING = (
    (MODELS / "folding_wing_level.urdf").read_text().replace('retained="2" torsion="1" statics="tip"', 'retained="3"')
)


@pytest.mark.parametrize("name", ["cantilever", "folding_wing", "folding_wing_free", "hale_wing", "goland_wing"])
def test_shipped_models_load(name):
    m = io.load_model(MODELS / f"{name}.urdf")
    assert m.name == name and m.beams
    for att, beam in m.surfaces.values():
        assert beam in m.beams and att.beam is m.beams[beam].model


def test_folding_wing_contents():
    m = io.load_model(MODELS / "folding_wing_level.urdf")
    assert m.pin_model.nq == 2 and [m.pin_model.names[i] for i in (1, 2)] == ["fold1", "fold2"]
    free = io.load_model(MODELS / "folding_wing_free.urdf")
    assert free.pin_model.nq == 9 and free.root is io.RootKind.FREE
    assert set(m.beams) == {"spar1", "spar2", "spar3"} and len(m.surfaces) == 3
    law = m.joint_laws["fold1"]
    assert law.kind is io.JointLawKind.PRESCRIBED
    q0, qd0, _ = law.angle(0.0)
    q1, qd1, _ = law.angle(1.0)
    assert q0 == 0.0 and q1 == pytest.approx(np.deg2rad(60.0)) and qd0 == qd1 == 0.0
    qm, qdm, _ = law.angle(0.5)
    assert qm == pytest.approx(np.deg2rad(30.0)) and qdm == pytest.approx(np.deg2rad(60.0) * 1.875)
    h = 1e-6
    assert (law.angle(0.3 + h)[0] - law.angle(0.3 - h)[0]) / (2 * h) == pytest.approx(law.angle(0.3)[1], rel=1e-7)
    np.testing.assert_allclose(m.flight.velocity, [20.0, 0.0, 0.0])
    assert m.flight.symmetry is SymmetryPlane.NONE and not np.any(m.flight.gravity)
    # the main job flies: the same wing ten times stiffer in flap, at 5 degrees root incidence on a
    # wind-tunnel wall (the symmetry plane), gravity on
    fly = io.load_model(MODELS / "folding_wing.urdf")
    assert fly.flight.symmetry is SymmetryPlane.XZ and fly.flight.gravity.tolist() == [0.0, 0.0, -9.81]
    root = fly.pin_model.frames[fly.pin_model.getFrameId("segment1")].placement
    assert root.rotation @ np.array([1.0, 0.0, 0.0]) == pytest.approx([np.cos(0.0872665), 0.0, -np.sin(0.0872665)])
    EI = [b.model.stiffness[0][4, 4] for b in (fly.beams["spar1"], m.beams["spar1"])]
    assert EI == pytest.approx([280.0, 28.0])
    hale = io.load_model(MODELS / "hale_wing.urdf")
    K = hale.beams["spar"].model.stiffness[0]
    assert (K[3, 3], K[4, 4], K[5, 5]) == (1e4, 2e4, 4e6) and hale.beams["spar"].model.mass[0, 0, 0] == 0.75
    assert hale.beams["spar"].model.s[-1] == pytest.approx(16.0)


def _edit(text, old, new, count=1):
    assert old in text, old
    return text.replace(old, new, count)


CASES = [
    ("not well-formed", lambda t: t.replace("</robot>", ""), r"not well-formed XML"),
    (
        "entity expansion",
        lambda t: t.replace(
            '<?xml version="1.0"?>', '<?xml version="1.0"?>\n<!DOCTYPE r [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;">]>'
        ),
        r"rejected by the hardened XML parser",
    ),
    (
        "wrong root",
        lambda t: t.replace("<robot ", "<robo ", 1).replace("</robot>", "</robo>"),
        r"root element must be <robot>",
    ),
    (
        "missing link",
        lambda t: _edit(t, '<child link="segment3"/>', '<child link="segment4"/>'),
        r"<joint name='fold2'>: child link 'segment4' is not a <link>",
    ),
    (
        "beam on unknown link",
        lambda t: _edit(t, 'link="segment2" section', 'link="wingtip" section'),
        r"<pinflex:beam name='spar2'>: link 'wingtip' is not a <link>",
    ),
    (
        "unknown beam reference",
        lambda t: _edit(t, 'beam="spar3"', 'beam="spar9"'),
        r"<pinflex:surface name='wing3'>: unknown beam 'spar9'",
    ),
    (
        "unknown section",
        lambda t: _edit(t, 'section="spar" elements="6">', 'section="rib" elements="6">'),
        r"<pinflex:beam name='spar1'>: unknown section 'rib'",
    ),
    (
        "non-positive stiffness",
        lambda t: _edit(t, 'E="70e9"', 'E="-70e9"'),
        r"<pinflex:section name='spar'>: attribute 'E' must be positive, got '-70e9'",
    ),
    (
        "surface on a rigid link",
        lambda t: _edit(t, 'beam="spar1" chordwise', 'link="segment1" chordwise'),
        r"<pinflex:surface name='wing1'>: attached to link 'segment1', which carries no beam",
    ),
    (
        "unknown units",
        lambda t: _edit(t, 'length="m"', 'length="furlong"'),
        r"<pinflex:units>: unknown length unit 'furlong'",
    ),
    (
        "not a number",
        lambda t: _edit(t, 'density="1.225"', 'density="thick"'),
        r"<pinflex:flight>: attribute 'density' must be a number, got 'thick'",
    ),
    (
        "wrong vector length",
        lambda t: _edit(t, 'velocity="20 0 0"', 'velocity="20 0"'),
        r"<pinflex:flight>: attribute 'velocity' needs 3 numbers, got '20 0'",
    ),
    (
        "law on unknown joint",
        lambda t: _edit(t, '<pinflex:joint name="fold2"', '<pinflex:joint name="fold7"'),
        r"<pinflex:joint name='fold7'>: no URDF <joint> named 'fold7'",
    ),
    (
        "law on a fixed joint",
        lambda t: _edit(t, '<pinflex:joint name="fold2"', '<pinflex:joint name="wing_root"'),
        r"a morphing law needs a revolute joint, 'wing_root' is 'fixed'",
    ),
    (
        "unknown law",
        lambda t: _edit(t, 'law="prescribed"', 'law="wiggle"'),
        r"law must be one of prescribed, locked, free, spring_damper, got 'wiggle'",
    ),
    (
        "duplicate beam",
        lambda t: _edit(t, 'name="spar2" link', 'name="spar1" link'),
        r"<pinflex:beam name='spar1'>: duplicate beam name",
    ),
    (
        "bad chord",
        lambda t: _edit(t, 'chord="0.3"/>', 'chord="0"/>'),
        r"<pinflex:station>: attribute 'chord' must be positive, got '0'",
    ),
    (
        "one axis point",
        lambda t: _edit(t, '    <pinflex:point xyz="0.075 0.6 0"/>\n', ""),
        r"<pinflex:beam name='spar1'>: needs at least two <pinflex:point",
    ),
    (
        "typo in a pinflex element",
        lambda t: _edit(t, "<pinflex:flight ", "<pinflex:flite ").replace("</pinflex:flight>", ""),
        r"<pinflex:flite>: unknown pinflex element",
    ),
    (
        "missing attribute",
        lambda t: _edit(t, ' elements="6"', ""),
        r"<pinflex:beam name='spar1'>: missing attribute 'elements'",
    ),
    (
        "bad camber",
        lambda t: _edit(
            t, '<pinflex:station y="0" chord="0.3"/>', '<pinflex:station y="0" chord="0.3" camber="24x2"/>'
        ),
        r"camber must be a NACA 4-digit code, got '24x2'",
    ),
    (
        "bad root type",
        lambda t: _edit(t, 'type="fixed"/>', 'type="floating"/>'),
        r"<pinflex:root>: root type must be 'fixed' or 'free', got 'floating'",
    ),
]


@pytest.mark.parametrize("label, mutate, message", CASES, ids=[c[0] for c in CASES])
def test_model_error_table(tmp_path, label, mutate, message):
    path = tmp_path / "wing.urdf"
    path.write_text(mutate(WING))
    with pytest.raises(io.ModelFileError) as exc:
        io.load_model(path)
    text = str(exc.value)
    assert text.startswith(str(path)), text  # names the file
    assert re.search(message, text), text  # the element and the value


def test_error_table_is_large_enough():
    assert len({c[0] for c in CASES}) >= 12


_ATTR = re.compile(r'(\w+(?::\w+)?)="([^"]*)"')


@st.composite
def mutated(draw):
    text = WING
    attrs = list(_ATTR.finditer(text))
    for _ in range(draw(st.integers(1, 3))):
        attrs = list(_ATTR.finditer(text))
        kind = draw(st.sampled_from(["value", "drop_attr", "drop_line", "dup_line", "garble"]))
        if kind == "value":
            m = draw(st.sampled_from(attrs))
            val = draw(
                st.one_of(
                    st.sampled_from(["", "nan", "inf", "-1", "0", "1e309", "a b c", "1 2", "spar1", "&amp;"]),
                    st.text(max_size=6),
                    st.floats(allow_nan=True).map(repr),
                )
            )
            val = val.replace('"', "").replace("<", "").replace("&", "")
            text = text[: m.start(2)] + val + text[m.end(2) :]
        elif kind == "drop_attr":
            m = draw(st.sampled_from(attrs))
            text = text[: m.start()] + text[m.end() :]
        else:
            lines = text.splitlines()
            k = draw(st.integers(0, len(lines) - 1))
            if kind == "drop_line":
                del lines[k]
            elif kind == "dup_line":
                lines.insert(k, lines[k])
            else:
                pos = draw(st.integers(0, max(len(lines[k]) - 1, 0)))
                lines[k] = lines[k][:pos] + draw(st.sampled_from(["<", ">", '"', "/", "x", " "])) + lines[k][pos + 1 :]
            text = "\n".join(lines)
    return text


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzzed_model_files_raise_only_model_errors(text):
    try:
        io.loads_model(text, "fuzz.urdf")
    except io.ModelFileError as exc:
        assert str(exc).startswith("fuzz.urdf")


def test_section_shear_factors_are_read():
    # GA_y = k_y G A with G = E / (2 (1 + nu)) (the default k = 5/6 otherwise)
    text = (MODELS / "cantilever.urdf").read_text()
    plain = io.loads_model(text).sections["strip"].stiffness
    G, A = 70e9 / (2 * 1.33), 1.8e-4
    assert plain[1, 1] == pytest.approx(5 / 6 * G * A, rel=1e-12) and plain[2, 2] == pytest.approx(5 / 6 * G * A)
    edited = io.loads_model(_edit(text, 'rho="2700"', 'rho="2700" ky="0.5" kz="0.9"')).sections["strip"].stiffness
    assert edited[1, 1] == pytest.approx(0.5 * G * A, rel=1e-12) and edited[2, 2] == pytest.approx(
        0.9 * G * A, rel=1e-12
    )
    np.testing.assert_array_equal(np.diag(edited)[[0, 3, 4, 5]], np.diag(plain)[[0, 3, 4, 5]])
    with pytest.raises(io.ModelFileError, match=r"<pinflex:section name='strip'>: attribute 'ky' must be positive"):
        io.loads_model(_edit(text, 'rho="2700"', 'rho="2700" ky="0"'))


def test_a_section_mass_centre_gives_the_kinetic_energy_of_an_offset_mass():
    # T = 1/2 m |v + w x c|^2 + 1/2 w^T J_c w with J_O = J_c + m (|c|^2 I - c c^T) about the beam axis,
    # J_O's diagonal as given; an offset the inertia about the axis cannot hold is refused, named
    text = (MODELS / "goland_wing.urdf").read_text()
    M = io.loads_model(text).sections["goland"].mass
    m, c = 35.71, np.array([0.0, -0.18288, 0.0])
    J_O = np.diag([9.834, 0.1, 9.734])
    J_c = J_O - m * (c @ c * np.eye(3) - np.outer(c, c))
    rng = np.random.default_rng(4)
    for _ in range(5):
        v, w = rng.standard_normal(3), rng.standard_normal(3)
        T = 0.5 * m * np.sum((v + np.cross(w, c)) ** 2) + 0.5 * w @ J_c @ w
        xi = np.concatenate([v, w])
        assert 0.5 * xi @ M @ xi == pytest.approx(T, rel=1e-12)
    both = io.loads_model(text.replace('mass_centre="-0.18288 0"', 'mass_centre="-0.1 0.05"')).sections["goland"].mass
    assert both[4, 5] == pytest.approx(-m * (-0.1) * 0.05, rel=1e-12)  # the offset's product of inertia
    with pytest.raises(io.ModelFileError, match=r"<pinflex:section name='goland'>.*mass must be positive semidefinite"):
        io.loads_model(text.replace('mass_centre="-0.18288 0"', 'mass_centre="-0.6 0"'))
    with pytest.raises(io.ModelFileError, match=r"attribute 'mass_centre' needs 2 numbers"):
        io.loads_model(text.replace('mass_centre="-0.18288 0"', 'mass_centre="-0.18288"'))


def test_a_reduction_declares_torsion_modes_and_tip_statics():
    red = '<pinflex:reduction route="H2" retained="3"/>'
    assert WING.count(red) == 3
    spec = io.loads_model(WING.replace(red, '<pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>'))
    b = spec.beams["spar2"]
    assert (b.retained, b.torsion, b.statics.value) == (2, 1, "tip")
    assert (
        io.loads_model(WING).beams["spar2"].statics.value == "none" and io.loads_model(WING).beams["spar2"].torsion == 0
    )
    bad = {
        'retained="2" statics="root"': "statics must be one of none, tip, tip+in-plane, got 'root'",
        'retained="2" torsion="-1"': "torsion must be a whole number of modes >= 0, got -1",
        'retained="3" torsion="1" statics="tip"': "retained=3 with torsion=1 and statics=tip (7 directions) is above the limit of 6",
        # the in-plane directions enter a static manifold's chart linearly: its cap counts the others, the
        # linear route's limit of 8 all of them
        'retained="2" torsion="1" chordwise="1" statics="tip+in-plane"': "(9 directions) is above the limit of 8 directions of a route",
        'retained="4" chordwise="1" statics="tip"': "(8 directions) is above the limit of 6 for route H2 (7 on its "
        "static manifold, the in-plane directions besides)",
    }
    b = io.loads_model(
        WING.replace(red, '<pinflex:reduction route="H2" retained="2" torsion="1" statics="tip+in-plane"/>')
    )
    s = b.beams["spar1"].statics
    assert s.value == "tip+in-plane" and s.components == (2, 4, 3, 1, 5) and s.in_plane_components == (1, 5)
    assert s.out_of_plane.value == "tip" and s.out_of_plane.in_plane_components == ()
    for attrs, message in bad.items():
        with pytest.raises(io.ModelFileError, match=re.escape(message)) as exc:
            io.loads_model(WING.replace(red, f'<pinflex:reduction route="H2" {attrs}/>'), "w.urdf")
        assert str(exc.value).startswith("w.urdf") and "spar1" in str(exc.value)
    with pytest.raises(io.ModelFileError, match="torsion is not read by route full"):
        io.loads_model(WING.replace(red, '<pinflex:reduction route="full" torsion="1"/>'))


def test_route_keys_of_undeclared_torsion_and_statics_stay_as_they_were():
    from pinflex import route_cache

    beam = io.loads_model(WING).beams["spar1"].model
    plain = route_cache.route_key(beam, "H2", 3, None)
    assert route_cache.route_key(beam, "H2", 3, None, torsion=0, statics="none") == plain
    assert route_cache.route_key(beam, "H2", 3, None, torsion=1, statics="none") != plain
    assert route_cache.route_key(beam, "H2", 3, None, torsion=0, statics="tip") != plain
    assert route_cache.route_key(beam, "H2", 3, None, chordwise=0) == plain
    assert route_cache.route_key(beam, "H2", 3, None, chordwise=1) != plain
    with pytest.raises(io.ModelFileError, match="chordwise must be a whole number of modes >= 0"):
        io.loads_model(WING.replace('retained="3"', 'retained="3" chordwise="-1"', 1))


def test_the_full_configuration_is_two_mirrored_folding_wings_a_fuselage_and_a_tail():
    import pinocchio as pin

    from pinflex import assembly

    text = (MODELS / "folding_aircraft.urdf").read_text()
    counts = re.findall(r'<pinflex:surface name="[^"]+" beam="[^"]+" chordwise="(\d+)" spanwise="(\d+)"', text)
    assert len(counts) == 8 and 1500 <= sum(int(c) * int(n) for c, n in counts) <= 3000
    spec = io.load_model(MODELS / "folding_aircraft.urdf")
    assert set(spec.joint_laws) == {"fold1_right", "fold2_right", "fold1_left", "fold2_left"}
    # the left wing is the right one mirrored through y = 0, folded or not: B_left = S B_right D
    system = assembly.build_system(spec)
    S, D = np.diag([1.0, -1.0, 1.0]), np.diag([1.0, 1.0, -1.0])
    for angle in (0.0, 0.5):
        q = pin.neutral(system.model)
        for name in spec.joint_laws:
            assembly.set_joint_angle(system.model, q, system.joint_map[system.tree.getJointId(name)], angle)
        B = {c.name: b for c, b in zip(system.components, assembly.root_poses(system, system.data(), q))}
        for i in (1, 2, 3):
            right, left = B[f"spar_right{i}"], B[f"spar_left{i}"]
            assert np.allclose(left[:3, :3], S @ right[:3, :3] @ D, atol=1e-12)
            assert np.allclose(left[:3, 3], S @ right[:3, 3], atol=1e-12)
        # folded up on both sides: the outer roots rise by about 0.6 sin(0.5) = 0.29 m
        assert B["spar_right3"][2, 3] == pytest.approx(B["spar_left3"][2, 3]) and (
            angle == 0 or B["spar_right3"][2, 3] > 0.25
        )
