"""Sweep benchmark: N trials one after the other in one process against `hamr-cosim sweep` on a
2-worker LocalCluster, end to end (each in a fresh process: interpreter, imports, and for the
sweep the expansion and checks, the cluster's start, the workers' imports), and the scheduler's
own cost per task (empty tasks on a running 2-worker LocalCluster).

    .venv/bin/python benchmarks/bench_sweep.py [--trials 8] [--workers 2] [--scenario PATH] [--cycles C]

Default: the heuristic trot on our FMUs (scenarios/trot_10hz_cardstock_heuristic.toml, 15 cycles)
when they are built, else the toy loop of the tests; the trials sweep surface.mu over N values.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

SERIAL = """
import sys, time
from pathlib import Path
from hamr_cosim.trial import run_scenario
from hamr_cosim.sweep import expand, sweep_spec
t0 = time.perf_counter()
spec = sweep_spec(sys.argv[1], sets=[sys.argv[2]] + ([sys.argv[4]] if len(sys.argv) > 4 else []))
out = Path(sys.argv[3])
for trial in expand(spec):
    d = out / trial.hash
    d.mkdir(parents=True)
    (d / "scenario.toml").write_text(trial.toml())
    r = run_scenario(d / "scenario.toml", d)
    assert r.status == "ok", r.failure
print(time.perf_counter() - t0)
"""


def _noop(x):
    return x


def scheduler_overhead(workers: int, n: int = 200) -> dict:
    """Seconds per empty task on a running LocalCluster, and its start-up time."""
    import logging

    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    client = Client(cluster, set_as_default=False)
    start = time.perf_counter() - t0
    try:
        client.gather(client.map(_noop, range(4), pure=False))  # warm: the workers' first task
        out = {"cluster_start_s": start}
        for count in (8, n):
            times = []
            for _ in range(3):
                t = time.perf_counter()
                client.gather(client.map(_noop, range(count), pure=False))
                times.append(time.perf_counter() - t)
            out[f"per_task_ms_{count}"] = 1e3 * min(times) / count
        # one at a time (submit, wait, next): the latency a trial's result sees
        t = time.perf_counter()
        for i in range(20):
            client.submit(_noop, i, pure=False).result()
        out["round_trip_ms"] = 1e3 * (time.perf_counter() - t) / 20
        return out
    finally:
        client.close()
        cluster.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenario", type=Path)
    ap.add_argument("--cycles", type=float, help="duration_cycles of each trial (default: the scenario's)")
    args = ap.parse_args()
    from bench_cosim import default_scenario

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp = Path(tmp)
        scenario = args.scenario or default_scenario(tmp)
        mus = ",".join(f"{0.29 + 0.73 * i / max(args.trials - 1, 1):.4f}" for i in range(args.trials))
        sets = [f"surface.mu={mus}"] + ([f"duration_cycles={args.cycles:g}"] if args.cycles else [])
        python = sys.executable
        print(f"scenario: {scenario}; {args.trials} trials ({sets[0][:60]}...)", flush=True)

        t = time.perf_counter()
        r = subprocess.run([python, "-c", SERIAL, str(scenario), sets[0], str(tmp / "serial"), *sets[1:]],
                           capture_output=True, text=True, cwd=ROOT)
        serial = time.perf_counter() - t
        if r.returncode:
            sys.exit(f"serial run failed: {r.stderr[-2000:]}")
        serial_inner = float(r.stdout.strip().splitlines()[-1])

        cmd = [str(Path(python).parent / "hamr-cosim"), "sweep", str(scenario), "--out", str(tmp / "sweep"),
               "--workers", str(args.workers), "--quiet"]
        for s in sets:
            cmd += ["--set", s]
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        swept = time.perf_counter() - t
        if r.returncode:
            sys.exit(f"sweep failed: {r.stderr[-2000:]}")
        trial_walls = [json.loads(p.read_text())["wall_time_s"] for p in (tmp / "sweep" / "trials").glob("*/metrics.json")]
        serial_walls = [json.loads(p.read_text())["wall_time_s"] for p in (tmp / "serial").glob("*/metrics.json")]

        print(f"serial, one process:   {serial:6.1f} s end to end ({serial_inner:.1f} s after the imports; trials "
              f"{sum(serial_walls):.1f} s, {sum(serial_walls) / len(serial_walls):.2f} s each)")
        print(f"sweep, {args.workers} workers:      {swept:6.1f} s end to end (trials {sum(trial_walls):.1f} s of worker "
              f"time, {sum(trial_walls) / len(trial_walls):.2f} s each)")
        print(f"ratio sweep / serial:  {swept / serial:6.2f} (end to end; aim <= 0.6)")
        print(f"                       {swept / serial_inner:6.2f} (against the serial trials after its imports)")
        print(f"                       {sum(trial_walls) / args.workers / sum(serial_walls):6.2f} (the trials alone: their "
              f"wall time / {args.workers} against the serial trials'; a trial keeps ~1.2 cores busy, its FMU process "
              "and the master's, so 2 cores bound this near 0.6)")
        o = scheduler_overhead(args.workers)
        print(f"scheduler: LocalCluster start {o['cluster_start_s']:.2f} s; empty tasks {o['per_task_ms_8']:.1f} ms each "
              f"(8), {o['per_task_ms_200']:.2f} ms each (200); submit-and-wait round trip {o['round_trip_ms']:.1f} ms")


if __name__ == "__main__":
    main()
