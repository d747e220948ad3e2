"""Hostile work folders, frame folders and output folders, and what killed writes leave behind.

A FIFO where a command reads (a frame, a work folder's state, a map's registration.json) or
writes (a batch log) must be refused in one line naming it, exit code 2, before anything is
written. These cases run the real CLI in a forked child under a timeout: a reader blocked on a
FIFO inside C code (OpenCV) never returns to Python, so no in-process alarm would end it, and
only a killed child turns a hang into a failure.
"""

from __future__ import annotations

import fcntl
import importlib
import os
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hostile import fifo, sequence, snapshot, tiny_map

from colonslam.io.images import write_image
from colonslam.io.ply import write_points_ply

TIMEOUT_S = 120
WARM = ("torch", "pycolmap", "colonslam.frontend.pipeline", "colonslam.features.matching")


@dataclass
class Ran:
    returncode: int
    stdout: str
    stderr: str


def _cli(*args: str) -> Ran:
    """``colonslam ARGS`` in a forked child, killed after ``TIMEOUT_S``. The command's module and the
    libraries commands import when they start (``WARM``) are imported here first, once for every
    case, not again in each child (torch alone takes seconds)."""
    from colonslam.cli import build_parser, main

    for module in (*WARM, build_parser().parse_args(list(args)).entry.split(":")[0]):
        importlib.import_module(module)
    capture = tempfile.mkdtemp(prefix="colonslam-cli-")
    out, err = Path(capture, "out"), Path(capture, "err")
    pid = os.fork()
    if pid == 0:  # the child: the command with its own stdout and stderr, then exit without cleanup
        code = 99
        try:
            for fd, path in ((1, out), (2, err)):
                os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
            sys.stdout, sys.stderr = open(1, "w", closefd=False), open(2, "w", closefd=False)
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - a traceback is what the test must see
            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    end = time.monotonic() + TIMEOUT_S
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0:
        if time.monotonic() > end:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            pytest.fail(f"colonslam {' '.join(args[:2])} did not end within {TIMEOUT_S} s (blocked on a FIFO?)")
        time.sleep(0.02)
    status = done[1]
    code = os.WEXITSTATUS(status) if os.WIFEXITED(status) else -os.WTERMSIG(status)
    result = Ran(code, out.read_text(errors="replace"), err.read_text(errors="replace"))
    shutil.rmtree(capture)
    return result


