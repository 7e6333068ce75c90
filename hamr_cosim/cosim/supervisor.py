"""A trial survives its FMUs: the co-simulation loop runs in a worker process, supervised.

An FMU is native code: a segfault, an abort(), an exit() or a doStep that never returns would
otherwise take the master with it, and with it every row not yet on disk.  So the loop
(`stepping.step_loop`) runs in a child process forked for the trial, and the master's process
keeps everything that must survive: the results file, the recording, metrics.json.

* **Rows** travel through shared memory: the worker writes each recorded row into a ring buffer
  and then advances a counter; the supervisor drains the ring about 50 times a second (and the
  worker waits when the ring is full).  A row is committed before the step that follows it, so a
  crash keeps every row up to the step that crashed.
* **Blame**: before every FMU call the worker writes which FMU and which call (`stepping.OPEN` …
  `CLOSE`) into the same memory and counts the call.  A worker that dies is blamed on that call; a
  call that has not returned within `step_timeout_s` of wall time is a hang: the worker is killed
  and the trial fails naming the FMU and the call.
* **Stop**: the supervisor owns the signals (`stop.stop_signals`); the worker ignores them (a
  terminal's Ctrl-C reaches the whole process group) and stops at its next master step when the
  supervisor sets the stop word, or is killed if it does not within `STOP_GRACE_S`.  If the
  supervisor itself is killed (kill -9), the kernel kills the worker too (PR_SET_PDEATHSIG).

The worker is forked, not spawned: it starts in a millisecond with the already-checked system
(FMU model descriptions and all), where a spawned interpreter would re-import the project for
every trial.  It runs only the loop — numpy, fmpy and the FMUs — never the recording's threads.
"""

from __future__ import annotations

import ctypes
import faulthandler
import mmap
import multiprocessing
import os
import signal
import time as wallclock
import traceback
from pathlib import Path

import numpy as np

from hamr_cosim import stop
from hamr_cosim.cosim.stepping import OPERATIONS, STEP, Layout, LoopOutcome, Watch, step_loop
from hamr_cosim.cosim.system import System

POLL_S = 0.02  # how often the supervisor drains the ring and checks the worker
STOP_GRACE_S = 2.0  # a worker that has not stopped this long after being asked is killed
RING_ROWS = 4096

# the control words (int64) at the start of the shared memory
COMMITTED, CONSUMED, STOP, SLOT, OPERATION, CALLS = range(6)
N_WORDS = 8


class _Shared:
    """Anonymous shared memory (inherited by the forked worker): control words and the row ring."""

    def __init__(self, n_columns: int, rows: int = RING_ROWS):
        self.rows, self.width = rows, 1 + n_columns
        self._map = mmap.mmap(-1, 8 * (N_WORDS + rows * self.width))  # MAP_SHARED | MAP_ANONYMOUS
        self.words = np.frombuffer(self._map, dtype=np.int64, count=N_WORDS)
        self.ring = np.frombuffer(self._map, dtype=np.float64, offset=8 * N_WORDS).reshape(rows, self.width)
        self.words[:] = 0
        self.words[SLOT] = -1

    def close(self) -> None:
        del self.words, self.ring
        try:
            self._map.close()
        except BufferError:  # a view is still referenced (a traceback's frame): freed with it
            pass


class _RingRows:
    """The worker's `rows`: each row into the ring, then the commit counter."""

    def __init__(self, shared: _Shared):
        self.words, self.ring, self.rows = shared.words, shared.ring, shared.rows

    def append(self, t: float, row: np.ndarray) -> None:
        n = int(self.words[COMMITTED])
        while n - int(self.words[CONSUMED]) >= self.rows:  # full: the supervisor is behind
            wallclock.sleep(0.0005)
        slot = self.ring[n % self.rows]
        slot[0] = t
        slot[1:] = row
        self.words[COMMITTED] = n + 1  # after the row: x86-64 and aarch64 keep the stores' order here


class _WorkerWatch(Watch):
    def __init__(self, words: np.ndarray):
        super().__init__(lambda: bool(words[STOP]))
        self.words = words

    def __call__(self, slot: int, operation: int) -> None:
        w = self.words
        w[SLOT] = slot
        w[OPERATION] = operation
        w[CALLS] += 1


