"""From a loaded scenario and the FMUs' model descriptions to a checked, runnable system.

Nothing is instantiated here (so `hamr-cosim validate` is cheap); every problem becomes one
`ScenarioError` naming the scenario file, the key and the fix:

* FMU files that fmpy cannot read, lack the requested interface or a binary for this platform;
* connections naming variables that do not exist, from a non-output or into a non-input, between
  different types or incompatible units (scale-only differences are converted), vectors of
  different sizes, an input fed twice;
* inputs left unconnected with neither a start value in the FMU nor a value in the scenario;
* parameters and constant inputs that do not exist, are not parameters (inputs), or get a value
  that is not of the variable's type (`fmitypes`: an Integer takes whole numbers, a Boolean true
  or false, an Enumeration an item's name or value) or lies outside its type's range or the
  min/max the model description declares;
* FMI 3 arrays by their dimensions: a value list of the wrong length, an input array partly
  connected (it is set whole), a structural parameter set (the master keeps the declared sizes);
* algebraic loops: a cycle of direct feedthrough (ModelStructure dependencies; none declared means
  "depends on every input", as FMI says) through connections without `delay = true`.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
from fmpy.model_description import read_model_description

from hamr_cosim.cosim import running_fmu
from hamr_cosim.fmitypes import BOOLEAN, ENUMERATION, FLOAT, INTEGER, STRING, fmi_type, is_float
from hamr_cosim.units import Unit, conversion, unit_table, variable_unit
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import ENDPOINT, LoadedScenario

ELEMENT = re.compile(r"^(.*)\[(\d+)\]$")
RESULTS_BUFFER_BYTES = 256 * 2**20  # the rows of one output.flush_s, buffered twice (results file and recording)


@dataclass
class Role:
    name: str
    path: Path
    md: object
    interface: str  # "cs" | "me"
    fmi_major: int
    variables: dict  # name -> fmpy ModelVariable
    units: dict[str, Unit]
    inputs: list[str]  # inputs (FMI 3 arrays by their elements), in model-description order
    outputs: list[str]
    feedthrough: dict[str, set[str]]  # output -> the inputs it depends on directly
    step: float
    ratio: int
    tolerance: float
    parameters: list[tuple[int, str, object]] = field(default_factory=list)  # (vr, type, value or array's list)
    input_starts: dict[str, object] = field(default_factory=dict)  # unconnected inputs -> value
    elements: dict[str, tuple[str, int, int]] = field(default_factory=dict)  # FMI 3 array element -> (array, index, size)
    parameter_values: dict[str, object] = field(default_factory=dict)  # variable or element -> value

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def port(self, name: str) -> tuple[int, str, int, int]:
        """(valueReference, FMI type, index in its array, array size) of a variable or an array element."""
        var = self.variables[name]
        _, index, size = self.elements.get(name, (name, 0, 1))
        return var.valueReference, var.type, index, size

    def start_values(self, values: dict) -> list[tuple[int, str, object]]:
        """(vr, type, value) to set before initialisation, an FMI 3 array's elements gathered into
        one list (the array is set whole; elements not in `values` keep their declared start)."""
        out: dict[int, list] = {}
        for name, value in values.items():
            var = self.variables[name]
            if name not in self.elements:
                out[var.valueReference] = [var.valueReference, var.type, value]
                continue
            _, index, size = self.elements[name]
            entry = out.setdefault(var.valueReference, [var.valueReference, var.type, _declared_starts(var, size)])
            entry[2][index] = value
        return [tuple(e) for e in out.values()]

    def unit(self, name: str) -> Unit:
        return variable_unit(self.variables[name], self.units)


@dataclass(frozen=True)
class Connection:
    """One connected signal: a source output and a destination input, with the unit factor
    between them (not a URDF link: that is hamr_cosim.model.description.Link)."""

    src_role: str
    src: str
    dst_role: str
    dst: str
    factor: float  # v_dst = factor * v_src
    delay: bool
    key: str  # scenario key of the connection, for messages
    extrapolate: bool = False  # the master also sets the input's first derivative (FMI 2 CS)


@dataclass
class System:
    scenario: LoadedScenario
    roles: dict[str, Role]  # in the scenario's declaration order
    links: list[Connection]
    order: list[str]  # exchange order: upstream of every direct-feedthrough path first
    recorded: list[tuple[str, str]]  # (role, output) columns of the results
    notes: list[str] = field(default_factory=list)  # what the run does differently from what was asked, and why
    plan_file: Path | None = None  # the plan CSV handed to the controller (None at validate time)


def build_system(sc: LoadedScenario, plan_file: Path | None = None) -> System:
    """Check the scenario against its FMUs. `plan_file` is the plan CSV to hand the controller
    (resolved by the caller at run time; at validate time the String parameter is only checked)."""
    spec, file = sc.spec, sc.file
    roles: dict[str, Role] = {}
    for name, rs in spec.fmus.items():
        roles[name] = _read_role(sc, name)

    notes: list[str] = []
    links = _links(sc, roles, notes)
    fed = {(ln.dst_role, ln.dst) for ln in links}

    # Parameters: the role's table, then the scenario-level conveniences (surface, gains, plan).
    for name, rs in spec.fmus.items():
        for pname, value in rs.parameters.items():
            _set_parameter(file, roles[name], pname, value, f"fmus.{name}.parameters.{pname}")
    if spec.surface is not None:
        _set_parameter(file, roles[spec.surface.role], spec.surface.parameter, spec.surface.mu, "surface.mu")
    if spec.gains is not None:
        for pname, value in spec.gains.as_parameters().items():
            _set_parameter(file, roles[spec.gains.role], pname, value, f"gains.{pname}")
    if spec.plan.source != "none":
        role = roles[spec.plan.role]
        var = role.variables.get(spec.plan.parameter)
        if var is None or var.type != "String" or var.causality != "parameter":
            raise ScenarioError(file, "plan.parameter",
                                f"role '{role.name}' ({role.path.name}) has no String parameter '{spec.plan.parameter}' for the plan file.",
                                "point plan.role/plan.parameter at the controller's plan_file parameter, or set source = \"none\".")
        if plan_file is not None:
            _set_parameter(file, role, spec.plan.parameter, str(plan_file), "plan")

    for role in roles.values():
        role.parameters = role.start_values(role.parameter_values)
        for vr, _, value in role.parameters:
            if isinstance(value, list) and None in value:  # elements set, the rest without a declared start
                var = next(v for v in role.md.modelVariables if v.valueReference == vr)
                raise ScenarioError(file, f"fmus.{role.name}.parameters",
                                    f"some elements of the array '{var.name}' of {role.path.name} are set and it declares "
                                    f"no start value for the others (an FMI 3 array is set whole).",
                                    f"give all {len(value)} values: `{var.name} = [ … ]`.")

    # Inputs: each must be fed, or have a value (scenario, else the FMU's start value).
    for name, rs in spec.fmus.items():
        role = roles[name]
        for iname, value in rs.inputs.items():
            key = f"fmus.{name}.inputs.{iname}"
            for n, v in _expand_values(file, role, iname, value, key, "input"):
                var = role.variables[n]
                if var.causality != "input":
                    raise ScenarioError(file, key, f"'{n}' of {role.path.name} is a {var.causality}, not an input.",
                                        "give values of inputs only; parameters go under `parameters`.")
                if (name, n) in fed:
                    raise ScenarioError(file, key, f"input '{n}' is both connected and given a constant value.",
                                        "remove it from inputs or remove the connection.")
                role.input_starts[n] = _checked_value(file, role, n, v, key)
        for iname in role.inputs:
            if (name, iname) in fed or iname in role.input_starts:
                continue
            # An input nobody feeds is most often a forgotten connection, so the FMU's start value
            # is not taken silently: the scenario must give the value.
            start = role.variables[iname].start
            shown = f"its start value is {start}" if start is not None else "it has no start value"
            raise ScenarioError(file, f"fmus.{name}",
                                f"input '{iname}' of {role.path.name} is not connected and the scenario gives it no default ({shown}).",
                                f"connect it in [[connections]] or give it a value: `inputs = {{ \"{iname}\" = … }}` under [fmus.{name}].")

        _check_arrays_set_whole(file, role, fed)

    order = _exchange_order(file, roles, links)
    recorded = _recorded(sc, roles, links)
    _check_results_buffer(sc, len(recorded))
    return System(sc, roles, links, order, recorded, notes, plan_file)


def _check_results_buffer(sc: LoadedScenario, n_columns: int) -> None:
    """The master buffers output.flush_s / master.step rows of every recorded column (the results
    file and the recording each): bounded, so a tiny step cannot ask for hundreds of GiB."""
    out, step = sc.spec.output, sc.spec.master.step
    rows = max(1, round(out.flush_s / step))
    row_bytes = 2 * 8 * (n_columns + 1)
    if rows * row_bytes > RESULTS_BUFFER_BYTES:
        most = max(1, RESULTS_BUFFER_BYTES // row_bytes)
        raise ScenarioError(sc.file, "output.flush_s",
                            f"flushing every {out.flush_s:g} s at a step of {step:g} s buffers {rows} rows of {n_columns} "
                            f"recorded signals ({rows * row_bytes / 2**30:.3g} GiB; at most {RESULTS_BUFFER_BYTES // 2**20} MiB).",
                            f"set output.flush_s to at most {most * step:.3g} s.")


def _read_role(sc: LoadedScenario, name: str) -> Role:
    file, rs, path = sc.file, sc.spec.fmus[name], sc.fmu_paths[name]
    key = f"fmus.{name}.fmu"
    try:
        md = read_model_description(str(path), validate=True)
    except Exception as err:  # noqa: BLE001 - fmpy raises many kinds for a broken FMU; all mean "not readable"
        lines = [ln.strip(" -").rstrip(":") for ln in str(err).strip().splitlines() if ln.strip(" -")]
        first = "; ".join(lines[:3]) if lines else type(err).__name__
        raise ScenarioError(file, key, f"{path.name} is not a readable FMU: {first}",
                            "point at a valid FMI 2.0/3.0 .fmu (check it with `fmpy validate`).") from None
    major = int(str(md.fmiVersion).split(".")[0])
    if major not in (2, 3):
        raise ScenarioError(file, key, f"{path.name} is FMI {md.fmiVersion}; the master runs FMI 2.0 and 3.0.",
                            "export the FMU as FMI 2.0 or 3.0.")
    has_cs, has_me = md.coSimulation is not None, md.modelExchange is not None
    if not has_cs and not has_me:  # FMI 3.0 Scheduled Execution only: nothing the master can step
        raise ScenarioError(file, key, f"{path.name} offers only FMI 3.0 Scheduled Execution, which the master does "
                                       "not support (it runs Co-Simulation and Model Exchange).",
                            "export the model with a Co-Simulation or Model Exchange interface.")
    interface = rs.interface
    if interface == "auto":
        interface = "cs" if has_cs else "me"
    if interface == "cs" and not has_cs:
        raise ScenarioError(file, f"fmus.{name}.interface", f"{path.name} offers no Co-Simulation interface.",
                            "set `interface = \"me\"` (the master integrates it with CVODE).")
    if interface == "me" and not has_me:
        raise ScenarioError(file, f"fmus.{name}.interface", f"{path.name} offers no Model Exchange interface.",
                            "set `interface = \"cs\"` or `\"auto\"`.")
    platforms = fmpy.supported_platforms(str(path))
    wanted = fmpy.platform if major == 2 else fmpy.platform_tuple
    if fmpy.platform not in platforms and fmpy.platform_tuple not in platforms:  # fmpy names either way
        raise ScenarioError(file, key, f"{path.name} has no binary for this platform ({wanted}; it has {platforms or 'none'}).",
                            f"rebuild the FMU for {wanted}.")
    try:  # once here, not in every trial's worker; a failure is reported where the trial opens the FMU
        running_fmu.prepare(path, major, interface)
    except Exception:  # noqa: BLE001, S110 - best effort, see above
        pass

    for v in md.modelVariables:
        if v.causality in ("input", "output") and (v.type == "Clock" or v.clocks):
            raise ScenarioError(file, key, f"{path.name} has the clocked {v.causality} '{v.name}': the master does not "
                                           "support FMI 3 clocks (it has no event mode to tick them in).",
                                "use an FMU without clocks (or one exported with its clocks turned into time events).")
    variables = {v.name: v for v in md.modelVariables}
    elements: dict[str, tuple[str, int, int]] = {}
    names_of: dict[str, list[str]] = {}  # a variable -> the names the scenario gives it (an array: its elements)
    for v in md.modelVariables:
        if v.dimensions:  # FMI 3 array: size from <Dimension start> or its structural parameter's start
            size = int(math.prod(v.shape))
            names_of[v.name] = [f"{v.name}[{i}]" for i in range(1, size + 1)]
            for i, element in enumerate(names_of[v.name]):
                elements[element] = (v.name, i, size)
                variables.setdefault(element, v)
        else:
            names_of[v.name] = [v.name]
    inputs = [n for v in md.modelVariables if v.causality == "input" for n in names_of[v.name]]
    outputs = [n for v in md.modelVariables if v.causality == "output" for n in names_of[v.name]]
    feedthrough: dict[str, set[str]] = {}
    input_set = set(inputs)
    for unknown in md.outputs:
        if unknown.dependencies is None:  # FMI: no dependency list means "depends on all inputs"
            depends = set(inputs)
        else:
            depends = {n for d in unknown.dependencies for n in names_of[d.name] if n in input_set}
        for out in names_of[unknown.variable.name]:
            feedthrough[out] = depends
    for out in outputs:
        feedthrough.setdefault(out, set(inputs))
    if rs.direct_feedthrough == "none":  # the scenario vouches that outputs only change in doStep
        feedthrough = {out: set() for out in outputs}
    units = unit_table(md)
    for u in units.values():
        if not (math.isfinite(u.factor) and u.factor != 0 and math.isfinite(u.offset)):
            raise ScenarioError(file, key, f"{path.name} declares unit '{u.name}' with factor {u.factor:g} and offset {u.offset:g}: "
                                           f"not valid FMI (a BaseUnit's factor is a finite, non-zero number, its offset finite).",
                                "correct <UnitDefinitions> in the FMU's modelDescription.xml, or use another FMU.")
    return Role(name, path, md, interface, major, variables, units, inputs, outputs, feedthrough,
                sc.steps[name], sc.ratios[name], rs.tolerance, elements=elements)


def _declared_starts(var, size: int) -> list:
    """The start values of an FMI 3 array's elements (None where it declares none)."""
    t = fmi_type(3, var.type)
    text = str(var.start).split() if var.start is not None else []
    if len(text) == 1:
        text = text * size  # one start value for every element
    if len(text) != size or t is None:
        return [None] * size
    parse = {FLOAT: float, INTEGER: int, ENUMERATION: int, BOOLEAN: lambda x: x in ("true", "1"), STRING: str}[t.kind]
    return [parse(x) for x in text]


