"""pinflex.beam: sections, exact potential derivatives, loads, statics, inertia and modes."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pinflex import beam, lie

ALU = dict(E=70e9, nu=0.33, rho=2700.0)
B_W, H_T = 0.03, 0.006


def alu_section() -> beam.Section:
    A = B_W * H_T
    a, c = B_W / 2, H_T / 2
    J = a * c**3 * (16 / 3 - 3.36 * c / a * (1 - c**4 / (12 * a**4)))
    return beam.Section.from_properties(A=A, Iy=B_W * H_T**3 / 12, Iz=H_T * B_W**3 / 12, J=J, **ALU)


def perturbed(model, rng, scale=0.05):
    return model.reference_poses @ lie.exp(scale * rng.normal(size=(model.n_nodes, 6)))


# ---------------------------------------------------------------- sections


def test_section_from_properties_and_offsets():
    sec = alu_section()
    K, M = sec.stiffness, sec.mass
    E, G = 70e9, 70e9 / (2 * 1.33)
    A = B_W * H_T
    np.testing.assert_allclose(
        np.diag(K)[[0, 1, 2, 4, 5]], [E * A, 5 / 6 * G * A, 5 / 6 * G * A, E * B_W * H_T**3 / 12, E * H_T * B_W**3 / 12]
    )
    np.testing.assert_allclose(M[:3, :3], 2700 * A * np.eye(3))
    # an elastic-centre offset c couples axial strain and bending: K = T^T K_c T, T = [[I, -c^], [0, I]]
    off = beam.Section.from_properties(E=1.0, G=1.0, A=2.0, Iy=3.0, Iz=4.0, J=5.0, elastic_centre=(0.1, 0.2), rho=1.0)
    strain = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # unit curvature about y at the reference axis
    # axial strain at the centre (0, 0.1, 0.2): gamma_x - (c x k)_x = -(c_y k_z - c_z k_y) = 0.2
    assert np.isclose((K_axial := off.stiffness @ strain)[0], 1.0 * 2.0 * 0.2)
    assert K_axial[4] > 3.0  # parallel-axis stiffening
    # mass centre offset gives the parallel-axis theorem
    np.testing.assert_allclose(off.mass[3:, 3:][0, 0], 7.0 + 2.0 * (0.1**2 + 0.2**2))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(E=-1.0, nu=0.3, A=1, Iy=1, Iz=1, J=1), "E must be positive"),
        (dict(E=1.0, A=1, Iy=1, Iz=1, J=1), "G or the Poisson ratio"),
        (dict(E=1.0, nu=0.3, A=0.0, Iy=1, Iz=1, J=1), "A must be positive"),
    ],
)
def test_bad_section_data_is_a_clear_error(kwargs, match):
    with pytest.raises(beam.BeamInputError, match=match):
        beam.Section.from_properties(**kwargs)


def test_singular_or_negative_section_matrices_are_rejected():
    with pytest.raises(beam.BeamInputError, match="positive definite"):
        beam.Section(np.diag([1.0, 1.0, 1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(beam.BeamInputError, match="positive definite"):
        beam.Section(np.diag([1.0, 1.0, 1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(beam.BeamInputError, match="symmetric"):
        K = np.eye(6)
        K[0, 1] = 0.5
        beam.Section(K)


def test_bad_geometry_names_component_and_element():
    sec = alu_section()
    with pytest.raises(beam.BeamInputError, match="'wing'.*element 1 has non-positive length"):
        beam.beam_from_poses("wing", lie.exp(np.zeros((3, 6))), sec, s=np.array([0.0, 1.0, 1.0]))
    with pytest.raises(beam.BeamInputError, match="length must be positive"):
        beam.straight_beam("w", 0.0, 4, sec)


# ---------------------------------------------------------------- potential and its derivatives


@pytest.fixture(params=["straight", "arc", "twisted"])
def model(request):
    sec = alu_section()
    if request.param == "straight":
        return beam.straight_beam("s", 1.0, 4, sec)
    if request.param == "arc":
        return beam.arc_beam("a", 0.8, 1.2, 4, sec)
    return beam.straight_beam("t", 1.0, 4, sec, twist=1.0)


def _energy_of_increments(model, poses):
    return lambda D: beam.strain_energy(model, poses @ lie.exp(D.reshape(model.n_nodes, 6)))


def test_internal_force_is_the_gradient_on_the_group(model, rng):
    P = perturbed(model, rng)
    U = _energy_of_increments(model, P)
    n = 6 * model.n_nodes
    eps = 1e-6
    fd = np.array([(U(eps * e) - U(-eps * e)) / (2 * eps) for e in np.eye(n)])
    f = beam.internal_force(model, P).reshape(-1)
    np.testing.assert_allclose(f, fd, atol=1e-7 * np.abs(f).max())


def test_tangent_stiffness_is_the_hessian_on_the_group(model, rng):
    P = perturbed(model, rng)
    n = 6 * model.n_nodes
    f = lambda D: beam.internal_force(model, P @ lie.exp(D.reshape(model.n_nodes, 6))).reshape(-1)  # noqa: E731
    # d/dDelta of the gradient of U(G Exp(Delta)) at 0: central differences of
    # g(Delta) = dexp_{-Delta}^T f(G Exp(Delta)), the gradient in the fixed increment chart
    eps = 1e-6
    H_fd = np.zeros((n, n))
    for j, e in enumerate(np.eye(n)):
        gp = np.einsum("kji,kj->ki", lie.dexp(-(eps * e).reshape(-1, 6)), f(eps * e).reshape(-1, 6)).reshape(-1)
        gm = np.einsum("kji,kj->ki", lie.dexp(-(-eps * e).reshape(-1, 6)), f(-eps * e).reshape(-1, 6)).reshape(-1)
        H_fd[:, j] = (gp - gm) / (2 * eps)
    H = beam.tangent_stiffness(model, P).toarray()
    scale = np.abs(H).max()
    np.testing.assert_allclose(H, H_fd, atol=1e-6 * scale)
    np.testing.assert_allclose(H, H.T, atol=1e-9 * scale)
    # the geometric part matters: dropping it fails at a stressed configuration
    d = beam._relative_logs(model, P)
    Ja, Jb, g = beam.element_forces(model, d)
    assert np.abs(beam._assemble(beam.geometric_blocks(d, g), model.n_nodes).toarray()).max() > 1e-4 * scale


def test_strain_energy_is_root_invariant(model, rng):
    # eq:local_potential_result: G = B Gbar leaves U unchanged for any root pose B
    P = perturbed(model, rng)
    U = beam.strain_energy(model, P)
    for _ in range(3):
        B = lie.exp(rng.normal(size=6))
        assert beam.strain_energy(model, B @ P) == pytest.approx(U, rel=1e-11)
        np.testing.assert_allclose(beam.internal_force(model, B @ P), beam.internal_force(model, P), atol=1e-9 * U)
    assert beam.strain_energy(model, model.reference_poses) == 0.0
    # a rigid motion of the whole component carries no energy
    assert beam.strain_energy(model, lie.exp(rng.normal(size=6)) @ model.reference_poses) < 1e-20


# ---------------------------------------------------------------- loads


@pytest.mark.parametrize("follower", [False, True])
def test_load_stiffness_is_minus_the_derivative_of_the_load_vector(rng, follower):
    m = beam.arc_beam("a", 1.0, 0.7, 3, alu_section())
    P = perturbed(m, rng, 0.2)
    loads = [
        beam.NodalLoad(3, force=(1.0, -2.0, 0.5), moment=(0.3, 0.1, -0.4), follower=follower),
        beam.NodalLoad(1, force=(0, 0, 2.0), follower=follower),
    ]
    n = 6 * m.n_nodes

    def Q(D):
        q = beam.load_vector(m, P @ lie.exp(D.reshape(-1, 6)), loads)
        return np.einsum("kji,kj->ki", lie.dexp(-D.reshape(-1, 6)), q).reshape(-1)

    eps = 1e-6
    fd = np.stack([(Q(eps * e) - Q(-eps * e)) / (2 * eps) for e in np.eye(n)], axis=1)
    np.testing.assert_allclose(beam.load_stiffness(m, P, loads).toarray(), -fd, atol=1e-8)


def test_dead_force_stiffness_is_the_hessian_of_its_potential(rng):
    m = beam.straight_beam("s", 1.0, 2, alu_section())
    P = perturbed(m, rng, 0.3)
    F = np.array([0.4, -1.0, 2.0])
    load = [beam.NodalLoad(2, force=tuple(F))]
    V = lambda D: -F @ (P[2] @ lie.exp(D))[:3, 3]  # noqa: E731
    eps = 1e-4
    H = np.zeros((6, 6))
    for i, ei in enumerate(np.eye(6) * eps):
        for j, ej in enumerate(np.eye(6) * eps):
            H[i, j] = (V(ei + ej) - V(ei - ej) - V(-ei + ej) + V(-ei - ej)) / (4 * eps**2)
    np.testing.assert_allclose(beam.load_stiffness(m, P, load).toarray()[12:, 12:], H, atol=1e-7)


def test_load_at_a_missing_node_is_a_clear_error():
    m = beam.straight_beam("wing", 1.0, 2, alu_section())
    with pytest.raises(beam.BeamInputError, match="'wing': load at node 5"):
        beam.load_vector(m, m.reference_poses, [beam.NodalLoad(5, force=(1, 0, 0))])


# ---------------------------------------------------------------- statics against closed forms


def elastica_tip(k: float) -> tuple[float, float]:
    """Inextensible elastica, dead tip load normal to the undeformed axis: (w/L, u/L) by shooting."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    def shoot(c):
        sol = solve_ivp(
            lambda s, y: [y[1], -k * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])],
            (0, 1),
            [0, c, 0, 0],
            rtol=1e-12,
            atol=1e-13,
        )
        return sol

    c = brentq(lambda c: shoot(c).y[1, -1], 0.0, k, xtol=1e-14)
    y = shoot(c).y[:, -1]
    return y[3], 1.0 - y[2]


