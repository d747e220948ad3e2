"""Which folders of a sequence are submaps, and which files of a submap are its keyframes.

A submap's id is its position in the natural order of the submap folders, and labels refer to
those ids. A folder that looks like a submap but is not readable as one (``KeyFrames`` misnamed,
a broken symlink or a symlink loop, images without their ``KeyFrames`` folder) would silently
shift the id of every submap after it, so it stops the run with the reason instead of being skipped.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from colonslam.errors import OutputError, SequenceError
from colonslam.io.images import IMAGE_SUFFIXES

KEYFRAME_DIR = "KeyFrames"
RESERVED_DIRS = {"ground_truth"}
SUBMAP_FILES = ("keyframes.json", "points.ply")
# Suffixes of images we do not read: finding them in KeyFrames/ means keyframes would be missed.
OTHER_IMAGE_SUFFIXES = (".bmp", ".tif", ".tiff", ".webp", ".gif", ".jp2", ".exr")
# Frame numbers beyond this cannot be turned into timestamps exactly (2^53: float precision).
MAX_FRAME = 2**53
_DIGITS = re.compile(r"([0-9]+)")
_SHIFT = "fix it or move it out of the sequence (skipping it would shift the ids of the submaps after it)"


def natural_key(text: str) -> tuple:
    """Order '2' before '10' and 'f_9' before 'f_10' (ASCII digits only: '1²' is just text)."""
    return tuple(int(t) if t.isascii() and t.isdigit() else t for t in _DIGITS.split(text))


def frame_from_name(name: str) -> int | None:
    digits = _DIGITS.findall(Path(name).stem)
    return int(digits[-1]) if digits else None


def _skeleton(name: str) -> str:
    """'submap_093' -> 'submap_#': folders named in the same pattern are meant to be alike."""
    return _DIGITS.sub("#", name)


def _looks_like_keyframes(name: str) -> bool:
    """'keyframes', 'Key_Frames', 'key frame': a keyframes folder under a wrong name."""
    return name.casefold().replace("_", "").replace(" ", "").replace("-", "") in ("keyframes", "keyframe")


def _entries(folder: Path) -> list[Path]:
    try:
        return sorted(folder.iterdir())
    except OSError as exc:
        raise SequenceError(folder, f"cannot list folder ({exc.strerror or exc})") from None


def _unreadable(path: Path) -> str | None:
    """Why ``path`` (a symlink or a folder) cannot be used, or None when it can."""
    try:
        os.stat(path)
    except OSError as exc:
        if path.is_symlink():
            return "is a broken symlink or a symlink loop"
        return f"cannot be read ({exc.strerror or exc})"
    return None


def _not_a_submap(folder: Path) -> str | None:
    """Why a folder without a usable KeyFrames/ still looks like a submap, or None."""
    keyframes = folder / KEYFRAME_DIR
    if keyframes.is_symlink() or os.path.lexists(keyframes):
        problem = _unreadable(keyframes)
        return f"{KEYFRAME_DIR} {problem}" if problem else f"{KEYFRAME_DIR} is not a folder"
    children = _entries(folder)
    for child in children:
        if _looks_like_keyframes(child.name) and child.is_dir():
            return f"has {child.name}/ but the keyframes folder must be named exactly {KEYFRAME_DIR}/"
    for child in children:
        if child.name in SUBMAP_FILES:
            return f"holds {child.name} but no {KEYFRAME_DIR}/ folder"
    if any(c.suffix.lower() in IMAGE_SUFFIXES for c in children):
        return f"holds images but no {KEYFRAME_DIR}/ folder (they must be in {folder.name}/{KEYFRAME_DIR}/)"
    return None


def find_submap_dirs(root: Path) -> list[Path]:
    """The submap folders of a sequence in id order; refuses folders that only look like submaps."""
    submaps, others, broken = [], [], []
    for entry in _entries(root):
        if entry.name.startswith(".") or entry.name in RESERVED_DIRS:
            continue
        if entry.is_symlink() and _unreadable(entry):
            broken.append(entry)
            continue
        if not entry.is_dir():
            continue
        if (entry / KEYFRAME_DIR).is_dir():
            submaps.append(entry)
            continue
        problem = _not_a_submap(entry)
        if problem is not None:
            raise SequenceError(entry, f"looks like a submap but {problem}; {_SHIFT}")
        others.append(entry)
    patterns = {_skeleton(d.name) for d in submaps}
    for entry in broken + others:
        if _skeleton(entry.name) in patterns:
            problem = _unreadable(entry) if entry in broken else f"has no {KEYFRAME_DIR}/ folder"
            raise SequenceError(entry, f"named like the submap folders but {problem}; {_SHIFT}")
    if not submaps:
        raise SequenceError(root, f"no submap folders found (expected <submap>/{KEYFRAME_DIR}/*.png)")
    return sorted(submaps, key=lambda d: natural_key(d.name))


def submap_clash(root: Path, folder: Path) -> str | None:
    """Why a new folder at ``folder`` would change what the sequence at ``root`` reads as its submaps, or None.

    A map written to ``SEQ/002`` beside submaps ``000`` and ``001`` is a folder named like a
    submap without ``KeyFrames/``: every later read of the sequence stops at it. One written inside
    a submap folder is written into the input, and one named ``keyframes`` makes its parent look
    like a submap. Folders that the sequence ignores (names starting with '.', ``ground_truth``)
    and other names are fine. ``root`` must be a readable sequence.
    """
    root = Path(root).resolve()
    try:
        parts = Path(folder).resolve().relative_to(root).parts
    except ValueError:
        return None  # not inside the sequence
    if not parts or parts[0].startswith(".") or parts[0] in RESERVED_DIRS:
        return None
    top = root / parts[0]
    if (top / KEYFRAME_DIR).is_dir():
        return f"{parts[0]} is one of its submap folders"
    if _skeleton(parts[0]) in {_skeleton(d.name) for d in find_submap_dirs(root)}:
        return f"{parts[0]} is named like its submap folders"
    if any(_looks_like_keyframes(part) for part in parts[1:2]):
        return f"a folder named {parts[1]} would make {parts[0]} look like a submap"
    return None


def check_outside_submaps(out: str | Path, roots, what: str = "output") -> None:
    """Refuse an output folder ``out`` that a sequence among ``roots`` would read as (part of) a submap
    (``submap_clash``): the sequence would no longer load. Roots that are no readable sequence are
    skipped; reading them reports their own problem."""
    for root in roots:
        if root is None or not is_sequence_folder(Path(root)):
            continue
        try:
            clash = submap_clash(Path(root), Path(out))
        except (SequenceError, OSError):
            continue
        if clash:
            raise OutputError(out, f"is inside the sequence {Path(root)}, where {clash}: the {what} would be read "
                                   f"as a submap and the sequence would no longer load (write the {what} elsewhere)")


def keyframe_images(submap_dir: Path) -> dict[str, Path]:
    """The PNG/JPEG files of a submap's KeyFrames/ by name; refuses unusable entries."""
    folder = submap_dir / KEYFRAME_DIR
    images = {}
    for entry in _entries(folder):
        suffix = entry.suffix.lower()
        if suffix in OTHER_IMAGE_SUFFIXES:
            raise SequenceError(entry, f"only PNG and JPEG keyframes are read (convert the {suffix} images)")
        if suffix not in IMAGE_SUFFIXES:
            continue
        if not entry.is_file():
            problem = _unreadable(entry) if entry.is_symlink() else "is not a regular file"
            raise SequenceError(entry, f"keyframe {problem or 'is not a regular file'}")
        images[entry.name] = entry
    if not images:
        raise SequenceError(folder, "submap has no keyframe images (*.png, *.jpg)")
    return images


def is_sequence_folder(path: Path) -> bool:
    """True for a folder holding a sequence (what ``--overwrite`` may replace)."""
    try:
        return (path / "sequence.json").is_file() or any((d / KEYFRAME_DIR).is_dir() for d in path.iterdir())
    except OSError:
        return False
