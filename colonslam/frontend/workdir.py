"""The resumable state of a front-end run, and the sequence folder assembled from it at the end.

A run works in a hidden folder beside its output (``.<name>.video-work``). Each finished submap
lands there (images, poses, points) together with ``state.json``, which says where in the video to
go on and what has been counted so far. The output folder itself appears only when the whole
video is done (one rename), so an interrupted run leaves either a complete sequence or none, and
the same command resumes from the last finished submap. A work folder of another input or other
settings is never resumed silently: the run refuses and says how to start over.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_directory, atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.io.model import Camera, Keyframe, Sequence, Submap
from colonslam.io.paths import check_regular_file
from colonslam.io.ply import read_points_ply, write_points_ply
from colonslam.io.sequence import KEYFRAME_DIR, keyframes_json, write_sequence_metadata

WORK_FORMAT = "colonslam-video-work"
WORK_VERSION = 1
REPORT = "frontend.json"


def work_dir_for(out: Path) -> Path:
    return out.parent / f".{out.name}.video-work"


@dataclass
class RunState:
    """Everything counted up to ``resume_at`` (the input frame position the next pass starts from)."""

    identity: dict  # input fingerprint + settings: what a resume must match
    resume_at: int = 0
    counters: dict = field(default_factory=dict)  # frames read, triage counts, tracking counts
    log: list = field(default_factory=list)  # per processed frame: [index, status, inliers]
    short_runs: list = field(default_factory=list)
    losses: int = 0
    submaps: list[dict] = field(default_factory=list)  # one summary per finished submap

    def to_json(self) -> dict:
        return {"format": WORK_FORMAT, "version": WORK_VERSION, "identity": self.identity,
                "resume_at": self.resume_at, "counters": self.counters, "log": self.log,
                "short_runs": self.short_runs, "losses": self.losses, "submaps": self.submaps}


def open_work(out: Path, identity: dict, overwrite: bool, restart: bool,
              discard_other_runs: bool = False) -> tuple[Path, RunState, bool]:
    """The work folder and its state: fresh, or resumed when it belongs to the same run."""
    if out.exists() and not overwrite:
        raise SequenceError(out, "output already exists (pass --overwrite to replace it, or choose another --out)")
    work = work_dir_for(out)
    if work.exists() and restart:
        shutil.rmtree(work)
    state_path = work / "state.json"
    if work.exists():
        check_regular_file(state_path, SequenceError, "run state file")
        try:
            data = json.loads(state_path.read_text(encoding="utf-8"))
            ok = data.get("format") == WORK_FORMAT and data.get("version") == WORK_VERSION
        except (OSError, ValueError, AttributeError):
            ok = False
        if discard_other_runs and not (ok and same_identity(data.get("identity"), identity)):
            shutil.rmtree(work)
            return open_work(out, identity, overwrite, restart=False)
        if not ok:
            raise SequenceError(work, "an unfinished run left a work folder that cannot be read; pass --restart to "
                                      "discard it")
        if not same_identity(data["identity"], identity):
            raise SequenceError(work, "holds an unfinished run of a different input or different settings; rerun "
                                      "that command to resume it, or pass --restart to discard it")
        state = RunState(identity=identity, resume_at=data["resume_at"], counters=data["counters"], log=data["log"],
                         short_runs=data["short_runs"], losses=data["losses"], submaps=data["submaps"])
        _remove_unfinished(work, state)
        return work, state, True
    (work / "submaps").mkdir(parents=True)
    state = RunState(identity=identity)
    save_state(work, state)
    return work, state, False


def same_identity(a: dict | None, b: dict | None) -> bool:
    """Whether two runs have the same input and settings (as JSON would store them)."""
    def comparable(identity: dict | None) -> str:
        return json.dumps(identity, sort_keys=True, default=str)
    return a is not None and comparable(a) == comparable(b)


def _remove_unfinished(work: Path, state: RunState) -> None:
    """A submap folder written after the last saved state (interrupted mid-submap) is dropped."""
    done = {s["name"] for s in state.submaps}
    for folder in (work / "submaps").iterdir():
        if folder.name not in done:
            shutil.rmtree(folder, ignore_errors=True)


def save_state(work: Path, state: RunState) -> None:
    atomic_write_text(work / "state.json", json.dumps(state.to_json(), separators=(",", ":")) + "\n")


def submap_folder(work: Path, name: str) -> Path:
    folder = work / "submaps" / name
    (folder / KEYFRAME_DIR).mkdir(parents=True, exist_ok=True)
    return folder


def write_submap(folder: Path, keyframes: list[Keyframe], points: np.ndarray | None, colors: np.ndarray | None,
                 info: dict) -> None:
    """keyframes.json, points.ply and the submap's front-end summary (images are already in KeyFrames/)."""
    submap = Submap(id=0, name=folder.name, keyframes=keyframes, points=points, colors=colors)
    atomic_write_text(folder / "keyframes.json", json.dumps(keyframes_json(submap)) + "\n")
    if points is not None and len(points):
        write_points_ply(folder / "points.ply", points, colors)
    atomic_write_text(folder / "info.json", json.dumps(info) + "\n")


def _load_submap(folder: Path, sid: int, fps: float) -> Submap:
    entries = read_json(folder / "keyframes.json")
    keyframes = [Keyframe(image_path=folder / KEYFRAME_DIR / e["image"], frame=e["frame"], timestamp=e.get("t"),
                          pose=np.asarray(e["T_submap_cam"], float) if "T_submap_cam" in e else None)
                 for e in entries]
    points = colors = None
    if (folder / "points.ply").exists():
        points, colors, _ = read_points_ply(folder / "points.ply")
    return Submap(id=sid, name=folder.name, keyframes=keyframes, points=points, colors=colors)


def assemble(work: Path, out: Path, state: RunState, camera: Camera, fps: float, source: str, report: dict,
             overwrite: bool) -> None:
    """Build the sequence folder from the finished submaps and move it into place in one rename."""
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            submaps = []
            for sid, summary in enumerate(state.submaps):
                src = work / "submaps" / summary["name"]
                dst = tmp / summary["name"]
                _link_tree(src, dst)
                (dst / "info.json").unlink(missing_ok=True)
                submaps.append(_load_submap(dst, sid, fps))
            sequence = Sequence(name=out.name, root=tmp, submaps=submaps, camera=camera, fps=fps, source=source)
            if submaps:
                write_sequence_metadata(sequence, tmp)
            atomic_write_text(tmp / REPORT, json.dumps(report, indent=1) + "\n")
    except FileExistsError:
        raise SequenceError(out, "output already exists (pass --overwrite to replace it)") from None
    shutil.rmtree(work, ignore_errors=True)


def _link_tree(src: Path, dst: Path) -> None:
    """Hard links where the file system allows (the work folder sits beside the output), else copies."""
    for path in src.rglob("*"):
        target = dst / path.relative_to(src)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(path, target)
        except OSError:
            shutil.copy2(path, target)
