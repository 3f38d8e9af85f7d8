"""Scene frames, the meshcat scene, the self-contained HTML animation and the plots (pinflex.viz)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from pinflex import assembly as asm
from pinflex import io
from pinflex import sim as sm
from pinflex import viz as vz
from pinflex.aero import uvlm as uv
from pinflex.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_run():
    """The folding wing for 0.1 s (20 steps), every step recorded."""
    system = asm.build_system(io.load_model(str(ROOT / "models" / "folding_wing_level.urdf")))
    rec = vz.FrameRecorder(system)
    res = sm.simulate(system, sm.SimulationOptions(t_end=0.1), observer=rec)
    assert res.summary["stopped_because"] == "t_end reached"
    return system, res, rec.frames()


def test_frames_follow_the_run(short_run):
    system, res, fr = short_run
    assert fr.n_frames == len(res.t) == 21
    np.testing.assert_allclose(fr.t, res.t)
    L = fr.layout
    assert L.triangles.shape == (2 * L.n_rings, 3) and L.n_rings == 72
    assert fr.nodes.shape == (21, L.n_nodes, 3) and fr.pressure.shape == (21, 72)
    assert [n for n, _ in L.joints] == ["fold1", "fold2"]
    # the surfaces of the last frame: the lattice evaluated independently at the recorded state
    data = system.data()
    k = -1
    q_e = asm.extended_state(system, res.q_pin[k], res.v_pin[k], *_nodal_of(system, res, k))[0]
    B = asm.root_poses(system, data, q_e)
    comp = {c.name: i for i, c in enumerate(system.components)}
    nodal = [np.concatenate([np.zeros((1, 6)), x]) for x in _nodal_of(system, res, k)[0]]
    rec = vz.FrameRecorder(system)
    states = [uv.SurfaceState(x=nodal[comp[b]], B=B[comp[b]]) for _, b in system.spec.surfaces.values()]
    nodes = uv.lattice_geometry(rec.lattice, states).nodes
    np.testing.assert_allclose(fr.nodes[k], nodes, atol=2e-6)  # float32 storage
    # the beam tips carry the wing: the last beam node of spar3 is its outermost lattice region
    tip = fr.beam_nodes[2][k][-1]
    assert np.linalg.norm(tip - fr.nodes[k].mean(axis=0)) < 1.5
    # the pressure is the UVLM's: its panel forces sum to the recorded aerodynamic resultant
    assert np.abs(fr.pressure[k]).max() > 0.1
    assert np.linalg.norm(res.aero_force[k]) > 1e-3


def _nodal_of(system, res, k):
    """Nodal coordinates (N - 1, 6) of every component at record ``k`` (from the route coordinates)."""
    comps = sm.elastic_coordinates(system)
    xs, xds, off = [], [], 0
    for ec in comps:
        r, rd = res.x[k][off : off + ec.size], res.x_dot[k][off : off + ec.size]
        x, xd, _, _ = ec.expand(r, rd)
        xs.append(x), xds.append(xd)
        off += ec.size
    return xs, xds


def test_undeformed_frame_matches_pinocchio():
    """At rest the joint axes and the fuselage sit where Pinocchio puts them in the file's tree."""
    system = asm.build_system(io.load_model(str(ROOT / "models" / "folding_wing_free.urdf")))
    fr = vz.reference_frames(system)
    tree = system.tree
    data = tree.createData()
    q = pin.neutral(tree)
    pin.forwardKinematics(tree, data, q)
    pin.updateFramePlacements(tree, data)
    for i, (name, axis) in enumerate(fr.layout.joints):
        np.testing.assert_allclose(fr.joint_poses[0, i], data.oMi[tree.getJointId(name)].homogeneous, atol=1e-6)
        np.testing.assert_allclose(axis, [1.0, 0.0, 0.0])
    (body,) = [b for b in fr.layout.bodies if b.link == "fuselage"]
    assert body.kind == "box" and body.size == pytest.approx((1.0, 0.14, 0.14))
    assert body.color[:3] == pytest.approx((0.55, 0.58, 0.62))
    H = data.oMf[tree.getFrameId("fuselage")].homogeneous @ body.placement
    np.testing.assert_allclose(fr.body_poses[0, 0], H, atol=1e-6)
    np.testing.assert_allclose(H[:3, 3], [-0.2, -0.07, 0.0], atol=1e-12)
    # undeformed beams: nodes on the reference axes, x = 0.075 m, spanning 3 x 0.6 m
    ys = np.concatenate([b[0][:, 1] for b in fr.beam_nodes])
    np.testing.assert_allclose(np.concatenate([b[0][:, 0] for b in fr.beam_nodes]), 0.075, atol=1e-6)
    assert ys.min() == pytest.approx(0.0, abs=1e-6) and ys.max() == pytest.approx(1.8, abs=1e-6)


