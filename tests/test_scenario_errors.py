"""Bad scenarios stop before anything runs, with one message naming the file, the key and the fix
(never a traceback); a fuzz test throws random documents at the loader."""

import subprocess
import sys
from pathlib import Path

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hamr_cosim.cosim import validate_scenario
from hamr_cosim.scenario import ScenarioError, load_scenario_data

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]


def two_gains(fmus, a="gain", b="gain", extra="", delay=False):
    return f'''
name = "loop"
duration_s = 0.01
[master]
step = 0.001
[fmus.a]
fmu = "{fmus[a]}"
[fmus.b]
fmu = "{fmus[b]}"
[[connections]]
from = "a.y"
to = "b.u"
[[connections]]
from = "b.y"
to = "a.u"
delay = {str(delay).lower()}
{extra}
'''


def toy(fmus, **kw):
    return toy_loop_toml(fmus, **kw)


# (case id, scenario text from the fixture's FMUs, the key named, words the message must contain)
CASES = [
    ("unknown-top-level-key", lambda f: toy(f).replace("duration_cycles", "duraton_cycles"), "duraton_cycles", ["unknown key", "did you mean 'duration_cycles'"]),
    ("unknown-role-key", lambda f: toy(f, circuit_lines="stepp = 0.001"), "fmus.piezo_drive.stepp", ["unknown key", "'step'"]),
    ("missing-fmu-file", lambda f: toy(f).replace(str(f["mocap"]), "/nonexistent/mocap.fmu"), "fmus.mocap.fmu", ["does not exist", "build-fmus"]),
    ("wrong-type", lambda f: toy(f).replace("duration_cycles = 5", 'duration_cycles = "5"'), "duration_cycles", ["valid number"]),
    ("negative-step", lambda f: toy(f, circuit_lines="step = -0.0004"), "fmus.piezo_drive.step", ["greater than 0", "positive"]),
    ("step-not-a-multiple", lambda f: toy(f).replace("step = 0.002", "step = 0.0015"), "fmus.mocap.step", ["whole multiple"]),
    ("unit-mismatch", lambda f: two_gains(f, "gain", "gain_V"), "connections[0].to", ["units are incompatible", "'mm'", "'V'"]),
    ("types-differ", lambda f: two_gains(f, "gain", "counter"), "connections[0].to", ["types differ", "Real", "Integer"]),
    ("undeclared-unit", lambda f: two_gains(f, "gain", "gain_nounit"), "connections[0].to", ["cannot check units", "no unit", "declare the unit"]),
    ("unconnected-input", lambda f: toy(f) + f'[fmus.extra]\nfmu = "{f["gain"]}"\n', "fmus.extra", ["input 'u'", "not connected", "no default", "inputs = "]),
    ("algebraic-loop", lambda f: two_gains(f), "connections[0], connections[1]", ["algebraic loop", "a.y -> b.y", "delay = true"]),
    ("unknown-variable", lambda f: toy(f).replace('from = "controller.u_sig"', 'from = "controller.u_sgi"'), "connections[0].from", ["no variable 'u_sgi'", "did you mean 'u_sig'"]),
    ("unknown-role", lambda f: toy(f).replace('to = "mechanics.u_act"', 'to = "mechanic.u_act"'), "connections[1].to", ["role 'mechanic'", "did you mean 'mechanics'"]),
    ("vector-size-mismatch", lambda f: toy(f).replace('from = "mocap.mocap_leg_x"', 'from = "controller.u_sig"'), "connections[4].to", ["8 elements", "4"]),
    ("input-fed-twice", lambda f: toy(f) + '[[connections]]\nfrom = "mechanics.tip_velocity"\nto = "piezo_drive.tip_velocity"\n', "connections[5].to", ["already fed"]),
    ("into-an-output", lambda f: toy(f).replace('to = "piezo_drive.tip_velocity"', 'to = "mechanics.tip_velocity"'), "connections[2].to", ["is a output", "not an input"]),
    ("unknown-parameter", lambda f: toy(f, circuit_lines="parameters = { Rss = 1.0 }"), "fmus.piezo_drive.parameters.Rss", ["no variable 'Rss'", "'Rs'"]),
    ("parameter-wrong-type", lambda f: toy(f, circuit_lines='parameters = { Rs = "big" }'), "fmus.piezo_drive.parameters.Rs", ["Real", "'big'"]),
    ("two-durations", lambda f: toy(f).replace("duration_cycles = 5", "duration_cycles = 5\nduration_s = 0.5"), "duration_s", ["exactly one"]),
    ("cycles-without-frequency", lambda f: toy(f).replace("frequency_hz = 10", ""), "duration_cycles", ["frequency"]),
    ("toml-syntax", lambda f: toy(f).replace("[fmus.mocap]", "[fmus.mocap"), "(syntax)", ["invalid TOML", "line"]),
    ("me-not-offered", lambda f: two_gains(f, extra="", delay=True).replace('[fmus.b]', '[fmus.b]\ninterface = "me"'), "fmus.b.interface", ["no Model Exchange"]),
    ("not-an-fmu", lambda f: toy(f).replace(str(f["mocap"]), __file__), "fmus.mocap.fmu", ["not a readable FMU"]),
    ("missing-plan-file", lambda f: toy(f).replace("frequency_hz = 10", 'frequency_hz = 10\nsource = "file"\nfile = "nope.plan.csv"'), "plan.file", ["does not exist"]),
    ("surface-role-missing", lambda f: toy(f).replace("[fmus.mechanics]", "[fmus.legs]").replace('"mechanics.', '"legs.') + "[surface]\nmu = 0.5\n", "surface.role", ["role 'mechanics'"]),
    ("mu-negative", lambda f: toy(f) + "[surface]\nmu = -0.5\n", "surface.mu", ["greater than or equal to 0"]),
    # above any dry friction (the paper's roughest surface: 1.02): the planner's bound too
    ("mu-above-5", lambda f: toy(f) + "[surface]\nmu = 7.0\n", "surface.mu", ["less than or equal to 5"]),
    ("master-step-zero", lambda f: toy(f) + "[master]\nstep = 0.0\n", "master.step", ["greater than 0", "positive"]),
    ("frequency-zero", lambda f: toy(f).replace("frequency_hz = 10", "frequency_hz = 0"), "plan.frequency_hz", ["greater than or equal to 0.01"]),
    ("planner-keys-without-planned", lambda f: toy(f).replace("frequency_hz = 10", "frequency_hz = 10\nknots = 20"), "plan.knots", ['source = "planned"']),
]


