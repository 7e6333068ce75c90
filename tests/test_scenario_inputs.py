"""Every scenario input is checked before anything runs: numbers are finite and within
the bounds of scenarios/README.md, integers fit their FMI type, declared ranges hold, paths are
paths, [output] files stay in the run folder, recorded and metric signals exist. Each bad input
gives one ScenarioError naming the key (and, from the CLI, exit 2, no traceback, no run folder)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from cosim_testfmus import Var, build_test_fmu, test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import validate_scenario
from hamr_cosim.scenario import ScenarioError, load_scenario

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]


@pytest.fixture(scope="module")
def odd_fmus(tmp_path_factory):
    """FMUs a third party might ship: an Integer parameter and declared ranges; a unit with factor 0."""
    d = tmp_path_factory.mktemp("odd_fmus")
    ranged = build_test_fmu(d, "ranged", [
        Var("u", "input", "mm", 0.0, min=-1.0, max=1.0),
        Var("y", "output", "mm", deps=["u"]),
        Var("k", "parameter", "1", 2.0, min=0.0, max=10.0),
        Var("seed", "parameter", None, 0, type="Integer"),
        Var("level", "parameter", None, 1, type="Integer", min=0, max=3),
    ], interfaces=("cs",), outputs="V(y) = V(k) * V(u);")
    zero_unit = build_test_fmu(d, "zero_unit", [Var("u", "input", "mm", 0.0), Var("y", "output", "mm", deps=["u"])],
                               interfaces=("cs",), outputs="V(y) = V(u);", units={"mm": (0, 1, 0, 0, 0.0)})
    return {"ranged": ranged, "zero_unit": zero_unit}


def toy(f, **kw):
    return toy_loop_toml(f, **kw)


def with_role(f, fmu, lines=""):
    """The toy loop plus one role `x` (its input u given) playing `fmu`."""
    return toy(f) + f'[fmus.x]\nfmu = "{fmu}"\ninputs = {{ u = 0.5 }}\n{lines}\n'


def heuristic(f, options):
    return toy(f).replace("frequency_hz = 10", f'frequency_hz = 10\nsource = "heuristic"\noptions = {options}')


# (case id, scenario text from (test FMUs, odd FMUs), the key named, words the message must contain)
CASES = [
    # 1. the master step: finite, and at most 1e7 steps per trial
    ("step-tiny", lambda f, o: toy(f, extra="[master]\nstep = 1e-9"), "master.step", ["5e+08 master steps", "at most 1e+07", "master.step >="]),
    ("step-inf", lambda f, o: toy(f, extra="[master]\nstep = inf"), "master.step", ["finite number", "inf"]),
    ("step-nan", lambda f, o: toy(f, extra="[master]\nstep = nan"), "master.step", ["finite number"]),
    # 2. the start time keeps the step's resolution
    ("start-time-huge", lambda f, o: toy(f, extra="[master]\nstart_time = 1e20"), "master.start_time", ["resolves", "start_time of at most"]),
    ("start-time-inf", lambda f, o: toy(f, extra="[master]\nstart_time = inf"), "master.start_time", ["finite number"]),
    # 3. the gait frequency, and the duration it makes
    ("frequency-tiny", lambda f, o: toy(f).replace("frequency_hz = 10", "frequency_hz = 1e-300"), "plan.frequency_hz", ["greater than or equal to 0.01"]),
    ("frequency-huge", lambda f, o: toy(f).replace("frequency_hz = 10", "frequency_hz = 1e6"), "plan.frequency_hz", ["less than or equal to 1000"]),
    ("cycles-too-long", lambda f, o: toy(f, cycles=100).replace("frequency_hz = 10", "frequency_hz = 0.01"), "duration_cycles", ["100 cycles at 0.01 Hz", "at most 3600 s"]),
    ("cycles-too-many-steps", lambda f, o: toy(f, cycles=2000, extra="[master]\nstep = 0.0001").replace("frequency_hz = 10", "frequency_hz = 1"), "master.step", ["2e+07 master steps"]),
    ("duration-s-too-long", lambda f, o: toy(f).replace("duration_cycles = 5", "duration_s = 1e300"), "duration_s", ["at most 3600 s"]),
    ("fmu-step-longer-than-trial", lambda f, o: toy(f).replace("step = 0.002", "step = 1e300"), "fmus.mocap.step", ["longer than the trial"]),
    # 4. the gains' ramp
    ("ramp-time-inf", lambda f, o: toy(f, extra="[gains]\nramp_time = inf"), "gains.ramp_time", ["finite number"]),
    ("ramp-time-longer-than-trial", lambda f, o: toy(f, extra="[gains]\nramp_time = 10.0"), "gains.ramp_time", ["longer than the trial (0.5 s)"]),
    # 5. NaN and inf anywhere (TOML's nan/inf literals)
    ("nan-parameter", lambda f, o: toy(f, circuit_lines="parameters = { Rs = nan }"), "fmus.piezo_drive.parameters.Rs", ["finite number"]),
    ("inf-in-a-parameter-list", lambda f, o: toy(f, circuit_lines="parameters = { Rs = [1.0, -inf] }"), "fmus.piezo_drive.parameters.Rs[1]", ["finite number"]),
    ("inf-input", lambda f, o: toy(f) + f'[fmus.extra]\nfmu = "{f["gain"]}"\ninputs = {{ u = inf }}\n', "fmus.extra.inputs.u", ["finite number"]),
    ("nan-in-an-input-list", lambda f, o: toy(f) + f'[fmus.extra]\nfmu = "{f["gain"]}"\ninputs = {{ u = [nan] }}\n', "fmus.extra.inputs.u[0]", ["finite number"]),
    ("nan-mu", lambda f, o: toy(f, extra="[surface]\nmu = nan"), "surface.mu", ["finite number"]),
    ("inf-gain", lambda f, o: toy(f, extra="[gains]\nKp_swing = -inf"), "gains.Kp_swing", ["finite number"]),
    ("nan-flush", lambda f, o: toy(f, extra="[output]\nflush_s = nan"), "output.flush_s", ["finite number"]),
    ("nan-tolerance", lambda f, o: toy(f, circuit_lines="tolerance = nan"), "fmus.piezo_drive.tolerance", ["finite number"]),
    ("nan-option", lambda f, o: heuristic(f, "{ swing_amplitude_mm = nan }"), "plan.options.swing_amplitude_mm", ["finite number"]),
    ("huge-int-as-real", lambda f, o: toy(f, circuit_lines="parameters = { Rs = " + "9" * 400 + " }"), "fmus.piezo_drive.parameters.Rs", ["not a finite Real"]),
    # 6. integers within their FMI type, declared ranges
    ("integer-wraps", lambda f, o: with_role(f, o["ranged"], "parameters = { seed = 4294967297 }"), "fmus.x.parameters.seed", ["4294967297", "-2147483648 ... 2147483647", "wrap"]),
    ("integer-2-64", lambda f, o: with_role(f, o["ranged"], "parameters = { seed = 18446744073709551616 }"), "fmus.x.parameters.seed", ["Integer"]),
    ("real-above-max", lambda f, o: with_role(f, o["ranged"], "parameters = { k = 11.0 }"), "fmus.x.parameters.k", ["0.0 ... 10.0"]),
    ("integer-below-min", lambda f, o: with_role(f, o["ranged"], "parameters = { level = -1 }"), "fmus.x.parameters.level", ["0 ... 3"]),
    ("input-outside-range", lambda f, o: with_role(f, o["ranged"]).replace("u = 0.5", "u = 5.0"), "fmus.x.inputs.u", ["-1.0 ... 1.0"]),
    ("constant-for-an-output", lambda f, o: toy(f) + f'[fmus.extra]\nfmu = "{f["gain"]}"\ninputs = {{ u = 1.0, y = 2.0 }}\n', "fmus.extra.inputs.y", ["is a output", "not an input"]),
    # 9. a unit that is not valid FMI
    ("unit-factor-zero", lambda f, o: with_role(f, o["zero_unit"]), "fmus.x.fmu", ["zero_unit.fmu", "unit 'mm'", "factor 0", "not valid FMI"]),
    # 10. NUL bytes in paths
    ("nul-in-fmu", lambda f, o: toy(f).replace(str(f["mocap"]), str(f["mocap"]) + "\\u0000.x"), "fmus.mocap.fmu", ["NUL"]),
    ("nul-in-plan-file", lambda f, o: toy(f).replace("frequency_hz = 10", 'frequency_hz = 10\nsource = "file"\nfile = "a\\u0000.plan.csv"'), "plan.file", ["NUL"]),
    ("nul-in-extends", lambda f, o: 'extends = "base\\u0000.toml"\n' + toy(f), "extends", ["NUL"]),
    ("nul-in-results", lambda f, o: toy(f, extra='[output]\nresults = "a\\u0000.parquet"'), "output.results", ["plain file name"]),
    ("nul-in-a-string-parameter", lambda f, o: toy(f).replace(
        f'fmu = "{f["controller"]}"', f'fmu = "{f["controller"]}"\nparameters = {{ plan_file = "a\\u0000b" }}'), "fmus.controller.parameters.plan_file", ["NUL"]),
    # 11. heuristic plan options: heuristic_trot's keywords
    ("unknown-option", lambda f, o: heuristic(f, "{ knots_per_cycles = 30 }"), "plan.options.knots_per_cycles", ["no option 'knots_per_cycles'", "did you mean 'knots_per_cycle'", "knots_per_cycle, cycles, swing_amplitude_mm, lift_amplitude_mm"]),
    ("option-wrong-type", lambda f, o: heuristic(f, "{ knots_per_cycle = 2.5 }"), "plan.options.knots_per_cycle", ["is a int", "2.5"]),
    # 12. [output] files and the run name
    ("results-outside", lambda f, o: toy(f, extra='[output]\nresults = "../x.parquet"'), "output.results", ["plain file name"]),
    ("results-absolute", lambda f, o: toy(f, extra='[output]\nresults = "/tmp/x.parquet"'), "output.results", ["plain file name"]),
    ("rrd-in-a-subfolder", lambda f, o: toy(f, extra='[output]\nrrd = "sub/trial.rrd"'), "output.rrd", ["plain file name"]),
    ("metrics-backslash", lambda f, o: toy(f, extra='[output]\nmetrics = "a\\\\m.json"'), "output.metrics", ["plain file name"]),
    ("metrics-on-the-units-file", lambda f, o: toy(f, extra='[output]\nmetrics = "results.columns.json"'), "output.metrics", ["the units of the CSV export"]),
    ("metrics-on-the-plan", lambda f, o: toy(f, extra='[output]\nmetrics = "plan.plan.json"'), "output.metrics", ["the run's plan"]),
    ("results-as-csv", lambda f, o: toy(f, extra='[output]\nresults = "results.csv"'), "output.results", ["parquet"]),
    ("name-dot-dot", lambda f, o: toy(f, name=".."), "name", ["not starting with a dot"]),
    ("name-dot", lambda f, o: toy(f, name="."), "name", ["not starting with a dot"]),
    ("name-hidden", lambda f, o: toy(f, name=".toy"), "name", ["not starting with a dot"]),
    ("name-too-long", lambda f, o: toy(f, name="a" * 300), "name", ["at most 128 characters"]),
    ("results-too-long", lambda f, o: toy(f, extra=f'[output]\nresults = "{"a" * 300}.parquet"'), "output.results", ["at most 128 characters"]),
    # 13. recording an input
    ("record-a-connected-input", lambda f, o: toy(f, extra='[output]\nrecord = ["mechanics.u_act"]'), "output.record[0]", ["is an input", "record its source output 'piezo_drive.u_act' instead"]),
    ("record-a-connected-input-element", lambda f, o: toy(f, extra='[output]\nrecord = ["mechanics.u_act[3]"]'), "output.record[0]", ["record its source output 'piezo_drive.u_act[3]' instead"]),
    ("record-a-constant-input", lambda f, o: toy(f, extra='[output]\nrecord = ["extra.u"]') + f'[fmus.extra]\nfmu = "{f["gain"]}"\ninputs = {{ u = 1.5 }}\n',
     "output.record[0]", ["is an input", "constant input, given in the scenario"]),
    # 14. [metrics] signals set in the scenario
    ("metric-unknown-role", lambda f, o: toy(f, extra='[metrics]\nbody_x = "nosuch.com_x"'), "metrics.body_x", ["'nosuch.com_x'", "role"]),
    ("metric-unknown-variable", lambda f, o: toy(f, extra='[metrics]\nbody_x = "mechanics.com_q"'), "metrics.body_x", ["no variable 'com_q'"]),
    ("metric-an-input", lambda f, o: toy(f, extra='[metrics]\nleg_true_x = "mocap.leg_x"'), "metrics.leg_true_x", ["not a Real output"]),
    ("metric-not-an-endpoint", lambda f, o: toy(f, extra='[metrics]\nyaw = "yaw"'), "metrics.yaw", ["'yaw'"]),
    # the results buffer of one flush
    ("flush-buffer-too-big", lambda f, o: toy(f, cycles=0.1, extra="[master]\nstep = 1e-8\n[output]\nflush_s = 60"), "output.flush_s", ["GiB", "flush_s to at most"]),
]


@pytest.mark.parametrize("case,make,key,words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_clear_error(test_fmus, odd_fmus, tmp_path, case, make, key, words):
    path = write(tmp_path / f"{case}.toml", make(test_fmus, odd_fmus))
    with pytest.raises(ScenarioError) as info:
        validate_scenario(path)
    err, msg = info.value, str(info.value)
    assert err.key == key, msg
    assert msg.startswith(str(path) + ": ") and f"[{key}]" in msg and " Fix: " in msg, msg
    for w in words:
        assert w in msg, msg
    assert "\n" not in msg


OK_CASES = [  # (case id, scenario text, checked against the FMUs too)
    ("start-time-moderate", lambda f, o: toy(f, extra="[master]\nstart_time = 1000.0"), True),
    ("frequency-lowest", lambda f, o: toy(f, cycles=1).replace("frequency_hz = 10", "frequency_hz = 0.01"), True),
    ("ramp-time-whole-trial", lambda f, o: toy(f, extra="[gains]\nramp_time = 0.5"), False),  # the toy controller has no ramp
    ("integer-in-range", lambda f, o: with_role(f, o["ranged"], "parameters = { seed = 2147483647, level = 3, k = 10.0 }"), True),
    ("metric-vector-base-name", lambda f, o: toy(f, extra='[metrics]\nfoot_x = "mechanics.foot_x"\nbody_x = "mechanics.com_x"'), True),
    ("record-an-output", lambda f, o: toy(f, extra='[output]\nrecord = ["mechanics.tip_deflection"]\nresults = "r.parquet"\nmetrics = "r.json"'), True),
    ("known-options", lambda f, o: heuristic(f, "{ knots_per_cycle = 20, swing_amplitude_mm = 0.1 }"), True),
]


@pytest.mark.parametrize("case,make,against_fmus", OK_CASES, ids=[c[0] for c in OK_CASES])
def test_inputs_within_the_bounds_are_accepted(test_fmus, odd_fmus, tmp_path, case, make, against_fmus):
    path = write(tmp_path / f"{case}.toml", make(test_fmus, odd_fmus))
    if not against_fmus:
        load_scenario(path)
        return
    system = validate_scenario(path)
    if case == "integer-in-range":
        assert (system.roles["x"].vr("seed"), "Integer", 2147483647) in system.roles["x"].parameters


def test_default_metric_signals_may_be_missing(test_fmus, tmp_path):
    """The defaults name our FMUs' signals: a scenario whose FMUs lack them validates (those
    metrics are 'unavailable'), while the same name set explicitly is an error."""
    ok = write(tmp_path / "ok.toml", toy(test_fmus))  # the toy mechanics has no chassis_roll (the default roll)
    validate_scenario(ok)
    bad = write(tmp_path / "bad.toml", toy(test_fmus, extra='[metrics]\nroll = "mechanics.chassis_roll"'))
    with pytest.raises(ScenarioError, match=r"\[metrics.roll\].*no variable 'chassis_roll'"):
        validate_scenario(bad)


# -- extends: cycles on resolved paths, depth, NUL, deep nesting ---------------------------------

def test_an_extends_cycle_through_dot_dot_is_found(test_fmus, tmp_path):
    d = tmp_path / "d"
    a = write(d / "a.toml", f'extends = "{d}/../d/b.toml"\n')
    write(d / "b.toml", f'extends = "{tmp_path}/d/./../d/a.toml"\n' + toy(test_fmus))
    with pytest.raises(ScenarioError) as info:
        load_scenario(a)
    assert info.value.key == "extends" and "cycle" in str(info.value)


def test_an_extends_cycle_through_a_symlink_is_found(test_fmus, tmp_path):
    a = write(tmp_path / "a.toml", f'extends = "{tmp_path}/link.toml"\n' + toy(test_fmus))
    os.symlink(a, tmp_path / "link.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(a)
    assert info.value.key == "extends" and "cycle" in str(info.value)


def test_a_long_chain_of_extends_is_refused(test_fmus, tmp_path):
    write(tmp_path / "s30.toml", toy(test_fmus))
    for i in range(30):
        write(tmp_path / f"s{i}.toml", f'extends = "s{i + 1}.toml"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "s0.toml")
    assert info.value.key == "extends" and "more than 20" in str(info.value)
    load_scenario(tmp_path / "s12.toml")  # 18 deep is fine


@pytest.mark.parametrize("depth", [40, 100_000])
def test_deeply_nested_toml_is_refused(tmp_path, depth):
    """40: past any scenario's nesting; 100000: tomllib itself would hit the recursion limit."""
    path = write(tmp_path / "deep.toml", 'name = "x"\nx = ' + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.key == "(syntax)" and "nested too deeply" in str(info.value)


# -- from the command line: exit 2, no traceback, no run folder ----------------------------------

CLI_CASES = [  # (case id, scenario text, the key named, a word of the message)
    ("step-tiny", lambda f, o: toy(f, extra="[master]\nstep = 1e-9"), "master.step", "master steps"),
    ("frequency-tiny", lambda f, o: toy(f).replace("frequency_hz = 10", "frequency_hz = 1e-300"), "plan.frequency_hz", "0.01"),
    ("ramp-time-inf", lambda f, o: toy(f, extra="[gains]\nramp_time = inf"), "gains.ramp_time", "finite"),
    ("integer-wraps", lambda f, o: with_role(f, o["ranged"], "parameters = { seed = 4294967297 }"), "fmus.x.parameters.seed", "wrap"),
    ("results-outside", lambda f, o: toy(f, extra='[output]\nresults = "../x.parquet"'), "output.results", "plain file name"),
    ("name-dot-dot", lambda f, o: toy(f, name=".."), "name", "dot"),
    ("record-an-input", lambda f, o: toy(f, extra='[output]\nrecord = ["mechanics.u_act"]'), "output.record[0]", "source output"),
    ("metric-unknown-role", lambda f, o: toy(f, extra='[metrics]\nbody_x = "nosuch.com_x"'), "metrics.body_x", "nosuch"),
    ("unknown-option", lambda f, o: heuristic(f, "{ knots = 30 }"), "plan.options.knots", "knots_per_cycle"),
    # refused by heuristic_trot itself, once the run folder exists: the folder is removed again
    ("option-heuristic-trot-refuses", lambda f, o: heuristic(f, "{ knots_per_cycle = 2 }"), "plan.options", "at least 4"),
]


@pytest.mark.parametrize("case,make,key,word", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_the_cli_refuses_bad_input_before_anything_runs(test_fmus, odd_fmus, tmp_path, case, make, key, word):
    work = tmp_path / "work"
    work.mkdir()
    bad = write(work / f"{case}.toml", make(test_fmus, odd_fmus))
    r = subprocess.run([*CLI, "run", str(bad)], capture_output=True, text=True, cwd=work, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"[{key}]" in r.stderr and word in r.stderr and " Fix: " in r.stderr, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert not (work / "runs").exists()  # no run folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]  # nothing beside it either (../x.parquet)
