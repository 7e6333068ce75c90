"""The heuristic drives (the planner's initial guesses, the master's open-loop baseline) and the plan CSV."""

import numpy as np
import pytest

from hamr_cosim.gaits import heuristic_jump, heuristic_trot
from hamr_cosim.paths import data_dir
from hamr_cosim.planfile import read_plan_csv, write_plan_csv
from hamr_cosim.gaits.heuristic import actuator_gains


def test_voltage_gains_follow_the_actuator_orientation(model):
    gains = actuator_gains(model)
    orientation = model.description.actuator_orientation
    # Fs = orientation·C0·(Vb - 2V): raising V pushes against the orientation
    assert np.all(np.sign(gains) == -orientation)


def test_trot_reaches_the_sheet_amplitudes_within_the_drive_range(model):
    trot = heuristic_trot(10.0, knots_per_cycle=40, model=model)
    assert np.all((trot.u >= 0) & (trot.u <= 225))
    assert trot.periodic and trot.period_s == pytest.approx(0.1)
    assert trot.times_s[-1] < trot.period_s
    # leg x ≈ -14.3 × swing deflection: a 0.175 mm swing amplitude gives about ±2.5 mm at the foot
    assert np.ptp(trot.leg_x, axis=0) == pytest.approx(2 * 0.175 * 14.3, rel=0.1)
    # diagonal pairs in phase, the other pair half a cycle apart (FL=RR, RL=FR)
    assert np.allclose(trot.leg_x[:, 0], trot.leg_x[:, 3], atol=0.3)  # the transmission is mildly nonlinear and front/rear mirror it
    assert np.allclose(trot.leg_x[:, 1], trot.leg_x[:, 2], atol=0.3)  # the transmission is mildly nonlinear and front/rear mirror it
    assert np.corrcoef(trot.leg_x[:, 0], trot.leg_x[:, 1])[0, 1] < -0.95


def test_trot_feet_are_down_while_they_move_backward(model):
    trot = heuristic_trot(2.0, knots_per_cycle=40, model=model)
    for leg in range(4):
        backward = np.diff(trot.leg_x[:, leg]) < 0
        mid_z = 0.5 * (trot.leg_z[1:, leg] + trot.leg_z[:-1, leg])
        assert mid_z[backward].mean() < mid_z[~backward].mean() - 1.0


def test_jump_pulls_the_lifts_up_then_pushes_down(model):
    jump = heuristic_jump(model=model)
    assert not jump.periodic
    assert np.all((jump.u >= 0) & (jump.u <= 225))
    z = jump.leg_z.mean(axis=1)
    assert z.max() > 1.0 and z[-1] < -1.0 and np.argmax(z) < np.argmin(z)
    assert np.allclose(jump.u[:, 0::2], model.description.neutral_voltage)


def test_plan_csv_round_trips_and_rejects_bad_arrays(tmp_path, model):
    trot = heuristic_trot(10.0, knots_per_cycle=8, model=model)
    path = trot.write_csv(tmp_path / "t.plan.csv")
    text = path.read_text().splitlines()
    assert text[0] == "# hamr-cosim plan v1" and "# periodic = 1" in text and "# period_s = 0.1" in text
    # the header row is the one fmus/PORTS.md gives the controller
    ports = (data_dir("fmus") / "PORTS.md").read_text()
    assert text[3].startswith("time_s,u_FL_swing,u_FL_lift,u_RL_swing") and f"\n{text[3]}\n" in ports
    back = read_plan_csv(path)
    assert np.allclose(back["u"], trot.u) and np.allclose(back["leg_z"], trot.leg_z) and back["period_s"] == 0.1
    with pytest.raises(ValueError, match="period_s"):
        write_plan_csv(tmp_path / "x.csv", trot.times_s, trot.u, trot.leg_x, trot.leg_z, True, 0.01)
    with pytest.raises(ValueError, match="u \\(N, 8\\)"):
        write_plan_csv(tmp_path / "x.csv", trot.times_s, trot.u[:, :4], trot.leg_x, trot.leg_z, True, 0.1)


@pytest.mark.parametrize("option", ["swing_amplitude_mm", "lift_amplitude_mm"])
def test_amplitudes_past_the_actuators_travel_are_refused(model, option):
    """+-0.3 mm (the URDF's actuator joint limits): beyond it the legs' loops cannot close."""
    with pytest.raises(ValueError, match=f"{option} = 0.41 mm is outside the actuators' travel of 0..0.3 mm"):
        heuristic_trot(10.0, model=model, **{option: 0.41})