def test_small_load_matches_linear_timoshenko_cantilever():
    sec = alu_section()
    m = beam.straight_beam("c", 1.0, 8, sec)
    P = 0.05
    r = beam.solve_static(m, [beam.NodalLoad(8, force=(0.0, 0.0, P))])
    EI, kGA = sec.stiffness[4, 4], sec.stiffness[2, 2]
    # linear limit of the constant-strain element = the one-point Timoshenko element, whose tip
    # deflection under a tip load is known in closed form: PL^3/3EI + PL/kGA - PL^3/(12 EI n^2)
    w_lin = P / (3 * EI) + P / kGA - P / (12 * EI * 8**2)
    assert r.poses[-1, 2, 3] == pytest.approx(w_lin, rel=1e-5)  # geometric nonlinearity ~ (w/L)^2 ~ 1e-7


@pytest.mark.parametrize("k", [1.0, 5.0])
def test_large_deflection_elastica(k):
    w_ref, u_ref = elastica_tip(k)
    m = beam.straight_beam("c", 1.0, 32, beam.Section(np.diag([1e7, 1e7, 1e7, 1.0, 1.0, 1.0])))
    r = beam.solve_static(m, [beam.NodalLoad(32, force=(0.0, k, 0.0))], beam.StaticOptions(initial_steps=4))
    tip = r.poses[-1, :3, 3]
    assert abs(tip[1] - w_ref) / w_ref < 5e-4
    assert abs((1 - tip[0]) - u_ref) / u_ref < 5e-4


