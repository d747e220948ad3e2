"""Finished submaps built (pair matching, COLMAP, writing) beside the tracker instead of inside it.

A submap's reconstruction takes seconds (COLMAP, and LightGlue on each keyframe with the next few);
done in the tracker's thread, tracking stops meanwhile and, on a video played at its own speed,
the frames of those seconds are skipped as late. ``SubmapBuilder`` does that work in a thread of
its own, one submap after the other in the order they were cut, so they are saved, checkpointed
and handed on (``on_submap``) in that order. The keyframe pairs COLMAP needs beyond the tracked
ones are matched as soon as both keyframes exist, while the submap is still being tracked, so
that little is left once it ends. At most ``waiting`` finished submaps wait for the builder:
beyond that ``submit`` blocks, the tracker stops reading, and a paced video skips frames (the
front end's back-pressure), never an unbounded queue. ``waiting=0`` builds each submap in the
caller's thread, as before, with the same results.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.reconstruct import Reconstruction, reconstruct_submap
from colonslam.frontend.tracking import SubmapTrack, TrackedFrame, Verified, Verifier
from colonslam.frontend.workdir import RunState, submap_folder, write_submap
from colonslam.io.images import write_image
from colonslam.io.model import Camera, Keyframe

MAX_WAITING = 1  # finished submaps waiting for the builder (one more may be in progress)
PairKey = tuple[int, int]  # input frame indices of two keyframes of one submap


@dataclass
class Finished:
    """A submap whose tracking ended, and the checkpoint that is valid once it is saved."""

    track: SubmapTrack
    resume_at: int  # the input position a resumed run starts from
    counters: dict  # the front end's counts at that position
    log: list  # the tracking log up to it
    short_runs: list
    losses: int


class SubmapBuilder:
    """Builds finished submaps in order, in a thread of its own (or inline when ``waiting`` is 0).

    ``build(finished)`` saves one submap; it runs in the builder's thread and may block (a caller
    further on that is full). An error there stops the builder and is raised in the caller's
    thread by the next ``submit``, ``check`` or ``close``.
    """

    def __init__(self, build: Callable[[Finished, dict[PairKey, Verified]], None], verify: Verifier,
                 window: int, waiting: int = MAX_WAITING, seconds: dict | None = None, min_keyframes: int = 2):
        self.build, self.verify, self.window, self.waiting = build, verify, window, waiting
        self.min_keyframes = min_keyframes  # shorter runs never become submaps: nothing matched ahead for them
        self.seconds = seconds if seconds is not None else {"pair_matching": 0.0}  # time matching ahead
        self.pairs: dict[PairKey, Verified] = {}  # matched ahead of the submap's end (builder thread only)
        self.failure: BaseException | None = None
        self._tasks: queue.Queue = queue.Queue()
        self._slots = threading.Semaphore(waiting + 1) if waiting > 0 else None  # waiting + the one in progress
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if waiting > 0:
            self._thread = threading.Thread(target=self._work, name="colonslam-submap-builder", daemon=True)
            self._thread.start()

    def keyframe_added(self, keyframes: list[TrackedFrame]) -> None:
        """The tracker's newest keyframe: queue its matching with the keyframes before the last one
        (from the ``min_keyframes``-th keyframe on, with the earlier ones' pairs then)."""
        n = len(keyframes)
        if self._thread is None or n < self.min_keyframes:
            return
        newest = range(2, n) if n == self.min_keyframes else (n - 1,)
        todo = [(keyframes[i], keyframes[j]) for j in newest for i in range(max(0, j - self.window), j - 1)]
        if todo:
            self._tasks.put(("pairs", todo))

    def submit(self, finished: Finished) -> None:
        """Hand over a finished submap; blocks while ``waiting`` others wait for the builder."""
        self.check()
        if self._thread is None:
            self.build(finished, {})
            return
        while not self._slots.acquire(timeout=0.2):
            self.check()
        self._tasks.put(("build", finished))

    def check(self) -> None:
        if self.failure is not None:
            raise self.failure

    def close(self, wait: bool) -> None:
        """``wait``: build every submap handed over, then raise what failed. Otherwise the submap in
        progress is completed (its save and checkpoint stay whole) and those still waiting are dropped:
        a resumed run tracks them again from the last checkpoint."""
        if self._thread is None:
            return
        if not wait:
            self._stop.set()
        self._tasks.put(("end", None))
        self._thread.join()
        if wait:
            self.check()

    def _work(self) -> None:
        while True:
            kind, item = self._tasks.get()
            if kind == "end" or self._stop.is_set():
                return
            try:
                if kind == "pairs":
                    mark = time.perf_counter()
                    for a, b in item:
                        self.pairs[(a.index, b.index)] = self.verify(a.features, b.features)
                    _add(self.seconds, "pair_matching", mark)
                else:
                    self._build(item)
            except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
                self.failure = exc
                return

    def _build(self, finished: Finished) -> None:
        try:
            self.build(finished, self.pairs)
        finally:
            self._slots.release()
        last = finished.track.keyframes[-1].index  # every pair up to here belongs to this or a dropped run
        self.pairs = {k: v for k, v in self.pairs.items() if k[1] > last}


Log = Callable[[str], None]


def finish_submap(track: SubmapTrack, state: RunState, work: Path, camera: Camera, verify: Verifier,
                  config: FrontendConfig, seconds: dict, log: Log, pairs: dict[PairKey, Verified]) -> dict:
    """Write one tracked submap into the work folder (images, COLMAP poses and points); its summary,
    appended to ``state.submaps``. ``pairs``: keyframe pairs already matched (by input frame)."""
    mark = time.perf_counter()
    name = f"{len(state.submaps):03d}"
    folder = submap_folder(work, name)
    suffix = "." + config.image_format
    names = [f"f_{kf.index:07d}{suffix}" for kf in track.keyframes]
    for kf, image_name in zip(track.keyframes, names):
        write_image(folder / "KeyFrames" / image_name, kf.rgb)
    mark = _add(seconds, "writing", mark)
    result = reconstruct_submap(track, names, folder / "KeyFrames", camera, verify, config.reconstruction, pairs)
    seconds["pair_matching"] += result.matching_seconds
    mark = _add(seconds, "mapping", mark + result.matching_seconds)
    keep, info = posed_keyframes(track, result, config)
    for i, image_name in enumerate(names):
        if i not in keep:
            (folder / "KeyFrames" / image_name).unlink()
    keyframes = [Keyframe(image_path=folder / "KeyFrames" / names[i], frame=track.keyframes[i].index,
                          timestamp=round(track.keyframes[i].t, 4),
                          pose=result.poses.get(i) if info["posed"] else None) for i in keep]
    posed = info["posed"]
    write_submap(folder, keyframes, result.points if posed else None, result.colors if posed else None, info)
    _add(seconds, "writing", mark)
    summary = {"name": name, "first_frame": track.keyframes[0].index, "last_frame": track.last_tracked,
               "t_start": round(track.keyframes[0].t, 4), "t_end": round(track.keyframes[-1].t, 4),
               "end": track.end, "densified": track.densified, **info}
    state.submaps.append(summary)
    log(f"submap {name}: {len(keyframes)} keyframes, frames {summary['first_frame']}-{summary['last_frame']}, "
        + (f"{len(result.points)} points" if posed else f"no poses ({info['status']})"))
    return summary


def _add(seconds: dict, stage: str, since: float) -> float:
    now = time.perf_counter()
    seconds[stage] += now - since
    return now


def posed_keyframes(track: SubmapTrack, result: Reconstruction, config: FrontendConfig) -> tuple[list[int], dict]:
    """Which keyframes the submap keeps, and whether it carries poses.

    When most keyframes registered, the few COLMAP could not place are dropped (and listed), so
    the submap is fully posed; otherwise every keyframe stays, without poses: never dropped silently.
    """
    n = len(track.keyframes)
    registered = sorted(result.poses)
    share = len(registered) / n
    posed = result.ok and share >= config.reconstruction.min_registered \
        and len(registered) >= config.tracking.min_keyframes
    status = result.status if not result.ok or posed else f"only {len(registered)} of {n} keyframes registered"
    keep = registered if posed else list(range(n))
    info = {"posed": posed, "status": status if not posed else "reconstructed", "keyframes": len(keep),
            "registered": len(registered), "tracked_keyframes": n, "points": len(result.points) if posed else 0,
            "reprojection_px": None if result.reprojection_px is None else round(result.reprojection_px, 3),
            "pairs": result.pairs, "seconds": round(result.seconds, 3),
            "matching_seconds": round(result.matching_seconds, 3),
            "dropped_keyframes": [track.keyframes[i].index for i in range(n) if i not in keep]}
    return keep, info
