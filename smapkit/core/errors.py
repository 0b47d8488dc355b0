"""Errors a user can act on. The CLI prints them as one line, without a traceback."""
from __future__ import annotations

from pathlib import Path


class SmapkitError(Exception):
    """A problem with the user's input or configuration, with the fix in its message."""


class DataError(SmapkitError):
    """Bad input data: names the file (and line) and the problem."""

    def __init__(self, path: str | Path, problem: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.problem = problem
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {problem}")


class MissingWeightsError(SmapkitError):
    """A weights file that does not exist (``path``): not trained yet, or a wrong path."""

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = Path(path)
        super().__init__(message)


class PluginError(SmapkitError):
    """An unknown or broken plugin."""
