"""The encoder's H(x, z) table (eq. 19) from the model's inverse kinematics, in the PORTS.md format."""

import numpy as np

from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.model.legtable import leg_table, read_leg_table, write_leg_table


def test_leg_table_matches_the_model_and_the_committed_file(model, tmp_path):
    table = leg_table(model)
    assert table["H"].shape == (4, 21, 21, 2, 2)
    assert table["residual"] < 1e-9
    # near the neutral pose the transmission is the decoupled ~14 mm/mm of the sheet; rear legs mirror x
    centre = table["H"][:, 10, 10]
    assert np.allclose(np.abs(centre[:, 0, 0]), 14.3, rtol=0.05)
    assert np.all(np.abs(centre[:, 0, 1]) < 0.5) and np.all(np.abs(centre[:, 1, 0]) < 0.5)
    assert np.all(centre[:, 1, 1] > 12)
    assert np.sign(centre[:, 0, 0]).tolist() == [-1, 1, -1, 1]
    path = write_leg_table(tmp_path / "t.legtable.csv", table)
    lines = path.read_text().splitlines()
    assert lines[0] == "# hamr-cosim leg table v1"
    assert lines[1] == "leg,x_mm,z_mm,H_x_swing,H_x_lift,H_z_swing,H_z_lift"
    rows = read_leg_table(path)
    assert rows.shape == (4 * 21 * 21, 7)
    assert rows[0, 1] == -3 and rows[0, 2] == -1.5 and rows[1, 1] > rows[0, 1]  # x varies fastest
    committed = SCENARIO_DIR / "plans" / "hamr_vi.legtable.csv"
    assert np.allclose(read_leg_table(committed), rows, atol=1e-8), "re-run `hamr-cosim legtable`"


def test_the_encoder_packs_the_committed_table_and_refuses_a_stale_one(model, tmp_path):
    """The encoder FMU's resources/legtable.csv is the committed file's bytes (a rebuild gives the
    same FMU); a table that no longer matches the model (one H entry off by 1e-6) stops the build."""
    import pytest

    from hamr_cosim.model.legtable import packed_leg_table

    committed = SCENARIO_DIR / "plans" / "hamr_vi.legtable.csv"
    assert packed_leg_table(model, committed) == committed.read_bytes()
    lines = committed.read_text().splitlines()
    fields = lines[2 + 220].split(",")  # leg 1 at the grid's centre (x = 0, z = 0.75 mm)
    assert (float(fields[1]), float(fields[2])) == (0.0, 0.75)
    fields[3] = repr(float(fields[3]) + 1e-6)
    stale = tmp_path / "stale.legtable.csv"
    stale.write_text("\n".join([*lines[:222], ",".join(fields), *lines[223:]]) + "\n")
    with pytest.raises(ValueError, match="stale.*hamr-cosim legtable"):
        packed_leg_table(model, stale)
    with pytest.raises(FileNotFoundError, match="hamr-cosim legtable"):
        packed_leg_table(model, tmp_path / "missing.legtable.csv")
