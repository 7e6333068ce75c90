"""The variational integrator (DEL of eq. 9 solved step by step)."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def start(model):
    deflection = np.array([0.1, -0.08, 0.05, 0.1, -0.1, 0.08, 0.12, -0.05])
    return model.statics.consistent_configuration(deflection, chassis_pose=[0, 0, 12.54, 0, 0, 0])


def _energy_error(model, start, h, duration, fixed_base):
    stepper = model.stepper(h, fixed_base=fixed_base, conservative=True)
    steps = int(round(duration / h))
    result = stepper.simulate(start, start, steps)
    q = result.q
    kinetic = np.array([float(model.dynamics.functions["T"](0.5 * (a + b), (b - a) / h)) for a, b in zip(q[:-1:10], q[1::10])])
    error = result.energy - result.energy[0]
    c = np.abs(np.asarray(model.kinematics.functions["c"].map(len(q))(q.T))).max()
    return steps, error, kinetic.max(), c


@pytest.mark.parametrize("fixed_base", [True, False], ids=["chassis-fixed", "free-floating"])
def test_energy_is_conserved_bounded_and_second_order(model, start, fixed_base):
    steps, err_h, scale, c_h = _energy_error(model, start, 0.02, 20.0, fixed_base)
    _, err_h2, _, c_h2 = _energy_error(model, start, 0.01, 20.0, fixed_base)
    assert steps >= 1000
    rel_h = np.abs(err_h).max() / scale
    assert rel_h < 1e-4  # bounded, small
    # no drift: the error oscillates, its average over the last tenth is not growing away from the first
    tenth = steps // 10
    assert abs(err_h[-tenth:].mean() - err_h[:tenth].mean()) < 0.5 * np.abs(err_h).max()
    ratio = np.abs(err_h).max() / np.abs(err_h2).max()
    assert 3.5 < ratio < 4.5, f"halving h reduced the energy error by {ratio:.2f}, not ~4"
    assert max(c_h, c_h2) < 1e-10


def test_free_fall_of_the_com_is_an_exact_parabola(model, start):
    """Uniform gravity, no contact: the DEL's momentum balance makes the COM fall exactly as z0 - g t^2/2."""
    h = 0.05
    result = model.stepper(h, conservative=True).simulate(start, start, 200)
    com = np.asarray(model.kinematics.functions["com"].map(len(result.q))(result.q.T))
    # starting at rest at the midpoint of step 0, discrete free fall: z_k = z_0 - g h^2 k^2/2 (exact up to rounding)
    # a variational midpoint step starting with q0 = q1 means COM velocity 0 at t = h/2
    t = (np.arange(len(result.q)) - 0.5) * h
    expected = com[2, 0] - 0.5 * 9.81e-3 * (t**2 - t[0] ** 2)
    np.testing.assert_allclose(com[2], expected, atol=1e-8)
    # no horizontal motion (momentum is conserved exactly; the bound is the Newton tolerance)
    np.testing.assert_allclose(com[:2] - com[:2, :1], 0.0, atol=1e-6)


def test_del_residual_vanishes_on_a_static_equilibrium(model):
    """q_{k-1} = q_k = q_{k+1} = standing equilibrium, with the ground's forces and the loop forces: r = 0."""
    eq = model.statics.standing_equilibrium
    var = model.variational
    q = eq.q
    h = 0.4
    u = np.full(8, model.description.neutral_voltage)
    import casadi as ca

    lam = ca.SX.sym("lam", 24)
    r = var.del_residual(q, q, q, u, u, lam, eq.normal_forces, np.zeros(8), h)
    # solve the linear system for the loop forces; the horizontal chassis rows need no ground friction
    J = ca.Function("J", [lam], [ca.jacobian(r, lam)])(np.zeros(24))
    r0 = ca.Function("r0", [lam], [r])(np.zeros(24))
    lam_num = np.linalg.lstsq(np.asarray(J), -np.asarray(r0).ravel(), rcond=None)[0]
    residual = np.asarray(ca.Function("r", [lam], [r])(lam_num)).ravel()
    assert np.abs(residual).max() < 1e-10


