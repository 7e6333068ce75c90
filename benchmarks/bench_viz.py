"""Cost of the trial recording: real-time factor of a trial with logging off, with the master's
scalar-only recording, and with the full visualisation (grouped plots + 3-D robot at
--pose-hz), and the recorder's one-off set-up time.

    .venv/bin/python benchmarks/bench_viz.py [--repeats N] [--scenario PATH] [--pose-hz HZ]

Default scenario: scenarios/trot_10hz_cardstock_heuristic.toml when our FMUs are built
(fmus/build/), else the test suite's toy loop (hand-written C FMUs, 15 cycles at 2.5 kHz) with
mechanics.tip_deflection recorded, so that every 3-D frame solves the loop closure of all four legs
as it will for the real mechanics FMU. The toy FMUs are far faster than the real ones, so the
ratio measured here is an upper bound of the logging's share.

Modes:
  off      no recording at all (the master without observers: run_cosimulation)
  scalars  signals/<role>/<variable> only (what the master recorded before hamr_cosim.viz)
  full     everything hamr_cosim.viz records (the default of `hamr-cosim run`)
Prints medians over N repeats and the process CPU time (user + system, all threads: Rerun
encodes and writes in background threads, which compete with the master when the cores are busy). RTF = simulated s / wall s of the master loop (as metrics.json
reports it); "total" adds the recorder's set-up (model, URDF, blueprint) before the loop.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path



sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cosim import default_scenario  # noqa: E402 - the benchmarks share their scenario choice

# the toy loop records the tip deflections, so every 3-D frame solves the loop closure
TOY_RECORD = '[output]\nrecord = ["mechanics.tip_deflection", "mechanics.com_z"]\n'


def _run(mode: str, pose_hz: float, scenario: Path, out: Path):
    """One trial: no recording at all (the master alone), the signals only, or the full recording."""
    from hamr_cosim.cosim import run_cosimulation
    from hamr_cosim.trial import run_scenario
    from hamr_cosim.viz.recorder import VizOptions

    if mode == "off":
        return run_cosimulation(scenario, out)
    opts = VizOptions(pose_rate_hz=pose_hz) if mode == "full" else VizOptions(pose_rate_hz=0, grouped=False)
    return run_scenario(scenario, out, viz=opts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", type=Path, default=None)
    parser.add_argument("--pose-hz", type=float, default=200.0)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        scenario = args.scenario or default_scenario(tmp, TOY_RECORD)
        # warm-up: imports, model build, FMU unpacking caches
        _run("full", args.pose_hz, scenario, tmp / "warm")
        rows = {}
        for i in range(args.repeats):
            for mode in ("off", "scalars", "full"):  # interleaved: the machine is shared
                t0, c0 = time.perf_counter(), os.times()
                r = _run(mode, args.pose_hz, scenario, tmp / f"{mode}{i}")
                total, c1 = time.perf_counter() - t0, os.times()
                cpu = c1.user - c0.user + c1.system - c0.system
                if r.status != "ok":
                    raise SystemExit(f"run failed: {r.failure}")
                rows.setdefault(mode, []).append((r.sim_time / r.wall_time, r.wall_time, total))
                rrd = tmp / f"{mode}{i}" / "trial.rrd"
                rows[mode][-1] += (rrd.stat().st_size if rrd.exists() else 0, cpu)
        print(f"scenario: {scenario}")
        print(f"3-D pose rate: {args.pose_hz:g} Hz; medians of {args.repeats} repeats")
        print(f"load average (1 min): {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (the machine is shared)")
        print(f"{'mode':8s} {'RTF':>8s} {'loop wall s':>12s} {'total wall s':>13s} {'process CPU s':>14s} {'trial.rrd MB':>13s}")
        med = {}
        for mode, rs in rows.items():
            med[mode] = [statistics.median(x[k] for x in rs) for k in range(5)]
            rtf, wall, total, size, cpu = med[mode]
            print(f"{mode:8s} {rtf:8.3f} {wall:12.3f} {total:13.3f} {cpu:14.3f} {size / 1e6:13.2f}")
        off, full = med["off"], med["full"]
        print(f"RTF logging off / full: {off[0] / full[0]:.2f}x   (loop wall full / off; must stay <= 1.5x)")
        print(f"total wall full / off (with the recorder's set-up): {full[2] / off[2]:.2f}x")


if __name__ == "__main__":
    main()
