"""Builders for the hostile-input tests: tiny sequences, maps and COLMAP projects in a temporary folder.

Every hostile case runs one CLI command and must end with exit code 2, exactly one line on stderr
naming the file and the problem, no traceback, and the disk exactly as it was before the command.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from colonslam.io.images import write_image
from colonslam.topo.map import Decision, TopologicalMap, replay, save_map


@dataclass
class Case:
    """``build(tmp)`` prepares the input and returns the command line; the error line must hold both strings."""

    build: Callable[[Path], list[str]]
    where: str
    reason: str


def sequence(root: Path, submaps: int = 3, frames: int = 3, size: tuple[int, int] = (20, 24),
             names: list[str] | None = None) -> Path:
    rng = np.random.default_rng(len(str(root)))
    for name in names or [f"{i:02d}" for i in range(submaps)]:
        for frame in range(1, frames + 1):
            write_image(root / name / "KeyFrames" / f"f_{frame:04d}.png",
                        rng.integers(0, 255, (*size, 3), dtype=np.uint8))
    return root


def write_json(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


def camera(**changes) -> dict:
    base = {"model": "pinhole", "width": 24, "height": 20, "fx": 20.0, "fy": 20.0, "cx": 12.0, "cy": 10.0, "k": []}
    return base | changes


def with_camera(tmp: Path, **changes) -> list[str]:
    root = sequence(tmp / "seq")
    write_json(root / "sequence.json", {"format": "colonslam-sequence", "version": 1, "camera": camera(**changes)})
    return ["info", str(root)]


def with_sequence_json(tmp: Path, **meta) -> list[str]:
    root = sequence(tmp / "seq")
    write_json(root / "sequence.json", {"format": "colonslam-sequence", "version": 1} | meta)
    return ["info", str(root)]


def with_keyframes(tmp: Path, entries: list[dict], fps: float | None = None) -> list[str]:
    root = sequence(tmp / "seq")
    if fps:
        write_json(root / "sequence.json", {"format": "colonslam-sequence", "version": 1, "fps": fps})
    write_json(root / "01" / "keyframes.json", entries)
    return ["info", str(root)]


def keyframe_entries(frames=(1, 2, 3)) -> list[dict]:
    return [{"image": f"f_{f:04d}.png", "frame": f} for f in frames]


def tiny_map(tmp: Path, submaps: int = 3) -> Path:
    """A real saved map of a real tiny sequence: submap 0 and 2 in node 0, submap 1 in node 1."""
    root = sequence(tmp / "seq", submaps=submaps)
    (root / "labels.txt").write_text("0-2\n1\n")
    decisions = [Decision(0, 0, True, "first"), Decision(1, 1, True, "none", score_l=0.2),
                 Decision(2, 0, False, "network", score_l=0.97, candidates=[{"node": 0, "score": 0.97}])]
    decisions += [Decision(s, s - 1, True, "none") for s in range(3, submaps)]
    tmap = replay(decisions)
    tmap.sequence_root = root
    return save_map(tmap, tmp / "map")


def edited_map(tmp: Path, edit: Callable[[dict], object], command: str = "evaluate") -> list[str]:
    map_dir = tiny_map(tmp)
    data = json.loads((map_dir / "map.json").read_text())
    result = edit(data)
    (map_dir / "map.json").write_text(result if isinstance(result, str) else json.dumps(data))
    return [command, str(map_dir)]


def other_map() -> TopologicalMap:
    return replay([Decision(0, 0, True, "first"), Decision(1, 0, False, "lightglue", lg_matches=300),
                   Decision(2, 0, False, "lightglue", lg_matches=250)])


def snapshot(root: Path) -> dict[str, str]:
    """Every path under ``root`` with a digest of its content (or link target): what 'untouched' means."""
    state = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = Path(folder) / name
            key = os.fsencode(path.relative_to(root)).hex()
            if path.is_symlink():
                state[key] = "link:" + os.readlink(path)
            elif path.is_file():
                state[key] = hashlib.sha1(path.read_bytes()).hexdigest()
            else:
                state[key] = "dir"
    return state


def fifo(path: Path) -> Path:
    """A named pipe at ``path``: opening it for reading waits for a writer that never comes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    os.mkfifo(path)
    return path


@contextlib.contextmanager
def deadline(seconds: int) -> Iterator[None]:
    """Fail instead of hanging: a command blocked on a FIFO would otherwise stop the whole suite."""
    def expired(signum, frame):
        raise AssertionError(f"the command did not end within {seconds} s (blocked reading?)")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def assert_refused(case: Case, tmp: Path, capfd) -> str:
    """Run ``case`` through the CLI in this process: exit 2, one line with both strings, disk untouched."""
    from colonslam.cli import main

    argv = case.build(tmp)
    capfd.readouterr()
    before = snapshot(tmp)
    with deadline(120):
        code = main(argv)
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (out, err)
    assert len(lines) == 1, err
    assert case.where.replace("{tmp}", str(tmp)) in lines[0] and case.reason in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
    assert snapshot(tmp) == before
    return lines[0]


def assert_refused_before_models(case: Case, tmp: Path, capfd, monkeypatch) -> str:
    """``assert_refused``, with model loading made a failure: a bad option or path must be refused
    before any model loads (which costs seconds to minutes on a CPU)."""
    import pytest

    import colonslam.topo.models

    monkeypatch.setattr(colonslam.topo.models.Models, "for_config",
                        lambda self, config: pytest.fail("a hostile case reached model loading"))
    return assert_refused(case, tmp, capfd)
