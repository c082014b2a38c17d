"""One exception family for everything guider-viz reports to a user.

Every error a user can cause (a bad file, a bad config, a bad label) is a
:class:`GuiderVizError`; the CLI prints its message and exits non-zero instead
of showing a traceback.
"""

from __future__ import annotations

from pathlib import Path


class GuiderVizError(Exception):
    """Base class of the errors guider-viz raises on purpose."""


class RecordingError(GuiderVizError):
    """A recording cannot be opened or read; the message names the file and the problem."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple:
        """Pickled with both arguments, so it crosses process and Ray boundaries intact."""
        return type(self), (self.path, self.problem)


class ConfigError(GuiderVizError):
    """A configuration file or value is invalid."""


class RobotModelError(GuiderVizError):
    """A robot description cannot be loaded or does not fit the joint states."""


class LabelError(GuiderVizError):
    """A label is invalid or the label store cannot be written."""
