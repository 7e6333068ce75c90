"""An SSP 1.0 archive read as a scenario document (the TOML's tables), checked by the scenario
loader like any scenario file.

* Ours (the `org.hamr-cosim.scenario` annotation): the annotation's scenario document, each role's
  FMU the one its SSD component names, a plan file the one packed in the archive.
* Another tool's (no annotation): components become roles (component name = role), the FMU their
  source; connections become `[[connections]]` (one output to its inputs); the SSV values bound to
  the system (`component.variable`) or to a component (its variable names, after the binding's
  prefix) become the role's `parameters`, or `inputs` for an FMU input; an input neither connected
  nor given a value takes the FMU's start value (SSP's rule: another tool runs it so);
  DefaultExperiment gives the start time and the duration; the master step is our
  `org.hamr-cosim.master` annotation's, else the smallest FMU DefaultExperiment stepSize (each FMU
  steps at its own where that is a whole multiple of it), else the scenario default.

The archive is unpacked once into a folder named by its content's hash under the temporary
directory, where the FMUs stay for the run (and later runs of the same archive).
"""

from __future__ import annotations

import difflib
import hashlib
import io
import math
import os
import re
import shutil
import tempfile
import tomllib
import zipfile
from pathlib import Path, PurePosixPath

from lxml import etree
from pydantic import ValidationError

from hamr_cosim.fmitypes import BOOLEAN, FLOAT, STRING, fmi_major, fmi_type
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.schema import ROLE_NAME, MasterSettings, Scenario

# What the SSP writer (hamr_cosim.ssp.write) and this reader share: namespaces, archive layout, our annotations.
SSD_NAME = "SystemStructure.ssd"  # the archive's system structure (SSP 1.0, 5.1: the default entry)
SSV_NAME = "resources/parameters.ssv"
RESOURCES = "resources/"

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "hc": "https://github.com/hamr-cosim/ssp",  # our annotations' elements
}

# Reverse-domain annotation types (SSP 1.0 requires them unique to their owner).
SCENARIO_ANNOTATION = "org.hamr-cosim.scenario"  # the whole scenario document, TOML
MASTER_ANNOTATION = "org.hamr-cosim.master"  # on DefaultExperiment: the master's fixed step (SSP 1.0 has no field for it)

FMU_TYPE = "application/x-fmu-sharedlibrary"
IMPLEMENTATION = {"cs": "CoSimulation", "me": "ModelExchange"}  # [fmus.<role>] interface -> Component implementation


def q(prefix: str, tag: str) -> str:
    """An element name in Clark notation for lxml: q('ssd', 'System')."""
    return f"{{{NS[prefix]}}}{tag}"

UNPACK_ROOT = "hamr-cosim-ssp"  # under tempfile.gettempdir()
ELEMENT = re.compile(r"^(.+)\[(\d+)\]$")
INTERFACE = {implementation: interface for interface, implementation in IMPLEMENTATION.items()}


def read_ssp_document(path: str | Path) -> dict:
    """The scenario document (as `tomllib` would return a scenario TOML's) of an SSP archive."""
    path = Path(path)
    folder = _unpacked(path)
    root = _parse_ssd(path, folder)
    annotation = _scenario_annotation(root)
    import fmpy.ssp.ssd as fmpy_ssd

    try:  # fmpy reads the structure: components, connectors, connections, parameter bindings (and their SSVs)
        ssd = fmpy_ssd.read_ssd(str(path), validate=False)
    except Exception as err:  # noqa: BLE001 - lxml, KeyError of a missing SSV, ...: one message
        raise ScenarioError(path, SSD_NAME, f"fmpy cannot read the system structure ({type(err).__name__}: {err}).",
                            "write the SSD as SSP 1.0 describes it (every referenced .ssv packed in the archive).") from None
    components = _components(path, folder, ssd.system)
    if annotation is not None:
        document = _our_document(path, folder, annotation, components)
        _check_values_unedited(path, ssd, document)
        return document
    return _foreign_document(path, root, ssd, components)


# -- the archive ---------------------------------------------------------------------------------

