"""The circuit FMUs against the closed-form response of the RC + shunt circuit (eq. 18)."""

import numpy as np
import pytest

from fmu_harness import FmuHarness

NEUTRAL = 112.5  # V, mid-range of the paper's 0..225 V drive
# the circuit as the sidecar gives it (nF, MOhm, 1, Ohm: its 1e-3 MOhm shunt is 1 kOhm) and the
# paper's X ((m/s)/A): the closed forms below use these, not the FMU's own values
CIRCUIT = {"C": 15.0, "R": 50.0, "zeta": 0.95, "Rs": 1000.0, "X_swing": 140.0, "X_lift": 120.0}


def _params(h):
    assert {n: h.get(n) for n in CIRCUIT} == pytest.approx(CIRCUIT, rel=1e-12)
    return dict(CIRCUIT)


def _linear_response(p, t, u0_act, drive, velocity):
    """u_act(t) of zeta C u' = (u_s - u)/Rs - u/R - v/X for forcing a + b sin wt + c cos wt (per term).

    drive, velocity: (a, b, c, w) tuples; returns the exact solution from u(0) = u0_act."""
    zc = p["zeta"] * p["C"] * 1e-9
    rs, r = p["Rs"], p["R"] * 1e6
    tau = zc / (1 / rs + 1 / r)
    terms = []
    for (a, b, c, w), scale in ((drive, 1 / (rs * zc)), (velocity, -1 / (p["X_swing"] * zc))):
        terms.append((a * scale, b * scale, c * scale, w))

    def particular(t):
        total = 0.0
        for a, b, c, w in terms:
            wt = w * tau
            total = total + tau * a + tau * (b * (np.sin(w * t) - wt * np.cos(w * t))
                                             + c * (np.cos(w * t) + wt * np.sin(w * t))) / (1 + wt**2)
        return total

    return particular(t) + (u0_act - particular(0.0)) * np.exp(-t / tau)


@pytest.mark.parametrize("dt, steps", [(2e-6, 60), (1e-9, 50), (4e-4, 3)],
                         ids=["resolved", "far-below-tau", "communication-step"])