@pytest.mark.parametrize("case,make,key,words", CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_gives_one_clear_error(test_fmus, tmp_path, case, make, key, words):
    path = write(tmp_path / f"{case}.toml", make(test_fmus))
    with pytest.raises(ScenarioError) as info:
        validate_scenario(path)
    err = info.value
    msg = str(err)
    assert msg.startswith(str(path) + ": "), msg
    assert err.key == key, msg
    assert f"[{key}]" in msg and " Fix: " in msg
    for w in words:
        assert w in msg, msg
    assert "\n" not in msg


def test_there_are_at_least_twelve_kinds_of_bad_scenario():
    assert len(CASES) >= 12


def test_a_delayed_connection_breaks_the_algebraic_loop(test_fmus, tmp_path):
    validate_scenario(write(tmp_path / "ok.toml", two_gains(test_fmus, delay=True)))


def test_an_unconnected_input_with_a_scenario_value_is_accepted(test_fmus, tmp_path):
    text = toy_loop_toml(test_fmus) + f'[fmus.extra]\nfmu = "{test_fmus["gain"]}"\ninputs = {{ u = 1.5 }}\n'
    system = validate_scenario(write(tmp_path / "ok.toml", text))
    assert system.roles["extra"].input_starts == {"u": 1.5}


def test_missing_scenario_file_names_it(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist") as err:
        validate_scenario(tmp_path / "nope.toml")
    assert "shipped" not in str(err.value)


def test_a_shipped_scenarios_name_from_elsewhere_points_at_the_shipped_file(tmp_path):
    """`validate scenarios/X.toml` outside a clone (an installed wheel): the fix names the shipped file."""
    from hamr_cosim.paths import SCENARIO_DIR

    with pytest.raises(ScenarioError, match="does not exist") as err:
        validate_scenario(tmp_path / "scenarios" / "trot_10hz_cardstock_heuristic.toml")
    assert f"the shipped scenario of that name is {SCENARIO_DIR / 'trot_10hz_cardstock_heuristic.toml'}" in str(err.value)


def test_the_cli_prints_the_message_and_no_traceback(test_fmus, tmp_path):
    bad = write(tmp_path / "bad.toml", two_gains(test_fmus, "gain", "gain_V"))
    for command in ("validate", "run"):
        r = subprocess.run([*CLI, command, str(bad)], capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 2
        assert str(bad) in r.stderr and "units are incompatible" in r.stderr
        assert "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "runs").exists()  # nothing ran
    good = write(tmp_path / "good.toml", toy_loop_toml(test_fmus))
    r = subprocess.run([*CLI, "validate", str(good)], capture_output=True, text=True)
    assert r.returncode == 0 and "ok" in r.stdout


# -- fuzz ----------------------------------------------------------------------------------------

KEYS = ["name", "duration_s", "duration_cycles", "master", "fmus", "connections", "surface", "plan", "gains",
        "output", "metrics", "step", "fmu", "from", "to", "delay", "parameters", "inputs", "interface", "mu",
        "source", "file", "frequency_hz", "record", "piezo_drive", "controller", "u_sig"]
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=12), st.sampled_from(["controller.u_sig", "a.y", "/etc/passwd", "x.fmu", ""]))
documents = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.one_of(st.sampled_from(KEYS), st.text(max_size=8)), inner, max_size=6)),
    max_leaves=25,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.dictionaries(st.sampled_from(KEYS), documents, max_size=8))