def _unpacked(path: Path) -> Path:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(path, "(file)", "the SSP archive does not exist.", "give the path of an existing .ssp file.") from None
    except OSError as err:
        raise ScenarioError(path, "(file)", f"the file cannot be read ({err.strerror or err}).",
                            "check the file's permissions.") from None
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise ScenarioError(path, "(file)", "the file is not a zip archive, so not an SSP (an .ssp is a zip of "
                                            "SystemStructure.ssd and its resources).",
                            "give an archive written by `hamr-cosim export-ssp` or another SSP tool.")
    folder = Path(tempfile.gettempdir()) / UNPACK_ROOT / hashlib.sha256(data).hexdigest()[:24]
    staging = None
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            _check_members(path, zf.namelist())
            if _complete(folder, zf):  # unpacked before (a temporary-files cleaner may have taken some since)
                return folder
            folder.parent.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
            zf.extractall(staging)
    except zipfile.BadZipFile as err:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        raise ScenarioError(path, "(file)", f"the zip archive is damaged ({err}).", "export or copy the .ssp again.") from None
    shutil.rmtree(folder, ignore_errors=True)  # an incomplete earlier copy
    try:
        os.replace(staging, folder)
    except OSError:  # another process unpacked the same archive meanwhile
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def _check_members(path: Path, names: list[str]) -> None:
    if SSD_NAME not in names:
        others = [n for n in names if n.lower().endswith(".ssd")]
        found = f" (it holds {', '.join(others)})" if others else " (it holds no .ssd)"
        raise ScenarioError(path, SSD_NAME, f"the archive has no {SSD_NAME} at its root{found}.",
                            f"name the system structure {SSD_NAME}, at the archive's top level.")
    for name in names:
        if name.startswith("/") or ".." in PurePosixPath(name).parts or "\\" in name:
            raise ScenarioError(path, name, "an archive member's path leaves the archive ('..' or absolute).",
                                "pack the files with paths relative to the archive's root.")


def _complete(folder: Path, zf: zipfile.ZipFile) -> bool:
    try:
        return all((folder / i.filename).stat().st_size == i.file_size for i in zf.infolist() if not i.is_dir())
    except OSError:
        return False


def _parse_ssd(path: Path, folder: Path):
    try:
        root = etree.parse(str(folder / SSD_NAME), etree.XMLParser(resolve_entities=False, no_network=True)).getroot()
    except etree.XMLSyntaxError as err:
        raise ScenarioError(path, SSD_NAME, f"the SSD is not well-formed XML ({err}).", "correct the XML at that line.") from None
    if root.tag != q("ssd", "SystemStructureDescription"):
        raise ScenarioError(path, SSD_NAME, f"the root element is <{etree.QName(root).localname}> in "
                                            f"'{etree.QName(root).namespace}', not SSP 1.0's SystemStructureDescription.",
                            f"write an SSP 1.0 SSD (namespace {NS['ssd']}).")
    return root


def _scenario_annotation(root) -> str | None:
    for a in root.findall("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == SCENARIO_ANNOTATION:
            holder = a.find("hc:Scenario", NS)
            return holder.text or "" if holder is not None else ""
    return None


def _components(path: Path, folder: Path, system) -> dict[str, tuple[Path, object]]:
    """component name -> (its unpacked FMU, the fmpy Component), every one checked."""
    from fmpy.ssp.ssd import Component

    out = {}
    for element in system.elements:
        where = f"{SSD_NAME}: {type(element).__name__} '{element.name}'"
        if not isinstance(element, Component):
            raise ScenarioError(path, where, "nested systems and signal dictionaries are not hosted by hamr-cosim's master.",
                                "flatten the system: its FMU components directly in the top-level System.")
        if element.type not in (None, FMU_TYPE):
            raise ScenarioError(path, where, f"the component's type is '{element.type}', not an FMU.",
                                f"use components of type {FMU_TYPE} (an .fmu in the archive).")
        if not element.name or not ROLE_NAME.match(element.name):
            raise ScenarioError(path, where, "the component's name is not an identifier (it becomes the role's name).",
                                "rename it with letters, digits and underscores, starting with a letter.")
        source = element.source or ""
        fmu = folder / PurePosixPath(source)
        if not source or ".." in PurePosixPath(source).parts or source.startswith("/") or not fmu.is_file():
            raise ScenarioError(path, where, f"its FMU '{source}' is not in the archive.",
                                "pack the FMU in the archive (e.g. resources/name.fmu) and give that path as the source.")
        if element.name in out:
            raise ScenarioError(path, where, "two components have this name.", "give each component its own name.")
        out[element.name] = (fmu, element)
    if not out:
        raise ScenarioError(path, f"{SSD_NAME}: System", "the system has no FMU components.", "add ssd:Component elements.")
    return out


# -- our own SSP ---------------------------------------------------------------------------------

def _our_document(path: Path, folder: Path, text: str, components: dict) -> dict:
    where = f"{SSD_NAME}: Annotation '{SCENARIO_ANNOTATION}'"
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, where, f"the scenario it holds is not valid TOML ({err}).",
                            "export the scenario again, or remove the annotation to import the SSP as another tool's.") from None
    roles = document.get("fmus")
    if not isinstance(roles, dict) or set(roles) != set(components):
        raise ScenarioError(path, where, f"its roles {sorted(roles or {})} are not the SSD's components {sorted(components)}.",
                            "export the scenario again, or remove the annotation to import the SSP as another tool's.")
    for role, (fmu, _) in components.items():
        roles[role]["fmu"] = str(fmu)
    plan = document.get("plan")
    if isinstance(plan, dict) and isinstance(plan.get("file"), str) and not Path(plan["file"]).is_absolute():
        plan["file"] = str(folder / PurePosixPath(plan["file"]))
    return document


