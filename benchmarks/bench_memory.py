"""Peak memory and file sizes of one trial against its simulated length.

Each trial is `hamr-cosim run SCENARIO --set duration_cycles=N` in a fresh process (at `nice -n 10`);
its peak resident set size is the kernel's (wait4's ru_maxrss: the largest process of the run,
the master or its FMU worker), the sizes those of the run folder's results file and trial.rrd.

    .venv/bin/python benchmarks/bench_memory.py                               # 1.5, 15, 60, 600 s
    .venv/bin/python benchmarks/bench_memory.py --seconds 1.5 15 --baseline /work/main   # also another checkout
    .venv/bin/python benchmarks/bench_memory.py --toy --seconds 1.5 15 60 600             # the cheap toy loop

A trial that fails is listed with the time it reached (the heuristic trot runs the 600 s since its
mechanics converges far from the world's origin too).  `--set KEY=VALUE` applies to every run (e.g.
`--set fmus.mechanics.parameters.hold_chassis=1`: the robot on its test mount, every signal and
the 3-D scene as in walking, for as long as asked).  `--baseline DIR` runs the same lengths with the `hamr-cosim` of another checkout (its .venv and its
scenarios/), e.g. the commit before a change, side by side in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = "scenarios/trot_10hz_cardstock_heuristic.toml"


def frequency_of(scenario: Path) -> float:
    sys.path.insert(0, str(ROOT))
    from hamr_cosim.scenario import load_scenario

    f = load_scenario(scenario).spec.plan.frequency_hz
    if not f:
        raise SystemExit(f"{scenario}: the benchmark sets duration_cycles, which needs [plan] frequency_hz")
    return f


def toy_scenario(work: Path) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    from cosim_testfmus import controller_fmu, circuit_fmu, mechanics_fmu, mocap_fmu, toy_loop_toml

    d = work / "toy_fmus"
    d.mkdir(exist_ok=True)
    fmus = {"controller": controller_fmu(d), "circuit": circuit_fmu(d), "mechanics": mechanics_fmu(d), "mocap": mocap_fmu(d)}
    path = work / "toy.toml"
    path.write_text(toy_loop_toml(fmus, cycles=1))
    return path


def run_once(root: Path, scenario: str, cycles: int, out: Path, sets: list[str]) -> dict:
    cli = root / ".venv" / "bin" / "hamr-cosim"
    cmd = ["nice", "-n", "10", str(cli), "run", str(root / scenario), "--set", f"duration_cycles={cycles}",
           *[a for kv in sets for a in ("--set", kv)], "--out", str(out), "--quiet", "--headless"]
    wall0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - wall0
    stderr = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    try:
        doc = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        doc = {}
    if code not in (0, 1) or "sim_time_s" not in doc:  # 1: the trial failed, its figures still count
        raise SystemExit(f"{' '.join(cmd)} exited {code}:\n{stderr}")
    results = next((p for name in ("results.parquet", "results.csv") if (p := out / name).is_file()), None)
    return {"peak_rss_mb": usage.ru_maxrss / 1024, "wall_s": wall, "sim_s": doc["sim_time_s"], "status": doc["status"],
            "results_mb": results.stat().st_size / 1e6 if results else float("nan"),
            "results": results.name if results else "-",
            "rrd_mb": (out / "trial.rrd").stat().st_size / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario path relative to each checkout's root")
    ap.add_argument("--seconds", type=float, nargs="+", default=[1.5, 15.0, 60.0, 600.0])
    ap.add_argument("--toy", action="store_true",
                    help="the tests' toy loop (hand-written C FMUs, tests/cosim_testfmus.py) instead of --scenario: "
                         "the same master, results and recording at a fraction of the mechanics' cost")
    ap.add_argument("--baseline", type=Path, help="another checkout to run side by side (its .venv, its scenarios/)")
    ap.add_argument("--keep", type=Path, help="keep the run folders under this folder")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario key for every run, as `hamr-cosim run --set`")
    args = ap.parse_args()
    checkouts = [("this", ROOT)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    work = args.keep or Path(tempfile.mkdtemp(prefix="hamr-bench-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.toy:
        args.scenario = str(toy_scenario(work))
    f = frequency_of(ROOT / args.scenario)
    print(f"{args.scenario}, {f:g} Hz; peak RSS of the largest process of the run (wait4 ru_maxrss)")
    print(f"{'checkout':9s} {'sim s':>7s} {'wall s':>8s} {'peak RSS MB':>12s} {'results':>16s} {'MB':>8s} "
          f"{'MB/sim s':>9s} {'trial.rrd MB':>13s} {'MB/sim s':>9s}  status", flush=True)
    try:
        for seconds in args.seconds:
            cycles = max(1, round(seconds * f))
            for label, root in checkouts:
                out = work / f"{label}-{cycles}"
                r = run_once(root, args.scenario, cycles, out, args.sets)
                sim = r["sim_s"]
                print(f"{label:9s} {sim:7.1f} {r['wall_s']:8.1f} {r['peak_rss_mb']:12.0f} {r['results']:>16s} "
                      f"{r['results_mb']:8.1f} {r['results_mb'] / sim:9.2f} {r['rrd_mb']:13.1f} {r['rrd_mb'] / sim:9.2f}  "
                      f"{r['status']}{'' if r['status'] == 'ok' else f' of {cycles / f:g} s'}",
                      flush=True)
                if args.keep is None:
                    shutil.rmtree(out, ignore_errors=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
