"""The video front end, end to end: frames -> triage -> features -> tracking -> submaps -> pycolmap -> sequence.

``run_frontend`` is the one entry point (the CLI and the tests call it). Decoding and triage run in
a reader thread ahead of feature extraction and matching (OpenCV and torch release the GIL), each
finished submap is reconstructed in a builder thread while tracking goes on (``builder``), and the
run can be interrupted and resumed at submap granularity (see ``workdir``).
"""

from __future__ import annotations

import copy
import json
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from colonslam import __version__
from colonslam.config import to_dict
from colonslam.errors import ColonSLAMError, SequenceError
from colonslam.frontend.builder import MAX_WAITING, Finished, SubmapBuilder, finish_submap
from colonslam.frontend.camera import fit_camera, guess_camera, read_camera
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.source import Crop, Frame, FrameSource
from colonslam.frontend.tracking import SubmapTrack, Tracker, Verifier
from colonslam.frontend.triage import LATE, REASONS, Triage
from colonslam.frontend.workdir import (
    REPORT,
    RunState,
    assemble,
    open_work,
    same_identity,
    save_state,
)
from colonslam.io.model import Camera

Progress = Callable[[int, int, dict], None]  # (frames done, frames total, facts so far)
STAGES = ("decode", "triage", "features", "tracking", "pair_matching", "mapping", "writing")


@dataclass
class FrontendResult:
    out: Path
    report: dict
    resumed: bool
    seconds: float
    timings: dict = field(default_factory=dict)


