"""Atomic writes: a crash or a bad input never leaves a half-written file or folder behind."""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no flock, so no cleaning of stale folders
    fcntl = None


@contextlib.contextmanager
def atomic_path(path: str | Path, clean: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    The temporary keeps the target's suffix so that writers which dispatch on it (PLY, NPZ) work.
    It is locked while the write lasts, like a partial folder, and the temporaries that killed
    writes of ``path`` left are removed first (``clean``; a caller writing many files into one
    large folder, the feature cache, cleans that folder once with ``remove_stale_temporaries``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if clean:
        remove_stale_temporaries(path.parent, path.name)
    tmp_path, lock = _new_temporary(path)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
        if lock is not None:
            os.close(lock)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@functools.cache
def _libc():
    try:
        return ctypes.CDLL(None, use_errno=True)  # the C library this process already loaded
    except OSError:  # pragma: no cover - no C library to ask
        return None


def exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (Linux renameat2, macOS renamex_np).

    Returns False where the system or the file system cannot, so the caller falls back to two renames.
    """
    libc = _libc()
    try:
        if sys.platform.startswith("linux") and libc is not None and hasattr(libc, "renameat2"):
            at_fdcwd, rename_exchange = -100, 2
            ok = libc.renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0
        elif sys.platform == "darwin" and libc is not None and hasattr(libc, "renamex_np"):
            ok = libc.renamex_np(os.fsencode(a), os.fsencode(b), 0x2) == 0  # RENAME_SWAP
        else:
            return False
    except (AttributeError, TypeError, ValueError):  # pragma: no cover
        return False
    return ok


def _replace_folder(tmp: Path, path: Path) -> None:
    """Put the finished ``tmp`` at ``path``; at every instant ``path`` is the old folder or the new one."""
    if not path.exists():
        os.replace(tmp, path)
        return
    if exchange(tmp, path):
        _remove(tmp)  # tmp now holds the previous folder (or the link that pointed at it)
        return
    # No atomic swap here: two renames, with a short window in which ``path`` is missing and the
    # previous folder waits beside it under a name that says so, locked until it is removed.
    old = path.with_name(f".{path.name}.previous-{os.getpid()}.{_host()}")
    lock, _ = _lock(path)
    try:
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    finally:
        if lock is not None:
            os.close(lock)


def _remove(path: Path) -> None:
    if path.is_symlink():
        path.unlink()
    else:
        shutil.rmtree(path, ignore_errors=True)


def _lock(target: Path, folder: bool = True) -> tuple[int | None, str]:
    """Try to lock ``target``, a folder or (``folder`` False) a regular file, by an flock on itself:
    ``(fd, "locked")``, or ``(None, why not)``: "busy" (a live process holds it), "gone", "other" (a
    file that is not a regular one, never opened in a way that could block) or "unsupported" (this
    file system cannot tell)."""
    if fcntl is None:
        return None, "unsupported"
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(target, flags | (getattr(os, "O_DIRECTORY", 0) if folder else 0))
    except FileNotFoundError:
        return None, "gone"
    except OSError:
        return None, "unsupported"
    if not folder and not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        return None, "other"
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None, "busy"
    except OSError:  # e.g. NFS, where flock on a folder is refused
        os.close(fd)
        return None, "unsupported"
    return fd, "locked"


def _still_there(folder: Path, fd: int) -> bool:
    """``folder`` is still the folder ``fd`` was opened on (not removed, not replaced)."""
    try:
        return os.path.samestat(os.stat(folder, follow_symlinks=False), os.fstat(fd))
    except OSError:
        return False


@functools.cache
def _host() -> str:
    """This machine's name as it may appear in a file name."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:64] or "host"


def _new_locked(path: Path, make, what: str, folder: bool) -> tuple[Path, int | None]:
    """A new, empty temporary made by ``make()`` beside ``path``, locked for as long as the returned
    descriptor is open (None where the file system has no such locks)."""
    for _ in range(100):
        tmp = make()
        fd, state = _lock(tmp, folder=folder)
        if state == "unsupported":
            return tmp, None
        if state == "locked" and _still_there(tmp, fd):
            return tmp, fd
        if fd is not None:
            os.close(fd)
        # Another save took it for stale in the instant between its creation and the lock, and removes it.
    raise OSError(f"cannot create a temporary {what} beside {path} that stays (removed 100 times)")


def _new_partial(path: Path) -> tuple[Path, int | None]:
    """A new ``.NAME.XXXXXXXX.HOST.partial`` folder beside ``path``, locked (``_new_locked``)."""
    return _new_locked(path, lambda: Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=f".{_host()}.partial",
                                                           dir=path.parent)), "folder", folder=True)


def _new_temporary(path: Path) -> tuple[Path, int | None]:
    """A new ``.STEM.XXXXXXXX.HOST.tmpSUFFIX`` file beside ``path``, locked as ``_new_partial``'s folder."""
    def make() -> Path:
        fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".{_host()}.tmp{path.suffix}", dir=path.parent)
        os.close(fd)
        return Path(name)

    return _new_locked(path, make, "file", folder=False)