def _check_values_unedited(path: Path, ssd, document: dict) -> None:
    """Our SSV is written from the annotation's scenario, for other tools; the scenario is what runs.
    A value changed, added or removed in the SSV since (in another tool) would be ignored, so it is
    refused instead."""
    try:
        spec = Scenario.model_validate(document)
    except ValidationError:
        return  # the loader reports the scenario's own error
    expected: dict[str, object] = {}
    for role, rs in spec.fmus.items():
        for name, value in {**rs.parameters, **rs.inputs}.items():
            if isinstance(value, list):
                expected.update({f"{role}.{name}[{i}]": v for i, v in enumerate(value, 1)})
            else:
                expected[f"{role}.{name}"] = value
    if spec.surface is not None:
        expected[f"{spec.surface.role}.{spec.surface.parameter}"] = spec.surface.mu
    if spec.gains is not None:
        expected.update({f"{spec.gains.role}.{k}": v for k, v in spec.gains.as_parameters().items()})
    fix = ("change the value in the scenario TOML of the annotation instead (it is what runs), or delete the "
           f"'{SCENARIO_ANNOTATION}' annotation to import the archive as another tool's SSP")
    found = set()
    for binding in ssd.system.parameterBindings:
        if binding.source != SSV_NAME:
            continue
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                where = f"{SSV_NAME}: Parameter '{p.name}'"
                value = _ssv_value(path, where, p)
                base = ELEMENT.sub(r"\1", p.name)  # one scenario value for all of a vector's elements
                key = p.name if p.name in expected else base
                if key not in expected:
                    raise ScenarioError(path, where, "the SSV sets a value the annotation's scenario does not give "
                                                     "(it was added after the export).", f"{fix}.")
                want = expected[key]
                found.add(key)
                enumeration_by_name = p.type == "Enumeration"  # the scenario may name the item or give its value
                if not enumeration_by_name and (value != want or isinstance(value, bool) != isinstance(want, bool)):
                    raise ScenarioError(path, where, f"the SSV says {value!r}, the annotation's scenario {want!r} (the SSV "
                                                     f"was edited after the export).", f"{fix}.")
    missing = [k for k in expected if k not in found]
    if missing:
        raise ScenarioError(path, f"{SSV_NAME}: Parameter '{missing[0]}'", "the annotation's scenario gives this value and "
                                                                         "the SSV no longer does (removed after the export).",
                            f"{fix}.")


# -- another tool's SSP --------------------------------------------------------------------------

