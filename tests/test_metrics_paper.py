"""The paper's metrics on synthetic signals whose answers are known in closed form."""

import numpy as np
import pytest

from hamr_cosim import metrics as m


def test_mm_per_cycle_ignores_the_wiggle_within_a_cycle_and_the_ramp_cycles():
    f, T = 10.0, 0.1
    t = np.arange(0, 1.5 + 1e-12, 0.0004)
    # 1 mm/cycle during a two-cycle ramp, then 5 mm per cycle, plus a wiggle with no net travel
    x = np.where(t < 2 * T, 1.0 * t / T, 2.0 + 5.0 * (t - 2 * T) / T) + 0.7 * np.sin(2 * np.pi * t / T)
    d = m.per_cycle_displacement(t, x, f)
    assert len(d) == 15
    assert d[:2] == pytest.approx(1.0, abs=1e-9)
    assert d[2:] == pytest.approx(5.0, abs=1e-9)
    assert m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=3) == pytest.approx(5.0, abs=1e-9)
    assert m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=0) != pytest.approx(5.0, abs=1e-3)
    assert np.isnan(m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=20))


def test_mean_velocity_leaves_out_exactly_the_ramp_cycles():
    """Cycles that all advance differently (1, 3, 4, 6, 8, 10 mm), so leaving out one cycle too
    many or too few changes the answer: by hand, skipping 2 gives (4 + 6 + 8 + 10) / 4 = 7,
    skipping 1 gives 31 / 5 = 6.2, skipping none 32 / 6."""
    f, T = 10.0, 0.1
    t = np.arange(0, 0.6 + 1e-12, 0.0004)
    edges = np.cumsum([0.0, 1, 3, 4, 6, 8, 10])
    x = np.interp(t, np.arange(7) * T, edges) + 0.4 * np.sin(2 * np.pi * t / T)
    assert m.per_cycle_displacement(t, x, f) == pytest.approx([1, 3, 4, 6, 8, 10], abs=1e-9)
    assert m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=2) == pytest.approx(7.0, abs=1e-9)
    assert m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=1) == pytest.approx(6.2, abs=1e-9)
    assert m.mean_velocity_mm_per_cycle(t, x, f, skip_cycles=0) == pytest.approx(32 / 6, abs=1e-9)


def test_slip_of_eq_23_is_backward_foot_travel_over_body_travel():
    # Body at v; each foot slides backwards at s during stance (half the cycle) and swings forward
    # the rest: per cycle it travels s T/2 backwards while the body advances v T -> s̄ = s / (2 v).
    v, s, T = 40.0, 10.0, 0.1
    t = np.linspace(0, 1.0, 10001)
    phase = (t % T) / T
    stance = phase < 0.5
    dt = np.diff(t, prepend=0)
    vel = np.where(stance, -s, 2 * v + s)  # forward swing speed keeps the foot with the body on average
    feet = np.stack([np.cumsum(vel * dt) + k for k in range(4)], axis=1)
    body = v * t
    assert m.normalised_slip(t, feet, body) == pytest.approx(s / (2 * v), rel=2e-3)
    assert m.normalised_slip(t, np.stack([body] * 4, axis=1), body) == 0.0  # feet never go backwards
    assert np.isnan(m.normalised_slip(t, feet, -body))  # no forward travel: undefined, not a number
    assert np.isnan(m.normalised_slip(t, feet, body, t0=2.0))  # an empty interval


def test_jump_apex_and_height_above_the_start():
    t = np.linspace(0, 0.3, 3001)
    z = 12.0 + np.where(t < 0.1, 9.65 * np.sin(np.pi * t / 0.1), 0.0)
    j = m.jump_metrics(t, z)
    assert j["apex_mm"] == pytest.approx(21.65, abs=1e-6)
    assert j["height_mm"] == pytest.approx(9.65, abs=1e-6)
    assert j["apex_time_s"] == pytest.approx(0.05, abs=1e-4)


def test_rms_tracking_errors_between_planned_true_and_estimated():
    n = 500
    planned = np.zeros((n, 4, 2))
    true = planned + np.array([3.0, 4.0])  # every leg off by (3, 4) mm: 5 mm
    est = true.copy()
    est[:, 2, 0] += np.where(np.arange(n) % 2, 1.0, -1.0)  # leg 3's estimate off by ±1 mm in x
    e = m.tracking_errors(planned, true, est)
    assert e["planned_vs_true"]["rms_mm"] == pytest.approx(5.0)
    assert e["true_vs_estimated"]["per_leg_mm"] == pytest.approx([0, 0, 1, 0])
    assert e["true_vs_estimated"]["rms_mm"] == pytest.approx(0.5)
    assert set(m.tracking_errors(planned, true, None)) == {"planned_vs_true"}


