"""SSP 1.0 export and import: a scenario exported and run from its .ssp gives the same trial; the SSD
is SSP 1.0 (fmpy reads it, the schema fmpy ships validates it); another tool's SSP (no annotation)
runs as the scenario it describes; bad archives give one error naming the file, the element and the fix."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cosim_testfmus import TOY_LOOP_CONNECTIONS, Var, build_test_fmu, test_fmus, write  # noqa: F401 - fixture
from lxml import etree

from hamr_cosim.cosim import read_results
from hamr_cosim.paths import FMU_BUILD_DIR, SCENARIO_DIR
from hamr_cosim.trial import run_scenario
from hamr_cosim.scenario import ScenarioError, load_scenario
from hamr_cosim.ssp import SCENARIO_ANNOTATION, export_ssp, load_ssp

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
SHIPPED = SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml"
SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"


def short_trot(tmp_path: Path) -> Path:
    """The shipped heuristic trot, 3.5 cycles long, closed loop (a swing gain) so the encoder's estimate matters."""
    return write(tmp_path / "short_trot.toml", f'''
extends = "{SHIPPED}"
name = "short_trot"
duration_s = 0.35
[gains]
Kf_swing = 1.0
Kf_lift = 1.0
Kp_swing = 0.5
Kp_lift = 0.0
Kd_swing = 0.0
Kd_lift = 0.0
ramp_time = 0.01
''')


def assert_same_trial(a: Path, b: Path, results_name: str) -> None:
    ra, rb = read_results(a / results_name), read_results(b / results_name)
    assert np.array_equal(ra.time, rb.time)
    assert list(ra.columns) == list(rb.columns)
    for name in ra.columns:
        assert np.array_equal(ra[name], rb[name], equal_nan=True), name
    ma, mb = (json.loads((d / "metrics.json").read_text())["metrics"] for d in (a, b))
    # nan-aware: the same JSON text is the same numbers
    assert json.dumps(ma, sort_keys=True) == json.dumps(mb, sort_keys=True)
    return ma


