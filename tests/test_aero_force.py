"""pinflex.aero: the complete aerodynamic force (leading-edge suction, induced drag) and the symmetry plane
(issue 20, item 9).

References independent of the UVLM: a planar horseshoe lattice written here (numpy only) whose span
loading gives the Trefftz-plane induced drag through its Glauert series, and d'Alembert's paradox in
two dimensions (no streamwise force on a plate in steady potential flow).
"""

from __future__ import annotations

import numpy as np
import pytest

from pinflex import attachment as at
from pinflex import beam as bm
from pinflex import io
from pinflex.aero import lattice as la
from pinflex.aero import statespace as ss
from pinflex.aero import uvlm as uv
from pinflex.planform import Planform, Spacing

SEC = bm.Section.from_properties(E=70e9, G=26e9, A=2e-3, Iy=4e-7, Iz=6e-6, J=1e-6, rho=2700.0)
V = 10.0
XZ = la.SymmetryPlane.XZ


def wing(y, nu, nv, symmetry=la.SymmetryPlane.NONE, spacing=(Spacing.UNIFORM, Spacing.COSINE), name="rect"):
    """A flat rectangular wing of unit chord on the stations ``y`` (one patch between each pair), root at ``y[0]``."""
    pf = Planform(name, y=tuple(y), chord=(1.0,) * len(y), x_ref=0.25, origin=(0.0, float(y[0]), 0.0))
    att = at.attach(pf, at.wing_beam(pf, SEC, 2), panels=(nu, nv), spacing=spacing)
    return la.build_lattice(att, la.LatticeOptions(symmetry=symmetry))


def flight(alpha):
    return uv.FlightCondition(velocity=(V * np.cos(alpha), 0.0, V * np.sin(alpha)), density=1.0)


def lift_drag_side(force, alpha, area):
    """Lift, drag (along the free stream) and side-force coefficients of a force (N)."""
    q = 0.5 * V**2 * area
    lift = np.array([-np.sin(alpha), 0.0, np.cos(alpha)])
    drag = np.array([np.cos(alpha), 0.0, np.sin(alpha)])
    return force @ lift / q, force @ drag / q, force[1] / q


# --------------------------------------------------------------------------------------------
# independent reference: a planar horseshoe lattice and the Trefftz plane
# --------------------------------------------------------------------------------------------


def horseshoe_span_loading(AR, M, N):
    """Span loading ``Gamma / (U alpha)`` of a flat rectangular wing (unit chord, span ``AR``) by a planar
    horseshoe lattice: ``M`` uniform chordwise rows, ``N`` half-span strips with nodes ``y = (b/2) sin(psi)``
    (cosine over the span), bound vortices on the quarter chords, control points at three quarters and
    mid-``psi``, trailing legs to downstream infinity in the plane, the left half as the mirror image.

    Returns ``(y, Gamma)``: the strips' control-point stations and their total circulation."""
    b = float(AR)
    psi = np.linspace(0.0, np.pi / 2, N + 1)
    y = 0.5 * b * np.sin(psi)
    yc = 0.5 * b * np.sin(0.5 * (psi[:-1] + psi[1:]))
    x = np.linspace(0.0, 1.0, M + 1)
    xb, xc = x[:-1] + 0.25 / M, x[:-1] + 0.75 / M
    XC, YC = (a.ravel() for a in np.meshgrid(xc, yc, indexing="ij"))
    XB, YA = (a.ravel() for a in np.meshgrid(xb, y[:-1], indexing="ij"))
    YB = np.meshgrid(xb, y[1:], indexing="ij")[1].ravel()

    def w(ya, yb):  # normal velocity at the control points of unit horseshoes: leg +inf -> A, A -> B, B -> +inf
        dx = XC[:, None] - XB[None, :]
        da, db = YC[:, None] - ya[None, :], YC[:, None] - yb[None, :]
        ra, rb = np.hypot(dx, da), np.hypot(dx, db)
        bound = -(da / ra - db / rb) / (4 * np.pi * dx)
        return bound - (1.0 + dx / ra) / (4 * np.pi * da) + (1.0 + dx / rb) / (4 * np.pi * db)

    gamma = np.linalg.solve(w(YA, YB) + w(-YB, -YA), -np.ones(M * N))  # the half and its mirror image
    return yc, gamma.reshape(M, N).sum(axis=0)