def test_end_moment_rolls_the_cantilever_into_a_circle():
    m = beam.straight_beam("c", 1.0, 8, beam.Section(np.diag([1e7, 1e7, 1e7, 1.0, 1.0, 1.0])))
    r = beam.solve_static(m, [beam.NodalLoad(8, moment=(0.0, 0.0, 2 * np.pi))], beam.StaticOptions(initial_steps=8))
    assert np.linalg.norm(r.poses[-1, :3, 3]) < 1e-9
    np.testing.assert_allclose(r.poses[-1, :3, :3], np.eye(3), atol=1e-9)


def test_non_convergence_reports_the_load_level():
    m = beam.straight_beam("c", 1.0, 4, beam.Section(np.diag([1e7, 1e7, 1e7, 1.0, 1.0, 1.0])))
    opts = beam.StaticOptions(max_iterations=1, min_step=0.2)
    with pytest.raises(beam.StaticConvergenceError, match="did not converge beyond load factor") as exc:
        beam.solve_static(m, [beam.NodalLoad(4, force=(0.0, 50.0, 0.0))], opts)
    assert 0.0 <= exc.value.result.load_factor < 1.0


# ---------------------------------------------------------------- inertia and modes


def test_section_twist_map_against_finite_differences(rng):
    m = beam.arc_beam("a", 1.0, 0.8, 2, alu_section())
    P = perturbed(m, rng, 0.1)
    V = rng.normal(size=(m.n_nodes, 6))
    lam = np.array([0.0, 0.3, 1.0])
    d = beam._relative_logs(m, P)
    Y = beam.section_twist_map(d, lam)
    eps = 1e-6
    for e in range(2):
        for q, l in enumerate(lam):
            pose = lambda t: (
                P[e]
                @ lie.exp(t * V[e])
                @ lie.exp(l * lie.log(lie.inverse(P[e] @ lie.exp(t * V[e])) @ P[e + 1] @ lie.exp(t * V[e + 1])))
            )  # noqa: E731
            G0 = pose(0.0)
            xi_fd = (lie.log(lie.inverse(G0) @ pose(eps)) - lie.log(lie.inverse(G0) @ pose(-eps))) / (2 * eps)
            np.testing.assert_allclose(Y[e, q] @ np.r_[V[e], V[e + 1]], xi_fd, atol=1e-8)


