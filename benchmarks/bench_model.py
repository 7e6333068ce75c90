"""Model benchmarks: build time of the symbolic model and cost of one variational step.

    .venv/bin/python benchmarks/bench_model.py [--repeats N]

Prints medians over N repeats (the machine is shared: medians, not single runs).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    from hamr_cosim.model import HamrModel, load_description

    def build():
        m = HamrModel(load_description())
        m.variational.del_residual  # noqa: B018 - force the symbolic build
        return m

    print(f"model build (description -> DEL residual): {_median_time(build, args.repeats) * 1e3:.0f} ms median")
    model = build()
    print(f"DEL residual: {model.variational.del_residual.n_instructions()} SX instructions")
    q0 = model.statics.consistent_configuration(np.full(8, 0.1), chassis_pose=[0, 0, 13, 0, 0, 0])
    for fixed in (True, False):
        stepper = model.stepper(0.02, fixed_base=fixed, conservative=True)
        steps = 200
        t = _median_time(lambda: stepper.simulate(q0, q0, steps), args.repeats)
        label = "chassis fixed" if fixed else "free-floating"
        print(f"variational step ({label}, no contact): {t / steps * 1e6:.0f} us median")
    t = _median_time(lambda: model.statics.equilibrium("slide"), args.repeats)
    print(f"standing equilibrium (IPOPT): {t * 1e3:.0f} ms median")


if __name__ == "__main__":
    main()