def _check_arrays_set_whole(file: Path, role: Role, fed: set) -> None:
    """An FMI 3 array input is set by one call with all its elements: they are all connected or all
    constant, never a mix (the master would have no value for the rest at each step)."""
    arrays: dict[str, list[str]] = {}
    for element, (array, _, _) in role.elements.items():
        if role.variables[array].causality == "input":
            arrays.setdefault(array, []).append(element)
    for array, names in arrays.items():
        connected = [n for n in names if (role.name, n) in fed]
        if connected and len(connected) < len(names):
            given = [n for n in names if n in role.input_starts]
            raise ScenarioError(file, f"fmus.{role.name}.inputs.{array}" if given else "connections",
                                f"the input array '{array}' of {role.path.name} ({len(names)} elements) is partly connected "
                                f"({', '.join(connected)}): FMI 3 sets an array whole.",
                                f"connect all of {array}[1..{len(names)}] (a vector of {len(names)} outputs by its base name), "
                                f"or none and give `inputs = {{ {array} = [ … ] }}`.")


def _expand_values(file: Path, role: Role, name: str, value, key: str, want: str) -> list[tuple[str, object]]:
    """(variable, value) for a scenario value given to `name` (a vector's base name takes a list
    of one value per element, or one value for all)."""
    names = _expand(file, role, name, key, want)
    values = value if isinstance(value, list) else [value] * len(names)
    if len(values) != len(names):
        raise ScenarioError(file, key, f"{len(values)} values for {len(names)} {want}s {name}[1..{len(names)}].",
                            f"give {len(names)} values or one value for all.")
    return list(zip(names, values))


