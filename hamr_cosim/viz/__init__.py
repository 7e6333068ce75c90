"""Rerun visualisation of trials: the trial recording (`recorder`), the 3-D robot (`robot3d`),
signal grouping (`signals`), the layout (`blueprint`), metrics / markers / scenario text
(`annotations`) and viewer helpers (`viewer`)."""

from hamr_cosim.viz.recorder import TrialContext, TrialRecorder, VizOptions, record_results

__all__ = ["TrialContext", "TrialRecorder", "VizOptions", "record_results"]
