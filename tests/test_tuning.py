"""The gain design: the linearised legs against the nonlinear model, the margins on loops whose
margins are known by hand, the design's guarantees, and the loop model against co-simulation."""

import numpy as np
import pytest

from hamr_cosim.tuning.design import design_gains, margins_of_response
from hamr_cosim.tuning.loop import SAMPLE_S, LoopModel, estimator_coefficients
from hamr_cosim.tuning.plant import actuator_plant


@pytest.fixture(scope="module")
def held(model):
    return actuator_plant(model, "held")


def test_held_leg_static_gain_is_the_nonlinear_statics_slope(model, held):
    """Leg x per swing volt and leg z per lift volt: the plant's DC gain against a central
    difference of the nonlinear quasi-static configuration (±5 V about neutral)."""
    legs = model.kinematics.functions["leg_position"]
    for j, (dof, axis) in enumerate((("swing", 0), ("lift", 2))):
        positions = []
        for du in (-5.0, 5.0):
            u = np.full(8, model.description.neutral_voltage)
            u[j] += du
            positions.append(np.asarray(legs(model.statics.quasi_static_configuration(u)))[axis, 0])
        slope = (positions[1] - positions[0]) / 10.0
        assert held.dc_gain_mm_per_v("FL", dof) == pytest.approx(slope, rel=2e-3)
    assert abs(held.dc_gain_mm_per_v("FL", "swing")) == pytest.approx(0.0294, rel=0.01)  # 3.3 mm per 112.5 V


def test_held_leg_modes_are_the_variational_integrators(model, held):
    """The FL leg's two modes (swing, lift) against a free vibration of the fixed-base
    variational integrator from a small lift deflection (FFT peak of the leg z)."""
    h = 0.05  # ms: omega h = 0.035 at the 112 Hz mode, a frequency error of ~1e-4
    stepper = model.stepper(h, fixed_base=True)
    u0 = np.full(8, model.description.neutral_voltage)
    rest = model.statics.quasi_static_configuration(u0)
    deflections = rest[model.dynamics.actuator_index].copy()
    deflections[1] += 0.005  # mm of FL lift tip deflection
    q0 = model.statics.consistent_configuration(deflections, chassis_pose=np.zeros(6), guess=rest)
    n = 4000  # 200 ms: 5 Hz resolution, zero-padded below
    sim = stepper.simulate(q0, q0, n, u0)
    legs = np.array([np.asarray(model.kinematics.functions["leg_position"](q))[:, 0] for q in sim.q])
    modes = held.modes_hz()
    assert 60 < modes.min() < 100 and 100 < modes.max() < 130  # lift ~85 Hz, swing ~112 Hz
    for axis in (0, 2):  # leg x shows the swing mode, leg z the lift mode (mass-coupled: both)
        signal = (legs[:, axis] - legs[:, axis].mean()) * np.hanning(len(legs))
        spectrum = np.abs(np.fft.rfft(signal, 2**17))
        f = np.fft.rfftfreq(2**17, h * 1e-3)
        band = (f > 40) & (f < 200)
        peak = f[band][np.argmax(spectrum[band])]
        assert min(abs(peak - m) for m in modes) < 0.01 * peak, (axis, peak, modes)


def test_margins_of_a_loop_known_by_hand():
    """L(z) = K z^-2: phase -180 deg at a quarter of the sample rate, where |L| = K; stable for
    K < 1 (closed-loop poles z^2 = -K); |S| peaks at 1 / (1 - K) there."""
    f = np.logspace(-1, np.log10(0.999 / (2 * SAMPLE_S)), 20001)
    z = np.exp(1j * 2 * np.pi * f * SAMPLE_S)
    for gain in (0.3, 0.7):
        m = margins_of_response(gain / z**2, f)
        assert m.stable and m.phase_margin_deg == np.inf
        assert m.gain_margin_db == pytest.approx(-20 * np.log10(gain), abs=0.01)
        assert m.sensitivity_peak_db == pytest.approx(20 * np.log10(1 / (1 - gain)), abs=0.01)
    unstable = margins_of_response(1.5 / z**2, f)
    assert not unstable.stable and unstable.gain_margin_db < 0
    # a loop crossing |L| = 1 where its phase is -120 deg: 60 deg of phase margin
    L = 2.0 * np.exp(-1j * np.radians(120) * f / f[-1]) / (1 + f / 50.0)
    m = margins_of_response(L, f)
    cross = f[np.argmin(np.abs(np.abs(L) - 1))]
    assert m.phase_margin_deg == pytest.approx(180 - 120 * cross / f[-1], abs=0.5)


def test_estimator_integrates_over_the_latency():
    """Eq. 20 on a ramp x = t: the mocap sample n steps back plus the trapezoid integral of the
    velocity (1 mm/s) over the window gives x back exactly (extrapolated velocity of a ramp is exact)."""
    a, b = estimator_coefficients(SAMPLE_S, 0.011)
    k = np.arange(200)
    x, v = k * SAMPLE_S, np.ones(200)
    estimate = np.convolve(x, a)[: len(x)] + np.convolve(v, b)[: len(v)]
    np.testing.assert_allclose(estimate[60:], x[60:], atol=1e-12)


def test_designed_gains_hold_the_margins_on_every_loop(model):
    designs = design_gains(model, 10.0, 0.51)
    for dof, d in designs.items():
        assert d.kp > 1.0 and d.kd >= 0.0
        for leg_mode, r in d.per_leg.items():
            assert r["stable"], leg_mode
            assert r["gain_margin_db"] >= 6.0 - 1e-9 and r["phase_margin_deg"] >= 45.0 - 1e-6
            assert r["sensitivity_peak_db"] <= 6.0 + 1e-9
        # the closed loop's poles (state space) agree with the Nyquist test
        loop = LoopModel.of(actuator_plant(model, "held"), "FL", dof)
        assert np.abs(loop.closed_loop(d.kp, d.kd).poles()).max() < 1.0
    # a stricter requirement buys its margin with smaller gains
    strict = design_gains(model, 10.0, 0.51, gain_margin_db=20.0)["swing"]
    assert strict.kp < designs["swing"].kp and strict.worst["gain_margin_db"] >= 20.0 - 1e-9


def test_the_loop_model_predicts_the_held_robot_in_cosimulation(model, built_fmus, tmp_path):
    """The designed swing gains on the held robot through the real FMUs: the step's static value
    and two sine gains (below and at the leg's resonance) against the linear loop model."""
    from hamr_cosim.tuning.verify import verify_gains

    d = design_gains(model, 10.0, 0.51)["swing"]
    v = verify_gains(model, d.kp, d.kd, "swing", tmp_path, frequencies_hz=(20.0, 80.0), step_duration_s=0.08,
                     sine_cycles=6)
    print(v.to_json())
    assert v.measured_step.final == pytest.approx(v.predicted_step.final, rel=0.05)
    np.testing.assert_allclose(v.measured_gain, v.predicted_gain, rtol=0.05)
    assert 0.05 < v.predicted_step.final < 0.5  # feedback alone holds a fraction of the step


@pytest.mark.slow
@pytest.mark.parametrize("dof", ["swing", "lift"])
def test_bandwidth_and_overshoot_within_20_percent_of_the_model(model, built_fmus, tmp_path, dof):
    from hamr_cosim.tuning.verify import verify_gains

    d = design_gains(model, 10.0, 0.51)[dof]
    v = verify_gains(model, d.kp, d.kd, dof, tmp_path)
    dev = v.deviations()
    print(v.to_json())
    assert abs(dev["bandwidth"]) <= 0.2 and abs(dev["overshoot"]) <= 0.2
