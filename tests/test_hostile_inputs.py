"""Hostile inputs: the URDF joint graph, size limits, content that would be ignored and suspect input
(docs/design.md section 4). Each case asserts the named error (or warning), and where a command runs,
its exit code and that ``summary.json`` is valid JSON. The cases that crashed the process before the
joint graph was checked run the command in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pinflex import assembly as asm
from pinflex import cli, io, sim
from pinflex.errors import InputError, InputWarning
from pinflex.spec import LIMITS, ModelLimits
from pinflex.urdf import UrdfTreeError, check_tree

ROOT = Path(__file__).resolve().parents[1]
WING_FILE = ROOT / "models" / "folding_wing_level.urdf"
WING_TEXT = WING_FILE.read_text()
# the cases edit the plain declaration of three flap modes on each segment
WING = WING_TEXT.replace('retained="2" torsion="1" statics="tip"', 'retained="3"')
CANTILEVER = ROOT / "models" / "cantilever.urdf"


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _strict_json(path: Path):
    def refuse(token):
        raise AssertionError(f"{path} holds {token}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def _robot(links: list[str], joints: list[tuple], extra: str = "") -> str:
    """A URDF text: ``joints`` as ``(name, type, parent, child)``."""
    body = "".join(f'<link name="{n}"/>' for n in links)
    for name, jt, parent, child in joints:
        axis = '<axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>' if jt == "revolute" else ""
        body += f'<joint name="{name}" type="{jt}"><parent link="{parent}"/><child link="{child}"/>{axis}</joint>'
    return f'<robot name="r" xmlns:pinflex="https://pinflex.dev/schema/1">{body}{extra}</robot>'


# the six-line cycle: three fixed joints, the one closing the loop sorting first by name
CYCLE = """<robot name="loop">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="a_closes" type="fixed"><parent link="c"/><child link="a"/></joint>
  <joint name="b_j" type="fixed"><parent link="a"/><child link="b"/></joint>
  <joint name="c_j" type="fixed"><parent link="b"/><child link="c"/></joint>
