"""Symbolic kinematics: loop constraints, feet, the leg map f and its Jacobian H (eq. 19)."""

import numpy as np
import pytest


def test_dimensions(model):
    kin = model.kinematics
    assert kin.n_q == 38
    assert kin.n_constraints == 24
    assert model.dynamics.u.numel() == 8
    assert kin.contact_distance.numel() == 4
    assert kin.functions["D"].size_out(0) == (8, 38)


def test_zero_configuration_closes_loops_and_matches_published_feet(model):
    q = np.zeros(38)
    assert np.abs(np.asarray(model.kinematics.functions["c"](q))).max() < 1e-12
    feet = np.asarray(model.kinematics.functions["feet"](q))
    # parameter sheet: feet at (+-12.7547, +-17.37, -12.54) in the chassis frame
    expected_x = [12.7547, -12.7547, 12.7547, -12.7547]
    expected_y = [17.37, 17.37, -17.37, -17.37]
    np.testing.assert_allclose(feet[0], expected_x, atol=1e-9)
    np.testing.assert_allclose(feet[1], expected_y, atol=1e-9)
    np.testing.assert_allclose(feet[2], -12.54, atol=1e-9)


def test_constraint_jacobian_full_rank_and_solve_closes_loops(model, rng):
    statics, kin = model.statics, model.kinematics
    for _ in range(20):
        deflection = rng.uniform(-0.3, 0.3, 8)
        pose = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-0.5, 0.5, 3)])
        q = statics.consistent_configuration(deflection, chassis_pose=pose)
        assert np.abs(np.asarray(kin.functions["c"](q))).max() < 1e-10
        C = np.asarray(kin.functions["C"](q))
        assert np.linalg.matrix_rank(C, tol=1e-9) == 24
        # the loops close on the dependent coordinates: dc/dq_dependent is invertible
        assert np.linalg.matrix_rank(C[:, statics.dependent_index], tol=1e-9) == 24
        np.testing.assert_allclose(q[statics.actuator_index], deflection)


def test_out_of_range_deflection_is_a_clear_error(model):
    from hamr_cosim.model.configuration import ConfigurationError

    with pytest.raises(ConfigurationError, match="0.3 mm"):
        model.statics.consistent_configuration(np.full(8, 5.0))


