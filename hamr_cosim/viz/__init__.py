"""Rerun visualisation of trials: the trial recording (`recorder`), the 3-D robot (`robot3d`),
signal grouping (`signals`), the layout (`blueprint`), metrics / markers / scenario text
(`annotations`) and viewer helpers (`viewer`)."""

import os

# Rerun reads RUST_LOG once, when it is imported (every import of rerun in the project is below this
# package).  Its file sink warns on every trial that the file has no footer, which is our choice
# (hamr_cosim/viz/recorder.py, open_stream): that one warning is not shown; every other stays.
_QUIET_FOOTER = "re_log_encoding::rrd::file_sink=error"
if _QUIET_FOOTER not in os.environ.get("RUST_LOG", ""):
    os.environ["RUST_LOG"] = ",".join(x for x in (os.environ.get("RUST_LOG") or "warn", _QUIET_FOOTER))

from hamr_cosim.viz.recorder import RerunRecorder, TrialContext, TrialRecorder, VizOptions, record_results  # noqa: E402

__all__ = ["RerunRecorder", "TrialContext", "TrialRecorder", "VizOptions", "record_results"]
