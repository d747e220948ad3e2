"""th_sim chosen by running the SLAM loop itself on validation sequences, as it will run for users.

A threshold applied to pair scores, or to an emulation of the loop without the topological prior,
is an operating point nobody measured: decisions feed back into later search windows, and the
prior changes which nodes compete. So calibration sweeps th_sim through the real loop
(``evaluation.sweep``: the same ``map_sequence`` as ``colonslam run``), with the mode and prior the
threshold is for, pools the TP/FP/FN of all validation sequences at each threshold, and keeps:

- with a ``precision_floor``: the threshold of highest recall whose pooled precision reaches the
  floor (the paper's operating point is P >= 0.90), falling back to the best F_beta when no
  threshold reaches it;
- otherwise the threshold of highest F_beta (beta 0.5 weighs precision: a false localization
  corrupts the map, a missed one only leaves a duplicate node).

Ties go to the higher threshold (the more cautious map). The result carries its provenance: the
mode, the prior, the sequences, the grid and the whole pooled curve.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam.evaluation.metrics import f_beta, ranking_score
from colonslam.evaluation.sweep import SweepPoint, pooled, sweep_sequence
from colonslam.features.backbones import Backbone
from colonslam.features.network import cosine_similarity
from colonslam.io.model import Keyframe, Sequence
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import SLAMConfig
from colonslam.training.evaluate import mlp_similarity, split_descriptors
from colonslam.training.loop import PairSet, TrainConfig


def calibration_grid() -> list[float]:
    """Steps of 0.025 below 0.5, 0.005 over [0.5, 0.9] and finer still near 1. Cosine and a head
    trained on random negatives put their operating points in 0.8-0.9, where one step of 0.025
    moved a checkpoint's validation precision from 0.24 to 0.42; a saturating softmax puts them
    above 0.99."""
    low = np.round(np.arange(0.05, 0.5, 0.025), 4)
    mid = np.round(np.arange(0.5, 0.9, 0.005), 4)
    high = 1.0 - np.round(np.geomspace(0.1, 0.0005, 24), 6)
    return sorted({float(t) for t in np.concatenate([low, mid, high])})


@dataclass
class PrecomputedScorer:
    """A PlaceScorer whose descriptors were computed already (from cached trunk activations during
    training): the loop asks for keyframes' descriptors by image path."""

    descriptors: dict[str, np.ndarray]
    similarity_fn: object  # (query (Q, D), map (R, D)) -> (Q, R)
    threshold: float = 0.5
    name: str = "precomputed"

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        return np.stack([self.descriptors[str(kf.image_path)] for kf in keyframes]).astype(np.float32)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        return np.asarray(self.similarity_fn(np.atleast_2d(query), np.atleast_2d(reference)), np.float32)


@dataclass
class LoopCalibration:
    threshold: float
    precision: float
    recall: float
    f_beta: float
    provenance: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"threshold": self.threshold, "precision": self.precision, "recall": self.recall,
                "f_beta": self.f_beta, **self.provenance}


def _f_beta(p: float, r: float, beta: float) -> float:
    """F_beta to choose by (the evaluation's f_beta; undefined ranks as 0)."""
    return ranking_score(f_beta(p, r, beta))


def choose_threshold(curve: list[SweepPoint], beta: float = 0.5, precision_floor: float | None = None
                     ) -> tuple[SweepPoint, str]:
    """The operating point of a pooled curve, by the rule in the module docstring."""
    if not curve:
        raise ValueError("an empty precision/recall curve")
    ranked = sorted(curve, key=lambda pt: -pt.threshold)  # max() keeps the first: the highest threshold
    if precision_floor is not None:
        ok = [pt for pt in ranked if not math.isnan(pt.precision) and pt.precision >= precision_floor
              and not math.isnan(pt.recall) and pt.recall > 0]
        if ok:
            return max(ok, key=lambda pt: pt.recall), f"max recall with precision >= {precision_floor}"
    best = max(ranked, key=lambda pt: _f_beta(pt.precision, pt.recall, beta))
    return best, f"max F{beta:g}" + (f" (no threshold reached precision {precision_floor})"
                                     if precision_floor is not None else "")


