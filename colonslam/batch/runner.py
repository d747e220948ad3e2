"""A batch: sequence folders -> jobs -> tasks on an executor -> one summary row per sequence.

Library code with no printing: ``run_batch`` reports through callbacks, so the command draws a
live display and tests simply collect the rows.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from colonslam.batch.inputs import BatchInput, classify
from colonslam.batch.sequences import (
    FRONTEND_DIR,
    LOG_DIR,
    SequenceJob,
    SequenceResult,
    VideoOptions,
    map_job,
    previous_result,
)
from colonslam.errors import ColonSLAMError, ConfigError, OutputError
from colonslam.executor import Resources, TaskError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.layout import check_outside_submaps
from colonslam.io.paths import check_regular_file
from colonslam.topo.config import SLAMConfig

RESERVED_NAMES = {FRONTEND_DIR, LOG_DIR}  # folders of ``out`` that are not maps
SUMMARY_FIELDS = ["sequence", "status", "submaps", "nodes", "edges", "precision", "recall", "f05", "TP", "FP",
                  "TN", "FN", "seconds", "device", "map", "error"]


@dataclass
class Plan:
    jobs: list[SequenceJob]
    rejected: list[SequenceResult] = field(default_factory=list)  # inputs that are no sequence at all
    repeated: list[Path] = field(default_factory=list)  # inputs given more than once (mapped once)


def plan(paths: Sequence[str | Path], out: str | Path, config: SLAMConfig, video: VideoOptions | None = None) -> Plan:
    """One job per sequence, video or frame folder (see ``batch.inputs``); a path may also be a
    folder of these (its entries, in natural order). Videos and frame folders get the front end
    first, with ``video``'s options (default: ``colonslam video``'s).

    Output names are the folder names (a video's without its suffix), made unique with the
    parent's name (``a-seq_0``) and then a counter, so the same inputs always land in the same
    folders and a rerun finds them.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(out, "--out exists and is not a folder")
    found: list[BatchInput] = []
    rejected: list[SequenceResult] = []
    for path in map(Path, paths):
        try:
            found.extend(classify(path))
        except ColonSLAMError as exc:
            rejected.append(SequenceResult(path.name or str(path), str(path), "failed",
                                           error=" ".join(str(exc).split())))
    unique: dict[Path, BatchInput] = {}
    repeated: list[Path] = []
    for item in found:
        key = item.path.resolve()
        if key in unique:
            repeated.append(item.path)
        else:
            unique[key] = item
    found = list(unique.values())
    names: list[str] = []
    for item in found:
        name = item.name
        if name in names or any(other.name == name for other in found if other.path != item.path):
            name = f"{item.path.parent.name}-{name}" if item.path.parent.name else name
        base, k = name, 2
        while name in names or name in RESERVED_NAMES:
            name, k = f"{base}-{k}", k + 1
        names.append(name)
    if video is None and any(item.needs_frontend for item in found):
        from colonslam.frontend.config import FrontendConfig

        video = VideoOptions(FrontendConfig())
    jobs = [SequenceJob(str(item.path), name, str(out), config, video if item.needs_frontend else None)
            for item, name in zip(found, names)]
    check_outside_submaps(out, [item.path for item in found if not item.needs_frontend], "batch output")
    for job in jobs:
        check_regular_file(job.log_path, OutputError, "log file")  # opened for writing: a FIFO would block
    return Plan(jobs, rejected, repeated)


@dataclass
class BatchRun:
    results: list[SequenceResult]
    executor: str
    seconds: float

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)