def _is_single(role: Role, name: str) -> bool:
    """`name` is one value: a scalar variable or an FMI 3 array's element (not an array's base name)."""
    return name in role.elements or (name in role.variables and not role.variables[name].dimensions)


def _expand(file: Path, role: Role, name: str, key: str, want: str) -> list[str]:
    """A scalar variable, or a vector (FMI 2 scalars name[1..n], an FMI 3 array) by its base name -> name[1..n]."""
    if _is_single(role, name):
        return [name]
    elements = []
    i = 1
    while f"{name}[{i}]" in role.variables:
        elements.append(f"{name}[{i}]")
        i += 1
    if elements:
        return elements
    pool = {v.name for v in role.variables.values() if v.causality == want} or set(role.variables)
    bases = {ELEMENT.sub(r"\1", n) for n in pool}
    close = difflib.get_close_matches(name, sorted(bases | pool), n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    listing = ", ".join(sorted(bases)[:12]) + (", …" if len(bases) > 12 else "")
    raise ScenarioError(file, key, f"{role.path.name} (role '{role.name}') has no variable '{name}'.",
                        f"{hint}its {want}s are: {listing or 'none'}.")


def _links(sc: LoadedScenario, roles: dict[str, Role], notes: list[str]) -> list[Connection]:
    file = sc.file
    links: list[Connection] = []
    seen: dict[tuple[str, str], str] = {}
    for i, c in enumerate(sc.spec.connections):
        key = f"connections[{i}]"
        src_role_name, src_name = ENDPOINT.match(c.source).groups()
        src_role = roles[src_role_name]
        srcs = _expand(file, src_role, src_name, f"{key}.from", "output")
        for s in srcs:
            if src_role.variables[s].causality != "output":
                raise ScenarioError(file, f"{key}.from", f"'{src_role_name}.{s}' is a {src_role.variables[s].causality}, not an output.",
                                    "connect from an output of that FMU.")
        for j, target in enumerate(c.targets):
            tkey = f"{key}.to" if isinstance(c.to, str) else f"{key}.to[{j}]"
            dst_role_name, dst_name = ENDPOINT.match(target).groups()
            dst_role = roles[dst_role_name]
            dsts = _expand(file, dst_role, dst_name, tkey, "input")
            if len(dsts) != len(srcs):
                raise ScenarioError(file, tkey, f"'{c.source}' has {len(srcs)} elements but '{target}' has {len(dsts)}.",
                                    "connect vectors of the same size, or name single elements (e.g. u_sig[1]).")
            for s, d in zip(srcs, dsts):
                sv, dv = src_role.variables[s], dst_role.variables[d]
                if dv.causality != "input":
                    raise ScenarioError(file, tkey, f"'{dst_role_name}.{d}' is a {dv.causality}, not an input.",
                                        "connect to an input; parameters are set under [fmus.<role>] parameters.")
                _check_connection_types(file, tkey, (src_role, f"{src_role_name}.{s}", sv), (dst_role, f"{dst_role_name}.{d}", dv))
                su, du = src_role.unit(s), dst_role.unit(d)
                if not (is_float(src_role.fmi_major, sv.type) and is_float(dst_role.fmi_major, dv.type)):
                    su = du = Unit(None, None)  # integers, Booleans and enumerations carry no unit: the value passes as it is
                factor = conversion(su, du)
                if factor is None and (su.name is None or du.name is None):
                    raise ScenarioError(file, tkey,
                                        f"cannot check units: '{src_role_name}.{s}' is {su.describe()}, '{dst_role_name}.{d}' is {du.describe()}.",
                                        "declare the unit of both variables in the FMUs' modelDescription (UnitDefinitions).")
                if factor is None:
                    raise ScenarioError(file, tkey,
                                        f"units are incompatible: '{src_role_name}.{s}' is {su.describe()}, '{dst_role_name}.{d}' is {du.describe()}.",
                                        "connect signals of the same quantity; units that differ by scale only (mm/m, uA/A) are converted.")
                if (dst_role_name, d) in seen:
                    raise ScenarioError(file, tkey, f"input '{dst_role_name}.{d}' is already fed by {seen[(dst_role_name, d)]}.",
                                        "feed each input from one connection only.")
                seen[(dst_role_name, d)] = key
                extrapolate = c.extrapolate
                if extrapolate and not (is_float(src_role.fmi_major, sv.type) and is_float(dst_role.fmi_major, dv.type)):
                    raise ScenarioError(file, f"{key}.extrapolate", f"'{dst_role_name}.{d}' is {dv.type} fed by {sv.type}: only "
                                                                   f"Real signals have a slope to extrapolate.",
                                        "remove `extrapolate = true` from this connection (the input is held over each step).")
                if extrapolate and not _interpolates_inputs(dst_role):
                    # an FMU swapped in for ours may not take input derivatives: it holds the input
                    # over its step, as FMI says, and the run says so
                    extrapolate = False
                    note = (f"{key}: {dst_role.path.name} cannot take input derivatives (no FMI 2 Co-Simulation "
                            f"canInterpolateInputs), so '{target}' is held over each step, not extrapolated")
                    if note not in notes:
                        notes.append(note)
                links.append(Connection(src_role_name, s, dst_role_name, d, factor, c.delay, key, extrapolate))
    return links


def _interpolates_inputs(role: Role) -> bool:
    """FMI 2 Co-Simulation with canInterpolateInputs: the FMU takes input derivatives."""
    cs = role.md.coSimulation  # fmpy's description: None without a Co-Simulation interface
    return role.fmi_major == 2 and role.interface == "cs" and bool(cs is not None and cs.canInterpolateInputs)


def _check_connection_types(file: Path, key: str, src: tuple, dst: tuple) -> None:
    """A connection passes a value only where the input's type holds every value of the output's
    type exactly: the same type, or a widening (Int8 -> Int32, Int32 -> Float64, Float32 -> Float64,
    FMI 2 Integer -> Real); an Enumeration only into the same enumeration type. Anything that
    could round, wrap or reinterpret a value (Float64 -> Float32, Real -> Integer, Boolean -> Real,
    Int64 -> Float64) is refused: the FMU exporting the model can convert explicitly."""
    (src_role, src_name, sv), (dst_role, dst_name, dv) = src, dst
    st, dt = fmi_type(src_role.fmi_major, sv.type), fmi_type(dst_role.fmi_major, dv.type)
    for end, var, t in ((src_name, sv, st), (dst_name, dv, dt)):
        if t is None or t.kind == STRING:
            raise ScenarioError(file, key, f"'{end}' is {var.type}: the master exchanges numbers, Booleans and "
                                           f"enumerations between FMUs, not {var.type} values.",
                                "give the input a constant value under `inputs` instead, or connect another variable.")
    same_enumeration = (st.kind == dt.kind == ENUMERATION
                        and getattr(sv.declaredType, "name", None) == getattr(dv.declaredType, "name", None))
    if (st.kind == ENUMERATION or dt.kind == ENUMERATION) and not same_enumeration:
        raise ScenarioError(file, key, f"types differ: '{src_name}' is {sv.type} {getattr(sv.declaredType, 'name', '')}, "
                                       f"'{dst_name}' is {dv.type} {getattr(dv.declaredType, 'name', '')}.",
                            "connect an enumeration only to an input of the same enumeration type.")
    if not same_enumeration and not dt.holds_every_value_of(st):
        raise ScenarioError(file, key, f"types differ: '{src_name}' is {sv.type}, '{dst_name}' is {dv.type}, which cannot "
                                       f"hold every {sv.type} value exactly.",
                            "connect variables of the same type, or a narrower type into a wider one "
                            "(an integer into a Real/Float64, Float32 into Float64, Int16 into Int32).")


def _set_parameter(file: Path, role: Role, pname: str, value, key: str) -> None:
    for n, v in _expand_values(file, role, pname, value, key, "parameter"):
        var = role.variables[n]
        if var.causality == "structuralParameter":
            raise ScenarioError(file, key, f"'{n}' of {role.path.name} is a structural parameter (it sizes arrays); the "
                                           f"master hosts the FMU with the sizes its model description declares.",
                                "remove it, or export the FMU with the size you need as its start value.")
        settable_start = var.causality in ("output", "local") and var.initial in ("exact", "approx")
        if var.causality != "parameter" and not settable_start:  # FMI: a start value set before initialisation
            why = (f"an {var.causality} whose start value the FMU computes (initial = {var.initial or 'calculated'})"
                   if var.causality in ("output", "local") else f"a {var.causality}, not a parameter")
            raise ScenarioError(file, key, f"'{n}' of {role.path.name} is {why}.",
                                "set inputs under `inputs`, or connect them; `parameters` takes parameters and the "
                                "start values of variables with initial = \"exact\" or \"approx\" (e.g. states).")
        if var.variability == "constant":
            raise ScenarioError(file, key, f"'{n}' of {role.path.name} is a constant.", "remove it; constants cannot be changed.")
        role.parameter_values[n] = _checked_value(file, role, n, v, key)


def _checked_value(file: Path, role: Role, n: str, v, key: str):
    """A scenario value for variable n, checked against its FMI type (`fmitypes`), the type's range
    and the min/max the model description declares (the variable's own, else its declared type's);
    returns what the FMU is given (an Enumeration's item name becomes its value)."""
    var = role.variables[n]
    t = fmi_type(role.fmi_major, var.type)
    where = f"'{n}' of {role.path.name}"
    if t is None:
        raise ScenarioError(file, key, f"{where} is {var.type}, a type the master does not host.", "remove the value.")
    number = isinstance(v, (int, float)) and not isinstance(v, bool)
    if t.kind == FLOAT and not number:
        raise ScenarioError(file, key, f"{where} is {var.type}, got {_shown(v)}.",
                            f"give a {var.type} value (a number) in the unit the FMU declares ({role.unit(n).describe()}).")
    if t.kind == INTEGER and not (number and isinstance(v, int)):
        hint = f" (e.g. {int(v)})" if number and math.isfinite(v) else ""
        raise ScenarioError(file, key, f"{where} is {var.type}, an integer; got {_shown(v)}.",
                            f"give a whole number without a decimal point{hint}.")
    if t.kind == BOOLEAN and not isinstance(v, bool):
        raise ScenarioError(file, key, f"{where} is Boolean, got {_shown(v)}.", "give true or false.")
    if t.kind == STRING:
        if not isinstance(v, str):
            raise ScenarioError(file, key, f"{where} is String, got {_shown(v)}.", "give the value in quotes: \"…\".")
        if "\0" in v:
            raise ScenarioError(file, key, f"the String {where} contains a NUL byte (FMI strings are C strings).",
                                "remove the NUL (\\u0000) from the value.")
        return v
    if t.kind == ENUMERATION:
        items = {it.name: int(it.value) for it in getattr(var.declaredType, "items", None) or []}
        listing = ", ".join(f"\"{name}\" ({value})" for name, value in items.items())
        if isinstance(v, str) and v in items:
            v = items[v]
        elif not (number and isinstance(v, int) and v in items.values()):
            raise ScenarioError(file, key, f"{where} is the enumeration {getattr(var.declaredType, 'name', '')}; "
                                           f"{_shown(v)} is none of its items.", f"give one of its items: {listing}.")
    if t.kind == BOOLEAN:
        return v
    if t.kind in (INTEGER, ENUMERATION) and not t.lo <= v <= t.hi:
        raise ScenarioError(file, key, f"{v} is outside the range of {where} ({var.type}: {t.lo} ... {t.hi}); "
                                       f"it would wrap around.", f"give a value in {t.lo} ... {t.hi}.")
    if t.kind == FLOAT:
        try:
            x = float(v)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x) or abs(x) > t.hi:
            raise ScenarioError(file, key, f"{_shown(v)} is not a finite {var.type} value for {where}.",
                                f"give a finite number (a {var.type} is at most {t.hi:.7g} in magnitude).")
    lo, hi = _bound(role, var, "min"), _bound(role, var, "max")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"{lo if lo is not None else '-inf'} ... {hi if hi is not None else 'inf'}"
        raise ScenarioError(file, key, f"{_shown(v)} is outside the range {rng} that {role.path.name} declares for '{n}' "
                                       f"({role.unit(n).describe()}).", f"give a value in {rng}.")
    return v


