"""`hamr-cosim report --paper`: the paper's trials (`hamr_cosim.paper_trials`: the 9 optimised
gaits, their heuristic baselines at full amplitude and at equal power, the jump), run or reused,
then their report; optionally the closed-loop table into a README between its markers.

    paper_report("docs/report", runs_dir="runs/paper", readme="README.md")
"""

from __future__ import annotations

import platform
import re
import time
from pathlib import Path

from hamr_cosim import paper_trials as pt
from hamr_cosim.paths import work_root
from hamr_cosim.report.inputs import ReportError
from hamr_cosim.report.report import Report, _shown, write_report

DEFAULT_RUNS = work_root() / "runs" / "paper"
README_START = "<!-- closed-loop-table: start (hamr-cosim report --paper writes this) -->"
README_END = "<!-- closed-loop-table: end -->"
LEG_RUNS = ("gait-2hz-cardstock", "gait-10hz-cardstock")  # the paper's Fig. 8 is the 2 Hz card-stock gait


def _trials(rows: list[pt.Condition], jump: pt.Trial) -> list[pt.Trial]:
    out = []
    for r in rows:
        out += [t for t in (r.gait, r.heuristic, r.heuristic_equal_power) if t is not None]
    return out + [jump]


def closed_loop_text(rows: list[pt.Condition], jump: pt.Trial, command: str, seconds: float, runs_dir: Path) -> str:
    """The closed-loop table, the jump's sentence, the paper's figures and where they came from."""
    trials = _trials(rows, jump)
    reused = sum(t.reused for t in trials)
    stamp = (f"*Written by `{command}` on {time.strftime('%Y-%m-%d', time.gmtime())} ({platform.machine()}, "
             f"{seconds:.0f} s; {len(trials) - reused} trial{'s' * (len(trials) - reused != 1)} run, {reused} "
             "reused: a finished run of the same scenario, plan and FMUs), from the runs in "
             f"`{_shown(runs_dir)}`.*")
    return "\n\n".join([pt.markdown_table(rows), pt.jump_line(jump), pt.paper_line(), stamp])


def write_readme_table(readme: Path | str, text: str) -> bool:
    """Put `text` between the closed-loop-table markers of `readme`; False if it has none."""
    readme = Path(readme)
    doc = readme.read_text()
    pattern = re.escape(README_START) + ".*?" + re.escape(README_END)
    if not re.search(pattern, doc, flags=re.S):
        return False
    readme.write_text(re.sub(pattern, lambda _: f"{README_START}\n{text}\n{README_END}", doc, flags=re.S))
    return True


def paper_report(out_dir: Path | str, runs_dir: Path | str | None = None, *, reuse: bool = True,
                 readme: Path | str | None = None, conditions=None, progress=None,
                 command: str | None = None) -> Report:
    """Run (or reuse) every paper trial into runs_dir (default runs/paper) and write the report to
    out_dir; with `readme`, also its closed-loop table between the README's markers.
    progress(trial) is called after each trial."""
    t0 = time.perf_counter()
    runs_dir = Path(runs_dir) if runs_dir is not None else DEFAULT_RUNS
    if command is None:
        command = f"hamr-cosim report --paper --out {_shown(Path(out_dir))}"
        if runs_dir.resolve() != DEFAULT_RUNS.resolve():
            command += f" --runs {_shown(runs_dir)}"
        if readme is not None:
            command += f" --readme {_shown(Path(readme))}"

    def each(condition: pt.Condition) -> None:
        if progress:
            for t in (condition.gait, condition.heuristic, condition.heuristic_equal_power):
                if t is not None:
                    progress(t)

    rows = pt.run_paper_trials(runs_dir, conditions, progress=each, reuse=reuse)
    jump = pt.run_jump(runs_dir, reuse=reuse)
    if progress:
        progress(jump)
    folders = [Path(t.run_dir) for t in _trials(rows, jump) if t.run_dir and (Path(t.run_dir) / "metrics.json").is_file()]
    text = closed_loop_text(rows, jump, command, time.perf_counter() - t0, runs_dir)
    intro = ("The paper's closed-loop comparison (Sec. V) on our FMUs: each optimised gait "
             "(`scenarios/gait-<f>hz-<surface>.toml`, its committed plan tracked with eq. 22), its baseline the "
             "heuristic trot at the same frequency and surface at full amplitude and at the gait's average input power, "
             "and the jump (`scenarios/jump-cardstock.toml`), as `hamr_cosim.paper_trials` runs them.")
    report = write_report(folders, out_dir, title="HAMR-VI: the paper's trials on our FMUs", leg_runs=list(LEG_RUNS),
                          sections=[("The closed-loop comparison", intro + "\n\n" + text)], command=command)
    if readme is not None and not write_readme_table(readme, text):
        raise ReportError(readme, f"has no {README_START} ... {README_END} markers: the table is in "
                                  f"{report.path} only")
    return report