def _foreign_document(path: Path, root, ssd, components: dict) -> dict:
    from fmpy import read_model_description

    descriptions = {}
    for name, (fmu, component) in components.items():
        where = f"{SSD_NAME}: Component '{name}'"
        try:
            descriptions[name] = read_model_description(str(fmu), validate=False)
        except Exception as err:  # noqa: BLE001 - fmpy's errors are of many kinds
            raise ScenarioError(path, where, f"its FMU '{component.source}' cannot be read ({err}).",
                                "pack a valid FMI 2.0 or 3.0 FMU.") from None
        variables = _variable_names(descriptions[name])
        by_name = {v.name: v for v in descriptions[name].modelVariables}
        for connector in component.connectors:
            here = f"{where}, Connector '{connector.name}'"
            _need_variable(path, here, name, component.source, connector.name, variables,
                           "rename the connector to a variable of the FMU, or remove it")
            causality = by_name[_base(connector.name, by_name)].causality
            if connector.kind in ("input", "output") and causality != connector.kind:
                raise ScenarioError(path, here, f"the connector's kind is {connector.kind}, the FMU variable's causality {causality}.",
                                    f'write kind="{causality}" (SSP: a connector has its variable\'s causality).')

    connections: dict[tuple[str, str], list[str]] = {}
    fed: set[tuple[str, str]] = set()
    for i, c in enumerate(ssd.system.connections):
        where = f"{SSD_NAME}: Connection {i + 1} ({c.startElement}.{c.startConnector} -> {c.endElement}.{c.endConnector})"
        if c.startElement is None or c.endElement is None:
            raise ScenarioError(path, where, "it connects a connector of the system itself; hamr-cosim's master runs "
                                             "closed systems of FMUs.", "connect component connectors to component connectors.")
        if getattr(c, "linearTransformation", None) is not None:
            raise ScenarioError(path, where, "it has a LinearTransformation, which the master does not apply (it converts "
                                             "between declared units only).", "remove the transformation, or declare the units in the FMUs.")
        for element, connector in ((c.startElement, c.startConnector), (c.endElement, c.endConnector)):
            if element not in components:
                close = difflib.get_close_matches(element, list(components), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise ScenarioError(path, where, f"'{element}' is not a component of the system{hint}.",
                                    f"name one of {sorted(components)}.")
            _need_variable(path, where, element, components[element][1].source, connector,
                           _variable_names(descriptions[element]), "name a variable of the FMU")
        connections.setdefault((c.startElement, c.startConnector), []).append(f"{c.endElement}.{c.endConnector}")
        fed.add((c.endElement, c.endConnector))

    values = _bound_values(path, ssd, components, descriptions)
    # (fmpy's Component leaves the implementation out)
    implementations = {c.get("name"): c.get("implementation") for c in root.findall("ssd:System/ssd:Elements/ssd:Component", NS)}
    fmus = {}
    for name, (fmu, component) in components.items():
        md = descriptions[name]
        parameters, inputs = {}, {}
        by_name = {v.name: v for v in md.modelVariables}
        for vname, value in values.get(name, {}).items():
            (inputs if by_name[_base(vname, by_name)].causality == "input" else parameters)[vname] = value
        for v in md.modelVariables:  # SSP: an input nobody feeds keeps the FMU's start value
            if v.causality == "input" and (name, v.name) not in fed and v.name not in inputs and v.start is not None \
                    and not v.dimensions:
                inputs[v.name] = _start_value(v, fmi_major(md))
        table = {"fmu": str(fmu)}
        if implementations.get(name) in INTERFACE:
            table["interface"] = INTERFACE[implementations[name]]
        if parameters:
            table["parameters"] = parameters
        if inputs:
            table["inputs"] = inputs
        fmus[name] = table

    # the outputs the SSD declares as connectors are the trial's results (connected ones are anyway)
    sources = {(e, c) for e, c in connections}
    record = [f"{name}.{connector.name}" for name, (_, component) in components.items() for connector in component.connectors
              if connector.kind == "output" and (name, connector.name) not in sources
              and _recordable(descriptions[name], connector.name)]

    start, stop = _default_experiment(path, root)
    master_step = _master_step(path, root, descriptions)
    for name, md in descriptions.items():
        h = _fmu_step(md)
        if h is not None and h > master_step and math.isclose(round(h / master_step) * master_step, h, rel_tol=1e-9):
            fmus[name]["step"] = h
    return {
        "name": _run_name(ssd.name or ssd.system.name, path),
        "description": f"imported from the SSP {path.name}",
        "duration_s": stop - start,
        "master": {"step": master_step, "start_time": start},
        "fmus": fmus,
        "connections": [{"from": f"{e}.{c}", "to": targets if len(targets) > 1 else targets[0]}
                        for (e, c), targets in connections.items()],
        "output": {"record": record},
    }


def _recordable(md, name: str) -> bool:
    """The results hold numbers: every type but String (and FMI 3 Binary, Clock)."""
    by_name = {v.name: v for v in md.modelVariables}
    var = by_name.get(_base(name, by_name))
    t = fmi_type(fmi_major(md), var.type) if var is not None else None
    return t is not None and t.kind != STRING


def _variable_names(md) -> set[str]:
    """The FMU's variables (an FMI 3 array's elements, name[i], are checked by their base name)."""
    return {v.name for v in md.modelVariables}


def _base(name: str, by_name: dict) -> str:
    m = ELEMENT.match(name)
    return m.group(1) if name not in by_name and m else name


def _need_variable(path: Path, where: str, element: str, source: str, name: str, variables: set[str], fix: str) -> None:
    m = ELEMENT.match(name)
    if name in variables or (m and m.group(1) in variables):
        return
    close = difflib.get_close_matches(name, sorted(variables), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise ScenarioError(path, where, f"the FMU of '{element}' ({source}) has no variable '{name}'{hint}.", f"{fix}.")


def _bound_values(path: Path, ssd, components: dict, descriptions: dict) -> dict[str, dict]:
    """component -> {variable: value} from the parameter bindings of the system (names
    component.variable) and of the components (the component's variable names)."""
    out: dict[str, dict] = {}

    def take(binding, owner: str | None, where: str) -> None:
        prefix = binding.prefix or ""
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                name = p.name or ""
                here = f"{where}, Parameter '{name}'"
                if prefix and name.startswith(prefix):
                    name = name[len(prefix):]
                element = owner
                if element is None:
                    element, _, name = name.partition(".")
                    if element not in components:
                        raise ScenarioError(path, here, f"a parameter bound to the system is named component.variable; "
                                                        f"'{element}' is not a component.", f"name one of {sorted(components)}.")
                _need_variable(path, here, element, components[element][1].source, name,
                               _variable_names(descriptions[element]), "name a variable of the FMU")
                out.setdefault(element, {})[name] = _ssv_value(path, here, p)

    for binding in ssd.system.parameterBindings:
        take(binding, None, f"{SSD_NAME}: System '{ssd.system.name}' ParameterBinding '{binding.source or 'inline'}'")
    for name, (_, component) in components.items():
        for binding in component.parameterBindings:
            take(binding, name, f"{SSD_NAME}: Component '{name}' ParameterBinding '{binding.source or 'inline'}'")
    return out


def _ssv_value(path: Path, where: str, p):
    """A typed SSV value as the scenario's TOML value (the master checks it against the FMU's type)."""
    text = p.value
    try:
        if p.type == "Real":
            return float(text)
        if p.type == "Integer":
            return int(text)
        if p.type == "Boolean":
            if text in ("true", "1"):
                return True
            if text in ("false", "0"):
                return False
            raise ValueError(text)
        if p.type in ("String", "Enumeration"):  # an Enumeration by its item's name
            if text is None:
                raise ValueError("no value")
            return text
    except (TypeError, ValueError):
        raise ScenarioError(path, where, f"the {p.type} value {text!r} is not one.", f"give a valid {p.type} value.") from None
    raise ScenarioError(path, where, f"the parameter's type is {p.type or 'missing'}; the master takes Real, Integer, "
                                     f"Boolean, String and Enumeration values.", "give the value as one of those.")


def _start_value(v, major: int):
    """The FMU's start value of a scalar variable (fmpy keeps it as text) as a scenario value."""
    t = fmi_type(major, v.type)
    text = str(v.start)
    if t is None or t.kind == STRING:
        return text
    if t.kind == FLOAT:
        return float(text)
    if t.kind == BOOLEAN:
        return text.lower() in ("true", "1")
    return int(text)  # integers, and an enumeration by its value


def _default_experiment(path: Path, root) -> tuple[float, float]:
    where = f"{SSD_NAME}: DefaultExperiment"
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is None or experiment.get("stopTime") is None:
        raise ScenarioError(path, where, "the SSD gives no stopTime, so the trial has no duration.",
                            'add <ssd:DefaultExperiment startTime="0" stopTime="..."/> after the System.')
    try:
        start, stop = float(experiment.get("startTime", "0")), float(experiment.get("stopTime"))
    except ValueError:
        raise ScenarioError(path, where, "startTime and stopTime must be numbers.", "write them as decimal numbers (s).") from None
    if not (math.isfinite(start) and math.isfinite(stop) and stop > start >= 0):
        raise ScenarioError(path, where, f"startTime {start:g} s and stopTime {stop:g} s give no trial.",
                            "give 0 <= startTime < stopTime.")
    return start, stop


def _master_step(path: Path, root, descriptions: dict) -> float:
    for a in root.findall("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == MASTER_ANNOTATION:
            fixed = a.find("hc:FixedStepMaster", NS)
            if fixed is not None and fixed.get("stepSize"):
                try:
                    return float(fixed.get("stepSize"))
                except ValueError:
                    raise ScenarioError(path, f"{SSD_NAME}: DefaultExperiment Annotation '{MASTER_ANNOTATION}'",
                                        f"stepSize {fixed.get('stepSize')!r} is not a number.",
                                        "give the master step in seconds, e.g. stepSize=\"0.0004\".") from None
    steps = [h for h in (_fmu_step(md) for md in descriptions.values()) if h is not None]
    return min(steps) if steps else MasterSettings().step


def _fmu_step(md) -> float | None:
    experiment = md.defaultExperiment
    h = getattr(experiment, "stepSize", None) if experiment is not None else None
    try:
        h = float(h) if h is not None else None
    except ValueError:
        return None
    return h if h is not None and math.isfinite(h) and h > 0 else None


def _run_name(name: str | None, path: Path) -> str:
    text = re.sub(r"[^A-Za-z0-9_.-]", "_", name or "").lstrip(".")
    return text[:128] or re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem).lstrip(".") or "ssp"
