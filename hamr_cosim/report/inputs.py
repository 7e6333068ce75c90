"""What a report reads: run folders (metrics.json, results.parquet, the scenario metrics.json names)
and sweep tables (Parquet, one row per trial).

A run folder is read from its metrics.json; the scenario is the document stored beside it by
`hamr_cosim.paper_trials` (`trial_key.json`, the document as it was run) or else the file
metrics.json names (its `extends` resolved, checked against the schema only: the FMUs need not
exist where the report is written).  The results are read only for the figures that draw signals.

A sweep table (`sweep.parquet`, or a folder holding one) has the columns `trial`, `run_dir`,
`status`, `message`, one column per swept key named by its dotted path (`gains.Kp_swing`) and
`metric.<name>` per scalar metric.  Perturbed keys — the robustness samples, rows sharing the
other keys — are those named in the call, in the table's schema metadata
(`hamr_cosim.perturbed`: a JSON list), those named `perturb.*` or `*seed*`, and (with two or more
swept keys) a numeric key whose every row has its own value while the other keys repeat.

Anything unreadable is a `ReportError` naming the path.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

# the sweep table's names are the sweep's (hamr_cosim/sweep/table.py), not repeated here
from hamr_cosim.sweep.table import FIXED_COLUMNS as SWEEP_COLUMNS  # noqa: E402
from hamr_cosim.sweep.table import METRIC_PREFIX  # noqa: E402
from hamr_cosim.sweep.table import TABLE_FILE as SWEEP_FILE  # noqa: E402
from hamr_cosim.sweep.table import PERTURBED_METADATA as _PERTURBED  # noqa: E402

PERTURBED_METADATA = _PERTURBED.encode()
# the paper's surfaces by their static friction coefficient (parameter sheet §7)
SURFACES = {"teflon": 0.29, "cardstock": 0.51, "sandpaper": 1.02}
SURFACE_ORDER = ("teflon", "cardstock", "sandpaper")


class ReportError(Exception):
    """An input the report cannot read: the path and what is wrong with it."""

    def __init__(self, path: Path | str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = Path(path)


def surface_name(mu: float | None) -> str | None:
    if mu is None:
        return None
    for name, value in SURFACES.items():
        if abs(mu - value) <= 0.02:
            return name
    return f"mu {mu:g}"


@dataclass
class Run:
    """One run folder."""

    path: Path
    doc: dict  # metrics.json
    scenario_file: Path
    document: dict  # the scenario document (extends resolved)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def status(self) -> str:
        return str(self.doc.get("status"))

    @property
    def metrics(self) -> dict:
        m = self.doc.get("metrics")
        return m if isinstance(m, dict) else {}

    def metric(self, key: str) -> float:
        v = self.metrics.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")

    @cached_property
    def spec(self):
        from pydantic import ValidationError

        from hamr_cosim.scenario.schema import Scenario

        try:
            return Scenario.model_validate(self.document)
        except ValidationError as err:
            first = err.errors()[0]
            raise ReportError(self.scenario_file, f"the scenario of run {self.path} does not validate "
                                                  f"({'.'.join(map(str, first['loc']))}: {first['msg']})") from None

    @property
    def frequency_hz(self) -> float | None:
        return self.spec.plan.frequency_hz

    @property
    def mu(self) -> float | None:
        return self.spec.surface.mu if self.spec.surface is not None else None

    @property
    def surface(self) -> str | None:
        return surface_name(self.mu)

    @property
    def kind(self) -> str:
        """gait (a planned gait tracked in closed loop), jump, heuristic (the heuristic trot at its
        full amplitude), heuristic_scaled (amplitudes given: the equal-power baseline), file (a
        plan file played), none."""
        plan = self.spec.plan
        if plan.source == "planned":
            return "jump" if (self.document.get("plan") or {}).get("behaviour") == "jump" else "gait"
        if plan.source == "heuristic":
            return "heuristic_scaled" if any("amplitude" in k for k in plan.options) else "heuristic"
        return plan.source

    @property
    def condition(self) -> tuple[float, str] | None:
        f, s = self.frequency_hz, self.surface
        return (float(f), s) if f and s else None

    @cached_property
    def plan(self):
        """The plan the run played, if the planner made it (plan.plan.json in the run folder)."""
        from hamr_cosim.planner.plan import Plan

        path = self.path / "plan.plan.json"
        if not path.is_file():
            return None
        try:
            return Plan.read(path)
        except (OSError, ValueError, TypeError) as err:
            raise ReportError(path, f"the run's plan cannot be read ({err})") from None

    @property
    def results_file(self) -> Path:
        return self.path / self.spec.output.results

    @cached_property
    def results(self):
        """The results the figures draw (None if the run folder has no results file): the legs
        planned, true and estimated, the motion capture's legs and the body height."""
        from hamr_cosim.cosim.results import read_results, read_units

        if not self.results_file.is_file():
            return None
        cfg = self.spec.metrics
        try:
            mocap = [c.split("[", 1)[0] for c in read_units(self.results_file) if re.search(r"mocap_leg_[xz](\[|$)", c)]
            columns = [cfg.leg_planned_x, cfg.leg_planned_z, cfg.leg_true_x, cfg.leg_true_z, cfg.leg_est_x,
                       cfg.leg_est_z, cfg.body_z, *mocap]
            return read_results(self.results_file, columns=columns)
        except Exception as err:  # noqa: BLE001 - pyarrow's and csv's errors: the file is the user's
            raise ReportError(self.results_file, f"the results cannot be read ({type(err).__name__}: {err})") from None

    def signal_mm(self, name: str) -> np.ndarray | None:
        """A recorded signal (n, k) in mm (or the unit's SI factor / 1e-3), None if not recorded."""
        return self.signal(name, 1e-3)

    def signal(self, name: str, si_to: float = 1.0) -> np.ndarray | None:
        res = self.results
        if res is None:
            return None
        v = res.vector(name)
        return None if v is None else v * (res.si_factor(name) / si_to)

    def mocap_signal_mm(self, axis: str) -> tuple[str, np.ndarray] | tuple[None, None]:
        """The motion capture's leg position output (its recorded name and values): the recorded
        vector whose name ends in mocap_leg_<axis> (ours: mocap.mocap_leg_x / _z)."""
        res = self.results
        if res is None:
            return None, None
        bases = sorted({re.sub(r"\[\d+\]$", "", c) for c in res.columns})
        for base in bases:
            if base.split(".", 1)[-1].endswith(f"mocap_leg_{axis}"):
                return base, self.signal_mm(base)
        return None, None