</robot>
"""


def _pinflex(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pinflex.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)  # fmt: skip


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("cycle", CYCLE, "no root link: the joints 'a_closes', 'b_j', 'c_j' close a loop"),
        (
            "chain",
            _robot([f"l{i}" for i in range(4001)], [(f"j{i}", "fixed", f"l{i}", f"l{i + 1}") for i in range(4000)]),
            "4001 <link> elements, above the limit of 257",
        ),
    ],
)
def test_graphs_that_killed_pinocchio_exit_2_by_name(tmp_path, name, text, message):
    path = tmp_path / f"{name}.urdf"
    path.write_text(text)
    run = _pinflex("simulate", str(path), "--t-end", "0.01")
    assert run.returncode == 2, (run.returncode, run.stderr)  # a signal death would be negative
    assert run.stderr.strip() == f"pinflex simulate: {path}: {message}" and "Traceback" not in run.stderr


GRAPH_CASES = [
    ("duplicate joint", ["a", "b", "c"], [("j", "fixed", "a", "b"), ("j", "fixed", "b", "c")],
     "<joint name='j'>: duplicate joint name"),
    ("duplicate link", ["a", "a"], [], "<link name='a'>: duplicate link name"),
    ("unknown link", ["a", "b"], [("j", "fixed", "a", "z")], "<joint name='j'>: child link 'z' is not a <link> of the file"),
    ("self joint", ["a", "b"], [("j", "fixed", "a", "a")], "<joint name='j'>: joins link 'a' to itself"),
    ("two parents", ["a", "b", "c"], [("j1", "fixed", "a", "c"), ("j2", "fixed", "b", "c")],
     "<joint name='j2'>: link 'c' is already the child of joint 'j1'"),
    ("two trees", ["a", "b", "c", "d"], [("j1", "fixed", "a", "b"), ("j2", "fixed", "c", "d")],
     "2 root links ('a', 'c'): the joints must join every link into one tree"),
    ("cycle beside the root", ["r", "a", "b", "c"],
     [("j0", "fixed", "r", "a"), ("j1", "fixed", "b", "c"), ("j2", "fixed", "c", "b")],
     "link 'b' is not reached from the root 'r': the joints 'j1', 'j2' close a loop"),
    ("unknown type", ["a", "b"], [("j", "hinge", "a", "b")],
     "<joint name='j'>: type must be one of revolute, continuous, prismatic, fixed, floating, planar, got 'hinge'"),
    ("no link", [], [], "the <robot> has no <link>"),
    ("too many joints", [f"l{i}" for i in range(258)], [(f"j{i}", "revolute", f"l{i}", f"l{i + 1}") for i in range(257)],
     "258 <link> elements, above the limit of 257"),
]  # fmt: skip


@pytest.mark.parametrize("label, links, joints, message", GRAPH_CASES, ids=[c[0] for c in GRAPH_CASES])
def test_joint_graph_errors_are_named(label, links, joints, message):
    with pytest.raises(io.ModelFileError) as err:
        io.loads_model(_robot(links, joints), "g.urdf")
    assert str(err.value).startswith("g.urdf") and message in str(err.value), str(err.value)


def test_depth_and_joint_count_limits_apply_as_stated():
    chain = _robot([f"l{i}" for i in range(6)], [(f"j{i}", "fixed", f"l{i}", f"l{i + 1}") for i in range(5)])
    import defusedxml.ElementTree as det

    robot = det.fromstring(chain)
    assert check_tree(robot, "c.urdf", ModelLimits(tree_depth=5)).root == "l0"  # five joints deep: allowed
    with pytest.raises(UrdfTreeError, match=r"<link name='l5'>: 5 joints below the root, above the depth limit of 4"):
        check_tree(robot, "c.urdf", ModelLimits(tree_depth=4))
    with pytest.raises(UrdfTreeError, match=r"5 <joint> elements, above the limit of 4"):
        check_tree(robot, "c.urdf", ModelLimits(joints=4))
    # the stated limits keep Pinocchio's URDF builder far from the chain length that ends it (about 4000)
    assert LIMITS.joints <= 256 and LIMITS.tree_depth <= 256 and LIMITS.links == LIMITS.joints + 1


def _link_with_inertia(mass: str, moments: tuple) -> str:
    ixx, iyy, izz, ixy = moments
    return _robot(["base"], [], "").replace(
        '<link name="base"/>',
        f'<link name="base"><inertial><mass value="{mass}"/><inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" '
        f'ixy="{ixy}" ixz="0" iyz="0"/></inertial></link>',
    )


@pytest.mark.parametrize(
    "mass, moments, message",
    [
        ("1", (-1, 1, 1, 0), "the <inertia> is not positive semi-definite (principal moments -1, 1, 1 kg m^2)"),
        ("1", (1, 1, 1, 2), "the <inertia> is not positive semi-definite (principal moments -1, 1, 3 kg m^2)"),
        (
            "1",
            (1, 1, 5, 0),
            "the <inertia> breaks the triangle inequality I_3 <= I_1 + I_2 (principal moments 1, 1, 5 kg m^2): "
            "no rigid body has it",
        ),
        ("-2", (1, 1, 1, 0), "negative mass -2 kg"),
        ("1", ("nan", 1, 1, 0), "<inertia ixx=> needs 1 finite numbers, got 'nan'"),
    ],
)
def test_urdf_inertias_no_rigid_body_has_are_refused(mass, moments, message):
    with pytest.raises(io.ModelFileError) as err:
        io.loads_model(_link_with_inertia(mass, moments), "i.urdf")
    assert str(err.value) == f"i.urdf: <link name='base'>: {message}"
    # a point mass (zero moments) and a thin rod (I_3 = I_1 + I_2) are rigid bodies
    io.loads_model(_link_with_inertia("1", (0, 0, 0, 0)), "i.urdf")
    io.loads_model(_link_with_inertia("1", (1, 1, 2, 0)), "i.urdf")


def test_a_zero_joint_axis_is_refused():
    text = _edit(WING, '<axis xyz="1 0 0"/>', '<axis xyz="0 0 0"/>')
    with pytest.raises(io.ModelFileError, match=r"<joint name='fold1'>: zero <axis xyz='0 0 0'>"):
        io.loads_model(text, "w.urdf")


def _peak_mib(fn) -> float:
    tracemalloc.start()
    try:
        fn()
    except InputError:
        pass
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


SIZE_CASES = [
    ("elements", 'elements="6"', 'elements="1000000"',
     "<pinflex:beam name='spar1'>: elements=1000000 on 1 segments: 1000000 elements, above the limit of 200 per beam"),
    ("chordwise", 'chordwise="4"', 'chordwise="100000"',
     "<pinflex:surface name='wing1'>: chordwise=100000 is above the limit of 64 panels per patch"),
    ("panels", 'chordwise="4" spanwise="6"', 'chordwise="64" spanwise="1000"',
     "<pinflex:surface name='wing1'>: 64000 panels in the model so far, above the limit of 2048"),
    ("retained", 'retained="3"', 'retained="1000"',
     "<pinflex:reduction>: beam 'spar1': retained=1000 is above the limit of 6 for route H2"),
    ("retained of a cubic route", 'route="H2" retained="3"', 'route="H2+H3" retained="8"',
     "<pinflex:reduction>: beam 'spar1': retained=8 is above the limit of 4 for route H2+H3"),
    ("retained above the free coordinates", 'elements="6">', 'elements="1">',
     "<pinflex:reduction>: beam 'spar1': retained=3 is above the beam's 6 free coordinates"),
    ("condensed", 'retained="3"', 'retained="3" condensed="40"',
     "<pinflex:reduction>: beam 'spar1': condensed=40 is above the 33 free coordinates the retained directions leave"),
]  # fmt: skip


@pytest.mark.parametrize("label, old, new, message", SIZE_CASES, ids=[c[0] for c in SIZE_CASES])
def test_size_limits_are_named_errors_before_anything_is_allocated(label, old, new, message):
    text = _edit(WING, old, new)
    if label == "retained above the free coordinates":
        text = _edit(text, 'retained="3"', 'retained="7"').replace("retained=3", "retained=7")
        message = message.replace("retained=3", "retained=7")
    with pytest.raises(io.ModelFileError) as err:
        io.loads_model(text, "big.urdf")
    assert str(err.value) == f"big.urdf: {message}"
    assert _peak_mib(lambda: io.loads_model(text, "big.urdf")) < 20  # refused before the big arrays exist


def test_retained_above_the_beams_bending_modes_is_an_error_not_a_cut():
    text = _edit(WING, 'elements="6">', 'elements="1">')  # 6 free coordinates, fewer thickness-bending modes
    text = _edit(text, 'retained="3"', 'retained="5"')
    spec = io.loads_model(text, "few.urdf")
    with pytest.raises(
        InputError, match=r"beam 'spar1': route H2: retained=5 modes asked, the beam has \d thickness-bending modes"
    ):
        sim.build_model(asm.build_system(spec), sim.SimulationOptions(t_end=0.01))


def test_model_files_above_the_size_limit_or_not_regular_are_refused(tmp_path):
    big = tmp_path / "big.urdf"
    big.write_text(WING.replace("<robot", "<!--" + " " * LIMITS.file_bytes + "-->\n<robot", 1))
    with pytest.raises(
        io.ModelFileError, match=rf"big.urdf: larger than the model-file limit of {LIMITS.file_bytes} bytes"
    ):
        io.load_model(big)
    with pytest.raises(io.ModelFileError, match=r"/dev/zero: not a regular file"):
        io.load_model("/dev/zero")
    with pytest.raises(io.ModelFileError, match=r": not a regular file"):
        io.load_model(tmp_path)


NAMESPACE_URIS = ["https://pinflex.dev/schema/2", "http://pinflex.dev/schema/1", "https://pinflex.dev/schema/1/",
                  "https://pinflx.dev/schema/1", "urn:pinflex"]  # fmt: skip


@pytest.mark.parametrize("uri", NAMESPACE_URIS)
def test_a_near_miss_namespace_is_an_error_not_a_rigid_run(uri):
    text = _edit(WING, 'xmlns:pinflex="https://pinflex.dev/schema/1"', f'xmlns:pinflex="{uri}"')
    with pytest.raises(io.ModelFileError) as err:
        io.loads_model(text, "ns.urdf")
    assert f"{uri!r}" in str(err.value) and "not the pinflex schema 'https://pinflex.dev/schema/1'" in str(err.value)
    # the same URI on an element under another prefix
    other_prefix = _edit(WING, "</robot>", f'<x:beam xmlns:x="{uri}" name="b"/></robot>')
    with pytest.raises(io.ModelFileError, match=r"<.*beam name='b'>: namespace .* is not the pinflex schema"):
        io.loads_model(other_prefix, "ns.urdf")
    # another tool's namespace (a Gazebo tag) is not pinflex's business
    other = _edit(WING, "</robot>", '<gz:plugin xmlns:gz="http://gazebosim.org/schema" name="x"/></robot>')
    assert io.loads_model(other, "ns.urdf").beams


IGNORED_CASES = [
    ("second flight", "</robot>", '<pinflex:flight velocity="30 0 0"/></robot>',
     "<pinflex:flight>: a second <pinflex:flight> (one per file)"),
    ("second units", "</robot>", '<pinflex:units length="mm"/></robot>',
     "<pinflex:units>: a second <pinflex:units> (one per file)"),
    ("misspelled child", '<pinflex:reduction route="H2" retained="3"/>', '<pinflex:reducton route="H2"/>',
     "<pinflex:reducton>: unknown pinflex element in <pinflex:beam name='spar1'> (known there: point, reduction)"),
    ("misspelled attribute", 'retained="3"/>', 'retaned="5"/>',
     "<pinflex:reduction>: unknown attribute 'retaned' (known: band, chordwise, condensed, retained, route, statics, torsion)"),
    ("element out of place", "<link name=\"segment2\"/>", '<link name="segment2"><pinflex:joint name="fold1" law="free"/></link>',
     "<pinflex:joint name='fold1'>: unknown pinflex element in <link name='segment2'> (known there: none)"),
    ("plain child", '<pinflex:point xyz="0.075 0 0"/>', '<point xyz="0.075 0 0"/>',
     "<point>: a child of <pinflex:beam> outside the pinflex namespace"),
    ("attribute of another law", 'law="prescribed" from="0" to="60" start="0" duration="1"/>\n  <pinflex:flight',
     'law="prescribed" from="0" to="60" start="0" duration="1" stiffness="50"/>\n  <pinflex:flight',
     "<pinflex:joint name='fold2'>: attribute 'stiffness' has no meaning for law 'prescribed' (it reads duration, from, start, to)"),
    ("two section forms", 'rho="2700"/>', 'rho="2700" EA="1e6"/>',
     "<pinflex:section name='spar'>: attribute 'EA' of the stiffness form in an engineering-form section (E=)"),
    ("prefix bound elsewhere", 'xmlns:pinflex="https://pinflex.dev/schema/1"', 'xmlns:pinflex="urn:example:other-tool"',
     "the prefix 'pinflex' is bound to 'urn:example:other-tool', not the pinflex schema"),
    ("unprefixed element", "</robot>", '<flight velocity="30 0 0"/></robot>',
     "<flight>: <flight> without the pinflex namespace is not read: write <pinflex:flight>"),
    ("prefixed attribute", 'density="1.225"', 'density="1.225" pinflex:density="100"',
     "<pinflex:flight>: attribute 'pinflex:density' is not read: write it without a prefix"),
    ("text content", '<pinflex:point xyz="0.075 0 0"/>', '<pinflex:point xyz="0.075 0 0">2 0 0</pinflex:point>',
     "<pinflex:point>: text content '2 0 0' is not read (values go in attributes)"),
    ("G and nu", 'G="26e9"', 'G="26e9" nu="0.3"',
     "<pinflex:section name='spar'>: give the shear modulus 'G' or the Poisson ratio 'nu', not both"),
    ("second reduction", '<pinflex:reduction route="H2" retained="3"/>',
     '<pinflex:reduction route="H2" retained="3"/><pinflex:reduction route="linear" retained="2"/>',
     "<pinflex:reduction>: a second <pinflex:reduction> in the same beam"),
    ("surface with link and beam", 'beam="spar1" chordwise', 'beam="spar1" link="segment3" chordwise',
     "<pinflex:surface name='wing1'>: a surface is attached to its beam: 'link' is not read beside 'beam'"),
    ("condensed on a linear route", 'route="H2" retained="3"', 'route="linear" retained="3" condensed="5"',
     "<pinflex:reduction>: beam 'spar1': condensed=5 is not read by route linear"),
    ("two beams on a link", 'name="spar2" link="segment2"', 'name="spar2" link="segment1"',
     "<pinflex:beam name='spar2'>: link 'segment1' already carries beam 'spar1' (one beam per link)"),
    ("underscored digits", 'elements="6">', 'elements="6_0">',
     "<pinflex:beam name='spar1'>: attribute 'elements' must be an integer, got '6_0'"),
    ("non-ASCII digits", 'to="60" start="0" duration="1"/>\n  <pinflex:joint name="fold2"',
     'to="\u0666\u0660" start="0" duration="1"/>\n  <pinflex:joint name="fold2"',
     "<pinflex:joint name='fold1'>: attribute 'to' must be a number"),
    ("mimic joint", '<joint name="fold2" type="revolute">', '<joint name="fold2" type="revolute"><mimic joint="fold1"/>',
     "<joint name='fold2'>: <mimic> joints are not supported"),
    ("line feed in a name", '<joint name="fold2" type="revolute">', '<joint name="fold\n2" type="revolute">',
     "the name 'fold\\n2' holds a tab or a line break"),
    ("retained on a full route", 'route="H2" retained="3"', 'route="full" retained="3"',
     "<pinflex:reduction>: beam 'spar1': retained is not read by route full"),
    ("control character in a name", '<joint name="fold2" type="revolute">', '<joint name="fold&#10;2" type="revolute">',
     "<joint name='fold\\n2'>: a name with a control character or outer spaces"),
    ("station beyond the beam", '<pinflex:station y="0.6" chord="0.3"/>', '<pinflex:station y="1.0" chord="0.3"/>',
     "<pinflex:surface name='wing1'>: surface 'wing1': station 1 (y = 1 m) lies 0.4 m beyond the tip of beam 'spar1'"),
]  # fmt: skip


@pytest.mark.parametrize("label, old, new, message", IGNORED_CASES, ids=[c[0] for c in IGNORED_CASES])
def test_content_that_would_be_ignored_is_a_named_error(label, old, new, message):
    with pytest.raises(io.ModelFileError) as err:
        io.loads_model(_edit(WING, old, new), "x.urdf")
    assert str(err.value).startswith(f"x.urdf: {message}"), str(err.value)


def _run_with_warning(tmp_path, old: str, new: str, *flags: str):
    path = tmp_path / "suspect.urdf"
    path.write_text(_edit(WING, old, new))
    out = tmp_path / "out"
    run = _pinflex("simulate", str(path), "--out", str(out), "--no-plots", *flags)
    assert "Traceback" not in run.stderr, run.stderr
    return run, _strict_json(out / "summary.json")


def test_a_motion_shorter_than_a_few_steps_is_warned_and_listed(tmp_path):
    run, s = _run_with_warning(tmp_path, 'to="60" start="0" duration="1"/>\n  <pinflex:joint name="fold2"',
                               'to="60" start="0" duration="1e-12"/>\n  <pinflex:joint name="fold2"',
                               "--t-end", "0.02")  # fmt: skip
    message = (
        f"{tmp_path / 'suspect.urdf'}: <pinflex:joint name='fold1'>: a motion of 60 deg in 1e-12 s, under 4 steps "
        "of dt = 0.005 s: the step cannot resolve it (an impulse)"
    )
    assert s["warnings"] == [message] and f"pinflex simulate: warning: {message}" in run.stderr
    assert run.returncode in (0, 1)  # the run goes on; it may stop on the impulse, with its reason


def test_a_flight_above_mach_0_3_is_warned_and_listed(tmp_path):
    run, s = _run_with_warning(tmp_path, 'velocity="20 0 0"', 'velocity="1000 0 0"', "--t-end", "0.01")
    assert len(s["warnings"]) == 1 and "<pinflex:flight>: 1000 m/s is Mach 2.94 at sea level" in s["warnings"][0]
    assert "its loads are not valid above Mach 0.3" in run.stderr and run.returncode in (0, 1)


def test_input_warnings_of_the_shipped_models_and_of_a_late_motion():
    spec = io.load_model(WING_FILE)
    system = asm.build_system(spec)
    assert sim.input_warnings(system, sim.SimulationOptions()) == ()
    # 102.1 m/s is Mach 0.300 at sea level (340.29 m/s): just below; 103 m/s above
    fast = asm.build_system(io.loads_model(_edit(WING, 'velocity="20 0 0"', 'velocity="103 0 0"'), "f.urdf"))
    assert len(sim.input_warnings(fast, sim.SimulationOptions())) == 1
    assert sim.input_warnings(fast, sim.SimulationOptions(aero=False)) == ()  # no vortex lattice, nothing to warn of
    ok = asm.build_system(io.loads_model(_edit(WING, 'velocity="20 0 0"', 'velocity="102 0 0"'), "f.urdf"))
    assert sim.input_warnings(ok, sim.SimulationOptions()) == ()
    late = _edit(WING, 'start="0" duration="1"/>\n  <pinflex:joint name="fold2"',
                 'start="5" duration="1"/>\n  <pinflex:joint name="fold2"')  # fmt: skip
    late_system = asm.build_system(io.loads_model(late, "late.urdf"))
    assert sim.input_warnings(late_system, sim.SimulationOptions(t_end=1.0)) == (
        "late.urdf: <pinflex:joint name='fold1'>: the motion starts at 5 s, not before t_end = 1 s",
    )
    assert sim.input_warnings(late_system, sim.SimulationOptions(t_end=6.0)) == ()
    with pytest.warns(InputWarning, match=r"Mach 0.303"):
        sim.build_model(fast, sim.SimulationOptions(t_end=0.01))


def test_a_beam_on_a_fixed_joint_from_a_flexible_link_is_named():
    """Its link stays on the parent link's rigid frame, so its loads bypass the parent's beam: said, with the
    joint that carries it on the beam's tip instead."""
    text = (ROOT / "models" / "telescoping_wing.urdf").read_text()
    fixed = text.replace('<joint name="tip_mount" type="revolute">', '<joint name="tip_mount" type="fixed">')
    fixed = fixed.replace('<pinflex:joint name="tip_mount" law="locked" from="0"/>', "")
    fixed = fixed.replace('<axis xyz="1 0 0"/>\n    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>', "")
    system = asm.build_system(io.loads_model(fixed, "fixed.urdf"))
    (warning,) = sim.input_warnings(system, sim.SimulationOptions())
    assert warning.startswith("fixed.urdf: <joint name='tip_mount'>: fixed joint from link 'inner' (beam 'spar_inner')")
    assert "law='locked'" in warning
    ok = asm.build_system(io.load_model(ROOT / "models" / "telescoping_wing.urdf"))
    assert sim.input_warnings(ok, sim.SimulationOptions()) == ()