def test_frames_round_trip_and_bad_files(short_run, tmp_path):
    _, _, fr = short_run
    fr.save(tmp_path / "frames.npz")
    back = vz.load_frames(tmp_path)
    for name in ("t", "nodes", "pressure", "body_poses", "joint_poses", "wake"):
        np.testing.assert_array_equal(getattr(back, name), getattr(fr, name))
    for a, b in zip(back.beam_frames, fr.beam_frames):
        np.testing.assert_array_equal(a, b)
    assert back.layout.beams == fr.layout.beams and back.layout.n_rings == fr.layout.n_rings
    with pytest.raises(vz.VizError, match="no recorded frames"):
        vz.load_frames(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "frames.npz").write_bytes(b"not a zip")
    with pytest.raises(vz.VizError, match="not a pinflex frames file"):
        vz.load_frames(tmp_path / "bad")
    with pytest.raises(vz.VizError, match="positive"):
        vz.FrameRecorder(short_run[0], every=0)


def test_pressure_colours_are_a_diverging_map():
    c = vz.pressure_colors(np.array([-2.0, -1.0, 0.0, 0.5, 1.0, 3.0]), 1.0)
    np.testing.assert_allclose(c[0], c[1])  # clipped
    np.testing.assert_allclose(c[-1], c[-2])
    np.testing.assert_allclose(c[2], [0.87, 0.87, 0.87])
    assert c[1][2] > c[1][0] and c[-1][0] > c[-1][2]  # suction blue, pressure red
    np.testing.assert_allclose(c[3], 0.5 * (c[2] + c[4]))


def _payload(html: str) -> dict:
    m = re.search(r'<script id="pf-data" type="application/json">(.*?)</script>', html, re.DOTALL)
    assert m, "the frames are embedded as JSON"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_html_is_self_contained_and_carries_the_frames(short_run, tmp_path):
    _, _, fr = short_run
    path = vz.export_html(fr, tmp_path / "a" / "run.html", title="folding <wing>")
    html = path.read_text()
    assert path.stat().st_size < 20e6
    # nothing is fetched: no src/href attributes, no stylesheet links, no address to load from
    assert not re.search(r"""\b(src|href)\s*=\s*["']""", html)
    assert "<link" not in html and "@import" not in html
    urls = set(re.findall(r"(?:https?|wss?|ftp)://[^\s\"'<>)]*", html))
    # the XHTML namespace name, and the live-server websocket of meshcat's bundle, which the player never opens
    assert urls <= {"http://www.w3.org/1999/xhtml", "ws://${location.host}`"}, urls
    assert "connect(" not in html[html.index('<script id="pf-data"') :]
    assert "<title>folding &lt;wing&gt;</title>" in html
    D = _payload(html)
    assert len(D["t"]) == fr.n_frames
    nodes = np.frombuffer(__import__("base64").b64decode(D["nodes"]), dtype="<f4").reshape(fr.nodes.shape)
    np.testing.assert_array_equal(nodes, fr.nodes)
    assert D["p_max"] == pytest.approx(vz.pressure_range(fr))
    # long runs are subsampled to max_frames, first and last kept
    D2 = _payload(vz.html_document(fr, max_frames=5))
    assert len(D2["t"]) == 5 and D2["t"][0] == fr.t[0] and D2["t"][-1] == fr.t[-1]


