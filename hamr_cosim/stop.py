"""Stop requests from the outside: Ctrl-C (SIGINT), SIGTERM and SIGHUP, as a flag.

Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread happens to be:
inside an import (where a dependency's `except BaseException` swallowed it), inside a callback
from native code (an FMU's logger: printed and dropped), or in the middle of writing a file.  SIGTERM
and SIGHUP have no handler at all and kill the process with its buffers.  Here each of the three
only sets a flag, which the program checks where stopping is safe (`check`: between master steps,
between the phases of a command), and a second signal of any of them stops at once.

`raising()` marks a block (a long solver call that never checks) where a request raises at once.
`stop_signals()` installs the handlers for as long as its block runs and restores the previous
ones after; nested uses share one installation (the CLI installs them at start-up, so a Ctrl-C in
the first instant is a flag too; the master's own use inside is then a no-op).  Handlers can only
be installed from the main thread; elsewhere (a Dask worker thread) the block runs without them.
A SIGINT that is ignored (a background job: `cmd &` in a script) stays ignored.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(BaseException):
    """A stop request (signal `signum`); the exit code is 128 + signum.  A BaseException, as
    KeyboardInterrupt is, so `except Exception` does not swallow it, but not a KeyboardInterrupt,
    which click turns into "Aborted!" and exit code 1."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


_state = {"depth": 0, "previous": {}, "signum": None, "raising": False}
_lock = threading.Lock()


def _handle(signum, frame) -> None:
    if _state["signum"] is not None or _state["raising"]:  # the second request, or a block that stops at once
        _state["signum"] = signum
        raise Interrupted(signum)
    _state["signum"] = signum


def _install() -> bool:
    with _lock:
        if threading.current_thread() is not threading.main_thread():
            return False
        if _state["depth"] == 0:
            _state["signum"] = None
            for sig in SIGNALS:
                current = signal.getsignal(sig)
                if sig == signal.SIGINT and current is signal.SIG_IGN:
                    continue  # a background job: Ctrl-C is not ours to take
                _state["previous"][sig] = current
                signal.signal(sig, _handle)
        _state["depth"] += 1
        return True


def install_for_process() -> None:
    """The command line's first act: from here on the three signals are stop requests (flags)."""
    _install()


@contextmanager
def stop_signals():
    """Turn SIGINT, SIGTERM and SIGHUP into a stop flag for the block (see the module's text),
    also inside a `raising()` block."""
    installed = _install()
    before = _state["raising"]
    _state["raising"] = False
    try:
        yield
    finally:
        _state["raising"] = before
        if installed:
            with _lock:
                _state["depth"] -= 1
                if _state["depth"] == 0:
                    for sig, previous in _state["previous"].items():
                        # None: the previous handler was not installed from Python; the default is closest
                        signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
                    _state["previous"].clear()


@contextmanager
def raising():
    """Within the block a stop request raises `Interrupted` at once (for long library calls that
    never look at the flag: a planner's solve); one already pending raises on entry."""
    check()
    before = _state["raising"]
    _state["raising"] = True
    try:
        yield
    finally:
        _state["raising"] = before


def requested() -> int | None:
    """The signal number of a pending stop request, or None."""
    return _state["signum"]


def check() -> None:
    """Raise `Interrupted` if a stop was requested."""
    signum = _state["signum"]
    if signum is not None:
        raise Interrupted(signum)


def request(signum: int = signal.SIGINT) -> None:
    """Set the flag as the signal would, without one (from another thread: a Dask worker asked by
    the sweep's client to stop the trial it runs)."""
    _state["signum"] = signum


def clear() -> None:
    """Forget a pending request (after it has been acted on, e.g. between two trials)."""
    _state["signum"] = None


def ignore_in_child() -> None:
    """In a worker process: the parent decides when to stop, so the worker ignores the signals a
    terminal sends to the whole process group."""
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
