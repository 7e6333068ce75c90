"""Leaks across trials in one process: OS threads and resident memory after each of N short
trials run back to back with `hamr_cosim.trial.run_scenario` (as a batch, a sweep or the paper's
comparison does), and the fitted growth per trial.

    .venv/bin/python benchmarks/bench_leaks.py [--trials N] [--cycles C] [--scenario PATH] [--live URL] [--json]

Default scenario: scenarios/trot_10hz_cardstock_heuristic.toml shortened to C gait cycles (default
1, i.e. 0.1 s at 10 Hz) in a temporary folder when our FMUs are built (fmus/build/), else the test
suite's toy loop. Each trial writes its own run folder (results, metrics.json, trial.rrd with the
full visualisation). After every trial: `threading.active_count()` (Python threads),
the entries of /proc/self/task (every OS thread, Rerun's native ones included) and VmRSS from
/proc/self/status. The slopes are least-squares fits over trials 2..N (trial 1 loads the
libraries, the model and the URDF once: warm-up, not growth). --json: one JSON document instead of
the table (tests/test_viz_leaks.py reads it).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def os_threads() -> int:
    return len(os.listdir("/proc/self/task"))


def rss_mb() -> float:
    status = Path("/proc/self/status").read_text()
    return int(re.search(r"^VmRSS:\s+(\d+) kB", status, re.M).group(1)) / 1024.0


def short_scenario(tmp: Path, cycles: float, source: Path | None = None) -> Path:
    """The heuristic trot (or `source`) with duration_cycles = cycles and no skipped cycles, in tmp
    (its FMU paths are relative to the project root, so the copy finds them)."""
    from bench_cosim import default_scenario

    src = source or default_scenario(tmp)
    text = src.read_text()
    text = re.sub(r"^duration_cycles\s*=.*$", f"duration_cycles = {cycles}", text, flags=re.M)
    text = re.sub(r"^skip_cycles\s*=.*$", "skip_cycles = 0", text, flags=re.M)
    out = tmp / f"short_{src.name}"
    out.write_text(text)
    return out


def measure(scenario: Path, trials: int, out_root: Path, live: bool | str = False, echo=print) -> list[dict]:
    """Run the scenario `trials` times in this process; one row per trial."""
    from hamr_cosim.trial import run_scenario

    rows = []
    for k in range(1, trials + 1):
        t0 = time.perf_counter()
        result = run_scenario(scenario, out_root / f"run{k:03d}", live=live)
        wall = time.perf_counter() - t0
        gc.collect()
        row = {"trial": k, "status": result.status, "py_threads": threading.active_count(), "os_threads": os_threads(),
               "rss_mb": rss_mb(), "wall_s": wall}
        rows.append(row)
        echo(f"{k:4d} {row['status']:>6s} {row['py_threads']:10d} {row['os_threads']:10d} {row['rss_mb']:10.1f} {wall:8.2f}")
    return rows


def slope(rows: list[dict], key: str, first: int = 2) -> float:
    pts = [(r["trial"], r[key]) for r in rows if r["trial"] >= first]
    if len(pts) < 2:
        return float("nan")
    x, y = np.array(pts, float).T
    return float(np.polyfit(x, y, 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--cycles", type=float, default=1.0, help="gait cycles per trial (default 1)")
    parser.add_argument("--scenario", type=Path, default=None, help="scenario to shorten (default: the heuristic trot)")
    parser.add_argument("--live", default=None, metavar="URL", help="also stream each trial to the viewer at this gRPC URL")
    parser.add_argument("--json", action="store_true", help="print one JSON document (rows and slopes), no table")
    args = parser.parse_args()
    if args.json:
        with tempfile.TemporaryDirectory(prefix="bench-leaks-") as tmpdir:
            tmp = Path(tmpdir)
            rows = measure(short_scenario(tmp, args.cycles, args.scenario), args.trials, tmp / "runs",
                           live=args.live or False, echo=lambda line: None)
        print(json.dumps({"rows": rows, "slope": {k: slope(rows, k) for k in ("os_threads", "py_threads", "rss_mb")}}))
        return

    with tempfile.TemporaryDirectory(prefix="bench-leaks-") as tmpdir:
        tmp = Path(tmpdir)
        scenario = short_scenario(tmp, args.cycles, args.scenario)
        print(f"scenario: {scenario.name} ({args.cycles:g} cycles), {args.trials} trials in one process (pid {os.getpid()})")
        print(f"before:      py_threads {threading.active_count()}  os_threads {os_threads()}  rss {rss_mb():.1f} MB")
        print(f"{'trial':>4s} {'status':>6s} {'py_threads':>10s} {'os_threads':>10s} {'rss_MB':>10s} {'wall_s':>8s}")
        rows = measure(scenario, args.trials, tmp / "runs", live=args.live or False)
    print(f"slope over trials 2..{args.trials}: os_threads {slope(rows, 'os_threads'):+.3f} / trial, "
          f"py_threads {slope(rows, 'py_threads'):+.3f} / trial, rss {slope(rows, 'rss_mb'):+.3f} MB / trial")
    if len(rows) >= 2:
        print(f"trial 2 -> {rows[-1]['trial']}: os_threads {rows[1]['os_threads']} -> {rows[-1]['os_threads']}, "
              f"rss {rows[1]['rss_mb']:.1f} -> {rows[-1]['rss_mb']:.1f} MB")


if __name__ == "__main__":
    main()
