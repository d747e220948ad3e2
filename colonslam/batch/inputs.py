"""What each path given to ``colonslam batch`` is: a sequence, a video, a folder of frames, or a
folder holding any of these.

A sequence is mapped as it is; a video file or a folder of frames goes through the video front end
(``colonslam video``) first. Classification looks only at names and folder structure, never at
file contents, so it is cheap on a large archive: a file that is no video the front end can read
fails as that sequence's one-line error, like any other bad input, and the others go on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from colonslam.errors import SequenceError
from colonslam.io.images import IMAGE_SUFFIXES
from colonslam.io.layout import KEYFRAME_DIR, natural_key
from colonslam.io.paths import check_regular_file

# Containers OpenCV's reader commonly opens; any other file given by name is tried as a video too.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm")

Kind = Literal["sequence", "video", "frames"]


@dataclass(frozen=True)
class BatchInput:
    path: Path
    kind: Kind

    @property
    def needs_frontend(self) -> bool:
        return self.kind != "sequence"

    @property
    def name(self) -> str:
        """The output folder's name: a video's file name without its suffix, else the folder's name."""
        return self.path.stem if self.kind == "video" else self.path.name


def _is_sequence(folder: Path) -> bool:
    return any((d / KEYFRAME_DIR).is_dir() for d in folder.iterdir() if d.is_dir())


def _is_frame_folder(folder: Path) -> bool:
    return any(p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir())


def _is_video(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def _one(path: Path) -> BatchInput | None:
    """``path`` as one input, or None when it is a folder of inputs."""
    if path.is_file():
        return BatchInput(path, "video")
    if _is_sequence(path):
        return BatchInput(path, "sequence")
    if _is_frame_folder(path):
        return BatchInput(path, "frames")
    return None


def classify(path: str | Path) -> list[BatchInput]:
    """The inputs one command-line path stands for, in natural name order inside a folder.

    A file is a video; a folder is a sequence (sub-folders with KeyFrames/), a folder of frames
    (images directly inside), or else a folder whose children are sequences, videos or frame
    folders (an archive). Anything else is a one-line ``SequenceError``.
    """
    path = Path(path)
    if not path.exists():
        raise SequenceError(path, "does not exist")
    if not path.is_dir():
        check_regular_file(path, SequenceError, "video file")
    one = _one(path)
    if one is not None:
        return [one]
    found: list[BatchInput] = []
    for child in sorted(path.iterdir(), key=lambda p: natural_key(p.name)):
        if child.name.startswith("."):
            continue
        if _is_video(child):
            found.append(BatchInput(child, "video"))
        elif child.is_dir() and (_is_sequence(child) or _is_frame_folder(child)):
            found.append(_one(child))
    if not found:
        raise SequenceError(path, "neither a sequence, a video, a folder of frames, nor a folder holding these")
    return found
