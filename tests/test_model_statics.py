"""Consistent configurations, the standing equilibrium and the stride."""

import numpy as np
import pytest

PAPER_COM_HEIGHT_MM = 12.7  # [P]: the 9.96 mm jump is 78 % of the COM height


def test_standing_equilibrium(model):
    eq = model.statics.standing_equilibrium
    weight = model.description.total_mass * 9.81e-3
    assert eq.com[2] == pytest.approx(PAPER_COM_HEIGHT_MM, rel=0.10)
    assert eq.normal_forces.sum() == pytest.approx(weight, rel=1e-9)
    assert np.all(eq.normal_forces > 0)
    np.testing.assert_allclose(eq.feet[2], 0.0, atol=1e-9)
    assert eq.constraint_residual < 1e-10
    # the legs sag under the weight: the COM is below its zero-configuration height (12.0 mm)
    zero = model.statics.touchdown_configuration()
    assert eq.com[2] < float(model.kinematics.functions["com"](zero)[2])


def test_pinned_feet_hold_the_robot_higher(model):
    sliding, pinned = model.statics.standing_equilibrium, model.statics.equilibrium(feet="stick")
    assert sliding.com[2] < pinned.com[2] < sliding.com[2] + 0.5
    assert pinned.normal_forces.sum() == pytest.approx(model.description.total_mass * 9.81e-3, rel=1e-9)


def test_stride_is_consistent_with_the_10mm_per_cycle_goal(model):
    """[P] Sec. III-A: the 10 mm goal is 'slightly less than twice the maximum swing displacement'."""
    stride = model.statics.stride()
    assert set(stride) == {"FL", "RL", "FR", "RR"}
    longest = max(stride.values())
    assert 10.0 < 2 * longest < 15.0
    assert np.ptp(list(stride.values())) < 1e-6  # mirror-symmetric legs


def test_unknown_equilibrium_mode(model):
    with pytest.raises(ValueError, match="slide"):
        model.statics.equilibrium(feet="glue")
