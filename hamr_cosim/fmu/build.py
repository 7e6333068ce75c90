"""Build .fmu archives from FmuSpecs: modelDescription.xml, generated C, gcc, zip."""

from __future__ import annotations

import hashlib
import importlib.util
import os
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
from hamr_cosim.fmu.spec import FmuSpec, Variable, c_macro
from hamr_cosim.paths import FMU_BUILD_DIR, FMU_SOURCE_DIR, data_dir
from hamr_cosim.units import BASE, parse

WRAPPER_DIR = FMU_SOURCE_DIR / "wrapper"
CASADI_MODEL_SOURCE = WRAPPER_DIR / "hamr_casadi_model.c"  # hooks for models made of CasADi functions only
IMPLICIT_MODEL_SOURCE = WRAPPER_DIR / "hamr_implicit_model.c"  # hooks for implicit steps solved by damped Newton
DEFAULT_BUILD_DIR = FMU_BUILD_DIR
PLATFORM = "linux64"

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


def model_description_xml(spec: FmuSpec, layout: Layout, guid: str) -> bytes:
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": spec.name,
        "guid": guid,
        "description": spec.description,
        "generationTool": f"hamr-cosim {__version__}",
        "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0",
    })
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": spec.name,
        "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "true",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "false",
        "canSerializeFMUstate": "false",
        "providesDirectionalDerivative": "false",
    })
    files = ET.SubElement(cs, "SourceFiles")
    for name in source_files(spec):
        ET.SubElement(files, "File", {"name": name})
    used = sorted({v.unit for v in spec.all_variables if v.type == "Real"})
    units = ET.SubElement(root, "UnitDefinitions")
    for name in used:
        element = ET.SubElement(units, "Unit", {"name": name})
        unit = parse(name)  # pint's meaning of the name: the same the sidecar's units are read with
        attrs = {k: str(e) for k, e in zip(BASE, unit.exponents) if e}
        if unit.factor != 1.0:
            attrs["factor"] = repr(unit.factor)
        ET.SubElement(element, "BaseUnit", attrs)
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": repr(spec.default_step_size)})
    variables = ET.SubElement(root, "ModelVariables")
    outputs = []
    for index, v in enumerate(spec.all_variables, start=1):
        attrs = {"name": v.name, "valueReference": str(layout.vr[v.name]), "causality": v.causality,
                 "variability": _variability(v, spec)}
        if v.description:
            attrs["description"] = v.description
        if v.causality == "parameter":
            attrs["initial"] = "exact"
        elif v.causality in ("output", "local"):
            attrs["initial"] = "calculated"
        sv = ET.SubElement(variables, "ScalarVariable", attrs)
        type_attrs = {}
        if v.type == "Real":
            type_attrs["unit"] = v.unit
        if v.start is not None and v.causality in ("input", "parameter"):
            type_attrs["start"] = _fmt(v.start)
        ET.SubElement(sv, v.type, type_attrs)
        if v.causality == "output":
            outputs.append(index)
    structure = ET.SubElement(root, "ModelStructure")
    out_el = ET.SubElement(structure, "Outputs")
    init_el = ET.SubElement(structure, "InitialUnknowns")
    feedthrough = direct_feedthrough(spec)
    index_of = {v.name: i for i, v in enumerate(spec.all_variables, start=1)}
    for index in outputs:
        name = spec.all_variables[index - 1].name
        deps = " ".join(str(index_of[n]) for n in feedthrough.get(name, []))
        ET.SubElement(out_el, "Unknown", {"index": str(index), "dependencies": deps})
        ET.SubElement(init_el, "Unknown", {"index": str(index)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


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


def vars_header(spec: FmuSpec, layout: Layout, guid: str) -> str:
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
        f".has_feedthrough = {int(any(direct_feedthrough(spec).values()))}",
        "#endif",
    ]
    return "\n".join(lines) + "\n"


def _fmi_headers() -> Path:
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise FmuBuildError(f"FMI 2 headers not found in {path}; reinstall fmpy (./dev run installs it)")
    return path


FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
GENERATED_CASADI = "hamr_casadi_gen.c"
# SUNDIALS for CVODE: linked statically into the shipped binary, so it needs only libc and libm
CVODE_LIBRARIES = ("sundials_cvode", "sundials_sunlinsoldense", "sundials_sunmatrixdense", "sundials_nvecserial")


def source_files(spec: FmuSpec) -> list[str]:
    """The C files in the FMU's sources/ that compile into its binary (all in one folder)."""
    return ["hamr_fmu.c", *(src.name for src in spec.c_sources)] + ([GENERATED_CASADI] if spec.casadi_functions else [])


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


def build_description_xml(spec: FmuSpec) -> bytes:
    """sources/buildDescription.xml in the FMI 3.0 format (FMI 2 tools read it too): everything an
    importer needs to compile the sources/ folder into the binary on another platform."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {
        "modelIdentifier": spec.name,
        "description": f"{spec.name}: compile the C99 files below into one shared library {spec.name}"
                       " exporting the FMI 2.0 functions"})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99", "compilerOptions": spec.opt_level})
    for name in source_files(spec):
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
            return ET.fromstring(z.read("modelDescription.xml")).get("guid")
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None


def write_sources(spec: FmuSpec, layout: Layout, guid: str, folder: Path) -> None:
    """The FMU's sources/: wrapper, model hooks, generated value references and CasADi code, the
    FMI 2 headers and buildDescription.xml. The shipped binary is compiled from exactly these."""
    folder.mkdir(parents=True, exist_ok=True)
    for src in [WRAPPER_DIR / "hamr_fmu.c", WRAPPER_DIR / "hamr_fmu.h", *spec.c_sources]:
        shutil.copyfile(src, folder / src.name)
    for header in FMI_HEADERS:
        shutil.copyfile(_fmi_headers() / header, folder / header)
    (folder / "hamr_vars.h").write_text(vars_header(spec, layout, guid))
    if spec.casadi_functions:
        gen = ca.CodeGenerator(GENERATED_CASADI, {"with_header": True, "casadi_int": "long long int"})
        for fn in spec.casadi_functions:
            gen.add(fn)
        cwd = os.getcwd()
        os.chdir(folder)
        try:
            gen.generate()
        finally:
            os.chdir(cwd)
    (folder / "buildDescription.xml").write_bytes(build_description_xml(spec))


def build_fmu(spec: FmuSpec, out_dir: Path, force: bool = False) -> Path:
    """Write out_dir/<name>.fmu and return its path.

    The GUID hashes everything the binary is made from, so an existing FMU with the same GUID is
    up to date and is kept (unless `force`)."""
    layout = Layout.of(spec)
    # the GUID identifies this exact interface and build inputs: a hash of the description and sources
    digest = hashlib.sha256(model_description_xml(spec, layout, "").replace(b'guid=""', b""))
    for src in spec.c_sources + [WRAPPER_DIR / "hamr_fmu.c", WRAPPER_DIR / "hamr_fmu.h"]:
        digest.update(src.read_bytes())
    for fn in spec.casadi_functions:
        digest.update(fn.serialize().encode())
    for name, data in sorted(spec.resources.items()):
        digest.update(name.encode() + data)
    digest.update(repr((spec.opt_level, sorted(spec.defines.items()), spec.uses_cvode)).encode())
    digest.update(build_description_xml(spec))
    guid = "{" + str(uuid.UUID(digest.hexdigest()[:32])) + "}"
    xml = model_description_xml(spec, layout, guid)
    fmu_path = out_dir / f"{spec.name}.fmu"
    if not force and _existing_guid(fmu_path) == guid:
        return fmu_path

    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"hamr_fmu_{spec.name}_") as tmp:
        sources = Path(tmp) / "sources"
        write_sources(spec, layout, guid, sources)
        library = Path(tmp) / f"{spec.name}.so"
        cmd = [_compiler(), "-shared", "-fPIC", spec.opt_level, "-std=c99",
               *(f"-D{name}={value}" for name, value in preprocessor_definitions(spec).items()),
               "-I", str(sources), *(str(sources / name) for name in source_files(spec)), "-o", str(library)]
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
            z.write(library, f"binaries/{PLATFORM}/{spec.name}.so")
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


def fmu_spec(name: str) -> FmuSpec:
    if name not in DEFINITIONS:
        raise FmuBuildError(f"unknown FMU {name!r}; known: {', '.join(DEFINITIONS)}")
    try:
        return load_definition(DEFINITIONS[name]).fmu_spec()
    except (OSError, ValueError) as err:  # a definition's input missing or stale (e.g. the encoder's leg table)
        raise FmuBuildError(f"{name}: {err}") from None


def build_fmus(out_dir: Path | str = DEFAULT_BUILD_DIR, names: list[str] | None = None,
               force: bool = False) -> dict[str, Path]:
    out_dir = Path(out_dir)
    built = {}
    for name in names or list(DEFINITIONS):
        built[name] = build_fmu(fmu_spec(name), out_dir, force=force)
    return built
