"""Errors a user can act on: each names the file and the problem in one line.

The CLI prints ``str(error)`` and exits with code 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path


class ColonSLAMError(Exception):
    """Bad input or a missing resource, reported as ``<path>: <reason>``."""

    def __init__(self, path: str | Path | None, reason: str):
        self.path = Path(path) if path is not None else None
        self.reason = reason
        super().__init__(f"{path}: {reason}" if path is not None else reason)


class SequenceError(ColonSLAMError):
    """A sequence folder, keyframe, pose, point cloud or label file is unusable."""


class MapError(ColonSLAMError):
    """A saved topological map is missing, malformed or of an unknown version."""


class ConfigError(ColonSLAMError):
    """A configuration file or option has an unknown key or a bad value."""


class WeightsError(ColonSLAMError):
    """A model weight file is missing; the reason carries the exact install command."""


class OutputError(ColonSLAMError):
    """An output path that cannot be written (read-only, under a file) or must not be (the input)."""


def warn(path: str | Path | None, reason: str) -> None:
    """One line on stderr for input that is legal but probably not what the user meant."""
    print(f"warning: {path}: {reason}" if path is not None else f"warning: {reason}", file=sys.stderr, flush=True)
