"""The folder a live run writes: ``sequence/`` (grows submap by submap), ``map/``, ``live.json``.

A submap folder appears in ``sequence/`` in one rename once it is complete (it is assembled under a
hidden name, which sequence readers skip), so the sequence reads as valid at every instant. The map
is saved whole after every decision by ``save_map`` (built beside, swapped in). ``live.json`` is the
run's identity (input and settings: what ``--resume`` must match) and its progress, for the explorer
and for benchmarks; it is replaced atomically too.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from colonslam.errors import OutputError, SequenceError
from colonslam.frontend.workdir import work_dir_for
from colonslam.io.atomic import atomic_write_text
from colonslam.io.images import IMAGE_SUFFIXES
from colonslam.io.jsonfile import read_json
from colonslam.io.layout import find_submap_dirs, is_sequence_folder
from colonslam.io.model import Camera, Sequence
from colonslam.io.paths import check_regular_file
from colonslam.io.sequence import sequence_json

LIVE_FORMAT = "colonslam-live"
LIVE_VERSION = 1
STATUS_FILE = "live.json"
VIDEO, FRAME_FOLDER, SEQUENCE = "video", "frames", "sequence"


@dataclass(frozen=True)
class LiveFolder:
    root: Path

    @property
    def sequence(self) -> Path:
        return self.root / "sequence"

    @property
    def map(self) -> Path:
        return self.root / "map"

    @property
    def status(self) -> Path:
        return self.root / STATUS_FILE

    @property
    def frontend_work(self) -> Path:
        """Where the front end keeps what it needs to resume (``colonslam video``'s work folder)."""
        return work_dir_for(self.sequence)


def input_kind(path: str | Path) -> str:
    """VIDEO (a file), SEQUENCE (a sequence folder, replayed) or FRAME_FOLDER (a folder of images)."""
    path = Path(path)
    if not path.exists():
        raise SequenceError(path, "input does not exist")
    if not path.is_dir():
        check_regular_file(path, SequenceError, "video file")
    if path.is_file():
        return VIDEO
    if is_sequence_folder(path):
        return SEQUENCE
    if any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir() if p.is_file()):
        return FRAME_FOLDER
    raise SequenceError(path, "is neither a video file, a folder of frames nor a sequence folder")


def is_live_folder(path: Path) -> bool:
    return (Path(path) / STATUS_FILE).is_file()


def read_status(folder: LiveFolder) -> dict:
    data = read_json(folder.status, OutputError, "JSON for a live run's status")
    if not isinstance(data, dict) or data.get("format") != LIVE_FORMAT or data.get("version") != LIVE_VERSION:
        raise OutputError(folder.status, f"not a status file of this version of colonslam live "
                                         f"(expected format {LIVE_FORMAT!r}, version {LIVE_VERSION})")
    return data


def check_folder(root: str | Path, identity: dict, resume: bool, overwrite: bool,
                 inputs: tuple[Path, ...] = ()) -> tuple[LiveFolder, dict | None]:
    """The live folder to write and the status of the run it resumes (None: a fresh run), checked
    and nothing written: a folder that holds something other than a live run is never touched, and
    a live run of another input or other settings is resumed only by starting it over."""
    folder = LiveFolder(Path(os.path.abspath(root)))
    for path in inputs:
        inside = Path(os.path.abspath(path))
        if folder.root == inside or inside in folder.root.parents or folder.root in inside.parents:
            raise OutputError(folder.root, f"overlaps the input {path}: write the live run elsewhere")
    if folder.root.exists() and not folder.root.is_dir():
        raise OutputError(folder.root, "exists and is not a folder")
    occupied = folder.root.is_dir() and any(folder.root.iterdir())
    if occupied and not is_live_folder(folder.root):
        raise OutputError(folder.root, "is a non-empty folder that holds no live run; refusing to write into it")
    if resume:
        if not occupied:
            raise OutputError(folder.root, "holds no live run to resume (start one without --resume)")
        status = read_status(folder)
        if status.get("identity") != identity:
            raise OutputError(folder.status, "is a live run of another input or other settings; rerun that "
                                             "command to resume it, or pass --overwrite to start over")
        return folder, status
    if occupied and not overwrite:
        raise OutputError(folder.root, "already holds a live run: pass --resume to continue it, or --overwrite "
                                       "to start over")
    return folder, None


def prepare_folder(root: str | Path, identity: dict, resume: bool, overwrite: bool,
                   inputs: tuple[Path, ...] = ()) -> tuple[LiveFolder, dict | None]:
    """``check_folder``, then the folder made ready: an overwritten live run's files removed."""
    folder, status = check_folder(root, identity, resume, overwrite, inputs)
    if status is None and is_live_folder(folder.root):
        for path in (folder.sequence, folder.map, folder.frontend_work):
            shutil.rmtree(path, ignore_errors=True)
        folder.status.unlink(missing_ok=True)
    folder.root.mkdir(parents=True, exist_ok=True)
    folder.sequence.mkdir(exist_ok=True)
    return folder, status


def published(folder: LiveFolder) -> list[Path]:
    """The submap folders published so far, in id order."""
    if not folder.sequence.is_dir() or not any(d for d in folder.sequence.iterdir() if not d.name.startswith(".")
                                               and d.is_dir()):
        return []
    return find_submap_dirs(folder.sequence)


def write_sequence_meta(folder: LiveFolder, name: str, camera: Camera | None, fps: float | None,
                        source: str) -> None:
    meta = sequence_json(Sequence(name=name, root=folder.sequence, submaps=[], camera=camera, fps=fps, source=source))
    atomic_write_text(folder.sequence / "sequence.json", json.dumps(meta, indent=2) + "\n")


def publish_submap(src: Path, folder: LiveFolder, name: str, files: tuple[str, ...] = ("keyframes.json",
                                                                                      "points.ply")) -> Path:
    """Put a finished submap folder into the live sequence in one rename (its images and ``files``);
    hard links where the file system allows, else copies. A submap already there is left as it is."""
    target = folder.sequence / name
    if (target / "KeyFrames").is_dir():
        return target
    staging = folder.sequence / f".{name}.publishing"
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "KeyFrames").mkdir(parents=True)
    for image in sorted((src / "KeyFrames").iterdir()):
        _place(image, staging / "KeyFrames" / image.name)
    for name_ in files:
        if (src / name_).is_file():
            _place(src / name_, staging / name_)
    os.rename(staging, target)
    return target


def _place(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
