"""What the master tells the rest of the world about a trial while it runs: an observer interface.

The master writes the results file and metrics.json itself; everything else that follows a trial
(the Rerun recording of `hamr_cosim.viz`, a notebook's live plot, a test's probe) is a
`TrialObserver` handed to `run_cosimulation(..., observers=[...])`.  The master calls

1. `start(trial)` once, with the checked system and what the run knows before the first step
   (`TrialStart`: the scenario, the recorded columns and their units, the plan, the run folder);
2. `rows(t, values)` with blocks of rows as they reach the results file (the same values, at full
   precision, in the order of `TrialStart.columns`);
3. `finish(end)` once, with the status and the metrics (`TrialEnd`), even after a failure or a stop.

An observer is evidence next to the results, never a reason to lose them: `Observers` calls each one
guarded, so an observer that raises (a full disk under Rerun's file writer) is stopped and its error
noted, and the trial goes on; a `finish` that does not return within its time is left behind
(`abandon()`) and said so.  The cosim layer imports no observer: the caller composes them
(`hamr_cosim.trial.run_scenario` adds the Rerun recorder).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from hamr_cosim.scenario.loader import LoadedScenario


@dataclass(frozen=True)
class TrialStart:
    """What a trial is, before its first step."""

    name: str  # the scenario's name
    run_folder: Path
    scenario: "LoadedScenario"
    columns: list[tuple[str, str]]  # the recorded (role, variable), in the order of the rows' values
    units: dict[str, dict]  # "role.variable" -> {"unit": FMI unit name, "si_factor": its factor to SI}
    plan_file: Path | None  # the plan CSV the controller plays, if any


@dataclass(frozen=True)
class TrialEnd:
    """How the trial ended."""

    status: str  # "ok" | "failed" | "interrupted"
    text: str  # one line for a person: "run completed", or what failed or stopped it
    sim_end: float  # simulated time of the last row, s
    metrics: dict  # the trial's metrics (or {"error": ...})
    hurry: bool = False  # the disk is full: an observer writing files should not wait for them


class TrialObserver(Protocol):
    """A consumer of a trial.  `files` names what it wrote (reported in the run's result) and
    `summary` what it adds to metrics.json; both may be empty."""

    files: dict[str, Path]
    summary: dict

    def start(self, trial: TrialStart) -> None: ...

    def rows(self, t: np.ndarray, values: np.ndarray) -> None: ...

    def finish(self, end: TrialEnd) -> None: ...

    def abandon(self) -> None:
        """`finish` did not return in time (a writer that stopped): release what would wait on it
        at the interpreter's exit."""


@dataclass
class Observers:
    """The master's side: every observer called guarded, in order; a failure stops that observer only."""

    members: list = field(default_factory=list)
    errors: dict[int, str] = field(default_factory=dict)

    def _call(self, k: int, method: str, *args) -> None:
        if k in self.errors and method != "finish":  # a failed observer is only told the end, to release what it holds
            return
        try:
            getattr(self.members[k], method)(*args)
        except Exception as err:  # noqa: BLE001 - an observer's failure is its own, never the trial's
            self.errors.setdefault(k, f"stopped: {err}")

    def start(self, trial: TrialStart) -> None:
        for k in range(len(self.members)):
            self._call(k, "start", trial)

    def rows(self, t: np.ndarray, values: np.ndarray) -> None:
        for k in range(len(self.members)):
            self._call(k, "rows", t, values)

    def finish(self, end: TrialEnd, timeout_s: float) -> None:
        """Each observer's finish, waiting at most timeout_s for it: a finish that waits on a writer
        that has stopped (Rerun's disconnect on a full disk waits forever) runs in a thread of its own."""
        for k, obs in enumerate(self.members):
            worker = threading.Thread(target=self._call, args=(k, "finish", end), name="hamr-cosim-observer-finish",
                                      daemon=True)
            worker.start()
            worker.join(timeout_s)
            if worker.is_alive():
                late = f"did not finish within {timeout_s:g} s (its writer stopped)"
                self.errors[k] = f"{self.errors[k]}; {late}" if k in self.errors else late
                try:
                    obs.abandon()
                except Exception:  # noqa: BLE001 - nothing more to save
                    pass

    def files(self) -> dict[str, Path]:
        return {name: path for obs in self.members for name, path in obs.files.items()}

    def summary(self) -> dict:
        return {key: value for obs in self.members for key, value in obs.summary.items()}

    def notes(self) -> list[str]:
        """One line per observer that stopped, naming what it wrote."""
        out = []
        for k, error in sorted(self.errors.items()):
            obs = self.members[k]
            what = ", ".join(p.name for p in obs.files.values()) or type(obs).__name__
            out.append(f"{what}: {error}")
        return out