def test_rigid_limit_mass_equals_pinocchio_inertia():
    L = 1.0
    sec = alu_section()
    m = beam.straight_beam("c", L, 15, sec)
    rho, A = 2700.0, B_W * H_T
    mass = rho * A * L
    I_com = np.diag(
        [rho * L * (sec.mass[4, 4] + sec.mass[5, 5]) / rho, mass * (L**2 + H_T**2) / 12, mass * (L**2 + B_W**2) / 12]
    )
    ref = pin.Inertia(mass, np.array([L / 2, 0.0, 0.0]), I_com).matrix()
    np.testing.assert_allclose(beam.rigid_body_mass(m), ref, atol=1e-12 * np.abs(ref).max())
    # and for a curved, perturbed component: the rigid mass is that of the deformed shape
    arc = beam.arc_beam("a", 0.5, 1.0, 6, sec)
    M_arc = beam.rigid_body_mass(arc)
    assert M_arc[0, 0] == pytest.approx(rho * A * 0.5, rel=1e-12)
    np.testing.assert_allclose(M_arc, M_arc.T, atol=1e-14)


def test_table1_frequencies_match_the_paper_and_euler_bernoulli():
    sec = alu_section()
    f15 = beam.linear_modes(beam.straight_beam("c", 1.0, 15, sec), n_modes=8)
    thickness = [f for f, s in zip(f15.frequencies_hz, f15.shapes) if np.abs(s[:, 2]).max() > np.abs(s[:, 1]).max()]
    np.testing.assert_allclose(thickness[:3], [4.939, 31.108, 87.813], atol=1.5e-3)  # paper, 15 elements
    # Euler-Bernoulli: f_i = (beta_i L)^2 / (2 pi L^2) sqrt(EI / (rho A))
    EI, rhoA = sec.stiffness[4, 4], sec.mass[0, 0]
    beta = np.array([1.8751040687, 4.6940911330, 7.8547574382])
    f_eb = beta**2 / (2 * np.pi) * np.sqrt(EI / rhoA)
    f60 = beam.linear_modes(beam.straight_beam("c", 1.0, 60, sec), n_modes=8)
    thick60 = [f for f, s in zip(f60.frequencies_hz, f60.shapes) if np.abs(s[:, 2]).max() > np.abs(s[:, 1]).max()]
    np.testing.assert_allclose(thick60[:3], f_eb, rtol=2e-3)