def test_del_residual_is_eq9_written_out(model, rng):
    """The DEL residual assembled from interval shares equals eq. 9 written out from its pieces:
    D2Ld(q0,q1) + D1Ld(q1,q2) + h/2 (C(q01) + C(q12))^T lam + h N^T gamma + h D^T b
    + 1/2 F_d(q0,q1,u0) + 1/2 F_d(q1,q2,u1), at random arguments."""
    v = model.variational
    q0, q1, q2 = (rng.normal(size=38) * 0.1 for _ in range(3))
    q1 = q0 + 0.01 * rng.normal(size=38)
    q2 = q1 + 0.01 * rng.normal(size=38)
    u0, u1 = rng.uniform(0, 225, 8), rng.uniform(0, 225, 8)
    lam, gamma, b, h = rng.normal(size=24) * 1e-3, rng.uniform(0, 5e-3, 4), rng.normal(size=8) * 1e-3, 0.37
    _, d2 = (np.asarray(a).ravel() for a in v.discrete_lagrangian_slots(q0, q1, h))
    d1, _ = (np.asarray(a).ravel() for a in v.discrete_lagrangian_slots(q1, q2, h))
    C = lambda q: np.asarray(v._C(q))  # noqa: E731
    n_t, d_t = (np.asarray(a) for a in v._contact_jacobian(q2))
    force = lambda qa, qb, u: np.asarray(v.discrete_force(qa, qb, u, h)).ravel()  # noqa: E731
    expected = (d2 + d1 + 0.5 * h * (C(0.5 * (q0 + q1)) + C(0.5 * (q1 + q2))).T @ lam + h * n_t @ gamma + h * d_t @ b
                + 0.5 * force(q0, q1, u0) + 0.5 * force(q1, q2, u1))
    r = np.asarray(v.del_residual(q0, q1, q2, u0, u1, lam, gamma, b, h)).ravel()
    np.testing.assert_allclose(r, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


def test_del_residual_is_eq9_from_the_lagrangian_and_the_sidecar_s_forces(model, rng):
    """Eq. 9 built without the integrator's building blocks: D1Ld, D2Ld by differentiating the
    scalar midpoint Ld(qa, qb) = h L((qa + qb)/2, (qb - qa)/h) of the continuous Lagrangian, and
    F_d = h F_ext at the midpoint with F_ext written out from the sidecar (flexure and actuator
    dampers -c qd; the piezo source orientation C0 (Vb - 2u) on each actuator's tip coordinate,
    C0 = 0.75 / l f31 w (t_pzt + t_core) GF). A factor in the discrete force or in the
    Lagrangian's slots would be on one side only."""
    import casadi as ca

    kin, s = model.kinematics, model.description.sidecar
    names = list(model.description.index)
    q0, q1, q2 = (rng.normal(size=38) * 0.1 for _ in range(3))
    q1 = q0 + 0.01 * rng.normal(size=38)
    q2 = q1 + 0.01 * rng.normal(size=38)
    u0, u1 = rng.uniform(0, 225, 8), rng.uniform(0, 225, 8)
    lam, gamma, b, h = rng.normal(size=24) * 1e-3, rng.uniform(0, 5e-3, 4), rng.normal(size=8) * 1e-3, 0.37

    qa, qb = ca.SX.sym("qa", 38), ca.SX.sym("qb", 38)
    ld = h * model.dynamics.functions["L"](0.5 * (qa + qb), (qb - qa) / h)
    slots = ca.Function("slots", [qa, qb], [ca.gradient(ld, qa), ca.gradient(ld, qb)])
    d2 = np.asarray(slots(q0, q1)[1]).ravel()
    d1 = np.asarray(slots(q1, q2)[0]).ravel()

    a = s.actuator
    damping = np.zeros(38)
    for k, name in enumerate(names[6:], start=6):
        joint = name.split("_", 1)[1]
        damping[k] = a.damping.value if joint in ("qsact", "qlact") else s.flexure[joint].damping.value
    vb = a.bias_voltage.value

    def piezo(u):
        f = np.zeros(38)
        for k, actuator in enumerate(a.order):
            leg, dof = actuator.split("_")
            core = getattr(a, dof).core_thickness.value
            c0 = (0.75 / a.active_length.value * a.f31_blocked.value * a.width.value
                  * (a.pzt_thickness.value + core) * a.geometry_factor.value)
            f[names.index(f"{leg}_q{'s' if dof == 'swing' else 'l'}act")] = a.orientation.value[k] * c0 * (vb - 2 * u[k])
        return f

    def force(qa_, qb_, u):  # h F_ext at the midpoint: the dampers see the interval's mean velocity
        return h * (-damping * (qb_ - qa_) / h + piezo(u))

    C = ca.Function("C", [kin.q], [ca.jacobian(kin.constraints, kin.q)])
    n_t = np.asarray(ca.Function("N", [kin.q], [ca.jacobian(kin.contact_distance, kin.q)])(q2)).T
    d_t = np.asarray(ca.Function("D", [kin.q], [kin.tangential_jacobian])(q2)).T
    expected = (d2 + d1 + 0.5 * force(q0, q1, u0) + 0.5 * force(q1, q2, u1)
                + 0.5 * h * (np.asarray(C(0.5 * (q0 + q1))) + np.asarray(C(0.5 * (q1 + q2)))).T @ lam
                + h * n_t @ gamma + h * d_t @ b)
    r = np.asarray(model.variational.del_residual(q0, q1, q2, u0, u1, lam, gamma, b, h)).ravel()
    # the same sums in another order: rounding (achieved 2e-16 of the largest row)
    np.testing.assert_allclose(r, expected, rtol=0, atol=2e-15 * np.abs(expected).max())