def _remove_unowned(folder: Path, pattern: re.Pattern, kind: str) -> list[Path]:
    """Remove the entries of ``folder`` whose names ``pattern`` matches and that no live process
    holds locked (``kind`` "folder" or "file"; links and other kinds of entries are left alone)."""
    try:
        with os.scandir(folder) as entries:
            candidates = [folder / e.name for e in entries if pattern.fullmatch(e.name)]
    except OSError:
        return []
    removed = []
    for candidate in candidates:
        if candidate.is_symlink() or not (candidate.is_dir() if kind == "folder" else candidate.is_file()):
            continue
        fd, state = _lock(candidate, folder=kind == "folder")
        if state != "locked":
            continue
        try:
            if _still_there(candidate, fd):
                if kind == "folder":
                    shutil.rmtree(candidate, ignore_errors=True)
                else:
                    candidate.unlink(missing_ok=True)
                removed.append(candidate)
        finally:
            os.close(fd)
    return removed


def _ours(name: str) -> str:
    """The part of a leftover's name after the target's: 8 random characters, this machine's name or none."""
    return re.escape(name) + r"\.[a-z0-9_]{8}(\." + re.escape(_host()) + ")?"


def remove_stale_partials(path: Path) -> list[Path]:
    """Remove the ``.NAME.XXXXXXXX.HOST.partial`` folders of ``path`` that no running process writes.

    A save killed midway (or a power cut) leaves its partial folder, and one killed just after the
    swap leaves the whole previous output under that name. A writer holds an flock on its partial
    folder from its creation to its end; the kernel releases it when the process dies, however it
    dies. So a partial folder whose lock can be taken belongs to no one alive and is removed, and
    one whose lock is held is a concurrent save's and is left alone. This is sound where a pid or
    an age is not: a pid is reused, a pid of another machine on a shared disk says nothing, and a
    slow save (a sequence of thousands of images) can be older than any bound. Some cluster file
    systems keep locks per machine, so only this machine's folders (its name is in theirs) and
    those of versions that wrote no machine name are judged; where the file system cannot lock a
    folder at all (some network file systems), nothing is removed.
    """
    return _remove_unowned(path.parent, re.compile(r"\." + _ours(path.name) + r"\.partial"), "folder")


def remove_stale_previous(path: Path) -> list[Path]:
    """Remove the ``.NAME.previous-PID.HOST`` folders of ``path`` left by saves killed between their
    two renames (systems without an atomic swap), by ``remove_stale_partials``' rule: the writer
    holds the old folder locked until it has removed it. Called once a new ``path`` is in place,
    since before that such a folder may be the only copy of the previous output."""
    host = re.escape(_host())
    return _remove_unowned(path.parent, re.compile(re.escape(f".{path.name}.previous-") + rf"[0-9]+(\.{host})?"),
                           "folder")


def remove_stale_temporaries(folder: Path, name: str | None = None) -> list[Path]:
    """Remove the ``.STEM.XXXXXXXX.HOST.tmpSUFFIX`` files of killed ``atomic_path`` writes of
    ``folder / name`` (of every file of ``folder`` when ``name`` is None), by ``remove_stale_partials``'
    rule: a writer holds its temporary locked until it is renamed into place or removed."""
    if name is None:
        pattern = r"\..+\.[a-z0-9_]{8}(\." + re.escape(_host()) + r")?\.tmp(\.[^.]*)?"
    else:
        stem, suffix = Path(name).stem, Path(name).suffix
        pattern = r"\." + _ours(stem) + r"\.tmp" + re.escape(suffix)
    return _remove_unowned(Path(folder), re.compile(pattern), "file")


@contextlib.contextmanager
def atomic_directory(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Build a whole folder under a temporary name and move it into place only when complete.

    An existing ``path`` is replaced only when ``overwrite`` is set, and only after the new one
    is finished (in one atomic swap where the system allows it), so a failed or killed run never
    destroys the previous output nor leaves a mix of old and new files. The partial folders that
    killed earlier writes of ``path`` left are removed first (``remove_stale_partials``), and the
    previous folders that killed two-rename swaps left once the new folder is in place.
    """
    path = Path(os.path.abspath(path))  # "." or "out/" must still have a name and a parent
    if path.is_symlink():  # a link to the output folder (e.g. on another disk): write where it points
        with contextlib.suppress(OSError, RuntimeError):  # a link loop is replaced like a file
            path = path.resolve()
    if path.exists() and not overwrite:
        raise FileExistsError(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partials(path)
    tmp, lock = _new_partial(path)
    try:
        yield tmp
        _replace_folder(tmp, path)
        if overwrite:
            remove_stale_previous(path)
    finally:
        if os.path.lexists(tmp):
            _remove(tmp)
        if lock is not None:
            os.close(lock)


@contextlib.contextmanager
def scratch_folder(parent: str | Path, name: str) -> Iterator[Path]:
    """A temporary ``.NAME.XXXXXXXX.HOST.scratch`` folder in ``parent``, removed on exit.

    A killed process cannot remove its scratch folder (hundreds of MB of cached activations), so
    each new one first removes those of ``name`` that no live process holds, by
    ``remove_stale_partials``' rule: the owner keeps its folder locked while it uses it.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    _remove_unowned(parent, re.compile(r"\." + _ours(name) + r"\.scratch"), "folder")
    target = parent / name
    folder, fd = _new_locked(target, lambda: Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=f".{_host()}.scratch",
                                                                   dir=parent)), "folder", folder=True)
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        if fd is not None:
            os.close(fd)
