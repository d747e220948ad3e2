"""``run_live``: a source and the mapping worker, from the first submap to the end of the input.

The source runs in the calling thread (the front end, or the replay's waits), the loop in the
mapping worker's thread, so the front end goes on reading the video while a submap is decided.
Stopping (the ``stop`` event, Ctrl-C) ends the source at once and lets the worker finish the
decision in progress; what is on disk is then a valid sequence and the map of every decided
submap, and ``resume=True`` continues from there (the front end from its own checkpoint).
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from colonslam.config import to_dict
from colonslam.errors import ColonSLAMError, MapError, one_line
from colonslam.features.cache import ArrayCache
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.source import Crop
from colonslam.io.sequence import read_submap
from colonslam.live.clock import MAX_FRAME_DELAY_S, Stopped, VideoClock
from colonslam.live.folder import SEQUENCE, LiveFolder, check_folder, input_kind, prepare_folder, published
from colonslam.live.mapper import Arrival, MappingWorker, restore
from colonslam.live.sources import SequenceReplay, VideoFeed
from colonslam.live.status import FAILED, FINISHED, INTERRUPTED, RUNNING, DecisionTiming, LiveStatus, StatusBook
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap, load_map
from colonslam.topo.settings import Settings
from colonslam.topo.slam import LOAD, ColonSLAM


@dataclass
class LiveOptions:
    paced: bool = True  # False: as fast as possible
    speed: float = 1.0  # video seconds per wall second when paced
    resume: bool = False
    overwrite: bool = False
    camera: Path | None = None  # video inputs: the endoscope's calibration (default: a guessed fisheye)
    crop: Crop | None = None
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    max_delay_s: float = MAX_FRAME_DELAY_S


@dataclass
class LiveResult:
    folder: LiveFolder
    status: LiveStatus
    tmap: TopologicalMap
    finished: bool  # False: stopped before the end of the input (resume it with resume=True)


def live_identity(input_path: Path, kind: str, config: Settings | SLAMConfig, options: LiveOptions) -> dict:
    """What a resumed run must share with the run it resumes (as JSON stores it): the options as
    given, as map.json records them, not what they resolved to on this machine."""
    requested = config.requested if isinstance(config, Settings) else config
    identity = {"input": str(Path(input_path).resolve()), "kind": kind, "slam": to_dict(requested)}
    if kind != SEQUENCE:
        identity.update(frontend=to_dict(options.frontend), crop=list(options.crop) if options.crop else None,
                        camera=str(Path(options.camera).resolve()) if options.camera else None)
    return json.loads(json.dumps(identity))


LIVE_CACHE_ITEMS = 256  # images whose descriptors / local features a live run keeps in memory


def bound_caches(*models, items: int = LIVE_CACHE_ITEMS) -> None:
    """Smaller in-memory caches for a run that may last an hour: the map keeps every keyframe's
    descriptor itself, and local features are needed again only near the current position (an
    evicted one is extracted again, the same). What stays in memory then grows with the map only."""
    for model in models:
        for holder in (model, getattr(model, "extractor", None)):
            cache = getattr(holder, "cache", None)
            if isinstance(cache, ArrayCache):
                cache.max_items = min(cache.max_items, items)


def check_live(input_path: str | Path, out: str | Path, config: Settings | SLAMConfig, options: LiveOptions
               ) -> str:
    """Everything ``run_live`` would refuse, refused now with nothing written; the input's kind."""
    kind = input_kind(input_path)
    identity = live_identity(Path(input_path), kind, config, options)
    check_folder(out, identity, options.resume, options.overwrite,
                 tuple(p for p in (Path(input_path), options.camera) if p is not None))
    return kind


def restore_from_disk(slam: ColonSLAM, folder: LiveFolder) -> int:
    """Replay the saved map's decisions into ``slam``; the number of submaps already decided."""
    if not (folder.map / "map.json").is_file():
        return 0
    saved = load_map(folder.map)
    dirs = published(folder)
    if len(saved.decisions) > len(dirs):
        raise MapError(folder.map, f"holds {len(saved.decisions)} decisions but {folder.sequence} only "
                                   f"{len(dirs)} submaps: not the map of this live run")
    fps = _sequence_fps(folder)
    restore(slam, [read_submap(d, i, fps) for i, d in enumerate(dirs[:len(saved.decisions)])], saved.decisions)
    slam.map.created = saved.created
    return len(saved.decisions)


