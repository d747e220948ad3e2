"""Errors a user can act on: each names the file and the problem in one line.

The CLI prints ``one_line(str(error))`` and exits with code 2; anything else is a bug and keeps its
traceback. What a message echoes (file names, values from a file) comes from the input, so it is
made safe to show on a terminal: control characters are escaped (a file name holding ESC could
retitle or clear the terminal), bytes of a name that is not UTF-8 are shown as ``\\xff``, and a
400-digit number is cut rather than printed whole.
"""

from __future__ import annotations

import codecs
import re
import sys
from pathlib import Path

# C0 controls, DEL, C1 controls and lone surrogates (a byte of a non-UTF-8 name, as Python decodes it)
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff]")
_LONG_NUMBER = re.compile(r"\d{61,}")
SHORT_LIMIT = 60


def _escape(char: str) -> str:
    code = ord(char)
    if 0xDC80 <= code <= 0xDCFF:  # os.fsdecode's stand-in for the byte code - 0xDC00
        return f"\\x{code - 0xDC00:02x}"
    return f"\\u{code:04x}" if code > 0xFF else f"\\x{code:02x}"


def printable(text: str) -> str:
    """``text`` with control characters and undecodable name bytes escaped (``\\x1b``, ``\\xff``)."""
    return _UNPRINTABLE.sub(lambda m: _escape(m.group()), text)


def one_line(text: str) -> str:
    """A message as a terminal may show it: one line, numbers of more than 60 digits cut, escaped."""
    text = " ".join(text.split())
    text = _LONG_NUMBER.sub(lambda m: f"{m.group()[:20]}…({len(m.group())} digits)", text)
    return printable(text)


def short(value) -> str:
    """``repr(value)`` for a message, cut with '…' beyond about 60 characters (a 400-digit number, a
    10,000-character name): the line must stay readable, and the value is in the file anyway."""
    text = repr(value)
    if len(text) <= SHORT_LIMIT:
        return text
    unit = "digits" if isinstance(value, int) and not isinstance(value, bool) else "characters"
    return f"{text[:SHORT_LIMIT - 20]}…({len(text)} {unit})"


def _escape_name_bytes(error: UnicodeError) -> tuple[str, int]:
    """Codec error handler: undecodable name bytes as ``\\xff``, anything else unencodable as ``\\u....``."""
    if not isinstance(error, UnicodeEncodeError):
        raise error
    return "".join(_escape(c) if 0xDC80 <= ord(c) <= 0xDCFF else c.encode("ascii", "backslashreplace").decode()
                   for c in error.object[error.start:error.end]), error.end


ESCAPE_NAMES = "colonslam-escape"
codecs.register_error(ESCAPE_NAMES, _escape_name_bytes)


class ColonSLAMError(Exception):
    """Bad input or a missing resource, reported as ``<path>: <reason>``."""

    def __init__(self, path: str | Path | None, reason: str):
        self.path = Path(path) if path is not None else None
        self.reason = reason
        super().__init__(f"{printable(str(path))}: {reason}" if path is not None else reason)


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
    message = f"{path}: {reason}" if path is not None else reason
    print(f"warning: {one_line(message)}", file=sys.stderr, flush=True)
