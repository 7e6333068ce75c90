"""The trial's Rerun recording (`trial.rrd`, and a live viewer with `--live`). Every recorded
signal is a scalar time series on the `sim_time` timeline, entity `signals/<role>/<variable>` (a
vector variable is one entity with one series per element); `hamr_cosim.viz` adds the grouped plots,
the 3-D robot, the metrics, the scenario and the blueprint (see hamr_cosim/viz/recorder.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class TrialRecording:
    """The master's side of the recording.  The recording is evidence next to the results file,
    not a reason to lose it: a recording that fails (a full disk: Rerun's file writer stops with
    "File-writer thread shut down prematurely") is stopped and said so in `error`; the trial goes on
    to write its results and metrics.json."""

    def __init__(self, path: Path, name: str, columns: list[tuple[str, str]], live: bool | str = False):
        # live: False (file only), True (spawn a local viewer too) or a viewer's gRPC URL
        from hamr_cosim.viz.recorder import TrialRecorder

        self._viz = TrialRecorder(path, name, columns, live=live)
        self.rec = self._viz.rec
        self.live_error = self._viz.live_error
        self.groups = self._viz.raw
        self.error: str | None = None

    def _guarded(self, call, *args) -> None:
        if self.error is not None:
            return
        try:
            call(*args)
        except Exception as err:  # noqa: BLE001 - Rerun raises RuntimeError for its sinks' failures
            self.error = f"the recording stopped: {err}"

    def send(self, t: np.ndarray, values: np.ndarray) -> None:
        """A block of rows (times t, values[rows, columns])."""
        self._guarded(self._viz.send, t, values)

    def status(self, t: float, text: str, error: bool) -> None:
        self._guarded(self._viz.status, t, text, error)

    def close(self, metrics: dict | None = None, timeout_s: float = 120.0) -> None:
        """Finish the recording with the trial's metrics, waiting at most timeout_s: Rerun's disconnect waits forever on a
        file writer that has stopped (a full disk), so it runs in a thread of its own, and a stream
        that does not finish is left behind with the error said (and Rerun's exit-time flush of it
        unregistered, which would wait forever too)."""
        import threading

        def finish():
            if self.error is None:
                self._guarded(self._viz.close, metrics)
            else:  # after a failure: only release the stream
                try:
                    self.rec.disconnect()
                except Exception:  # noqa: BLE001
                    pass

        worker = threading.Thread(target=finish, name="hamr-cosim-recording-close", daemon=True)
        worker.start()
        worker.join(timeout_s)
        if worker.is_alive():
            import rerun

            from hamr_cosim.viz.recorder import disable_stream_cleanup

            rerun.unregister_shutdown()
            disable_stream_cleanup()
            self.error = self.error or f"the recording did not finish writing within {timeout_s:g} s (its writer stopped)"