def test_fuzzed_documents_never_give_a_traceback(doc):
    try:
        load_scenario_data(doc, "fuzz.toml")
    except ScenarioError as err:
        assert str(err).startswith("fuzz.toml: [") and " Fix: " in str(err)


@settings(max_examples=150, deadline=None)
@given(text=st.text(max_size=200))
def test_fuzzed_text_files_never_give_a_traceback(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    path.write_text(text)
    from hamr_cosim.scenario import load_scenario

    try:  # the file path: syntax, encoding and schema errors
        load_scenario(path)
    except ScenarioError as err:
        assert " Fix: " in str(err)


# Mutations of a valid scenario reach the checks against the FMUs (ports, units, loops): the values
# above, and numbers and path strings that broke the loader or a run before (NaN, inf, huge, tiny,
# 2**64 integers; '..', '/', NUL, very long names), at the keys of a valid document or new keys in it.
PATHS = [("duration_cycles",), ("master", "step"), ("plan", "frequency_hz"), ("fmus", "mocap", "step"),
         ("fmus", "piezo_drive", "fmu"), ("fmus", "piezo_drive", "parameters"), ("fmus", "piezo_drive", "inputs"),
         ("fmus", "mechanics", "interface"), ("connections", 0, "from"), ("connections", 1, "to"),
         ("connections", 2, "delay"), ("connections", 4), ("surface",), ("gains",), ("output", "record"), ("fmus", "new")]
values = st.one_of(scalars, st.lists(scalars, max_size=3), st.dictionaries(st.sampled_from(KEYS + ["Rs", "u_sig", "fail_at"]), scalars, max_size=3),
                   st.sampled_from(["mechanics.leg_x", "piezo_drive.u_sig", "controller.u_sig[2]", "mocap.leg_x", "cs", "me"]))
numbers = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 5e-324, 1e-300, 1e-9, 0.0, -0.0, -1.0,
                     1e20, 2**31, 2**32 + 1, -2**31 - 1, 2**63, 2**64, -2**64, 10**400, 0, -1]),
    st.floats(), st.integers(), st.integers(-2**70, 2**70))
