"""The results file: Parquet with the units in its schema, written incrementally, readable after a
kill, exported to CSV on request."""

import csv
import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim.results import ResultsWriter, export_csv, parts_folder, read_results, read_units, recover

UNITS = {"mechanics.com_x": {"unit": "mm", "si_factor": 1e-3}, "piezo.i[1]": {"unit": "uA", "si_factor": 1e-6},
         "piezo.i[2]": {"unit": "uA", "si_factor": 1e-6}}


def _rows(n):
    """Row k: time k * 0.4 ms, com_x = k / 8 mm, i = (k, -k / 1024) uA: all exact in 36 bits of mantissa."""
    k = np.arange(n, dtype=float)
    return k * 0.0004, np.column_stack([k / 8, k, -k / 1024])


def test_round_trip_keeps_values_and_units_in_the_schema(tmp_path):
    path = tmp_path / "results.parquet"
    t, rows = _rows(1000)
    writer = ResultsWriter(path, list(UNITS), UNITS, segment_rows=300)
    for s in range(0, 1000, 250):
        writer.extend(t[s:s + 250], rows[s:s + 250])
    writer.close()
    assert not parts_folder(path).exists() and not path.with_name("results.parquet.tmp").exists()
    res = read_results(path)
    assert res.time.tolist() == t.tolist()
    assert res["mechanics.com_x"].tolist() == (np.arange(1000) / 8).tolist()
    assert res.vector("piezo.i").tolist() == rows[:, 1:].tolist()
    assert res.si_factor("piezo.i") == 1e-6
    # the units as any Parquet reader sees them: the schema's metadata
    schema = pq.read_schema(path)
    assert schema.names == ["time", *UNITS]
    assert json.loads(schema.metadata[b"units"]) == {"time": {"unit": "s", "si_factor": 1.0}, **UNITS}
    assert read_units(path)["mechanics.com_x"] == {"unit": "mm", "si_factor": 0.001}
    # a row group per segment: the blocks up to the one that reaches 300 rows (2 x 250), twice
    meta = pq.ParquetFile(path).metadata
    assert [meta.row_group(i).num_rows for i in range(meta.num_row_groups)] == [500, 500]
    assert read_results(path, columns=["piezo.i"]).columns.keys() == {"piezo.i[1]", "piezo.i[2]"}


def test_signals_keep_the_mantissa_bits_asked_time_every_bit(tmp_path):
    t = np.array([0.0, 1 / 3])
    third = np.array([[1 / 3], [-2 / 3]])
    for bits, bound in ((36, 2.0 ** -37), (52, 0.0)):
        path = tmp_path / f"r{bits}.parquet"
        writer = ResultsWriter(path, ["a.x"], {}, mantissa_bits=bits)
        writer.extend(t, third)
        writer.close()
        res = read_results(path)
        assert res.time.tolist() == t.tolist()
        err = np.abs(res["a.x"] - third[:, 0]) / np.abs(third[:, 0])
        assert np.all(err <= bound) and (bits == 52 or np.all(err > 0))


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from hamr_cosim.cosim.results import ResultsWriter
    w = ResultsWriter(sys.argv[1], ["a.x", "a.y"], {"a.x": {"unit": "mm", "si_factor": 1e-3}}, segment_rows=1000)
    k = 0
    while True:
        n = 37  # blocks that do not divide the segment: rotations fall inside blocks
        i = np.arange(k, k + n, dtype=float)
        w.extend(i * 0.0004, np.column_stack([i / 8, -i]))
        w.flush()
        k += n
        print(k, flush=True)