# ---------------------------------------------------------------- dynamics


@pytest.fixture(scope="module")
def released_cantilever():
    """A 6-element aluminium cantilever released from a static tip deflection of 0.2 L."""
    sec = alu_section()
    m = beam.straight_beam("c", 1.0, 6, sec)
    F = 0.2 * 3 * sec.stiffness[4, 4]
    static = beam.solve_static(m, [beam.NodalLoad(6, force=(0.0, 0.0, F))], beam.StaticOptions(initial_steps=2))
    return m, static.poses


def test_free_vibration_conserves_energy(released_cantilever):
    m, P0 = released_cantilever
    res = beam.simulate_dynamics(m, lambda t: [], beam.DynamicOptions(dt=2e-3, t_end=0.2), initial_poses=P0)
    E = res.kinetic + res.strain
    assert res.kinetic[0] == 0.0 and res.kinetic.max() > 0.5 * E[0]  # the energy does change hands
    assert np.abs(E - E[0]).max() < 1e-8 * E[0]


def first_thickness_mode(m):
    modes = beam.linear_modes(m, n_modes=4)
    k = next(i for i, s in enumerate(modes.shapes) if np.abs(s[:, 2]).max() > np.abs(s[:, 1]).max())
    return modes.frequencies_hz[k], modes.shapes[k] / modes.shapes[k][-1, 2]


def test_time_integration_is_second_order():
    # a finite-amplitude first-mode vibration: every excited mode is resolved by the steps
    m = beam.straight_beam("c", 1.0, 6, alu_section())
    f1, shape = first_thickness_mode(m)
    P0 = m.reference_poses @ lie.exp(2e-3 * shape)
    tips = []
    for n in (100, 200, 400):
        dt = 1.0 / (f1 * n)
        # at 0.3 periods (not an extremum, where the phase error would enter quadratically)
        res = beam.simulate_dynamics(m, lambda t: [], beam.DynamicOptions(dt=dt, t_end=0.3 / f1), initial_poses=P0)
        tips.append(res.poses[-1, -1, 2, 3])
    e1, e2 = abs(tips[0] - tips[1]), abs(tips[1] - tips[2])
    assert 3.9 < e1 / e2 < 4.1  # successive differences fall by 4: order 2


def test_small_amplitude_period_matches_the_first_mode():
    sec = alu_section()
    m = beam.straight_beam("c", 1.0, 6, sec)
    f1, shape = first_thickness_mode(m)
    P0 = m.reference_poses @ lie.exp(1e-4 * shape)  # tip deflection 1e-4 m
    T1 = 1.0 / f1
    res = beam.simulate_dynamics(m, lambda t: [], beam.DynamicOptions(dt=T1 / 200, t_end=1.05 * T1), initial_poses=P0)
    w = res.poses[:, -1, 2, 3]
    # the first maximum after a full period: a quadratic fit around it gives the period
    i = int(np.argmax(w[150:])) + 150
    a, b, _ = np.polyfit(res.t[i - 2 : i + 3], w[i - 2 : i + 3], 2)
    period = -b / (2 * a)
    assert period == pytest.approx(T1, rel=2e-4)  # (omega dt)^2 / 24 ~ 4e-5 of phase error


