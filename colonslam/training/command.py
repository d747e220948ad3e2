"""``colonslam train``: labelled sequences -> a calibrated localization-network checkpoint.

Steps: cache the frozen trunk's activations of every keyframe (the only slow part, done once:
``--cache-dir`` keeps them across runs), train with hard-negative mining and early stopping,
calibrate each scoring mode's threshold on the validation sequences, write the checkpoint and a
JSON-lines log of the losses beside it (``<out>.log.jsonl``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from colonslam.config import load_config
from colonslam.features.backbones import Backbone, build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.network import cosine_similarity
from colonslam.io.atomic import atomic_write_text
from colonslam.io.paths import check_output_file, check_output_folder
from colonslam.sim.groundtruth import read_simulation_seed
from colonslam.training.checkpoint import PlaceNetwork, save_checkpoint
from colonslam.training.data import TrainingSequence, find_sequences, load_training_sequence
from colonslam.training.evaluate import calibrate, metrics, score_split
from colonslam.training.loop import PairSet, TrainConfig, Trainer, describe
from colonslam.training.threshold import LoopCalibration, PrecomputedScorer, calibrate_in_loop

Log = Callable[[dict], None]


def load_split(paths, backbone: Backbone, cache: ArrayCache, batch: int, progress=None) -> list[TrainingSequence]:
    return [load_training_sequence(p, backbone, cache, batch, progress) for p in paths]


def split_descriptors(backbone: Backbone, pairs: PairSet) -> list[np.ndarray]:
    d = describe(backbone, pairs).numpy()
    return [d[a:b] for a, b in zip(pairs.offsets[:-1], pairs.offsets[1:])]


def mlp_similarity(head) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    def sim(q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return head.same_probability(torch.from_numpy(q), torch.from_numpy(r)).numpy()
    return sim


def evaluate_modes(network_head, backbone: Backbone, pretrained: Backbone, pairs: PairSet, config: TrainConfig,
                   seed: int) -> dict[str, object]:
    """SplitScores of the three scoring modes on one split (same pairs for all)."""
    tuned = split_descriptors(backbone, pairs)
    base = split_descriptors(pretrained, pairs)
    seqs, w, k = pairs.sequences, config.same_submap_window, config.top_k
    return {"network": score_split(seqs, tuned, mlp_similarity(network_head), w, seed, k),
            "retrieval": score_split(seqs, tuned, cosine_similarity, w, seed, k),
            "retrieval-pretrained": score_split(seqs, base, cosine_similarity, w, seed, k)}


def calibrate_modes(head, backbone: Backbone, pretrained: Backbone, pairs: PairSet, paths: list[Path],
                    config: TrainConfig) -> dict[str, LoopCalibration]:
    """Each scoring mode's th_sim from the real loop on the validation sequences (``threshold.py``)."""
    from colonslam.io.sequence import read_sequence
    from colonslam.topo.config import SLAMConfig

    sequences = [read_sequence(p) for p in paths]
    modes = {"network": (backbone, mlp_similarity(head), "network"),
             "retrieval": (backbone, cosine_similarity, "retrieval"),
             "retrieval-pretrained": (pretrained, cosine_similarity, "retrieval")}
    out = {}
    for mode, (net, similarity, loop_mode) in modes.items():
        per_sequence = split_descriptors(net, pairs)
        table = {str(kf.image_path): d for seq, ds in zip(pairs.sequences, per_sequence)
                 for kf, d in zip(seq.keyframes, ds)}
        base = SLAMConfig(mode=loop_mode, prior=config.calibration_prior, m=config.calibration_m)
        out[mode] = calibrate_in_loop(sequences, PrecomputedScorer(table, similarity), base,
                                      beta=config.calibration_beta, precision_floor=config.precision_floor)
    return out


