"""controller: eq. 22 on known errors, clamping, plan playback, and its timing: the estimate of
t_k sets the drive of t_k (direct feedthrough), whose feed-forward is the plan at t_k+1."""

import numpy as np
import pytest

from fmu_harness import FmuHarness

HEADER = ("time_s,u_FL_swing,u_FL_lift,u_RL_swing,u_RL_lift,u_FR_swing,u_FR_lift,u_RR_swing,u_RR_lift,"
          "x_FL,z_FL,x_RL,z_RL,x_FR,z_FR,x_RR,z_RR")


def _plan(tmp_path, rows, periodic=True, period=0.1):
    path = tmp_path / "test.plan.csv"
    lines = ["# hamr-cosim plan v1", f"# periodic = {int(periodic)}", f"# period_s = {period}", HEADER]
    lines += [",".join(f"{v:.12g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _sine_plan(tmp_path, n=50, period=0.1):
    t = np.arange(n) * period / n
    u = 112.5 + 80 * np.sin(2 * np.pi * t / period)[:, None] * np.ones(8)
    legs = 2.0 * np.cos(2 * np.pi * t / period)[:, None] * np.ones(8)
    return _plan(tmp_path, np.column_stack([t, u, legs]), period=period), t, u, legs


def test_plays_back_a_periodic_plan_with_kf_1(built_fmus, tmp_path):
    """u_sig(t_k) is the plan at t_k+1: the circuit ramps to it over the sample."""
    path, t, u, legs = _sine_plan(tmp_path)
    dt = 4e-4
    with FmuHarness(built_fmus["controller"], {"plan_file": str(path)}) as h:
        for k in range(600):  # 0.24 s: 2.4 periods, wraps twice
            h.step(dt)
            phase = (h.time + dt) % 0.1
            expected = 112.5 + 80 * np.interp(phase, np.append(t, 0.1), np.append(np.sin(2 * np.pi * t / 0.1), 0.0))
            assert h.get_vector("u_sig", 8)[0] == pytest.approx(expected, abs=1e-9)
            assert h.get_vector("u_ff", 8)[3] == pytest.approx(expected, abs=1e-9)
            desired = 2.0 * np.interp(h.time % 0.1, np.append(t, 0.1), np.append(np.cos(2 * np.pi * t / 0.1), 1.0))
            assert h.get_vector("leg_des_x", 4)[0] == pytest.approx(desired, abs=1e-9)


def test_eq22_on_a_known_error(built_fmus, tmp_path):
    """At each sample the estimate set at t_k gives the drive read at t_k (direct feedthrough):
    eq. 22 with e(t_k) and its backward difference."""
    path, t, u, legs = _sine_plan(tmp_path)
    gains = {"Kf_swing": 0.9, "Kf_lift": 1.1, "Kp_swing": 30.0, "Kp_lift": 50.0, "Kd_swing": 0.2, "Kd_lift": 0.1}
    dt = 4e-4
    kf = np.tile([gains["Kf_swing"], gains["Kf_lift"]], 4)
    kp = np.tile([gains["Kp_swing"], gains["Kp_lift"]], 4)
    kd = np.tile([gains["Kd_swing"], gains["Kd_lift"]], 4)
    with FmuHarness(built_fmus["controller"], {"plan_file": str(path), **gains}) as h:
        direction = h.get_vector("direction", 8)
        previous_error = None
        for k in range(100):
            estimate = 0.5 * np.sin(np.arange(8) + 0.05 * k)  # x then z per leg, as sent
            h.set_vector("leg_est_x", estimate[0::2])
            h.set_vector("leg_est_z", estimate[1::2])
            plan_u = h.get_vector("u_ff", 8)
            desired = np.empty(8)
            desired[0::2], desired[1::2] = h.get_vector("leg_des_x", 4), h.get_vector("leg_des_z", 4)
            error = desired - estimate
            d_error = np.zeros(8) if previous_error is None else (error - previous_error) / dt
            expected = np.clip(112.5 + kf * (plan_u - 112.5) + direction * (kp * error + kd * d_error), 0, 225)
            np.testing.assert_allclose(h.get_vector("u_sig", 8), expected, atol=1e-9)
            h.step(dt)
            previous_error = error


def test_the_drive_follows_the_estimate_of_the_same_sample(built_fmus, tmp_path):
    """Direct feedthrough, declared in the ModelStructure: a changed estimate changes u_sig at once."""
    from fmpy import read_model_description

    path, *_ = _sine_plan(tmp_path)
    md = read_model_description(str(built_fmus["controller"]))
    names = {v.valueReference: v.name for v in md.modelVariables if v.type == "Real"}
    deps = {o.variable.name: {d.name for d in o.dependencies} for o in md.outputs}
    assert deps["u_sig[1]"] == {f"leg_est_{a}[{k}]" for a in "xz" for k in range(1, 5)}
    assert deps["u_ff[1]"] == set() and deps["leg_des_x[1]"] == set()
    assert names  # the model description was read
    with FmuHarness(built_fmus["controller"], {"plan_file": str(path), "Kp_swing": 10.0}) as h:
        h.step(4e-4)
        before = h.get_vector("u_sig", 8)[0]
        h.set_vector("leg_est_x", [0.1, 0.0, 0.0, 0.0])
        after = h.get_vector("u_sig", 8)[0]
        assert after - before == pytest.approx(-10.0 * 0.1 * h.get_vector("direction", 8)[0], abs=1e-9)


@pytest.mark.parametrize("drive_range", [None, (20.0, 180.0)], ids=["the-robot-s", "a-narrower-one"])
def test_output_is_always_within_the_drive_range(built_fmus, tmp_path, drive_range):
    """Clamped to 0..225 V (HAMR-VI's ground and bias voltages, paper Sec. II), or to the range
    the parameters give."""
    low, high = drive_range or (0.0, 225.0)
    path, *_ = _sine_plan(tmp_path)
    params = {"plan_file": str(path), "Kp_swing": 1e4, "Kp_lift": 1e4, "Kd_swing": 10.0, "Kd_lift": 10.0}
    if drive_range:
        params.update(drive_min=low, drive_max=high)
    with FmuHarness(built_fmus["controller"], params) as h:
        rng = np.random.default_rng(0)
        seen = []
        for _ in range(300):
            h.set_vector("leg_est_x", rng.normal(0, 3, 4))
            h.set_vector("leg_est_z", rng.normal(0, 3, 4))
            h.step(4e-4)
            seen.append(h.get_vector("u_sig", 8))
        seen = np.array(seen)
        assert seen.min() >= low and seen.max() <= high
        assert seen.min() == low and seen.max() == high  # the clamp was exercised


def test_ramp_starts_from_neutral(built_fmus, tmp_path):
    path, *_ = _sine_plan(tmp_path)
    with FmuHarness(built_fmus["controller"], {"plan_file": str(path), "ramp_time": 0.1}) as h:
        assert h.get_vector("u_sig", 8) == pytest.approx(np.full(8, 112.5))
        for _ in range(125):  # 50 ms: half way up the ramp, phase 0.5 of the period
            h.step(4e-4)
        ramped = h.get_vector("u_ff", 8)[0] - 112.5  # the feed-forward of 50.4 ms
        assert ramped == pytest.approx(0.504 * 80 * np.sin(2 * np.pi * 0.504), abs=0.2)
        assert h.get_vector("leg_des_x", 4)[0] == pytest.approx(0.5 * 2.0 * np.cos(np.pi), abs=0.05)


def test_feedback_is_stabilising_per_leg(model, built_fmus):
    """direction = sign(d leg / d V): a positive leg error must push the leg toward the target."""
    with FmuHarness(built_fmus["controller"]) as h:
        direction = h.get_vector("direction", 8)
    d = model.description
    dforce_dv = -2 * d.actuator_orientation * d.actuator_force_per_volt
    H = np.asarray(model.kinematics.functions["H"](np.zeros(38))).reshape(4, 3, 2)
    for k in range(8):
        leg, lift = divmod(k, 2)
        dleg_dv = H[leg][2 if lift else 0, lift] * dforce_dv[k]
        assert direction[k] * dleg_dv > 0


@pytest.mark.parametrize("content, message", [
    ("# periodic = 1\n# period_s = 0.1\nt,u\n0,1\n", "expected the header"),
    ("# periodic = 0\n" + HEADER + "\n0,1,2\n", "3 numbers, expected 17"),
    ("# periodic = 1\n# period_s = 0.0\n" + HEADER + "\n0" + ",112.5" * 8 + ",0" * 8 + "\n", "period_s"),
])
def test_bad_plan_file_is_a_clear_error(built_fmus, tmp_path, content, message):
    """The FMU refuses to initialise and logs one message naming the file and the line."""
    from fmpy import read_model_description

    from hamr_cosim.cosim.running_fmu import CoSim2

    path = tmp_path / "bad.plan.csv"
    path.write_text(content)
    md = read_model_description(str(built_fmus["controller"]))
    vr = next(v.valueReference for v in md.modelVariables if v.name == "plan_file")
    fmu = CoSim2(built_fmus["controller"], md, "controller_under_test", tmp_path)
    with pytest.raises(Exception):
        fmu.instantiate(0.0, [(vr, "String", str(path))], [])
    logged = "\n".join(fmu.log.messages)
    assert message in logged and str(path) in logged


def test_packed_default_plan_is_the_heuristic_trot(built_fmus):
    from hamr_cosim.gaits.heuristic import heuristic_trot

    trot = heuristic_trot(10.0)
    with FmuHarness(built_fmus["controller"]) as h:
        for _ in range(50):  # 20 ms: the feed-forward is the plan's at 20.4 ms
            h.step(4e-4)
        expected = np.array([np.interp(0.0204, np.append(trot.times_s, 0.1), np.append(trot.u[:, j], trot.u[0, j]))
                             for j in range(8)])
        np.testing.assert_allclose(h.get_vector("u_ff", 8), expected, atol=1e-6)
        assert np.ptp(expected) > 10  # a real drive, not the neutral hold