class _Clock:
    def __init__(self):
        self.seconds = {stage: 0.0 for stage in STAGES}

    def add(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.seconds[stage] += now - since
        return now


def build_matcher(config: FrontendConfig):
    from colonslam.features.local import ExtractorConfig
    from colonslam.features.matching import LightGlueMatcher, MatcherConfig

    t = config.tracking
    extractor = ExtractorConfig(max_keypoints=t.max_keypoints, detection_threshold=t.detection_threshold,
                                resize=t.resize, batch_size=1)
    return LightGlueMatcher(t.matcher, MatcherConfig(extractor=extractor), device=config.device)


def frontend_camera(source: FrameSource, camera_path: str | Path | None, config: FrontendConfig) -> tuple[Camera, bool]:
    """The camera of the processed frames, and whether it was guessed."""
    if camera_path is not None:
        return fit_camera(read_camera(camera_path), source.input_size, source.crop, camera_path), False
    return guess_camera(source.size[0], source.size[1], config.default_fov_deg), True


def _prepare(input_path: str | Path, config: FrontendConfig, camera: str | Path | None,
             crop: Crop | None) -> tuple[FrameSource, Camera, bool, dict]:
    """The frame source, its camera, whether it was guessed, and the run's identity (what a resumed
    or reused run must match: the input file, the settings, the camera, the version)."""
    s = config.source
    source = FrameSource(input_path, crop=crop, fps=s.fps, stride=s.stride, max_frames=s.max_frames,
                         process_fps=s.process_fps)
    cam, guessed = frontend_camera(source, camera, config)
    identity = {"input": source.fingerprint(), "config": to_dict(config), "camera": cam.to_dict(),
                "colonslam_version": __version__}
    return source, cam, guessed, identity


def completed_frontend(input_path: str | Path, out: str | Path, config: FrontendConfig | None = None,
                       camera: str | Path | None = None, crop: Crop | None = None) -> dict | None:
    """The report of a finished run at ``out`` of this very input and settings, else None (cheap:
    reads the input's header, not its frames)."""
    report_path = Path(out) / REPORT
    if not report_path.is_file():
        return None
    try:
        report = json.loads(report_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    identity = _prepare(input_path, config or FrontendConfig(), camera, crop)[3]
    same = isinstance(report, dict) and same_identity(report.get("identity"), identity)
    return report if same else None


class Pace(Protocol):
    """Playing a video at its own speed (``colonslam live``): when a frame is due, and when it is too late."""

    def wait(self, t: float) -> None:
        """Block until video time ``t`` is due (the reader thread calls it before each frame)."""

    def late(self, t: float) -> bool:
        """Whether the frame of time ``t`` is too old to process now: it is skipped as ``late``."""

    def abandon(self) -> None:
        """The run ends early (an error, Ctrl-C): end every wait at once, the caller's too (a submap
        being handed on from the builder's thread must not hold the run up)."""


SubmapDone = Callable[[dict, Path], None]  # (the submap's summary, its finished folder in the work folder)


def run_frontend(input_path: str | Path, out: str | Path, config: FrontendConfig | None = None,
                 camera: str | Path | None = None, crop: Crop | None = None, overwrite: bool = False,
                 restart: bool = False, progress: Progress | None = None, matcher=None,
                 log: Callable[[str], None] | None = None, discard_other_runs: bool = False,
                 pace: Pace | None = None, on_submap: SubmapDone | None = None,
                 builder_queue: int = MAX_WAITING) -> FrontendResult:
    """Turn a video (or frame folder) into a sequence folder at ``out``; resumes an interrupted run.

    ``discard_other_runs``: an unfinished run of another input or other settings in the work folder
    is discarded instead of refused (for callers that own the output, like ``colonslam batch``).
    ``pace``: frames are read at the video's own speed and those the run is too late for are skipped
    (triage reason ``late``) instead of waiting in a queue. ``on_submap`` sees each submap once it is
    finished and saved in the work folder (and a resumed run's earlier ones first), so a caller can
    use submaps while the video goes on (it runs in the submap builder's thread, in submap order).
    ``builder_queue``: finished submaps that may wait to be reconstructed while tracking goes on
    (``builder``); 0 reconstructs each in this thread before the next frame, with the same result.
    """
    import pycolmap

    start = time.perf_counter()
    config = config or FrontendConfig()
    log = log or (lambda _: None)
    out = Path(out)
    source, cam, guessed, identity = _prepare(input_path, config, camera, crop)
    s = config.source
    work, state, resumed = open_work(out, identity, overwrite, restart, discard_other_runs)
    if resumed:
        log(f"resuming the unfinished run: {len(state.submaps)} submaps done, going on from frame {state.resume_at}")
    clock = _Clock()
    matcher = matcher or build_matcher(config)
    verify = Verifier(matcher, cam, config.tracking)
    tracker = Tracker(verify, config.tracking)
    tracker.stats.short_runs = [tuple(r) for r in state.short_runs]
    tracker.stats.losses = state.losses
    triage = Triage(config.triage, source.mask_overlay(source.sample(s.fov_frames), config.overlay))
    counters = state.counters or {"read": 0, "usable": 0, "skipped": {r: 0 for r in REASONS}, "tracked": 0, "lost": 0}
    tracker.stats.tracked, tracker.stats.lost = counters["tracked"], counters["lost"]
    tracker.stats.log = [tuple(e) for e in state.log]
    triage.counts, triage.usable = {r: 0 for r in REASONS} | counters["skipped"], counters["usable"]
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # COLMAP's per-step INFO lines would drown the progress bar

    def build(finished: Finished, pairs: dict) -> None:
        summary = finish_submap(finished.track, state, work, cam, verify, config, clock.seconds, log, pairs)
        _checkpoint(work, state, finished)
        if on_submap is not None:
            on_submap(summary, work / "submaps" / summary["name"])

    builder: SubmapBuilder | None = None
    try:
        try:
            if on_submap is not None:
                for summary in state.submaps:
                    on_submap(summary, work / "submaps" / summary["name"])
            builder = SubmapBuilder(build, verify, config.reconstruction.window, builder_queue, clock.seconds,
                                    config.tracking.min_keyframes)
            tracker.on_keyframe = builder.keyframe_added
            for frame, reason in _prefetch(_triaged(source, triage, state.resume_at, clock, pace)):
                builder.check()
                before = _snapshot(triage, tracker)
                if pace is not None and pace.late(frame.t):
                    triage.count(LATE)  # not handed to the tracker: as if the stride had skipped it
                    if progress:
                        progress(frame.position + 1, source.num_frames, _facts(triage, tracker, state, frame.t))
                    continue
                triage.count(reason)
                mark = time.perf_counter()
                features = matcher.extractor.extract([frame.rgb])[0] if reason is None else None
                if features is not None and source.overlay is not None:
                    features = source.overlay.keep(features)
                mark = clock.add("features", mark)
                closed = tracker.push(frame.index, frame.t, frame.rgb if reason is None else None, features, reason)
                clock.add("tracking", mark)
                if closed is not None:
                    # a loss is detected on the frame that starts the next submap: resume from that frame
                    resume, snapshot = (frame.position + 1, _snapshot(triage, tracker)) if closed.end == "split" \
                        else (frame.position, before)
                    builder.submit(_finished(closed, resume, snapshot, tracker))
                if progress:
                    progress(frame.position + 1, source.num_frames, _facts(triage, tracker, state, frame.t))
            closed = tracker.finish()
            final = _finished(closed, source.num_frames, _snapshot(triage, tracker), tracker)
            if closed is not None:
                builder.submit(final)
            builder.close(wait=True)
            if closed is None:
                _checkpoint(work, state, final)
        except BaseException:
            if pace is not None:
                pace.abandon()
            raise
        finally:
            if builder is not None:
                builder.close(wait=False)  # after an error: the submap in progress completes, no further one
    except ColonSLAMError:
        if not state.submaps:  # nothing worth resuming
            shutil.rmtree(work, ignore_errors=True)
        raise
    finally:
        pycolmap.logging.minloglevel = level
    report = _report(source, config, cam, guessed, state, clock.seconds, time.perf_counter() - start)
    report["identity"] = identity
    if not state.submaps:
        shutil.rmtree(work, ignore_errors=True)
        raise SequenceError(source.path, f"no submap could be tracked ({_skipped_text(state.counters)}); "
                                         f"check --crop and the video")
    mark = time.perf_counter()
    assemble(work, out, state, cam, source.fps, _source_text(source, config, guessed), report, overwrite)
    clock.add("writing", mark)
    report["timings"]["writing"] = round(clock.seconds["writing"], 3)
    return FrontendResult(out, report, resumed, time.perf_counter() - start, dict(clock.seconds))


def _triaged(source: FrameSource, triage: Triage, resume_at: int, clock: _Clock,
             pace: Pace | None = None) -> Iterator[tuple[Frame, str | None]]:
    """Decoded, cropped frames with their triage verdict (runs in the reader thread)."""
    mark = time.perf_counter()
    for frame in source.frames(resume_at):
        mark = clock.add("decode", mark)
        if pace is not None:
            pace.wait(frame.t)
            mark = time.perf_counter()
        reason, _ = triage(frame.rgb)
        clock.add("triage", mark)
        yield frame, reason
        mark = time.perf_counter()


def _prefetch(items: Iterator, size: int = 8) -> Iterator:
    """Run a generator in a thread, ``size`` items ahead; its exceptions surface in the caller."""
    q: queue.Queue = queue.Queue(maxsize=size)
    stop = threading.Event()
    done = object()

    def work() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, which raises it
            q.put(exc)

    thread = threading.Thread(target=work, daemon=True, name="colonslam-video-reader")
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)


def _snapshot(triage: Triage, tracker: Tracker) -> dict:
    return {"usable": triage.usable, "skipped": dict(triage.counts), "tracked": tracker.stats.tracked,
            "lost": tracker.stats.lost, "log_length": len(tracker.stats.log)}


def _finished(track: SubmapTrack | None, resume_at: int, snapshot: dict, tracker: Tracker) -> Finished:
    """A closed submap with the checkpoint it completes (taken now: the tracker moves on meanwhile)."""
    snapshot = copy.deepcopy(snapshot)
    log = [list(e) for e in tracker.stats.log[:snapshot.pop("log_length")]]
    return Finished(track, resume_at, {"read": resume_at, **snapshot}, log,
                    [list(r) for r in tracker.stats.short_runs], tracker.stats.losses)


def _checkpoint(work: Path, state: RunState, finished: Finished) -> None:
    state.resume_at = finished.resume_at
    state.log, state.counters = finished.log, finished.counters
    state.short_runs, state.losses = finished.short_runs, finished.losses
    save_state(work, state)


def _facts(triage: Triage, tracker: Tracker, state: RunState, t: float | None = None) -> dict:
    return {"submaps": len(state.submaps), "usable": triage.usable, "skipped": sum(triage.counts.values()),
            "tracked": tracker.stats.tracked, "reasons": dict(triage.counts), "t": t}


def _skipped_text(counters: dict) -> str:
    skipped = {k: v for k, v in counters.get("skipped", {}).items() if v}
    text = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in skipped.items()) or "none skipped"
    return f"{counters.get('usable', 0)} usable frames, skipped: {text}"


