"""A sweep's trials: a base scenario expanded over `--set` lists (Cartesian product, or paired
with `zip`) and perturbation samples, each checked like any scenario before anything runs.

Each trial's scenario is the base document (`read_scenario_document`: `extends` resolved) with
its keys set, and its file paths (`fmus.<role>.fmu`, `plan.file`) made absolute by the loader's
own rule (beside the base scenario file, then the project root), so the expanded scenario can be
written anywhere — into the trial's own run folder, as `scenario.toml` — and still names the same
files.  A path given in `--set` resolves by the same rule, as if written in the base file.

A trial's hash (its run folder's name) is the sha256 of the canonical JSON of the expanded
document in which every referenced file's path is replaced by the sha256 of its content: equal
hashes mean the same scenario with the same FMUs and plan file, wherever they are installed.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import tomli_w

from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import (
    LoadedScenario,
    _existing,
    _is_file,
    _read_toml,
    load_scenario_data,
    read_scenario_document,
    resolve_path,
)
from hamr_cosim.sweep.keys import (
    Missing,
    check_value,
    get_key,
    key_text,
    parse_assignment,
    parse_key,
    parse_values,
    set_key,
)
from hamr_cosim.sweep.perturb import Perturbation, parse_perturb_assignment, parse_perturbation

SCENARIO_FILE = "scenario.toml"  # each trial's expanded scenario, in its run folder
HASH_LENGTH = 12
MAX_TRIALS = 100_000  # a sweep larger than this is a typo (10 keys x 10 values), not a plan
SWEEP_FILE_KEYS = ("base", "description", "zip", "samples", "seed", "set", "perturb")


@dataclass
class SweepSpec:
    """What to sweep: the base scenario, the swept lists, the perturbations."""

    base: Path
    sets: dict[str, list] = field(default_factory=dict)  # dotted key -> values, in order
    zip: bool = False  # pair the lists (equal lengths) instead of their Cartesian product
    perturb: dict[str, Perturbation] = field(default_factory=dict)
    samples: int | None = None  # perturbation samples per --set combination
    seed: int = 0
    file: Path | None = None  # the sweep file it was read from, if any
    description: str = ""

    def to_json(self) -> dict:
        return {"base": str(self.base.absolute()), "sweep_file": str(self.file) if self.file else None, "description": self.description,
                "set": self.sets, "zip": self.zip, "perturb": {k: p.text for k, p in self.perturb.items()},
                "samples": self.samples, "seed": self.seed}


@dataclass
class Trial:
    """One expanded scenario."""

    hash: str
    values: dict[str, Any]  # swept key -> its value in this trial (set, or drawn)
    sample: int | None  # the perturbation sample, if any
    combination: int  # index of the --set combination
    document: dict  # the expanded scenario (paths absolute)
    scenario: LoadedScenario
    files: dict[str, str]  # key of a referenced file -> its sha256

    @property
    def metrics_file(self) -> str:
        return self.scenario.spec.output.metrics

    def toml(self) -> str:
        """The expanded scenario as TOML, with a header saying where it came from."""
        base = self.scenario.file
        what = ", ".join(f"{k} = {json.dumps(v)}" for k, v in self.values.items()) or "no keys changed"
        head = [f"# Expanded by hamr-cosim from {Path(base).absolute()}", f"# trial {self.hash}: {what}"]
        if self.sample is not None:
            head.append(f"# perturbation sample {self.sample}")
        return "\n".join(head) + "\n" + tomli_w.dumps(self.document)

    def to_json(self) -> dict:
        return {"trial": self.hash, "values": self.values, "sample": self.sample, "combination": self.combination}


# -- the sweep's description ---------------------------------------------------------------------

def sweep_spec(path: str | Path, sets: Iterable[str] = (), zip: bool = False, perturb: Iterable[str] = (),
               samples: int | None = None, seed: int | None = None) -> SweepSpec:
    """The sweep the command line describes: `path` is a base scenario or a sweep file (TOML with
    `base = ...`); `sets` ("KEY=V1,V2") and `perturb` ("KEY=±10%") add to (and override) the
    file's tables; `zip`, `samples` and `seed` override its values."""
    path = Path(path)
    data = _read_toml(path)
    spec = _sweep_file(data, path) if "base" in data else SweepSpec(base=path)
    for text in sets:
        key, values = parse_assignment(text, "--set")
        spec.sets.pop(key, None)
        spec.sets[key] = values
    for text in perturb:
        p = parse_perturb_assignment(text, "--perturb")
        spec.perturb.pop(p.key, None)
        spec.perturb[p.key] = p
    spec.zip = spec.zip or zip
    if samples is not None:
        spec.samples = samples
    if seed is not None:
        spec.seed = seed
    _check_spec(spec)
    return spec


