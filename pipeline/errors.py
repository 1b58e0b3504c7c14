"""The one error hierarchy of mocap.

Every error the library raises on purpose derives from :class:`MocapError`. Each carries a one-line
message that names where the problem is (file and line, config key, joint and frame) and what is
wrong. Only the CLI turns these into exit codes: 1 for a failed input, 2 for usage and config
errors, 3 for infrastructure errors worth a retry; any other exception is a bug (4).
"""

from __future__ import annotations

from pathlib import Path


class MocapError(Exception):
    """Base class of every error mocap raises on purpose."""

    exit_code: int = 1


class InputError(MocapError):
    """A data file cannot be read: malformed, truncated, or not what its extension says.

    ``str(error)`` is ``"<file>:<line>: <what is wrong>"`` when the line is known.
    """

    def __init__(self, path: str | Path | None, message: str, *, line: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.reason = message
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")


class MotionError(MocapError):
    """A Skeleton or Motion failed validation (shape, NaN, non-unit quaternion, bad hierarchy)."""


class ConfigError(MocapError):
    """A config file, a ``--set`` override or a stage config is invalid."""

    exit_code = 2


class UsageError(MocapError):
    """The command line itself is wrong (missing input, bad option value)."""

    exit_code = 2


class PluginError(MocapError):
    """A stage or converter plug-in is missing, or was registered with the wrong shape."""

    exit_code = 2


class InfrastructureError(MocapError):
    """Something around the run failed, not an input: a scheduler out of reach, a lost worker pool.
    Farms should retry the task (exit status 3)."""

    exit_code = 3


class StageError(MocapError):
    """A stage failed on an input in a way that is not the input file's fault."""


class CacheError(MocapError):
    """The cache folder cannot be used (not writable, not a cache)."""

    exit_code = 2
