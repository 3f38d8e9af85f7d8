"""pinflex.assembly: components on the Pinocchio tree and the cotangent pullback of loads (issue 8, part 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pinflex import assembly as asm
from pinflex import beam as bm
from pinflex import io, lie

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def free_wing():
    return asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))


def _state(system, seed):
    rng = np.random.default_rng(seed)
    q = pin.randomConfiguration(system.model, -np.ones(system.model.nq), np.ones(system.model.nq))
    if system.model.nq > system.model.nv:  # a free-flying root: a random position too
        q[:3] = rng.standard_normal(3)
    return q, rng.standard_normal(system.model.nv), rng.standard_normal((len(system.components), 6))


def test_components_are_mounted_on_their_links(free_wing):
    assert [c.name for c in free_wing.components] == ["spar1", "spar2", "spar3"]
    names = [free_wing.model.names[c.joint] for c in free_wing.components]
    assert names == ["root_joint", "fold1", "fold2"]


def test_root_twists_are_the_frame_jacobian_and_the_derivative_of_the_root_poses(free_wing):
    data = free_wing.data()
    q, v, _ = _state(free_wing, 0)
    J = asm.root_jacobians(free_wing, data, q)
    V = asm.root_twists(free_wing, data, q, v)
    np.testing.assert_allclose(V, np.einsum("kij,j->ki", J, v), atol=1e-12)
    h = 1e-6
    Bp = asm.root_poses(free_wing, data, pin.integrate(free_wing.model, q, h * v))
    Bm = asm.root_poses(free_wing, data, pin.integrate(free_wing.model, q, -h * v))
    B0 = asm.root_poses(free_wing, data, q)
    fd = (lie.log(lie.inverse(B0) @ Bp) - lie.log(lie.inverse(B0) @ Bm)) / (2 * h)
    np.testing.assert_allclose(V, fd, rtol=1e-7, atol=1e-8)


def test_pullback_equals_rnea_with_external_forces(free_wing):
    data = free_wing.data()
    q, _, w = _state(free_wing, 1)
    Q = asm.pullback_root_wrenches(free_wing, data, q, w)
    zero = np.zeros(free_wing.model.nv)
    fext = asm.external_forces(free_wing, data, q, w)
    tau = pin.rnea(free_wing.model, data, q, zero, zero, fext) - pin.rnea(free_wing.model, data, q, zero, zero)
    np.testing.assert_allclose(-tau, Q, rtol=1e-12, atol=1e-12 * np.abs(Q).max())


def test_three_segment_wrench_recursion(free_wing):
    data = free_wing.data()
    q, _, w = _state(free_wing, 2)
    model = free_wing.model
    Q = asm.joint_forces(free_wing, data, q, w)
    np.testing.assert_allclose(Q, asm.pullback_root_wrenches(free_wing, data, q, w), rtol=1e-12, atol=1e-12)
    i1, i2 = (model.joints[model.getJointId(n)].idx_v for n in ("fold1", "fold2"))
    only2 = np.zeros_like(w)
    only2[1] = w[1]
    Q2 = asm.joint_forces(free_wing, data, q, only2)
    assert Q2[i2] == 0.0 and abs(Q2[i1]) > 1e-3  # the distal joint carries only its own subtree
    only3 = np.zeros_like(w)
    only3[2] = w[2]
    Q3 = asm.joint_forces(free_wing, data, q, only3)
    assert abs(Q3[i1]) > 1e-3 and abs(Q3[i2]) > 1e-3  # the proximal joint carries the whole subtree
    W = asm.subtree_wrenches(free_wing, data, q, w)
    # the proximal subtree wrench is the sum of segments 2 and 3 moved to fold1's frame
    W_alt = (
        asm.subtree_wrenches(free_wing, data, q, only2)[model.getJointId("fold1")]
        + asm.subtree_wrenches(free_wing, data, q, only3)[model.getJointId("fold1")]
    )
    np.testing.assert_allclose(W[model.getJointId("fold1")], W_alt, atol=1e-12)


def test_internal_port_powers_cancel(free_wing):
    data = free_wing.data()
    q, v, w = _state(free_wing, 3)
    model = free_wing.model
    Q = asm.joint_forces(free_wing, data, q, w)
    child, parent = asm.port_powers(free_wing, data, q, v, w)
    for name in ("fold1", "fold2"):
        j = model.getJointId(name)
        i = model.joints[j].idx_v
        assert child[j] + parent[j] == pytest.approx(Q[i] * v[i], rel=1e-10, abs=1e-12)
    locked = v.copy()
    for name in ("fold1", "fold2"):
        locked[model.joints[model.getJointId(name)].idx_v] = 0.0
    child, parent = asm.port_powers(free_wing, data, q, locked, w)
    for name in ("fold1", "fold2"):
        j = model.getJointId(name)
        assert abs(child[j] + parent[j]) < 1e-12 * max(abs(child[j]), 1e-300)  # a locked joint passes power through


def test_bad_states_are_clear_errors(free_wing):
    data = free_wing.data()
    with pytest.raises(asm.AssemblyError, match="configuration must be 23 finite numbers"):
        asm.root_poses(free_wing, data, np.zeros(3))
    with pytest.raises(asm.AssemblyError, match="one finite wrench"):
        asm.pullback_root_wrenches(free_wing, data, pin.neutral(free_wing.model), np.zeros((2, 6)))


def _with_component_inertias(system, tree=None):
    """The same tree with each component replaced by its rigid inertia on its link (independent: beam.rigid_body_mass)."""
    m = pin.Model(system.model if tree is None else tree)
    m.gravity = pin.Motion.Zero()
    for c in system.components:
        if tree is not None:  # the file's tree: the link's frame there
            fid = m.getFrameId(c.link, pin.FrameType.BODY)
            c = asm.Component(c.name, c.link, fid, int(m.frames[fid].parentJoint))
        R = bm.rigid_body_mass(system.spec.beams[c.name].model)
        mass = R[0, 0]
        C = R[3:, :3] / mass
        lever = np.array([C[2, 1], C[0, 2], C[1, 0]])
        I = pin.Inertia(mass, lever, R[3:, 3:] + mass * (np.outer(lever, lever) - lever @ lever * np.eye(3)))
        np.testing.assert_allclose(I.matrix(), R, atol=1e-12 * np.abs(R).max())
        m.inertias[c.joint] = m.inertias[c.joint] + m.frames[c.frame].placement.act(I)
    return m


@pytest.mark.parametrize("model_file", ["folding_wing_free", "folding_wing"])
def test_rigid_limit_equals_pinocchio_crba_and_rnea(model_file):
    system = asm.build_system(io.load_model(MODELS / f"{model_file}.urdf"))
    data = system.data()
    q, v, _ = _state(system, 4)
    zeros = [np.zeros(n) for n in asm.elastic_sizes(system)]
    rigid = _with_component_inertias(system)
    rdata = rigid.createData()
    nv = system.model.nv
    M = asm.system_mass_matrix(system, data, q, zeros)
    Mc = pin.crba(rigid, rdata, q)
    Mc = np.triu(Mc) + np.triu(Mc, 1).T
    np.testing.assert_allclose(M[:nv, :nv], Mc, rtol=0, atol=1e-10 * np.abs(Mc).max())
    b = asm.system_bias_forces(system, data, q, v, zeros, zeros)
    bc = pin.rnea(rigid, rdata, q, v, np.zeros(nv))
    np.testing.assert_allclose(b[:nv], bc, rtol=0, atol=1e-10 * np.abs(bc).max())
    # in the file's coordinates (q_tree, x): at zero deformation the ports are at rest in their
    # reference, and the tree block is the file's tree with rigid components
    tree = system.tree
    qt, vt, _ = _state(asm.System(system.spec, tree, ()), 4)
    q_e, v_e, T, tdot = asm.extended_state(system, qt, vt, zeros, zeros)
    nx = sum(asm.elastic_sizes(system))
    Tf = np.zeros((nv + nx, tree.nv + nx))
    Tf[:nv], Tf[nv:, tree.nv :] = T, np.eye(nx)
    Mz = Tf.T @ asm.system_mass_matrix(system, data, q_e, zeros) @ Tf
    rigid_tree = _with_component_inertias(system, tree)
    tdata = rigid_tree.createData()
    Mt = pin.crba(rigid_tree, tdata, qt)
    Mt = np.triu(Mt) + np.triu(Mt, 1).T
    np.testing.assert_allclose(Mz[: tree.nv, : tree.nv], Mt, rtol=0, atol=1e-10 * np.abs(Mt).max())
    bz = Tf.T @ asm.system_bias_forces(system, data, q_e, v_e, zeros, zeros)
    bt = pin.rnea(rigid_tree, tdata, qt, vt, np.zeros(tree.nv))
    np.testing.assert_allclose(bz[: tree.nv], bt, rtol=0, atol=1e-10 * np.abs(bt).max())
    assert np.all(np.linalg.eigvalsh(Mz) > 0)


def test_inertial_forces_satisfy_the_power_identity_in_deformed_motion(free_wing):
    # T = 1/2 z_dot^T M(z) z_dot: along z(t) with z_ddot = 0, dT/dt = z_dot . b(z, z_dot)
    data = free_wing.data()
    q, v, _ = _state(free_wing, 5)
    rng = np.random.default_rng(5)
    sizes = asm.elastic_sizes(free_wing)
    xs = [0.02 * rng.standard_normal(n) for n in sizes]
    xd = [rng.standard_normal(n) for n in sizes]
    b = asm.system_bias_forces(free_wing, data, q, v, xs, xd)
    h = 1e-6

    def T(t):
        return asm.kinetic_energy(
            free_wing, data, pin.integrate(free_wing.model, q, t * v), v, [x + t * y for x, y in zip(xs, xd)], xd
        )

    dT = (T(h) - T(-h)) / (2 * h)
    assert abs(dT - np.concatenate([v] + xd) @ b) < 1e-7 * abs(dT)
    # one component at rest in its deformed state (its sections skip the difference of Y in the batch)
    xd[0] = np.zeros_like(xd[0])
    b = asm.system_bias_forces(free_wing, data, q, v, xs, xd)
    dT = (T(h) - T(-h)) / (2 * h)
    assert abs(dT - np.concatenate([v] + xd) @ b) < 1e-7 * abs(dT)
    # the batched mass matrix holds each beam's own blocks (component_inertia, beam by beam)
    M = asm.system_mass_matrix(free_wing, data, q, xs)
    nv, off = free_wing.model.nv, free_wing.model.nv
    J = asm.root_jacobians(free_wing, data, q)
    for k, c in enumerate(free_wing.components):
        beam = free_wing.spec.beams[c.name].model
        xk = np.concatenate([np.zeros((1, 6)), xs[k].reshape(-1, 6)])
        _, M_Bx, M_xx = asm.component_inertia(beam, xk)
        n = sizes[k]
        np.testing.assert_allclose(M[off : off + n, off : off + n], M_xx[6:, 6:], atol=1e-13 * np.abs(M_xx).max())
        np.testing.assert_allclose(M[:nv, off : off + n], J[k].T @ M_Bx[:, 6:], atol=1e-13 * np.abs(M_Bx).max())
        off += n
    # and the component blocks are the beam's own mass in nodal coordinates
    from scipy.linalg import block_diag

    from pinflex import beam as bm

    beam = free_wing.spec.beams["spar2"].model
    x = np.concatenate([np.zeros((1, 6)), xs[1].reshape(-1, 6)])
    _, _, M_xx = asm.component_inertia(beam, x)
    Jr = block_diag(*lie.dexp(-x))
    Mx = Jr.T @ bm.mass_matrix(beam, bm.poses_from_coordinates(beam, x)).toarray() @ Jr
    np.testing.assert_allclose(M_xx, Mx, atol=1e-12 * np.abs(Mx).max())


def test_gravity_forces_equal_the_beam_loads():
    from pinflex import beam as bm

    spec = io.load_model(MODELS / "cantilever.urdf")
    system = asm.build_system(spec)  # a tree without joints: only the component's coordinates
    data = system.data()
    beam = spec.beams["strip"].model
    rng = np.random.default_rng(6)
    x = np.concatenate([np.zeros((1, 6)), 0.05 * rng.standard_normal((beam.n_nodes - 1, 6))])
    G = asm.gravity_forces(system, data, np.zeros(0), [x[1:].reshape(-1)], (0.0, 0.0, -9.81))
    L = bm.load_vector(beam, bm.poses_from_coordinates(beam, x), [bm.Gravity((0.0, 0.0, -9.81))])
    Lx = np.einsum("kji,kj->ki", lie.dexp(-x), L)[1:].reshape(-1)  # right increments to coordinates
    np.testing.assert_allclose(G, Lx, atol=1e-13 * np.abs(Lx).max())
    free = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    q, _, _ = _state(free, 7)
    zeros = [np.zeros(n) for n in asm.elastic_sizes(free)]
    Gf = asm.gravity_forces(free, free.data(), q, zeros, (0.0, 0.0, -9.81))
    total = sum(bm.rigid_body_mass(free.spec.beams[c.name].model)[0, 0] for c in free.components) + 4.0
    R = pin.XYZQUATToSE3(q[:7]).rotation  # the free-flyer's generalized force is in the body frame
    weight = 9.81 * total
    np.testing.assert_allclose(R @ Gf[:3], [0.0, 0.0, -weight], atol=1e-12 * weight)  # the whole weight on the root


def test_serial_chain_segments_hang_from_the_deformed_tips():
    # folding wing: fold1 is carried by spar1's tip section, fold2 by spar2's (ports of the extended tree)
    system = asm.build_system(io.load_model(MODELS / "folding_wing_level.urdf"))
    assert [system.model.names[p.joint] for p in system.ports] == ["port_spar1", "port_spar2"]
    data = system.data()
    rng = np.random.default_rng(11)
    sizes = asm.elastic_sizes(system)
    xs = [0.05 * rng.standard_normal(n).reshape(-1, 6) for n in sizes]
    q = np.array([0.4, -0.7])
    q_e, _, _, _ = asm.extended_state(system, q, np.zeros(2), xs, [np.zeros_like(x) for x in xs])
    B = asm.root_poses(system, data, q_e)
    # independent: the file's tree places the undeformed roots; a segment's root moves rigidly with the
    # deformed tip of the segment before it, B_{i+1} = B_i G_N(x_i) G_N0^-1 B_i0^-1 B_{i+1,0}
    tree, tdata = system.tree, system.tree.createData()
    pin.framesForwardKinematics(tree, tdata, q)
    B0 = [tdata.oMf[tree.getFrameId(c.link)].homogeneous for c in system.components]
    for i in range(2):
        beam = system.spec.beams[system.components[i].name].model
        tip = bm.poses_from_coordinates(beam, np.vstack([np.zeros(6), xs[i]]))[-1]
        rel = np.linalg.inv(B0[i]) @ B0[i + 1]
        assert np.abs(B[i + 1] - B[i] @ tip @ np.linalg.inv(beam.reference_poses[-1]) @ rel).max() < 1e-13
    assert np.abs(B[0] - B0[0]).max() < 1e-15  # the first segment is clamped


def test_power_identity_through_the_ports():
    # M_z = T^T M T and b_z = T^T (b + M T_dot z_dot) in the file's coordinates (q_tree, x): dT/dt = z_dot . b_z
    system = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    data = system.data()
    rng = np.random.default_rng(12)
    sizes = asm.elastic_sizes(system)
    nx, nve = sum(sizes), system.model.nv
    q = pin.randomConfiguration(system.tree, -np.ones(system.tree.nq), np.ones(system.tree.nq))
    v = rng.standard_normal(system.tree.nv)
    xs = [0.02 * rng.standard_normal(n).reshape(-1, 6) for n in sizes]
    xd = [rng.standard_normal(n).reshape(-1, 6) for n in sizes]

    def full_map(T):
        Tf = np.zeros((nve + nx, system.tree.nv + nx))
        Tf[:nve], Tf[nve:, system.tree.nv :] = T, np.eye(nx)
        return Tf

    def kinetic(t):
        qt, xt = pin.integrate(system.tree, q, t * v), [x + t * y for x, y in zip(xs, xd)]
        q_e, v_e, T, _ = asm.extended_state(system, qt, v, xt, xd)
        zd = np.concatenate([v] + [y.reshape(-1) for y in xd])
        return 0.5 * zd @ full_map(T).T @ asm.system_mass_matrix(system, data, q_e, xt) @ full_map(T) @ zd

    q_e, v_e, T, tdot = asm.extended_state(system, q, v, xs, xd)
    q_s, v_s, T_s, tdot_s = asm.extended_state(system, q, v, xs, xd, maps=False)  # the state alone: same bits
    assert np.array_equal(q_s, q_e) and np.array_equal(v_s, v_e) and T_s is None and tdot_s is None
    Tf = full_map(T)
    zd = np.concatenate([v] + [y.reshape(-1) for y in xd])
    assert np.abs(Tf @ zd - np.concatenate([v_e] + [y.reshape(-1) for y in xd])).max() < 1e-14
    M = asm.system_mass_matrix(system, data, q_e, xs)
    b = asm.system_bias_forces(system, data, q_e, v_e, xs, xd)
    b_z = Tf.T @ (b + M @ np.concatenate([tdot, np.zeros(nx)]))
    h = 1e-6
    dT = (kinetic(h) - kinetic(-h)) / (2 * h)
    assert abs(dT - zd @ b_z) < 1e-6 * abs(dT)
    # and without the port's T_dot term the identity fails: the test sees the chain's coupling
    assert abs(dT - zd @ (Tf.T @ b)) > 1e-4 * abs(dT)
    # the simulator's one-batch evaluation gives the same two terms
    M1, b1 = asm.system_inertial_terms(system, data, q_e, v_e, xs, xd)
    assert np.abs(M1 - M).max() <= 1e-14 * np.abs(M).max()
    assert np.abs(b1 - b).max() <= 1e-14 * np.abs(b).max()
    # and with gravity in the same pass (the field as the roots' acceleration -g): the same inertial terms
    # and the generalized gravity of gravity_forces, section by section, to round-off
    g = np.array([0.3, -1.2, -9.81])
    M2, b2, G2 = asm.system_loaded_terms(system, data, q_e, v_e, xs, xd, g)
    assert np.array_equal(M2, M1) and np.array_equal(b2, b1)
    G = asm.gravity_forces(system, data, q_e, xs, g)
    assert np.abs(G2 - G).max() <= 1e-12 * np.abs(G).max() and np.abs(G).max() > 0.1
    assert asm.kinetic_energy(system, data, q_e, v_e, xs, xd) == pytest.approx(
        0.5
        * np.concatenate([v_e] + [y.reshape(-1) for y in xd])
        @ M1
        @ np.concatenate([v_e] + [y.reshape(-1) for y in xd]),
        rel=1e-14,
    )


def test_root_kinematics_in_one_pass_equal_the_separate_maps():
    system = asm.build_system(io.load_model(MODELS / "folding_wing_free.urdf"))
    rng = np.random.default_rng(31)
    q = pin.randomConfiguration(system.model, -np.ones(system.model.nq), np.ones(system.model.nq))
    v = rng.standard_normal(system.model.nv)
    kin = asm.root_kinematics(system, system.data(), q, v)
    data = system.data()
    np.testing.assert_allclose(kin.poses, asm.root_poses(system, data, q), atol=1e-14)
    np.testing.assert_allclose(kin.twists, asm.root_twists(system, data, q, v), atol=1e-13)
    J = asm.root_jacobians(system, data, q)
    np.testing.assert_allclose(kin.jacobians, J, atol=1e-14)
    np.testing.assert_allclose(kin.twists, J @ v, atol=1e-12)
    # J_dot v: the time derivative of V_B = J(q) v along q_dot = v at constant v (central difference)
    h = 1e-6
    Jp = asm.root_jacobians(system, data, pin.integrate(system.model, q, h * v))
    Jm = asm.root_jacobians(system, data, pin.integrate(system.model, q, -h * v))
    np.testing.assert_allclose(
        kin.bias_accelerations, (Jp - Jm) @ v / (2 * h), atol=1e-6 * np.abs(kin.bias_accelerations).max()
    )


def test_port_states_equal_pinocchio_and_the_group_maps():
    # the compiled port kernel (extended_state): XYZQUAT of Exp(x_N) as Pinocchio's conversion, on every
    # branch of the quaternion (trace > 0 and each largest diagonal), D = dexp_{-x_N}, D x_dot and the
    # central difference of D along x_dot
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.standard_normal((300, 3)), 2.0 * rng.standard_normal((300, 3))], axis=1)
    x[:4, 3:] = [[np.pi - 1e-3, 0.0, 0.0], [0.0, np.pi - 1e-4, 0.3], [0.2, 0.1, 3.1], [0.0, 0.0, 0.0]]
    xd = rng.standard_normal((300, 6))
    xd[5] = 0.0  # a port at rest: no difference
    q, v, D, tdot = np.empty((300, 7)), np.empty((300, 6)), np.empty((300, 6, 6)), np.zeros((300, 6))
    asm._port_kernel(x, xd, True, q, v, D, tdot)
    H = lie.exp(x)
    assert {int(np.argmax(np.diag(h[:3, :3]))) for h in H if np.trace(h[:3, :3]) <= 0} == {0, 1, 2}
    np.testing.assert_allclose(q, [pin.SE3ToXYZQUAT(pin.SE3(h)) for h in H], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(D, lie.dexp(-x))
    np.testing.assert_allclose(v, np.einsum("nij,nj->ni", D, xd), rtol=1e-14, atol=1e-14)
    h = 1e-5 / np.maximum(np.abs(xd).max(axis=1), 1e-300)[:, None]
    ref = np.einsum("nij,nj->ni", lie.dexp(-(x + h * xd)) - lie.dexp(-(x - h * xd)), xd) / (2 * h)
    np.testing.assert_allclose(tdot, ref, rtol=1e-12, atol=1e-12)
    # the rate of D along x_dot (a central difference with a 1e-5 step: truncation ~1e-10)
    e = 1e-6
    fd = np.einsum("nij,nj->ni", (lie.dexp(-(x + e * xd)) - lie.dexp(-(x - e * xd))) / (2 * e), xd)
    np.testing.assert_allclose(tdot, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
