"""Build .fmu archives from FmuSpecs: modelDescription.xml, generated C, gcc, zip.

Every FMU comes in FMI 2.0 and FMI 3.0 Co-Simulation from the same definition and the same C core
(fmus/wrapper/hamr_fmu.c), each version a thin API layer over it (hamr_fmi2.c, hamr_fmi3.c)."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import casadi as ca

from hamr_cosim import __version__
from hamr_cosim.atomic import replacing
from hamr_cosim.fmu.spec import FmuSpec, Variable, c_macro, derivative_name
from hamr_cosim.paths import FMU_BUILD_DIR, FMU_SOURCE_DIR, data_dir
from hamr_cosim.units import BASE, parse

WRAPPER_DIR = FMU_SOURCE_DIR / "wrapper"
CASADI_MODEL_SOURCE = WRAPPER_DIR / "hamr_casadi_model.c"  # hooks for models made of CasADi functions only
IMPLICIT_MODEL_SOURCE = WRAPPER_DIR / "hamr_implicit_model.c"  # hooks for implicit steps solved by damped Newton
DEFAULT_BUILD_DIR = FMU_BUILD_DIR
FMI_VERSIONS = (2, 3)
# the FMI 3 variants sit beside the FMI 2 ones, in a folder of their own: same file names, so a
# scenario switches version by its `fmu =` paths alone
FMI3_SUBDIR = "fmi3"
ME_SUBDIR = "me"  # the Model Exchange variants: fmus/build/me (FMI 2), fmus/build/fmi3/me (FMI 3)
PLATFORM = {2: "linux64", 3: "x86_64-linux"}  # the binaries/ folder names of FMI 2 and FMI 3
CORE_SOURCES = (WRAPPER_DIR / "hamr_fmu.c", WRAPPER_DIR / "hamr_fmu.h")
API_SOURCE = {2: WRAPPER_DIR / "hamr_fmi2.c", 3: WRAPPER_DIR / "hamr_fmi3.c"}

# The model definitions, in build order: (module file, function returning the spec).
DEFINITIONS = {
    "piezo_lumped": data_dir("electrical") / "piezo_lumped.py",
    "piezo_ideal": data_dir("electrical") / "piezo_ideal.py",
    "piezo_nonlinear": data_dir("electrical") / "piezo_nonlinear.py",
    "sfb_mechanics": data_dir("mechanical") / "sfb_mechanics.py",
    "encoder": data_dir("electrical") / "encoder.py",
    "mocap": FMU_SOURCE_DIR / "models" / "mocap.py",
    "controller": FMU_SOURCE_DIR / "models" / "controller.py",
}
# The models that are ODEs, whose definitions also give a Model Exchange variant (fmu_spec_me).
# The rest are Co-Simulation only: the mechanics is a discrete variational integrator (its state
# advances by implicit steps, not by an ODE an importer could integrate), the controller,
# encoder and mocap are sampled systems, and piezo_ideal has no dynamics of its own (its current
# is the drive's slope over the last communication step).
MODEL_EXCHANGE = ("piezo_lumped", "piezo_nonlinear")
INTERFACES = ("cs", "me")


class FmuBuildError(RuntimeError):
    pass


@dataclass(frozen=True)
class Layout:
    """Value references per type, in declaration order."""

    vr: dict[str, int]

    @classmethod
    def of(cls, spec: FmuSpec) -> Layout:
        counters = {"Real": 0, "Integer": 0, "String": 0}
        vr = {}
        for v in spec.all_variables:
            vr[v.name] = counters[v.type]
            counters[v.type] += 1
        return cls(vr)


def _fmt(value) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def _variability(v: Variable, spec: FmuSpec) -> str:
    if v.variability:
        return v.variability
    if v.causality == "parameter":
        return "fixed"
    if v.type != "Real" or (spec.discrete and v.causality in ("output", "local")):
        return "discrete"
    return "continuous"


def _variable_kind(v: Variable, spec: FmuSpec) -> str:
    """The wrapper's HamrVariableKind: when FMI 2.0 lets a master set the variable."""
    if v.causality == "input":
        return "HAMR_INPUT"
    if v.causality == "parameter":
        return {"fixed": "HAMR_FIXED_PARAMETER", "tunable": "HAMR_TUNABLE_PARAMETER"}[_variability(v, spec)]
    return "HAMR_CALCULATED"


