"""One batch task: map one sequence (and score it where it has labels), as a picklable function.

The task writes ``<out>/<name>/`` (the map folder ``colonslam run`` writes, plus
``evaluation.json`` when the sequence is labelled and ``batch.json``, the task's record) in one
rename, so an interrupted batch never leaves a half map behind, and ``<out>/logs/<name>.log``.
``batch.json`` holds a fingerprint of the configuration and of the sequence's files: a rerun skips
a sequence whose fingerprint is unchanged and redoes it otherwise.

A video (or a folder of frames) first goes through the video front end into
``<out>/sequences/<name>/``, which is then mapped like any sequence. That folder is kept: a rerun
whose map step must be redone (another ``--mode``, say) reuses it when the video and the
front-end settings are unchanged, and an interrupted front end resumes from its last submap.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from colonslam.errors import ColonSLAMError
from colonslam.topo.config import SLAMConfig

if TYPE_CHECKING:
    from colonslam.frontend.config import FrontendConfig

RECORD = "batch.json"
LOG_DIR = "logs"
# Settings that change where caches live, not what the map is.
NOT_FINGERPRINTED = {"cache_dir"}
FRONTEND_DIR = "sequences"


@dataclass(frozen=True)
class VideoOptions:
    """How the front end reads every video of the batch (``colonslam video``'s options)."""

    config: FrontendConfig
    camera: str | None = None
    crop: tuple[int, int, int, int] | None = None


@dataclass(frozen=True)
class SequenceJob:
    sequence: str  # the sequence folder, as every worker sees it
    name: str  # its folder under ``out``
    out: str
    config: SLAMConfig
    video: VideoOptions | None = None  # set: ``sequence`` is a video or frame folder for the front end

    @property
    def map_dir(self) -> Path:
        return Path(self.out) / self.name

    @property
    def frontend_dir(self) -> Path:
        """Where the front end writes the sequence it cuts from the video."""
        return Path(self.out) / FRONTEND_DIR / self.name

    @property
    def log_path(self) -> Path:
        return Path(self.out) / LOG_DIR / f"{self.name}.log"


@dataclass
class SequenceResult:
    """One summary row; NaN metrics when the sequence has no labels or the task failed."""

    name: str
    sequence: str
    status: str  # done | skipped | failed
    submaps: int = 0
    nodes: int = 0
    edges: int = 0
    labelled: bool = False
    precision: float = math.nan
    recall: float = math.nan
    f05: float = math.nan
    tp: int = 0
    fp: int = 0
    tn: int = 0
    fn: int = 0
    seconds: float = 0.0
    device: str = ""
    worker: str = ""
    models_loaded: bool = False  # False: this worker process already held the models
    error: str = ""

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> SequenceResult:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values = {k: (math.nan if v is None and fields[k].type == "float" else v)
                  for k, v in data.items() if k in fields}
        return cls(**values)


def fingerprint(job: SequenceJob) -> str:
    """What the map depends on: every setting but cache locations, and each file of the sequence
    (name, size, modification time), so a re-simulated or edited sequence is mapped again."""
    config = {k: v for k, v in dataclasses.asdict(job.config).items() if k not in NOT_FINGERPRINTED}
    if job.video is not None:
        config["video"] = dataclasses.asdict(job.video)
        if job.video.camera:
            config["video"]["camera_file"] = _file_stamp(Path(job.video.camera))
    root = Path(job.sequence)
    files = [_file_stamp(root)] if root.is_file() else []
    for folder, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(n for n in names if not n.startswith(".")):
            stat = (Path(folder) / name).stat()
            files.append((os.path.relpath(Path(folder) / name, root), stat.st_size, stat.st_mtime_ns))
    text = json.dumps({"config": config, "sequence": str(root.resolve()), "files": files}, sort_keys=True)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


def _file_stamp(path: Path) -> tuple:
    try:
        stat = path.stat()
    except OSError:
        return (str(path), None, None)  # missing: the task reports it
    return (path.name, stat.st_size, stat.st_mtime_ns)


def previous_result(job: SequenceJob) -> SequenceResult | None:
    """The row this job already left in its map folder, when its map is complete and its fingerprint matches."""
    record = job.map_dir / RECORD
    if not (record.is_file() and (job.map_dir / "map.json").is_file()):
        return None
    try:
        data = json.loads(record.read_text(encoding="utf-8"))
        if data.get("fingerprint") != fingerprint(job):
            return None
        result = SequenceResult.from_dict(data["result"])
    except (OSError, ValueError, KeyError, TypeError):
        return None  # an unreadable record: the sequence is simply mapped again
    result.status = "skipped"
    return result


# The front end's XFeat + LighterGlue, one per process and setting, like the models above.
_FRONTEND_MATCHERS: dict[tuple, object] = {}


def cut_video(job: SequenceJob, log: IO[str]) -> Path:
    """The front end on the job's video: its sequence folder, reused when it is already complete for
    this video and these settings, resumed when an earlier task was interrupted."""
    from colonslam.frontend.pipeline import (
        build_matcher,
        completed_frontend,
        run_frontend,
    )
    from colonslam.frontend.report import format_report

    options, out = job.video, job.frontend_dir
    out.parent.mkdir(parents=True, exist_ok=True)
    done = completed_frontend(job.sequence, out, options.config, camera=options.camera, crop=options.crop)
    if done is not None:
        log.write(f"front end: reusing {out} (same video and settings)\n")
        return out
    t = options.config.tracking
    key = (t.matcher, t.max_keypoints, t.detection_threshold, t.resize, options.config.device)
    matcher = _FRONTEND_MATCHERS.get(key) or _FRONTEND_MATCHERS.setdefault(key, build_matcher(options.config))
    log.write(f"front end: {job.sequence} -> {out}\n")
    result = run_frontend(job.sequence, out, options.config, camera=options.camera, crop=options.crop,
                          overwrite=True, discard_other_runs=True, matcher=matcher,
                          log=lambda message: log.write(f"  {message}\n"))
    log.write(format_report(result.report, out, result.resumed) + "\n")
    return out


def device_description() -> str:
    import torch

    if torch.cuda.is_available():
        return f"cuda ({torch.cuda.get_device_name(0)})"
    from colonslam.threads import workers

    count = workers()
    return f"cpu, {count} worker{'s' if count != 1 else ''}"


def map_job(job: SequenceJob) -> SequenceResult:
    """The task: read, map, score, write; bad input becomes a failed row with its one-line error."""
    start = time.perf_counter()
    result = SequenceResult(job.name, job.sequence, "failed", worker=f"{socket.gethostname()}:{os.getpid()}")
    job.log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(job.log_path, "w", encoding="utf-8", buffering=1) as log:
        log.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {job.sequence} -> {job.map_dir} on {result.worker}\n")
        try:
            _map_into(job, result, log, start)
            result.status = "done"
        except ColonSLAMError as exc:
            result.error = " ".join(str(exc).split())
            log.write(f"error: {result.error}\n")
        except Exception as exc:  # a bug: one line in the summary, the traceback in the log
            result.error = f"internal error {type(exc).__name__}: {' '.join(str(exc).split())} (traceback in " \
                           f"{job.log_path})"
            log.write(traceback.format_exc())
        result.seconds = time.perf_counter() - start
        log.write(f"{result.status} in {result.seconds:.1f} s\n")
    return result


def _map_into(job: SequenceJob, result: SequenceResult, log: IO[str], start: float) -> None:
    from colonslam.evaluation.maps import map_and_score
    from colonslam.io.sequence import read_sequence
    from colonslam.topo.map import save_map
    from colonslam.topo.models import worker_models
    from colonslam.topo.settings import resolve

    config = resolve(job.config)  # on this worker's machine, as ``colonslam run`` resolves its options
    stamp = fingerprint(job)
    sequence = read_sequence(cut_video(job, log) if job.video is not None else job.sequence)
    result.submaps = len(sequence)
    result.device = device_description()
    scorer, matcher, result.models_loaded = worker_models(config)
    log.write(f"{config.label()}: {len(sequence)} submaps, {sequence.num_keyframes} keyframes, {result.device}, "
              f"models {'loaded' if result.models_loaded else 'already loaded in this worker'}\n")
    mapped = map_and_score(sequence, config, scorer, matcher, on_decision=lambda d: log.write(
        f"submap {d.submap} -> node {d.node} ({d.trigger}, {d.elapsed_ms:.0f} ms)\n"))
    tmap = mapped.tmap
    result.nodes, result.edges = len(tmap.nodes), len(tmap.edges)
    extra = {}
    if mapped.evaluation is not None:
        s = mapped.evaluation.summary()
        result.labelled = True
        result.precision, result.recall, result.f05 = s["precision"], s["recall"], s["f05"]
        result.tp, result.fp, result.tn, result.fn = s["TP"], s["FP"], s["TN"], s["FN"]
        log.write(f"against labels.txt: P {s['precision']:.3f} R {s['recall']:.3f} F0.5 {s['f05']:.3f}\n")
        extra["evaluation.json"] = json.dumps({sequence.name: mapped.report()}, indent=1) + "\n"
    result.status = "done"
    result.seconds = time.perf_counter() - start  # recorded in batch.json
    extra[RECORD] = json.dumps({"fingerprint": stamp, "result": result.to_dict()}, indent=1) + "\n"
    save_map(tmap, job.map_dir, extra=extra)
    log.write(f"{len(tmap.nodes)} nodes, {len(tmap.edges)} edges written to {job.map_dir}\n")
