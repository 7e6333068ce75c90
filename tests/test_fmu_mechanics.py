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