def test_forced_response_work_balance(released_cantilever):
    m, _ = released_cantilever
    F = lambda t: [beam.NodalLoad(6, force=(0.0, 0.0, 2.0 * np.sin(30.0 * t)))]  # noqa: E731
    res = beam.simulate_dynamics(m, F, beam.DynamicOptions(dt=2e-3, t_end=0.1))
    E = res.kinetic + res.strain
    np.testing.assert_allclose(E - E[0], res.external_work, atol=1e-9 * np.abs(res.external_work).max())


def test_divergence_stops_with_the_states_so_far(released_cantilever):
    m, P0 = released_cantilever
    with pytest.raises(beam.DynamicsDivergenceError, match="did not converge") as exc:
        beam.simulate_dynamics(
            m, lambda t: [], beam.DynamicOptions(dt=2e-3, t_end=0.02, max_iterations=1), initial_poses=P0
        )
    assert len(exc.value.result.t) >= 1 and exc.value.result.poses.shape[1:] == (7, 4, 4)


# ---------------------------------------------------------------- loads inside elements


def _point_potential(m, P, s, force, offset):
    """-f . X of a dead force at material point (s, offset), with X from the exact interpolation."""
    e = int(np.clip(np.searchsorted(m.s, s, side="right") - 1, 0, m.n_elements - 1))
    lam = (s - m.s[e]) / m.lengths[e]

    def V(D):
        Q = P @ lie.exp(D.reshape(-1, 6))
        d = lie.log(lie.inverse(Q[e]) @ Q[e + 1])
        return -force @ lie.act_point(Q[e] @ lie.exp(lam * d), np.asarray(offset))

    return V


def test_section_load_is_the_virtual_work_of_the_point_force(rng):
    m = beam.arc_beam("a", 1.0, 0.9, 3, alu_section())
    P = perturbed(m, rng, 0.1)
    f, off, s = np.array([0.3, -1.0, 2.0]), (0.0, 0.01, -0.02), 0.47
    load = [beam.SectionLoad(s, force=tuple(f), offset=off)]
    V = _point_potential(m, P, s, f, off)
    eps = 1e-6
    grad = np.array([(V(eps * e) - V(-eps * e)) / (2 * eps) for e in np.eye(6 * m.n_nodes)])
    np.testing.assert_allclose(beam.load_vector(m, P, load).reshape(-1), -grad, atol=1e-8)
    # at a node the section load equals the nodal load
    at_node = [beam.SectionLoad(float(m.s[2]), force=tuple(f))]
    np.testing.assert_allclose(
        beam.load_vector(m, P, at_node), beam.load_vector(m, P, [beam.NodalLoad(2, force=tuple(f))]), atol=1e-12
    )


def test_uniform_load_and_gravity_against_closed_form():
    sec = alu_section()
    n = 32
    m = beam.straight_beam("c", 1.0, n, sec)
    q = -0.02  # N/m along z: linear regime
    r = beam.solve_static(m, [beam.DistributedLoad(force_density=(0.0, 0.0, q))])
    EI, kGA = sec.stiffness[4, 4], sec.stiffness[2, 2]
    w = q / (8 * EI) + q / (2 * kGA)  # Timoshenko cantilever, uniform load
    assert r.poses[-1, 2, 3] == pytest.approx(w, rel=2e-3)  # O(h^2) of the constant-strain mesh
    g = q / sec.mass[0, 0]
    rg = beam.solve_static(m, [beam.Gravity(acceleration=(0.0, 0.0, g))])
    np.testing.assert_allclose(rg.poses, r.poses, atol=1e-12)
    # total generalized force of gravity on a free body is the weight
    Q = beam.load_vector(m, m.reference_poses, [beam.Gravity()])
    total = sum(lie.Ad(lie.inverse(P)).T @ Qk for P, Qk in zip(m.reference_poses, Q))
    np.testing.assert_allclose(total[:3], [0.0, 0.0, -9.81 * sec.mass[0, 0]], rtol=1e-12)