def _frames(tmp: Path) -> Path:
    rng = np.random.default_rng(0)
    for i in range(3):
        write_image(tmp / "frames" / f"frame_{i:04d}.png", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return tmp / "frames"


def _frame_fifo(tmp: Path) -> Path:
    frames = _frames(tmp)
    fifo(frames / "frame_0001.png")
    return frames


def _video_state_fifo(tmp: Path) -> list[str]:
    frames = _frames(tmp)
    fifo(tmp / ".v.video-work" / "state.json")  # the work folder a killed `colonslam video` run left to resume
    return ["video", str(frames), "--out", str(tmp / "v"), "--quiet"]


def _batch_log_fifo(tmp: Path) -> list[str]:
    root = sequence(tmp / "seq")
    fifo(tmp / "b" / "logs" / "seq.log")  # an earlier batch's folder, its log replaced: opened to write, it blocks
    return ["batch", str(root), "--out", str(tmp / "b"), "--sequential", "--mode", "network"]


# name: (build(tmp) -> argv, the file the error names, the reason)
FIFO_CASES: dict[str, tuple[Callable[[Path], list[str]], str, str]] = {
    "a frame of `video`'s frame folder": (
        lambda t: ["video", str(_frame_fifo(t)), "--out", str(t / "v"), "--quiet"], "frame_0001.png",
        "is a FIFO, not a regular frame image"),
    "`video`'s input file": (
        lambda t: (fifo(t / "clip.mp4"), ["video", str(t / "clip.mp4"), "--out", str(t / "v"), "--quiet"])[-1],
        "clip.mp4", "is a FIFO, not a regular video file"),
    "`video`'s input file, its progress bar on": (
        lambda t: (fifo(t / "clip.mp4"), ["video", str(t / "clip.mp4"), "--out", str(t / "v")])[-1],
        "clip.mp4", "is a FIFO, not a regular video file"),
    "state.json of `video`'s work folder": (_video_state_fifo, "state.json", "is a FIFO, not a regular run state file"),
    "registration.json of the map `register` updates": (
        lambda t: (fifo(tiny_map(t) / "registration.json"), ["register", str(t / "map")])[-1], "registration.json",
        "is a FIFO, not a regular registration file"),
    "a log of the batch folder": (_batch_log_fifo, "seq.log", "is a FIFO, not a regular log file"),
    "`batch`'s input": (
        lambda t: (fifo(t / "clip.mp4"), ["batch", str(t / "clip.mp4"), "--out", str(t / "b"), "--sequential"])[-1],
        "clip.mp4", "is a FIFO, not a regular video file"),
    "`live`'s input": (
        lambda t: (fifo(t / "clip.mp4"), ["live", str(t / "clip.mp4"), "--out", str(t / "l"), "--no-explorer",
                                          "--quiet"])[-1], "clip.mp4", "is a FIFO, not a regular video file"),
    "`run --config`": (
        lambda t: (fifo(t / "c.toml"), ["run", str(sequence(t / "seq")), "--out", str(t / "m"), "--config",
                                        str(t / "c.toml")])[-1], "c.toml", "config file is a FIFO"),
    "`video --camera`": (
        lambda t: (fifo(t / "cam.json"), ["video", str(_frames(t)), "--out", str(t / "v"), "--camera",
                                          str(t / "cam.json"), "--quiet"])[-1], "cam.json", "camera file is a FIFO"),
    "the checkpoint `run` loads": (
        lambda t: (fifo(t / "L.pt"), ["run", str(sequence(t / "seq")), "--out", str(t / "m"), "--mode", "network",
                                      "--set", f"checkpoint={t / 'L.pt'}"])[-1], "L.pt",
        "is a FIFO, not a regular checkpoint file"),
}


@pytest.mark.parametrize("name", list(FIFO_CASES))
def test_a_fifo_in_a_folder_a_command_uses_is_refused_at_once(name, tmp_path):
    build, where, reason = FIFO_CASES[name]
    argv = build(tmp_path)
    before = snapshot(tmp_path)
    result = _cli(*argv)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and where in lines[0] and reason in lines[0], result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert snapshot(tmp_path) == before


def test_a_fifo_frame_stops_a_live_run_in_one_line(tmp_path):
    """``colonslam live`` on a frame folder holding a FIFO named like a frame: refused, not skipped."""
    result = _cli("live", str(_frame_fifo(tmp_path)), "--out", str(tmp_path / "l"), "--no-explorer", "--quiet",
                  "--as-fast-as-possible")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "frame_0001.png: is a FIFO, not a regular frame image" in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "l").exists()


def test_the_warm_up_record_of_an_ablation_folder_must_be_a_file(tmp_path):
    from hostile import deadline

    from colonslam.errors import OutputError
    from colonslam.evaluation.ablation import read_warmup

    fifo(tmp_path / "warmup.json")
    with deadline(20), pytest.raises(OutputError, match="warmup.json: is a FIFO, not a regular warm-up record"):
        read_warmup(tmp_path / "warmup.json")


def _held_temporary(folder: Path, name: str) -> tuple[Path, int]:
    """A temporary another live process is writing: its flock held by this test process."""
    path = folder / name
    path.write_bytes(b"ply\n")
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return path, fd


def test_export_removes_what_killed_exports_left_and_not_a_live_writers_file(tmp_path):
    """Leftovers as a killed ``export --all`` leaves them (``.NAME.XXXXXXXX.HOST.tmp.ply``, and the
    older name without the machine), then the same export again: the stale ones are gone, the one
    a live writer holds and the temporaries of other files stay."""
    from colonslam.io import atomic

    map_dir = tiny_map(tmp_path)
    for submap in ("00", "01", "02"):
        write_points_ply(tmp_path / "seq" / submap / "points.ply", np.random.default_rng(0).normal(size=(20, 3)))
    out = tmp_path / "ply"
    out.mkdir()
    stale = [out / f".colonslam_node_000.k1ll3d00.{atomic._host()}.tmp.ply", out / ".colonslam_node_000.abcd1234.tmp.ply"]
    for path in stale:
        path.write_bytes(b"ply\nformat ascii 1.0\n")  # cut short by the kill
    other = out / ".notes.abcd1234.tmp.txt"
    other.write_text("someone else's\n")
    busy, fd = _held_temporary(out, f".colonslam_node_001.l1v3w0rk.{atomic._host()}.tmp.ply")
    try:
        result = _cli("export", str(map_dir), "--all", str(out))
        assert result.returncode == 0, result.stderr
        assert not any(p.exists() for p in stale) and busy.exists() and other.exists()
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["colonslam_node_000.ply", "colonslam_node_001.ply"]
    finally:
        os.close(fd)
    assert _cli("export", str(map_dir), "--all", str(out)).returncode == 0
    assert not busy.exists() and other.exists()  # its writer is gone: stale now
