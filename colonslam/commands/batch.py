"""``colonslam batch``: many sequences through one executor, with a live display and a summary."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from colonslam.batch.runner import plan, run_batch
from colonslam.batch.sequences import SequenceResult, VideoOptions
from colonslam.commands.common import executor_from_args
from colonslam.errors import ConfigError, one_line
from colonslam.executor import Resources
from colonslam.io.paths import check_new_output

# A GPU is shared by this many sequences when the cluster has GPUs (L and LightGlue need < 2 GB each).
DEFAULT_GPU_SHARE = 0.25


def task_resources(args, executor) -> Resources:
    cpus = float(args.cpus_per_task)
    if cpus <= 0:
        raise ConfigError("--cpus-per-task", f"must be > 0, got {args.cpus_per_task}")
    gpus = args.gpus_per_task
    if gpus is None:
        has_gpu = getattr(executor, "resources", None) and executor.resources().get("GPU", 0) > 0
        gpus = DEFAULT_GPU_SHARE if has_gpu else 0.0
    if gpus < 0:
        raise ConfigError("--gpus-per-task", f"must be >= 0, got {gpus}")
    return Resources(cpus=cpus, gpus=float(gpus))


def video_options(args) -> VideoOptions:
    """``colonslam video``'s options for the batch's videos, checked before any work starts."""
    from colonslam.config import load_config
    from colonslam.frontend.camera import read_camera
    from colonslam.frontend.config import FrontendConfig
    from colonslam.frontend.source import parse_crop

    fps = getattr(args, "fps", None)
    flags = {"--fps": {"source": {"fps": fps}} if fps is not None else {}}
    config = load_config(FrontendConfig(), getattr(args, "video_config", None), getattr(args, "video_set", []),
                         table="video", flags=flags)
    camera = getattr(args, "camera", None)
    if camera is not None:
        read_camera(camera)  # a bad camera file is one error now, not one per video
        camera = str(Path(camera).resolve())
    return VideoOptions(config, camera, parse_crop(getattr(args, "crop", None)))


def check_batch_flags(args) -> None:
    """The executor flags, checked before anything is planned or written."""
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    if args.retries is not None and args.retries < 0:
        raise ConfigError("--retries", f"must be >= 0, got {args.retries}")
    if not float(args.cpus_per_task) > 0:
        raise ConfigError("--cpus-per-task", f"must be > 0, got {args.cpus_per_task}")
    if args.gpus_per_task is not None and not args.gpus_per_task >= 0:
        raise ConfigError("--gpus-per-task", f"must be >= 0, got {args.gpus_per_task}")


def is_batch_folder(path: Path) -> bool:
    """An earlier batch's output (what a rerun resumes): its summary, logs, videos' sequences or a map folder."""
    from colonslam.topo.map import is_map_folder

    return ((path / "summary.csv").is_file() or (path / "logs").is_dir() or (path / "sequences").is_dir()
            or any(is_map_folder(d) for d in path.iterdir() if d.is_dir()))


def failure_line(r: SequenceResult) -> str:
    """A failed sequence's error, prefixed with its name unless the error already starts with its path
    (``afile: afile: not a video`` said the same thing twice)."""
    if r.error.startswith((f"{r.sequence}:", f"{r.sequence}{os.sep}", f"{r.name}:")):
        return one_line(r.error)
    return one_line(f"{r.name}: {r.error}")


def _row_line(r: SequenceResult) -> str:
    if r.status == "failed":
        return f"[red]failed[/red]: {failure_line(r)}"
    def fmt(value: float) -> str:
        return "–" if math.isnan(value) else f"{value:.3f}"

    scores = f", P {fmt(r.precision)} R {fmt(r.recall)} F0.5 {fmt(r.f05)}" if r.labelled else ""
    verb = "already mapped with this configuration" if r.status == "skipped" else f"{r.seconds:.1f} s on {r.device}"
    return f"{r.name}: {r.submaps} submaps -> {r.nodes} nodes{scores} ({verb})"


class LiveDisplay:
    """done / running / failed / skipped over a bar with an ETA from the sequences finished so far."""

    def __init__(self, total: int):
        from colonslam.progress import progress_bar

        self.progress = progress_bar()
        self.console = self.progress.console
        self.total = total
        self.running: set[str] = set()
        self.failed = 0
        self.skipped = 0
        self.task = None

    def __enter__(self) -> LiveDisplay:
        self.progress.__enter__()
        self.task = self.progress.add_task("batch", total=self.total, status="")
        return self

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)

    def _refresh(self) -> None:
        names = ", ".join(sorted(self.running)[:3]) + ("…" if len(self.running) > 3 else "")
        status = f"{len(self.running)} running{f' ({names})' if names else ''} · {self.failed} failed"
        self.progress.update(self.task, status=status + (f" · {self.skipped} skipped" if self.skipped else ""))

    def skip(self, result: SequenceResult) -> None:
        self.skipped += 1
        self.progress.update(self.task, total=self.total - self.skipped)
        self.console.print(_row_line(result))
        self._refresh()

    def start(self, job) -> None:
        self.running.add(job.name)
        self._refresh()

    def done(self, result: SequenceResult) -> None:
        self.running.discard(result.name)
        self.failed += result.status == "failed"
        self.progress.advance(self.task)
        self.console.print(_row_line(result))
        self._refresh()


def batch_command(args) -> int:
    from colonslam.topo.settings import resolve_settings  # the same run settings as ``colonslam run``

    out = Path(args.out)
    settings = resolve_settings(args.config, args.set, mode=args.mode, no_prior=args.no_prior)
    # Each task gets the options as resolved from the command line and resolves them again where it
    # runs, by the same function: a cluster's node has its own device, and a sequence's fingerprint
    # (what a rerun skips by) stays that of the options.
    config = settings.requested
    check_batch_flags(args)
    # An earlier batch's folder is resumed; the inputs, an unrelated folder, a path under a file are refused.
    check_new_output(out, overwrite=True, inputs=args.sequences, is_ours=is_batch_folder, what="batch output")
    batch_plan = plan(args.sequences, out, config, video_options(args))
    if not batch_plan.jobs:
        if len(batch_plan.rejected) == 1:
            raise ConfigError(None, batch_plan.rejected[0].error)
        raise ConfigError(args.sequences[0], "no sequence to map among the given folders")
    for path in batch_plan.repeated:
        print(f"colonslam batch: {path}: given more than once; mapped once", file=sys.stderr)
    for r in batch_plan.rejected:
        print(f"colonslam batch: {r.error} (the other sequences go on)", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    started = time.perf_counter()
    executor = executor_from_args(args, ray_by_default=True, log=log)
    resources = task_resources(args, executor)
    slots = executor.slots(resources)
    log(f"{len(batch_plan.jobs)} sequences, {config.label()}; {executor.describe()}; each task "
        f"{resources.cpus:g} CPU{'s' if resources.cpus != 1 else ''}"
        f"{f' and {resources.gpus:g} GPU' if resources.gpus else ''}, {slots} at a time "
        f"(started in {time.perf_counter() - started:.1f} s)")
    with LiveDisplay(len(batch_plan.jobs)) as display:
        batch = run_batch(batch_plan.jobs, executor, resources, on_skip=display.skip, on_start=display.start,
                          on_done=display.done, rejected=batch_plan.rejected, out=out)
    counts = ", ".join(f"{batch.count(s)} {s}" for s in ("done", "skipped", "failed") if batch.count(s))
    print(f"{len(batch.results)} sequences: {counts} in {batch.seconds:.1f} s; summary in {out / 'summary.csv'} "
          f"and {out / 'summary.md'}, logs in {out / 'logs'}")
    failed = [r for r in batch.results if r.status == "failed"]
    for r in failed:
        print(f"colonslam batch: {failure_line(r)}", file=sys.stderr)
    return 2 if failed else 0
