"""sfb_mechanics: the full model as an FMU, dropped onto the ground."""

import numpy as np
import pytest

from fmu_harness import FmuHarness

DT = 4e-4


@pytest.fixture(scope="module")
def drop(built_fmus):
    """Dropped from 1 mm above the standing pose with neutral drive (zero piezo force): 0.4 s."""
    rows = []
    with FmuHarness(built_fmus["sfb_mechanics"], {"initial_height_offset": 1.0}) as h:
        for _ in range(int(0.4 / DT)):
            h.step(DT)
            rows.append([h.time, h.get("com_z"), h.get_vector("foot_z", 4).min(), h.get("constraint_residual"),
                         h.get("energy"), h.get_vector("contact_fn", 4).sum()])
        splits = h.fmu.getReal([h.vars["step_splits"].valueReference])[0]
    return np.array(rows), splits


def test_drop_comes_to_rest_at_the_standing_height(model, drop):
    rows, _ = drop
    standing = model.statics.standing_equilibrium.com[2]
    assert rows[0, 1] > standing + 0.9  # it started in the air
    assert rows[-1, 1] == pytest.approx(standing, rel=0.02)
    weight = model.description.total_mass * 9.81e-3
    assert rows[-1, 5] == pytest.approx(weight, rel=0.01)  # at rest the ground carries the weight


def test_drop_penetration_and_constraints(model, drop):
    rows, splits = drop
    standing = model.statics.standing_equilibrium.com[2]
    assert -rows[:, 2].min() < 0.01 * standing  # foot penetration below 1 % of the standing height
    assert rows[:, 3].max() < 1e-8  # loop constraints hold throughout
    assert splits == 0


def test_drop_energy_never_increases_with_damping_on(drop):
    rows, _ = drop
    energy = rows[:, 4]
    assert np.diff(energy).max() <= 1e-9 * abs(energy[0])
    assert energy[-1] < energy[0] - 0.01  # the 1 mm drop's potential energy (0.0145 N x 1 mm) is dissipated


def test_piezo_force_moves_the_leg_the_model_says(model, built_fmus):
    """In the air (high start, short run): a swing voltage step deflects the FL swing actuator in
    the direction of its force, Fs = orientation C0 (Vb - 2V), against a run without the step."""
    def deflections(u_fl_swing):
        with FmuHarness(built_fmus["sfb_mechanics"], {"initial_height_offset": 50.0}) as h:
            u = np.full(8, 112.5)
            u[0] = u_fl_swing
            h.set_vector("u_act", u)
            for _ in range(25):
                h.step(DT)
            return h.get_vector("tip_deflection", 8)

    change = deflections(200.0) - deflections(112.5)
    force_sign = np.sign(model.description.actuator_orientation[0] * (225 - 2 * 200.0))
    assert np.sign(change[0]) == force_sign
    # nominally decoupled: the other actuators move only through the reaction on the free chassis
    assert abs(change[0]) > 2 * np.abs(change[1:]).max()


def test_bad_parameter_is_an_error_not_a_crash(built_fmus):
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        FmuHarness(built_fmus["sfb_mechanics"], {"substeps": 0})


def test_a_held_chassis_stays_put_while_its_legs_move(model, built_fmus):
    """hold_chassis: the test mount of the gain verification. Feet 5 mm up, +20 V on the FL swing
    actuator against a run at neutral drive: the chassis does not move, the leg moves by the
    model's static gain (0.0294 mm/V, tests/test_tuning.py)."""
    def run(volts):
        with FmuHarness(built_fmus["sfb_mechanics"], {"hold_chassis": 1.0, "initial_height_offset": 5.0}) as h:
            start = [h.get(f"chassis_{a}") for a in ("x", "y", "z", "roll", "pitch", "yaw")]
            u = np.full(8, 112.5)
            u[0] = volts
            h.set_vector("u_act", u)
            legs = []
            for k in range(750):  # 0.3 s; the last 0.1 s averaged (the modes near 85 and 112 Hz ring down slowly)
                h.step(DT)
                if k >= 500:
                    legs.append(h.get_vector("leg_x", 4))
            pose = [h.get(f"chassis_{a}") for a in ("x", "y", "z", "roll", "pitch", "yaw")]
            return start, pose, np.mean(legs, axis=0)

    start, pose, legs_step = run(132.5)
    np.testing.assert_allclose(pose, start, atol=1e-12)
    _, _, legs_neutral = run(112.5)
    assert abs(legs_step[0] - legs_neutral[0]) == pytest.approx(20 * 0.0294, rel=0.05)
    np.testing.assert_allclose(legs_step[1:], legs_neutral[1:], atol=1e-6)  # the other legs are on the mount