def run_batch(jobs: Sequence[SequenceJob], executor, resources: Resources | None = None,
              task: Callable[[SequenceJob], SequenceResult] = map_job,
              on_skip: Callable[[SequenceResult], None] | None = None,
              on_start: Callable[[SequenceJob], None] | None = None,
              on_done: Callable[[SequenceResult], None] | None = None,
              rejected: Sequence[SequenceResult] = (), out: str | Path | None = None) -> BatchRun:
    """Skip what is done, run the rest, and write the summary into ``out`` (default: the jobs'
    folder) even when interrupted."""
    start = time.perf_counter()
    resources = resources or Resources()
    results: dict[str, SequenceResult] = {}
    todo: list[SequenceJob] = []
    for job in jobs:
        previous = previous_result(job)
        if previous is None:
            todo.append(job)
            continue
        results[job.name] = previous
        if on_skip is not None:
            on_skip(previous)

    def finished(i: int, value) -> SequenceResult:
        job = todo[i]
        if isinstance(value, TaskError):
            return SequenceResult(job.name, job.sequence, "failed", error=value.message)
        return value

    order = [r.name for r in rejected] + [job.name for job in jobs]
    try:
        for i, value in executor.run(task, todo, resources,
                                     on_start=(lambda i: on_start(todo[i])) if on_start is not None else None):
            result = finished(i, value)
            results[result.name] = result
            if on_done is not None:
                on_done(result)
    finally:
        for job in todo:
            results.setdefault(job.name, SequenceResult(job.name, job.sequence, "interrupted"))
        for r in rejected:
            results[r.name] = r
        batch = BatchRun([results[name] for name in order], executor.describe(), time.perf_counter() - start)
        out = Path(out) if out is not None else (Path(jobs[0].out) if jobs else None)
        write_summary(batch, out)
    return batch


def _metric(value: float) -> str:
    return "" if value is None or math.isnan(value) else f"{value:.4f}"


def summary_rows(batch: BatchRun, out: Path | None) -> list[dict]:
    rows = []
    for r in batch.results:
        labelled = r.labelled and r.status in ("done", "skipped")
        rows.append({"sequence": r.name, "status": r.status, "submaps": r.submaps or "", "nodes": r.nodes or "",
                     "edges": r.edges if r.status in ("done", "skipped") else "",
                     "precision": _metric(r.precision), "recall": _metric(r.recall), "f05": _metric(r.f05),
                     "TP": r.tp if labelled else "", "FP": r.fp if labelled else "",
                     "TN": r.tn if labelled else "", "FN": r.fn if labelled else "",
                     "seconds": f"{r.seconds:.1f}" if r.seconds else "", "device": r.device,
                     "map": str(out / r.name) if out is not None and r.status in ("done", "skipped") else "",
                     "error": r.error})
    return rows


def to_csv(rows: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SUMMARY_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def to_markdown(rows: list[dict], batch: BatchRun) -> str:
    header = ["Sequence", "Status", "Submaps", "Nodes", "P", "R", "F0.5", "Time (s)", "Device"]
    keys = ["sequence", "status", "submaps", "nodes", "precision", "recall", "f05", "seconds", "device"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---", "---"] + ["---:"] * 6 + ["---"]) + "|"]
    for row in rows:
        cells = [str(row[k]) if row[k] != "" else "–" for k in keys]
        cells[4:7] = [c if c == "–" else f"{float(c):.3f}" for c in cells[4:7]]
        lines.append("| " + " | ".join(cells) + " |")
    counts = ", ".join(f"{batch.count(s)} {s}" for s in ("done", "skipped", "failed", "interrupted")
                       if batch.count(s))
    lines += ["", f"{len(rows)} sequences ({counts}) in {batch.seconds:.1f} s; {batch.executor}."]
    failed = [row for row in rows if row["error"]]
    if failed:
        lines += ["", "Failures:", ""] + [f"- {row['sequence']}: {row['error']}" for row in failed]
    return "\n".join(lines) + "\n"


def write_summary(batch: BatchRun, out: Path | None) -> None:
    if out is None:
        return
    rows = summary_rows(batch, out)
    atomic_write_text(out / "summary.csv", to_csv(rows))
    atomic_write_text(out / "summary.md", to_markdown(rows, batch))