def test_drive_energy_is_the_integral_of_u_times_i():
    t = np.linspace(0, 2.0, 4001)
    u = np.full((len(t), 8), 100.0)
    i = np.full((len(t), 8), 1e-3)
    assert m.drive_energy(t, u, i) == pytest.approx(8 * 100 * 1e-3 * 2.0)
    w = 2 * np.pi * 10
    u1, i1 = 200 * np.sin(w * t), 2e-3 * np.sin(w * t)  # in phase: mean power U I / 2
    assert m.drive_energy(t, u1, i1) == pytest.approx(200 * 2e-3 / 2 * 2.0, rel=1e-4)


def test_velocity_along_the_heading_of_a_robot_walking_at_an_angle():
    """A robot walking straight at 30 deg to world x, 6 mm per cycle along its heading, with a
    +-5 deg yaw wiggle each cycle: world x shows 6 cos 30 = 5.196, the heading 6 exactly."""
    f, T = 10.0, 0.1
    t = np.arange(0, 1.0 + 1e-12, 0.0002)
    heading = np.radians(30.0)
    s = 6.0 * t / T
    x, y = s * np.cos(heading), s * np.sin(heading)
    yaw = heading + np.radians(5.0) * np.sin(2 * np.pi * t / T)
    along = m.per_cycle_heading_displacement(t, x, y, yaw, f)
    assert along == pytest.approx(6.0, abs=1e-3)
    assert m.per_cycle_displacement(t, x, f) == pytest.approx(6.0 * np.cos(heading), abs=1e-9)
    assert m.yaw_drift_deg(t, yaw, f) == pytest.approx(0.0, abs=1e-6)  # the wiggle is not drift


def test_yaw_drift_is_the_turn_of_the_cycle_mean_heading():
    f, T = 10.0, 0.1
    t = np.arange(0, 1.5 + 1e-12, 0.0004)
    yaw = np.radians(2.0) * t / T + np.radians(3.0) * np.sin(2 * np.pi * t / T)  # 2 deg per cycle
    assert m.yaw_drift_deg(t, yaw, f, skip_cycles=2) == pytest.approx(2.0 * 12, abs=1e-6)  # cycles 3 .. 15
    wrapped = np.angle(np.exp(1j * (np.pi - 0.1 + np.radians(2.0) * t / T)))  # crosses +-180 deg
    assert m.yaw_drift_deg(t, wrapped, f) == pytest.approx(2.0 * 14, abs=1e-6)
    assert np.isnan(m.yaw_drift_deg(t, yaw, f, skip_cycles=40))


def test_tilt_and_average_input_power():
    t = np.linspace(0, 1.0, 2001)
    roll, pitch = np.radians(10.0) * np.sin(t), np.radians(-50.0) * t
    assert m.max_tilt_deg(roll, pitch) == pytest.approx(50.0)
    u = np.full((len(t), 8), 100.0)
    i = np.where(t[:, None] < 0.5, 0.0, 1e-3) * np.ones((1, 8))  # the drive draws power only from 0.5 s
    assert m.average_input_power(t, u, i, t0=0.5) == pytest.approx(8 * 100 * 1e-3, rel=1e-3)
    assert m.average_input_power(t, u, i) == pytest.approx(8 * 100 * 1e-3 / 2, rel=2e-3)


def _blocks(n, seed=3):
    """Uneven block boundaries over n samples, as the master's flushes and a file's row groups cut them."""
    cuts = np.sort(np.random.default_rng(seed).choice(np.arange(1, n), size=40, replace=False))
    return list(zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [n]])))


