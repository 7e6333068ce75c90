"""mocap: 500 Hz samples delivered exactly 11 ms late."""

import numpy as np
import pytest

from fmu_harness import FmuHarness


def _signal(t):
    return 3.0 * np.sin(2 * np.pi * 10 * t) + 100 * t


@pytest.mark.parametrize("dt", [5e-4, 1e-3])
def test_delay_is_exactly_11ms_at_500hz(built_fmus, dt):
    with FmuHarness(built_fmus["mocap"]) as h:
        assert h.get("rate") == 500 and h.get("latency") == pytest.approx(0.011)
        times, out = [], []
        for k in range(200):
            h.set("chassis_x", _signal(h.time))
            h.set_vector("leg_x", np.full(4, _signal(h.time)))
            h.step(dt)
            times.append(h.time)
            out.append(h.get("mocap_chassis_x"))
        times, out = np.array(times), np.array(out)
        for t, value in zip(times, out):
            if t < 0.011 - 1e-9:
                assert value == pytest.approx(_signal(0.0))  # the pre-trial sample
                continue
            sample_time = np.floor((t - 0.011) * 500 + 1e-6) / 500  # newest sample delivered by t
            assert value == pytest.approx(_signal(sample_time), abs=1e-12)
        assert h.get("sample_time") == pytest.approx(np.floor((times[-1] - 0.011) * 500 + 1e-6) / 500, abs=1e-12)
        assert h.get_vector("mocap_leg_x", 4) == pytest.approx(np.full(4, out[-1]))


def test_at_the_control_rate_the_sample_appears_at_the_next_tick(built_fmus):
    """At 2.5 kHz (0.4 ms) a sample taken at 2 ms is delivered at 13 ms and seen at 13.2 ms."""
    with FmuHarness(built_fmus["mocap"]) as h:
        seen = {}
        for k in range(60):
            h.set("chassis_z", round(h.time * 1e4))  # marks the sampling instant in 0.1 ms
            h.step(4e-4)
            seen.setdefault(h.get("mocap_chassis_z"), round(h.time * 1e4))
        assert seen[20] == 132  # sampled at 2.0 ms, visible from 13.2 ms


def test_each_sample_carries_the_time_it_was_taken(built_fmus):
    """With a 2 ms step an 11 ms latency delivers at 12 ms: the time stamp tells the real age."""
    with FmuHarness(built_fmus["mocap"]) as h:
        for _ in range(20):
            h.set("chassis_z", round(h.time * 1e4))
            h.step(2e-3)
            if h.get("sample_time") > 0:
                # the value is the one sampled at the stamped instant
                assert h.get("mocap_chassis_z") == round(h.get("sample_time") * 1e4)
        assert h.time - h.get("sample_time") == pytest.approx(0.012)


def test_noise_is_seeded(built_fmus):
    def run(seed):
        with FmuHarness(built_fmus["mocap"], {"noise_position": 0.1, "seed": seed}) as h:
            values = []
            for _ in range(100):
                h.step(1e-3)
                values.append(h.get("mocap_chassis_x"))
            return np.array(values)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert 0.05 < a[20:].std() < 0.2