PATH_STRINGS = ["..", ".", "/", "\\", "\0", "a\0b.fmu", "../x.csv", "/tmp/x.csv", "sub/x.rrd", "..\\m.json",
                     "results.columns.json", "plan.plan.csv", "plan.plan.json", "~nosuchuser/x.fmu", "~", "a" * 5000,
                     "/" + "a/" * 3000, ".hidden", "x.csv", "x.rrd", "x.json", "mechanics.u_act", "nosuch.com_x"]
path_strings = st.one_of(st.sampled_from(PATH_STRINGS), st.sampled_from(PATH_STRINGS), st.sampled_from(PATH_STRINGS),
                         st.text(max_size=300))
evil = st.one_of(numbers, path_strings, st.lists(numbers, max_size=3), st.dictionaries(st.sampled_from(["x", "u", "k", "Rs"]), numbers, max_size=2))


def _valid_document(fmus: dict) -> str:
    """The toy loop with every table the schema has, so that every key is there to mutate."""
    return toy_loop_toml(fmus, extra=f"""
[fmus.extra]
fmu = "{fmus['gain']}"
inputs = {{ u = 1.5 }}
parameters = {{ k = 3.0, offset = 0.1 }}
[master]
step = 0.0004
start_time = 0.0
[surface]
mu = 0.5
[gains]
Kp_swing = 1.0
Kd_lift = 0.5
[output]
results = "results.parquet"
rrd = "trial.rrd"
metrics = "metrics.json"
record = ["mechanics.tip_deflection", "extra.y"]
flush_s = 1.0
[metrics]
skip_cycles = 1
body_x = "mechanics.com_x"
foot_x = "mechanics.foot_x"
""")