def _die_with_parent(parent: int) -> None:
    """PR_SET_PDEATHSIG: the kernel sends SIGKILL to this worker when the supervisor dies."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # not Linux: the worker notices a changed parent at its next row
        pass
    if os.getppid() != parent:  # the supervisor died before the call
        os._exit(1)


def _worker(system: System, layout: Layout, shared: _Shared, conn, workdir: Path, parent: int) -> None:
    stop.ignore_in_child()
    faulthandler.disable()  # an FMU's crash is the supervisor's to report, in one line, not a stack dump
    _die_with_parent(parent)
    try:
        outcome = step_loop(system, layout, _RingRows(shared), _WorkerWatch(shared.words), workdir)
        conn.send(("done", outcome))
    except BaseException:  # noqa: BLE001 - a bug in the loop: the supervisor reports it, no traceback on screen
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


class Supervised:
    """Run `step_loop` in a worker process; `sink.add_block(times, rows)` receives the rows,
    `sink.tick()` is called at every poll and `sink.hold()` once the worker has ended, before its
    last rows."""

    def __init__(self, system: System, layout: Layout, sink, workdir: Path, step_timeout_s: float):
        self.system, self.layout, self.sink, self.workdir = system, layout, sink, workdir
        self.timeout = step_timeout_s
        self.last_time: float | None = None

    def _drain(self, shared: _Shared) -> None:
        words, ring, rows = shared.words, shared.ring, shared.rows
        done, committed = int(words[CONSUMED]), int(words[COMMITTED])
        while done < committed:
            start = done % rows
            n = min(committed - done, rows - start)
            block = ring[start:start + n].copy()
            done += n
            words[CONSUMED] = done
            self.last_time = float(block[-1, 0])
            self.sink.add_block(block[:, 0], block[:, 1:])

    def _blame(self, shared: _Shared, what: str) -> dict:
        slot, operation = int(shared.words[SLOT]), int(shared.words[OPERATION])
        t = self.last_time if self.last_time is not None else self.system.scenario.spec.master.start_time
        if operation == 0 or not 0 <= slot < len(self.system.order):
            return {"fmu": None, "fmu_file": None, "time": t,
                    "message": f"the co-simulation worker {what} outside any FMU call"}
        role = self.system.roles[self.system.order[slot]]
        call = OPERATIONS[operation]
        where = f"during {call}" + (f" from t = {t:.6g} s" if operation == STEP else "")
        return {"fmu": role.name, "fmu_file": role.path.name, "time": t, "message": f"{what} {where}"}

    def run(self) -> LoopOutcome:
        ctx = multiprocessing.get_context("fork")
        shared = _Shared(len(self.layout.recorded))
        receive, send = ctx.Pipe(duplex=False)
        worker = ctx.Process(target=_worker, name="hamr-cosim-worker", daemon=True,
                             args=(self.system, self.layout, shared, send, self.workdir, os.getpid()))
        worker.start()
        send.close()
        outcome: LoopOutcome | None = None
        calls, calls_changed = -1, wallclock.monotonic()
        asked_to_stop = None
        try:
            while outcome is None:
                ready = receive.poll(POLL_S)
                alive = worker.is_alive()  # seen before the last look at the pipe: no outcome lost in between
                if not ready and not alive:
                    ready = receive.poll(0)
                if ready or not alive:  # the worker has ended (its outcome or its death): its last rows follow
                    self.sink.hold()
                self._drain(shared)
                self.sink.tick()
                now = wallclock.monotonic()
                if ready:
                    try:
                        kind, payload = receive.recv()
                    except (EOFError, OSError):  # the worker died with the pipe open
                        worker.join(5.0)
                        outcome = LoopOutcome("failed", self._blame(shared, self._death(worker)))
                        break
                    if kind == "done":
                        outcome = payload
                    else:
                        last = payload.strip().splitlines()[-1]
                        failure = self._blame(shared, "stopped by an internal error")
                        failure.update(message=f"internal error in the co-simulation loop: {last}", traceback=payload)
                        outcome = LoopOutcome("failed", failure)
                    break
                if not alive:
                    outcome = LoopOutcome("failed", self._blame(shared, self._death(worker)))
                    break
                if stop.requested() is not None and asked_to_stop is None:
                    shared.words[STOP] = 1
                    asked_to_stop = now
                if asked_to_stop is not None and now - asked_to_stop > STOP_GRACE_S:
                    worker.kill()
                    outcome = LoopOutcome("interrupted", self._blame(shared, "was killed, not stopping when asked,"))
                    break
                if int(shared.words[CALLS]) != calls:
                    calls, calls_changed = int(shared.words[CALLS]), now
                elif shared.words[OPERATION] != 0 and now - calls_changed > self.timeout:
                    worker.kill()
                    outcome = LoopOutcome("failed", self._blame(
                        shared, f"did not return within step_timeout_s = {self.timeout:g} s (a hang; the worker was killed)"))
                    break
        finally:
            if worker.is_alive():
                worker.join(STOP_GRACE_S)
            if worker.is_alive():
                worker.kill()
                worker.join()
            self.sink.hold()
            self._drain(shared)
            receive.close()
            shared.close()
        return outcome

    @staticmethod
    def _death(worker) -> str:
        code = worker.exitcode
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"crashed ({name})"
        return f"ended the process (exit code {code})"