# ---------------------------------------------------------------------------------------------
# property-based: random joint graphs and command-line values
# ---------------------------------------------------------------------------------------------


@st.composite
def joint_graphs(draw):
    n = draw(st.integers(0, 7))
    names = draw(st.lists(st.sampled_from(["a", "b", "c", "d", "e", "f", "g", "h"]), min_size=n, max_size=n))
    refs = names + ["zz"]
    joints = []
    for k in range(draw(st.integers(0, 8))):
        joints.append((
            draw(st.sampled_from(["j1", "j2", "j3", "j4", "j5", "j6", "j7", "j8", f"k{k}"])),
            draw(st.sampled_from(["fixed", "revolute", "continuous", "prismatic", "floating", "bogus"])),
            draw(st.sampled_from(refs)),
            draw(st.sampled_from(refs)),
        ))  # fmt: skip
    return names, joints


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(joint_graphs())
def test_random_joint_graphs_load_as_a_tree_or_fail_by_name(graph):
    links, joints = graph
    try:
        spec = io.loads_model(_robot(links, joints), "g.urdf")
    except io.ModelFileError as exc:
        assert str(exc).startswith("g.urdf")
        return
    # accepted: one tree, so Pinocchio holds every moving joint and every link as a body frame
    moving = [j for j in joints if j[1] != "fixed"]
    assert spec.pin_model.njoints == 1 + len(moving) and len(set(links)) == len(links) == len(joints) + 1
    assert {f.name for f in spec.pin_model.frames} >= set(links)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    dt=st.one_of(st.sampled_from(["0", "-1", "nan", "inf", "1e-300", "1e309", "x", "", "0x10", "1_0"]),
                 st.floats(1e-3, 0.05).map(repr)),
    t_end=st.one_of(st.sampled_from(["0", "nan", "-inf", "1e300", "1e-320", "y"]), st.floats(1e-3, 0.02).map(repr)),
    every=st.one_of(st.sampled_from(["0", "-1", "1.5", "1e3", "10**100", "z"]), st.integers(1, 10**30).map(str)),
)  # fmt: skip
def test_random_command_line_values_exit_cleanly(tmp_path_factory, capsys, dt, t_end, every):
    out = tmp_path_factory.mktemp("flags")
    argv = ["simulate", str(CANTILEVER), "--no-aero", "--no-plots", "--dt", dt, "--t-end", t_end,
            "--record-every", every, "--out", str(out)]  # fmt: skip
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse: exit 2, naming the flag
        assert exc.code == 2
        err = capsys.readouterr().err
        assert "argument --" in err and "Traceback" not in err, err
        return
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code == 2:
        assert "--dt" in err or "--t-end" in err, err
        return
    assert code == 0, err
    s = _strict_json(out / "summary.json")
    assert s["steps"] == int(round(float(t_end) / float(dt))) and np.isfinite(s["max_tip_deflection_m"])