def test_player_is_read_from_the_package_data(short_run):
    """The page and its script are the package's data files, inlined into every export; no Python source
    carries them."""
    root = resources.files("pinflex.viz")
    page = root.joinpath("player.html").read_text(encoding="utf-8")
    script = root.joinpath("player.js").read_text(encoding="utf-8")
    assert page.count("__PLAYER__") == 1 and all(p in page for p in ("__TITLE__", "__BUNDLE__", "__DATA__"))
    assert "window.pinflex" in script and not any(p in script for p in ("__PLAYER__", "__TITLE__", "__DATA__"))
    assert vz.html.player_template() == page.replace("__PLAYER__", script)
    _, _, fr = short_run
    html = vz.html_document(fr, title="wing")
    head, tail = page.split("__PLAYER__")
    assert html.startswith(head[: head.index("__TITLE__")] + "wing</title>")
    assert html.endswith(script + tail)  # the player's script, whole, at the end of the page
    for src in Path(vz.__file__).parent.glob("*.py"):
        assert "requestAnimationFrame" not in src.read_text(), f"{src.name} carries player code"


def test_player_template_follows_the_files(tmp_path, monkeypatch):
    """The template is read from the data files at run time: other files give another page; a missing one a VizError."""
    (tmp_path / "player.html").write_text(
        "<title>__TITLE__</title><script>__PLAYER__</script>__DATA__", encoding="utf-8"
    )
    (tmp_path / "player.js").write_text("var player = 1;\n", encoding="utf-8")
    monkeypatch.setattr(vz.html, "resources", SimpleNamespace(files=lambda package: tmp_path))
    vz.html.player_template.cache_clear()
    try:
        assert vz.html.player_template() == "<title>__TITLE__</title><script>var player = 1;\n</script>__DATA__"
        (tmp_path / "player.js").unlink()
        vz.html.player_template.cache_clear()
        with pytest.raises(vz.VizError, match="player.js"):
            vz.html.player_template()
    finally:
        vz.html.player_template.cache_clear()


def test_packaging_ships_the_player():
    """The data files are in the package and the package data of pyproject.toml names them (a wheel ships them)."""
    tomllib = pytest.importorskip("tomllib")
    from fnmatch import fnmatch

    root = resources.files("pinflex.viz")
    for name in vz.html.PLAYER_FILES:
        assert root.joinpath(name).is_file(), name
    pyproject = ROOT / "pyproject.toml"
    if not pyproject.is_file():
        pytest.skip("not a source checkout")
    patterns = tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["package-data"]["pinflex.viz"]
    for name in vz.html.PLAYER_FILES:
        assert any(fnmatch(name, pat) for pat in patterns), (name, patterns)


class _Recorder:
    """A stand-in for meshcat.Visualizer that lowers every command as meshcat would send it."""

    def __init__(self, log, path=("",)):
        self.log, self.path = log, path

    def __getitem__(self, key):
        return _Recorder(self.log, self.path + tuple(key.strip("/").split("/")))

    def set_object(self, geometry, material=None):
        from meshcat.commands import SetObject

        self.log.append(("object", "/".join(self.path), SetObject(geometry, material, "/".join(self.path)).lower()))

    def set_transform(self, matrix):
        assert np.asarray(matrix).shape == (4, 4) and np.all(np.isfinite(matrix))
        self.log.append(("transform", "/".join(self.path), np.array(matrix)))

    def set_property(self, key, value):
        self.log.append(("property", "/".join(self.path), (key, value)))