def train_network(train_paths: list[Path], val_paths: list[Path], config: TrainConfig,
                  cache_dir: str | Path | None = None, log: Log = lambda e: None, progress=None) -> PlaceNetwork:
    """The whole of ``colonslam train`` without the CLI: returns the calibrated network."""
    torch.manual_seed(config.seed)
    backbone = build_backbone(config.backbone)
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    total = None
    if progress is not None:
        from colonslam.io.sequence import read_sequence

        total = sum(read_sequence(p).num_keyframes for p in train_paths + val_paths)
        task = progress.add_task("trunk activations", total=total)
        step = lambda n: progress.advance(task, n)  # noqa: E731
    else:
        step = None
    t0 = time.perf_counter()
    train = PairSet.build(load_split(train_paths, backbone, cache, config.trunk_batch, step), config)
    val = PairSet.build(load_split(val_paths, backbone, cache, config.trunk_batch, step), config)
    log({"event": "data", "train_sequences": len(train_paths), "train_keyframes": int(len(train.features)),
         "train_queries": int(len(train.queries)), "val_sequences": len(val_paths),
         "val_keyframes": int(len(val.features)), "seconds": time.perf_counter() - t0})
    if len(train.queries) == 0 or len(val.queries) == 0:
        from colonslam.errors import SequenceError

        where = train_paths[0] if len(train.queries) == 0 else val_paths[0]
        raise SequenceError(where, "no keyframe has both a positive and a negative (labels.txt names no "
                                   "revisited place, or the sequence has a single submap)")

    if progress is not None:
        task = progress.add_task("training (queries)", total=config.queries_per_epoch * config.max_epochs)
        on_queries = lambda n: progress.advance(task, n)  # noqa: E731
    else:
        on_queries = lambda n: None  # noqa: E731
    result = Trainer(backbone, train, val, config, log, on_queries).run()

    scores = evaluate_modes(result.head, result.backbone, result.pretrained, val, config, config.seed)
    calibration = {mode: calibrate(s, config.calibration_beta) for mode, s in scores.items()}
    in_loop = calibrate_modes(result.head, result.backbone, result.pretrained, val, val_paths, config)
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
    return PlaceNetwork(result.backbone, result.head, {m: c["threshold"] for m, c in calibration.items()}, info)


def train_command(args) -> int:
    from rich.console import Console

    from colonslam.progress import progress_bar

    config = load_config(TrainConfig(), getattr(args, "config", None), getattr(args, "set", []) or [], table="train")
    unlabelled = getattr(args, "self_supervised", None)
    if bool(unlabelled) == bool(args.sequences):
        from colonslam.errors import ConfigError

        raise ConfigError("--sequences", "give either --sequences (labelled) or --self-supervised (unlabelled)")
    train_paths = find_sequences(unlabelled or args.sequences)
    val_paths = find_sequences(args.val)
    overlap = {p.resolve() for p in train_paths} & {p.resolve() for p in val_paths}
    if overlap:
        from colonslam.errors import ConfigError

        raise ConfigError(sorted(overlap)[0], "a sequence is in both --sequences and --val")
    out = Path(args.out)
    check_output_file(out)
    if getattr(args, "cache_dir", None):
        check_output_folder(args.cache_dir)
    log_path = out.with_name(out.name + ".log.jsonl")
    console = Console(stderr=True)
    events: list[str] = []

    def log(event: dict) -> None:
        events.append(json.dumps(event, default=float))
        atomic_write_text(log_path, "\n".join(events) + "\n")
        if event["event"] == "epoch":
            console.print(f"epoch {event['epoch']}: val loss {event['val_loss']:.4f}, hard-pair AUC "
                          f"{event['val_auc_hard']:.3f}" + (f", train loss {event['train_loss']:.4f} "
                                                            f"({event['epoch_seconds']:.0f} s)"
                                                            if "train_loss" in event else ""))
        elif event["event"] == "data":
            console.print(f"{event['train_keyframes']} training keyframes in {event['train_sequences']} sequences, "
                          f"{event['val_keyframes']} validation keyframes ({event['seconds']:.0f} s)")

    from colonslam.batch.executor import executor_from_args
    from colonslam.batch.loops import prefilled_trunk_cache

    executor = executor_from_args(args, ray_by_default=False, log=console.print)
    with progress_bar(console=console) as progress, prefilled_trunk_cache(
            train_paths + val_paths, config, getattr(args, "cache_dir", None), executor, out.parent,
            console.print) as cache_dir:
        if unlabelled:
            from colonslam.training.adapt import train_self_supervised

            network = train_self_supervised(train_paths, val_paths, config, getattr(args, "init", None), cache_dir,
                                            log, progress)
        else:
            network = train_network(train_paths, val_paths, config, cache_dir, log, progress)
    save_checkpoint(out, network, half=config.half)
    for mode, m in network.info.get("validation", {}).items():
        loop = m["in_loop"]
        console.print(f"{mode:>21}: th_sim {m['threshold']:.3f} ({loop['rule']}, loop with prior={loop['prior']}: "
                      f"P {loop['precision']:.2f} R {loop['recall']:.2f})  validation keyframe AUC "
                      f"{m['keyframe_auc']:.3f}  submap AUC {m['submap_auc']:.3f}")
    if "validation" not in network.info:
        console.print("th_sim " + ", ".join(f"{m} {t:.3f}" for m, t in network.thresholds.items())
                      + (" (calibrated in the loop on the validation sequences)"
                         if "kept_from" not in network.info["calibration"] else " (kept from the starting checkpoint)"))
    console.print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) and {log_path}")
    return 0