def test_load_outside_the_beam_is_a_clear_error():
    m = beam.straight_beam("wing", 1.0, 2, alu_section())
    with pytest.raises(beam.BeamInputError, match="'wing': load at s = 1.5"):
        beam.load_vector(m, m.reference_poses, [beam.SectionLoad(1.5, force=(1, 0, 0))])
    with pytest.raises(beam.BeamInputError, match="not inside the beam"):
        beam.load_vector(m, m.reference_poses, [beam.DistributedLoad(s_start=0.5, s_end=2.0)])


def test_nodal_coordinates_round_trip_and_element_relative_logs(rng):
    m = beam.arc_beam("a", 1.0, 0.9, 3, alu_section())
    q = 0.1 * rng.normal(size=(m.n_nodes, 6))
    P = beam.poses_from_coordinates(m, q)
    np.testing.assert_allclose(beam.nodal_coordinates(m, P), q, atol=1e-14)
    # the element relative logs of the beam are eq:d_exact of the element module
    from pinflex import element as el

    d = beam._relative_logs(m, P)
    np.testing.assert_allclose(d, el.relative_log(m.d0, q[:-1], q[1:]), atol=1e-13)


def test_section_twist_map_is_Y_sigma_anchored_at_the_current_state(rng):
    from pinflex import element as el

    d = np.array([[0.2, 0.01, -0.02, 0.3, -0.4, 0.2], [0.25, 0.0, 0.0, 0.0, 0.0, 0.5]])
    lam = np.array([0.0, 0.3, 0.8, 1.0])
    Y = beam.section_twist_map(d, lam)
    for e in range(2):
        for q, l in enumerate(lam):
            _, Y_sigma = el.section_coordinate_jacobian(d[e], np.zeros(6), np.zeros(6), l)
            np.testing.assert_allclose(Y[e, q], Y_sigma, atol=1e-14)


def test_the_strain_kernel_equals_the_array_form_of_the_element_forces():
    # the one compiled strain-energy kernel (beam.element_forces_into) against the array formulas
    # g = K (d - d0) / L, f_a = -dexp_inv(d)^T g, f_b = dexp_inv(-d)^T g, U = 1/2 sum (d - d0) . g
    model = beam.arc_beam("a", 0.8, 1.2, 12, alu_section())
    rng = np.random.default_rng(3)
    x = np.vstack([np.zeros(6), 0.05 * rng.standard_normal((model.n_nodes - 1, 6))])
    P = beam.poses_from_coordinates(model, x)
    d = lie.log(lie.inverse(P[:-1]) @ P[1:])
    g = np.einsum("eij,ej->ei", model.stiffness, d - model.d0) / model.lengths[:, None]
    ref = np.zeros((model.n_nodes, 6))
    ref[:-1] -= np.einsum("eji,ej->ei", lie.dexp_inv(d), g)
    ref[1:] += np.einsum("eji,ej->ei", lie.dexp_inv(-d), g)
    f = beam.internal_force(model, P)
    np.testing.assert_allclose(f, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.abs(ref).max() > 1.0  # a real deformation
    U = 0.5 * float(np.sum((d - model.d0) * g))
    assert beam.strain_energy(model, P) == pytest.approx(U, rel=1e-13)
    # the simulator's batch in nodal coordinates: the same forces pulled back by dexp_{-x}^T
    batch = beam.strain_batch([model], ["a"])
    grad, energy = beam.strain_gradient(batch, [x[1:]])
    pulled = np.einsum("kji,kj->ki", lie.dexp(-x), f)[1:].reshape(-1)
    np.testing.assert_allclose(grad, pulled, rtol=0, atol=1e-12 * np.abs(pulled).max())
    assert energy == pytest.approx(U, rel=1e-13)
