"""The one error type a bad scenario raises: it names the file, the key and the fix."""

from __future__ import annotations

from pathlib import Path


class ScenarioError(Exception):
    """A scenario that cannot run. `str()` is the single message shown to the user."""

    def __init__(self, file: str | Path | None, key: str, problem: str, fix: str):
        self.file = str(file) if file is not None else "<scenario>"
        self.key = key or "(top level)"
        self.problem = problem
        self.fix = fix
        super().__init__(f"{self.file}: [{self.key}] {problem} Fix: {fix}")
