"""The mapping worker: each published submap through ``ColonSLAM.process``, the map saved after each.

Submaps come through a bounded queue (the source blocks when the worker is behind: a video's front
end then skips frames as ``late`` instead of piling them up). The worker saves the whole map after
every decision with ``save_map``, exactly as ``colonslam run`` saves its map at the end, so a run
stopped at any instant leaves the map of every submap decided so far. Resuming rebuilds the loop's
state from the saved decisions (``restore``): each decided submap is admitted and remembered as
``process`` would have, and its recorded decision is applied instead of being searched again, so
the next decisions are those an uninterrupted run makes.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from colonslam.errors import one_line
from colonslam.io.model import Submap
from colonslam.live.clock import VideoClock
from colonslam.live.status import DecisionTiming, StatusBook
from colonslam.topo.map import Decision, TopologicalMap, save_map
from colonslam.topo.slam import ColonSLAM

MAX_PENDING = 2  # finished submaps waiting for the loop; a source hands over more only as they are decided


@dataclass(frozen=True)
class Arrival:
    """A submap published in the live sequence, and when its video ended."""

    submap: Submap
    t_end: float


def restore(slam: ColonSLAM, submaps: list[Submap], decisions: list[Decision]) -> None:
    """Bring a fresh ``slam`` to where it stood after ``decisions`` (one per submap, in order)."""
    if slam.map.decisions:
        raise ValueError("restore needs a ColonSLAM that has decided nothing yet")
    for submap, decision in zip(submaps, decisions, strict=True):
        if decision.submap != submap.id:
            raise ValueError(f"decision for submap {decision.submap} where submap {submap.id} was expected")
        keyframes, descriptors = slam.admit(submap)
        slam.map.apply(Decision.from_dict(decision.to_dict()))
        slam.remember(submap.id, keyframes, descriptors)


class MappingWorker:
    """A thread that decides submaps in arrival order; ``failure`` holds what stopped it, if anything."""

    def __init__(self, slam: ColonSLAM, map_dir: Path, sequence_root: Path, clock: VideoClock, book: StatusBook,
                 on_decision: Callable[[Decision, DecisionTiming], None] | None = None,
                 max_pending: int = MAX_PENDING):
        self.slam, self.map_dir, self.clock, self.book = slam, Path(map_dir), clock, book
        self.slam.map.sequence_root = Path(sequence_root)
        self.on_decision = on_decision
        self.queue: queue.Queue[Arrival | None] = queue.Queue(maxsize=max_pending)
        self.failure: BaseException | None = None
        self.stop = threading.Event()  # set: leave after the decision in progress
        self.wake: threading.Event | None = None  # set when the worker fails (ends the source's waits)
        self._thread = threading.Thread(target=self._work, name="colonslam-live-mapping", daemon=True)

    @property
    def tmap(self) -> TopologicalMap:
        return self.slam.map

    def start(self) -> None:
        self._thread.start()

    def hand_over(self, arrival: Arrival) -> None:
        """Queue a submap; blocks while ``max_pending`` wait (back-pressure). Raises the worker's failure."""
        while True:
            self.raise_failure()
            if self.stop.is_set() or self.clock.stop.is_set():
                raise InterruptedError("the mapping was stopped")
            try:
                self.queue.put(arrival, timeout=0.2)
                return
            except queue.Full:
                continue

    def finish(self, timeout: float | None = None) -> bool:
        """No more submaps: let the worker decide the queued ones; True when it ended in time."""
        while self._thread.is_alive():
            try:
                self.queue.put(None, timeout=0.2)
                break
            except queue.Full:
                if self.failure is not None:
                    break
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def abandon(self, timeout: float = 60.0) -> None:
        """Stop after the decision in progress (its save completes: the map on disk stays whole)."""
        self.stop.set()
        self._thread.join(timeout)

    def raise_failure(self) -> None:
        if self.failure is not None:
            raise self.failure

    def _work(self) -> None:
        try:
            while not (self.stop.is_set() or self.clock.stop.is_set()):  # stopped: no further decision
                try:
                    arrival = self.queue.get(timeout=0.2)
                except queue.Empty:
                    continue
                if arrival is None:
                    return
                self.decide(arrival)
        except BaseException as exc:  # noqa: BLE001 - kept for the source's thread, which raises it
            self.failure = exc
            self.book.update(force=True, state="failed", error=one_line(f"{type(exc).__name__}: {exc}"))
            if self.wake is not None:
                self.wake.set()

    def decide(self, arrival: Arrival) -> Decision:
        if arrival.submap.id != len(self.tmap.decisions):
            raise ValueError(f"submap {arrival.submap.id} arrived where submap {len(self.tmap.decisions)} was due")
        decision = self.slam.process(arrival.submap)
        save_map(self.tmap, self.map_dir)
        timing = DecisionTiming(submap=decision.submap, node=decision.node, trigger=decision.trigger,
                                t_end=round(arrival.t_end, 3), t_decided=round(self.clock.now(), 3),
                                elapsed_ms=round(decision.elapsed_ms, 1))
        self.book.record(timing, decided=len(self.tmap.decisions), video_t=self.clock.now())
        if self.on_decision is not None:
            self.on_decision(decision, timing)
        return decision
