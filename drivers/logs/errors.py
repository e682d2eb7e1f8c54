"""Errors raised by log readers: bad content and missing optional dependencies."""

from __future__ import annotations

import importlib

__all__ = ["LogFormatError", "MissingDependencyError", "require"]


class LogFormatError(ValueError):
    """A log file whose content cannot be read: names the file, the line (when known) and the problem."""

    def __init__(self, path, problem: str, line: int | None = None) -> None:
        self.path = str(path)
        self.problem = problem
        self.line = line
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {problem}")


class MissingDependencyError(ImportError):
    """An optional package needed for one format is not installed; the message names the extra."""


def require(module: str, extra: str, purpose: str):
    """Import ``module`` or raise MissingDependencyError telling how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{purpose} needs the optional package '{module}': pip install imutrack[{extra}]"
        ) from exc
