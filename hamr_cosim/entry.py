"""The `hamr-cosim` console entry point, kept free of imports so that its first act, before the
command line's heavier imports, is to turn Ctrl-C, SIGTERM and SIGHUP into stop requests
(`hamr_cosim.stop`): a signal in the first instant is then a clean stop, not a traceback from the
middle of an import (or a Ctrl-C swallowed by a dependency that catches BaseException there)."""

from __future__ import annotations

import sys


def main() -> None:  # pragma: no cover - exercised by the CLI tests through the installed script
    from hamr_cosim import stop

    stop.install_for_process()
    from hamr_cosim.cli import run_app

    sys.exit(run_app())
