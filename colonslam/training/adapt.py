"""``colonslam train --self-supervised SEQUENCES...``: fine-tune a checkpoint on unlabelled sequences.

Pairs come from the SLAM structure alone (``selfsup``): keyframes of one submap are positives,
keyframes of different explorations (and optionally far apart in time) are negatives. Training
then runs exactly like supervised training (hardest + random negatives, early stopping on the
validation sequences' structural pairs). Thresholds: when every validation sequence is labelled
(e.g. simulated colons), th_sim is re-calibrated in the loop on them; otherwise the starting
checkpoint's thresholds are kept, and the checkpoint says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import torch

from colonslam.errors import SequenceError
from colonslam.features.backbones import build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, PlaceNetwork, load_checkpoint
from colonslam.features.device import describe_device, resolve_device
from colonslam.io.sequence import read_sequence
from colonslam.training.data import from_sequence
from colonslam.training.loop import PairSet, TrainConfig, Trainer
from colonslam.training.selfsup import merge, structural_masks
from colonslam.training.threshold import calibrate_modes

Log = Callable[[dict], None]


def structural_pairs(paths: list[Path], network: PlaceNetwork, cache: ArrayCache, config: TrainConfig,
                     step=None) -> PairSet:
    sequences = [from_sequence(read_sequence(p), network.backbone, cache, config.trunk_batch, step) for p in paths]
    merged, structure = merge(sequences)
    pairs = PairSet.build([merged], config,
                          masks_of=lambda _: structural_masks(structure, config.same_submap_window, config.far_seconds))
    if len(pairs.queries) == 0:
        raise SequenceError(paths[0], "no keyframe has both a positive and a negative: self-supervised pairs need "
                                      "two or more explorations (sequence folders), or far_seconds > 0 with "
                                      "keyframe times")
    return pairs


def train_self_supervised(paths: list[Path], val_paths: list[Path], config: TrainConfig,
                          init: str | Path | None = None, cache_dir: str | Path | None = None,
                          log: Log = lambda e: None, progress=None) -> PlaceNetwork:
    torch.manual_seed(config.seed)
    init = Path(init) if init is not None else DEFAULT_CHECKPOINT
    network = load_checkpoint(init)
    device = resolve_device(config.device)
    network.backbone.to(device)  # the trunk's pass runs there too
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    step = None
    if progress is not None:
        total = sum(read_sequence(p).num_keyframes for p in paths + val_paths)
        task = progress.add_task("trunk activations", total=total)
        step = lambda n: progress.advance(task, n)
    t0 = time.perf_counter()
    train = structural_pairs(paths, network, cache, config, step)
    val = structural_pairs(val_paths, network, cache, config, step)
    log({"event": "data", "train_sequences": len(paths), "train_keyframes": len(train.features),
         "train_queries": len(train.queries), "val_sequences": len(val_paths),
         "val_keyframes": len(val.features), "seconds": time.perf_counter() - t0, "self_supervised": True,
         "device": describe_device(device)})
    on_queries = lambda n: None
    if progress is not None:
        task = progress.add_task("training (queries)", total=config.queries_per_epoch * config.max_epochs)
        on_queries = lambda n: progress.advance(task, n)
    labelled = all(read_sequence(p).labels is not None for p in val_paths)
    # a new temperature rescales the scores: only when the thresholds are re-calibrated too
    trainer_config = replace(config, temperature=config.temperature and labelled)
    result = Trainer(network.backbone, train, val, trainer_config, log, on_queries, head=network.head).run()
    thresholds, calibration = dict(network.thresholds), {"kept_from": str(init)}
    if labelled:
        from colonslam.training.data import load_training_sequence

        supervised_val = PairSet.build([load_training_sequence(p, result.backbone, cache) for p in val_paths], config)
        in_loop = calibrate_modes(result.head, result.backbone, build_backbone(result.backbone.config),
                                  supervised_val, val_paths, config)
        thresholds = {mode: c.threshold for mode, c in in_loop.items()}
        calibration = {mode: {"threshold": c.threshold, "in_loop": c.as_dict()} for mode, c in in_loop.items()}
    log({"event": "calibration", **thresholds})
    info = {
        "config": asdict(config), "self_supervised": True, "initial_checkpoint": str(init),
        "initial_info": {k: network.info.get(k) for k in ("train_seeds", "val_seeds", "train_sequences")},
        "train_sequences": [str(p) for p in paths], "val_sequences": [str(p) for p in val_paths],
        "history": result.history, "best_epoch": result.best_epoch, "train_seconds": result.seconds,
        "temperature": result.temperature, "calibration": calibration,
        "data": {"train_keyframes": len(train.features), "val_keyframes": len(val.features)},
    }
    return PlaceNetwork(result.backbone, result.head, thresholds, info)