def trefftz(y, gamma, b, U, terms=12):
    """``(CL, CDi)`` of a symmetric span loading ``Gamma(y)`` on ``y >= 0`` (wing area ``b``, unit chord) by the
    Glauert series ``Gamma = 2 b U sum A_n sin(n theta)``, ``y = -(b/2) cos(theta)`` (odd ``n``, least squares):
    ``CL = pi AR A_1``, ``CDi = pi AR sum n A_n^2``."""
    theta = np.arccos(-2.0 * np.asarray(y) / b)
    n = 2 * np.arange(terms) + 1
    A = np.linalg.lstsq(np.sin(np.outer(theta, n)), np.asarray(gamma) / (2 * b * U), rcond=None)[0]
    AR = b
    return np.pi * AR * A[0], np.pi * AR * np.sum(n * A**2)


def test_reference_horseshoe_lattice_meets_lifting_surface_theory():
    # the reference is itself checked: its lift slope against pinflex.verify.aero's extrapolated value (4.586)
    y, g = horseshoe_span_loading(8.0, 8, 64)
    CL, CDi = trefftz(y, g, 8.0, 1.0)
    assert CL == pytest.approx(4.586, rel=3e-3)
    assert CL == pytest.approx(2 * 2 * np.sum(g * np.diff(4.0 * np.sin(np.linspace(0, np.pi / 2, 65)))) / 8.0, rel=2e-3)
    assert 1.0 < np.pi * 8.0 * CDi / CL**2 < 1.06  # a rectangular wing: span efficiency a little below one


# --------------------------------------------------------------------------------------------
# induced drag and leading-edge suction
# --------------------------------------------------------------------------------------------


def _drag_factor(lat, alpha, AR, options=uv.UVLMOptions()):
    """``(CL, CD, CY, pi AR CD / CL^2)`` of a steady solve."""
    CL, CD, CY = lift_drag_side(uv.solve_steady(lat, flight(alpha), options=options).total_force, alpha, AR)
    return CL, CD, CY, np.pi * AR * CD / CL**2


def test_steady_induced_drag_of_a_rectangular_wing_against_the_trefftz_plane():
    AR, alpha = 8.0, np.deg2rad(3.0)
    y, g = horseshoe_span_loading(AR, 8, 64)
    CL_ref, CDi_ref = trefftz(y, g, AR, 1.0)
    k_ref = np.pi * AR * CDi_ref / CL_ref**2  # 1 / e, 1.0285
    rows = [_drag_factor(wing((-AR / 2, AR / 2), nu, nv), alpha, AR) for nu, nv in ((4, 16), (8, 32), (16, 64))]
    k = [r[3] for r in rows]
    # the near-field (Kutta-Joukowski) drag against the Trefftz plane of the independent lattice: 0.1 % measured
    assert abs(k[1] / k_ref - 1) < 0.01 and abs(k[2] / k_ref - 1) < 0.005
    assert abs(k[2] - k[1]) < 0.003 * k[2]  # converged with paneling (0.02 % measured)
    CL, CD, CY, _ = rows[2]
    assert CD > 0 and abs(CY) < 1e-9 * CL  # drag along the free stream, no side force
    assert CD == pytest.approx(CL_ref * alpha * CL_ref * alpha * k_ref / (np.pi * AR), rel=0.01)  # CDi itself
    # second order in incidence: CD / CL^2 the same at half the angle
    assert _drag_factor(wing((-AR / 2, AR / 2), 16, 64), alpha / 2, AR)[3] == pytest.approx(k[2], rel=0.01)
    # the pressure force alone has no suction: its streamwise force is the tilted normal force, CL tan(alpha)
    CLp, CDp, _, _ = _drag_factor(
        wing((-AR / 2, AR / 2), 16, 64), alpha, AR, uv.UVLMOptions(force=uv.ForceForm.PRESSURE)
    )
    assert CDp == pytest.approx(CLp * np.tan(alpha), rel=1e-9) and CD < 0.25 * CDp  # suction: 81 % of it