def _sequence_fps(folder: LiveFolder) -> float | None:
    meta = folder.sequence / "sequence.json"
    return json.loads(meta.read_text(encoding="utf-8")).get("fps") if meta.is_file() else None


def run_live(input_path: str | Path, out: str | Path, config: Settings | SLAMConfig | None = None,
             options: LiveOptions | None = None, *, scorer=LOAD, matcher=LOAD, frontend_matcher=None,
             on_decision: Callable[[Decision, DecisionTiming], None] | None = None,
             stop: threading.Event | None = None, log: Callable[[str], None] | None = None) -> LiveResult:
    """Map ``input_path`` (a video, a frame folder or a sequence to replay) into ``out`` while it plays."""
    config, options = config or SLAMConfig(), options or LiveOptions()  # resolved by ColonSLAM
    input_path = Path(input_path)
    kind = input_kind(input_path)
    identity = live_identity(input_path, kind, config, options)
    inputs = tuple(p for p in (input_path, options.camera) if p is not None)
    # the input is opened (its frames and camera checked) before anything is written
    source = SequenceReplay(input_path) if kind == SEQUENCE else VideoFeed(
        input_path, options.frontend, options.camera, options.crop, frontend_matcher)
    folder, previous = prepare_folder(out, identity, options.resume, options.overwrite, inputs)
    if previous is not None and previous.get("state") == FINISHED:  # resuming a finished run: nothing to do
        return LiveResult(folder, LiveStatus.from_json(previous), load_map(folder.map), finished=True)
    slam = ColonSLAM(config, scorer, matcher)
    bound_caches(slam.scorer, slam.matcher)
    decided = restore_from_disk(slam, folder)
    status = LiveStatus.from_json(previous) if previous else LiveStatus(
        identity=identity, input=str(input_path), kind=kind, paced=options.paced, speed=options.speed)
    status.timings = status.timings[:decided]
    status.resumed += 1 if previous else 0
    status.pid, status.error, status.decided = os.getpid(), None, decided
    status.paced, status.speed, status.duration_s = options.paced, options.speed, round(source.duration_s, 3)
    book = StatusBook(folder.status, status)
    book.update(force=True, state=RUNNING)
    clock = VideoClock(options.paced, options.speed, stop, options.max_delay_s)
    worker = MappingWorker(slam, folder.map, folder.sequence, clock, book, on_decision)
    worker.wake = clock.stop  # a failing worker ends the source's waits too

    def deliver(arrival: Arrival) -> None:
        book.update(published=max(book.status.published, arrival.submap.id + 1), video_t=clock.now())
        worker.hand_over(arrival)

    worker.start()
    try:
        if kind == SEQUENCE:
            source.run(folder, clock, deliver, decided)
        else:
            source.run(folder, clock, deliver, decided, log=log,
                       on_frames=lambda frames: book.update(frames=frames, video_t=clock.now()))
        worker.finish()
        worker.raise_failure()
    except (Stopped, InterruptedError):
        worker.abandon()
        if worker.failure is not None:
            _failed(book, worker.failure)
            raise worker.failure from None
        book.update(force=True, state=INTERRUPTED, video_t=clock.now())
        return LiveResult(folder, book.status, slam.map, finished=False)
    except KeyboardInterrupt:
        clock.stop.set()
        worker.abandon()
        book.update(force=True, state=INTERRUPTED, video_t=clock.now())
        raise
    except BaseException as exc:
        clock.stop.set()
        worker.abandon()
        _failed(book, exc)
        raise
    book.update(force=True, state=FINISHED, video_t=clock.now(), published=len(published(folder)))
    return LiveResult(folder, book.status, slam.map, finished=True)


def _failed(book: StatusBook, exc: BaseException) -> None:
    text = str(exc) if isinstance(exc, ColonSLAMError) else f"{type(exc).__name__}: {exc}"
    book.update(force=True, state=FAILED, error=one_line(text))
