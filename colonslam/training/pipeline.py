"""Training L end to end: labelled sequences -> a calibrated localization network.

Steps: cache the frozen trunk's activations of every keyframe (the only slow part, done once: a
``cache_dir`` keeps them across runs), train with hard-negative mining and early stopping,
score each scoring mode on the validation pairs and calibrate its threshold there. ``colonslam
train`` is this function plus saving the checkpoint; the held-out report reuses its scoring.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import torch

from colonslam.errors import ConfigError, SequenceError
from colonslam.features.backbones import Backbone, build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import PlaceNetwork, load_checkpoint, save_checkpoint
from colonslam.features.device import describe_device, resolve_device
from colonslam.io.atomic import atomic_write_text
from colonslam.io.sequence import read_sequence
from colonslam.sim.groundtruth import read_simulation_seed
from colonslam.training.data import TrainingSequence, load_training_sequence
from colonslam.training.evaluate import calibrate, evaluate_modes, metrics
from colonslam.training.loop import PairSet, TrainConfig, Trainer
from colonslam.training.threshold import calibrate_modes

Log = Callable[[dict], None]


class TrainingLog:
    """Training events as JSON lines, rewritten atomically after each event (readable mid-run)."""

    def __init__(self, path: str | Path, echo: Log | None = None):
        self.path = Path(path)
        self.echo = echo
        self.events: list[str] = []

    def __call__(self, event: dict) -> None:
        self.events.append(json.dumps(event, default=float))
        atomic_write_text(self.path, "\n".join(self.events) + "\n")
        if self.echo is not None:
            self.echo(event)


def load_split(paths, backbone: Backbone, cache: ArrayCache, batch: int, progress=None) -> list[TrainingSequence]:
    return [load_training_sequence(p, backbone, cache, batch, progress) for p in paths]


def check_splits(train_paths: list[Path], val_paths: list[Path]) -> None:
    overlap = {p.resolve() for p in train_paths} & {p.resolve() for p in val_paths}
    if overlap:
        raise ConfigError(sorted(overlap)[0], "a sequence is in both --sequences and --val")


def train_network(train_paths: list[Path], val_paths: list[Path], config: TrainConfig,
                  cache_dir: str | Path | None = None, log: Log = lambda e: None, progress=None,
                  init: str | Path | None = None) -> PlaceNetwork:
    """The whole of ``colonslam train`` but saving: returns the calibrated network.

    ``progress`` is an optional rich Progress (``colonslam.progress.progress_bar``); ``log``
    receives one dict per event ("data", "epoch", "calibration"). ``init``: start from that
    checkpoint's backbone (its fine-tuned tail) with a fresh head; its seeds join the provenance.
    """
    check_splits(train_paths, val_paths)
    torch.manual_seed(config.seed)
    start = load_checkpoint(init) if init is not None else None
    backbone = start.backbone if start is not None else build_backbone(config.backbone)
    device = resolve_device(config.device)
    backbone.to(device)  # the frozen trunk's pass, the slow part, runs there too
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    step = on_queries = None
    if progress is not None:
        total = sum(read_sequence(p).num_keyframes for p in train_paths + val_paths)
        trunk_task = progress.add_task("trunk activations", total=total)
        step = lambda n: progress.advance(trunk_task, n)  # noqa: E731
    t0 = time.perf_counter()
    train = PairSet.build(load_split(train_paths, backbone, cache, config.trunk_batch, step), config)
    val = PairSet.build(load_split(val_paths, backbone, cache, config.trunk_batch, step), config)
    log({"event": "data", "train_sequences": len(train_paths), "train_keyframes": int(len(train.features)),
         "train_queries": int(len(train.queries)), "val_sequences": len(val_paths),
         "val_keyframes": int(len(val.features)), "seconds": time.perf_counter() - t0,
         "device": describe_device(device)})
    if len(train.queries) == 0 or len(val.queries) == 0:
        where = train_paths[0] if len(train.queries) == 0 else val_paths[0]
        raise SequenceError(where, "no keyframe has both a positive and a negative (labels.txt names no "
                                   "revisited place, or the sequence has a single submap)")
    if progress is not None:
        query_task = progress.add_task("training (queries)", total=config.queries_per_epoch * config.max_epochs)
        on_queries = lambda n: progress.advance(query_task, n)  # noqa: E731
    result = Trainer(backbone, train, val, config, log, on_queries or (lambda n: None)).run()
    pretrained = build_backbone(backbone.config)  # the untouched ImageNet backbone: the untrained baseline

    scores = evaluate_modes(result.head, result.backbone, pretrained, val, config, config.seed)
    calibration = {mode: calibrate(s, config.calibration_beta) for mode, s in scores.items()}
    in_loop = calibrate_modes(result.head, result.backbone, pretrained, val, val_paths, config)
    for mode, c in in_loop.items():
        calibration[mode] |= {"emulated_threshold": calibration[mode]["threshold"], "threshold": c.threshold,
                              "in_loop": c.as_dict()}
    validation = {mode: metrics(s, calibration[mode]["threshold"], calibration[mode]["pair_threshold"],
                                config.calibration_beta) | {"in_loop": in_loop[mode].as_dict()}
                  for mode, s in scores.items()}
    log({"event": "calibration", **{m: c["threshold"] for m, c in calibration.items()}})
    info = {
        "config": asdict(config),
        "train_sequences": [str(p) for p in train_paths],
        "val_sequences": [str(p) for p in val_paths],
        "train_seeds": [s for s in map(read_simulation_seed, train_paths) if s is not None],
        "val_seeds": [s for s in map(read_simulation_seed, val_paths) if s is not None],
        "history": result.history,
        "best_epoch": result.best_epoch,
        "train_seconds": result.seconds,
        "temperature": result.temperature,
        "calibration": calibration,
        "validation": validation,
        "data": {"train_keyframes": int(len(train.features)), "val_keyframes": int(len(val.features))},
    }
    if start is not None:  # the backbone carries what trained it: those colons are not held out either
        info["initial_checkpoint"] = str(init)
        info["initial_info"] = {k: start.info.get(k) for k in ("train_seeds", "val_seeds", "train_sequences")}
        for key in ("train_seeds", "val_seeds"):
            info[key] = sorted(set(info[key]) | set(start.info.get(key, [])))
    return PlaceNetwork(result.backbone, result.head, {m: c["threshold"] for m, c in calibration.items()}, info)


def train_checkpoint(out: str | Path, train_paths: list[Path], val_paths: list[Path], config: TrainConfig,
                     cache_dir: str | Path | None = None, log: Log = lambda e: None, progress=None,
                     executor=None, note: Callable[[str], None] | None = None, self_supervised: bool = False,
                     init: str | Path | None = None) -> PlaceNetwork:
    """``colonslam train``: ``train_network`` (or, ``self_supervised``, ``adapt.train_self_supervised``
    from the checkpoint ``init`` on unlabelled ``train_paths``), then the checkpoint written to ``out``.

    With a parallel ``executor`` (``colonslam.executor``) the trunk activations are computed first,
    one task per sequence, into ``cache_dir`` (or a scratch folder beside ``out``).
    """
    from colonslam.executor import SequentialExecutor
    from colonslam.training.trunk import prefilled_trunk_cache

    check_splits(train_paths, val_paths)
    out = Path(out)
    with prefilled_trunk_cache(train_paths + val_paths, config, cache_dir, executor or SequentialExecutor(),
                               out.parent, note) as filled:
        if self_supervised:
            from colonslam.training.adapt import train_self_supervised

            network = train_self_supervised(train_paths, val_paths, config, init, filled, log, progress)
        else:
            network = train_network(train_paths, val_paths, config, filled, log, progress, init)
    save_checkpoint(out, network, half=config.half)
    return network
