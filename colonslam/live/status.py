"""``live.json``: what a live run has done so far, written atomically and often, read by the explorer.

The mapping worker records one entry per decision (the submap, its node, when its video ended,
when the decision was saved, the lag between the two); the source records the video's clock and
the front end's frame counts (skipped frames by reason, ``late`` among them). Writes from the two
threads go through one lock, and frequent updates are thinned to one write per ``every_s``.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from colonslam.io.atomic import atomic_write_text
from colonslam.live.folder import LIVE_FORMAT, LIVE_VERSION

STARTING, RUNNING, FINISHED, INTERRUPTED, FAILED = "starting", "running", "finished", "interrupted", "failed"


@dataclass
class DecisionTiming:
    submap: int
    node: int
    trigger: str
    t_end: float  # video time at which the submap's video ended
    t_decided: float  # video time when its decision was saved
    elapsed_ms: float  # the loop's own time for it (ColonSLAM.process)

    @property
    def lag_s(self) -> float:
        return self.t_decided - self.t_end

    def to_dict(self) -> dict:
        return {**asdict(self), "lag_s": round(self.lag_s, 3)}

    @classmethod
    def from_dict(cls, data: dict) -> DecisionTiming:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__})


def quantile(values: list[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default) without importing numpy; nan when empty."""
    if not values:
        return math.nan
    ordered = sorted(values)
    position = q * (len(ordered) - 1)
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def lag_summary(timings: list[DecisionTiming]) -> dict:
    """Median, p95 and max of the lag (video time at the decision minus the submap's end), seconds."""
    lags = [t.lag_s for t in timings]
    return {"decisions": len(lags), "median_s": quantile(lags, 0.5), "p95_s": quantile(lags, 0.95),
            "max_s": max(lags) if lags else math.nan}


@dataclass
class LiveStatus:
    identity: dict
    input: str
    kind: str
    paced: bool
    speed: float
    state: str = STARTING
    error: str | None = None
    video_t: float = 0.0
    duration_s: float | None = None
    published: int = 0
    decided: int = 0
    frames: dict = field(default_factory=dict)  # front end: processed, usable, skipped by reason
    timings: list[DecisionTiming] = field(default_factory=list)
    resumed: int = 0  # times this run was resumed
    pid: int = field(default_factory=os.getpid)

    def to_json(self) -> dict:
        return {"format": LIVE_FORMAT, "version": LIVE_VERSION, "identity": self.identity, "input": self.input,
                "kind": self.kind, "paced": self.paced, "speed": self.speed, "state": self.state,
                "error": self.error, "video_t": round(self.video_t, 3), "duration_s": self.duration_s,
                "published": self.published, "decided": self.decided, "frames": self.frames,
                "lag": _finite(lag_summary(self.timings)), "decisions": [t.to_dict() for t in self.timings],
                "resumed": self.resumed, "pid": self.pid,
                "updated": datetime.now(timezone.utc).isoformat(timespec="seconds")}

    @classmethod
    def from_json(cls, data: dict) -> LiveStatus:
        status = cls(identity=data["identity"], input=data["input"], kind=data["kind"], paced=data["paced"],
                     speed=data["speed"], state=data["state"], error=data.get("error"),
                     video_t=data.get("video_t", 0.0), duration_s=data.get("duration_s"),
                     published=data.get("published", 0), decided=data.get("decided", 0),
                     frames=data.get("frames", {}), resumed=data.get("resumed", 0))
        status.timings = [DecisionTiming.from_dict(d) for d in data.get("decisions", [])]
        return status


def _finite(summary: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else
                round(v, 3) if isinstance(v, float) else v) for k, v in summary.items()}


class StatusBook:
    """The one writer of ``live.json``: every change under a lock, frequent ones thinned."""

    def __init__(self, path: Path, status: LiveStatus, every_s: float = 1.0):
        self.path, self.status, self.every_s = Path(path), status, every_s
        self._lock = threading.Lock()
        self._written = -math.inf

    def update(self, force: bool = False, **changes) -> None:
        with self._lock:
            for key, value in changes.items():
                setattr(self.status, key, value)
            now = time.monotonic()
            if force or now - self._written >= self.every_s:
                self._write(now)

    def record(self, timing: DecisionTiming, **changes) -> None:
        with self._lock:
            self.status.timings.append(timing)
            for key, value in changes.items():
                setattr(self.status, key, value)
            self._write(time.monotonic())

    def _write(self, now: float) -> None:
        atomic_write_text(self.path, json.dumps(self.status.to_json(), separators=(",", ":")) + "\n")
        self._written = now
