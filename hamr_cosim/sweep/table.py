"""The sweep table, `SWEEP/sweep.parquet`: one row per finished trial.

Columns, in this order (the schema `hamr-cosim report` reads):

    trial       string  the trial's hash (its run folder's name)
    run_dir     string  the trial's run folder, absolute
    status      string  metrics.json's status: "ok" or "failed" (a trial that could not finish
                        because its Dask worker died is "failed" too, with the reason)
    message     string  the failure message, "" for ok
    <key>       ...     one column per swept or perturbed key, named by its dotted path
                        (`gains.Kp_swing`), holding the trial's value (a vector: a list)
    metric.<name> ...   every scalar (bool, int, float) entry of metrics.json's "metrics";
                        null where a trial lacks it (or it was NaN)

The schema's metadata `hamr_cosim.perturbed` lists (JSON) the keys that are perturbation draws.

It is rewritten whole and atomically (a temporary file, then os.replace) each time a trial finishes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from hamr_cosim.atomic import replacing, write_atomic

FIXED_COLUMNS = ("trial", "run_dir", "status", "message")
METRIC_PREFIX = "metric."
TABLE_FILE = "sweep.parquet"
SWEEP_FILE = "sweep.json"
PERTURBED_METADATA = "hamr_cosim.perturbed"  # schema metadata: the perturbed keys, a JSON list


def failure_message(doc: dict) -> str:
    """The one-line reason a trial did not finish ok, "" if it did."""
    if doc.get("status") == "ok":
        return ""
    f = doc.get("failure") or {}
    message = str(f.get("message") or doc.get("status") or "no metrics.json")
    when = f" at t = {f['time']:.6g} s" if isinstance(f.get("time"), (int, float)) else ""
    if f.get("fmu"):
        return f"FMU '{f['fmu']}' ({f.get('fmu_file')}) failed{when}: {message}"
    return message


def trial_row(trial_hash: str, run_dir: Path, values: dict, doc: dict) -> dict:
    metrics = doc.get("metrics") if isinstance(doc.get("metrics"), dict) else {}
    row = {"trial": trial_hash, "run_dir": str(run_dir), "status": str(doc.get("status")), "message": failure_message(doc)}
    row.update(values)
    for name, value in metrics.items():
        if value is None or isinstance(value, (bool, int, float)):
            row[METRIC_PREFIX + name] = value
    return row


def _key_type(values: list) -> pa.DataType | None:
    """The column type of a swept key, from all the sweep's values (so it does not change as rows
    come in); None: mixed kinds, written as JSON text."""
    try:
        return pa.array(values).type
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
        return None


def _metric_array(values: list) -> pa.Array:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    return pa.array([None if v is None else float(v) for v in values], type=pa.float64())


class SweepTable:
    """The table of a sweep whose trials (and their key values) are known in advance."""

    def __init__(self, path: Path, keys: list[str], all_values: dict[str, list], perturbed: list[str] = ()):
        self.path = Path(path)
        self.keys = keys
        self.perturbed = [k for k in perturbed if k in keys]  # told to the report in the schema's metadata
        self.types = {k: _key_type(all_values.get(k, [])) for k in keys}
        self.rows: dict[str, dict] = {}  # trial hash -> row, in the sweep's trial order when written
        self.order: list[str] = []

    def add(self, row: dict) -> None:
        if row["trial"] not in self.rows:
            self.order.append(row["trial"])
        self.rows[row["trial"]] = row

    def table(self, order: list[str] | None = None) -> pa.Table:
        hashes = [h for h in (order or self.order) if h in self.rows]
        rows = [self.rows[h] for h in hashes]
        columns: dict[str, pa.Array] = {}
        for name in FIXED_COLUMNS:
            columns[name] = pa.array([str(r.get(name, "")) for r in rows], type=pa.string())
        for key in self.keys:
            values = [r.get(key) for r in rows]
            typ = self.types[key]
            if typ is None or pa.types.is_null(typ):
                columns[key] = pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values],
                                        type=pa.string())
            else:
                columns[key] = pa.array(values, type=typ)
        metric_names: list[str] = []
        for r in rows:
            metric_names.extend(k for k in r if k.startswith(METRIC_PREFIX) and k not in metric_names)
        for name in metric_names:
            columns[name] = _metric_array([r.get(name) for r in rows])
        return pa.table(columns).replace_schema_metadata({PERTURBED_METADATA: json.dumps(self.perturbed)})

    def write(self, order: list[str] | None = None) -> Path:
        table = self.table(order)
        with replacing(self.path) as tmp:
            pq.write_table(table, tmp)
        return self.path


def read_table(path: str | Path) -> pa.Table:
    """SWEEP/sweep.parquet (or the sweep folder) as a pyarrow Table."""
    path = Path(path)
    return pq.read_table(path / TABLE_FILE if path.is_dir() else path)


def write_sweep_json(path: Path, doc: dict) -> None:
    write_atomic(path, json.dumps(_jsonable(doc), indent=1))


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, float) and v != v:
        return None
    return v
