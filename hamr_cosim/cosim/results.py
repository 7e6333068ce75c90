"""The results file: Parquet, one row per master step, `time` then one column per recorded signal
(`role.variable`, in the unit the FMU declares), written incrementally; every reader goes through
`read_results` (or `iter_results`, block by block, for readers that must not hold a whole trial).

**Units** are in the file's schema metadata: key `units`, JSON `{column: {"unit", "si_factor"}}`
(`read_units`).

**Precision.** `time` is stored exactly.  The signals are float64 rounded to nearest at
`mantissa_bits` bits of mantissa (`[output] mantissa_bits`, default 36: a relative error
≤ 2^-37 ≈ 7e-12, 11 significant digits; 52 keeps every bit).  The low mantissa bits of a simulated
signal are noise to the compressor: measured on the 150-cycle heuristic trot (37 501 rows, 116
columns; CSV 81.9 MB), byte-stream-split + zstd gives 19.9 MB (×4.1) at 52 bits, 13.0 MB (×6.3) at
36 bits, 8.9 MB at 23 (a float32's precision).  The trial's metrics are computed by the master from
the rows at full precision (`cosim/trial_metrics.py`), not from the file.

**Written incrementally, readable after a kill.**  A Parquet file is readable only once its footer
is written, and it compresses well only in large row groups (the 15-cycle trot at 52 bits, against
its CSV: ×2.5 in row groups of 250 rows, one `flush_s`, ×3.6 in one of 3751; a footer after every
small row group would also grow with their number, to be rewritten at every flush).  The two needs are met by two files while the trial
runs, in the folder `<results>.parts/`:

- `tail-NNNNNN.arrows`: an Arrow IPC stream (schema with the units, then one record batch per
  block the master flushes); an append is a write(2), so a kill keeps every block up to the last
  one, and a block cut short by the kill is dropped by the reader;
- `part-NNNNNN.parquet`: every SEGMENT_ROWS rows (6.6 s of a 2.5 kHz trial) the tail becomes a
  closed Parquet file of one row group (written as `.tmp`, then renamed), and a new tail starts
  with the next number (the old tail is deleted after the rename, so a kill between the two leaves
  a tail that the reader skips by its number).

The same row groups go, as each part closes, into `<results>.tmp` by one open ParquetWriter, which
`close` completes (the last tail straight into it, with no part of its own: the tail stays
readable until the rename) and renames to `<results>`, then removes the parts folder: a finished
trial is one file.  A killed one leaves the parts folder (and an unreadable `.tmp`); `read_results` of
`<results>` reads the parts and the tail's complete blocks, and `recover` (run by the next
`run`/`validate` of the folder) merges them into `<results>`.  Memory stays flat in the trial's
length: a block, and a segment at rotation (read back from the tail through a memory map).

`export_csv` writes the CSV of a results file (`hamr-cosim export-csv RUN`, or `[output] csv = true`).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

# Arrow swaps in its own SIGINT handler for the length of each CSV read and write, and a Ctrl-C
# that lands in that window is taken by Arrow and never reaches Python: the run went on as if
# nothing had been pressed (seen on ~half the interrupts under load, as the results are written
# every simulated second).  Our reads and writes are short; Ctrl-C belongs to the master.
pa.enable_signal_handlers(False)

SEGMENT_ROWS = 16_384
DEFAULT_MANTISSA_BITS = 36
PARQUET_OPTIONS = {"compression": "zstd", "compression_level": 3, "use_dictionary": False,
                   "column_encoding": "BYTE_STREAM_SPLIT", "write_statistics": ["time"]}
UNITS_KEY = b"units"
TIME_UNIT = {"unit": "s", "si_factor": 1.0}


def parts_folder(path: Path) -> Path:
    """Where a results file's parts are while it is written (and after a kill)."""
    return path.with_name(path.name + ".parts")


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """float64 values rounded to nearest (ties away from zero) at `bits` bits of mantissa; inf and
    NaN unchanged."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    if bits >= 52:
        return values
    drop = 52 - bits
    u = values.view(np.uint64)
    rounded = ((u + np.uint64(1 << (drop - 1))) & ~np.uint64((1 << drop) - 1)).view(np.float64)
    return np.where(np.isfinite(rounded), rounded, values)  # NaN, inf, and a finite value rounded past the largest


class ResultsWriter:
    """Rows in blocks (`extend`) or one at a time (`append`, buffered `buffer_rows` at a time);
    `flush` hands what is buffered to the OS; `close` completes the file."""

    def __init__(self, path: Path, columns: list[str], units: dict[str, dict], buffer_rows: int | None = None,
                 mantissa_bits: int = DEFAULT_MANTISSA_BITS, segment_rows: int = SEGMENT_ROWS,
                 exact: set[str] = frozenset()):
        self.path = Path(path)
        self.columns = ["time", *columns]
        self.mantissa_bits, self.segment_rows = mantissa_bits, segment_rows
        # columns kept to every bit whatever mantissa_bits says: integer, Boolean and enumeration
        # signals (a float64 holds them exactly; rounding would change an integer above 2^36)
        self._bits = [52 if c in exact else mantissa_bits for c in columns]
        meta = {"time": TIME_UNIT, **{c: units.get(c, {"unit": "", "si_factor": 1.0}) for c in columns}}
        self.schema = pa.schema([(c, pa.float64()) for c in self.columns], metadata={UNITS_KEY: json.dumps(meta)})
        self._rows = np.empty((max(buffer_rows or 1, 1), len(self.columns)))
        self._n = 0
        self.rows_written = 0
        self.last_time: float | None = None
        self.parts = parts_folder(self.path)
        self.path.unlink(missing_ok=True)
        shutil.rmtree(self.parts, ignore_errors=True)
        self.parts.mkdir(parents=True)
        self._final_tmp = self.path.with_name(self.path.name + ".tmp")
        self._final = pq.ParquetWriter(str(self._final_tmp), self.schema, **PARQUET_OPTIONS)
        self._segment = 0
        self._tail_rows = 0
        self._closed = False
        self._open_tail()

    def _tail_path(self, segment: int) -> Path:
        return self.parts / f"tail-{segment:06d}.arrows"

    def _open_tail(self) -> None:
        self._tail_sink = pa.OSFile(str(self._tail_path(self._segment)), "wb")
        self._tail = pa.ipc.new_stream(self._tail_sink, self.schema)
        self._tail_sink.flush()

    def append(self, t: float, values: np.ndarray) -> None:
        if self._n == len(self._rows):
            self.flush()
        self._rows[self._n, 0] = t
        self._rows[self._n, 1:] = values
        self._n += 1

    def extend(self, times: np.ndarray, rows: np.ndarray) -> None:
        """A block of rows (times[n], rows[n, columns]), written now (after the buffered ones)."""
        self._write_buffered()
        if len(times):
            self._write(np.asarray(times, dtype=np.float64), np.asarray(rows, dtype=np.float64).reshape(len(times), -1))

    def _write(self, times: np.ndarray, rows: np.ndarray) -> None:
        arrays = [pa.array(times)] + [pa.array(round_mantissa(rows[:, j], self._bits[j])) for j in range(rows.shape[1])]
        self._tail.write_batch(pa.RecordBatch.from_arrays(arrays, schema=self.schema))
        self._tail_sink.flush()
        self.rows_written += len(times)
        self._tail_rows += len(times)
        self.last_time = float(times[-1])
        if self._tail_rows >= self.segment_rows:
            self._rotate()

    def _write_buffered(self) -> None:
        if self._n:
            n, self._n = self._n, 0
            self._write(self._rows[:n, 0].copy(), self._rows[:n, 1:])

    def _rotate(self, last: bool = False) -> None:
        """The tail becomes a row group of the final file and, unless it is the `last`, a closed
        part, and a new tail starts.  The last one needs no part: the tail stays, complete and
        readable, until the final file has replaced it (`close`)."""
        self._tail.close()
        self._tail_sink.close()
        tail = self._tail_path(self._segment)
        with pa.memory_map(str(tail)) as source:
            table = pa.ipc.open_stream(source).read_all()
            if not last:
                part = self.parts / f"part-{self._segment:06d}.parquet"
                tmp = part.with_name(part.name + ".tmp")
                pq.write_table(table, str(tmp), row_group_size=max(len(table), 1), **PARQUET_OPTIONS)
                os.replace(tmp, part)
            self._final.write_table(table, row_group_size=max(len(table), 1))
            del table
        if last:
            return
        self._segment += 1
        self._tail_rows = 0
        self._open_tail()
        tail.unlink()

    def flush(self) -> None:
        self._write_buffered()
        self._tail_sink.flush()

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        self._closed = True
        if self._tail_rows or self.rows_written == 0:
            self._rotate(last=True)  # closes the tail
        else:
            self._tail.close()
            self._tail_sink.close()
        self._final.close()
        # until this rename the parts folder holds every row (closed parts and a complete tail):
        # a kill before it leaves them to read_results and recover, after it the finished file
        os.replace(self._final_tmp, self.path)
        shutil.rmtree(self.parts, ignore_errors=True)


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


def _units_of(schema: pa.Schema) -> dict:
    meta = schema.metadata or {}
    return json.loads(meta[UNITS_KEY]) if UNITS_KEY in meta else {}


def _tail_batches(path: Path) -> Iterator[pa.RecordBatch]:
    """The complete record batches of an Arrow IPC stream a kill may have cut short."""
    try:
        with pa.memory_map(str(path)) as source:
            reader = pa.ipc.open_stream(source)
            while True:
                try:
                    yield reader.read_next_batch()
                except StopIteration:
                    return
    except (pa.ArrowInvalid, OSError):  # cut inside the schema or a batch: what came before is kept
        return


def _sources(path: Path) -> list[tuple[str, Path]]:
    """What holds the rows: the finished file, or the parts and the tail of one being written (or killed)."""
    if path.is_file() and path.suffix != ".csv":
        return [("parquet", path)]
    parts = parts_folder(path)
    if parts.is_dir():
        found = sorted(parts.glob("part-*.parquet"))
        last = int(found[-1].name[5:11]) if found else -1
        tails = [p for p in sorted(parts.glob("tail-*.arrows")) if int(p.name[5:11]) > last]
        if found or tails:
            return [("parquet", p) for p in found] + [("tail", p) for p in tails[:1]]
    if path.is_file():
        return [("csv", path)]
    raise FileNotFoundError(f"{path}: no results file (nor its parts)")


def read_units(path: str | Path) -> dict:
    """column -> {"unit", "si_factor"} of a results file (or of one being written)."""
    path = Path(path)
    kind, first = _sources(path)[0]
    if kind == "parquet":
        return _units_of(pq.read_schema(str(first)))
    if kind == "tail":
        with pa.memory_map(str(first)) as source:
            return _units_of(pa.ipc.open_stream(source).schema)
    sidecar = path.with_suffix(".columns.json")  # a CSV written before the results were Parquet
    return json.loads(sidecar.read_text()) if sidecar.exists() else {}


def iter_results(path: str | Path, columns: list[str] | None = None) -> Iterator[Results]:
    """The results in blocks (a row group, or a tail's batches), each a `Results` of its rows;
    `columns` (names or `role.var` vector bases) selects columns, `time` always included."""
    path = Path(path)
    units = read_units(path)
    for kind, source in _sources(path):
        if kind == "csv":
            yield _select(_read_csv(source), columns, units)
        elif kind == "tail":
            batches = list(_tail_batches(source))
            if batches:
                yield _select(pa.Table.from_batches(batches), columns, units)
        else:
            pf = pq.ParquetFile(str(source))
            names = None if columns is None else _wanted(pf.schema_arrow.names, columns)
            for i in range(pf.num_row_groups):
                yield _select(pf.read_row_group(i, columns=names), None, units)


def _wanted(names: list[str], columns: list[str]) -> list[str]:
    want = set(columns) | {"time"}
    return [n for n in names if n in want or n.split("[", 1)[0] in want]


def _select(table: pa.Table, columns: list[str] | None, units: dict) -> Results:
    names = table.column_names if columns is None else _wanted(table.column_names, columns)
    cols = {n: table.column(n).to_numpy() for n in names}
    return Results(cols.pop("time"), cols, units)


def read_results(path: str | Path, columns: list[str] | None = None) -> Results:
    """A whole results file (finished, being written, or left by a kill) as arrays; `columns`
    selects (see `iter_results`)."""
    blocks = list(iter_results(path, columns))
    units = read_units(path)
    if not blocks:
        names = _wanted(list(units) or ["time"], columns) if columns is not None else list(units) or ["time"]
        return Results(np.zeros(0), {n: np.zeros(0) for n in names if n != "time"}, units)
    if len(blocks) == 1:
        return blocks[0]
    return Results(np.concatenate([b.time for b in blocks]),
                   {n: np.concatenate([b.columns[n] for b in blocks]) for n in blocks[0].columns}, units)


def recover(path: str | Path) -> bool:
    """Merge the parts a killed writer left into one results file (True if there were any)."""
    path = Path(path)
    parts = parts_folder(path)
    if not parts.is_dir() or path.is_file():
        return False
    try:
        units = read_units(path)
    except (FileNotFoundError, pa.ArrowInvalid, OSError):
        shutil.rmtree(parts, ignore_errors=True)
        return False
    columns = [n for n in units if n != "time"]
    target = path.with_name(path.name + ".recovered")
    writer = ResultsWriter(target, columns, units, mantissa_bits=52)  # rounded already
    for block in iter_results(path):
        writer.extend(block.time, np.column_stack([block.columns[c] for c in columns]) if columns else np.zeros((len(block.time), 0)))
    writer.close()
    os.replace(target, path)
    shutil.rmtree(parts, ignore_errors=True)
    path.with_name(path.name + ".tmp").unlink(missing_ok=True)
    return True


def export_csv(path: str | Path, target: str | Path | None = None) -> Path:
    """The results as CSV (`time` and every column, full stored precision) beside the file, or at
    `target`, block by block; the units go into `<target>.columns.json`."""
    path = Path(path)
    target = Path(target) if target is not None else path.with_suffix(".csv")
    units = read_units(path)
    tmp = target.with_name(target.name + ".tmp")
    writer = None
    with pa.OSFile(str(tmp), "wb") as sink:
        for block in iter_results(path):
            table = pa.table({"time": block.time, **block.columns})
            if writer is None:
                writer = pacsv.CSVWriter(sink, table.schema)
            writer.write_table(table)
        if writer is None:
            sink.write((",".join(f'"{n}"' for n in (list(units) or ["time"])) + "\n").encode())
        else:
            writer.close()
    os.replace(tmp, target)
    target.with_suffix(".columns.json").write_text(json.dumps(units, indent=1))
    return target


def _read_csv(path: Path) -> pa.Table:
    """A results CSV of a run made before the results were Parquet (a kill may have cut its last line)."""
    import csv

    data = path.read_bytes()
    cut = data.rfind(b"\n")
    data = data[: cut + 1] if cut >= 0 else b""
    header_end = data.find(b"\n")
    if header_end < 0:
        raise ValueError(f"{path}: no header line")
    names = next(csv.reader([data[:header_end].decode()]))
    return pacsv.read_csv(pa.BufferReader(data), read_options=pacsv.ReadOptions(column_names=names, skip_rows=1),
                          convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names}))