def test_output_paths_that_would_overwrite_or_cannot_exist_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    (tmp_path / "dangling.html").symlink_to(tmp_path / "nowhere" / "a.html")
    for flags, message in (
        (["--out", str(out), "--html", str(out / "summary.json")], "is an input or another result of the run"),
        (["--html", str(WING_FILE)], "exists and is not an HTML file"),
        (["--out", str(tmp_path / ("a" * 300))], ": cannot be used (File name too long)"),
        (["--html", str(tmp_path / "dangling.html")], "a symbolic link to nothing"),
    ):
        assert cli.main(["simulate", str(WING_FILE), "--t-end", "0.01", *flags]) == 2, flags
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert WING_FILE.read_text() == WING_TEXT  # the model was not overwritten


def test_a_subnormal_step_with_aerodynamics_runs_or_stops_by_name(tmp_path):
    run = _pinflex(
        "simulate", str(WING_FILE), "--dt", "1e-300", "--t-end", "3e-300", "--out", str(tmp_path), "--no-plots"
    )
    assert run.returncode in (0, 1) and "Traceback" not in run.stderr, run.stderr
    assert _strict_json(tmp_path / "summary.json")["steps"] in (0, 1, 2, 3)


@pytest.mark.parametrize(
    "member, value, message",
    [
        ("nodes", lambda a: np.full_like(a, np.nan), "member 'nodes' must hold finite numbers"),
        ("t", lambda a: a.astype(bool), "member 't' must hold finite numbers"),
        ("triangles", lambda a: a + 10**9, "triangle indices outside the"),
        ("beam_frames_0", lambda a: a[:, :, 0, 0], "member 'beam_frames_0' has shape"),
        ("wake", lambda a: a.reshape(-1), "member 'wake'"),
    ],
)
def test_frames_files_with_edited_members_are_refused_by_name(tmp_path, capsys, member, value, message):
    out = tmp_path / "run"
    assert cli.main(["simulate", str(WING_FILE), "--t-end", "0.01", "--out", str(out), "--no-plots"]) == 0
    with np.load(out / "frames.npz", allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    members[member] = value(members[member])
    np.savez(out / "frames.npz", **members)
    capsys.readouterr()
    assert cli.main(["view", str(out), "--html", str(tmp_path / "a.html")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "a.html").exists()


def test_urdf_content_pinflex_does_not_apply_and_a_cut_end_are_warned_of():
    text = _edit(WING, 'to="60" start="0" duration="1"/>\n  <pinflex:joint name="fold2"',
                 'to="120" start="0" duration="1"/>\n  <pinflex:joint name="fold2"')  # fmt: skip
    text = _edit(text, '<axis xyz="1 0 0"/>', '<axis xyz="1 0 0"/><dynamics damping="3"/>')
    system = asm.build_system(io.loads_model(text, "x.urdf"))
    assert sim.input_warnings(system, sim.SimulationOptions(t_end=0.0149, dt=0.01)) == (
        "x.urdf: <joint name='fold1'>: the law reaches 120 deg, outside its URDF <limit> [-91.6732, 91.6732] deg, "
        "which a driven law is not held to",
        "x.urdf: <joint name='fold1'>: URDF <dynamics damping= friction=> is not applied (give the joint a "
        "spring_damper law)",
        "t_end = 0.0149 s is not a whole number of steps of dt = 0.01 s: the run ends at 0.01 s",
    )


def test_a_frames_member_whose_header_claims_a_huge_array_is_refused(tmp_path, capsys):
    import io as _io
    import zipfile

    out = tmp_path / "run"
    assert cli.main(["simulate", str(WING_FILE), "--t-end", "0.01", "--out", str(out), "--no-plots"]) == 0
    path = out / "frames.npz"
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    fake = _io.BytesIO()
    np.lib.format.write_array_header_1_0(fake, {"descr": "<f4", "fortran_order": False, "shape": (6, 10**11, 3)})
    members["nodes.npy"] = fake.getvalue() + bytes(64)
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    capsys.readouterr()
    assert cli.main(["view", str(out), "--html", str(tmp_path / "a.html")]) == 2
    err = capsys.readouterr().err
    assert "not a pinflex frames file" in err and "Traceback" not in err, err


def test_static_verify_and_floating_cases_of_a_second_suite(tmp_path, capsys):
    cases = [
        (["static", str(WING_FILE), "--angle", "fold1=10", "--angle", "fold1=20"], "--angle fold1: given twice"),
        (["static", str(WING_FILE), "--json", str(tmp_path)], f"--json {tmp_path}: is a folder or cannot be written"),
        (["static", str(WING_FILE), "--plot", str(tmp_path)], f"--plot {tmp_path}: is a folder or cannot be written"),
        (["static", str(CANTILEVER), "--alpha", "5"], "--alpha: "),
    ]
    for argv, message in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    with pytest.raises(SystemExit) as exc:
        cli.main(["verify", "attachment", "--cases", "1", "--seed", "-5"])
    assert exc.value.code == 2 and "argument --seed: must be at least 0" in capsys.readouterr().err
    # an interior floating joint would fly a segment off its wing: refused
    text = _edit(WING, '<joint name="fold2" type="revolute">', '<joint name="fold2" type="floating">')
    text = text.replace('<pinflex:joint name="fold2" law="prescribed" from="0" to="60" start="0" duration="1"/>', "")
    with pytest.raises(InputError, match=r"joint 'fold2': a floating joint inside the tree is not supported"):
        sim.build_model(asm.build_system(io.loads_model(text, "f.urdf")), sim.SimulationOptions(t_end=0.01))
    # a speed that is zero in effect, and a spring resting beyond the joint's limit
    slow = asm.build_system(io.loads_model(_edit(WING, 'velocity="20 0 0"', 'velocity="1e-300 0 0"'), "s.urdf"))
    with pytest.raises(sim.SimulationError, match=r"the flight velocity is zero \(or below 1e-6 m/s\)"):
        sim.build_model(slow, sim.SimulationOptions(t_end=0.01))
    spring = _edit(WING, 'law="prescribed" from="0" to="60" start="0" duration="1"/>\n  <pinflex:flight',
                   'law="spring_damper" stiffness="5" rest="1e6"/>\n  <pinflex:flight')  # fmt: skip
    with pytest.raises(io.ModelFileError, match=r"r.urdf: <pinflex:joint name='fold2'>: rest=17453.3 rad lies "
                                                r"outside the joint's <limit> \[-1.6, 1.6\] rad"):  # fmt: skip
        io.loads_model(spring, "r.urdf")
    # a driven law is not held to the stops: it is warned about
    driven = _edit(WING, 'law="prescribed" from="0" to="60" start="0" duration="1"/>\n  <pinflex:flight',
                   'law="prescribed" from="0" to="100" start="0" duration="1"/>\n  <pinflex:flight')  # fmt: skip
    warned = sim.input_warnings(asm.build_system(io.loads_model(driven, "r.urdf")), sim.SimulationOptions())
    assert any("<joint name='fold2'>: the law reaches 100 deg, outside its URDF <limit>" in w for w in warned)