""")


def test_a_killed_writer_leaves_every_row_up_to_its_last_flush(tmp_path):
    path = tmp_path / "results.parquet"
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    deadline = time.time() + 60
    while flushed < 5000 and time.time() < deadline:  # several segments, and a tail, mid-way
        flushed = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert flushed >= 5000
    assert not path.exists() and parts_folder(path).is_dir()  # killed: the parts, no finished file
    res = read_results(path)
    n = len(res.time)
    assert n >= flushed and n % 37 == 0  # whole blocks only
    k = np.arange(n, dtype=float)
    assert res.time.tolist() == (k * 0.0004).tolist()
    assert res["a.x"].tolist() == (k / 8).tolist() and res["a.y"].tolist() == (-k).tolist()
    assert read_units(path)["a.x"]["unit"] == "mm"
    # the next run or validate of the folder merges them into one file
    assert recover(path)
    assert path.is_file() and not parts_folder(path).exists()
    assert read_results(path).time.tolist() == res.time.tolist()


def test_a_block_cut_short_is_dropped_and_the_blocks_before_kept(tmp_path):
    path = tmp_path / "results.parquet"
    t, rows = _rows(300)
    writer = ResultsWriter(path, list(UNITS), UNITS)
    writer.extend(t[:200], rows[:200])
    writer.extend(t[200:], rows[200:])
    tail = next(parts_folder(path).glob("tail-*.arrows"))
    size = tail.stat().st_size
    with tail.open("r+b") as f:  # as a kill in the middle of the second block's write leaves it
        f.truncate(size - 500)
    res = read_results(path)
    assert res.time.tolist() == t[:200].tolist()


def test_csv_export_holds_the_same_columns_and_values(tmp_path):
    path = tmp_path / "results.parquet"
    t, rows = _rows(500)
    rows[:, 0] += 1 / 3  # not exact at 36 bits: the CSV must carry what the file stores
    writer = ResultsWriter(path, list(UNITS), UNITS, segment_rows=128)
    writer.extend(t, rows)
    writer.close()
    target = export_csv(path)
    assert target == tmp_path / "results.csv"
    with target.open() as f:
        table = list(csv.reader(f))
    assert table[0] == ["time", *UNITS]
    values = np.array(table[1:], dtype=float)
    res = read_results(path)
    assert values[:, 0].tolist() == res.time.tolist()
    for j, name in enumerate(UNITS, start=1):
        assert values[:, j].tolist() == res[name].tolist()
    assert json.loads(target.with_suffix(".columns.json").read_text())["piezo.i[1]"] == {"unit": "uA", "si_factor": 1e-6}


def test_an_empty_trial_is_a_readable_file_with_its_columns(tmp_path):
    path = tmp_path / "results.parquet"
    ResultsWriter(path, list(UNITS), UNITS).close()
    res = read_results(path)
    assert len(res.time) == 0 and set(res.columns) == set(UNITS)


@pytest.mark.parametrize("scenario_csv", [True, False])
def test_the_cli_exports_a_run_folder(tmp_path, scenario_csv):
    path = tmp_path / "run" / "results.parquet"
    path.parent.mkdir()
    t, rows = _rows(10)
    writer = ResultsWriter(path, list(UNITS), UNITS)
    writer.extend(t, rows)
    if scenario_csv:
        writer.close()  # finished; else the parts of a killed run
    cli = [str(__import__("pathlib").Path(sys.executable).parent / "hamr-cosim")]
    r = subprocess.run([*cli, "export-csv", str(path.parent)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "results.csv").read_text().count("\n") == 11
    r = subprocess.run([*cli, "export-csv", str(tmp_path / "nothing")], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no such run folder" in r.stderr


def test_a_run_asked_for_csv_writes_it_beside_the_parquet(test_fmus, tmp_path):
    from hamr_cosim.trial import run_scenario

    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=2, extra="[output]\ncsv = true\nmantissa_bits = 52"))
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok"
    res = read_results(tmp_path / "o" / "results.parquet")
    assert len(res.time) == 501  # 0.2 s at the 0.4 ms master step, both ends
    with (tmp_path / "o" / "results.csv").open() as f:
        table = list(csv.reader(f))
    assert table[0] == ["time", *res.columns]
    values = np.array(table[1:], dtype=float)
    assert values[:, 0].tolist() == res.time.tolist()
    for j, name in enumerate(res.columns, start=1):
        assert values[:, j].tolist() == res[name].tolist()


def test_the_metrics_do_not_depend_on_how_the_rows_are_flushed(test_fmus, tmp_path, monkeypatch):
    """The master flushes every flush_s of simulated time and also every 0.5 s of wall time, so a
    slow run writes smaller blocks; its metrics (sums over the rows) must be the same to the bit."""
    from hamr_cosim.cosim import master
    from hamr_cosim.trial import run_scenario

    steady = run_scenario(write(tmp_path / "a.toml", toy_loop_toml(test_fmus, cycles=40)), tmp_path / "a", isolation="none")
    monkeypatch.setattr(master._TrialSink, "FLUSH_WALL_S", 0.0)  # a flush at every 64th row as well
    hurried = run_scenario(write(tmp_path / "b.toml", toy_loop_toml(test_fmus, cycles=40, extra="[output]\nflush_s = 0.0172")),
                           tmp_path / "b", isolation="none")  # blocks of 43 rows and fewer
    assert steady.status == hurried.status == "ok"
    assert len(read_results(tmp_path / "b" / "results.parquet").time) == 10001  # beyond two batches of 4096
    assert json.dumps(steady.metrics) == json.dumps(hurried.metrics)
