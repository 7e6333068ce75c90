"""Co-simulation benchmark: where a closed-loop trial's wall time goes, before and after, in one
run, and the cost of running the FMUs in the supervised worker process.

    .venv/bin/python benchmarks/bench_cosim.py [--repeats N] [--scenario PATH] [--baseline REF]

"Before" is the project at git ref REF (default: the implementation before the speed work,
BASELINE_REF below): checked out once into build/bench-baseline/REF (a git worktree) with its own
FMUs built by its own code; "after" is this checkout.  Each repeat runs the scenario once with
each, interleaved, each in a fresh Python process started with its own tree first on the path,
so the two see the same machine load.  Both run with full logging (results file and trial.rrd).
Prints medians over N repeats (the machine is shared: medians of interleaved runs, not single
runs) as a table of seconds per trial:

    whole trial (and its real-time factor), inside each FMU's doStep, and the master's own share
    (exchange, checks, recording, set-up: the trial's wall time less the time inside the FMUs)

Then, for this checkout only: the supervision's cost (`[master] isolation = "process"`, the
default, against `"none"`, interleaved).
Default scenario: scenarios/trot_10hz_cardstock_heuristic.toml (its path within each tree).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE_REF = "7d5d8f4"  # main before the exact circuits, the block-LU mechanics and the leaner master
DEFAULT_SCENARIO = "scenarios/trot_10hz_cardstock_heuristic.toml"

# One trial in a fresh process of the tree at sys.argv[1]: its wall time and the time in each doStep.
_TRIAL = """
import json, sys
from pathlib import Path
try:
    from hamr_cosim.trial import run_scenario
except ImportError:  # the baseline tree: the master recorded by itself
    from hamr_cosim.cosim import run_scenario
r = run_scenario(Path(sys.argv[2]), Path(sys.argv[3]), isolation=sys.argv[4])
if r.status != "ok":
    raise SystemExit(f"run failed: {r.failure}")
doc = json.loads(r.files["metrics"].read_text())
print(json.dumps({"wall": r.wall_time, "sim": r.sim_time,
                  "inside": {n: f["step_wall_s"] for n, f in doc["fmus"].items()}}))
"""


def _toy_scenario(tmp: Path, extra: str = "") -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    import cosim_testfmus as t

    fmus = {"controller": t.controller_fmu(tmp), "circuit": t.circuit_fmu(tmp), "mechanics": t.mechanics_fmu(tmp),
            "mocap": t.mocap_fmu(tmp)}
    return t.write(tmp / "toy.toml", t.toy_loop_toml(fmus, cycles=15, name="toy_bench", extra=extra))


def default_scenario(tmp: Path, toy_extra: str = "") -> Path:
    """For the other benchmarks: the heuristic trot on our FMUs when they are built, else the toy
    loop of the tests (hand-written C FMUs with the same roles and rates)."""
    real = ROOT / DEFAULT_SCENARIO
    built = all((ROOT / "fmus" / "build" / f"{n}.fmu").exists()
                for n in ("controller", "piezo_lumped", "sfb_mechanics", "mocap", "encoder"))
    return real if built else _toy_scenario(tmp, toy_extra)


def baseline_tree(ref: str) -> Path:
    """A worktree of `ref` with its FMUs built by its own code (made once, then reused)."""
    tree = ROOT / "build" / "bench-baseline" / ref
    if not (tree / ".git").exists():
        tree.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), ref], check=True,
                       capture_output=True)
    build = "from hamr_cosim.fmu.build import build_fmus; build_fmus()"
    subprocess.run([sys.executable, "-c", build], cwd=tree, env=_env(tree), check=True)
    return tree


def _env(tree: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(tree)}


def trial(tree: Path, scenario: str, out: Path, isolation: str = "process") -> dict:
    done = subprocess.run([sys.executable, "-c", _TRIAL, str(tree), str(tree / scenario), str(out), isolation],
                          cwd=tree, env=_env(tree), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"trial in {tree} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def shares(runs: list[dict]) -> dict[str, float]:
    """Median seconds per trial of each part."""
    def med(f):
        return statistics.median(f(r) for r in runs)

    roles = runs[0]["inside"]
    drive = next((n for n in roles if n.startswith("piezo")), "piezo_drive")
    rest = [n for n in roles if n not in ("mechanics", drive)]
    return {
        "whole trial": med(lambda r: r["wall"]),
        "mechanics doStep": med(lambda r: r["inside"].get("mechanics", 0.0)),
        f"{drive} doStep": med(lambda r: r["inside"].get(drive, 0.0)),
        "master's own share": med(lambda r: r["wall"] - sum(r["inside"].values())),
        " + ".join(rest) + " doStep": med(lambda r: sum(r["inside"][n] for n in rest)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help="path within each tree")
    parser.add_argument("--baseline", default=BASELINE_REF, help="git ref of the 'before' implementation")
    args = parser.parse_args()

    before_tree = baseline_tree(args.baseline)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        before, after, in_process = [], [], []
        for i in range(args.repeats):
            before.append(trial(before_tree, args.scenario, tmp / f"before{i}"))
            after.append(trial(ROOT, args.scenario, tmp / f"after{i}"))
            in_process.append(trial(ROOT, args.scenario, tmp / f"inproc{i}", isolation="none"))
    sim = after[0]["sim"]
    b, a = shares(before), shares(after)
    print(f"scenario: {args.scenario}, {sim:.3f} s simulated, full logging; medians of {args.repeats} interleaved runs")
    print(f"before = git {args.baseline}, after = this checkout\n")
    print(f"| part | before: wall s per trial | after | speed-up |")
    print("|---|---|---|---|")
    for (name, vb), va in zip(b.items(), a.values()):
        extra = ""
        if name == "whole trial":
            extra = f" (real-time factor {sim / vb:.2f} -> {sim / va:.2f})"
        elif name == "master's own share":
            extra = f" ({vb / b['whole trial'] * 100:.0f} % -> {va / a['whole trial'] * 100:.0f} % of the trial)"
        speedup = f"{vb / va:.1f}x" if va > 0 else "-"
        print(f"| {name} | {vb:.3f} | {va:.3f} | {speedup}{extra} |")
    supervised = statistics.median(r["sim"] / r["wall"] for r in after)
    unsupervised = statistics.median(r["sim"] / r["wall"] for r in in_process)
    print(f"\nsupervision (after): RTF {supervised:.2f} in the worker process vs {unsupervised:.2f} in the master's own "
          f"(isolation = \"none\"): {(1 - supervised / unsupervised) * 100:+.1f} % cost (interleaved runs)")


if __name__ == "__main__":
    main()
