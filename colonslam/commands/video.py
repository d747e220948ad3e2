"""``colonslam video`` (a video to a sequence) and ``colonslam simulate-video`` (a video with ground truth)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, SequenceError
from colonslam.frontend.camera import read_camera
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.report import format_report
from colonslam.frontend.source import parse_crop
from colonslam.frontend.workdir import work_dir_for
from colonslam.io.layout import is_sequence_folder
from colonslam.io.paths import check_new_output
from colonslam.progress import progress_bar


def frontend_config(args) -> FrontendConfig:
    """Defaults (or ``--quality``) < ``--config`` TOML ([video] table) < ``--set`` < flags."""
    base = FrontendConfig.quality() if getattr(args, "quality", False) else FrontendConfig()
    flags = {"--stride": {"source": {"stride": args.stride}} if args.stride is not None else {},
             "--fps": {"source": {"fps": args.fps}} if args.fps is not None else {},
             "--max-frames": {"source": {"max_frames": args.max_frames}} if args.max_frames is not None else {}}
    return load_config(base, args.config, args.set, table="video", flags=flags)


def video_command(args) -> int:
    from colonslam.frontend.pipeline import run_frontend

    config = frontend_config(args)
    crop = parse_crop(args.crop)
    out = Path(args.out)
    if not Path(args.input).exists():
        raise SequenceError(args.input, "input does not exist")
    if args.camera:
        read_camera(args.camera)  # a bad camera file is reported before the progress bar starts
    # before any work: not the input, not an unrelated folder, writable (a resumed run's work folder sits beside it)
    check_new_output(out, overwrite=args.overwrite, inputs=[args.input, args.camera], is_ours=is_sequence_folder,
                     what="sequence")
    start = time.perf_counter()
    log = (lambda msg: None) if args.quiet else (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True))
    try:
        with progress_bar(disable=args.quiet) as progress:
            task = progress.add_task(f"video {Path(args.input).name}", total=None, status="")

            def show(done: int, total: int, facts: dict) -> None:
                rate = done / max(time.perf_counter() - start, 1e-9)
                progress.update(task, completed=done, total=max(total, done),
                                status=f"{rate:.1f} fps, {facts['submaps']} submaps")

            result = run_frontend(args.input, out, config, camera=args.camera, crop=crop, overwrite=args.overwrite,
                                  restart=args.restart, progress=show, log=progress.console.log if not args.quiet
                                  else log)
    except KeyboardInterrupt:
        print(f"colonslam video: interrupted; {out} was not written. Finished submaps are kept in "
              f"{work_dir_for(out)}: rerun the same command to resume (or pass --restart)", file=sys.stderr)
        return 130
    print(format_report(result.report, out, result.resumed))
    return 0


def simulate_video_command(args) -> int:
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import check_seed, with_submaps
    from colonslam.sim.video import VIDEO_TRUTH, VideoConfig, simulate_video

    check_seed(args.seed)
    if not (math.isfinite(args.fps) and args.fps > 0):  # before the output check: the fault is --fps, not --out
        raise ConfigError("--fps", f"must be a positive frame rate, got {args.fps:g}")
    check_new_output(args.out, overwrite=args.overwrite, what="simulated video",
                     is_ours=lambda p: (p / "ground_truth" / VIDEO_TRUTH).is_file())
    config = load_config(profile_config(args.profile), args.config, args.set, table="sim")
    if args.submaps is not None:
        if args.submaps < 1:
            raise SequenceError("--submaps", f"must be at least 1, got {args.submaps}")
        config = with_submaps(config, args.submaps)
    else:
        config = with_submaps(config, config.sequences[0])
    video = VideoConfig(fps=args.fps, format=args.format)
    log = None if args.quiet else (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True))
    result = simulate_video(args.out, config, args.seed, video, overwrite=args.overwrite, log=log)
    print(f"{result.root}: {result.num_frames} frames ({result.seconds:.1f} s at {args.fps:g} fps), "
          f"{result.losses} tracking losses, {result.boundaries} submap boundaries; camera in "
          f"{Path(result.root) / 'camera.json'}")
    return 0
