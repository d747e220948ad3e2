"""``colonslam live``'s options, and ``--no-explorer``: the mapping side alone, one line per decision.

The explorer's ``colonslam live`` (``colonslam_explorer.command.live_command``) runs this very command as
its mapping process; the options are parsed here once for both.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError
from colonslam.frontend.camera import read_camera
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.source import parse_crop
from colonslam.live.folder import SEQUENCE, input_kind
from colonslam.live.run import LiveOptions, run_live
from colonslam.live.status import DecisionTiming, lag_summary
from colonslam.topo.map import Decision
from colonslam.topo.settings import Settings, resolve_settings


def live_settings(args) -> tuple[Settings, LiveOptions]:
    """The loop's settings (resolved as ``run``'s, by the same function) and the live options, every
    bad value reported now."""
    config = resolve_settings(args.config, args.set, mode=args.mode, no_prior=args.no_prior)
    source_flags = {"fps": args.fps, "stride": args.stride, "max_frames": args.max_frames}
    flags = {f"--{k.replace('_', '-')}": {"source": {k: v}} for k, v in source_flags.items() if v is not None}
    frontend = load_config(FrontendConfig(), args.video_config, args.video_set, table="video", flags=flags)
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ConfigError("--speed", f"must be a positive number of video seconds per second, got {args.speed:g}")
    if args.resume and args.overwrite:
        raise ConfigError(None, "--resume continues a live run and --overwrite starts it over: give one of them")
    kind = input_kind(args.input)
    if kind == SEQUENCE and (args.camera or args.crop):
        raise ConfigError("--camera" if args.camera else "--crop", "applies to videos and frame folders, not to "
                                                                   "a sequence, which is replayed as it is")
    if args.camera:
        read_camera(args.camera)
    return config, LiveOptions(paced=not args.as_fast_as_possible, speed=args.speed, resume=args.resume,
                               overwrite=args.overwrite, camera=Path(args.camera) if args.camera else None,
                               crop=parse_crop(args.crop), frontend=frontend)


def worker_argv(args) -> list[str]:
    """The command line of the mapping process: this very command with ``--no-explorer``."""
    argv = ["--threads", str(args.threads)] if getattr(args, "threads", None) else []
    argv += ["live", str(args.input), "--out", str(args.out)]
    for flag in ("camera", "crop", "fps", "stride", "max_frames", "video_config", "mode", "config", "speed"):
        value = getattr(args, flag)
        if value is not None:
            argv += [f"--{flag.replace('_', '-')}", str(value)]
    for flag in ("video_set", "set"):
        for value in getattr(args, flag):
            argv += [f"--{flag.replace('_', '-')}", value]
    for flag in ("resume", "overwrite", "as_fast_as_possible", "no_prior", "quiet"):
        if getattr(args, flag):
            argv.append(f"--{flag.replace('_', '-')}")
    return [*argv, "--no-explorer"]


def decision_line(d: Decision, t: DecisionTiming) -> str:
    how = {"first": "first submap", "lightglue": f"LightGlue, {d.lg_matches} matches",
           "network": f"network, score_L {d.score_l:.3f}" if d.score_l is not None else "network",
           "none": "new node"}.get(d.trigger, d.trigger)
    return (f"submap {d.submap} -> {'new ' if d.new_node else ''}node {d.node} ({how}; {d.elapsed_ms / 1000:.1f} s) "
            f"at video {t.t_decided:.1f} s, lag {t.lag_s:.1f} s")


def headless_command(args) -> int:
    config, options = live_settings(args)
    say = (lambda line: None) if args.quiet else (lambda line: print(f"colonslam live: {line}", flush=True))
    log = None if args.quiet else (lambda line: print(f"colonslam live: {line}", file=sys.stderr, flush=True))
    try:
        result = run_live(args.input, args.out, config, options, log=log,
                          on_decision=lambda d, t: say(decision_line(d, t)))
    except KeyboardInterrupt:
        print(f"colonslam live: interrupted; {args.out} holds a valid sequence and the map of every decided "
              f"submap: rerun with --resume to continue", file=sys.stderr)
        return 130
    s, tmap = result.status, result.tmap
    lag = lag_summary(s.timings)
    skipped = s.frames.get("skipped", {})
    print(f"colonslam live: {s.decided} submaps -> {len(tmap.nodes)} nodes, {len(tmap.edges)} edges; lag median "
          f"{lag['median_s']:.1f} s, p95 {lag['p95_s']:.1f} s, max {lag['max_s']:.1f} s"
          + (f"; frames skipped: {', '.join(f'{v} {k}' for k, v in skipped.items())}" if skipped else ""))
    print(f"colonslam live: map in {result.folder.map}, sequence in {result.folder.sequence}")
    return 0 if result.finished else 130