def test_the_accumulators_fed_in_blocks_give_the_closed_form_answers():
    """The same closed forms as above, the signals fed in 41 uneven blocks (some cutting a cycle
    edge or a wrap of the yaw): a trial's metrics do not depend on how its rows arrive."""
    f, T = 10.0, 0.1
    t = np.arange(0, 1.5 + 1e-12, 0.0004)
    x = np.where(t < 2 * T, 1.0 * t / T, 2.0 + 5.0 * (t - 2 * T) / T) + 0.7 * np.sin(2 * np.pi * t / T)
    yaw = np.angle(np.exp(1j * (np.pi - 0.1 + np.radians(2.0) * t / T + np.radians(3.0) * np.sin(2 * np.pi * t / T))))
    z = 12.0 + np.where((t > 0.4) & (t < 0.5), 9.65 * np.sin(np.pi * (t - 0.4) / 0.1), 0.0)
    u, i = np.full((len(t), 8), 100.0), np.where(t[:, None] < 0.5, 0.0, 1e-3) * np.ones((1, 8))
    edges, means = m.CycleSamples(f), m.CycleMeans(f, unwrap=True)
    jump, energy, steady = m.Jump(), m.Energy(), m.Energy(0.5)
    for a, b in _blocks(len(t)):
        edges.add(t[a:b], x[a:b])
        means.add(t[a:b], yaw[a:b])
        jump.add(t[a:b], z[a:b])
        energy.add(t[a:b], u[a:b], i[a:b])
        steady.add(t[a:b], u[a:b], i[a:b])
    d = np.diff(edges.values()[:, 0])
    assert len(d) == 15 and d[:2] == pytest.approx(1.0, abs=1e-9) and d[2:] == pytest.approx(5.0, abs=1e-9)
    assert m.yaw_drift(means.means()) == pytest.approx(2.0 * 14, abs=1e-6)  # the 3 deg wiggle averages out
    assert jump.result() == pytest.approx({"apex_mm": 21.65, "height_mm": 9.65, "apex_time_s": 0.45}, abs=1e-4)
    assert energy.energy == pytest.approx(8 * 100 * 1e-3 * 1.0, rel=1e-3)  # 0.8 W over the last second
    assert m.average_power(steady, 0.0) == pytest.approx(0.8, rel=1e-3)


def test_slip_and_tracking_fed_in_blocks():
    v, s, T = 40.0, 10.0, 0.1
    t = np.linspace(0, 1.0, 10001)
    stance = (t % T) / T < 0.5
    vel = np.where(stance, -s, 2 * v + s)
    feet = np.stack([np.cumsum(vel * np.diff(t, prepend=0)) + k for k in range(4)], axis=1)
    planned = np.zeros((len(t), 4, 2))
    true = planned + np.array([3.0, 4.0])
    slip, tracking = m.Slip(t0=0.2), m.Tracking()
    for a, b in _blocks(len(t)):
        slip.add(t[a:b], feet[a:b], v * t[a:b])
        tracking.add(planned[a:b], true[a:b], None)
    assert slip.result() == pytest.approx(s / (2 * v), rel=2e-3)
    assert tracking.result()["planned_vs_true"]["rms_mm"] == pytest.approx(5.0)


def test_slip_averages_four_distinct_feet():
    """Eq. 23 sums over the four legs and divides by 4: feet that slide backwards at different
    speeds (a trot, diagonal pairs half a cycle apart) give the mean of their own slips. By hand:
    foot i slides back at s_i for half of each cycle, s̄_i = s_i / (2 v) = (2, 6, 10, 22) / 80,
    so s̄ = 10 / 80 = 0.125 (foot 1 alone: 0.025, the worst foot: 0.275)."""
    v, T = 40.0, 0.1
    slides = np.array([2.0, 6.0, 10.0, 22.0])
    t = np.linspace(0, 1.0, 10001)
    dt = np.diff(t, prepend=0)
    feet = []
    for s, shift in zip(slides, (0.0, 0.5, 0.5, 0.0)):  # FL, RL, FR, RR: FL+RR against RL+FR
        stance = ((t / T + shift) % 1.0) < 0.5
        feet.append(np.cumsum(np.where(stance, -s, 2 * v + s) * dt) + 3.0 * len(feet))
    feet = np.stack(feet, axis=1)
    # achieved 4e-5 (the sampled stance edges)
    assert m.normalised_slip(t, feet, v * t) == pytest.approx(0.125, rel=2e-4)
    # and in blocks, as the trials feed it
    slip = m.Slip()
    for a, b in _blocks(len(t)):
        slip.add(t[a:b], feet[a:b], v * t[a:b])
    assert slip.result() == pytest.approx(0.125, rel=2e-4)