@dataclass
class Sweep:
    """One sweep table."""

    path: Path
    columns: dict[str, list]  # column -> values (numbers as floats, NaN for nulls)
    swept: list[str]
    metrics: list[str]  # without the metric. prefix
    perturbed: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.parent.name if self.path.name == SWEEP_FILE else self.path.stem

    @property
    def n_rows(self) -> int:
        return len(self.columns["trial"])

    @property
    def design(self) -> list[str]:
        """The swept keys that are not perturbations."""
        return [k for k in self.swept if k not in self.perturbed]

    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.columns["status"]], bool)

    def metric(self, name: str) -> np.ndarray:
        return np.asarray(self.columns[METRIC_PREFIX + name], float)

    def groups(self) -> dict[tuple, list[int]]:
        """Row indices per combination of the design keys (the perturbed samples of one design)."""
        out: dict[tuple, list[int]] = {}
        for i in range(self.n_rows):
            out.setdefault(tuple(self.columns[k][i] for k in self.design), []).append(i)
        return out

    @property
    def has_samples(self) -> bool:
        """Perturbed samples (or repeats): some design point has more than one row."""
        return any(len(rows) > 1 for rows in self.groups().values())


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _clean(values: list) -> list:
    numeric = all(v is None or _is_number(v) for v in values) and any(v is not None for v in values)
    if numeric and all(isinstance(v, int) for v in values):
        return list(values)  # integers (trial numbers, knots) stay integers
    if numeric:
        return [float("nan") if v is None else float(v) for v in values]
    return [v if v is None or isinstance(v, (str, bool)) else str(v) for v in values]


