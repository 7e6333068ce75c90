"""Many trials in one process (a batch, a sweep, the paper's comparison): the trial recordings'
Rerun streams are freed, so OS threads stay flat and memory grows little.

Measured with benchmarks/bench_leaks.py (50 one-cycle trials of the toy loop, a fresh process):
before the fix +4 OS threads and +4.0 MB RSS per trial (two leaked streams per trial: the trial's
own, never freed after close, and rr.RecordingStream.send_blueprint's); after it 0 threads and
0.003 to 0.08 MB per trial over repeated runs. The bound below is a few times the latter.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - the session fixture

ROOT = Path(__file__).resolve().parents[1]
TRIALS = 50
RSS_SLOPE_BOUND_MB = 0.3  # per trial, least squares over trials 2..N


def test_fifty_trials_in_one_process_keep_threads_and_memory_flat(test_fmus, tmp_path):
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=1, name="toy_leaks"))
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_leaks.py"), "--trials", str(TRIALS),
                        "--scenario", str(sc), "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    rows = doc["rows"]
    assert len(rows) == TRIALS and all(row["status"] == "ok" for row in rows)
    threads = [row["os_threads"] for row in rows]
    assert threads[-1] == threads[1], f"OS threads after each trial: {threads}"
    assert max(threads[1:]) == threads[1], f"OS threads after each trial: {threads}"
    rss = [round(row["rss_mb"], 1) for row in rows]
    assert doc["slope"]["rss_mb"] < RSS_SLOPE_BOUND_MB, f"RSS MB after each trial: {rss}"
