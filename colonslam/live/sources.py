"""Where a live run's submaps come from: a sequence replayed at its recorded times, or the front end.

Both publish each finished submap into the live sequence folder and hand it to the mapping worker.
A replay waits until the video time at which the submap's last keyframe was seen, so it arrives as
it would from a SLAM running beside the endoscope; its submaps keep their ids (and their images,
hard-linked), so the map is the one ``colonslam run`` makes of the same sequence. A video goes
through ``run_frontend`` at its own speed (``VideoClock`` as its pace): the front end works in its
usual resumable work folder and each submap it finishes is published at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.source import Crop, FrameSource
from colonslam.io.model import Submap
from colonslam.io.sequence import read_sequence, read_submap
from colonslam.live.clock import VideoClock
from colonslam.live.folder import LiveFolder, publish_submap, published, write_sequence_meta
from colonslam.live.mapper import Arrival

NOMINAL_SUBMAP_S = 5.0  # a submap without keyframe times is replayed as this much video (a typical submap)
Deliver = Callable[[Arrival], None]


def end_time(submap: Submap, fallback: float) -> float:
    """When the submap's video ended: its last keyframe's time, else ``fallback``."""
    span = submap.time_span
    return span[1] if span is not None else fallback


@dataclass
class SequenceReplay:
    """An existing sequence's submaps, released at their recorded end times."""

    root: Path

    def __post_init__(self) -> None:
        self.sequence = read_sequence(self.root)
        self.timed = all(s.time_span is not None for s in self.sequence.submaps)

    @property
    def duration_s(self) -> float:
        return self.end_of(len(self.sequence) - 1)

    def end_of(self, index: int) -> float:
        return end_time(self.sequence[index], (index + 1) * NOMINAL_SUBMAP_S) if index >= 0 else 0.0

    def run(self, folder: LiveFolder, clock: VideoClock, deliver: Deliver, decided: int) -> None:
        """Publish and deliver every submap from the first undecided one on (the clock anchored at the
        end of the last one already published, so a resumed replay goes on where it stopped)."""
        s = self.sequence
        if not (folder.sequence / "sequence.json").is_file():
            write_sequence_meta(folder, s.name, s.camera, s.fps, f"colonslam live replay of {s.root.name}"
                                + ("" if self.timed else f"; no keyframe times: {NOMINAL_SUBMAP_S:g} s per submap"))
        done = len(published(folder))
        clock.start(self.end_of(done - 1))
        for index in range(decided, len(s)):
            t_end = self.end_of(index)
            if index >= done:
                clock.wait(t_end)
            submap = s[index]
            target = publish_submap(submap.path, folder, submap.name)
            deliver(Arrival(read_submap(target, index, s.fps), t_end))


@dataclass
class VideoFeed:
    """A video file or frame folder through the front end, its submaps published as they are finished."""

    input: Path
    config: FrontendConfig
    camera: Path | None = None
    crop: Crop | None = None
    matcher: object | None = None

    def __post_init__(self) -> None:
        from colonslam.frontend.pipeline import frontend_camera

        s = self.config.source
        self.source = FrameSource(self.input, crop=self.crop, fps=s.fps, stride=s.stride, max_frames=s.max_frames,
                                  process_fps=s.process_fps)
        self.cam, self.guessed = frontend_camera(self.source, self.camera, self.config)
        self.frames: dict = {}

    @property
    def duration_s(self) -> float:
        return self.source.duration

    def run(self, folder: LiveFolder, clock: VideoClock, deliver: Deliver, decided: int,
            on_frames: Callable[[dict], None] | None = None, log: Callable[[str], None] | None = None) -> dict:
        """The front end over the whole input (resuming its own work folder); returns its report."""
        from colonslam.frontend.pipeline import run_frontend

        source = (f"colonslam live from {self.input.name}"
                  + ("; camera guessed: fisheye" if self.guessed else ""))
        write_sequence_meta(folder, folder.root.name, self.cam, self.source.fps, source)
        fps = self.source.fps

        def finished(summary: dict, work_folder: Path) -> None:
            index = int(summary["name"])
            target = publish_submap(work_folder, folder, summary["name"])
            if index >= decided:
                deliver(Arrival(read_submap(target, index, fps), summary["last_frame"] / fps))

        def progress(done: int, total: int, facts: dict) -> None:
            if facts.get("t") is not None:
                clock.advance(facts["t"])
            self.frames = {"read": done, "total": total, "usable": facts["usable"], "tracked": facts["tracked"],
                           "skipped": {k: v for k, v in facts["reasons"].items() if v}}
            if on_frames is not None:
                on_frames(self.frames)

        result = run_frontend(self.input, folder.sequence, self.config, camera=self.camera, crop=self.crop,
                              overwrite=True, progress=progress, matcher=self.matcher, log=log, pace=clock,
                              on_submap=finished)
        return result.report