@pytest.mark.parametrize("tip_velocity", [0.0, 0.02], ids=["no-motion", "moving-tip"])
def test_lumped_step_response(built_fmus, tip_velocity, dt, steps):
    """A true step (zero-order hold) is piecewise constant, so the exact step is exact to rounding
    at any step: one resolving the 14 us time constant, one so short that the step's phi functions
    take their series, and the 0.4 ms communication step, 28 time constants long."""
    with FmuHarness(built_fmus["piezo_lumped"], {"input_hold": 0}) as h:
        p = _params(h)
        u0 = h.get_vector("u_act", 8)[0]
        np.testing.assert_allclose(u0, NEUTRAL * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"]), rtol=1e-12)
        times, values, currents = [], [], []
        for _ in range(steps):
            h.set_vector("u_sig", np.full(8, 200.0))
            h.set_vector("tip_velocity", np.full(8, tip_velocity))
            h.step(dt)
            times.append(h.time)
            values.append(h.get_vector("u_act", 8)[0])
            currents.append(h.get_vector("i_shunt", 8)[0])
        expected = _linear_response(p, np.array(times), u0, (200.0, 0, 0, 0), (tip_velocity, 0, 0, 0))
        step = 200.0 - u0
        assert np.abs(np.array(values) - expected).max() / step < 1e-13  # achieved: 1e-15
        np.testing.assert_allclose(currents, (200.0 - np.array(values)) / p["Rs"] * 1e6, rtol=1e-9)


@pytest.mark.parametrize("tip_amplitude", [0.0, 0.015], ids=["no-motion", "moving-tip"])
def test_lumped_10hz_sinusoid(built_fmus, tip_amplitude):
    w = 2 * np.pi * 10
    dt = 4e-4
    with FmuHarness(built_fmus["piezo_lumped"]) as h:
        p = _params(h)
        u0 = h.get_vector("u_act", 8)[0]
        times, values = [], []
        for k in range(500):  # two periods at the 2.5 kHz communication rate
            t = k * dt
            h.set_vector("u_sig", np.full(8, NEUTRAL + 100 * np.sin(w * t)), np.full(8, 100 * w * np.cos(w * t)))
            h.set_vector("tip_velocity", np.full(8, tip_amplitude * np.cos(w * t)),
                         np.full(8, -tip_amplitude * w * np.sin(w * t)))
            h.step(dt)
            times.append(h.time)
            values.append(h.get_vector("u_act", 8)[0])
        expected = _linear_response(p, np.array(times), u0, (NEUTRAL, 100.0, 0, w), (0, 0, tip_amplitude, w))
        # The circuit is exact for the drive it is given, the tangent of the sinusoid over each
        # step, whose error is at most (w dt)^2 / 2 of the amplitude (3.2e-4); achieved 2.9e-4.
        assert np.abs(np.array(values) - expected).max() / 100.0 < 0.6 * (w * dt) ** 2


def test_mechanical_current_changes_the_shunt_current(built_fmus):
    """A moving tip draws i_m = v / X through the shunt at steady state."""
    with FmuHarness(built_fmus["piezo_lumped"]) as h:
        p = _params(h)
        still = h.get_vector("i_shunt", 8)
        h.set_vector("tip_velocity", np.full(8, 0.014))
        for _ in range(10):
            h.step(4e-4)
        moving = h.get_vector("i_shunt", 8)
        x = np.array([p["X_swing"], p["X_lift"]] * 4)
        np.testing.assert_allclose(moving - still, 0.014 / x * 1e6, rtol=1e-3)


def test_ideal_drive_follows_the_signal(built_fmus):
    dt = 4e-4
    with FmuHarness(built_fmus["piezo_ideal"], {"input_hold": 0}) as h:
        p = _params(h)
        previous = np.full(8, NEUTRAL)
        for k in range(20):
            u = NEUTRAL + 50 * np.sin(0.3 * k) * np.arange(1, 9) / 8
            h.set_vector("u_sig", u)
            h.step(dt)
            np.testing.assert_allclose(h.get_vector("u_act", 8), u, rtol=0, atol=1e-12)
            # the actuator's current: zeta C du/dt (backward difference) + u / R, no tip motion
            expected = (p["zeta"] * p["C"] * 1e-9 * (u - previous) / dt + u / (p["R"] * 1e6)) * 1e6
            np.testing.assert_allclose(h.get_vector("i_shunt", 8), expected, rtol=1e-9)
            previous = u


def test_nonlinear_drive_small_signal_bandwidth_and_slew(built_fmus):
    with FmuHarness(built_fmus["piezo_nonlinear"], {"input_hold": 0}) as h:
        bandwidth, slew = h.get("bandwidth"), h.get("slew_rate")
        # large step: the amplifier ramps at the slew rate
        h.set_vector("u_sig", np.full(8, 220.0))
        dt = 2e-5
        values = []
        for _ in range(20):
            h.step(dt)
            values.append(h.get_vector("u_act", 8)[0])
        slope = np.gradient(values, dt)[5:15]
        assert slope.mean() == pytest.approx(slew, rel=0.05)
    with FmuHarness(built_fmus["piezo_nonlinear"], {"input_hold": 0}) as h:
        # small step: the amplifier pole (bandwidth) in series with the shunt's zeta*C*Rs pole
        p = _params(h)
        h.set_vector("u_sig", np.full(8, NEUTRAL + 1.0))
        tau1 = 1 / (2 * np.pi * bandwidth)
        tau2 = p["zeta"] * p["C"] * 1e-9 / (1 / p["Rs"] + 1 / (p["R"] * 1e6))
        start = h.get_vector("u_act", 8)[0]
        for t in (0.5 * tau1, 0.5 * tau1, tau1):
            h.step(t)
        rise = h.get_vector("u_act", 8)[0] - start
        t = 2 * tau1
        two_pole = 1 - (tau1 * np.exp(-t / tau1) - tau2 * np.exp(-t / tau2)) / (tau1 - tau2)
        assert rise == pytest.approx(two_pole * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"]), rel=2e-3)


def test_first_order_hold_makes_a_sampled_drive_continuous(built_fmus):
    """Default input_hold = 1: a drive sampled at 2.5 kHz (no derivatives given) is ramped between
    samples, so the circuit sees the continuous 10 Hz sinusoid one communication step late."""
    w, dt = 2 * np.pi * 10, 4e-4
    with FmuHarness(built_fmus["piezo_lumped"]) as h:
        p = _params(h)
        u0 = h.get_vector("u_act", 8)[0]
        times, values, currents = [], [], []
        for k in range(500):
            h.set_vector("u_sig", np.full(8, NEUTRAL + 100 * np.sin(w * k * dt)))
            h.step(dt)
            times.append(h.time)
            values.append(h.get_vector("u_act", 8)[0])
            currents.append(h.get_vector("i_shunt", 8)[0])
        t = np.array(times) - dt  # one step late
        expected = _linear_response(p, t, u0, (NEUTRAL, 100.0, 0, w), (0, 0, 0, w))
        assert np.abs(np.array(values) - expected)[10:].max() / 100.0 < 3e-5  # achieved 1.0e-5
        # and the shunt current carries the capacitive current of the ramp (the secant slope) and u/R
        drive = NEUTRAL + 100 * np.sin(w * t)
        slope = 100 * (np.sin(w * t) - np.sin(w * (t - dt))) / dt
        current = (p["zeta"] * p["C"] * 1e-9 * slope + drive / (p["R"] * 1e6)) * 1e6
        assert np.abs(np.array(currents) - current)[10:].max() < 1e-3 * np.abs(current).max()


def test_nonlinear_drive_against_an_independent_integration(built_fmus):
    """The non-linear circuit under the default first-order hold (a continuous drive: CVODE keeps
    its history from step to step) against scipy's Radau on the equations of the model's
    docstring, restated here, with the same ramped drive."""
    from scipy.integrate import solve_ivp

    w, dt, n = 2 * np.pi * 10, 4e-4, 250
    samples = NEUTRAL + 100 * np.sin(w * dt * np.arange(n + 1))
    with FmuHarness(built_fmus["piezo_nonlinear"]) as h:
        p = _params(h)
        f_b, slew, k_c = h.get("bandwidth"), h.get("slew_rate"), h.get("C_voltage_coefficient")
        start = h.get_vector("u_act", 8)[0]
        values = []
        for k in range(n):
            h.set_vector("u_sig", np.full(8, samples[k]))
            h.step(dt)
            values.append(h.get_vector("u_act", 8)[0])
    cap, res, zeta, rs = p["C"] * 1e-9, p["R"] * 1e6, p["zeta"], p["Rs"]

    def drive(t):  # one step late: the ramp from the previous sample to the current one
        s = t / dt
        k = min(int(s), n - 1)
        return samples[max(k - 1, 0)] + (samples[k] - samples[max(k - 1, 0)]) * (s - k)

    def rhs(t, x):
        v_amp, u_act = x
        c_u = cap * (1 + k_c * ((u_act - NEUTRAL) / NEUTRAL) ** 2)
        return [slew * np.tanh(2 * np.pi * f_b * (drive(t) - v_amp) / slew),
                ((v_amp - u_act) / rs - u_act / res) / (zeta * c_u)]

    reference = [start]
    x = [samples[0], start]
    for k in range(n):  # piece by piece: the drive's slope jumps at every sample
        x = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, method="Radau", rtol=1e-11, atol=1e-9).y[:, -1]
        reference.append(x[1])
    assert np.abs(np.array(values) - np.array(reference[1:])).max() / 100.0 < 5e-8  # achieved 9e-9


def test_lumped_time_constant_is_the_documented_circuit_s(built_fmus):
    """The magnitudes, not only the shape: with its default parameters the circuit is the one of
    ../shared/reference/hamr_parameters.md section 6 (estimates C 15 nF, zeta 0.95, R 50 MOhm,
    Rs 1 kOhm), so after one time constant tau = zeta C (Rs || R) = 14.25 us a step is 63.2 % done,
    and it settles at R / (R + Rs) of the drive.  Numbers by hand, not read from the FMU."""
    tau = 0.95 * 15e-9 * (1e3 * 50e6 / (1e3 + 50e6))
    settled = 200.0 * 50e6 / (50e6 + 1e3)
    with FmuHarness(built_fmus["piezo_lumped"], {"input_hold": 0}) as h:
        start = h.get_vector("u_act", 8)[0]
        assert start == pytest.approx(NEUTRAL * 50e6 / (50e6 + 1e3), rel=1e-9)
        h.set_vector("u_sig", np.full(8, 200.0))
        h.step(tau)
        after_tau = h.get_vector("u_act", 8)[0]
        for _ in range(40):
            h.step(tau)
        final = h.get_vector("u_act", 8)[0]
    assert (after_tau - start) / (settled - start) == pytest.approx(1 - np.exp(-1), rel=1e-9)
    assert final == pytest.approx(settled, rel=1e-12)
