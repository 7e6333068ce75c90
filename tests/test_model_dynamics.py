"""Lagrangian, forces and the actuator model of eq. 3."""

import casadi as ca
import numpy as np
import pytest


def _random_state(model, rng):
    q = model.statics.consistent_configuration(rng.uniform(-0.25, 0.25, 8),
                                                chassis_pose=np.concatenate([[1, 2, 13], rng.uniform(-0.3, 0.3, 3)]))
    return q, rng.normal(size=38) * 0.1


def test_mass_matrix_symmetric_positive_definite(model, rng):
    M = np.asarray(model.dynamics.functions["M"](_random_state(model, rng)[0]))
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M).min() > 0
    # chassis translation block is the total mass
    np.testing.assert_allclose(M[:3, :3], np.eye(3) * model.description.total_mass, atol=1e-12)


def test_kinetic_energy_of_rigid_motion(model, rng):
    """All joints frozen: T = 1/2 m v^2 + 1/2 w^T I_com w about the whole-body COM."""
    fns, kin = model.dynamics.functions, model.kinematics
    q = np.zeros(38)
    q[2] = 12.5
    v = np.array([0.3, -0.2, 0.1])
    qd = np.zeros(38)
    qd[:3] = v
    assert float(fns["T"](q, qd)) == pytest.approx(0.5 * model.description.total_mass * v @ v, rel=1e-12)
    # spin about z through the chassis origin: T = 1/2 Izz_origin w^2, Izz_origin from the URDF links
    qd = np.zeros(38)
    qd[5] = 0.01
    izz = 0.0
    poses = kin.zero_configuration_poses
    for name, link in model.description.links.items():
        r, p = poses[name]
        c = p + r @ link.com
        izz += (r @ link.inertia @ r.T)[2, 2] + link.mass * (c[0] ** 2 + c[1] ** 2)
    assert float(fns["T"](q, qd)) == pytest.approx(0.5 * izz * 0.01**2, rel=1e-10)


def test_kinetic_energy_equals_the_world_frame_sum(model, rng):
    """The chassis-frame T equals sum 1/2 m |d/dt p_world|^2 + 1/2 w_body^T I w_body computed from
    the world poses, at random rotated, moving states."""
    kin, d = model.kinematics, model.description
    world = ca.SX(0)
    for name, link in d.links.items():
        r, p = kin.world_pose(name)
        v = ca.jtimes(p + r @ ca.DM(link.com), kin.q, kin.qd)
        w = r.T @ kin.world_angular_velocity(name)
        world += 0.5 * link.mass * ca.dot(v, v) + 0.5 * ca.dot(w, ca.DM(link.inertia) @ w)
    world_T = ca.Function("T_world", [kin.q, kin.qd], [world])
    for _ in range(5):
        q, qd = _random_state(model, rng)
        qd = rng.normal(size=38)
        assert float(model.dynamics.functions["T"](q, qd)) == pytest.approx(float(world_T(q, qd)), rel=1e-12)


def test_gravity_force_is_the_weight(model):
    V = model.dynamics.potential_energy
    grad = ca.Function("g", [model.kinematics.q], [ca.gradient(V, model.kinematics.q)])(np.zeros(38))
    assert float(grad[2]) == pytest.approx(model.description.total_mass * 9.81e-3, rel=1e-12)
    np.testing.assert_allclose(np.asarray(grad[:2]).ravel(), 0, atol=1e-15)


def test_piezo_force_is_affine_with_published_blocked_force(model):
    fs = model.dynamics.functions["Fs"]
    d = model.description
    assert np.abs(np.asarray(fs(np.full(8, d.neutral_voltage)))).max() < 1e-15
    f0 = np.asarray(fs(np.zeros(8))).ravel()
    np.testing.assert_allclose(np.abs(f0[0::2]), 0.324, rtol=2e-3)  # swing blocked force K*delta_f
    np.testing.assert_allclose(np.sign(f0), d.actuator_orientation)
    f1, f2 = np.asarray(fs(np.full(8, 100.0))).ravel(), np.asarray(fs(np.full(8, 150.0))).ravel()
    np.testing.assert_allclose((f2 - f1) / 50.0, -2 * d.actuator_orientation * d.actuator_force_per_volt, rtol=1e-12)


def test_actuator_spring_in_V_is_eq3s_minus_Kq(model, rng):
    dyn = model.dynamics
    q, u = model.kinematics.q, dyn.u
    spring_force = -ca.gradient(dyn.spring_potential, q)
    q_num, _ = _random_state(model, rng)
    u_num = rng.uniform(0, 225, 8)
    eq3 = np.asarray(ca.Function("a", [q, u], [dyn.eq3_actuator_force])(q_num, u_num)).ravel()
    ours = np.asarray(ca.Function("b", [q, u], [dyn.actuator_force + spring_force])(q_num, u_num)).ravel()
    act = dyn.actuator_index
    np.testing.assert_allclose(ours[act], eq3[act], atol=1e-14)


def test_damping_dissipates(model, rng):
    for _ in range(5):
        q, qd = _random_state(model, rng)
        power = float(np.asarray(model.dynamics.functions["F_b"](q, qd)).ravel() @ qd)
        assert power < 0
