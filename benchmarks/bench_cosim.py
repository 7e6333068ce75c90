"""Co-simulation benchmarks: real-time factor of the heuristic trot trial, the cost of running
the FMUs in the supervised worker process (`[master] isolation = "process"`, the default) against
the master's own process (`"none"`), side by side and interleaved, and the master's overhead
against stepping the same FMUs with no exchange.

    .venv/bin/python benchmarks/bench_cosim.py [--repeats N] [--scenario PATH]

Default scenario: scenarios/trot_10hz_cardstock_heuristic.toml when our FMUs are built
(fmus/build/), else the toy loop of the test suite (hand-written C FMUs with the same roles and
rates), so the master's own cost can be measured before the real FMUs exist.
Prints medians over N repeats (the machine is shared: medians, not single runs).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _toy_scenario(tmp: Path, extra: str = "") -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    import cosim_testfmus as t

    fmus = {"controller": t.controller_fmu(tmp), "circuit": t.circuit_fmu(tmp), "mechanics": t.mechanics_fmu(tmp),
            "mocap": t.mocap_fmu(tmp)}
    return t.write(tmp / "toy.toml", t.toy_loop_toml(fmus, cycles=15, name="toy_bench", extra=extra))


def default_scenario(tmp: Path, toy_extra: str = "") -> Path:
    """The heuristic trot on our FMUs when they are built, else the toy loop of the tests."""
    real = ROOT / "scenarios" / "trot_10hz_cardstock_heuristic.toml"
    built = all((ROOT / "fmus" / "build" / f"{n}.fmu").exists()
                for n in ("controller", "piezo_lumped", "sfb_mechanics", "mocap", "encoder"))
    return real if built else _toy_scenario(tmp, toy_extra)


def _bare_stepping(scenario: Path, workdir: Path) -> float:
    """Wall time to step the scenario's FMUs over its duration with no exchange, recording or checks."""
    from hamr_cosim.cosim.fmu import open_fmu
    from hamr_cosim.cosim.master import resolve_plan
    from hamr_cosim.cosim.system import build_system
    from hamr_cosim.scenario import load_scenario

    sc = load_scenario(scenario)
    system = build_system(sc, resolve_plan(sc, workdir))
    fmus = []
    for name, role in system.roles.items():
        f = open_fmu(role.path, role.md, role.interface, name, workdir, role.tolerance)
        f.instantiate(0.0, role.parameters, role.start_values(role.input_starts))
        fmus.append((f, role.ratio, role.step))
    H = sc.spec.master.step
    t0 = time.perf_counter()
    for k in range(sc.n_steps):
        for f, ratio, h in fmus:
            if k % ratio == 0:
                f.step(k * H, h)
    wall = time.perf_counter() - t0
    for f, _, _ in fmus:
        f.close()
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", type=Path, default=None)
    args = parser.parse_args()

    from hamr_cosim.cosim import run_scenario

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        scenario = args.scenario or default_scenario(tmp)
        rtf, walls, sims, inside = [], [], [], []
        rtf_in_process = []
        for i in range(args.repeats):
            r = run_scenario(scenario, tmp / f"run{i}")
            if r.status != "ok":
                raise SystemExit(f"run failed: {r.failure}")
            walls.append(r.wall_time)
            sims.append(r.sim_time)
            rtf.append(r.sim_time / r.wall_time)
            doc = json.loads(r.files["metrics"].read_text())
            inside.append({n: f["step_wall_s"] for n, f in doc["fmus"].items()})
            r = run_scenario(scenario, tmp / f"inproc{i}", isolation="none")
            rtf_in_process.append(r.sim_time / r.wall_time)
        bare = [_bare_stepping(scenario, tmp / f"bare{i}") for i in range(args.repeats)]
        master_wall, bare_wall = statistics.median(walls), statistics.median(bare)
        print(f"scenario: {scenario}")
        print(f"simulated time per trial:         {sims[0]:.3f} s")
        print(f"real-time factor (sim s / wall s): {statistics.median(rtf):.3f}   (median of {args.repeats})")
        print(f"master wall time per trial:        {master_wall:.3f} s")
        supervised, unsupervised = statistics.median(rtf), statistics.median(rtf_in_process)
        print(f"supervision: RTF {supervised:.3f} in the worker process vs {unsupervised:.3f} in the master's own "
              f"(isolation = \"none\"): {(1 - supervised / unsupervised) * 100:+.1f} % cost (interleaved runs)")
        in_fmus = {n: statistics.median(d[n] for d in inside) for n in inside[0]}
        in_total = sum(in_fmus.values())
        print("time inside each FMU's doStep:     " + ", ".join(f"{n} {v:.3f} s" for n, v in in_fmus.items()))
        print(f"master's own share (exchange, checks, recording, set-up): {master_wall - in_total:.3f} s "
              f"({(master_wall - in_total) / master_wall * 100:.0f} % of the trial)")
        print(f"bare stepping, no exchange:        {bare_wall:.3f} s  (inputs held at their start values: an idle robot,")
        print(f"                                   so the FMUs do less work than in the trial; overhead vs it: "
              f"{(master_wall / bare_wall - 1) * 100:.0f} %)")


if __name__ == "__main__":
    main()
