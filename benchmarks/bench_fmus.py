"""Wall time per simulated second of each FMU stepped alone at 0.4 ms (through fmpy).

    .venv/bin/python benchmarks/bench_fmus.py [--seconds S] [--repeats N]

Inputs are held at their start values, except the mechanics, which is dropped 1 mm so that its
contact is exercised.  Prints medians over N repeats.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fmu_harness import FmuHarness  # noqa: E402

from hamr_cosim.fmu.build import build_fmus  # noqa: E402

DT = 4e-4
PARAMETERS = {"sfb_mechanics": {"initial_height_offset": 1.0}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    steps = int(round(args.seconds / DT))
    print(f"{'FMU':18s} {'wall s / simulated s':>22s}   (median of {args.repeats}, {steps} steps of 0.4 ms)")
    for name, path in build_fmus().items():
        times = []
        for _ in range(args.repeats):
            with FmuHarness(path, PARAMETERS.get(name)) as h:
                t0 = time.perf_counter()
                for _ in range(steps):
                    h.step(DT)
                times.append((time.perf_counter() - t0) / args.seconds)
        print(f"{name:18s} {statistics.median(times):22.4f}")


if __name__ == "__main__":
    main()