def test_export_then_run_ssp_reproduces_the_scenario_run(built_fmus, tmp_path):
    scenario = short_trot(tmp_path)
    ssp = tmp_path / "trial.ssp"
    r = subprocess.run([*CLI, "export-ssp", str(scenario), "--out", str(ssp)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for args in ((scenario, "a"), (ssp, "b")):
        r = subprocess.run([*CLI, "run", str(args[0]), "--out", str(tmp_path / args[1]), "--quiet"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    results_name = load_scenario(scenario).spec.output.results
    metrics = assert_same_trial(tmp_path / "a", tmp_path / "b", results_name)
    assert metrics["forward_distance_mm"] > 1 and math.isfinite(metrics["slip"])  # a trial that walked
    assert (tmp_path / "b" / "plan.plan.csv").read_bytes() == (tmp_path / "a" / "plan.plan.csv").read_bytes()
    # the recording shows the scenario that ran (the archive's, as TOML), not the archive's bytes
    from hamr_cosim.viz.readback import read_recording

    doc = read_recording(tmp_path / "b" / "trial.rrd")["/trial/scenario"].column("TextDocument:text")[0][0]
    assert 'name = "short_trot"' in doc and "extrapolate = true" in doc


def test_the_round_trip_loses_nothing_of_the_scenario(built_fmus, tmp_path):
    scenario = short_trot(tmp_path)
    ssp = export_ssp(scenario, tmp_path / "trial.ssp")
    a, b = load_scenario(scenario), load_ssp(ssp)
    da, db = a.spec.model_dump(), b.spec.model_dump()
    for role in da["fmus"]:  # the FMUs are the archive's copies, byte for byte
        assert a.fmu_paths[role].read_bytes() == b.fmu_paths[role].read_bytes()
        da["fmus"][role].pop("fmu"), db["fmus"][role].pop("fmu")
    assert da == db
    assert (a.n_steps, a.steps) == (b.n_steps, b.steps)
    assert export_ssp(scenario, tmp_path / "again.ssp").read_bytes() == ssp.read_bytes()  # reproducible
    b.fmu_paths["mocap"].unlink()  # the unpacked copy, taken by a temporary-files cleaner: unpacked again
    assert load_ssp(ssp).fmu_paths["mocap"].read_bytes() == a.fmu_paths["mocap"].read_bytes()


def test_a_plan_file_travels_in_the_archive(built_fmus, tmp_path):
    plan = SCENARIO_DIR / "plans" / "gait-10hz-cardstock.plan.csv"
    scenario = write(tmp_path / "played.toml", f'''
extends = "{SHIPPED}"
name = "played"
duration_s = 0.02
[plan]
source = "file"
file = "{plan}"
frequency_hz = 10
[gains]
ramp_time = 0.01
''')
    ssp = export_ssp(scenario, tmp_path / "played.ssp")
    assert "resources/plan/gait-10hz-cardstock.plan.csv" in zipfile.ZipFile(ssp).namelist()
    sc = load_ssp(ssp)
    assert sc.plan_file != plan and sc.plan_file.read_bytes() == plan.read_bytes()


def test_the_ssd_is_ssp_1_0(built_fmus, tmp_path):
    import fmpy.ssp.ssd as fmpy_ssd

    scenario = short_trot(tmp_path)
    ssp = export_ssp(scenario, tmp_path / "trial.ssp")
    # fmpy validates the SSD and every SSV it references against the SSP 1.0 schemas it ships
    # (fmpy/ssp/schema/SystemStructureDescription.xsd, ...ParameterValues.xsd, ...Common.xsd)
    ssd = fmpy_ssd.read_ssd(str(ssp), validate=True)
    sc = load_scenario(scenario)
    components = {c.name: c for c in ssd.system.elements}
    assert list(components) == list(sc.spec.fmus)
    assert components["piezo_drive"].source == "resources/piezo_lumped.fmu"
    kinds = {c.name: c.kind for c in components["piezo_drive"].connectors}
    assert kinds["u_sig[1]"] == "input" and kinds["u_act[8]"] == "output" and kinds["Rs"] == "parameter"
    ends = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert ("controller", "u_sig[3]", "piezo_drive", "u_sig[3]") in ends
    assert ("mechanics", "tip_velocity[8]", "piezo_drive", "tip_velocity[8]") in ends
    # the values the master gives the FMUs, typed: the gains and surface.mu among them
    (binding,) = ssd.system.parameterBindings
    values = {p.name: (p.type, p.value, p.unit) for p in binding.parameterValues[0].parameters}
    assert values["controller.Kp_swing"] == ("Real", "0.5", "V/mm")
    assert values["mechanics.mu"][:2] == ("Real", "0.51")

    root = etree.fromstring(zipfile.ZipFile(ssp).read("SystemStructure.ssd"))
    ns = {"ssd": SSD_NS, "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    experiment = root.find("ssd:DefaultExperiment", ns)
    assert float(experiment.get("startTime")) == 0.0 and float(experiment.get("stopTime")) == pytest.approx(0.35)
    units = {u.get("name"): u.find("ssc:BaseUnit", ns).attrib for u in root.findall("ssd:Units/ssc:Unit", ns)}
    assert units["mm"] == {"m": "1", "factor": "0.001"}
    (annotation,) = [a for a in root.findall("ssd:Annotations/ssc:Annotation", ns) if a.get("type") == SCENARIO_ANNOTATION]
    assert 'source = "heuristic"' in annotation[0].text and "extrapolate = true" in annotation[0].text


def typed_scenario(tmp_path: Path) -> Path:
    """An FMU with Integer, Boolean, String, Enumeration and Real parameters and constant inputs,
    each of which changes its output x."""
    fmu = build_test_fmu(tmp_path / "typed", "typed", [
        Var("n", "input", None, 0, type="Integer"), Var("flag", "input", None, False, type="Boolean"),
        Var("mode", "input", None, 1, type="Enumeration", items=("off", "slow", "fast")),
        Var("x", "output", "mm", deps=[]),
        Var("gain", "parameter", None, 1, type="Integer"), Var("on", "parameter", None, True, type="Boolean"),
        Var("label", "parameter", None, "", type="String"),
        Var("start_mode", "parameter", None, 1, type="Enumeration", items=("off", "slow", "fast")),
        Var("level", "parameter", "mm", 0.5),
    ], n_states=1, derivatives="DX[0] = V(on) ? V(gain) * V(n) : 0;",
        outputs="V(x) = X[0] + V(level) + 100 * V(start_mode) + 1000 * V(mode) + 1e4 * V(flag) + 1e5 * strlen(S(label));")
    return write(tmp_path / "typed.toml", f'''
name = "typed"
duration_s = 0.1
[master]
step = 0.01
[fmus.t]
fmu = "{fmu}"
parameters = {{ gain = -4, on = true, label = "abc", start_mode = "fast", level = 0.1 }}
inputs = {{ n = 5, flag = true, mode = "slow" }}
[output]
record = ["t.x"]
''')


def without_our_scenario_annotation(ssp: Path, out: Path) -> Path:
    """The archive as another tool would hand it back: the same SSD, SSV and FMUs, our scenario
    annotation dropped (the master step annotation on DefaultExperiment kept)."""
    with zipfile.ZipFile(ssp) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    root = etree.fromstring(members["SystemStructure.ssd"])
    root.remove(root.find(f"{{{SSD_NS}}}Annotations"))
    members["SystemStructure.ssd"] = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
    return pack(out, members)


def test_typed_values_export_and_import_by_their_types(tmp_path):
    import fmpy.ssp.ssd as fmpy_ssd

    scenario = typed_scenario(tmp_path)
    ssp = export_ssp(scenario, tmp_path / "typed.ssp")
    ssd = fmpy_ssd.read_ssd(str(ssp), validate=True)
    values = {p.name: (p.type, p.value) for p in ssd.system.parameterBindings[0].parameterValues[0].parameters}
    assert values == {"t.gain": ("Integer", "-4"), "t.on": ("Boolean", "true"), "t.label": ("String", "abc"),
                      "t.start_mode": ("Enumeration", "fast"), "t.level": ("Real", "0.1"), "t.n": ("Integer", "5"),
                      "t.flag": ("Boolean", "true"), "t.mode": ("Enumeration", "slow")}
    root = etree.fromstring(zipfile.ZipFile(ssp).read("SystemStructure.ssd"))
    ns = {"ssd": SSD_NS, "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    assert [i.get("name") for i in root.findall("ssd:Enumerations/ssc:Enumeration[@name='Mode']/ssc:Item", ns)] == ["off", "slow", "fast"]
    assert root.find("ssd:System/ssd:Elements/ssd:Component/ssd:Connectors/ssd:Connector[@name='mode']/ssc:Enumeration", ns) is not None

    foreign = load_ssp(without_our_scenario_annotation(ssp, tmp_path / "foreign.ssp"))
    assert foreign.spec.fmus["t"].parameters == {"gain": -4, "on": True, "label": "abc", "start_mode": "fast", "level": 0.1}
    assert foreign.spec.fmus["t"].inputs == {"n": 5, "flag": True, "mode": "slow"}
    assert foreign.spec.master.step == 0.01 and foreign.n_steps == 10
    for path, out in ((scenario, "a"), (ssp, "b"), (tmp_path / "foreign.ssp", "c")):
        assert run_scenario(path, tmp_path / out, isolation="none").status == "ok"
    x = read_results(tmp_path / "a" / "results.parquet")["t.x"]
    assert x[0] == pytest.approx(0.1 + 300 + 2000 + 1e4 + 3e5)  # every value reached the FMU
    for out in ("b", "c"):
        assert np.array_equal(read_results(tmp_path / out / "results.parquet")["t.x"], x)


def test_an_ssv_edited_after_the_export_is_refused_not_ignored(tmp_path):
    ssp = export_ssp(typed_scenario(tmp_path), tmp_path / "typed.ssp")
    with zipfile.ZipFile(ssp) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    ssv = members["resources/parameters.ssv"].decode()
    edits = {"changed": (ssv.replace('value="-4"', 'value="7"'), "t.gain", "the SSV says 7, the annotation's scenario -4"),
             "removed": (re.sub(r'<ssv:Parameter name="t.label">.*?</ssv:Parameter>', "", ssv, flags=re.S), "t.label",
                         "the SSV no longer does")}
    for case, (text, name, words) in edits.items():
        edited = pack(tmp_path / f"{case}.ssp", {**members, "resources/parameters.ssv": text})
        with pytest.raises(ScenarioError) as err:
            load_ssp(edited)
        assert err.value.key == f"resources/parameters.ssv: Parameter '{name}'" and words in str(err.value), str(err.value)
        assert "delete the 'org.hamr-cosim.scenario' annotation" in err.value.fix


def test_fmpys_own_ssp_simulator_runs_the_exported_archive(test_fmus, tmp_path):
    """Another tool reading our archive: fmpy's SSP simulator, given the SSV, steps the system with
    the SSD's connections. It starts every connected input at 0 (our master hands over the initial
    outputs), so the circuit and the legs agree once that transient has decayed."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv

    from hamr_cosim.scenario.ssp_archive import SSV_NAME

    scenario = write(tmp_path / "loop.toml", f'''
name = "loop"
duration_s = 0.2
[fmus.controller]
fmu = "{test_fmus['controller']}"
parameters = {{ amplitude = 80.0, Kp = 2.0 }}
[fmus.piezo_drive]
fmu = "{test_fmus['circuit']}"
[fmus.mechanics]
fmu = "{test_fmus['mechanics']}"
parameters = {{ mu = 0.29 }}
[fmus.mocap]
fmu = "{test_fmus['mocap']}"
{TOY_LOOP_CONNECTIONS}''')
    ssp = export_ssp(scenario, tmp_path / "loop.ssp")
    theirs = simulate_ssp(str(ssp), stop_time=0.2, step_size=0.0004, parameter_set=read_ssv(str(ssp), resource=SSV_NAME))
    assert run_scenario(scenario, tmp_path / "o", isolation="none").status == "ok"
    ours = read_results(tmp_path / "o" / "results.parquet")
    # fmpy's row k holds the values after the step from t_k; ours, those at t_k (before it)
    assert abs(ours["piezo_drive.u_act[3]"][1] - theirs["piezo_drive.u_act[3]"][0]) > 1.0  # the start differs, as said
    for name in ("piezo_drive.u_act[3]", "mechanics.leg_x[1]", "mocap.mocap_leg_x[2]"):
        a, b = ours[name][1:], theirs[name]
        np.testing.assert_allclose(b[250:], a[250:], rtol=0, atol=1e-9 * np.abs(a).max(), err_msg=name)


# -- another tool's SSP ---------------------------------------------------------------------------

def foreign_ssd(*, connections: str, components: str | None = None) -> str:
    components = components if components is not None else '''
      <ssd:Component name="controller" source="resources/controller.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u_sig[1]" kind="output"/>
          <ssd:Connector name="amplitude" kind="parameter"><ssc:Real unit="V"/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="resources/controller.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="piezo_drive" source="resources/circuit.fmu" implementation="CoSimulation"/>
      <ssd:Component name="mechanics" source="resources/mechanics.fmu"/>'''
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="{SSD_NS}" xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="Toy loop (other tool)">
  <ssd:System name="Root">
    <ssd:ParameterBindings>
      <ssd:ParameterBinding>
        <ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="system">
            <ssv:Parameters>
              <ssv:Parameter name="mechanics.mu"><ssv:Real value="0.29"/></ssv:Parameter>
            </ssv:Parameters>
          </ssv:ParameterSet>
        </ssd:ParameterValues>
      </ssd:ParameterBinding>
    </ssd:ParameterBindings>
    <ssd:Elements>{components}
    </ssd:Elements>
    <ssd:Connections>{connections}
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="0.2"/>
</ssd:SystemStructureDescription>
'''


CONTROLLER_SSV = '''<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="controller">
  <ssv:Parameters>
    <ssv:Parameter name="amplitude"><ssv:Real value="80.0"/></ssv:Parameter>
    <ssv:Parameter name="Kp"><ssv:Real value="2.0"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
'''


def element_connections() -> str:
    """The toy loop element by element, as SSP tools write vectors: controller -> circuit ->
    mechanics, the tip velocity back (the controller's leg estimate left to its start value)."""
    lines = []
    for a, ca, b, cb in (("controller", "u_sig", "piezo_drive", "u_sig"), ("piezo_drive", "u_act", "mechanics", "u_act"),
                         ("mechanics", "tip_velocity", "piezo_drive", "tip_velocity")):
        for i in range(1, 9):
            lines.append(f'<ssd:Connection startElement="{a}" startConnector="{ca}[{i}]" endElement="{b}" endConnector="{cb}[{i}]"/>')
    return "\n      " + "\n      ".join(lines)


def pack(path: Path, members: dict[str, bytes | str | Path]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data.read_bytes() if isinstance(data, Path) else data)
    return path


def foreign_members(test_fmus, ssd: str) -> dict:
    return {"SystemStructure.ssd": ssd, "resources/controller.ssv": CONTROLLER_SSV,
            "resources/controller.fmu": test_fmus["controller"], "resources/circuit.fmu": test_fmus["circuit"],
            "resources/mechanics.fmu": test_fmus["mechanics"]}


def test_another_tools_ssp_runs_as_the_scenario_it_describes(test_fmus, tmp_path):
    ssp = pack(tmp_path / "other.ssp", foreign_members(test_fmus, foreign_ssd(connections=element_connections())))
    sc = load_ssp(ssp)
    assert sc.spec.name == "Toy_loop__other_tool_" and sc.duration == pytest.approx(0.2)
    assert sc.spec.fmus["controller"].parameters == {"amplitude": 80.0, "Kp": 2.0}
    assert sc.spec.fmus["controller"].inputs == {f"leg_est_x[{i}]": 0.0 for i in range(1, 5)}  # SSP: the FMU's start value
    assert sc.spec.fmus["mechanics"].parameters == {"mu": 0.29}
    assert sc.spec.fmus["piezo_drive"].interface == "cs"

    # the same trial written as a scenario by hand
    toml = write(tmp_path / "same.toml", f'''
name = "same"
duration_s = 0.2
[fmus.controller]
fmu = "{test_fmus['controller']}"
parameters = {{ amplitude = 80.0, Kp = 2.0 }}
inputs = {{ leg_est_x = 0.0 }}
[fmus.piezo_drive]
fmu = "{test_fmus['circuit']}"
interface = "cs"
[fmus.mechanics]
fmu = "{test_fmus['mechanics']}"
parameters = {{ mu = 0.29 }}
[[connections]]
from = "controller.u_sig"
to = "piezo_drive.u_sig"
[[connections]]
from = "piezo_drive.u_act"
to = "mechanics.u_act"
[[connections]]
from = "mechanics.tip_velocity"
to = "piezo_drive.tip_velocity"
''')
    a = run_scenario(toml, tmp_path / "a", isolation="none")
    r = subprocess.run([*CLI, "run", str(ssp), "--out", str(tmp_path / "b"), "--quiet"], capture_output=True, text=True)
    assert a.status == "ok" and r.returncode == 0, r.stderr
    assert_same_trial(tmp_path / "a", tmp_path / "b", sc.spec.output.results)
    moved = read_results(tmp_path / "b" / sc.spec.output.results)["mechanics.com_x"]
    assert moved[-1] != moved[0]  # the loop did something: the drive reached the mechanics


def test_foreign_master_step_comes_from_the_fmus_default_experiments(built_fmus, tmp_path):
    """Our own FMUs declare their rates (0.4 ms, mocap 2 ms) as DefaultExperiment stepSize."""
    fmus = FMU_BUILD_DIR
    ssd = foreign_ssd(components='''
      <ssd:Component name="mechanics" source="resources/sfb_mechanics.fmu"/>
      <ssd:Component name="mocap" source="resources/mocap.fmu"/>''', connections='''
      <ssd:Connection startElement="mechanics" startConnector="leg_x[1]" endElement="mocap" endConnector="leg_x[1]"/>''')
    ssp = pack(tmp_path / "rates.ssp", {"SystemStructure.ssd": ssd, "resources/sfb_mechanics.fmu": fmus / "sfb_mechanics.fmu",
                                        "resources/mocap.fmu": fmus / "mocap.fmu"})
    sc = load_ssp(ssp)
    assert sc.spec.master.step == 0.0004 and sc.steps["mocap"] == pytest.approx(0.002) and sc.ratios["mechanics"] == 1


# -- bad archives ------------------------------------------------------------------------------

def bad_cases(test_fmus, tmp_path) -> dict[str, tuple[Path, str, str]]:
    """case -> (archive, the element named, words of the message)."""
    good = foreign_members(test_fmus, foreign_ssd(connections=element_connections()))
    (tmp_path / "text.ssp").write_text("name = 'a scenario, not an archive'\n")
    no_fmu = dict(good)
    del no_fmu["resources/circuit.fmu"]
    return {
        "not a zip": (tmp_path / "text.ssp", "(file)", "not a zip archive"),
        "no ssd": (pack(tmp_path / "no_ssd.ssp", {"System.ssd": good["SystemStructure.ssd"]}), "SystemStructure.ssd",
                   "no SystemStructure.ssd at its root (it holds System.ssd)"),
        "member outside the archive": (pack(tmp_path / "slip.ssp", {**good, "../evil.txt": "x"}), "../evil.txt",
                                       "leaves the archive"),
        "ssd not xml": (pack(tmp_path / "broken.ssp", {**good, "SystemStructure.ssd": good["SystemStructure.ssd"][:-40]}),
                        "SystemStructure.ssd", "not well-formed XML"),
        "fmu missing": (pack(tmp_path / "no_fmu.ssp", no_fmu), "Component 'piezo_drive'",
                        "its FMU 'resources/circuit.fmu' is not in the archive"),
        "connector not in fmu": (
            pack(tmp_path / "connector.ssp", {**good, "SystemStructure.ssd": foreign_ssd(
                connections=element_connections()).replace('name="amplitude" kind', 'name="amplitud" kind')}),
            "Component 'controller', Connector 'amplitud'", "has no variable 'amplitud' (did you mean 'amplitude'?)"),
        "two components of one name": (
            pack(tmp_path / "twice.ssp", {**good, "SystemStructure.ssd": foreign_ssd(connections=element_connections()).replace(
                '<ssd:Component name="mechanics" source="resources/mechanics.fmu"/>',
                '<ssd:Component name="mechanics" source="resources/mechanics.fmu"/>' * 2)}),
            "Component 'mechanics'", "two components have this name"),
        "connector of the wrong kind": (
            pack(tmp_path / "kind.ssp", {**good, "SystemStructure.ssd": foreign_ssd(
                connections=element_connections()).replace('name="u_sig[1]" kind="output"', 'name="u_sig[1]" kind="input"')}),
            "Component 'controller', Connector 'u_sig[1]'", "the connector's kind is input, the FMU variable's causality output"),
        "connection to no variable": (
            pack(tmp_path / "connection.ssp", {**good, "SystemStructure.ssd": foreign_ssd(
                connections=element_connections().replace('endConnector="u_act[2]"', 'endConnector="u_actuator[2]"'))}),
            "Connection 10 (piezo_drive.u_act[2] -> mechanics.u_actuator[2])", "has no variable 'u_actuator[2]'"),
        "ssv names no variable": (
            pack(tmp_path / "ssv.ssp", {**good, "resources/controller.ssv": CONTROLLER_SSV.replace('"Kp"', '"Kq"')}),
            "ParameterBinding 'resources/controller.ssv', Parameter 'Kq'", "has no variable 'Kq'"),
        "no duration": (
            pack(tmp_path / "duration.ssp", {**good, "SystemStructure.ssd": foreign_ssd(connections=element_connections()).replace(
                '<ssd:DefaultExperiment startTime="0.0" stopTime="0.2"/>', "")}),
            "DefaultExperiment", "no stopTime"),
    }


def test_each_bad_archive_gives_one_clear_error(test_fmus, tmp_path):
    for case, (ssp, element, words) in bad_cases(test_fmus, tmp_path).items():
        with pytest.raises(ScenarioError) as err:
            load_ssp(ssp)
        message = str(err.value)
        assert message.startswith(f"{ssp}: [") and element in err.value.key and words in message, (case, message)
        assert "Fix: " in message and len(err.value.fix) > 10, (case, message)


def test_the_cli_reports_a_bad_archive_in_one_line_exit_2(test_fmus, tmp_path):
    cases = bad_cases(test_fmus, tmp_path)
    for case, command in (("not a zip", "validate"), ("connector not in fmu", "run")):
        ssp, element, words = cases[case]
        r = subprocess.run([*CLI, command, str(ssp), "--out", str(tmp_path / "o")], capture_output=True, text=True)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith(f"error: {ssp}: [") and words in r.stderr and r.stderr.count("\n") == 1, r.stderr
        assert not (tmp_path / "o").exists()  # nothing ran
    r = subprocess.run([*CLI, "export-ssp", str(SHIPPED), "--out", str(tmp_path / "trial.zip")], capture_output=True, text=True)
    assert r.returncode == 2 and "ends in .ssp" in r.stderr and not (tmp_path / "trial.zip").exists()


def test_validate_accepts_an_exported_ssp(built_fmus, tmp_path):
    ssp = export_ssp(short_trot(tmp_path), tmp_path / "trial.ssp")
    r = subprocess.run([*CLI, "validate", str(ssp)], capture_output=True, text=True)
    assert r.returncode == 0 and "ok — 5 FMUs" in r.stdout, r.stderr
    assert math.isclose(load_ssp(ssp).duration, 0.35)