def _source_text(source: FrameSource, config: FrontendConfig, guessed: bool) -> str:
    parts = [f"colonslam {__version__} video front end from {source.path.name}"]
    if source.crop:
        parts.append("crop {},{},{},{}".format(*source.crop))
    parts.append(f"stride {source.stride}, {config.tracking.matcher} ({config.tracking.max_keypoints} keypoints)")
    if guessed:
        parts.append(f"camera guessed: fisheye, {config.default_fov_deg:g} degrees diagonal")
    return "; ".join(parts)


def _report(source: FrameSource, config: FrontendConfig, camera: Camera, guessed: bool, state: RunState,
            seconds: dict, total: float) -> dict:
    c = state.counters
    return {"format": "colonslam-frontend-report", "version": 1, "colonslam_version": __version__,
            "input": source.path.name, "input_kind": source.kind, "fps": source.fps, "crop": source.crop,
            "duration_s": round(source.duration, 3), "stride": source.stride,
            "camera": camera.to_dict(), "camera_guessed": guessed, "config": to_dict(config),
            "overlay": source.overlay.summary() if source.overlay is not None else None,
            "frames": {"input": source.num_frames, "processed": c.get("usable", 0) + sum(c.get("skipped", {}).values()),
                       "usable": c.get("usable", 0), "skipped": c.get("skipped", {}), "tracked": c.get("tracked", 0),
                       "lost": c.get("lost", 0)},
            "tracking_losses": state.losses, "short_runs": state.short_runs,
            "submaps": state.submaps,
            "timings": {k: round(v, 3) for k, v in seconds.items()}, "seconds": round(total, 3),
            "log": state.log}

