"""Scenario [plan]/[surface] validation: strict, one clear message naming the file, the key and the fix."""

import subprocess
import sys
from pathlib import Path

import pytest

from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.planner.spec import PlanSpec, ScenarioError, load_scenario

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
GAIT = """name = "g"
duration_cycles = 15
[surface]
mu = 0.51
[plan]
behaviour = "gait"
frequency_hz = 10
[fmus.piezo_drive]
fmu = "fmus/build/piezo_lumped.fmu"
[[connections]]
from = "controller.u_sig"
to = ["piezo_drive.u_sig"]
"""


def _write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_every_committed_planning_scenario_validates():
    planned = [p for p in SCENARIO_DIR.glob("*.toml") if 'source = "planned"' in p.read_text()]
    names = {load_scenario(p).name for p in planned}
    gaits = {f"gait-{f}hz-{s}" for f in (2, 10, 30) for s in ("teflon", "cardstock", "sandpaper")}
    assert gaits | {"jump-cardstock"} <= names


def test_every_planned_scenario_plays_its_committed_plan(model):
    """`run` re-plans only when the problem changed: each shipped planned scenario finds its
    committed plan (a schema key added later with a None default, such as lift_mm, is no change)."""
    from hamr_cosim.planner.api import committed_plan

    planned = [p for p in SCENARIO_DIR.glob("*.toml") if 'source = "planned"' in p.read_text()]
    assert planned
    refused = [p.name for p in planned if committed_plan(load_scenario(p), model) is None]
    assert not refused


def test_master_tables_are_ignored_and_defaults_filled(tmp_path):
    scenario = load_scenario(_write(tmp_path, GAIT))
    assert scenario.plan.frequency_hz == 10 and scenario.plan.knots == 30 and scenario.plan.weights.alpha == 100
    assert scenario.surface.mu == 0.51


@pytest.mark.parametrize(
    ("edit", "key", "fix"),
    [
        (("frequency_hz = 10", "frequency_hz = 10\nknotz = 3"), "plan.knotz", "knots"),
        (("mu = 0.51", "mu = 0.51\nfriction = 1"), "surface.friction", "mu"),
        (("frequency_hz = 10", 'frequency_hz = "fast"'), "plan.frequency_hz", "fix the value"),
        (("frequency_hz = 10", "frequency_hz = 5000"), "plan.frequency_hz", "choose a frequency between"),
        (("frequency_hz = 10", "frequency_hz = -2"), "plan.frequency_hz", "fix the value"),
        (('behaviour = "gait"', 'behaviour = "hop"'), "plan.behaviour", "fix the value"),
        (("mu = 0.51", ""), "surface.mu", "add it"),
        (("frequency_hz = 10", ""), "plan.frequency_hz", "stride frequency"),
    ],
)
def test_bad_input_gives_one_error_with_file_key_and_fix(tmp_path, edit, key, fix):
    path = _write(tmp_path, GAIT.replace(*edit))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and key in message and fix in message
    assert message.count("\n") == 0


def test_jump_rejects_a_stride_frequency(tmp_path):
    text = GAIT.replace('behaviour = "gait"', 'behaviour = "jump"')
    with pytest.raises(ScenarioError, match="a jump has no stride frequency"):
        load_scenario(_write(tmp_path, text))


def test_plan_spec_is_reusable_by_the_master():
    spec = PlanSpec(behaviour="gait", frequency_hz=2.0, knots=20)
    assert spec.model_dump()["weights"]["Q11"] == 20.0


def test_cli_plan_reports_a_bad_scenario_without_a_traceback(tmp_path):
    path = _write(tmp_path, GAIT.replace("frequency_hz = 10", "frequency_hz = 10\nspeed = 3"))
    result = subprocess.run([*CLI, "plan", str(path)], capture_output=True, text=True)
    assert result.returncode == 2
    assert str(path) in result.stderr and "plan.speed" in result.stderr and "Traceback" not in result.stderr
