"""The video's clock: where the video is now, so that a live run can say how late each decision is.

Played at its own speed (``speed`` video seconds per wall second), the clock is wall time since the
first frame (or the resumed position); as fast as possible, it is the furthest point the source has
read. A ``stop`` event ends every wait at once, so Ctrl-C never waits for the next frame's time.
"""

from __future__ import annotations

import threading
import time

MAX_FRAME_DELAY_S = 0.5  # a frame that waited longer than this for the front end is skipped (``late``)


class Stopped(Exception):
    """The run was asked to stop while waiting for the video."""


class VideoClock:
    def __init__(self, paced: bool = True, speed: float = 1.0, stop: threading.Event | None = None,
                 max_delay_s: float = MAX_FRAME_DELAY_S, now=time.monotonic):
        if not speed > 0:
            raise ValueError("speed must be positive")
        self.paced, self.speed, self.max_delay_s = paced, speed, max_delay_s
        self.stop = stop or threading.Event()
        self._now = now
        self._origin: tuple[float, float] | None = None  # (video time, wall time) of the start
        self._reached = 0.0  # as fast as possible: the furthest video time read
        self._lock = threading.Lock()

    def start(self, t_video: float) -> None:
        """Anchor the clock: video time ``t_video`` is now (a later call changes nothing)."""
        with self._lock:
            if self._origin is None:
                self._origin = (t_video, self._now())
                self._reached = max(self._reached, t_video)

    @property
    def started(self) -> bool:
        return self._origin is not None

    def now(self) -> float:
        """The video time playing now (as fast as possible: the furthest read)."""
        with self._lock:
            if not self.paced or self._origin is None:
                return self._reached
            t0, wall0 = self._origin
            return t0 + (self._now() - wall0) * self.speed

    def advance(self, t_video: float) -> None:
        """The source has read up to ``t_video`` (what the clock says when not paced)."""
        with self._lock:
            self._reached = max(self._reached, t_video)

    def wait(self, t: float) -> None:
        """Block until video time ``t`` is due; raises Stopped when the run is stopped meanwhile."""
        self.start(t)
        self.advance(t)
        while self.paced:
            ahead = (t - self.now()) / self.speed
            if ahead <= 0:
                break
            if self.stop.wait(min(ahead, 0.25)):
                raise Stopped
        if self.stop.is_set():
            raise Stopped

    def abandon(self) -> None:
        """The source ends early: every wait ends now (``Stopped``), the mapping worker's too."""
        self.stop.set()

    def late(self, t: float) -> bool:
        """A frame of time ``t`` handed over now is too late to be worth processing."""
        return self.paced and self.now() - t > self.max_delay_s * self.speed