def test_the_drag_and_the_span_loading_agree_on_the_trefftz_plane():
    # pinflex's own span loading through the same Glauert series: near and far field agree
    AR, alpha = 8.0, np.deg2rad(3.0)
    lat = wing((-AR / 2, AR / 2), 8, 64)
    loads = uv.solve_steady(lat, flight(alpha))
    te = lat.te_rings  # a chordwise strip's circulation is its trailing-edge ring's strength
    y = loads.geometry.X_P[te, 1]
    right = y > 0
    CL_t, CDi_t = trefftz(y[right], loads.gamma[te][right] / (V * np.sin(alpha)), AR, 1.0)
    CL, CD, _ = lift_drag_side(loads.total_force, alpha, AR)
    assert CL / np.sin(alpha) == pytest.approx(CL_t, rel=2e-3)
    assert CD / np.sin(alpha) ** 2 == pytest.approx(CDi_t, rel=3e-3)


def test_leading_edge_suction_cancels_the_tilted_normal_force_in_two_dimensions():
    alpha = np.deg2rad(5.0)
    ratios = []
    for AR in (50.0, 200.0):
        lat = wing((-AR / 2, AR / 2), 8, 40)
        loads = uv.solve_steady(lat, flight(alpha))
        CL, CD, _ = lift_drag_side(loads.total_force, alpha, AR)
        CN = loads.pressure_forces.sum(axis=0)[2] / (0.5 * V**2 * AR)  # the normal force (the plate in z = 0)
        ratios.append(CD / (CN * np.sin(alpha)))  # 1 without suction
        # what is left is induced drag, at least the elliptic loading's CL^2 / (pi AR) (Munk's theorem); a
        # rectangular wing's loading departs from the ellipse more as AR grows: 1.24 at AR 50, 1.51 at AR 200
        assert np.pi * AR * CD / CL**2 > 1.0
    # d'Alembert in the two-dimensional limit, as 1 / AR: 0.046 at AR 50, 0.015 at AR 200
    assert 0 < ratios[1] < 0.02 and ratios[1] < 0.4 * ratios[0]