def _key_paths(node, prefix=()) -> list[tuple]:
    """Every key and list index of a document, tables included."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(_key_paths(v, (*prefix, k)))
    return out


def _mutated(doc: dict, mutations) -> dict:
    for path, value in mutations:
        node = doc
        for part in path[:-1]:
            node = node[part] if isinstance(node, dict) and part in node or isinstance(node, list) and isinstance(part, int) and part < len(node) else None
            if node is None:
                break
        if isinstance(node, dict):
            node[path[-1]] = value
        elif isinstance(node, list) and isinstance(path[-1], int) and path[-1] < len(node):
            node[path[-1]] = value
    return doc


def _assert_only_scenario_errors(fmus, file, draw_mutations) -> None:
    """load_scenario_data + build_system either succeed or raise one ScenarioError: never another exception."""
    import tomllib

    from hamr_cosim.cosim.system import build_system

    doc = tomllib.loads(_valid_document(fmus))
    doc = _mutated(doc, draw_mutations(doc))
    try:
        build_system(load_scenario_data(doc, file), plan_file=None)
    except ScenarioError as err:
        assert " Fix: " in str(err)


def _at(doc, path):
    node = doc
    for part in path:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def _mutations(data, doc: dict, n_max=3):
    """Up to n_max (where, value): mostly a value of the kind already there (a number for a number,
    a path-like string for a string), so that each check sees its own kind of bad input."""
    keys = _key_paths(doc)
    new_key = st.builds(lambda p, k: (*p, k), st.sampled_from([k for k in keys if not isinstance(k[-1], int)] + [()]),
                        st.sampled_from(KEYS + ["Rs", "seed", "x"]))
    out = []
    for _ in range(data.draw(st.sampled_from([1, 1, 2, n_max]))):  # mostly one: a second error would hide the first
        where = data.draw(st.one_of(st.sampled_from(keys), st.sampled_from(PATHS), new_key))
        current = _at(doc, where)
        same_kind = (numbers if isinstance(current, (int, float)) and not isinstance(current, bool) else
                     path_strings if isinstance(current, str) else
                     st.lists(st.one_of(numbers, path_strings), max_size=3) if isinstance(current, list) else evil)
        out.append((where, data.draw(st.one_of(same_kind, same_kind, same_kind, values, evil))))
    return out


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_valid_scenarios_never_give_a_traceback(test_fmus, tmp_path, data):
    _assert_only_scenario_errors(test_fmus, tmp_path / "mutated.toml", lambda doc: _mutations(data, doc))


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_thousand_mutated_scenarios_give_no_other_exception(test_fmus, tmp_path, data):
    _assert_only_scenario_errors(test_fmus, tmp_path / "mutated.toml", lambda doc: _mutations(data, doc))


SPECIAL_NUMBERS = [float("nan"), float("inf"), -float("inf"), 1e308, 5e-324, 1e-9, 0.0, -1.0, 1e20, 2**32 + 1, 2**64, 10**400]


def test_every_key_with_every_special_value_gives_no_other_exception(test_fmus, tmp_path):
    """Exhaustive where the fuzz is random (and cheap, ~5 s): each string of the valid document
    replaced by each path string, each number by each special number."""
    import tomllib

    base = tomllib.loads(_valid_document(test_fmus))
    cases = 0
    for where in _key_paths(base):
        current = _at(base, where)
        kind = (SPECIAL_NUMBERS if isinstance(current, (int, float)) and not isinstance(current, bool) else
                PATH_STRINGS if isinstance(current, str) else [])
        for value in kind:
            cases += 1
            _assert_only_scenario_errors(test_fmus, tmp_path / "swept.toml", lambda doc, w=where, v=value: [(w, v)])
    assert cases > 500


def test_the_valid_document_of_the_fuzz_is_valid(test_fmus, tmp_path):
    import tomllib

    from hamr_cosim.cosim.system import build_system

    build_system(load_scenario_data(tomllib.loads(_valid_document(test_fmus)), tmp_path / "valid.toml"), plan_file=None)


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=200))
def test_fuzzed_bytes_never_give_a_traceback(tmp_path_factory, data):
    from hamr_cosim.scenario import load_scenario

    path = tmp_path_factory.mktemp("fuzzb") / "s.toml"
    path.write_bytes(data)
    try:
        load_scenario(path)
    except ScenarioError as err:
        assert " Fix: " in str(err)


# -- every bound of the schema -------------------------------------------------------------------

# (where in the fuzz's valid document, a value just outside the bound): written from the bounds of
# scenarios/README.md; the planner's keys of [plan] are test_planner_spec.BAD_PLAN's
BOUND_CASES = [
    (("name",), ""), (("name",), "a" * 129), (("name",), "a/b"),
    (("duration_s",), 0.0), (("duration_cycles",), 0), (("duration_cycles",), 100001),
    (("master", "step"), 0.0), (("master", "start_time"), -1.0), (("fmus",), {}),
    (("master", "step_timeout_s"), 0.0), (("master", "step_timeout_s"), 86401.0),
    (("fmus", "piezo_drive", "fmu"), ""), (("fmus", "piezo_drive", "step"), 0.0),
    (("fmus", "piezo_drive", "tolerance"), 0.0), (("fmus", "piezo_drive", "tolerance"), 1.0),
    (("connections", 0, "from"), ""),
    (("surface", "mu"), -0.1), (("surface", "mu"), 5.5),
    (("plan", "frequency_hz"), 0.0), (("plan", "frequency_hz"), 1001.0),
    (("gains", "ramp_time"), -1.0),
    (("output", "results"), "r.csv"), (("output", "results"), "r" * 129 + ".parquet"),
    (("output", "rrd"), "t.rr"), (("output", "rrd"), "t" * 129 + ".rrd"),
    (("output", "metrics"), "m.txt"), (("output", "metrics"), "m" * 129 + ".json"),
    (("output", "mantissa_bits"), 9), (("output", "mantissa_bits"), 53),
    (("output", "flush_s"), 0.0), (("output", "flush_s"), 61.0),
    (("metrics", "skip_cycles"), -1),
]
KIND_WORDS = {"gt": "greater than ", "ge": "greater than or equal to", "lt": "less than ", "le": "less than or equal to",
              "min_length": "at least", "max_length": "at most", "pattern": "should match pattern"}


def _kind(message: str) -> str:
    """The bound a pydantic message names (the longer phrases first: 'greater than or equal')."""
    for kind in ("ge", "le", "gt", "lt", "min_length", "max_length", "pattern"):
        if KIND_WORDS[kind] in message:
            return kind
    raise AssertionError(f"no bound named in: {message}")


def _generic(key: str) -> str:
    """fmus.<role>.x -> fmus.*.x, connections[0].from -> connections.*.from"""
    import re

    return re.sub(r"\[\d+\]", ".*", re.sub(r"^fmus\.[^.]+\.", "fmus.*.", key))


def _schema_bounds() -> set[tuple[str, str]]:
    """(key, bound) of every bounded field of the schema, read from the pydantic models."""
    import typing

    from pydantic import BaseModel

    from hamr_cosim.scenario.schema import Scenario

    found = set()

    def walk(model, prefix):
        for name, field in model.model_fields.items():
            key = f"{prefix}{field.alias or name}"
            for m in field.metadata:
                found.update((key, kind) for kind in KIND_WORDS if getattr(m, kind, None) is not None)
            stack = [field.annotation]
            while stack:  # Optional[X], dict[str, X], list[X]: the models inside
                ann = stack.pop()
                origin, args = typing.get_origin(ann), typing.get_args(ann)
                if isinstance(ann, type) and issubclass(ann, BaseModel):
                    walk(ann, f"{key}.")
                elif origin is dict:
                    inner = args[1]
                    if isinstance(inner, type) and issubclass(inner, BaseModel):
                        walk(inner, f"{key}.*.")
                elif origin is list and args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
                    walk(args[0], f"{key}.*.")
                else:
                    stack.extend(a for a in args if a is not type(None))

    walk(Scenario, "")
    return found


def _bound_error(fmus, where, value) -> ScenarioError:
    import tomllib

    doc = _mutated(tomllib.loads(_valid_document(fmus)), [(where, value)])
    with pytest.raises(ScenarioError) as info:
        load_scenario_data(doc, "bound.toml")
    return info.value


@pytest.mark.parametrize("where,value", BOUND_CASES, ids=[".".join(map(str, w)) + f"={v!r}"[:30] for w, v in BOUND_CASES])
def test_each_bound_is_one_error_naming_the_key(test_fmus, where, value):
    err = _bound_error(test_fmus, where, value)
    assert err.key == ".".join(map(str, where)).replace(".0.", "[0]."), str(err)
    assert str(err).startswith("bound.toml: [") and " Fix: " in str(err)
    _kind(str(err))


def test_every_bound_of_the_schema_has_a_bad_input_case(test_fmus):
    """A bound added to the schema (or one removed: the case then passes and names no bound)
    without a case here or in test_planner_spec fails this test."""
    from test_planner_spec import BAD_PLAN, _gait

    covered = {(_generic(e.key), _kind(str(e))) for e in (_bound_error(test_fmus, w, v) for w, v in BOUND_CASES)}
    for key, value, _, _ in BAD_PLAN:
        try:
            load_scenario_data(_gait(**{key: value}), "g.toml")
        except ScenarioError as err:
            if any(w in str(err) for w in KIND_WORDS.values()):
                covered.add((_generic(err.key), _kind(str(err))))
    missing = _schema_bounds() - covered
    assert not missing, f"bounds without a bad-input case: {sorted(missing)}"