def test_quasi_static_tip_deflection_is_the_sidecar_s_force_over_stiffness(built_fmus):
    """The magnitude of the piezo drive, by hand from the sidecar: +20 V on the FL swing and lift
    actuators (chassis held, legs in the air) moves each tip by dF / K_eff against a neutral run,
    dF = 2 C0 dV with C0 = 0.75 / l f31_blocked w (t_pzt + t_core) GF, and K_eff the actuator
    spring plus the flexures the tip turns through the hip's lever arm (0.53 mm swing: qs2 and
    qfb3 turn by 1 / 0.53 rad per mm; 0.58 mm lift: ql2 and qfb1 by 1 / 0.58), k / arm^2 each.
    Swing 0.0412 mm, lift 0.0343 mm; the FMU is within 0.4 % of these (the lever-arm estimate
    neglects the small turn of the coupler links)."""
    volts = 20.0
    c0 = {dof: 0.75 / 9.2 * 24.0e-3 * 3.5 * (0.135 + core) * 1.0524 for dof, core in (("swing", 0.065), ("lift", 0.10))}
    k_eff = {"swing": 1.1556 + (0.034 + 0.034) / 0.53**2, "lift": 1.6946 + (0.034 + 0.060) / 0.58**2}
    # FL's orientation is -1 (sidecar): a higher voltage pushes the tip the positive way
    expected = np.array([2 * c0[dof] * volts / k_eff[dof] for dof in ("swing", "lift")])

    def mean_tips(du):
        with FmuHarness(built_fmus["sfb_mechanics"], {"hold_chassis": 1.0, "initial_height_offset": 5.0}) as h:
            u = np.full(8, 112.5)
            u[:2] += du
            h.set_vector("u_act", u)
            tips = []
            for k in range(750):  # 0.3 s; the last 0.1 s averaged (the legs' modes ring down slowly)
                h.step(DT)
                if k >= 500:
                    tips.append(h.get_vector("tip_deflection", 8)[:2])
            return np.mean(tips, axis=0)

    np.testing.assert_allclose(mean_tips(volts) - mean_tips(0.0), expected, rtol=0.015)


def test_a_start_deep_in_the_ground_does_not_break_the_newton_iteration(built_fmus, model):
    """0.8 mm of penetration: exp(delta / width) overflowed in the contact's softplus (0.7 mm at
    the 1 um width) and Newton stopped on NaN; it must push the robot out instead."""
    q = model.statics.standing_equilibrium.q.copy()
    q[2] -= 0.8
    params = {f"start_q[{k + 1}]": float(v) for k, v in enumerate(q)}
    with FmuHarness(built_fmus["sfb_mechanics"], params) as h:
        for _ in range(100):
            h.step(DT)
        assert np.isfinite(h.get("com_z")) and h.get_vector("foot_z", 4).min() > -0.8
        splits = h.fmu.getReal([h.vars["step_splits"].valueReference])[0]
    assert splits >= 0


def test_start_state_parameters_set_the_initial_configuration_and_velocity(built_fmus, model):
    q = model.statics.standing_equilibrium.q.copy()
    q[0] += 3.0
    v = np.zeros(38)
    v[0] = 0.05  # mm/ms = 50 mm/s forward
    params = {**{f"start_q[{k + 1}]": float(x) for k, x in enumerate(q)},
              **{f"start_v[{k + 1}]": float(x) for k, x in enumerate(v)}, "initial_height_offset": 20.0}
    with FmuHarness(built_fmus["sfb_mechanics"], params) as h:
        assert h.get("chassis_x") == pytest.approx(3.0)
        h.step(DT)
        assert h.get("chassis_x") == pytest.approx(3.0 + 0.05 * 0.4, rel=1e-3)  # in the air: it coasts


VOLTS = np.array([150.0, 90.0, 112.5, 130.0, 100.0, 112.5, 140.0, 80.0])


def _fmu_steps(fmu, params, steps=3):
    """The chassis pose and actuator deflections after each of `steps` steps in contact under an
    uneven drive, one variational step per communication step; and Newton's iterations."""
    from hamr_cosim.fmu.build import load_definition
    from hamr_cosim.fmu.build import DEFINITIONS

    mech = load_definition(DEFINITIONS["sfb_mechanics"])
    with FmuHarness(fmu, {"substeps": 1, **params}) as h:
        contact = [h.get(name) for name in mech.CONTACT_PARAMETERS]
        h.set_vector("u_act", VOLTS)
        out = []
        for _ in range(steps):
            h.step(DT)
            out.append([h.get(f"chassis_{a}") for a in ("x", "y", "z", "roll", "pitch", "yaw")]
                       + list(h.get_vector("tip_deflection", 8)))
        iterations = h.fmu.getReal([h.vars["newton_iterations"].valueReference])[0]
    return np.array(out), contact, iterations, mech