def test_leg_sweep_keeps_constraints_and_moves_the_foot_plausibly(model):
    """Drive each FL actuator through its range: leg x follows swing, leg z follows lift.

    The lift sweep stops at +-0.2 mm: further down the leg passes under the hip (the hip-to-foot
    vector is splayed 30 deg, and -0.3 mm of lift rotates it by about 30 deg), so leg z turns back.
    """
    statics, kin = model.statics, model.kinematics
    for actuator, axis, ratio, limit in ((0, 0, -14.3, 0.3), (1, 2, 13.2, 0.2)):  # sheet's small-signal ratios
        sweep = np.linspace(-limit, limit, 13)
        legs = []
        for s in sweep:
            deflection = np.zeros(8)
            deflection[actuator] = s
            q = statics.consistent_configuration(deflection)
            assert np.abs(np.asarray(kin.functions["c"](q))).max() < 1e-10
            legs.append(np.asarray(kin.functions["leg_position"](q))[:, 0])
        legs = np.asarray(legs)
        motion = legs[:, axis]
        assert np.all(np.sign(np.diff(motion)) == np.sign(ratio)), "leg motion is monotonic in the actuator"
        slope = np.gradient(motion, sweep)[len(sweep) // 2]
        assert slope == pytest.approx(ratio, rel=0.03)
        assert 3.0 < np.ptp(motion) < 10.0  # mm over the range
    # the parameter sheet's large-signal figures (numerical loop-closure solve of the [U] kinematics)
    for deflection, axis, expected in ((0.175, 0, -2.41), (-0.175, 0, 2.61), (0.2, 2, 3.27), (-0.2, 2, -1.86)):
        d = np.zeros(8)
        d[0 if axis == 0 else 1] = deflection
        leg = np.asarray(kin.functions["leg_position"](statics.consistent_configuration(d)))[:, 0]
        assert leg[axis] == pytest.approx(expected, abs=0.05)


def test_H_is_the_derivative_of_the_leg_map_on_the_constraint_manifold(model, rng):
    statics, kin = model.statics, model.kinematics
    deflection = rng.uniform(-0.2, 0.2, 8)
    q = statics.consistent_configuration(deflection)
    H = np.asarray(kin.functions["H"](q)).reshape(4, 3, 2)
    eps = 1e-6
    for a in range(8):
        dp, dm = deflection.copy(), deflection.copy()
        dp[a] += eps
        dm[a] -= eps
        fd = (np.asarray(kin.functions["leg_position"](statics.consistent_configuration(dp, guess=q)))
              - np.asarray(kin.functions["leg_position"](statics.consistent_configuration(dm, guess=q)))) / (2 * eps)
        leg, dof = divmod(a, 2)
        np.testing.assert_allclose(H[leg][:, dof], fd[:, leg], atol=1e-5)


def test_mirrored_legs_mirror_the_motion(model, rng):
    statics, kin = model.statics, model.kinematics
    deflection = np.tile(rng.uniform(-0.2, 0.2, 2), 4)  # the same deflections on every leg
    legs = np.asarray(kin.functions["leg_position"](statics.consistent_configuration(deflection)))
    for k, leg in enumerate(model.description.leg_names):
        np.testing.assert_allclose(legs[:, k], model.description.mirror(leg) * legs[:, 0], atol=1e-9)


def test_contact_functions_follow_the_chassis(model):
    kin = model.kinematics
    q = np.zeros(38)
    q[2] = 20.0
    np.testing.assert_allclose(np.asarray(kin.functions["phi"](q)).ravel(), 20.0 - 12.54, atol=1e-9)
    q[4] = 0.1  # pitch nose down: the front feet go down... (positive pitch about +y lowers +x)
    phi = np.asarray(kin.functions["phi"](q)).ravel()
    assert phi[0] < phi[1] and phi[2] < phi[3]
    D = np.asarray(kin.functions["D"](np.zeros(38)))
    # chassis translation moves every foot one-to-one in x and y
    np.testing.assert_allclose(D[0::2, 0], 1.0)
    np.testing.assert_allclose(D[1::2, 1], 1.0)
    np.testing.assert_allclose(D[:, 2], 0.0)


def test_many_frames_close_as_one_does_and_out_of_range_frames_are_marked(model, rng):
    """`consistent_configurations` (the recording's batch) gives each frame's
    `consistent_configuration`, and marks the frame whose deflections no loop closes."""
    statics = model.statics
    deflections = rng.uniform(-0.25, 0.25, (5, 8))
    poses = np.concatenate([rng.uniform(-5, 5, (5, 3)), rng.uniform(-0.3, 0.3, (5, 3))], axis=1)
    deflections[3] = 5.0  # 17 x the actuators' +-0.3 mm travel
    Q, closed = statics.consistent_configurations(deflections, poses)
    assert closed.tolist() == [True, True, True, False, True]
    for i in (0, 1, 2, 4):
        np.testing.assert_allclose(Q[i], statics.consistent_configuration(deflections[i], poses[i]), atol=1e-12)


def test_inverse_leg_map_inverts_the_leg_map_at_the_sheets_transmission(model):
    """Legs placed by `configuration_from_legs`: loops closed, legs where asked, and the actuator
    deflections the sheet's small-signal ratios predict (swing 14.3, lift 13.2 mm/mm, front legs'
    x reversed: [S] section 4), and the same q as the forward map from those deflections."""
    from hamr_cosim.model.configuration import ConfigurationError

    statics, kin = model.statics, model.kinematics
    leg_x = np.array([-0.143, 0.143, -0.143, 0.143])  # 10 um of swing deflection on every leg
    leg_z = np.full(4, 0.132)  # 10 um of lift deflection
    q = statics.configuration_from_legs(leg_x, leg_z, chassis_pose=[1.0, 2.0, 12.0, 0.01, 0.02, 0.03])
    assert np.abs(np.asarray(kin.functions["c"](q))).max() < 1e-10
    legs = np.asarray(kin.functions["leg_position"](q))
    np.testing.assert_allclose(legs[0], leg_x, atol=1e-10)
    np.testing.assert_allclose(legs[2], leg_z, atol=1e-10)
    np.testing.assert_allclose(q[:6], [1.0, 2.0, 12.0, 0.01, 0.02, 0.03])
    deflections = q[statics.actuator_index]
    np.testing.assert_allclose(np.abs(deflections), 0.01, rtol=0.05)
    forward = statics.consistent_configuration(deflections, chassis_pose=q[:6], guess=q)
    np.testing.assert_allclose(forward, q, atol=1e-9)
    with pytest.raises(ConfigurationError, match="workspace"):
        statics.configuration_from_legs(np.full(4, 40.0), np.zeros(4))  # 40 mm: further than a leg reaches


def test_inverse_leg_map_of_many_frames_is_the_frame_by_frame_continuation(model, rng):
    """`configurations_from_legs` (one call, each frame from the one before) gives the q of
    `configuration_from_legs` frame by frame, and marks the frame no configuration reaches."""
    statics = model.statics
    phase = np.linspace(0, 2 * np.pi, 12)[:, None] + np.arange(4) * np.pi / 2
    leg_x, leg_z = 0.3 * np.sin(phase), 0.2 * np.cos(phase)
    poses = np.concatenate([rng.uniform(-5, 5, (12, 3)), rng.uniform(-0.3, 0.3, (12, 3))], axis=1)
    leg_x[11] = 40.0  # further than a leg reaches
    Q, solved = statics.configurations_from_legs(leg_x, leg_z, poses)
    assert solved.tolist() == [True] * 11 + [False]
    guess = None
    for i in range(11):
        guess = statics.configuration_from_legs(leg_x[i], leg_z[i], poses[i], guess=guess)
        np.testing.assert_allclose(Q[i], guess, atol=1e-11)
