"""The command line is a thin layer: `hamr-cosim model info --json`."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]


def test_model_info_json_is_computed_from_the_model(model):
    out = subprocess.run([*CLI, "model", "info", "--json"], check=True, capture_output=True, text=True).stdout
    info = json.loads(out)
    assert (info["n_q"], info["n_constraints"], info["n_inputs"], info["n_contacts"]) == (38, 24, 8, 4)
    assert info["constraint_rank"] == 24
    assert info["mass_g"] == pytest.approx(model.description.total_mass)
    assert info["com_height_mm"] == pytest.approx(model.statics.standing_equilibrium.com[2])
    assert info["stride_max_mm"] == pytest.approx(max(model.statics.stride().values()))


def test_model_info_with_a_broken_sidecar_names_it(tmp_path):
    bad = tmp_path / "robot.toml"
    bad.write_text("[model]\nurdf = 3\n")
    result = subprocess.run([*CLI, "model", "info", "--sidecar", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert str(bad) in result.stderr and "Traceback" not in result.stderr
