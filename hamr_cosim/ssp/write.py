"""`export_ssp`: a scenario as an SSP 1.0 archive.

The archive holds the scenario's FMUs (resources/), a SystemStructure.ssd (components with their
FMU and connectors typed and with units, the connections element by element, the default
experiment and, as our annotation on it, the master step) and resources/parameters.ssv with the
values the master gives each FMU (the roles' parameters and input values, and the scenario-level
ones that become FMU parameters: surface.mu, the gains), bound at the system level as
`role.variable`. What SSP cannot say (the plan, metrics, output, master options, connection
options) is kept by the `org.hamr-cosim.scenario` annotation: the whole scenario document, so an
import by hamr-cosim runs exactly the scenario that was exported.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import tomli_w
from lxml import etree

from hamr_cosim.atomic import replacing
from hamr_cosim.fmitypes import BOOLEAN, ENUMERATION, FLOAT, INTEGER, STRING, fmi_type
from hamr_cosim.cosim.system import Role, System, build_system
from hamr_cosim.units import BASE
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import SSP_SUFFIX, load_scenario, read_scenario_document
from hamr_cosim.scenario.ssp_archive import (FMU_TYPE, IMPLEMENTATION, MASTER_ANNOTATION, NS, RESOURCES, SCENARIO_ANNOTATION,
                                             SSD_NAME, SSV_NAME, q)

SSC_TYPE = {FLOAT: "Real", INTEGER: "Integer", BOOLEAN: "Boolean", STRING: "String", ENUMERATION: "Enumeration"}
FIXED_TIME = (1980, 1, 1, 0, 0, 0)  # zip entries' time: the same scenario exports to the same bytes


def export_ssp(scenario: str | Path, out: str | Path) -> Path:
    """Write `scenario` (a TOML, or an .ssp) as the SSP archive `out`; every check of `validate`
    runs first, so a bad scenario writes nothing (ScenarioError)."""
    scenario, out = Path(scenario), Path(out)
    if out.suffix.lower() != SSP_SUFFIX:  # `run` and `validate` know an archive by its suffix
        raise ScenarioError(out, "(output file)", "an SSP archive's name ends in .ssp.",
                            f"write the archive as {out.with_suffix(SSP_SUFFIX).name}.")
    sc = load_scenario(scenario)
    system = build_system(sc, plan_file=None)
    document = read_scenario_document(scenario)  # `extends` resolved: the archive stands alone

    resources = _resource_names(sc.fmu_paths)
    for role, name in resources.items():
        document["fmus"][role]["fmu"] = name
    files = {name: sc.fmu_paths[role] for role, name in resources.items()}
    if sc.plan_file is not None:
        plan_name = f"{RESOURCES}plan/{sc.plan_file.name}"
        document["plan"]["file"] = plan_name
        files[plan_name] = sc.plan_file

    ssd = _ssd(system, resources, tomli_w.dumps(document))
    ssv = _ssv(system)
    with replacing(out) as tmp, zipfile.ZipFile(tmp, "w") as zf:  # a reader never sees half an archive
        _add(zf, SSD_NAME, _xml_bytes(ssd), zipfile.ZIP_DEFLATED)
        _add(zf, SSV_NAME, _xml_bytes(ssv), zipfile.ZIP_DEFLATED)
        for name, path in files.items():
            _add(zf, name, path.read_bytes(), zipfile.ZIP_STORED)  # an FMU is a zip already
    return out


def _resource_names(fmu_paths: dict[str, Path]) -> dict[str, str]:
    """role -> resources/<file name>; a role whose FMU shares another file's name (not its path)
    gets its role's name in front."""
    names: dict[str, str] = {}
    taken: dict[str, Path] = {}
    for role, path in fmu_paths.items():
        name = f"{RESOURCES}{path.name}"
        if taken.get(name, path) != path:
            name = f"{RESOURCES}{role}_{path.name}"
        taken[name] = path
        names[role] = name
    return names


def _add(zf: zipfile.ZipFile, name: str, data: bytes, compression: int) -> None:
    info = zipfile.ZipInfo(name, FIXED_TIME)
    info.compress_type = compression
    zf.writestr(info, data)


