"""``colonslam train``: labelled (or, ``--self-supervised``, unlabelled) sequences -> a calibrated
localization-network checkpoint.

The work is ``colonslam.training.pipeline.train_checkpoint``; this module reads the options and
prints progress. The losses go to a JSON-lines log beside the checkpoint (``<out>.log.jsonl``).
"""

from __future__ import annotations

import os
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, OutputError
from colonslam.features.checkpoint import is_checkpoint
from colonslam.features.device import resolve_device
from colonslam.io.paths import check_output_file, check_output_folder
from colonslam.training.data import find_sequences
from colonslam.training.loop import TrainConfig
from colonslam.training.pipeline import TrainingLog, check_splits, train_checkpoint


def describe_event(event: dict) -> str | None:
    if event["event"] == "epoch":
        line = f"epoch {event['epoch']}: val loss {event['val_loss']:.4f}, hard-pair AUC {event['val_auc_hard']:.3f}"
        if "train_loss" in event:
            line += f", train loss {event['train_loss']:.4f} ({event['epoch_seconds']:.0f} s)"
        return line
    if event["event"] == "data":
        return (f"{event['train_keyframes']} training keyframes in {event['train_sequences']} sequences, "
                f"{event['val_keyframes']} validation keyframes ({event['seconds']:.0f} s)"
                + (f"; training on {event['device']}" if "device" in event else ""))
    return None


def describe_thresholds(network) -> list[str]:
    lines = []
    for mode, m in network.info.get("validation", {}).items():
        loop = m["in_loop"]
        lines.append(f"{mode:>21}: th_sim {m['threshold']:.3f} ({loop['rule']}, loop with prior={loop['prior']}: "
                     f"P {loop['precision']:.2f} R {loop['recall']:.2f})  validation keyframe AUC "
                     f"{m['keyframe_auc']:.3f}  submap AUC {m['submap_auc']:.3f}")
    if "validation" not in network.info:
        kept = "kept_from" in network.info["calibration"]
        lines.append("th_sim " + ", ".join(f"{m} {t:.3f}" for m, t in network.thresholds.items())
                     + (" (kept from the starting checkpoint)" if kept else
                        " (calibrated in the loop on the validation sequences)"))
    return lines


def check_checkpoint_output(out: Path, overwrite: bool = False) -> None:
    """``--out`` replaces an earlier checkpoint, but another file (notes, a dataset) only with ``overwrite``:
    the training would run for hours and then destroy it."""
    check_output_file(out)
    if os.path.lexists(out) and not overwrite and not is_checkpoint(out):
        raise OutputError(out, "exists and is not a ColonSLAM checkpoint; refusing to replace it "
                               "(pass --overwrite to replace it anyway)")


def train_command(args) -> int:
    from rich.console import Console

    from colonslam.commands.common import executor_from_args
    from colonslam.progress import progress_bar

    config = load_config(TrainConfig(), getattr(args, "config", None), getattr(args, "set", []) or [], table="train")
    resolve_device(config.device)  # a device that is not there fails now, not after the trunk pass
    unlabelled = getattr(args, "self_supervised", None)
    if bool(unlabelled) == bool(args.sequences):
        raise ConfigError("--sequences", "give either --sequences (labelled) or --self-supervised (unlabelled)")
    train_paths = find_sequences(unlabelled or args.sequences)
    val_paths = find_sequences(args.val)
    check_splits(train_paths, val_paths)
    out = Path(args.out)
    check_checkpoint_output(out, getattr(args, "overwrite", False))
    if getattr(args, "cache_dir", None):
        check_output_folder(args.cache_dir)
    console = Console(stderr=True)

    def echo(event: dict) -> None:
        line = describe_event(event)
        if line is not None:
            console.print(line)

    log = TrainingLog(out.with_name(out.name + ".log.jsonl"), echo)
    executor = executor_from_args(args, ray_by_default=False, log=console.print)
    with progress_bar(console=console) as progress:
        network = train_checkpoint(out, train_paths, val_paths, config, getattr(args, "cache_dir", None), log,
                                   progress, executor, console.print, self_supervised=bool(unlabelled),
                                   init=getattr(args, "init", None))
    for line in describe_thresholds(network):
        console.print(line)
    console.print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) and {log.path}")
    return 0