def calibrate_in_loop(sequences: Seq[Sequence], scorer, base: SLAMConfig, *, thresholds: list[float] | None = None,
                      beta: float = 0.5, precision_floor: float | None = None, matcher=None) -> LoopCalibration:
    """Sweep th_sim through the real loop on labelled ``sequences`` and pick the operating point."""
    thresholds = thresholds or calibration_grid()
    base = dataclasses.replace(base, th_sim=None)
    curves = {f"{i}:{s.name}": sweep_sequence(s, base, scorer, matcher, thresholds) for i, s in enumerate(sequences)}
    curve = pooled(curves)
    point, rule = choose_threshold(curve, beta, precision_floor)
    provenance = {
        "method": "th_sim sweep of the SLAM loop (colonslam.evaluation.sweep), TP/FP/FN pooled over sequences",
        "mode": base.mode, "prior": base.prior, "m": base.m, "rule": rule, "beta": beta,
        "precision_floor": precision_floor, "sequences": [str(s.root) for s in sequences],
        "curve": [[pt.threshold, _nan_none(pt.precision), _nan_none(pt.recall)] for pt in curve],
    }
    return LoopCalibration(point.threshold, point.precision, point.recall,
                           _f_beta(point.precision, point.recall, beta), provenance)


def _nan_none(x: float) -> float | None:
    return None if math.isnan(x) else round(float(x), 4)


def calibrate_modes(head, backbone: Backbone, pretrained: Backbone, pairs: PairSet, paths: list[Path],
                    config: TrainConfig) -> dict[str, LoopCalibration]:
    """Each scoring mode's th_sim from the real loop on the validation sequences."""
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


def recalibrate_checkpoint(checkpoint, val_paths, out, cache_dir=None, precision_floor: float | None = None,
                           prior: bool = True, m: int = 5) -> dict:
    """Re-calibrate a checkpoint's thresholds in the loop on ``val_paths`` (weights unchanged) and
    write it to ``out``; returns {mode: calibration dict}."""
    from colonslam.features.checkpoint import load_checkpoint

    return recalibrate_network(load_checkpoint(checkpoint), val_paths, out, cache_dir, precision_floor, prior, m)


def recalibrate_network(network, val_paths, out, cache_dir=None, precision_floor: float | None = None,
                        prior: bool = True, m: int = 5) -> dict:
    """``recalibrate_checkpoint`` for a loaded (or assembled) network."""
    from dataclasses import replace

    from colonslam.features.backbones import build_backbone
    from colonslam.features.cache import ArrayCache
    from colonslam.features.checkpoint import save_checkpoint
    from colonslam.sim.groundtruth import read_simulation_seed
    from colonslam.training.data import load_training_sequence

    stored = {k: v for k, v in network.info.get("config", {}).items()
              if k in TrainConfig.__dataclass_fields__ and k != "backbone"}
    config = replace(TrainConfig(**stored), calibration_prior=prior, calibration_m=m, precision_floor=precision_floor)
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    pairs = PairSet.build([load_training_sequence(p, network.backbone, cache) for p in val_paths], config)
    result = calibrate_modes(network.head, network.backbone, build_backbone(network.backbone.config), pairs,
                             list(val_paths), config)
    # thresholds of another loop rule ("network@best": the paper's) were calibrated apart: kept
    network.thresholds = {**{k: v for k, v in network.thresholds.items() if "@" in k},
                          **{mode: c.threshold for mode, c in result.items()}}
    info = dict(network.info)
    info["calibration_previous"] = info.get("calibration")
    info["calibration"] = {mode: {"threshold": c.threshold, "in_loop": c.as_dict()} for mode, c in result.items()}
    info["val_sequences"] = [str(p) for p in val_paths]
    # the earlier validation seeds stay: they chose this network's epoch (or an ensemble member's)
    new_seeds = [s for s in map(read_simulation_seed, val_paths) if s is not None]
    info["val_seeds"] = sorted(set(info.get("val_seeds", [])) | set(new_seeds))
    network.info = info
    save_checkpoint(out, network, half=True)
    return info["calibration"]
