"""Reports of trials and sweeps: Markdown with PNG figures (`hamr-cosim report`).

    from hamr_cosim.report import write_report, paper_report
    write_report(["runs/gait-10hz-cardstock", "runs/sweep/sweep.parquet"], "reports/x")
    paper_report("docs/report")        # the paper's trials (run or reused), then their report

Figures: velocity per frequency × surface against the paper's hardware (Fig. 7a), leg x/z over one
cycle (Fig. 8 kind), the jump's COM height (Fig. 9 kind), slip / yaw drift / input power per trial,
and for sweep tables each metric against its swept keys and the robustness spreads.
"""

from hamr_cosim.report.inputs import ReportError, Run, Sweep, read_input, read_run, read_sweep
from hamr_cosim.report.report import Report, write_report


def paper_report(*args, **kwargs):
    """`hamr_cosim.report.paper.paper_report` (imported when called: it runs trials)."""
    from hamr_cosim.report.paper import paper_report as run

    return run(*args, **kwargs)


__all__ = ["Report", "ReportError", "Run", "Sweep", "paper_report", "read_input", "read_run", "read_sweep", "write_report"]
