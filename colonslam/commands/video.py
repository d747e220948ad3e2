"""``colonslam video``: a colonoscopy video (or a folder of frames) -> a sequence of submaps."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import SequenceError
from colonslam.frontend.camera import read_camera
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.report import format_report
from colonslam.frontend.source import check_input_files, parse_crop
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
    check_input_files(args.input)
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