def _bound(role: Role, var, which: str) -> float | None:
    text = getattr(var, which, None)
    if text is None and var.declaredType is not None:
        text = getattr(var.declaredType, which, None)
    if text is None:
        return None
    try:
        value = float(text) if is_float(role.fmi_major, var.type) else int(text)
    except (TypeError, ValueError):
        return None  # not a number: fmpy's validation reports broken model descriptions
    return value if isinstance(value, int) or math.isfinite(value) else None


def _shown(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _exchange_order(file: Path, roles: dict[str, Role], links: list[Connection]) -> list[str]:
    """Roles in an order where every direct-feedthrough path runs forward; refuse algebraic loops."""
    # Variable-level graph: connection edges (not delayed) and feedthrough inside each FMU.
    succ: dict[tuple, list[tuple]] = {}
    for ln in links:
        if not ln.delay:
            succ.setdefault(("out", ln.src_role, ln.src), []).append(("in", ln.dst_role, ln.dst))
    for r in roles.values():
        for out, ins in r.feedthrough.items():
            for i in sorted(ins):
                succ.setdefault(("in", r.name, i), []).append(("out", r.name, out))
    cycle = _find_cycle(succ)
    if cycle:
        chain = " -> ".join(f"{n[1]}.{n[2]}" for n in cycle if n[0] == "out")
        keys = sorted({ln.key for ln in links if not ln.delay and ("out", ln.src_role, ln.src) in cycle
                       and ("in", ln.dst_role, ln.dst) in cycle})
        roles_on = sorted({n[1] for n in cycle})
        raise ScenarioError(file, ", ".join(keys) or "connections",
                            f"algebraic loop with no delay: {chain} -> (back) — each FMU on it passes its input straight "
                            f"to its output (by its ModelStructure; none declared means all inputs).",
                            "set `delay = true` on one of these connections (feeds the previous communication point's value), "
                            f"or, if an FMU's outputs only change in doStep, set `direct_feedthrough = \"none\"` under "
                            f"[fmus.<role>] for it ({', '.join(roles_on)}).")
    # Role level: A before B when a non-delayed connection carries a feedthrough output of A to B.
    deps = {name: set() for name in roles}
    for ln in links:
        if not ln.delay and ln.src_role != ln.dst_role and roles[ln.src_role].feedthrough.get(ln.src):
            deps[ln.dst_role].add(ln.src_role)
    order, done = [], set()
    names = list(roles)
    while len(order) < len(names):
        ready = [n for n in names if n not in done and deps[n] <= done]
        if not ready:
            stuck = [n for n in names if n not in done]
            raise ScenarioError(file, "connections",
                                f"the feedthrough between roles {stuck} runs both ways, so no exchange order exists.",
                                "set `delay = true` on one connection between them.")
        order.append(ready[0])
        done.add(ready[0])
    return order


def _find_cycle(succ: dict) -> list | None:
    color: dict = {}
    for start in sorted(succ, key=repr):
        if color.get(start):
            continue
        stack = [(start, iter(succ.get(start, ())))]
        path = [start]
        color[start] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                color[node] = 2
                stack.pop()
                path.pop()
                continue
            c = color.get(nxt, 0)
            if c == 1:
                return path[path.index(nxt):]
            if c == 0:
                color[nxt] = 1
                stack.append((nxt, iter(succ.get(nxt, ()))))
                path.append(nxt)
    return None


def _recorded(sc: LoadedScenario, roles: dict[str, Role], links: list[Connection]) -> list[tuple[str, str]]:
    """Every connected output, the scenario's extra `output.record`, and the outputs the metrics
    read when the FMUs have them."""
    cols: list[tuple[str, str]] = []
    for ln in links:
        cols.append((ln.src_role, ln.src))
    feeds = {(ln.dst_role, ln.dst): f"{ln.src_role}.{ln.src}" for ln in links}
    for i, text in enumerate(sc.spec.output.record):
        key = f"output.record[{i}]"
        role_name, var = ENDPOINT.match(text).groups()
        for n in _expand(sc.file, roles[role_name], var, key, "output"):
            v = roles[role_name].variables[n]
            if v.causality == "input":
                # the master records the row before it steps: an input's value there is the one the
                # FMU was last handed, a step behind its source
                source = feeds.get((role_name, n))
                if source is not None and n != var:  # a vector by its base name: its source's base name
                    source = ELEMENT.sub(r"\1", source)
                fix = (f"record its source output '{source}' instead." if source is not None else
                       "it is a constant input, given in the scenario: its value is already in the scenario file.")
                raise ScenarioError(sc.file, key, f"'{role_name}.{n}' is an input: its recorded value would lag its source by one step.", fix)
            t = fmi_type(roles[role_name].fmi_major, v.type)
            if t is None or t.kind == STRING:
                raise ScenarioError(sc.file, key, f"'{role_name}.{n}' is {v.type}: the results hold numbers "
                                                  "(floats, integers, Booleans as 0/1, enumerations by value).",
                                    "record numeric, Boolean or enumeration outputs.")
            cols.append((role_name, n))
    metrics = sc.spec.metrics
    for name, text in metrics.model_dump().items():
        if not isinstance(text, str):
            continue
        m = ENDPOINT.match(text)
        explicit = name in metrics.model_fields_set  # the defaults name our FMUs' signals; a scenario may lack them
        if not m or m.group(1) not in roles:
            if explicit:
                raise ScenarioError(sc.file, f"metrics.{name}", f"'{text}' does not name a role of the scenario "
                                    f"({', '.join(roles)}) and one of its outputs.",
                                    "write role.variable of a Real output (a vector by its base name), or remove the key.")
            continue
        role = roles[m.group(1)]
        # an FMI 3 array by its base name is its elements, as for FMI 2 vectors of scalars
        names = [m.group(2)] if _is_single(role, m.group(2)) else [
            f"{m.group(2)}[{i}]" for i in range(1, 100) if f"{m.group(2)}[{i}]" in role.variables]
        usable = [n for n in names if role.variables[n].causality == "output" and is_float(role.fmi_major, role.variables[n].type)]
        if explicit and (not names or len(usable) < len(names)):
            if not names:
                _expand(sc.file, role, m.group(2), f"metrics.{name}", "output")  # raises, with the outputs it has
            raise ScenarioError(sc.file, f"metrics.{name}", f"'{text}' of {role.path.name} is not a Real output.",
                                "name a Real output (the metrics read recorded outputs).")
        cols.extend((role.name, n) for n in usable)
    return list(dict.fromkeys(cols))