def read_sweep(path: Path | str, perturbed: list[str] | None = None) -> Sweep:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException, ValueError) as err:
        raise ReportError(path, f"not a readable Parquet table ({str(err).strip().splitlines()[0] if str(err) else type(err).__name__})") from None
    names = list(table.column_names)
    missing = [c for c in SWEEP_COLUMNS if c not in names]
    if missing:
        raise ReportError(path, f"not a sweep table: no column {', '.join(missing)} (a sweep table has "
                                f"{', '.join(SWEEP_COLUMNS)}, one column per swept key and metric.<name> per metric)")
    columns = {n: _clean(table.column(n).to_pylist()) for n in names}
    columns["status"] = [str(s) for s in columns["status"]]
    metrics = [n[len(METRIC_PREFIX):] for n in names if n.startswith(METRIC_PREFIX)
               and all(_is_number(v) for v in columns[n])]
    swept = [n for n in names if n not in SWEEP_COLUMNS and not n.startswith(METRIC_PREFIX)]
    sweep = Sweep(path, columns, swept, metrics)
    marked = set(perturbed or [])
    meta = table.schema.metadata or {}
    if PERTURBED_METADATA in meta:
        try:
            marked |= set(json.loads(meta[PERTURBED_METADATA]))
        except (ValueError, TypeError):
            raise ReportError(path, f"schema metadata {PERTURBED_METADATA.decode()} is not a JSON list of keys") from None
    for key in swept:
        parts = key.lower().split(".")
        if parts[0] == "perturb" or any("seed" in p for p in parts):
            marked.add(key)
    n = sweep.n_rows
    if len(swept) >= 2 and n >= 4:
        for key in swept:
            values = columns[key]
            others = [k for k in swept if k != key and k not in marked]
            if key in marked or not others or not all(_is_number(v) for v in values):
                continue
            distinct = len({v for v in values if not (isinstance(v, float) and math.isnan(v))})
            repeated = len({tuple(columns[k][i] for k in others) for i in range(n)}) < n
            if distinct == n and repeated:
                marked.add(key)
    sweep.perturbed = [k for k in swept if k in marked]
    return sweep


def read_run(path: Path | str) -> Run:
    path = Path(path)
    if path.is_file() and path.name == "metrics.json":
        path = path.parent
    metrics_file = path / "metrics.json"
    if not metrics_file.is_file():
        raise ReportError(path, "not a run folder: it has no metrics.json (give the folder `hamr-cosim run` wrote, "
                                f"or a sweep's {SWEEP_FILE})")
    try:
        doc = json.loads(metrics_file.read_text())
    except (OSError, ValueError) as err:
        raise ReportError(metrics_file, f"cannot be read as JSON ({err})") from None
    if not isinstance(doc, dict) or "status" not in doc:
        raise ReportError(metrics_file, "is not a run's metrics.json (no \"status\")")
    document = None
    stored = path / "trial_key.json"
    if stored.is_file():
        try:
            document = json.loads(stored.read_text()).get("scenario_document")
        except (OSError, ValueError, AttributeError):
            document = None
    file = Path(str(doc.get("file", "")))
    if document is None:
        if not doc.get("file"):
            raise ReportError(metrics_file, "names no scenario file (\"file\")")
        from hamr_cosim.scenario import ScenarioError
        from hamr_cosim.scenario.loader import read_scenario_document

        if not file.is_file():
            raise ReportError(path, f"the scenario its metrics.json names ({file}) does not exist")
        try:
            document = read_scenario_document(file)
        except ScenarioError as err:
            raise ReportError(path, f"its scenario cannot be read: {err}") from None
    run = Run(path, doc, file, document)
    run.spec  # noqa: B018 - validate now: a bad scenario is an input error, before any figure
    return run


def read_input(path: Path | str, perturbed: list[str] | None = None) -> Run | Sweep:
    """A run folder (or its metrics.json), a sweep folder (holding sweep.parquet) or a .parquet file."""
    path = Path(path)
    if not path.exists():
        raise ReportError(path, "does not exist")
    if path.is_file() and path.suffix == ".parquet":
        return read_sweep(path, perturbed)
    if path.is_dir() and not (path / "metrics.json").is_file() and (path / SWEEP_FILE).is_file():
        return read_sweep(path / SWEEP_FILE, perturbed)
    if path.is_file() and path.name != "metrics.json":
        raise ReportError(path, "is neither a run folder, its metrics.json, nor a sweep table (.parquet)")
    return read_run(path)