def _unit_definitions(root: ET.Element, spec: FmuSpec, extra: tuple[str, ...] = ()) -> None:
    used = sorted({v.unit for v in spec.all_variables if v.type == "Real"} | set(extra))
    units = ET.SubElement(root, "UnitDefinitions")
    for name in used:
        element = ET.SubElement(units, "Unit", {"name": name})
        unit = parse(name)  # pint's meaning of the name: the same the sidecar's units are read with
        attrs = {k: str(e) for k, e in zip(BASE, unit.exponents) if e}
        if unit.factor != 1.0:
            attrs["factor"] = repr(unit.factor)
        ET.SubElement(element, "BaseUnit", attrs)


def _initial(v: Variable) -> str | None:
    if v.causality == "parameter":
        return "exact"
    if v.causality in ("output", "local"):
        return "calculated"
    return None


def _interface_attributes(spec: FmuSpec, fmi: int) -> tuple[str, dict[str, str]]:
    """The interface element of the modelDescription and its capability flags."""
    common = {"modelIdentifier": spec.name, "needsExecutionTool": "false", "canBeInstantiatedOnlyOncePerProcess": "false"}
    if fmi == 2:
        flags = {"canNotUseMemoryManagementFunctions": "true", "canGetAndSetFMUstate": "false",
                 "canSerializeFMUstate": "false", "providesDirectionalDerivative": "false"}
        if spec.model_exchange:  # directional derivatives from the CasADi Jacobian (me_jac)
            return "ModelExchange", {**common, "completedIntegratorStepNotNeeded": "true",
                                     **flags, "providesDirectionalDerivative": "true"}
        return "CoSimulation", {"modelIdentifier": spec.name, "needsExecutionTool": "false",
                                "canHandleVariableCommunicationStepSize": "true", "canInterpolateInputs": "true",
                                "maxOutputDerivativeOrder": "0", "canRunAsynchronuously": "false",
                                "canBeInstantiatedOnlyOncePerProcess": "false", **flags}
    flags = {"canGetAndSetFMUState": "false", "canSerializeFMUState": "false", "providesDirectionalDerivatives": "false",
             "providesAdjointDerivatives": "false", "providesPerElementDependencies": "false"}
    if spec.model_exchange:
        return "ModelExchange", {**common, **flags, "providesDirectionalDerivatives": "true",
                                 "needsCompletedIntegratorStep": "false", "providesEvaluateDiscreteStates": "false"}
    return "CoSimulation", {**common, **flags, "canHandleVariableCommunicationStepSize": "true",
                            "maxOutputDerivativeOrder": "0", "providesIntermediateUpdate": "false",
                            "mightReturnEarlyFromDoStep": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
                            "hasEventMode": "false"}


