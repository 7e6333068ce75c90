"""The robot's sagittal mirror symmetry: the maps the trot layout uses, checked on the model's own
functions at generic states, and the one place the robot is not symmetric."""

import shutil

import numpy as np
import pytest

from hamr_cosim.model.symmetry import mirror, symmetry_defect


def _random_state(model, seed=3):
    rng = np.random.default_rng(seed)
    q = model.statics.standing_equilibrium.q + 0.05 * rng.standard_normal(model.description.n_q)
    return q, 0.1 * rng.standard_normal(model.description.n_q), rng.uniform(0, 225, 8)


def test_mirror_maps_feet_markers_and_loops(model):
    m = mirror(model)
    kin = model.kinematics.functions
    q, _, _ = _random_state(model)
    reflect = np.diag([1.0, -1.0, 1.0])
    for name in ("feet", "markers"):
        a, b = np.asarray(kin[name](q)), np.asarray(kin[name](m.q(q)))
        np.testing.assert_allclose(b, reflect @ a[:, m.foot_perm], atol=1e-12)  # foot j of the mirror is the partner's, y negated
    np.testing.assert_allclose(np.asarray(kin["c"](m.q(q))).ravel(), m.lam(np.asarray(kin["c"](q)).ravel()), atol=1e-12)
    assert sorted(m.foot_perm.tolist()) == [0, 1, 2, 3] and m.foot_perm.tolist() == [2, 3, 0, 1]  # FL<->FR, RL<->RR
    # maps are involutions
    np.testing.assert_array_equal(m.q(m.q(q)), q)
    u = np.arange(8.0)
    np.testing.assert_array_equal(m.u(m.u(u)), u)


def test_mirror_of_forces_and_directions(model):
    m = mirror(model)
    q, qd, u = _random_state(model)
    force = np.asarray(model.dynamics.functions["F_ext"](q, qd, u)).ravel()
    mirrored = np.asarray(model.dynamics.functions["F_ext"](m.q(q), m.q(qd), m.u(u))).ravel()
    np.testing.assert_allclose(mirrored, m.q(force), atol=1e-14)
    # friction directions +x, +y, -x, -y per foot: the mirror swaps +y and -y
    beta = np.arange(16.0)
    assert m.directions(beta)[8:12].tolist() == [0.0, 3.0, 2.0, 1.0]
    b = np.arange(8.0)
    assert m.tangential(b).tolist() == [4.0, -5.0, 6.0, -7.0, 0.0, -1.0, 2.0, -3.0]


def test_only_the_chassis_products_of_inertia_break_the_symmetry(model, tmp_path):
    """[U]'s chassis has Ixy = 8.7e-4 and Iyz = -3.2e-3 g mm^2: zeroed, the Lagrangian is mirror
    symmetric to round-off; as published it differs by ~1e-5 of L at the sampled states."""
    from hamr_cosim.model import load_model
    from hamr_cosim.paths import ROBOT_DIR

    defect = symmetry_defect(model)
    assert defect["external_force"] == 0.0 and defect["foot_height"] == 0.0
    assert 1e-7 < defect["lagrangian"] < 1e-4
    folder = tmp_path / "hamr_vi"
    shutil.copytree(ROBOT_DIR, folder)
    urdf = folder / "hamr_vi.urdf"
    text = urdf.read_text()
    assert 'ixy="0.00087"' in text and 'iyz="-0.0032"' in text
    urdf.write_text(text.replace('ixy="0.00087"', 'ixy="0"').replace('iyz="-0.0032"', 'iyz="0"'))
    symmetric = load_model(folder / "hamr_vi.toml")
    assert symmetry_defect(symmetric)["lagrangian"] < 1e-13


def test_a_leg_without_a_mirror_partner_is_refused(model, monkeypatch):
    from hamr_cosim.model import symmetry

    monkeypatch.setattr(model.description.sidecar.legs, "mirror", {**model.description.sidecar.legs.mirror,
                                                                      "FR": [1, 1, 1]})
    with pytest.raises(symmetry.SymmetryError, match="mirror partner"):
        symmetry._build_mirror(model)
