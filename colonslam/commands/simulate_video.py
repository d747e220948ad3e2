"""``colonslam simulate-video``: a continuous simulated colonoscopy video with tracking ground truth."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.paths import check_new_output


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
