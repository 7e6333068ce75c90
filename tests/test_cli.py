"""The command line is a thin layer: `hamr-cosim model info --json`."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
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


def test_tune_prints_the_gains_and_writes_the_plots(tmp_path, built_fmus):
    """`hamr-cosim tune SCENARIO --out DIR`: gains and margins for the scenario's frequency and
    surface, gains.json and the PNG plots; the shipped 10 Hz gait uses those gains."""
    import tomllib

    from hamr_cosim.paths import SCENARIO_DIR

    scenario = SCENARIO_DIR / "gait-10hz-cardstock.toml"
    result = subprocess.run([*CLI, "tune", str(scenario), "--out", str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "Kp =" in result.stdout and "phase margin" in result.stdout and "10 Hz" in result.stdout
    gains = json.loads((tmp_path / "gains.json").read_text())["gains"]
    for name in ("bode.png", "step.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    shipped = tomllib.loads(scenario.read_text())["gains"]
    for dof in ("swing", "lift"):
        assert shipped[f"Kp_{dof}"] == pytest.approx(gains[dof]["Kp_V_per_mm"], rel=1e-3)
        assert shipped[f"Kd_{dof}"] == pytest.approx(gains[dof]["Kd_V_s_per_mm"], rel=1e-3)


def test_tune_refuses_to_verify_without_a_folder():
    result = subprocess.run([*CLI, "tune", "--verify"], capture_output=True, text=True)
    assert result.returncode == 2 and "--out" in result.stderr and "Traceback" not in result.stderr


def test_version_and_help_texts_that_name_toml_tables():
    """`--version` exists; "[surface]" and "[plan]" in a help text are shown, not eaten as markup."""
    from hamr_cosim import __version__

    r = subprocess.run([*CLI, "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"hamr-cosim {__version__}"
    r = subprocess.run([*CLI, "plan", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "[surface] and [plan]" in " ".join(r.stdout.split())


def test_model_info_prints_lines_not_a_dict(model):
    """The text form: one `key value` line each; the transmission ratios (a table) on lines of
    their own, to 4 digits, the same numbers as --json."""
    text = subprocess.run([*CLI, "model", "info"], check=True, capture_output=True, text=True).stdout
    info = json.loads(subprocess.run([*CLI, "model", "info", "--json"], check=True, capture_output=True, text=True).stdout)
    assert "{" not in text and "'" not in text
    lines = {line.split()[0]: line.split()[1:] for line in text.splitlines()[1:]}
    assert lines["transmission_mm_per_mm"] == []  # a heading: its ratios follow, indented
    for key, ratio in info["transmission_mm_per_mm"].items():
        assert float(lines[key][0]) == pytest.approx(ratio, rel=1e-3)
    assert float(lines["mass_g"][0]) == pytest.approx(info["mass_g"], rel=1e-3)


def test_build_fmus_keeps_an_up_to_date_fmu_unless_forced(tmp_path):
    fmu = tmp_path / "mocap.fmu"
    build = [*CLI, "build-fmus", "--only", "mocap", "--out", str(tmp_path)]
    subprocess.run(build, check=True, capture_output=True)
    first = fmu.stat().st_mtime_ns
    subprocess.run(build, check=True, capture_output=True)
    assert fmu.stat().st_mtime_ns == first  # same GUID: kept
    subprocess.run([*build, "--force"], check=True, capture_output=True)
    assert fmu.stat().st_mtime_ns != first  # rebuilt


def test_legtable_does_not_overwrite_the_committed_table_by_default(tmp_path):
    from hamr_cosim.paths import SCENARIO_DIR

    committed = SCENARIO_DIR / "plans" / "hamr_vi.legtable.csv"
    before = (committed.read_bytes(), committed.stat().st_mtime_ns)
    r = subprocess.run([*CLI, "legtable"], capture_output=True, text=True)
    assert r.returncode == 2 and "--out" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
    out = tmp_path / "t.legtable.csv"
    r = subprocess.run([*CLI, "legtable", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (committed.read_bytes(), committed.stat().st_mtime_ns) == before
    from hamr_cosim.model.legtable import read_leg_table

    # the committed table is this model's (to the 1e-8 the FMU build checks it to: the table's solver
    # changed since it was written, in the last digits only)
    assert np.allclose(read_leg_table(out), read_leg_table(committed), rtol=0, atol=1e-8)


def test_build_fmus_takes_the_fmi_version(tmp_path, built_fmus, built_fmus3):
    """`build-fmus --fmi both` puts FMI 2 in --out and FMI 3 in --out/fmi3 (here found up to date
    in a copy of the built ones: the GUIDs match); a version it does not build is one line, exit 2."""
    import shutil
    import zipfile

    (tmp_path / "fmi3").mkdir()
    shutil.copy(built_fmus["mocap"], tmp_path / "mocap.fmu")
    shutil.copy(built_fmus3["mocap"], tmp_path / "fmi3" / "mocap.fmu")
    result = subprocess.run([*CLI, "build-fmus", "--fmi", "both", "--only", "mocap", "--out", str(tmp_path)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "FMI 2.0 CS" in result.stdout and "FMI 3.0 CS" in result.stdout
    for path, version in ((tmp_path / "mocap.fmu", "2.0"), (tmp_path / "fmi3" / "mocap.fmu", "3.0")):
        with zipfile.ZipFile(path) as z:
            assert f'fmiVersion="{version}"' in z.read("modelDescription.xml").decode()
    bad = subprocess.run([*CLI, "build-fmus", "--fmi", "4", "--out", str(tmp_path)], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "--fmi 4: choose 2, 3 or both" in bad.stderr and "Traceback" not in bad.stderr