def test_the_complete_force_keeps_the_pressure_force():
    # the normal force is the verified Bernoulli pressure, unchanged; only the in-plane part is added
    alpha = np.deg2rad(2.0)
    lat = wing((-4.0, 4.0), 8, 32)
    pressure = uv.UVLMOptions(force=uv.ForceForm.PRESSURE)
    full, old = uv.solve_steady(lat, flight(alpha)), uv.solve_steady(lat, flight(alpha), options=pressure)
    assert np.array_equal(full.pressure_forces, old.forces) and np.array_equal(full.pi, old.pi)
    assert old.inplane_forces is None and np.array_equal(old.pressure_forces, old.forces)
    np.testing.assert_allclose(full.forces, full.pressure_forces + full.inplane_forces, rtol=0, atol=1e-14)
    assert np.abs(np.einsum("ri,ri->r", full.inplane_forces, full.geometry.n_P)).max() < 1e-12  # in the plane
    np.testing.assert_allclose(full.total_force, full.forces.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(full.total_moment, np.cross(full.geometry.X_P, full.forces).sum(0), rtol=1e-12)
    # the lift gains the suction's share, sin^2(alpha) of it: within the lift-slope tests' 0.5 %
    CL, CLp = (lift_drag_side(x.total_force, alpha, 8.0)[0] for x in (full, old))
    assert 0 < CL / CLp - 1 < 3e-3
    # unsteady: an impulsive start keeps its pressure history too
    runs = [
        uv.simulate_uvlm(lat, flight(alpha), lambda t: [uv.SurfaceState()], 6, uv.UVLMOptions(dt=0.05, force=f))
        for f in uv.ForceForm
    ]
    assert np.array_equal(runs[0].gamma, runs[1].gamma)
    assert np.array_equal(runs[0].loads[-1].pressure_forces, runs[1].loads[-1].forces)


def test_the_kutta_joukowski_force_of_the_segments_is_the_complete_force_on_a_flat_wing():
    # the design's premise: on a rigid planar steady wing the segments' Kutta-Joukowski normal force is the
    # Bernoulli pressure's (1e-5 measured), and its in-plane part is what the complete force adds
    lat, alpha = wing((-4.0, 4.0), 8, 32), np.deg2rad(3.0)
    loads = uv.solve_steady(lat, flight(alpha))
    g, U = loads.geometry, np.asarray(flight(alpha).velocity)
    te = g.nodes[lat.te_nodes]
    wake = uv.Wake(nodes=np.stack([te, te + 1000.0 * U / V]), gamma=loads.gamma[lat.te_rings][None])
    a, b = g.nodes[lat.segments[:, 0]], g.nodes[lat.segments[:, 1]]
    pts = a + uv._force_shares(lat)[4][:, None] * (b - a)
    u = U + uv.induced_velocity(pts, [uv.bound_segments(lat, g, loads.gamma), uv.wake_segments(lat, wake)], lat.core)
    strength = uv.bound_segments(lat, g, loads.gamma)[2]
    strength[uv._force_shares(lat)[2]] = 0.0  # the trailing-edge segments cancel with the steady wake
    F = (1.0 * strength[:, None] * np.cross(u, b - a)).sum(axis=0)
    assert F[2] == pytest.approx(loads.pressure_forces.sum(axis=0)[2], rel=1e-4)
    np.testing.assert_allclose(F[:2], loads.total_force[:2], rtol=1e-9, atol=1e-9 * np.abs(F).max())


def test_power_of_the_complete_force_is_its_pullback_on_a_moving_deforming_wing():
    # the in-plane forces act at the pressure sites like the pressure: the pulled-back power is theirs
    from pinflex.verify.aero import _power_identity

    assert _power_identity(lambda m: None) < 1e-12
    lat = wing((0.0, 3.0), 4, 8)
    att = lat.surfaces[0]
    rng = np.random.default_rng(2)
    x = np.vstack([np.zeros(6), 0.02 * rng.standard_normal((att.beam.n_nodes - 1, 6))])
    xd = np.vstack([np.zeros(6), rng.standard_normal((att.beam.n_nodes - 1, 6))])
    VB = rng.standard_normal(6)
    st = uv.SurfaceState(x=x, x_dot=xd, V_B=VB)
    loads = uv.solve_steady(lat, flight(0.1), [st])
    assert np.abs(loads.inplane_forces).max() > 1e-2 * np.abs(loads.forces).max()
    Q = loads.generalized()[0]
    power = float(Q.root @ VB + np.sum(Q.nodal * xd))
    assert power == pytest.approx(float(np.sum(loads.forces * loads.geometry.V_P)), rel=1e-11)


# --------------------------------------------------------------------------------------------
# symmetry plane
# --------------------------------------------------------------------------------------------


def _right_half(loads):
    """Sum of the force (N) and root bending moment ``sum y f_z - z f_y`` (N m, about ``y = 0``) of the panels on ``y > 0``."""
    X, f = loads.geometry.X_P, loads.forces
    sel = X[:, 1] > 0
    return f[sel].sum(axis=0), np.sum(X[sel, 1] * f[sel, 2] - X[sel, 2] * f[sel, 1])


def _same(a, b, rel=1e-6):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert np.abs(a - b).max() <= rel * np.abs(b).max(), (a, b)


def test_a_half_wing_with_its_image_is_the_full_wing_steady():
    b = 6.0
    full = wing((-b / 2, 0.0, b / 2), 4, 12)
    half = wing((0.0, b / 2), 4, 12, symmetry=XZ)
    lone = wing((0.0, b / 2), 4, 12)
    assert half.symmetric and half.plane_nodes.sum() == 5 and np.sum(half.rootward == np.arange(half.n_rings)) == 4
    alpha = np.deg2rad(4.0)
    F_full, M_full = _right_half(uv.solve_steady(full, flight(alpha)))
    h = uv.solve_steady(half, flight(alpha))
    _same(h.total_force, F_full)  # lift, drag and side force (3e-12 measured)
    _same(np.sum(h.geometry.X_P[:, 1] * h.forces[:, 2] - h.geometry.X_P[:, 2] * h.forces[:, 1]), M_full)
    CL_h, CD_h, _ = lift_drag_side(h.total_force, alpha, b / 2)
    CL_lone, CD_lone, _ = lift_drag_side(uv.solve_steady(lone, flight(alpha)).total_force, alpha, b / 2)
    assert CL_h > 1.2 * CL_lone and CD_h < CD_lone  # the image doubles the aspect ratio
    # panel by panel (the half's panels are the full wing's right half)
    key = {tuple(np.round(p, 9)): i for i, p in enumerate(uv.lattice_geometry(full).X_P)}
    m = np.array([key[tuple(np.round(p, 9))] for p in h.geometry.X_P])
    full_loads = uv.solve_steady(full, flight(alpha))
    _same(h.gamma, full_loads.gamma[m], 1e-9)
    _same(h.pi, full_loads.pi[m], 1e-9)
    _same(h.forces, full_loads.forces[m], 1e-9)


@pytest.mark.parametrize("wake", list(uv.WakeModel))
def test_a_half_wing_with_its_image_is_the_full_wing_unsteady(wake):
    b, w, z0, th0 = 6.0, 8.0, 0.05, 0.03

    def pitch_plunge(t):
        B = np.eye(4)
        th = th0 * np.sin(w * t)
        B[:3, :3] = [[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]]
        B[2, 3] = z0 * np.sin(w * t)
        VB = np.concatenate([B[:3, :3].T @ [0.0, 0.0, z0 * w * np.cos(w * t)], [0.0, th0 * w * np.cos(w * t), 0.0]])
        return [uv.SurfaceState(B=B, V_B=VB)]

    opts = uv.UVLMOptions(dt=0.02, wake=wake)
    full = uv.simulate_uvlm(wing((-b / 2, 0.0, b / 2), 4, 12), flight(0.05), pitch_plunge, 10, opts, keep_loads=True)
    half = uv.simulate_uvlm(wing((0.0, b / 2), 4, 12, XZ), flight(0.05), pitch_plunge, 10, opts, keep_loads=True)
    right = [_right_half(L) for L in full.loads]
    _same(half.force, [r[0] for r in right])  # 1e-12 prescribed, 1e-8 free (single-precision convection)
    _same([_right_half(L)[1] for L in half.loads], [r[1] for r in right])  # the root bending moment
    assert np.ptp(half.force[:, 2]) > 0.1 * np.abs(half.force[:, 2]).max()  # the motion matters


def test_the_symmetry_plane_refuses_a_lattice_or_a_flow_that_crosses_it():
    with pytest.raises(la.LatticeError, match=r"surface 'tailplane' crosses the symmetry plane y = 0"):
        wing((-1.0, 1.0), 2, 4, symmetry=XZ, name="tailplane")
    with pytest.raises(la.LatticeError, match="symmetry must be a SymmetryPlane"):
        wing((0.0, 1.0), 2, 4, symmetry="xz")
    half = wing((0.0, 2.0), 2, 4, symmetry=XZ, name="fin")
    with pytest.raises(uv.AeroError, match="free stream .* crosses it"):
        uv.solve_steady(half, uv.FlightCondition(velocity=(10.0, 1.0, 0.0)))
    B = np.eye(4)
    B[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # rolled over: the half wing on y < 0
    with pytest.raises(uv.AeroError, match=r"surface 'fin' crosses the symmetry plane"):
        uv.solve_steady(half, flight(0.05), [uv.SurfaceState(B=B)])
    with pytest.raises(uv.AeroError, match=r"surface 'fin' crosses the symmetry plane"):
        uv.simulate_uvlm(half, flight(0.05), lambda t: [uv.SurfaceState(B=B)], 1, uv.UVLMOptions(dt=0.05))


def test_the_wake_state_space_with_the_image_is_the_nonlinear_uvlm_with_it():
    half = wing((0.0, 2.0), 3, 4, symmetry=XZ)
    fl = uv.FlightCondition(velocity=(V, 0.0, 0.0), density=1.225)
    dt, rows = 1.0 / (3 * V), 12
    out = ss.generalized_force_outputs(half, fl)
    model = ss.linearize(half, fl, dt, rows, out)
    lone = ss.linearize(wing((0.0, 2.0), 3, 4), fl, dt, rows, out)
    w0 = 0.01  # a step in heave rate: the steady limit of a constant incidence w0 / V

    def heave(t):
        B = np.eye(4)
        B[2, 3] = w0 * t
        return [uv.SurfaceState(B=B, V_B=np.array([0.0, 0.0, w0, 0.0, 0.0, 0.0]))]

    n = 80
    nl = uv.simulate_uvlm(half, fl, heave, n, uv.UVLMOptions(dt=dt, max_wake_rows=rows), keep_loads=True)
    b = np.array([ss.normalwash(half, fl, heave(t)) for t in nl.t]) - ss.normalwash(half, fl)
    y_nl = np.array([L.pi for L in nl.loads]) @ out.W.T
    y = ss.simulate_linear(model, b)
    _same(y[3:], y_nl[3:])  # after the nonlinear run's two first-order steps
    assert np.abs(y[-1] - y[-2]).max() < 1e-6 * np.abs(y[-1]).max()  # the steady limit is reached
    Fz = out.names.index("rect.root.Fz")
    assert abs(ss.simulate_linear(lone, b)[-1, Fz]) < 0.85 * abs(y[-1, Fz])  # without the image: less lift
    # and the steady limit is the steady solve with the same truncated wake
    steady = uv.simulate_uvlm(half, fl, lambda t: heave(1.0), 200, uv.UVLMOptions(dt=dt, max_wake_rows=rows))
    assert steady.loads[-1].pi @ out.W[Fz] == pytest.approx(y[-1, Fz], rel=1e-6)


# --------------------------------------------------------------------------------------------
# the model file
# --------------------------------------------------------------------------------------------


WALL = """<?xml version="1.0"?>
<robot name="wall_wing" xmlns:pinflex="https://pinflex.dev/schema/1">
  <link name="wall"/>
  <link name="panel"/>
  <joint name="mount" type="fixed"><parent link="wall"/><child link="panel"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <pinflex:section name="spar" E="70e9" G="26e9" A="1e-3" Iy="1e-7" Iz="1e-6" J="1e-7" rho="2700"/>
  <pinflex:beam name="spar" link="panel" section="spar" elements="4">
    <pinflex:point xyz="0.25 0 0"/>
    <pinflex:point xyz="0.25 2 0"/>
  </pinflex:beam>
  <pinflex:surface name="wing" beam="spar" chordwise="3" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="1"/>
    <pinflex:station y="2" chord="1"/>
  </pinflex:surface>
  <pinflex:flight velocity="10 0 0.5" density="1.2" SYMMETRY/>
</robot>
"""


def test_the_model_file_declares_the_symmetry_plane(tmp_path):
    from pinflex import assembly as asm
    from pinflex import sim

    path = tmp_path / "wall.urdf"
    for attr, plane in (('symmetry="xz"', XZ), ('symmetry="none"', la.SymmetryPlane.NONE), ("", la.SymmetryPlane.NONE)):
        path.write_text(WALL.replace("SYMMETRY", attr))
        assert io.load_model(path).flight.symmetry is plane
    # the coupled run sees the image: the wall-mounted half wing lifts more than the lone one
    tip = {}
    for attr in ('symmetry="xz"', 'symmetry="none"'):
        path.write_text(WALL.replace("SYMMETRY", attr))
        system = asm.build_system(io.load_model(path))
        assert sim.build_model(system, sim.SimulationOptions(dt=0.01)).lattice.symmetric is ("xz" in attr)
        tip[attr] = sim.simulate(system, sim.SimulationOptions(t_end=0.05, dt=0.01)).summary["max_tip_deflection_m"]
    assert tip['symmetry="xz"'] > 1.03 * tip['symmetry="none"'] > 0
    path.write_text(WALL.replace("SYMMETRY", 'symmetry="yz"'))
    with pytest.raises(io.ModelFileError) as exc:
        io.load_model(path)
    text = str(exc.value)
    assert text.startswith(str(path)) and "<pinflex:flight>" in text and "'yz'" in text and "'xz'" in text
