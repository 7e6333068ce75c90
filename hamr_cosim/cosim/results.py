"""The tabular results file: CSV, one row per master step, `time` then one column per recorded
signal (`role.variable`, in the unit the FMU declares), written incrementally.

The master hands the rows over in blocks (`extend`, then `flush` to the OS: every `flush_s`
simulated seconds and at least twice a wall-clock second, so a killed process loses at most
that much); `append` buffers single rows (`buffer_rows` of them) for writers of their own. A sidecar `<results>.columns.json` gives each column's
unit and SI factor. `read_results` tolerates a last line cut short by a kill.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

# Arrow swaps in its own SIGINT handler for the length of each CSV read and write, and a Ctrl-C
# that lands in that window is taken by Arrow and never reaches Python: the run went on as if
# nothing had been pressed (seen on ~half the interrupts under load, as the results are written
# every simulated second).  Our reads and writes are short; Ctrl-C belongs to the master.
pa.enable_signal_handlers(False)


class ResultsWriter:
    def __init__(self, path: Path, columns: list[str], units: dict[str, dict], buffer_rows: int | None = None):
        self.path = Path(path)
        self.columns = ["time", *columns]
        self._schema = pa.schema([(c, pa.float64()) for c in self.columns])
        self._rows = np.empty((max(buffer_rows or 1, 1), len(self.columns)))
        self._n = 0
        self.rows_written = 0
        self.last_time: float | None = None
        meta = {"time": {"unit": "s", "si_factor": 1.0}, **units}
        self.path.with_suffix(".columns.json").write_text(json.dumps(meta, indent=1))
        self._sink = pa.OSFile(str(self.path), "wb")
        header = io.StringIO()
        csv.writer(header, lineterminator="\n").writerow(self.columns)
        self._sink.write(header.getvalue().encode())
        self._writer = pacsv.CSVWriter(self._sink, self._schema, write_options=pacsv.WriteOptions(include_header=False))
        self._sink.flush()

    def append(self, t: float, values: np.ndarray) -> None:
        if self._n == len(self._rows):
            self.flush()
        self._rows[self._n, 0] = t
        self._rows[self._n, 1:] = values
        self._n += 1
        self.last_time = t

    def extend(self, times: np.ndarray, rows: np.ndarray) -> None:
        """A block of rows (times[n], rows[n, columns]), written now (after the buffered ones)."""
        self._write_buffered()
        if len(times):
            self._write(np.column_stack([times, rows]))
            self.last_time = float(times[-1])

    def _write(self, block: np.ndarray) -> None:
        self._writer.write_table(pa.Table.from_arrays([pa.array(block[:, j]) for j in range(block.shape[1])], schema=self._schema))
        self.rows_written += len(block)

    def _write_buffered(self) -> None:
        if self._n:
            n, self._n = self._n, 0
            self._write(self._rows[:n])

    def flush(self) -> None:
        self._write_buffered()
        self._sink.flush()

    def close(self) -> None:
        self.flush()
        self._writer.close()
        self._sink.close()


@dataclass
class Results:
    time: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, dict]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def vector(self, name: str) -> np.ndarray | None:
        """`role.var` as (n_rows, n) from its columns `role.var[1..n]` (or the scalar as (n_rows, 1))."""
        if name in self.columns:
            return self.columns[name][:, None]
        parts, i = [], 1
        while f"{name}[{i}]" in self.columns:
            parts.append(self.columns[f"{name}[{i}]"])
            i += 1
        return np.column_stack(parts) if parts else None

    def si_factor(self, name: str) -> float:
        key = name if name in self.units else f"{name}[1]"
        return float(self.units.get(key, {}).get("si_factor", 1.0))


def read_results(path: str | Path) -> Results:
    path = Path(path)
    data = path.read_bytes()
    cut = data.rfind(b"\n")
    data = data[: cut + 1] if cut >= 0 else b""  # a kill may leave half a line
    header_end = data.find(b"\n")
    if header_end < 0:
        raise ValueError(f"{path}: no header line")
    names = next(csv.reader([data[:header_end].decode()]))
    table = pacsv.read_csv(pa.BufferReader(data), read_options=pacsv.ReadOptions(column_names=names, skip_rows=1),
                           convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names}))
    cols = {n: table.column(n).to_numpy() for n in names}
    units_file = path.with_suffix(".columns.json")
    units = json.loads(units_file.read_text()) if units_file.exists() else {}
    return Results(cols.pop("time"), cols, units)