def model_description_xml(spec: FmuSpec, layout: Layout, guid: str, fmi: int = 2) -> bytes:
    """modelDescription.xml of the FMI 2.0 or 3.0 FMU (Co-Simulation, or Model Exchange for a
    spec built for it).

    fmpy's own writer (fmpy.template) knows only scalar Float64 variables without units, so
    both versions are written here, from the one spec."""
    if fmi == 3:
        return _model_description_xml3(spec, layout, guid)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": spec.name,
        "guid": guid,
        "description": spec.description,
        "generationTool": f"hamr-cosim {__version__}",
        "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0",
    })
    interface = ET.SubElement(root, *_interface_attributes(spec, 2))
    files = ET.SubElement(interface, "SourceFiles")
    for name in source_files(spec, 2):
        ET.SubElement(files, "File", {"name": name})
    _unit_definitions(root, spec)
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": repr(spec.default_step_size)})
    variables = ET.SubElement(root, "ModelVariables")
    outputs = []
    index_of = {v.name: i for i, v in enumerate(spec.all_variables, start=1)}
    derivative_of = {derivative_name(name): name for name in spec.state_outputs}
    for index, v in enumerate(spec.all_variables, start=1):
        attrs = {"name": v.name, "valueReference": str(layout.vr[v.name]), "causality": v.causality,
                 "variability": _variability(v, spec)}
        if v.description:
            attrs["description"] = v.description
        if _initial(v):
            attrs["initial"] = _initial(v)
        sv = ET.SubElement(variables, "ScalarVariable", attrs)
        type_attrs = {}
        if v.type == "Real":
            type_attrs["unit"] = v.unit
        if v.start is not None and v.causality in ("input", "parameter"):
            type_attrs["start"] = _fmt(v.start)
        if v.name in derivative_of:
            type_attrs["derivative"] = str(index_of[derivative_of[v.name]])
        ET.SubElement(sv, v.type, type_attrs)
        if v.causality == "output":
            outputs.append(index)
    structure = ET.SubElement(root, "ModelStructure")
    out_el = ET.SubElement(structure, "Outputs")
    der_el = ET.SubElement(structure, "Derivatives") if spec.model_exchange else None
    init_el = ET.SubElement(structure, "InitialUnknowns")
    deps_of = dependencies(spec)
    derivatives = [index_of[name] for name in derivative_of]
    for index in outputs + derivatives:
        name = spec.all_variables[index - 1].name
        deps = " ".join(str(index_of[n]) for n in deps_of.get(name, []))
        ET.SubElement(out_el if index in outputs else der_el, "Unknown", {"index": str(index), "dependencies": deps})
    for index in sorted(outputs + derivatives):  # FMI 2: in the order of the variables
        ET.SubElement(init_el, "Unknown", {"index": str(index)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "String": "String"}
_ELEMENT = re.compile(r"^(.*)\[(\d+)\]$")
_DERIVATIVE_ELEMENT = re.compile(r"^der\((.*)\[(\d+)\]\)$")  # der(u_act[3]): element 3 of der(u_act)


def _array_element(name: str) -> tuple[str, int] | None:
    """(array, index) of a vector element's name: u_act[3] -> (u_act, 3), der(u_act[3]) -> (der(u_act), 3)."""
    m = _DERIVATIVE_ELEMENT.match(name)
    if m:
        return f"der({m[1]})", int(m[2])
    m = _ELEMENT.match(name)
    return (m[1], int(m[2])) if m else None
TIME_VR = 0  # FMI 3: the independent variable


@dataclass(frozen=True)
class Fmi3Variable:
    """One FMI 3.0 variable: a scalar, or an array made of a vector's elements name[1..n]."""

    name: str
    elements: tuple[Variable, ...]
    vr: int
    array: bool

    @property
    def first(self) -> Variable:
        return self.elements[0]

    @property
    def description(self) -> str:
        """An array's one description: the elements' common text, their labels listed in order."""
        texts = [e.description for e in self.elements]
        if not self.array or len(set(texts)) == 1:
            return texts[0]
        common = texts[0].rsplit(" (", 1)[0]
        if all(t.startswith(common + " (") and t.endswith(")") for t in texts):
            return f"{common} ({', '.join(t[len(common) + 2:-1] for t in texts)})"
        return common


def fmi3_vr(spec: FmuSpec, layout: Layout, v: Variable) -> int:
    """FMI 3 value references are unique across types (FMI 2's start at 0 per type): time is 0,
    then the Reals, Integers and Strings in the core's order.  hamr_fmi3.c inverts this."""
    counts = {t: sum(1 for x in spec.all_variables if x.type == t) for t in ("Real", "Integer")}
    offset = {"Real": 1, "Integer": 1 + counts["Real"], "String": 1 + counts["Real"] + counts["Integer"]}
    return offset[v.type] + layout.vr[v.name]


def fmi3_variables(spec: FmuSpec, layout: Layout) -> list[Fmi3Variable]:
    """The spec's variables as FMI 3 sees them: each Real vector name[1..n] (contiguous, as
    `vector` makes them) one array `name` of n elements, whose value reference is its first
    element's; the rest scalars."""
    groups: list[list] = []  # [base name or None, elements]
    for v in spec.all_variables:
        m = _array_element(v.name)
        if m and v.type == "Real":
            base, index = m
            last = groups[-1] if groups else None
            if last and last[0] == base and index == len(last[1]) + 1:
                last[1].append(v)
                continue
            if index == 1:
                groups.append([base, [v]])
                continue
        groups.append([None, [v]])
    out = []
    for base, elements in groups:
        kinds = {(e.causality, e.unit, e.variability, e.type) for e in elements}
        if len(kinds) != 1:
            raise FmuBuildError(f"FMU {spec.name}: the elements of vector {base} differ in causality, unit or variability")
        out.append(Fmi3Variable(base or elements[0].name, tuple(elements), fmi3_vr(spec, layout, elements[0]),
                                base is not None))
    return out


def _model_description_xml3(spec: FmuSpec, layout: Layout, token: str) -> bytes:
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0",
        "modelName": spec.name,
        "instantiationToken": token,
        "description": spec.description,
        "generationTool": f"hamr-cosim {__version__}",
        "variableNamingConvention": "structured",
    })
    ET.SubElement(root, *_interface_attributes(spec, 3))
    _unit_definitions(root, spec, extra=("s",))
    categories = ET.SubElement(root, "LogCategories")
    ET.SubElement(categories, "Category", {"name": "logStatusError", "description": "errors: why a call failed"})
    ET.SubElement(categories, "Category", {"name": "logAll", "description": "everything else"})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": repr(spec.default_step_size)})
    variables = ET.SubElement(root, "ModelVariables")
    ET.SubElement(variables, "Float64", {"name": "time", "valueReference": str(TIME_VR), "causality": "independent",
                                         "variability": "continuous", "description": "simulation time", "unit": "s"})
    fmi3 = fmi3_variables(spec, layout)
    array_of = {e.name: var for var in fmi3 for e in var.elements}
    derivative_of = {derivative_name(name): name for name in spec.state_outputs}
    for var in fmi3:
        v = var.first
        attrs = {"name": var.name, "valueReference": str(var.vr), "causality": v.causality,
                 "variability": _variability(v, spec)}
        if var.description:
            attrs["description"] = var.description
        if _initial(v):
            attrs["initial"] = _initial(v)
        if v.type == "Real":
            attrs["unit"] = v.unit
        has_start = all(e.start is not None for e in var.elements) and v.causality in ("input", "parameter")
        if has_start and v.type != "String":
            attrs["start"] = " ".join(_fmt(e.start) for e in var.elements)
        if v.name in derivative_of:
            state = array_of[derivative_of[v.name]]
            if len(state.elements) != len(var.elements):
                raise FmuBuildError(f"FMU {spec.name}: {var.name} and {state.name} differ in size")
            attrs["derivative"] = str(state.vr)
        el = ET.SubElement(variables, FMI3_TYPE[v.type], attrs)
        if var.array:
            ET.SubElement(el, "Dimension", {"start": str(len(var.elements))})
        if has_start and v.type == "String":
            ET.SubElement(el, "Start", {"value": str(v.start)})
    structure = ET.SubElement(root, "ModelStructure")
    deps_of = dependencies(spec)
    outputs = [var for var in fmi3 if var.first.causality == "output"]
    derivatives = [var for var in fmi3 if var.first.name in derivative_of]
    for tag, unknowns in (("Output", outputs), ("ContinuousStateDerivative", derivatives)):
        for var in unknowns:
            deps = []
            for e in var.elements:
                for name in deps_of.get(e.name, []):
                    if array_of[name].vr not in deps:
                        deps.append(array_of[name].vr)
            ET.SubElement(structure, tag, {"valueReference": str(var.vr), "dependencies": " ".join(map(str, deps))})
    for var in outputs + derivatives:
        ET.SubElement(structure, "InitialUnknown", {"valueReference": str(var.vr)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def dependencies(spec: FmuSpec) -> dict[str, list[str]]:
    """The ModelStructure's dependencies: of each output (and in Model Exchange each state
    derivative) on the inputs and (Model Exchange) the states, each state named by the output
    that holds it. Co-Simulation: the direct feedthrough."""
    if not spec.model_exchange:
        return direct_feedthrough(spec)
    fns = {f.name(): f for f in spec.casadi_functions}
    inputs = [v.name for v in spec.all_variables if v.causality == "input" and v.type == "Real"]
    outputs = [v.name for v in spec.all_variables if v.causality == "output" and v.type == "Real"]
    known = spec.state_outputs + inputs  # the columns of d/d(x, u)
    deps = {}
    for fn, unknowns in ((fns["ode_out"], outputs), (fns["ode_rhs"], [derivative_name(n) for n in spec.state_outputs])):
        pattern = {name: set() for name in unknowns}
        for arg, offset in ((0, 0), (1, len(spec.state_outputs))):  # (x, u, p): states, then inputs
            rows, cols = fn.sparsity_jac(arg, 0).get_triplet()
            for r, c in zip(rows, cols):
                pattern[unknowns[r]].add(offset + c)
        deps |= {name: [known[c] for c in sorted(cols)] for name, cols in pattern.items()}
    return deps


def check_state_outputs(spec: FmuSpec) -> None:
    """Each of `state_outputs` must be the state it names, as ode_out computes it: checked at
    random states, inputs and parameters (an exact copy gives the same bits)."""
    import numpy as np

    fns = {f.name(): f for f in spec.casadi_functions}
    if not spec.model_exchange or "ode_out" not in fns:
        raise FmuBuildError(f"FMU {spec.name}: Model Exchange needs the ode_* functions of hamr_casadi_model.c")
    rng = np.random.default_rng(1)
    fn = fns["ode_out"]
    args = [rng.uniform(1, 2, fn.size1_in(k)) for k in range(fn.n_in())]
    y = np.asarray(fn(*args)).ravel()
    outputs = [v.name for v in spec.all_variables if v.causality == "output" and v.type == "Real"]
    for k, name in enumerate(spec.state_outputs):
        if y[outputs.index(name)] != args[0][k]:
            raise FmuBuildError(f"FMU {spec.name}: state {k + 1} is declared to be output {name}, which ode_out "
                                "computes otherwise")


def generated_functions(spec: FmuSpec) -> list[ca.Function]:
    """The CasADi functions generated into the FMU: the model's, and for Model Exchange
    me_jac(x, u, p), the dense Jacobian d(dx/dt, y)/d(x, u) behind its directional derivatives."""
    if not spec.model_exchange:
        return list(spec.casadi_functions)
    fns = {f.name(): f for f in spec.casadi_functions}
    rhs, out = fns["ode_rhs"], fns["ode_out"]
    x, u, p = (ca.SX.sym(name, rhs.size1_in(k)) for k, name in enumerate(("x", "u", "p")))
    jac = ca.densify(ca.jacobian(ca.vertcat(rhs(x, u, p), out(x, u, p)), ca.vertcat(x, u)))
    return [*spec.casadi_functions, ca.Function("me_jac", [x, u, p], [jac])]


def direct_feedthrough(spec: FmuSpec) -> dict[str, list[str]]:
    """Inputs each output depends on directly (within a communication point).

    For CasADi models, read off the sparsity of d(output function)/d(inputs); models written in C
    declare theirs (`FmuSpec.feedthrough`), or compute their outputs in the step from the inputs at
    its start and have none."""
    inputs = [v.name for v in spec.all_variables if v.causality == "input" and v.type == "Real"]
    outputs = [v.name for v in spec.all_variables if v.causality == "output" and v.type == "Real"]
    if spec.feedthrough:
        base = lambda name: name.split("[", 1)[0]  # noqa: E731 - vector element -> vector name
        unknown = {n for n in spec.feedthrough if n not in {base(o) for o in outputs}}
        unknown |= {n for deps in spec.feedthrough.values() for n in deps if n not in {base(i) for i in inputs}}
        if unknown:
            raise FmuBuildError(f"FMU {spec.name}: feedthrough names {sorted(unknown)} are not its outputs/inputs")
        return {o: [i for i in inputs if base(i) in spec.feedthrough.get(base(o), [])] for o in outputs}
    fn = next((f for f in spec.casadi_functions if f.name() in ("ode_out", "disc_out")), None)
    if fn is None or spec.input_hold:
        return {}
    sparsity = fn.sparsity_jac(1, 0)  # d y / d u
    deps = {name: [] for name in outputs}
    rows, cols = sparsity.get_triplet()
    for r, c in zip(rows, cols):
        deps[outputs[r]].append(inputs[c])
    return deps


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def vars_header(spec: FmuSpec, layout: Layout, guid: str, fmi: int = 2) -> str:
    lines = [f"/* GENERATED by hamr_cosim.fmu for {spec.name}: value references and start values. */",
             "#ifndef HAMR_VARS_H", "#define HAMR_VARS_H", '#include "hamr_fmu.h"']
    by_type: dict[str, list[Variable]] = {"Real": [], "Integer": [], "String": []}
    for v in spec.all_variables:
        by_type[v.type].append(v)
        macro = v.macro or (c_macro(v.name) if "[" not in v.name else None)
        if macro:
            lines.append(f"#define {macro} {layout.vr[v.name]}")
    lines.append(f"#define HAMR_N_REAL {len(by_type['Real'])}")
    lines.append(f"#define HAMR_N_STATES {spec.n_states}")
    reals = [float(v.start) if v.start is not None else 0.0 for v in by_type["Real"]]
    lines.append("static const double HAMR_REAL_START[] = {" + ", ".join(repr(x) for x in reals or [0.0]) + "};")
    ints = [int(v.start or 0) for v in by_type["Integer"]]
    lines.append("static const int HAMR_INTEGER_START[] = {" + ", ".join(map(str, ints or [0])) + "};")
    strings = [_c_string(str(v.start or "")) for v in by_type["String"]]
    lines.append("static const char *const HAMR_STRING_START[] = {" + ", ".join(strings or ['""']) + "};")
    for label, typ in (("REAL", "Real"), ("INTEGER", "Integer"), ("STRING", "String")):
        kinds = [_variable_kind(v, spec) for v in by_type[typ]]
        lines.append(f"static const unsigned char HAMR_{label}_KIND[] = {{" + ", ".join(kinds or ["HAMR_CALCULATED"]) + "};")
    for label, causality in (("INPUT", "input"), ("PARAM", "parameter"), ("OUTPUT", "output")):
        refs = [layout.vr[v.name] for v in by_type["Real"] if v.causality == causality]
        lines.append(f"#define HAMR_N_{label}S {len(refs)}")
        lines.append(f"static const int HAMR_{label}_VR[] = {{" + ", ".join(map(str, refs or [0])) + "};")
    inputs = [layout.vr[v.name] for v in by_type["Real"] if v.causality == "input"]
    lines.append(f"#define HAMR_DISCRETE_STATES {spec.discrete_states}")
    for name, value in spec.defines.items():
        lines.append(f"#define {name} {value!r}")
    arrays = ""
    if fmi == 3:  # the FMI 3 layer's map from an array's value reference to its elements
        sizes = {e.name: (len(var.elements) if k == 0 else 0) for var in fmi3_variables(spec, layout)
                 for k, e in enumerate(var.elements)}
        counts = [sizes[v.name] for v in by_type["Real"]]
        lines.append("static const int HAMR_REAL_ELEMENTS[] = {" + ", ".join(map(str, counts or [0])) + "};")
        arrays = ", .real_elements = HAMR_REAL_ELEMENTS"
    if spec.model_exchange:
        states = [layout.vr[name] for name in spec.state_outputs]
        lines.append("static const int HAMR_STATE_VR[] = {" + ", ".join(map(str, states)) + "};")
        lines.append("#define HAMR_ME_JACOBIAN 1")
        arrays += (f", .model_exchange = 1, .der_vr = {layout.vr[derivative_name(spec.state_outputs[0])]}, "
                   ".state_vr = HAMR_STATE_VR, .n_real_outputs = HAMR_N_OUTPUTS, .real_output_vr = HAMR_OUTPUT_VR")
    lines += [
        "#define HAMR_MODEL_COMMON \\",
        f"    .model_identifier = {_c_string(spec.name)}, .guid = {_c_string(guid)}, \\",
        f"    .n_real = {len(by_type['Real'])}, .n_integer = {len(by_type['Integer'])}, .n_string = {len(by_type['String'])}, \\",
        "    .real_start = HAMR_REAL_START, .integer_start = HAMR_INTEGER_START, .string_start = HAMR_STRING_START, \\",
        "    .real_kind = HAMR_REAL_KIND, .integer_kind = HAMR_INTEGER_KIND, .string_kind = HAMR_STRING_KIND, \\",
        f"    .n_real_inputs = {len(inputs)}, .real_input_vr = HAMR_INPUT_VR, \\",
        f"    .n_states = {spec.n_states}, .rel_tol = {spec.rel_tol!r}, .abs_tol = {spec.abs_tol!r}, "
        f".max_internal_step = {spec.max_internal_step!r}, \\",
        f"    .input_hold_vr = {layout.vr['input_hold'] if spec.input_hold else -1}, "
        f".has_feedthrough = {int(any(direct_feedthrough(spec).values()))}{arrays}",
        "#endif",
    ]
    return "\n".join(lines) + "\n"


FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}


def _fmi_headers(fmi: int) -> Path:
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    if not all((path / name).is_file() for name in FMI_HEADERS[fmi]):
        raise FmuBuildError(f"FMI {fmi} headers not found in {path}; reinstall fmpy (./dev run installs it)")
    return path


GENERATED_CASADI = "hamr_casadi_gen.c"
# SUNDIALS for CVODE: linked statically into the shipped binary, so it needs only libc and libm
CVODE_LIBRARIES = ("sundials_cvode", "sundials_sunlinsoldense", "sundials_sunmatrixdense", "sundials_nvecserial")


def source_files(spec: FmuSpec, fmi: int) -> list[str]:
    """The C files in the FMU's sources/ that compile into its binary (all in one folder)."""
    return ["hamr_fmu.c", API_SOURCE[fmi].name, *(src.name for src in spec.c_sources)] + (
        [GENERATED_CASADI] if spec.casadi_functions else [])


def preprocessor_definitions(spec: FmuSpec) -> dict[str, str]:
    return {"_POSIX_C_SOURCE": "200809L", "HAMR_WITH_CVODE": str(int(spec.uses_cvode))}


def libraries(spec: FmuSpec) -> list[str]:
    return [*(CVODE_LIBRARIES if spec.uses_cvode else ()), "m"]


def _sundials_version() -> str | None:
    config = Path("/usr/include/sundials/sundials_config.h")
    if config.is_file():
        for line in config.read_text().splitlines():
            if line.startswith("#define SUNDIALS_VERSION "):
                return line.split('"')[1]
    return None


def build_description_xml(spec: FmuSpec, fmi: int) -> bytes:
    """sources/buildDescription.xml in the FMI 3.0 format (FMI 2 tools read it too): everything an
    importer needs to compile the sources/ folder into the binary on another platform."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {
        "modelIdentifier": spec.name,
        "description": f"{spec.name}: compile the C99 files below into one shared library {spec.name}"
                       f" exporting the FMI {fmi}.0 functions"})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99", "compilerOptions": spec.opt_level})
    for name in source_files(spec, fmi):
        ET.SubElement(files, "SourceFile", {"name": name})
    for name, value in preprocessor_definitions(spec).items():
        ET.SubElement(files, "PreprocessorDefinition", {"name": name, "value": value})
    ET.SubElement(files, "IncludeDirectory", {"name": "."})  # every header ships beside the C files
    version = _sundials_version()
    for name in libraries(spec):
        attrs = {"name": name, "external": "true"}
        if name in CVODE_LIBRARIES:
            attrs["description"] = "SUNDIALS (Debian: libsundials-dev); the shipped binary links it statically"
            if version:
                attrs["version"] = version
        else:
            attrs["description"] = "the C maths library"
        ET.SubElement(config, "Library", attrs)
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise FmuBuildError("no C compiler: install build-essential (./dev run does)")
    return cc


def _existing_guid(path: Path) -> str | None:
    try:
        with zipfile.ZipFile(path) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
            return root.get("guid") or root.get("instantiationToken")
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None


def write_sources(spec: FmuSpec, layout: Layout, guid: str, folder: Path, fmi: int) -> None:
    """The FMU's sources/: core, FMI API layer, model hooks, generated value references and
    CasADi code, the FMI headers and buildDescription.xml. The shipped binary is compiled from
    exactly these."""
    folder.mkdir(parents=True, exist_ok=True)
    for src in [*CORE_SOURCES, API_SOURCE[fmi], *spec.c_sources]:
        shutil.copyfile(src, folder / src.name)
    for header in FMI_HEADERS[fmi]:
        shutil.copyfile(_fmi_headers(fmi) / header, folder / header)
    (folder / "hamr_vars.h").write_text(vars_header(spec, layout, guid, fmi))
    if spec.casadi_functions:
        gen = ca.CodeGenerator(GENERATED_CASADI, {"with_header": True, "casadi_int": "long long int"})
        for fn in generated_functions(spec):
            gen.add(fn)
        cwd = os.getcwd()
        os.chdir(folder)
        try:
            gen.generate()
        finally:
            os.chdir(cwd)
    (folder / "buildDescription.xml").write_bytes(build_description_xml(spec, fmi))


def build_fmu(spec: FmuSpec, out_dir: Path, force: bool = False, fmi: int = 2) -> Path:
    """Write out_dir/<name>.fmu, the FMI `fmi`.0 Co-Simulation FMU, and return its path.

    The GUID (FMI 3: instantiation token) hashes everything the binary is made from, so an
    existing FMU with the same GUID is up to date and is kept (unless `force`)."""
    if fmi not in FMI_VERSIONS:
        raise FmuBuildError(f"FMI version {fmi} is not built; choose one of {', '.join(map(str, FMI_VERSIONS))}")
    layout = Layout.of(spec)
    if spec.model_exchange:
        check_state_outputs(spec)
    # the GUID identifies this exact interface and build inputs: a hash of the description and sources
    key = b'guid=""' if fmi == 2 else b'instantiationToken=""'
    digest = hashlib.sha256(model_description_xml(spec, layout, "", fmi).replace(key, b""))
    for src in [*spec.c_sources, *CORE_SOURCES, API_SOURCE[fmi]]:
        digest.update(src.read_bytes())
    for fn in generated_functions(spec):
        digest.update(fn.serialize().encode())
    for name, data in sorted(spec.resources.items()):
        digest.update(name.encode() + data)
    digest.update(repr((spec.opt_level, sorted(spec.defines.items()), spec.uses_cvode)).encode())
    digest.update(build_description_xml(spec, fmi))
    guid = "{" + str(uuid.UUID(digest.hexdigest()[:32])) + "}"
    xml = model_description_xml(spec, layout, guid, fmi)
    fmu_path = out_dir / f"{spec.name}.fmu"
    if not force and _existing_guid(fmu_path) == guid:
        return fmu_path

    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"hamr_fmu_{spec.name}_") as tmp:
        sources = Path(tmp) / "sources"
        write_sources(spec, layout, guid, sources, fmi)
        library = Path(tmp) / f"{spec.name}.so"
        cmd = [_compiler(), "-shared", "-fPIC", spec.opt_level, "-std=c99",
               *(f"-D{name}={value}" for name, value in preprocessor_definitions(spec).items()),
               "-I", str(sources), *(str(sources / name) for name in source_files(spec, fmi)), "-o", str(library)]
        if spec.uses_cvode:
            cmd += ["-Wl,-Bstatic", *(f"-l{name}" for name in CVODE_LIBRARIES), "-Wl,-Bdynamic"]
        cmd += ["-lm"]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise FmuBuildError(f"compiling {spec.name} failed:\n{' '.join(cmd)}\n{result.stderr[-4000:]}")
        # never leave a half-written .fmu where the master looks; a unique temporary name, so two
        # builds at once cannot write into each other's zip
        with replacing(fmu_path) as partial, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(library, f"binaries/{PLATFORM[fmi]}/{spec.name}.so")
            for name, data in spec.resources.items():
                z.writestr(f"resources/{name}", data)
            for src in sorted(sources.iterdir()):
                z.write(src, f"sources/{src.name}")
    return fmu_path


def load_definition(path: Path):
    """Import a model definition file.  They live in the data folders beside their C sources (the
    repository's electrical/, mechanical/, fmus/models/, or a wheel's copies: `paths.data_dir`),
    not in the package's import tree, hence by path."""
    spec = importlib.util.spec_from_file_location(f"hamr_fmu_def_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def fmu_spec(name: str, interface: str = "cs") -> FmuSpec:
    if name not in DEFINITIONS:
        raise FmuBuildError(f"unknown FMU {name!r}; known: {', '.join(DEFINITIONS)}")
    try:
        if interface == "me":
            if name not in MODEL_EXCHANGE:
                raise FmuBuildError(f"FMU {name} is Co-Simulation only (Model Exchange: {', '.join(MODEL_EXCHANGE)}, the "
                                    "models that are ODEs)")
            return load_definition(DEFINITIONS[name]).fmu_spec_me()
        return load_definition(DEFINITIONS[name]).fmu_spec()
    except (OSError, ValueError) as err:  # a definition's input missing or stale (e.g. the encoder's leg table)
        raise FmuBuildError(f"{name}: {err}") from None


def fmi_versions(choice: str) -> tuple[int, ...]:
    """The FMI versions of the command line's `--fmi` choice: "2", "3" or "both"."""
    versions = {"2": (2,), "3": (3,), "both": FMI_VERSIONS}
    if str(choice) not in versions:
        raise FmuBuildError(f"--fmi {choice}: choose 2, 3 or both")
    return versions[str(choice)]


def interfaces(choice: str) -> tuple[str, ...]:
    """The interfaces of the command line's `--interface` choice: "cs", "me" or "both"."""
    choices = {"cs": ("cs",), "me": ("me",), "both": INTERFACES}
    if str(choice) not in choices:
        raise FmuBuildError(f"--interface {choice}: choose cs, me or both")
    return choices[str(choice)]


def fmu_dir(out_dir: Path | str, fmi: int, interface: str = "cs") -> Path:
    """Where the FMUs of FMI version `fmi` and `interface` go: FMI 2 Co-Simulation in out_dir
    itself (the paths the scenarios name), FMI 3 in out_dir/fmi3, Model Exchange in a further me/."""
    folder = Path(out_dir) if fmi == 2 else Path(out_dir) / FMI3_SUBDIR
    return folder / ME_SUBDIR if interface == "me" else folder


def build_fmus(out_dir: Path | str = DEFAULT_BUILD_DIR, names: list[str] | None = None,
               force: bool = False, fmi: int = 2, interface: str = "cs") -> dict[str, Path]:
    """The FMI `fmi`.0 FMUs of `interface` named (default: all that have it), built or found up
    to date, by name."""
    built = {}
    for name in names or list(DEFINITIONS if interface == "cs" else MODEL_EXCHANGE):
        built[name] = build_fmu(fmu_spec(name, interface), fmu_dir(out_dir, fmi, interface), force=force, fmi=fmi)
    return built