def _xml_bytes(root) -> bytes:
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _ssd(system: System, resources: dict[str, str], scenario_toml: str):
    sc = system.scenario
    spec = sc.spec
    root = etree.Element(q("ssd", "SystemStructureDescription"), nsmap={k: NS[k] for k in ("ssd", "ssc")},
                         version="1.0", name=spec.name, generationTool="hamr-cosim")
    if spec.description:
        root.set("description", spec.description)
    top = etree.SubElement(root, q("ssd", "System"), name=spec.name)
    bindings = etree.SubElement(top, q("ssd", "ParameterBindings"))
    etree.SubElement(bindings, q("ssd", "ParameterBinding"), source=SSV_NAME)  # names role.variable: bound here
    elements = etree.SubElement(top, q("ssd", "Elements"))
    units: dict[str, object] = {}
    enumerations: dict[str, object] = {}
    for name, role in system.roles.items():
        component = etree.SubElement(elements, q("ssd", "Component"), name=name, type=FMU_TYPE, source=resources[name])
        interface = spec.fmus[name].interface
        if interface in IMPLEMENTATION:
            component.set("implementation", IMPLEMENTATION[interface])
        connectors = etree.SubElement(component, q("ssd", "Connectors"))
        for cname, kind in _connectors(role):
            connector = etree.SubElement(connectors, q("ssd", "Connector"), name=cname, kind=kind)
            _connector_type(connector, role, cname, units, enumerations)
    if system.links:
        connections = etree.SubElement(top, q("ssd", "Connections"))
        for link in system.links:
            etree.SubElement(connections, q("ssd", "Connection"), startElement=link.src_role, startConnector=link.src,
                             endElement=link.dst_role, endConnector=link.dst)
    if enumerations:
        table = etree.SubElement(root, q("ssd", "Enumerations"))
        for ename, items in enumerations.items():
            enum = etree.SubElement(table, q("ssc", "Enumeration"), name=ename)
            for item in items:
                etree.SubElement(enum, q("ssc", "Item"), name=item.name, value=str(item.value))
    if units:
        _units(root, "ssd", units)
    start = spec.master.start_time
    experiment = etree.SubElement(root, q("ssd", "DefaultExperiment"), startTime=repr(start),
                                  stopTime=repr(start + sc.duration))
    master = _annotation(experiment, MASTER_ANNOTATION)
    etree.SubElement(master, q("hc", "FixedStepMaster"), stepSize=repr(spec.master.step))
    holder = _annotation(root, SCENARIO_ANNOTATION)
    etree.SubElement(holder, q("hc", "Scenario"), format="toml").text = etree.CDATA(scenario_toml)
    return root


def _units(parent, prefix: str, units: dict) -> None:
    """The <Units> table (ssd: or ssv:) of the units named, as SI base-unit exponents and factor."""
    table = etree.SubElement(parent, q(prefix, "Units"))
    for uname, unit in units.items():
        element = etree.SubElement(table, q("ssc", "Unit"), name=uname)
        base = etree.SubElement(element, q("ssc", "BaseUnit"))
        for b, e in zip(BASE, unit.exponents):
            if e:
                base.set(b, str(e))
        if unit.factor != 1.0:
            base.set("factor", repr(unit.factor))
        if unit.offset != 0.0:
            base.set("offset", repr(unit.offset))


def _annotation(parent, kind: str):
    annotations = etree.SubElement(parent, q("ssd", "Annotations"))
    return etree.SubElement(annotations, q("ssc", "Annotation"), type=kind)


def _connectors(role: Role) -> list[tuple[str, str]]:
    """(name, kind): the inputs and outputs the master exchanges, then every scalar parameter (and
    an array's elements that the scenario sets), in model-description order."""
    out = [(n, "input") for n in role.inputs] + [(n, "output") for n in role.outputs]
    seen = {n for n, _ in out}
    for var in role.md.modelVariables:
        if var.causality == "parameter" and not var.dimensions and var.name not in seen:
            out.append((var.name, "parameter"))
            seen.add(var.name)
    for name in role.parameter_values:  # FMI 3 array elements; start values of states (initial = exact)
        if name not in seen:
            out.append((name, "parameter"))
            seen.add(name)
    return out


def _connector_type(connector, role: Role, name: str, units: dict, enumerations: dict) -> None:
    var = role.variables[name]
    t = fmi_type(role.fmi_major, var.type)
    if t is None:  # FMI 3 Binary, Clock: untyped (SSP: the FMU variable's type applies)
        return
    element = etree.SubElement(connector, q("ssc", SSC_TYPE[t.kind]))
    if t.kind == FLOAT:
        unit = role.unit(name)
        if unit.name is not None and unit.exponents is not None:  # a unit SSP can define
            element.set("unit", unit.name)
            units.setdefault(unit.name, unit)
    elif t.kind == ENUMERATION:
        element.set("name", var.declaredType.name)
        enumerations.setdefault(var.declaredType.name, var.declaredType.items)


def _ssv(system: System):
    root = etree.Element(q("ssv", "ParameterSet"), nsmap={k: NS[k] for k in ("ssv", "ssc")}, version="1.0",
                         name=f"{system.scenario.spec.name}.parameters")
    parameters = etree.SubElement(root, q("ssv", "Parameters"))
    units: dict[str, object] = {}
    for name, role in system.roles.items():
        for vname, value in {**role.parameter_values, **role.input_starts}.items():
            p = etree.SubElement(parameters, q("ssv", "Parameter"), name=f"{name}.{vname}")
            _typed_value(p, role, vname, value, units)
    if units:
        _units(root, "ssv", units)
    return root


def _typed_value(parent, role: Role, name: str, value, units: dict) -> None:
    """One SSV value element (ssv:Real, ssv:Integer, ...) of the variable's type; reals by repr,
    so they read back to the same double."""
    var = role.variables[name]
    kind = fmi_type(role.fmi_major, var.type).kind
    element = etree.SubElement(parent, q("ssv", SSC_TYPE[kind]))
    if kind == FLOAT:
        element.set("value", repr(float(value)))
        unit = role.unit(name)
        if unit.name is not None and unit.exponents is not None:
            element.set("unit", unit.name)
            units.setdefault(unit.name, unit)
    elif kind == BOOLEAN:
        element.set("value", "true" if value else "false")
    elif kind == ENUMERATION:  # SSV names the item; the master holds its value
        item = next((i for i in var.declaredType.items if int(i.value) == int(value)), None)
        element.set("value", item.name if item is not None else str(value))
    else:
        element.set("value", str(value))