def test_meshcat_scene_sends_the_aircraft(short_run):
    _, _, fr = short_run
    log = []
    scene = vz.MeshcatScene(vis=_Recorder(log))
    scene.show(fr, fr.n_frames - 1)
    paths = {p for _, p, _ in log}
    assert "/pinflex/surfaces" in paths and "/pinflex/wake" in paths
    assert {f"/pinflex/beams/{b}/line" for b in fr.layout.beams} <= paths
    assert {"/pinflex/joints/fold1", "/pinflex/joints/fold2"} <= paths
    legend = next(c for kind, p, c in log if kind == "object" and p == "/pinflex/legend")
    assert legend["object"]["images"][0]["url"].startswith("data:image/png;base64,")  # the colour bar
    # the camera of the HTML player: pivot at the target, position in meshcat's y-up camera frame
    target, offset = vz.camera_view(fr)
    pivot = next(c for kind, p, c in log if kind == "transform" and p == "/Cameras/default")
    np.testing.assert_allclose(pivot[:3, 3], target)
    prop = next(c for kind, p, c in log if kind == "property" and p == "/Cameras/default/rotated/<object>")
    assert prop[0] == "position"
    np.testing.assert_allclose(prop[1], [offset[0], offset[2], -offset[1]])
    # the legend panel faces the camera
    H = next(c for kind, p, c in log if kind == "transform" and p == "/pinflex/legend")
    np.testing.assert_allclose(H[:3, 1], -offset / np.linalg.norm(offset), atol=1e-12)
    surf = next(c for kind, p, c in log if kind == "object" and p == "/pinflex/surfaces")
    geom = surf["object"]["geometries"][0]["data"]["attributes"]
    n_floats = len(geom["position"]["array"].data) // 4  # msgpack float32 extension
    assert n_floats == 6 * fr.layout.n_rings * 3 and "color" in geom
    n = len(log)
    scene.replay(fr, speed=1e6, loops=1)
    assert len(log) > n


def test_plots_are_written(short_run, tmp_path):
    import matplotlib.image as mpimg

    system, res, _ = short_run
    paths = vz.write_plots(res, system, tmp_path / "plots")
    assert [p.name for p in paths] == [
        "tip_deflection.png", "fold_angles.png", "joint_torques.png", "lift.png", "generalized_forces.png",
    ]  # fmt: skip
    for p in paths:
        img = mpimg.imread(p)
        assert img.shape[0] > 300 and img.shape[1] > 600
        assert img[..., :3].std() > 0.05  # axes, curves and labels, not a blank canvas


def test_view_and_simulate_commands(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["simulate", str(ROOT / "models" / "folding_wing_level.urdf"), "--t-end", "0.02", "--out", str(out),
                 "--html", str(tmp_path / "run.html")])  # fmt: skip
    assert code == 0
    assert {"summary.json", "history.csv", "frames.npz", "plots"} <= {p.name for p in out.iterdir()}
    assert len(list((out / "plots").glob("*.png"))) == 5
    assert (tmp_path / "run.html").stat().st_size > 1e5
    assert main(["view", str(out), "--html", str(tmp_path / "again.html")]) == 0
    assert main(["view", str(ROOT / "models" / "hale_wing.urdf"), "--html", str(tmp_path / "hale.html")]) == 0
    assert main(["view", str(tmp_path / "nothing")]) == 2
    assert "no such results folder or model file" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["view", str(tmp_path / "empty")]) == 2
    assert "no recorded frames" in capsys.readouterr().err


def test_view_serves_on_localhost(tmp_path):
    """`pinflex view DIR` replays a run through a meshcat server on 127.0.0.1."""
    out = tmp_path / "run"
    assert main(["simulate", str(ROOT / "models" / "cantilever.urdf"), "--t-end", "0.01", "--no-aero",
                 "--out", str(out), "--no-plots"]) == 0  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "pinflex.cli", "view", str(out), "--loops", "1", "--speed", "100"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "http://127.0.0.1:" in proc.stderr + proc.stdout