def read_sweep_file(path: str | Path) -> SweepSpec:
    """A sweep file: `base = "scenario.toml"`, `[set]` of lists, `zip`, `[perturb]`, `samples`, `seed`."""
    path = Path(path)
    spec = _sweep_file(_read_toml(path), path)
    _check_spec(spec)
    return spec


def _sweep_file(data: dict, path: Path) -> SweepSpec:
    for key in data:
        if key not in SWEEP_FILE_KEYS:
            close = difflib.get_close_matches(key, SWEEP_FILE_KEYS, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ScenarioError(path, key, f"unknown key '{key}' in a sweep file.", f"{hint}use: {', '.join(SWEEP_FILE_KEYS)}.")
    base = data["base"]
    if not isinstance(base, str):
        raise ScenarioError(path, "base", "must be the base scenario's file name.", 'write base = "scenario.toml".')
    spec = SweepSpec(base=_existing(base, path, "base", "the base scenario"), file=path)
    for key, kind in (("zip", bool), ("samples", int), ("seed", int), ("description", str)):
        if key in data:
            value = data[key]
            if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                raise ScenarioError(path, key, f"must be a {kind.__name__}, got {value!r}.", f"give a {kind.__name__}.")
            setattr(spec, key, value)
    for table in ("set", "perturb"):
        if table in data and not isinstance(data[table], dict):
            raise ScenarioError(path, table, f"[{table}] must be a table of keys.", f'write [{table}] then "KEY" = ... lines.')
    for key, values in _flatten(data.get("set", {})):
        parse_key(key, path)
        values = values if isinstance(values, list) else [values]
        if not values:
            raise ScenarioError(path, f"set.{key}", "an empty list of values.", "give at least one value.")
        spec.sets[key] = [check_value(v, key, path) for v in values]
    for key, text in _flatten(data.get("perturb", {})):
        parse_key(key, path)
        if not isinstance(text, str):
            raise ScenarioError(path, f"perturb.{key}", f"must be a string such as \"±10%\", got {text!r}.",
                                'write "±10%" or "N(0, 0.05)" in quotes.')
        spec.perturb[key] = parse_perturbation(key, text, path)
    return spec


def _flatten(table: dict, prefix: str = ""):
    """[set] gains.Kp_swing = [...] (TOML's dotted keys: nested tables) and "gains.Kp_swing" = [...]
    both name the key gains.Kp_swing."""
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _flatten(v, key)
        else:
            yield key, v


def _check_spec(spec: SweepSpec) -> None:
    where = spec.file or "the sweep"
    if spec.zip and spec.sets:
        lengths = {k: len(v) for k, v in spec.sets.items()}
        if len(set(lengths.values())) > 1:
            shown = ", ".join(f"{k} has {n}" for k, n in lengths.items())
            raise ScenarioError(where, "zip", f"zip pairs the lists value by value, but they differ in length ({shown}).",
                                "give every --set the same number of values, or drop --zip for their Cartesian product.")
    if spec.perturb and not spec.samples:
        raise ScenarioError(where, "samples", "perturbations need the number of samples to draw.", "add --samples N (N >= 1).")
    if spec.samples is not None and spec.samples < 1:
        raise ScenarioError(where, "samples", f"{spec.samples} samples.", "give --samples N with N >= 1.")
    if spec.samples and not spec.perturb:
        raise ScenarioError(where, "samples", "samples without perturbations would all be the same trial.",
                            "add --perturb KEY=±10% (or drop --samples).")
    if spec.seed < 0 or spec.seed >= 2**63:
        raise ScenarioError(where, "seed", f"seed {spec.seed} is out of range.", "give a seed from 0 to 2**63 - 1.")
    n = _n_trials(spec)
    if n > MAX_TRIALS:
        raise ScenarioError(where, "set", f"the sweep has {n:.3g} trials, more than {MAX_TRIALS}.",
                            "sweep fewer values (or --zip the lists).")


def _n_trials(spec: SweepSpec) -> int:
    lengths = [len(v) for v in spec.sets.values()]
    combos = (lengths[0] if lengths else 1) if spec.zip else math.prod(lengths)
    return combos * (spec.samples or 1)


# -- expansion -----------------------------------------------------------------------------------

def combinations(spec: SweepSpec) -> list[dict[str, Any]]:
    keys = list(spec.sets)
    if not keys:
        return [{}]
    if spec.zip:
        return [dict(zip(keys, row)) for row in zip(*spec.sets.values())]
    return [dict(zip(keys, row)) for row in itertools.product(*spec.sets.values())]


def expand(spec: SweepSpec, *, check_fmus: bool = True) -> list[Trial]:
    """Every trial of the sweep, each checked by the scenario loader (and, with `check_fmus`,
    against its FMUs: parameter names, types and ranges) — a bad key or value raises one
    ScenarioError naming the key before anything runs.  Trials that come out identical (the same
    hash) are kept once."""
    base_doc = read_scenario_document(spec.base)
    hashes = _FileHashes()
    nominal = _Nominal(spec.base)
    trials: list[Trial] = []
    seen: set[str] = set()
    for ci, combo in enumerate(combinations(spec)):
        doc = copy.deepcopy(base_doc)
        for key, value in combo.items():
            set_key(doc, parse_key(key), value, _where(spec))
        samples = range(spec.samples) if spec.perturb else [None]
        for sample in samples:
            values = dict(combo)
            trial_doc = copy.deepcopy(doc) if sample is not None else doc
            if sample is not None:
                for key, p in spec.perturb.items():
                    path = parse_key(key)
                    drawn = p.draw(nominal.of(trial_doc, path), spec.seed, sample, spec.file or "--perturb")
                    set_key(trial_doc, path, drawn, _where(spec))
                    values[key] = drawn
            trial = make_trial(trial_doc, spec.base, values, sample, ci, hashes, check_fmus)
            if trial.hash not in seen:
                seen.add(trial.hash)
                trials.append(trial)
    return trials


def make_trial(doc: dict, base: Path, values: dict, sample: int | None = None, combination: int = 0,
               hashes: "_FileHashes | None" = None, check_fmus: bool = True) -> Trial:
    """Check one expanded document (its paths made absolute first) and hash it."""
    doc = absolute_paths(doc, base)
    try:
        sc = load_scenario_data(doc, base)
        if check_fmus:
            from hamr_cosim.cosim.system import build_system

            build_system(sc, plan_file=None)
    except ScenarioError as err:
        if values:
            what = ", ".join(f"{k} = {_short(v)}" for k, v in values.items())
            raise ScenarioError(err.file, err.key, f"{err.problem.rstrip('.')} (in the trial with {what}).", err.fix) from None
        raise
    _check_shadowed(values, sc, base)
    hashes = hashes or _FileHashes()
    files: dict[str, str] = {}
    hashed = copy.deepcopy(doc)
    for role, path in sc.fmu_paths.items():
        files[f"fmus.{role}.fmu"] = hashed["fmus"][role]["fmu"] = "sha256:" + hashes.of(path)
    if sc.plan_file is not None:
        files["plan.file"] = hashed["plan"]["file"] = "sha256:" + hashes.of(sc.plan_file)
    digest = hashlib.sha256(canonical_json(hashed).encode()).hexdigest()[:HASH_LENGTH]
    return Trial(digest, values, sample, combination, doc, sc, files)


def _check_shadowed(values: dict, sc: LoadedScenario, base: Path) -> None:
    """A swept FMU parameter that [surface], [gains] or [plan] also sets would never reach the FMU
    (those tables are applied after [fmus.<role>.parameters]): refused, naming the key to sweep."""
    spec = sc.spec
    owners = {}
    if spec.surface is not None:
        owners[(spec.surface.role, spec.surface.parameter)] = ("surface.mu", "[surface] mu")
    if spec.gains is not None:
        for name in spec.gains.as_parameters():
            owners[(spec.gains.role, name)] = (f"gains.{name}", f"[gains] {name}")
    if spec.plan.source != "none":
        owners[(spec.plan.role, spec.plan.parameter)] = ("plan", f"[plan] (source = {spec.plan.source!r})")
    for key in values:
        path = parse_key(key)
        if len(path) == 4 and path[0] == "fmus" and path[2] == "parameters" and (path[1], path[3]) in owners:
            instead, table = owners[(path[1], path[3])]
            raise ScenarioError(base, key, f"{table} sets this parameter too, after [fmus.{path[1]}.parameters], so the "
                                           "value given here would never reach the FMU.", f"sweep {instead} instead.")


def canonical_json(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def absolute_paths(doc: dict, base: Path) -> dict:
    """A copy of `doc` whose FMU and plan file paths are absolute (the first existing candidate of
    `resolve_path`); a path that names no file is left as it is, for the loader to report."""
    doc = copy.deepcopy(doc)
    for rs in (doc.get("fmus") or {}).values() if isinstance(doc.get("fmus"), dict) else ():
        if isinstance(rs, dict) and isinstance(rs.get("fmu"), str):
            rs["fmu"] = _absolute(rs["fmu"], base)
    plan = doc.get("plan")
    if isinstance(plan, dict) and isinstance(plan.get("file"), str):
        plan["file"] = _absolute(plan["file"], base)
    return doc


def _absolute(text: str, base: Path) -> str:
    if "\0" in text or not text:
        return text
    for candidate in resolve_path(text, base):
        if _is_file(candidate):
            return str(candidate)
    return text


def _where(spec: SweepSpec):
    return spec.file or "--set"


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _FileHashes:
    """sha256 of files, read once per (path, size, mtime)."""

    def __init__(self):
        self._cache: dict = {}

    def of(self, path: Path) -> str:
        st = os.stat(path)
        key = (str(path), st.st_size, st.st_mtime_ns)
        if key not in self._cache:
            h = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            self._cache[key] = h.hexdigest()
        return self._cache[key]


class _Nominal:
    """The value a perturbation varies: the scenario's, or for an FMU parameter the scenario does
    not set, the FMU's start value (a vector parameter `name` as the list of `name[1..n]`)."""

    def __init__(self, base: Path):
        self.base = base
        self._md: dict = {}

    def of(self, doc: dict, path: tuple) -> Any:
        try:
            return get_key(doc, path)
        except Missing:
            pass
        key = key_text(path)
        if len(path) == 4 and path[0] == "fmus" and path[2] == "parameters":
            role, name = path[1], path[3]
            fmu = ((doc.get("fmus") or {}).get(role) or {}).get("fmu")
            if isinstance(fmu, str):
                start = self._start(_absolute(fmu, self.base), name)
                if start is not None:
                    return start
            raise ScenarioError(self.base, key, f"neither the scenario nor the FMU of role '{role}' ({fmu}) gives "
                                                f"'{name}' a numeric start value to perturb.",
                                "set its nominal value in the scenario (or --set it), or correct the name.")
        raise ScenarioError(self.base, key, "the scenario has no value here to perturb.",
                            "set the nominal value in the scenario (or --set it), or correct the key.")

    def _start(self, fmu: str, name: str):
        if not _is_file(Path(fmu)):
            return None
        if fmu not in self._md:
            from fmpy import read_model_description

            try:
                md = read_model_description(fmu, validate=False)
            except Exception:  # noqa: BLE001 - not an FMU: the loader says so
                return None
            self._md[fmu] = {v.name: v for v in md.modelVariables}
        variables = self._md[fmu]

        def number(v):
            if v.type not in ("Real", "Float64", "Float32", "Integer", "Int32", "Int64") or v.start is None:
                return None
            try:
                x = float(v.start)
            except ValueError:
                return None
            return int(x) if v.type.startswith("Int") and x.is_integer() else x

        if name in variables:
            return number(variables[name])
        elements, i = [], 1
        while f"{name}[{i}]" in variables:
            elements.append(number(variables[f"{name}[{i}]"]))
            i += 1
        if elements and all(e is not None for e in elements):
            return elements
        return None


# -- `run --set`: one trial from one value per key ------------------------------------------------

def scenario_with(base: str | Path, assignments: Iterable[str]) -> Trial:
    """The base scenario with `--set KEY=VALUE` overrides (one value each): the same expansion as a
    sweep's, checked the same way."""
    sets: dict[str, list] = {}
    for text in assignments:
        key, values = parse_assignment(text, "--set")
        if len(values) != 1:
            raise ScenarioError("--set", key, f"{len(values)} values: `run` runs one trial.",
                                f"give one value ({key}={values[0]!r}), or use `hamr-cosim sweep` for several.")
        sets[key] = values
    spec = SweepSpec(base=Path(base), sets=sets)
    return expand(spec)[0]


def write_scenario_with(base: str | Path, assignments: Iterable[str], out_dir: str | Path | None = None) -> Path:
    """`hamr-cosim run BASE --set ...`: write the overridden scenario as `scenario.toml` into the
    run folder (default runs/<name>) and return its path, to run from there."""
    from hamr_cosim.atomic import write_atomic

    trial = scenario_with(base, assignments)
    out = Path(out_dir) if out_dir is not None else Path("runs") / trial.scenario.spec.name
    return write_atomic(out / SCENARIO_FILE, trial.toml())


__all__ = ["SCENARIO_FILE", "SweepSpec", "Trial", "absolute_paths", "canonical_json", "combinations", "expand",
           "make_trial", "parse_values", "read_sweep_file", "scenario_with", "sweep_spec", "write_scenario_with"]