def _del_reference(model, start_q, contact, mech, steps=3):
    """The same steps from the DEL equations of `model` (model.variational.del_residual with the
    FMU's contact law), solved here densely in the model's own order of unknowns."""
    import casadi as ca

    kin, var = model.kinematics, model.variational
    n, n_c = kin.n_q, kin.n_constraints
    h_ms = DT * 1e3
    z, q0, q1 = ca.SX.sym("z", n + n_c), ca.SX.sym("q0", n), ca.SX.sym("q1", n)
    q2, lam = z[:n], z[n:]
    f_n, f_t, _ = mech.contact_forces(kin, q2, (q2 - q1) / h_ms, ca.DM(contact))
    r = ca.vertcat(var.del_residual(q0, q1, q2, VOLTS, VOLTS, lam, f_n, f_t, h_ms), kin.functions["c"](q2))
    solve = ca.rootfinder("step", "newton", ca.Function("r", [z, ca.vertcat(q0, q1)], [r]),
                          {"abstol": 1e-12, "max_iter": 50})
    q_prev = q_now = np.asarray(start_q, float)  # at rest
    act = model.dynamics.actuator_index
    out = []
    for _ in range(steps):
        sol = np.asarray(solve(np.concatenate([2 * q_now - q_prev, np.zeros(n_c)]),
                               np.concatenate([q_prev, q_now]))).ravel()
        q_prev, q_now = q_now, sol[:n]
        out.append(np.concatenate([q_now[:6], q_now[act]]))
    return np.array(out)


def test_steps_solve_the_model_s_discrete_euler_lagrange_equations(built_fmus, model):
    """Three steps in contact against a dense solve of the model's own DEL equations: the FMU's
    block order, its once-per-step share of the previous interval, its approximate Newton
    Jacobian, its multiplier predictor and its bordered LU must not change the solution."""
    fmu, contact, iterations, mech = _fmu_steps(built_fmus["sfb_mechanics"], {})
    reference = _del_reference(model, model.statics.standing_equilibrium.q, contact, mech)
    np.testing.assert_allclose(fmu, reference, rtol=0, atol=1e-9)
    assert iterations <= 35  # Newton converges as fast as with the dense LU of the earlier implementation (31)


def test_a_robot_built_otherwise_is_the_model_of_its_own_parameters(built_fmus, model, tmp_path):
    """actuator_force_constant and flexure_stiffness (the manufacturing imperfections a sweep
    draws) make the FMU the model of a sidecar with those values: here a bender geometry factor
    10 % up (every C0 +10 %) and the FL_qs1 flexure 30 % stiffer, written into a copy of the
    robot's files and loaded as a model of its own."""
    import re
    import shutil

    from hamr_cosim.model import load_model
    from hamr_cosim.paths import ROBOT_DIR

    robot = tmp_path / "robot"
    shutil.copytree(ROBOT_DIR, robot)
    sidecar = robot / "hamr_vi.toml"
    text = sidecar.read_text()
    text, n_geometry = re.subn(r"geometry_factor = \{ value = 1\.0524", "geometry_factor = { value = 1.15764", text)
    text, n_flexure = re.subn(r"stiffness = \{ value = 0\.092,", "stiffness = { value = 0.1196,", text)
    assert n_geometry == 1 and n_flexure >= 1
    sidecar.write_text(text)
    built = load_model(sidecar)
    c0, k = built.description.actuator_force_per_volt, built.dynamics.flexure_stiffness
    np.testing.assert_allclose(c0, 1.1 * model.description.actuator_force_per_volt, rtol=1e-12)
    assert (k != model.dynamics.flexure_stiffness).any()
    params = {**{f"actuator_force_constant[{i + 1}]": float(v) for i, v in enumerate(c0)},
              **{f"flexure_stiffness[{i + 1}]": float(v) for i, v in enumerate(k)}}
    fmu, contact, _, mech = _fmu_steps(built_fmus["sfb_mechanics"], params)
    reference = _del_reference(built, model.statics.standing_equilibrium.q, contact, mech)
    np.testing.assert_allclose(fmu, reference, rtol=0, atol=1e-9)
    nominal, _, _, _ = _fmu_steps(built_fmus["sfb_mechanics"], {})
    assert np.abs(fmu - nominal).max() > 1e3 * 1e-9  # and the difference is not within the tolerance


def test_the_bias_voltage_parameter_is_the_model_of_that_bias(built_fmus, model, tmp_path):
    """bias_voltage (Vb of Fs = orientation C0 (Vb - 2 u)) makes the FMU the model of a sidecar
    with that bias: 240 V instead of the paper's 225 V, under the same uneven drive."""
    import shutil

    from hamr_cosim.model import load_model
    from hamr_cosim.paths import ROBOT_DIR

    robot = tmp_path / "robot"
    shutil.copytree(ROBOT_DIR, robot)
    sidecar = robot / "hamr_vi.toml"
    text = sidecar.read_text()
    assert text.count("bias_voltage = { value = 225.0,") == 1
    sidecar.write_text(text.replace("bias_voltage = { value = 225.0,", "bias_voltage = { value = 240.0,"))
    biased = load_model(sidecar)
    assert biased.description.drive_range == (0.0, 240.0)
    fmu, contact, _, mech = _fmu_steps(built_fmus["sfb_mechanics"], {"bias_voltage": 240.0})
    reference = _del_reference(biased, model.statics.standing_equilibrium.q, contact, mech)
    np.testing.assert_allclose(fmu, reference, rtol=0, atol=1e-9)
    nominal, _, _, _ = _fmu_steps(built_fmus["sfb_mechanics"], {})
    assert np.abs(fmu - nominal).max() > 1e3 * 1e-9  # 15 V more bias moves the robot beyond the tolerance
