"""The trial's Rerun recording (`trial.rrd`): every recorded signal as a scalar time series on
the `sim_time` timeline, entity `signals/<role>/<variable>` (a vector variable is one entity with
one series per element). The visualisation issue adds the 3-D robot and a blueprint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from hamr_cosim.cosim.system import ELEMENT


class TrialRecording:
    def __init__(self, path: Path, name: str, columns: list[tuple[str, str]], live: bool = False):
        # A fixed recording id: repeated runs of a scenario are the same recording in the viewer.
        self.rec = rr.RecordingStream("hamr-cosim", recording_id=name)
        self.live_error = None
        if live:
            try:  # a viewer next to the file: the trial is recorded either way
                self.rec.spawn(connect=False)
                self.rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink())
            except Exception as err:  # noqa: BLE001 - no viewer (headless machine): keep the file
                self.live_error = str(err)
                self.rec.save(str(path))
        else:
            self.rec.save(str(path))
        groups: dict[str, list[int]] = {}
        for j, (role, var) in enumerate(columns):
            m = ELEMENT.match(var)
            base = m.group(1) if m else var
            groups.setdefault(f"signals/{role}/{base}", []).append(j)
        self.groups = groups

    def send(self, t: np.ndarray, values: np.ndarray) -> None:
        """A block of rows (times t, values[rows, columns])."""
        if len(t) == 0:
            return
        index = [rr.TimeColumn("sim_time", duration=t)]
        for entity, cols in self.groups.items():
            block = values[:, cols]
            # a 2-D block is one batch of len(cols) scalars per row: one series per element
            data = rr.Scalars.columns(scalars=block if len(cols) > 1 else block[:, 0])
            self.rec.send_columns(entity, indexes=index, columns=data)
        self.rec.flush()

    def status(self, t: float, text: str, error: bool) -> None:
        self.rec.set_time("sim_time", duration=t)
        self.rec.log("run/status", rr.TextLog(text, level=rr.TextLogLevel.ERROR if error else rr.TextLogLevel.INFO))
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
