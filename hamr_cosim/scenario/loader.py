"""Read a scenario TOML into a checked `LoadedScenario`, or raise one `ScenarioError`.

Checks here need no FMU: TOML syntax, the schema, and the cross-key rules (one duration, roles
that exist, steps that are whole multiples of the master step, files that exist). The checks
against the FMUs' model descriptions live in `hamr_cosim.cosim.system`.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from hamr_cosim.paths import SCENARIO_DIR, search_roots
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.schema import (MAX_DURATION_S, MAX_MASTER_STEPS, ROLE_NAME, TIME_RESOLUTION, Output, PlanScenario,
                                       Scenario)

ENDPOINT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\.(.+)$")
MAX_EXTENDS = 20  # a chain of `extends` longer than this is a mistake, not a design
MAX_NESTING = 32  # tables and arrays in tables: the schema's deepest is 4 ([fmus.r.parameters] x = [...])
# Files the run writes into its folder besides [output]'s three (see cosim.master.run_cosimulation): the
# plan the controller plays (heuristic and planned plans) and the planner's full plan.
RUN_OWN_FILES = ("plan.plan.csv", "plan.plan.json")
SSP_SUFFIX = ".ssp"  # a scenario packed as an SSP 1.0 archive


@dataclass(frozen=True)
class LoadedScenario:
    """A scenario that passed every check that needs no FMU."""

    spec: Scenario
    file: Path
    fmu_paths: dict[str, Path]  # role -> resolved .fmu
    steps: dict[str, float]  # role -> communication step, s
    ratios: dict[str, int]  # role -> step / master step
    n_steps: int  # master steps to run
    plan_file: Path | None  # resolved plan CSV for source = "file"
    planning: PlanScenario | None  # the planner's problem for source = "planned"

    def planning_problem(self) -> PlanScenario:
        """What the planner plans for this scenario; a ScenarioError if it plays no planned plan."""
        if self.planning is None:
            raise ScenarioError(self.file, "plan.source", f"the scenario plays no planned plan (source = "
                                                         f"\"{self.spec.plan.source}\"): there is nothing to plan.",
                                'set `source = "planned"` and the planner\'s keys (behaviour, ...) under [plan].')
        return self.planning

    @property
    def duration(self) -> float:
        return self.n_steps * self.spec.master.step


def _read_toml(path: Path) -> dict:
    if not _is_file(path):
        shipped = SCENARIO_DIR / path.name  # e.g. scenarios/x.toml named from outside a clone
        fix = (f"give the path of an existing .toml file (the shipped scenario of that name is {shipped})."
               if path.name and _is_file(shipped) else "give the path of an existing .toml file.")
        raise ScenarioError(path, "(file)", "the scenario file does not exist.", fix)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise ScenarioError(path, "(file)", f"the file cannot be read ({err.strerror or err}).",
                            "check the file's permissions.") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(path, "(file)", f"the file is not UTF-8 text ({err.reason}).", "save it as UTF-8 TOML.") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, "(syntax)", f"invalid TOML: {err}.", "correct the TOML syntax at that line.") from None
    except RecursionError:
        raise _too_deep(path) from None
    _check_nesting(data, path)
    return data


def _too_deep(file: Path) -> ScenarioError:
    return ScenarioError(file, "(syntax)", f"the document is nested too deeply (more than {MAX_NESTING} tables or arrays inside each other).",
                         "flatten the tables: a scenario nests at most a few levels ([fmus.<role>] parameters = { x = [...] }).")


def _check_nesting(data: Any, file: Path) -> None:
    """Refuse documents nested deeper than any scenario (checked without recursion)."""
    stack = [(data, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_NESTING:
            raise _too_deep(file)
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, depth + 1) for v in node)


REPLACED_WHOLE = ("plan", "gains")  # a child's plan or gains are whole: nothing of the base's leaks in
DURATION_KEYS = ("duration_s", "duration_cycles")


def _merged(base: dict, child: dict, top: bool = True) -> dict:
    """The child's keys over the base's: tables merge key by key, except [plan] and [gains] and the
    duration (either key), which the child replaces whole."""
    out = dict(base)
    if top and any(k in child for k in DURATION_KEYS):
        for k in DURATION_KEYS:
            out.pop(k, None)
    for key, value in child.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and not (top and key in REPLACED_WHOLE):
            out[key] = _merged(out[key], value, top=False)
        else:
            out[key] = value
    return out


def read_scenario_document(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """The scenario document with `extends = "base.toml"` resolved (see `_merged`), so the paper's
    gaits share one closed-loop set-up. An SSP archive (.ssp) gives the scenario it describes
    (`hamr_cosim.ssp`)."""
    path = Path(path)
    if path.suffix.lower() == SSP_SUFFIX:
        from hamr_cosim.scenario.ssp_archive import read_ssp_document

        return read_ssp_document(path)
    data = _read_toml(path)
    base = data.pop("extends", None) if isinstance(data, dict) else None
    if base is None:
        return data
    if not isinstance(base, str):
        raise ScenarioError(path, "extends", f"must be a file name, not {type(base).__name__}.",
                            'write extends = "other_scenario.toml".')
    base_path = _existing(base, path, "extends", "the base scenario")  # fully resolved: '..' and symlinks
    chain = (*_seen, _resolved(path))
    if base_path in chain:
        raise ScenarioError(path, "extends", f"'{base}' ({base_path}) extends a file of this chain again (a cycle).",
                            "remove one of the extends.")
    if len(chain) > MAX_EXTENDS:
        raise ScenarioError(path, "extends", f"more than {MAX_EXTENDS} scenarios extend each other.",
                            f"shorten the chain of extends to at most {MAX_EXTENDS} files.")
    return _merged(read_scenario_document(base_path, chain), data)


def read_scenario_text(path: str | Path) -> str:
    """The scenario as text to show (the recording's copy): the TOML file, or for an SSP archive
    the scenario it describes, written as TOML."""
    path = Path(path)
    if path.suffix.lower() == SSP_SUFFIX:
        import tomli_w

        return tomli_w.dumps(read_scenario_document(path))
    return path.read_text(encoding="utf-8", errors="replace")


def load_scenario(path: str | Path) -> LoadedScenario:
    path = Path(path)
    return load_scenario_data(read_scenario_document(path), path)


def load_scenario_data(data: Any, file: str | Path) -> LoadedScenario:
    """Check an already parsed document (what `tomllib` returns) that came from `file`."""
    file = Path(file)
    if not isinstance(data, dict):
        raise ScenarioError(file, "(top level)", "the document is not a table.", "write the scenario as TOML key/value pairs.")
    _check_nesting(data, file)
    try:
        spec = Scenario.model_validate(data)
    except ValidationError as err:
        raise _schema_error(file, data, err) from None
    return _cross_checks(spec, file)


def resolve_path(text: str, scenario_file: Path) -> list[Path]:
    """Where a relative path may live: beside the scenario file, then in the project's folders
    (`paths.search_roots`; fully resolved: no '..', no symlinks)."""
    p = Path(text)
    try:
        p = p.expanduser()
    except RuntimeError:  # "~user" of no such user: a plain relative path then
        pass
    if p.is_absolute():
        return [_resolved(p)]
    return [_resolved(scenario_file.parent / p), *(_resolved(root / p) for root in search_roots())]


def _resolved(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError):  # a symlink loop (3.11: RuntimeError), a name too long
        return p.absolute()


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, ValueError):  # a name too long, a symlink loop, a NUL byte
        return False


def _existing(text: str, scenario_file: Path, key: str, what: str) -> Path:
    if "\0" in text:
        raise ScenarioError(scenario_file, key, f"the path of {what} contains a NUL byte ({_short(text)}).",
                            "remove the NUL (\\u0000) from the path.")
    candidates = resolve_path(text, scenario_file)
    for c in candidates:
        if _is_file(c):
            return c
    tried = " or ".join(str(c) for c in dict.fromkeys(candidates))
    hint = " (our FMUs: `hamr-cosim build-fmus`)" if what == "the FMU" else ""
    raise ScenarioError(scenario_file, key, f"{what} '{text}' does not exist (looked for {tried}).",
                        f"correct the path, or create the file{hint}.")


def _cross_checks(spec: Scenario, file: Path) -> LoadedScenario:
    master_step = spec.master.step
    roles = list(spec.fmus)
    for role in roles:
        if not ROLE_NAME.match(role):
            raise ScenarioError(file, f"fmus.{role}", f"role name '{role}' is not an identifier.",
                                "use letters, digits and underscores, starting with a letter (e.g. piezo_drive).")

    # Duration: exactly one of seconds or gait cycles.
    if (spec.duration_s is None) == (spec.duration_cycles is None):
        raise ScenarioError(file, "duration_s", "give exactly one of duration_s and duration_cycles.",
                            "keep one, e.g. `duration_s = 1.5` or `duration_cycles = 15`.")
    if spec.duration_cycles is not None:
        if spec.plan.frequency_hz is None:
            raise ScenarioError(file, "duration_cycles", "a duration in cycles needs the gait frequency.",
                                "add `frequency_hz = ...` under [plan], or give duration_s.")
        duration = spec.duration_cycles / spec.plan.frequency_hz
        key = "duration_cycles"
        shown = f"{spec.duration_cycles:g} cycles at {spec.plan.frequency_hz:g} Hz = {duration:g} s"
    else:
        duration = spec.duration_s
        key = "duration_s"
        shown = f"{duration:g} s"
    if duration > MAX_DURATION_S:
        raise ScenarioError(file, key, f"the trial lasts {shown}, longer than the {MAX_DURATION_S:g} s a trial may last.",
                            f"give a duration of at most {MAX_DURATION_S:g} s.")
    steps_float = duration / master_step
    if not steps_float <= MAX_MASTER_STEPS + 0.5:
        raise ScenarioError(file, "master.step",
                            f"{shown} in steps of {master_step:g} s is {steps_float:.3g} master steps; a trial has at most "
                            f"{MAX_MASTER_STEPS:.0e} (each step is one results row and ~0.1 ms of the master's loop: "
                            f"more is tens of GB and hours).",
                            f"use master.step >= {duration / MAX_MASTER_STEPS:.3g} s, or a shorter {key}.")
    n_steps = round(steps_float)
    if n_steps < 1 or not math.isclose(n_steps * master_step, duration, rel_tol=1e-9, abs_tol=1e-12):
        raise ScenarioError(file, key, f"the duration {duration:g} s is not a whole number of master steps ({master_step:g} s).",
                            "choose a duration that is a multiple of master.step.")
    t_end = spec.master.start_time + duration
    if math.ulp(t_end) > TIME_RESOLUTION * master_step:
        raise ScenarioError(file, "master.start_time",
                            f"at t = {t_end:g} s a float resolves only {math.ulp(t_end):.3g} s, more than {TIME_RESOLUTION:g} of "
                            f"the step {master_step:g} s, so the communication times t0 + k*step would be rounded.",
                            f"use a start_time of at most {_max_start(master_step, duration):.4g} s (0 is usual).")

    steps, ratios = {}, {}
    for role, rs in spec.fmus.items():
        h = rs.step if rs.step is not None else master_step
        if h > duration:
            raise ScenarioError(file, f"fmus.{role}.step", f"the step {h:g} s is longer than the trial ({duration:g} s).",
                                f"use a step of at most {duration:g} s.")
        ratio = round(h / master_step)
        if ratio < 1 or not math.isclose(ratio * master_step, h, rel_tol=1e-9):
            raise ScenarioError(file, f"fmus.{role}.step",
                                f"the step {h:g} s is not a whole multiple of master.step = {master_step:g} s.",
                                f"use a multiple of {master_step:g} s (e.g. {max(ratio, 1) * master_step:g}), or change master.step.")
        steps[role], ratios[role] = ratio * master_step, ratio

    fmu_paths = {role: _existing(rs.fmu, file, f"fmus.{role}.fmu", "the FMU") for role, rs in spec.fmus.items()}

    def need_role(role: str, key: str) -> None:
        if role not in spec.fmus:
            close = difflib.get_close_matches(role, roles, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ScenarioError(file, key, f"role '{role}' is not one of the scenario's FMUs {roles}{hint}.",
                                f"add a [fmus.{role}] table or name an existing role.")

    def check_endpoint(text: str, key: str) -> None:
        m = ENDPOINT.match(text)
        if not m:
            raise ScenarioError(file, key, f"'{text}' is not of the form role.variable.",
                                "write e.g. \"controller.u_sig\" (a vector by its base name) or \"encoder.i_m[3]\".")
        need_role(m.group(1), key)

    for i, c in enumerate(spec.connections):
        check_endpoint(c.source, f"connections[{i}].from")
        if not c.targets:
            raise ScenarioError(file, f"connections[{i}].to", "the connection has no target.", "list at least one role.variable.")
        for j, t in enumerate(c.targets):
            check_endpoint(t, f"connections[{i}].to" if isinstance(c.to, str) else f"connections[{i}].to[{j}]")
    for i, r in enumerate(spec.output.record):
        check_endpoint(r, f"output.record[{i}]")

    if spec.surface is not None:
        need_role(spec.surface.role, "surface.role")
    if spec.gains is not None:
        need_role(spec.gains.role, "gains.role")
        if spec.gains.ramp_time is not None and spec.gains.ramp_time > duration:
            raise ScenarioError(file, "gains.ramp_time",
                                f"the ramp lasts {spec.gains.ramp_time:g} s, longer than the trial ({duration:g} s): the drive would "
                                f"never reach its full amplitude.", f"use a ramp_time of at most {duration:g} s.")
    _check_output_files(spec, file)

    plan_file = None
    plan = spec.plan
    if plan.source != "none":
        need_role(plan.role, "plan.role")
    if plan.source == "file":
        if plan.file is None:
            raise ScenarioError(file, "plan.file", "plan source 'file' needs the plan CSV.", "add `file = \"….plan.csv\"` under [plan].")
        plan_file = _existing(plan.file, file, "plan.file", "the plan file")
    elif plan.file is not None:
        raise ScenarioError(file, "plan.file", f"a plan file is given but plan.source is '{plan.source}'.",
                            "set `source = \"file\"` or remove `file`.")
    planning = _planning(spec, file) if plan.source == "planned" else None
    if plan.source != "planned" and plan.planner_keys_set:
        keys = plan.planner_keys_set
        raise ScenarioError(file, f"plan.{keys[0]}", f"{', '.join(keys)} describe a plan to optimise, but plan.source is "
                                                     f"'{plan.source}'.", 'set `source = "planned"`, or remove them.')
    if plan.source == "heuristic":
        if plan.frequency_hz is None:
            raise ScenarioError(file, "plan.frequency_hz", "the heuristic gait needs its frequency.", "add `frequency_hz = 10` under [plan].")
        if plan.options:
            _check_heuristic_options(plan.options, file)
    elif plan.options:
        raise ScenarioError(file, "plan.options", "plan options only apply to source = 'heuristic'.", "remove [plan] options.")

    return LoadedScenario(spec, file, fmu_paths, steps, ratios, n_steps, plan_file, planning)


def _planning(spec: Scenario, file: Path) -> PlanScenario:
    """The planner's problem of a scenario with source = "planned": its [plan] keys and the
    friction of [surface]."""
    try:
        problem = spec.plan.problem()
    except ScenarioError as err:  # the plan's own rules name the key: add the file
        raise ScenarioError(file, err.key, err.problem, err.fix) from None
    if spec.surface is None:
        raise ScenarioError(file, "surface.mu", "a plan to optimise needs the ground's friction.",
                            "add a [surface] table with `mu = ...` (card-stock 0.51).")
    warm = _warm_start(problem, PlanScenario(spec.name, spec.surface, problem), file)
    return PlanScenario(spec.name, spec.surface, problem, warm)


def _warm_start(problem, this: PlanScenario, file: Path) -> PlanScenario | None:
    """The neighbour of [plan] warm_start: a planned scenario of the same layout (knots,
    frequency, symmetry; a jump's horizon) whose plan starts this one's solve.  A name without a
    suffix is NAME.toml.  The neighbour starts from the heuristic itself: a chain of warm starts
    would make a plan depend on a history of plans."""
    text = problem.warm_start
    if text is None:
        return None
    key = "plan.warm_start"
    name = text if Path(text).suffix.lower() in (".toml", SSP_SUFFIX) else f"{text}.toml"
    path = _existing(name, file, key, "the warm-start scenario")
    if path == _resolved(file):
        raise ScenarioError(file, key, f"'{text}' is this scenario itself.",
                            "name a neighbouring scenario (another surface at the same frequency and knots), or remove the key.")
    neighbour = load_scenario(path)
    if neighbour.planning is None:
        raise ScenarioError(file, key, f"'{text}' ({path}) plays no planned plan (plan.source = "
                                       f"'{neighbour.spec.plan.source}'), so it has no plan to start from.",
                            'name a scenario with source = "planned" under [plan].')
    if neighbour.planning.warm_start is not None:
        raise ScenarioError(file, key, f"'{text}' ({path}) is warm-started itself (from '{neighbour.planning.plan.warm_start}').",
                            f"name a scenario planned from the heuristic, e.g. '{neighbour.planning.plan.warm_start}'.")
    mismatch = this.warm_start_mismatch(neighbour.planning)
    if mismatch:
        differences = ", ".join(f"{k.removeprefix('gait_')} {getattr(problem, k)!r} here, "
                                f"{getattr(neighbour.planning.plan, k)!r} there" for k in mismatch)
        raise ScenarioError(file, key, f"'{text}' ({path}) is another NLP layout ({differences}): its plan is no "
                                       f"point of this problem.",
                            "name a scenario with the same behaviour, knots, frequency and symmetry (a jump: the same "
                            "duration_s), e.g. the same gait on another surface, or remove the key.")
    return neighbour.planning


def _max_start(step: float, duration: float) -> float:
    """The largest start time whose communication times keep the step to TIME_RESOLUTION."""
    t = 2.0 ** math.floor(math.log2(TIME_RESOLUTION * step / math.ulp(1.0)))  # ulp(t) = ulp(1) t for t a power of two
    return max(t - duration, 0.0)


def _check_output_files(spec: Scenario, file: Path) -> None:
    """[output]'s files are plain names in the run folder, distinct, and none is a file the run
    writes itself (the results' units sidecar, the metrics' temporary file, the plan files)."""
    names = {f"output.{k}": getattr(spec.output, k) for k in ("results", "rrd", "metrics")}
    for key, name in names.items():
        if any(c in name for c in "/\\\0") or name.startswith("."):
            raise ScenarioError(file, key, f"{_short(name)} is not a plain file name in the run folder (no '/', '\\', "
                                           f"NUL or leading '.').", f"give a file name only, e.g. \"{getattr(Output(), key[7:])}\".")
    own = {name.casefold(): key for key, name in names.items()}  # distinct already: .parquet, .rrd, .json
    results = spec.output.results
    written = {f"{results}.parts": "the parts of output.results while it is written",
               f"{results}.tmp": "the temporary file of output.results",
               Path(results).with_suffix(".csv").name: "the CSV export of output.results",
               Path(results).with_suffix(".columns.json").name: "the units of the CSV export",
               Path(spec.output.metrics).with_suffix(".json.tmp").name: "the temporary file of output.metrics",
               **{n: "the run's plan" for n in RUN_OWN_FILES}}
    for name, what in written.items():
        if name.casefold() in own:
            key = own[name.casefold()]
            raise ScenarioError(file, key, f"'{name}' is a file the run writes itself ({what}).", "choose another file name.")


def _check_heuristic_options(options: dict, file: Path) -> None:
    """[plan] options are keyword arguments of heuristic_trot: known names, values of the default's type."""
    import inspect

    from hamr_cosim.gaits.heuristic import heuristic_trot  # loads the robot model: only when options are given

    # the keywords a TOML value can give: those with a number, bool or string default
    accepted = {name: p.default for name, p in list(inspect.signature(heuristic_trot).parameters.items())[1:]
                if p.default is not inspect.Parameter.empty and type(p.default) in (bool, int, float, str)}
    for name, value in options.items():
        key = f"plan.options.{name}"
        if name not in accepted:
            close = difflib.get_close_matches(name, list(accepted), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ScenarioError(file, key, f"heuristic_trot has no option '{name}'.",
                                f"{hint}use one of: {', '.join(accepted)}.")
        default = accepted[name]
        want = (int, float) if type(default) is float else type(default)
        if not isinstance(value, want) or (isinstance(value, bool) and type(default) is not bool):
            raise ScenarioError(file, key, f"'{name}' is a {type(default).__name__} (default {default!r}), got {_short(value)}.",
                                f"give a {type(default).__name__}.")
        # (non-finite numbers never get here: the schema refuses them everywhere)


# ---------------------------------------------------------------------------------------------
# pydantic's errors -> one message naming the key and the fix.

def _schema_error(file: Path, data: dict, err: ValidationError) -> ScenarioError:
    errors = err.errors()
    # a non-finite number given where a union is allowed (a parameter's value) is reported as such,
    # not as the union's first member that did not match
    e = next((x for x in errors if x["type"] == "finite_number"), errors[0])
    loc = _document_loc(data, e["loc"])
    key = _key_text(loc)
    kind = e["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1])
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        return ScenarioError(file, key, f"unknown key '{loc[-1]}'.",
                             f"{hint}remove it or use one of: {', '.join(allowed)}.")
    if kind == "missing":
        return ScenarioError(file, key, "this key is required but missing.", f"add `{loc[-1]} = …`.")
    value = e.get("input")
    same = [x for x in errors if _document_loc(data, x["loc"]) == loc]
    if len(same) > 1 and all(x["type"].endswith("_type") for x in same):
        # a union (e.g. a parameter value): list the types it accepts
        wanted = ", ".join(dict.fromkeys(x["msg"].removeprefix("Input should be ") for x in same))
        return ScenarioError(file, key, f"the value {_short(value)} has the wrong type.", f"give one of: {wanted}.")
    shown = _short(value)
    fixes = {
        "greater_than": "give a positive value.",
        "greater_than_equal": "give a larger value.",
        "less_than": "give a smaller value.",
        "less_than_equal": "give a smaller value.",
        "literal_error": "use one of the listed values.",
        "string_pattern_mismatch": "correct the text to the pattern shown.",
        "too_short": "give a non-empty value.",
        "too_long": "give a shorter value.",
        "finite_number": "give a finite number (nan and inf are no scenario values).",
    }
    if kind == "string_pattern_mismatch" and loc == ("name",):
        fixes[kind] = "use letters, digits and _ . -, not starting with a dot (the run folder is runs/<name>)."
    fix = fixes.get(kind, f"give a value of the right type ({e['msg'].removeprefix('Input should be ')}).")
    return ScenarioError(file, key, f"{e['msg']} (got {shown}).", fix)


def _short(value: Any) -> str:
    shown = repr(value)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def _document_loc(data: Any, loc: tuple) -> tuple:
    """pydantic's location, keeping only the parts that exist in the document (union members and
    the like are pydantic's own names); the missing/unknown key itself is kept."""
    out, node = [], data
    for part in loc:
        if isinstance(node, dict) and part in node:
            out.append(part)
            node = node[part]
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            out.append(part)
            node = node[part]
        elif part == "from_" or (isinstance(node, dict) and isinstance(part, str) and not _is_type_name(part)):
            out.append(part)  # a missing key, named as in the file
            node = None
    return tuple(out)


def _is_type_name(part: str) -> bool:
    return bool(re.match(r"^(bool|int|float|str|list\[.*\]|dict\[.*\]|none|literal\[.*\])$", part, re.I))


def _key_text(loc: tuple) -> str:
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text or "(top level)"


def _allowed_keys(loc: tuple) -> list[str]:
    """The keys the schema allows in the table at `loc`."""
    import typing

    def strip_optional(ann):
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        return args[0] if typing.get_origin(ann) in (typing.Union, types.UnionType) and len(args) == 1 else ann

    ann: Any = Scenario
    for part in loc:
        ann = strip_optional(ann)
        origin = typing.get_origin(ann)
        if origin is dict:
            ann = typing.get_args(ann)[1]
        elif origin is list:
            ann = typing.get_args(ann)[0]
        elif isinstance(ann, type) and issubclass(ann, BaseModel):
            field = next((f for n, f in ann.model_fields.items() if (f.alias or n) == part), None)
            if field is None:
                return []
            ann = field.annotation
        else:
            return []
    ann = strip_optional(ann)
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [f.alias or name for name, f in ann.model_fields.items()]
    return []
