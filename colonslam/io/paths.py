"""Path checks made before anything is opened or computed.

Inputs: a file about to be read must be a regular file (opening a FIFO blocks forever, a device
may never end). Outputs: where a result goes must be writable, and replacing something must be
what the user asked for. A run that computes for an hour and then cannot write (a read-only disk,
a path under a file) loses the hour; one that replaces an unrelated folder, or the input itself,
loses data.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from colonslam.errors import ColonSLAMError, OutputError, SequenceError


def check_regular_file(path: str | Path, error: type[ColonSLAMError] = SequenceError, what: str = "file") -> None:
    """Refuse, before it is opened, an existing ``path`` that is not a regular file.

    Opening a FIFO waits for a writer that never comes (the command hangs without a word) and a
    device can be read forever, so they are refused by their type. A path that does not exist or
    cannot be looked at is left to the caller's own open, which names that problem better.
    """
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return
    if stat.S_ISDIR(mode):
        raise error(path, f"is a folder, not a {what}")
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise error(path, f"is {kind}, not a regular {what}; refusing to open it")


def _nearest_existing(path: Path) -> Path:
    current = path
    while not os.path.lexists(current) and current != current.parent:
        current = current.parent
    return current


def _why_not(exc: OSError) -> str:
    if exc.errno == errno.EROFS:
        return "is on a read-only file system"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "is not writable (permission denied or immutable)"
    if exc.errno == errno.ENOSPC:
        return "has no space left"
    return f"cannot be written ({exc.strerror or exc})"


def check_folder_writable(folder: Path, for_path: Path) -> None:
    """``folder`` (or its nearest existing ancestor) must accept new entries: probed, not guessed."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise OutputError(for_path, f"cannot be created: {base} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".colonslam-probe-", dir=base))
    except OSError as exc:
        raise OutputError(for_path, f"cannot be written: {base} {_why_not(exc)}") from None


def _same_or_inside(inner: Path, outer: Path) -> bool:
    inner, outer = inner.resolve(), outer.resolve()
    return inner == outer or outer in inner.parents


def check_new_output(out: str | Path, overwrite: bool = False, inputs: Iterable[str | Path] = (),
                     is_ours: Callable[[Path], bool] | None = None, what: str = "output") -> None:
    """A folder that will be written whole (a map, a sequence): checked before the work starts.

    It must not be, nor contain, any input; an existing folder is replaced only with ``overwrite``
    and only when it is empty or ``is_ours`` recognises it (an earlier output of the same kind).
    Where it may lie inside an input sequence, ``layout.check_outside_submaps`` is the other half.
    """
    out = Path(out)
    for source in inputs:
        if source is not None and Path(source).exists() and _same_or_inside(Path(source), out):
            raise OutputError(out, f"is the input {Path(source)} or a folder holding it; writing the {what} "
                                   f"there would replace the input (choose another folder)")
    if os.path.lexists(out):
        if not out.is_dir():
            raise OutputError(out, "exists and is not a folder")
        try:
            empty = not any(out.iterdir())
        except OSError as exc:
            raise OutputError(out, f"cannot be read ({exc.strerror or exc})") from None
        if not empty:
            ours = is_ours(out) if is_ours is not None else False
            if not ours:
                raise OutputError(out, f"is a non-empty folder that holds no {what}; refusing to replace it "
                                       f"(choose a new or empty folder)")
            if not overwrite:
                raise OutputError(out, f"already holds a {what} (pass --overwrite to replace it)")
    check_folder_writable(out.parent, out)


def check_output_file(path: str | Path, not_inside: Iterable[str | Path | None] = (),
                      replaces: tuple[str, ...] = ()) -> None:
    """A file that will be written (atomically): not a folder, and its folder writable.

    It must not land inside any of the ``not_inside`` folders (a map folder: its files would be
    replaced, and a re-save drops anything else), and an existing file is replaced only when its
    suffix is one of ``replaces`` (when given): ``--out map.json`` must not turn a map into HTML.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(path, "is a folder; give a file name")
    for folder in not_inside:
        if folder is not None and Path(folder).is_dir() and _same_or_inside(path, Path(folder)):
            raise OutputError(path, f"is inside the input folder {Path(folder)}; write it elsewhere")
    if replaces and os.path.lexists(path) and path.suffix.lower() not in replaces:
        raise OutputError(path, f"exists and is not a {' or '.join(replaces)} file; refusing to replace it")
    check_folder_writable(path.parent, path)


def check_output_folder(folder: str | Path) -> None:
    """A folder that files will be written into (tables, figures, exports)."""
    folder = Path(folder)
    if os.path.lexists(folder) and not folder.is_dir():
        raise OutputError(folder, "exists and is not a folder")
    check_folder_writable(folder, folder)
