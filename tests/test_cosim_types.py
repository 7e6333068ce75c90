"""Every FMI variable type, FMI 3 arrays and declared ranges, hosted as the standard says.

The test FMUs (tests/cosim_testfmus.py) are hand-written C that declare each variable's type and
check, in every fmi2/fmi3 Get/Set call, that the call moves that type and (FMI 3) the number of
values its arrays hold, returning an error otherwise, as a real FMU does: a master that picked the
wrong call, or sent an array short, fails the run. Expected values are closed forms of the C
models or fmpy's own `simulate_fmu`; `validate` must refuse every type or size mismatch before
anything runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim_testfmus import Var, build_test_fmu, write

from hamr_cosim.cosim import read_results, validate_scenario
from hamr_cosim.trial import run_scenario
from hamr_cosim.scenario import ScenarioError

H = 0.01
MODES = ("off", "slow", "fast")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("typed")
    out = {}
    # FMI 3 source: after k steps its outputs are closed forms of k, one per type.
    out["src3"] = build_test_fmu(d, "src3", [
        Var("i8", "output", None, deps=[], type="Int8"), Var("u16", "output", None, deps=[], type="UInt16"),
        Var("i16", "output", None, deps=[], type="Int16"), Var("i32", "output", None, deps=[], type="Int32"),
        Var("i64", "output", None, deps=[], type="Int64"), Var("u64", "output", None, deps=[], type="UInt64"),
        Var("b", "output", None, deps=[], type="Boolean"),
        Var("e", "output", None, deps=[], type="Enumeration", items=MODES),
        Var("f32", "output", "mm", deps=[], type="Float32"),
        Var("big", "output", None, deps=[], type="Int64"),
        Var("k", "local", None, 0.0), Var("big_start", "parameter", None, 0, type="Int64"),
    ], fmi=3, interfaces=("cs",),
        discrete="V(k) += 1;",
        outputs="double k = V(k); V(i8) = fmod(k, 100) - 50; V(u16) = fmod(k * 1000, 65536); V(i16) = -7 * k;"
                " V(i32) = -2000000000.0 + 1000003.0 * k; V(i64) = 1099511627776.0 + 3 * k; V(u64) = 4503599627370496.0 + k;"
                " V(b) = fmod(k, 2) == 1; V(e) = 1 + fmod(k, 3); V(f32) = (float)(0.1 * k); V(big) = V(big_start) + 2 * k;")
    # FMI 3 destination: typed inputs -> typed outputs; `label` is a String input given in the scenario.
    out["dst3"] = build_test_fmu(d, "dst3", [
        Var("i8", "input", None, 0, type="Int8"), Var("u16", "input", None, 0, type="UInt16"),
        Var("i32", "input", None, 0, type="Int32"), Var("i64", "input", None, 0, type="Int64"),
        Var("u64", "input", None, 0, type="UInt64"), Var("b", "input", None, False, type="Boolean"),
        Var("e", "input", None, 1, type="Enumeration", items=MODES), Var("f32", "input", "mm", 0.0, type="Float32"),
        Var("w", "input", None, 0.0), Var("wide", "input", None, 0, type="Int64"), Var("f64", "input", "m", 0.0),
        Var("label", "input", None, "", type="String"),
        Var("y_i8", "output", None, deps=["i8"], type="Int8"), Var("y_u16", "output", None, deps=["u16"], type="UInt16"),
        Var("y_i32", "output", None, deps=["i32"], type="Int32"), Var("y_i64", "output", None, deps=["i64"], type="Int64"),
        Var("y_u64", "output", None, deps=["u64"], type="UInt64"), Var("y_b", "output", None, deps=["b"], type="Boolean"),
        Var("y_e", "output", None, deps=["e"], type="Enumeration", items=MODES),
        Var("y_f32", "output", "mm", deps=["f32"], type="Float32"), Var("y_w", "output", None, deps=["w"]),
        Var("y_wide", "output", None, deps=["wide"], type="Int64"), Var("y_f64", "output", "m", deps=["f64"]),
        Var("label_length", "output", None, deps=[], type="Int32"),
    ], fmi=3, interfaces=("cs",),
        outputs="V(y_i8) = -V(i8); V(y_u16) = V(u16); V(y_i32) = V(i32) + 1; V(y_i64) = 2 * V(i64); V(y_u64) = V(u64);"
                " V(y_b) = !V(b); V(y_e) = V(e) == 3 ? 1 : V(e) + 1; V(y_f32) = (float)(2 * V(f32)); V(y_w) = V(w);"
                " V(y_wide) = 1000 * V(wide); V(y_f64) = V(f64); V(label_length) = strlen(S(label));")
    # FMI 2, CS and ME: Integer, Boolean, Enumeration inputs (discrete: set in event mode only, ME), a
    # state integrating the Integer input, typed parameters.
    typed2 = [
        Var("n", "input", None, 0, type="Integer"), Var("flag", "input", None, False, type="Boolean"),
        Var("mode", "input", None, 1, type="Enumeration", items=MODES),
        Var("count", "output", None, deps=["n"], type="Integer"), Var("neg", "output", None, deps=["flag"], type="Boolean"),
        Var("next_mode", "output", None, deps=["mode"], type="Enumeration", items=MODES),
        Var("x", "output", None, deps=[]), Var("label_length", "output", None, deps=[], type="Integer"),
        Var("gain", "parameter", None, 1, type="Integer", min=-10, max=10),
        Var("on", "parameter", None, True, type="Boolean"), Var("label", "parameter", None, "", type="String"),
        Var("start_mode", "parameter", None, 1, type="Enumeration", items=MODES),
        Var("level", "parameter", None, 0.5, min=0.0, max=1.0),
    ]
    code2 = dict(n_states=1, derivatives="DX[0] = V(on) ? V(gain) * V(n) : 0;",
                 outputs="V(count) = V(gain) * V(n); V(neg) = !V(flag); V(next_mode) = V(mode) == 3 ? 1 : V(mode) + 1;"
                         " V(x) = X[0] + V(level) * 0 + 100 * V(start_mode); V(label_length) = strlen(S(label));")
    out["typed2"] = build_test_fmu(d, "typed2", typed2, **code2)
    out["src2"] = build_test_fmu(d, "src2", [
        Var("n", "output", None, deps=[], type="Integer"), Var("flag", "output", None, deps=[], type="Boolean"),
        Var("mode", "output", None, deps=[], type="Enumeration", items=MODES), Var("k", "local", None, 0.0),
    ], interfaces=("cs",), discrete="V(k) += 1;",
        outputs="V(n) = V(k); V(flag) = fmod(V(k), 2) == 1; V(mode) = 1 + fmod(V(k), 3);")
    # FMI 3 arrays: u by <Dimension start="3">, w by the structural parameter n; k an array parameter.
    out["arrays"] = build_test_fmu(d, "arrays", [
        Var("n", "structuralParameter", None, 4, type="UInt64"),
        Var("u", "input", "mm", [0.0, 0.0, 0.0], dims=3), Var("w", "input", None, 0, type="Int32", dims="n"),
        Var("y", "output", "mm", deps=["u"], dims=3), Var("s", "output", None, deps=["w"], type="Int32", dims="n"),
        Var("k", "parameter", "1", [1.0, 2.0, 3.0], dims=3),
        Var("offset", "parameter", None, 0, type="Int8", min=-5, max=5),
        Var("ratio", "parameter", "1", 1.0, type="Float32", min=0.0, max=2.0),
    ], fmi=3, interfaces=("cs",),
        outputs="for (int i = 1; i <= 3; i++) VEC(y, i) = V(ratio) * VEC(k, i) * VEC(u, i);"
                " for (int i = 1; i <= 4; i++) VEC(s, i) = 2 * VEC(w, i) + V(offset);")
    out["vsrc3"] = build_test_fmu(d, "vsrc3", [Var("v", "output", "mm", deps=[], dims=3), Var("v4", "output", "mm", deps=[], dims=4)],
                                  fmi=3, interfaces=("cs",),
                                  outputs="for (int i = 1; i <= 3; i++) VEC(v, i) = i * TIME;"
                                          " for (int i = 1; i <= 4; i++) VEC(v4, i) = i;")
    return out


def _scenario(tmp_path, body: str, name: str = "t", duration: float = 0.2) -> Path:
    # the Real columns stored to every bit (mantissa_bits = 52): these tests compare exactly
    body = body.replace("[output]\n", "[output]\nmantissa_bits = 52\n", 1) if "[output]" in body \
        else body + "\n[output]\nmantissa_bits = 52\n"
    return write(tmp_path / f"{name}.toml", f'name = "{name}"\nduration_s = {duration}\n[master]\nstep = {H}\n{body}')


def _run(path, out):
    r = run_scenario(path, out)
    assert r.status == "ok", r.failure
    return read_results(out / "results.parquet")


TYPED3 = '''
[fmus.src]
fmu = "{src3}"
[fmus.dst]
fmu = "{dst3}"
inputs = {{ label = "four" }}
[[connections]]
from = "src.i8"
to = ["dst.i8", "dst.wide"]
[[connections]]
from = "src.u16"
to = "dst.u16"
[[connections]]
from = "src.i32"
to = "dst.i32"
[[connections]]
from = "src.i64"
to = "dst.i64"
[[connections]]
from = "src.u64"
to = "dst.u64"
[[connections]]
from = "src.b"
to = "dst.b"
[[connections]]
from = "src.e"
to = "dst.e"
[[connections]]
from = "src.f32"
to = ["dst.f32", "dst.f64"]
[[connections]]
from = "src.i16"
to = "dst.w"
[output]
record = ["dst.y_i8", "dst.y_u16", "dst.y_i32", "dst.y_i64", "dst.y_u64", "dst.y_b", "dst.y_e", "dst.y_f32", "dst.y_w",
          "dst.y_wide", "dst.y_f64", "dst.label_length"]
'''


def test_every_fmi3_type_is_exchanged_through_its_own_call_and_recorded_exactly(fmus, tmp_path):
    """Int8 ... UInt64, Boolean, Enumeration and Float32 from output to input of their type, the
    exact widenings Int8 -> Int64, Int16 -> Float64 and Float32 -> Float64 (mm -> m converted),
    a String input given in the scenario; every value recorded exactly (the columns hold each
    integer as its value: equality, not a tolerance)."""
    res = _run(_scenario(tmp_path, TYPED3.format(**fmus)), tmp_path / "o")
    k = np.round(res.time / H)  # the source's step count at each row
    f32 = (0.1 * k).astype(np.float32)
    expected = {
        "dst.y_i8": -(np.fmod(k, 100) - 50), "dst.y_u16": np.fmod(k * 1000, 65536),
        "dst.y_i32": -2000000000.0 + 1000003.0 * k + 1, "dst.y_i64": 2 * (2.0**40 + 3 * k),
        "dst.y_u64": 2.0**52 + k, "dst.y_b": 1.0 - np.fmod(k, 2), "dst.y_e": np.where(1 + np.fmod(k, 3) == 3, 1, 2 + np.fmod(k, 3)),
        "dst.y_f32": (2 * f32.astype(np.float64)).astype(np.float32).astype(np.float64), "dst.y_w": -7 * k,
        "dst.y_wide": 1000 * (np.fmod(k, 100) - 50), "dst.y_f64": f32.astype(np.float64) * 1e-3,
        "dst.label_length": np.full_like(k, 4.0),
    }
    for column, want in expected.items():
        np.testing.assert_array_equal(res[column], want, err_msg=column)
    assert res["dst.y_u64"][-1] == 2.0**52 + 20  # above 2**52: a float32 or a rounding could not hold it


def test_a_64_bit_integer_beyond_2_53_fails_the_run_instead_of_rounding(fmus, tmp_path):
    """The exchange and the results are float64: an Int64 is exact up to 2**53, and beyond it the run
    says so rather than record a rounded value."""
    body = f'[fmus.src]\nfmu = "{fmus["src3"]}"\nparameters = {{ big_start = {2**53 - 10} }}\n[output]\nrecord = ["src.big"]\n'
    r = run_scenario(_scenario(tmp_path, body, duration=0.1), tmp_path / "o")
    assert r.status == "failed"
    assert "'big'" in r.failure["message"] and "2**53" in r.failure["message"]
    assert r.failure["time"] == pytest.approx(6 * H)  # 2**53 + 2 (the test FMU counts in twos: it keeps doubles)
    res = read_results(tmp_path / "o" / "results.parquet")
    np.testing.assert_array_equal(res["src.big"], 2.0**53 - 10 + 2 * np.arange(6))  # exact up to 2**53


TYPED2 = '''
[fmus.src]
fmu = "{src2}"
[fmus.t]
fmu = "{typed2}"
interface = "{interface}"
tolerance = 1e-9
parameters = {{ gain = 3, on = true, label = "hamr", start_mode = "fast" }}
[[connections]]
from = "src.n"
to = "t.n"
[[connections]]
from = "src.flag"
to = "t.flag"
[[connections]]
from = "src.mode"
to = "t.mode"
[output]
record = ["t.count", "t.neg", "t.next_mode", "t.x", "t.label_length", "src.mode"]
'''


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_fmi2_integer_boolean_enumeration_and_string_in_cs_and_model_exchange(fmus, tmp_path, interface):
    """FMI 2 Integer, Boolean and Enumeration connections (ME: discrete inputs, which the test FMU
    takes only in event mode), typed parameters (an Enumeration by its item's name, a String);
    the state integrates gain * n over each step with n held: x(t_j) = gain H j (j - 1) / 2."""
    res = _run(_scenario(tmp_path, TYPED2.format(interface=interface, **fmus)), tmp_path / "o")
    j = np.round(res.time / H)
    np.testing.assert_array_equal(res["t.count"], 3 * j)
    np.testing.assert_array_equal(res["t.neg"], 1 - np.fmod(j, 2))
    np.testing.assert_array_equal(res["src.mode"], 1 + np.fmod(j, 3))
    np.testing.assert_array_equal(res["t.next_mode"], np.where(np.fmod(j, 3) == 2, 1, 2 + np.fmod(j, 3)))
    np.testing.assert_array_equal(res["t.label_length"], np.full_like(j, 4.0))
    x = res["t.x"] - 300  # 100 * start_mode ("fast" = 3)
    np.testing.assert_allclose(x, 3 * H * j * (j - 1) / 2, rtol=0, atol=1e-9)


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_typed_parameters_and_constant_inputs_match_fmpys_simulate_fmu(fmus, tmp_path, interface):
    """The same start values through the master and through fmpy's own simulate_fmu."""
    from fmpy import simulate_fmu

    body = f'''
[fmus.t]
fmu = "{fmus["typed2"]}"
interface = "{interface}"
tolerance = 1e-8
parameters = {{ gain = -4, on = true, label = "abcdefg", start_mode = 2 }}
inputs = {{ n = 5, flag = true, mode = "slow" }}
[output]
record = ["t.count", "t.neg", "t.next_mode", "t.x", "t.label_length"]
'''
    res = _run(_scenario(tmp_path, body, duration=1.0), tmp_path / "o")
    theirs = simulate_fmu(str(fmus["typed2"]), fmi_type="CoSimulation" if interface == "cs" else "ModelExchange",
                          stop_time=1.0, output_interval=H, relative_tolerance=1e-8,
                          start_values={"gain": -4, "on": True, "label": "abcdefg", "start_mode": 2, "n": 5, "flag": True, "mode": 2},
                          output=["count", "neg", "next_mode", "x", "label_length"])
    for name in ("count", "neg", "next_mode", "label_length"):
        np.testing.assert_array_equal(res[f"t.{name}"][-1], float(theirs[name][-1]), err_msg=name)
    assert res["t.x"][-1] == pytest.approx(float(theirs["x"][-1]), abs=1e-7)
    assert res["t.x"][-1] == pytest.approx(200 - 20.0, abs=1e-7)  # 100 * 2 + gain * n * t


def _refused(path, key: str, *words: str) -> str:
    with pytest.raises(ScenarioError) as err:
        validate_scenario(path)
    text = str(err.value)
    assert f"[{key}]" in text and str(path) in text and "Fix:" in text, text
    for w in words:
        assert w in text, (w, text)
    return text


@pytest.mark.parametrize("value, words", [
    ("gain = 2.5", ["Integer, an integer", "2.5", "whole number", "e.g. 2"]),
    ("gain = true", ["Integer", "True"]),
    ("on = 1", ["Boolean", "true or false"]),
    ('label = 3', ["String", "quotes"]),
    ('start_mode = "medium"', ["enumeration Mode", "'medium'", '"off" (1), "slow" (2), "fast" (3)']),
    ("start_mode = 4", ["none of its items"]),
    ("gain = 11", ["outside the range -10 ... 10"]),
    ("level = 1.5", ["outside the range 0.0 ... 1.0"]),
    ("gain = 4294967296", ["would wrap around", "-2147483648 ... 2147483647"]),
])
def test_a_value_of_the_wrong_type_or_outside_min_max_is_refused_at_validation(fmus, tmp_path, value, words):
    name = value.split(" = ")[0]
    body = f'[fmus.t]\nfmu = "{fmus["typed2"]}"\nparameters = {{ {value} }}\ninputs = {{ n = 1, flag = false, mode = 1 }}\n'
    _refused(_scenario(tmp_path, body), f"fmus.t.parameters.{name}", *words)


@pytest.mark.parametrize("inputs, key, words", [
    ("n = 1.5, flag = false, mode = 1", "fmus.t.inputs.n", ["Integer, an integer"]),
    ("n = 1, flag = 0, mode = 1", "fmus.t.inputs.flag", ["Boolean"]),
    ('n = 1, flag = false, mode = "stop"', "fmus.t.inputs.mode", ["none of its items"]),
])
def test_a_constant_input_of_the_wrong_type_is_refused_at_validation(fmus, tmp_path, inputs, key, words):
    body = f'[fmus.t]\nfmu = "{fmus["typed2"]}"\ninputs = {{ {inputs} }}\n'
    _refused(_scenario(tmp_path, body), key, *words)


def _connect(fmus, src: str, dst: str) -> str:
    return f'''
[fmus.src]
fmu = "{fmus["src3"]}"
[fmus.dst]
fmu = "{fmus["dst3"]}"
[[connections]]
from = "{src}"
to = "{dst}"
'''


@pytest.mark.parametrize("src, dst, words", [
    ("src.f32", "dst.i32", ["types differ", "'src.f32' is Float32", "'dst.i32' is Int32"]),  # would round
    ("src.i64", "dst.w", ["types differ", "Int64", "Float64"]),  # above 2**53 a double rounds it
    ("src.i32", "dst.i8", ["types differ", "Int32", "Int8"]),  # would wrap
    ("src.u64", "dst.i64", ["types differ", "UInt64", "Int64"]),
    ("src.b", "dst.w", ["types differ", "Boolean"]),
    ("src.e", "dst.i32", ["types differ", "Enumeration"]),
    ("src.i8", "dst.label", ["'dst.label' is String", "not String values"]),
])
def test_connections_that_could_round_wrap_or_reinterpret_are_refused_at_validation(fmus, tmp_path, src, dst, words):
    """Both ends are checked: only the same type or an exact widening connects."""
    _refused(_scenario(tmp_path, _connect(fmus, src, dst)), "connections[0].to", *words)


def test_an_integer_connection_is_not_extrapolated(fmus, tmp_path):
    """A slope would hand an Int32 input fractional values (and FMI 2 input derivatives are Real only)."""
    body = _connect(fmus, "src.i16", "dst.i32") + "extrapolate = true\n"
    _refused(_scenario(tmp_path, body), "connections[0].extrapolate", "only Real signals", "remove `extrapolate = true`")


def test_an_enumeration_connects_only_to_the_same_enumeration_type(fmus, tmp_path):
    other = build_test_fmu(tmp_path, "gear", [Var("g", "input", None, 1, type="Enumeration", items=("low", "high"), enum_type="Gear"),
                                              Var("y", "output", None, deps=[])], fmi=3, interfaces=("cs",), outputs="V(y) = V(g);")
    body = f'[fmus.src]\nfmu = "{fmus["src3"]}"\n[fmus.dst]\nfmu = "{other}"\n[[connections]]\nfrom = "src.e"\nto = "dst.g"\n'
    _refused(_scenario(tmp_path, body), "connections[0].to", "Enumeration Mode", "Enumeration Gear", "same enumeration type")


def test_a_string_output_is_not_recordable(fmus, tmp_path):
    s = build_test_fmu(tmp_path, "says", [Var("name", "output", None, "x", deps=[], type="String", initial="exact")],
                       fmi=3, interfaces=("cs",))
    body = f'[fmus.s]\nfmu = "{s}"\n[output]\nrecord = ["s.name"]\n'
    _refused(_scenario(tmp_path, body), "output.record[0]", "is String", "numbers")


# --- FMI 3 arrays -------------------------------------------------------------------------------

ARRAYS = '''
[fmus.a]
fmu = "{arrays}"
parameters = {parameters}
inputs = {inputs}
[output]
record = ["a.y", "a.s"]
'''


def test_an_array_input_takes_as_many_values_as_its_dimensions_say(fmus, tmp_path):
    """u has <Dimension start="3">, w the size of the structural parameter n (start 4): 3 and 4
    values; the array parameter k set whole, one element of it, and a Float32 and an Int8 parameter."""
    body = ARRAYS.format(arrays=fmus["arrays"], parameters='{ "k[2]" = 5.0, ratio = 0.5, offset = -3 }',
                         inputs="{ u = [1.0, 2.0, 3.0], w = [1, 2, 3, 4] }")
    res = _run(_scenario(tmp_path, body), tmp_path / "o")
    np.testing.assert_array_equal([res[f"a.y[{i}]"][-1] for i in (1, 2, 3)], [0.5 * 1 * 1, 0.5 * 5 * 2, 0.5 * 3 * 3])
    np.testing.assert_array_equal([res[f"a.s[{i}]"][-1] for i in (1, 2, 3, 4)], [-1, 1, 3, 5])
    body = ARRAYS.format(arrays=fmus["arrays"], parameters="{ k = [2.0, 2.0, 2.0] }", inputs="{ u = 1.5, w = 7 }")
    res = _run(_scenario(tmp_path, body, name="t2"), tmp_path / "o2")
    assert [res[f"a.y[{i}]"][-1] for i in (1, 2, 3)] == [3.0, 3.0, 3.0]  # one value for all elements
    assert [res[f"a.s[{i}]"][-1] for i in (1, 2, 3, 4)] == [14.0] * 4


def test_array_outputs_connect_to_array_inputs_by_their_base_names(fmus, tmp_path):
    body = f'''
[fmus.v]
fmu = "{fmus["vsrc3"]}"
[fmus.a]
fmu = "{fmus["arrays"]}"
inputs = {{ w = [0, 0, 0, 0] }}
[[connections]]
from = "v.v"
to = "a.u"
[output]
record = ["a.y"]
'''
    res = _run(_scenario(tmp_path, body), tmp_path / "o")
    for i in (1, 2, 3):  # y_i = k_i u_i = i * (i t), the source stepped to t: its value at each row
        np.testing.assert_allclose(res[f"a.y[{i}]"], i * i * res.time, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("parameters, inputs, extra, key, words", [
    ("{}", "{ u = [1.0, 2.0], w = [1, 2, 3, 4] }", "", "fmus.a.inputs.u", ["2 values for 3 inputs u[1..3]"]),
    ("{}", "{ u = [1.0, 2.0, 3.0], w = [1, 2, 3] }", "", "fmus.a.inputs.w", ["3 values for 4 inputs w[1..4]"]),
    ("{ k = [1.0, 2.0, 3.0, 4.0] }", "{ u = 1.0, w = 1 }", "", "fmus.a.parameters.k", ["4 values for 3 parameters"]),
    ("{}", "{ u = 1.0, w = [1, 2, 3, 4.5] }", "", "fmus.a.inputs.w", ["Int32, an integer", "4.5"]),
    ("{ n = 3 }", "{ u = 1.0, w = 1 }", "", "fmus.a.parameters.n", ["structural parameter", "sizes"]),
    ("{ offset = 6 }", "{ u = 1.0, w = 1 }", "", "fmus.a.parameters.offset", ["outside the range -5 ... 5"]),
    ("{ offset = 200 }", "{ u = 1.0, w = 1 }", "", "fmus.a.parameters.offset", ["would wrap around", "Int8: -128 ... 127"]),
    ("{ ratio = 1e39 }", "{ u = 1.0, w = 1 }", "", "fmus.a.parameters.ratio", ["not a finite Float32"]),
    ("{}", "{ w = 1 }", '[[connections]]\nfrom = "v.v4"\nto = "a.u"\n', "connections[0].to", ["has 4 elements", "has 3"]),
    ("{}", '{ w = 1, "u[2]" = 1.0, "u[3]" = 1.0 }', '[[connections]]\nfrom = "v.v[1]"\nto = "a.u[1]"\n', "fmus.a.inputs.u",
     ["partly connected", "sets an array whole"]),
])
def test_size_and_range_mismatches_of_arrays_are_caught_by_validate(fmus, tmp_path, parameters, inputs, extra, key, words):
    body = (f'[fmus.v]\nfmu = "{fmus["vsrc3"]}"\n' + ARRAYS.format(arrays=fmus["arrays"], parameters=parameters, inputs=inputs)
            .replace('record = ["a.y", "a.s"]', 'record = ["a.y"]') + extra)
    _refused(_scenario(tmp_path, body), key, *words)


def test_a_start_value_outside_the_declared_range_is_refused(tmp_path):
    """min/max hold for start values too (a state's, FMI 2 initial = exact)."""
    fmu = build_test_fmu(tmp_path, "bounded", [Var("x", "output", "mm", 0.5, deps=[], initial="exact", min=0.0, max=1.0)],
                         n_states=1, init="X[0] = V(x);", outputs="V(x) = X[0];")
    body = f'[fmus.b]\nfmu = "{fmu}"\nparameters = {{ x = 2.0 }}\n'
    _refused(_scenario(tmp_path, body), "fmus.b.parameters.x", "2.0 is outside the range 0.0 ... 1.0", "give a value in 0.0 ... 1.0")


def test_fmi3_model_exchange_takes_an_integer_input_in_event_mode_and_an_array_input(fmus, tmp_path):
    """FMI 3 ME: an Int32 input (discrete: the test FMU refuses it outside event mode) fed from an
    Int16 output (an exact widening), a Float64 array input given two values; CVODE integrates
    x' = n (n = -7 j held over step j) and z' = u[1] + u[2]: x = -7 H j (j - 1) / 2, z = 3 t."""
    me3 = build_test_fmu(tmp_path, "me3", [
        Var("n", "input", None, 0, type="Int32"), Var("u", "input", None, [0.0, 0.0], dims=2),
        Var("x", "output", None, deps=[]), Var("z", "output", None, deps=[]),
    ], fmi=3, interfaces=("me",), n_states=2,
        derivatives="DX[0] = V(n); DX[1] = VEC(u, 1) + VEC(u, 2);", outputs="V(x) = X[0]; V(z) = X[1];")
    body = f'''
[fmus.src]
fmu = "{fmus["src3"]}"
[fmus.m]
fmu = "{me3}"
interface = "me"
tolerance = 1e-9
inputs = {{ u = [1.0, 2.0] }}
[[connections]]
from = "src.i16"
to = "m.n"
[output]
record = ["m.x", "m.z"]
'''
    res = _run(_scenario(tmp_path, body), tmp_path / "o")
    j = np.round(res.time / H)
    np.testing.assert_allclose(res["m.x"], -7 * H * j * (j - 1) / 2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res["m.z"], 3 * res.time, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", ["clock", "binary"])
def test_clocks_and_binary_variables_are_refused_saying_so(tmp_path, kind):
    """What the master does not host is refused at validation, not at t = 0."""
    if kind == "clock":
        fmu = build_test_fmu(tmp_path, "ticks", [Var("tick", "input", None, None, type="Clock"), Var("y", "output", None, deps=[])],
                             fmi=3, interfaces=("cs",))
        body = f'[fmus.c]\nfmu = "{fmu}"\n'
        _refused(_scenario(tmp_path, body), "fmus.c.fmu", "clocked input 'tick'", "does not support FMI 3 clocks")
    else:
        fmu = build_test_fmu(tmp_path, "blob", [Var("data", "parameter", None, "00", type="Binary"), Var("y", "output", None, deps=[])],
                             fmi=3, interfaces=("cs",))
        body = f'[fmus.b]\nfmu = "{fmu}"\nparameters = {{ data = "00ff" }}\n'
        _refused(_scenario(tmp_path, body), "fmus.b.parameters.data", "is Binary, a type the master does not host")


def test_one_element_of_an_array_without_start_values_for_the_rest_is_refused(tmp_path):
    """An array is set whole: the other elements come from the declared start values, and an FMU
    whose start attribute does not give one per element leaves them unknown."""
    fmu = build_test_fmu(tmp_path, "short_start", [Var("k", "parameter", "1", [1.0, 2.0], dims=3), Var("y", "output", None, deps=[])],
                         fmi=3, interfaces=("cs",))
    body = f'[fmus.s]\nfmu = "{fmu}"\nparameters = {{ "k[1]" = 4.0 }}\n'
    _refused(_scenario(tmp_path, body), "fmus.s.parameters", "no start value for the others", "give all 3 values")
    body = f'[fmus.s]\nfmu = "{fmu}"\nparameters = {{ k = [4.0, 5.0, 6.0] }}\n'
    validate_scenario(_scenario(tmp_path, body, name="whole"))  # set whole: accepted
