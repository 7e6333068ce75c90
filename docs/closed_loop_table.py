"""Run the paper's closed-loop comparison on our FMUs and write its table into the README.

    .venv/bin/python docs/closed_loop_table.py [--out runs/paper] [--only 10:cardstock ...] [--no-readme]

Every shipped gait (`scenarios/gait-*.toml`, the committed plans) and its heuristic baseline
(`scenarios/heuristic-*.toml`), the heuristic once more at the gait's average input power, and the
jump (`scenarios/jump-cardstock.toml`) are run through `hamr_cosim.paper_trials`; the Markdown
table goes to `docs/closed_loop.md` and between the `closed-loop-table` markers of README.md, so
the README's figures are always a real run's (about 10 minutes on a 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hamr_cosim.paper_trials import PAPER, PAPER_SLIP, markdown_table, run_paper_trials  # noqa: E402
from hamr_cosim.paths import SCENARIO_DIR  # noqa: E402

START, END = "<!-- closed-loop-table: start (docs/closed_loop_table.py writes this) -->", "<!-- closed-loop-table: end -->"


def jump_line(out: Path) -> str:
    from hamr_cosim.cosim import run_scenario

    result = run_scenario(SCENARIO_DIR / "jump-cardstock.toml", out / "jump-cardstock")
    jump = result.metrics.get("jump", {})
    from hamr_cosim.model import load_model

    standing = float(load_model().statics.standing_equilibrium.com[2])
    rise = jump.get("height_mm", float("nan"))
    return (f"Jump on card-stock ({result.status}): COM apex {jump.get('apex_mm', float('nan')):.2f} mm at "
            f"{jump.get('apex_time_s', float('nan')) * 1e3:.0f} ms, a rise of {rise:.2f} mm = {rise / standing:.0%} of the "
            f"standing COM height ({standing:.2f} mm); largest tilt {result.metrics.get('max_tilt_deg', float('nan')):.1f}°. "
            f"Paper: 9.96 mm, 78 %.")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "paper")
    ap.add_argument("--only", nargs="*", default=None, help="conditions as FREQ:SURFACE (default: all 9)")
    ap.add_argument("--no-readme", action="store_true", help="do not rewrite README.md")
    args = ap.parse_args(argv)
    conditions = None
    if args.only:
        conditions = [(float(c.split(":")[0]), c.split(":")[1]) for c in args.only]
    t0 = time.perf_counter()
    rows = run_paper_trials(args.out, conditions,
                            progress=lambda r: print(f"{r.frequency_hz:g} Hz {r.surface}: gait {r.gait.status} "
                                                     f"{r.gait.metrics.get('mean_velocity_mm_per_cycle', float('nan')):.2f} "
                                                     f"mm/cycle, heuristic {r.heuristic.metrics.get('mean_velocity_mm_per_cycle', float('nan')):.2f}",
                                                     flush=True))
    table = markdown_table(rows)
    jump = jump_line(args.out)
    stamp = (f"*Written by `docs/closed_loop_table.py` on {datetime.now(timezone.utc):%Y-%m-%d} "
             f"({platform.machine()}, {time.perf_counter() - t0:.0f} s), from the runs in `{args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out}`.*")
    paper = (f"Paper (hardware, mean of the three surfaces): 2 Hz {PAPER[2]['closed_loop']} mm/cycle (manual "
             f"{PAPER[2]['manual']}), 10 Hz {PAPER[10]['closed_loop']} (card-stock {PAPER[10]['card_stock']}), 30 Hz "
             f"{PAPER[30]['closed_loop']}; optimised gaits 10-26 % faster than manual ones at the same power; slip "
             f"s̄ {PAPER_SLIP['plan'][0]} ± {PAPER_SLIP['plan'][1]} planned, {PAPER_SLIP['closed_loop'][0]} ± "
             f"{PAPER_SLIP['closed_loop'][1]} executed.")
    text = "\n\n".join([table, jump, paper, stamp])
    (ROOT / "docs" / "closed_loop.md").write_text("# The paper's closed-loop comparison, on our FMUs\n\n" + text + "\n")
    (args.out / "closed_loop.json").write_text(json.dumps({"table": table, "jump": jump}, indent=1))
    if not args.no_readme:
        readme = ROOT / "README.md"
        doc = readme.read_text()
        if START in doc and END in doc:
            doc = re.sub(re.escape(START) + ".*?" + re.escape(END), lambda _: f"{START}\n{text}\n{END}", doc, flags=re.S)
            readme.write_text(doc)
        else:
            print(f"README.md has no {START} ... {END} markers: table written to docs/closed_loop.md only")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
