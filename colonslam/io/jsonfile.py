"""JSON files read with one-line errors that name the file (the format checks are the caller's)."""

from __future__ import annotations

import json
from pathlib import Path

from colonslam.errors import ColonSLAMError, SequenceError
from colonslam.io.paths import check_regular_file


def read_json(path: Path, error: type[ColonSLAMError] = SequenceError, kind: str = "JSON", what: str = "JSON file",
              missing: str | None = None):
    """The parsed document; ``error`` (naming ``path``) when it cannot be read or is not valid
    ``kind`` (a document nested deeper than Python can parse is refused the same way). A FIFO or a
    folder is refused before it is opened, as not a ``what``. ``missing`` is the reason given when
    the file does not exist, where the caller can say more than the system ("only `colonslam
    simulate` writes this file")."""
    check_regular_file(path, error, what)
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise error(path, f"not valid {kind} (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise error(path, f"not valid {kind} (nested too deeply)") from None
    except FileNotFoundError as exc:
        raise error(path, missing or f"cannot read ({exc.strerror or exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(path, f"cannot read ({getattr(exc, 'strerror', None) or exc})") from None
