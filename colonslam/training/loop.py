"""Training L (docs/training.md): cross-entropy on (query, positive) and (query, hardest negative) pairs.

Each epoch draws ``queries_per_epoch`` query keyframes; each gets one random positive from its pool
and the hardest negative of its own sequence, re-mined from the current descriptors every
``remine_every`` queries. Unlike the paper, half of the negative loss goes to a uniformly drawn
negative (``random_negative_weight``): trained on hardest negatives alone, the head scored
unrelated places as the same (validation keyframe-pair AUC 0.55 against 0.75 for plain cosine on
five simulated training colons); the paper had far more data. With ``nearby_negative_submaps`` the
hardest negative is replaced by a random one from the submaps close in time: the places the
topological prior keeps in the loop's window. Only the backbone's tail (the last
two stages) and the MLP learn; the trunk's activations were computed once (``data.trunk_features``).
With ``lr_backbone=0`` only the MLP learns and every descriptor is computed once: on a loaded 2-core
CPU a tail step costs seconds and a head step milliseconds, which is what made 20 training colons
affordable there. Training stops when the validation loss has not improved for ``patience``
epochs, or before an epoch that would end past ``max_minutes``, and keeps the best trained epoch.
The steps run on ``device`` (``auto``: CUDA when present); the trained models come back on the CPU,
where calibration and saving run.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from colonslam.config import at_least, within
from colonslam.features.backbones import Backbone, BackboneConfig
from colonslam.features.device import resolve_device
from colonslam.features.network import HIDDEN, PlaceMLP
from colonslam.threads import intra_op
from colonslam.training.calibration import roc_auc
from colonslam.training.data import PairMasks, TrainingSequence, pair_masks
from colonslam.training.mining import (
    hardest_negatives,
    nearby_negatives,
    nearest_per_submap,
    random_negatives,
    random_positives,
    valid_queries,
)


@dataclass
class TrainConfig:
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    queries_per_epoch: int = 10_000
    remine_every: int = 2_500
    batch_size: int = 32  # queries per step (each gives one positive and one negative pair)
    max_epochs: int = 6
    patience: int = 1  # epochs without a better validation loss before stopping
    lr_head: float = 1e-3
    lr_backbone: float = 1e-4
    weight_decay: float = 1e-4
    same_submap_window: int = 3  # same-submap keyframes at most this many apart are positives
    positives_per_submap: int = 3  # of a labelled covisible submap, its k keyframes nearest the query (0: all)
    use_ground_truth: bool = True  # simulated sequences: which wall each keyframe saw (see data.py)
    random_negative_weight: float = 0.5  # share of the negative loss on a random negative (0: hardest only)
    nearby_negative_submaps: int = 0  # > 0: the other negative is a random one at most this many submaps away
    top_k: int = 3  # the loop's top-k mean per submap, used by calibration
    calibration_beta: float = 0.5  # th_sim maximises F_beta of the loop run on the validation sequences
    calibration_prior: bool = True  # ... with the topological prior, as `colonslam run` uses it
    calibration_m: int = 5  # ... and its window radius
    precision_floor: float | None = None  # instead: the most recall whose pooled precision reaches this
    temperature: bool = False  # fit one logit temperature on the validation pairs, folded into the head
    max_minutes: float = 0.0  # wall-clock budget: no epoch starts that would end past it (0: none)
    far_seconds: float = 0.0  # self-supervised: same-exploration keyframes this far apart are negatives (0: off)
    seed: int = 0
    half: bool = True  # store the checkpoint's tensors in float16
    trunk_batch: int = 8
    device: str = "auto"  # where the trunk activations and the training steps run (auto: CUDA when present)

    def __post_init__(self) -> None:
        at_least(self, queries_per_epoch=1, remine_every=1, batch_size=1, max_epochs=1, patience=0, lr_head=0.0,
                 lr_backbone=0.0, weight_decay=0.0, same_submap_window=0, positives_per_submap=0, top_k=1,
                 calibration_beta=0.0, trunk_batch=1, calibration_m=0,
                 far_seconds=0.0, max_minutes=0.0, nearby_negative_submaps=0)
        within(self, random_negative_weight=(0.0, 1.0))
        if self.precision_floor is not None:
            within(self, precision_floor=(0.0, 1.0))


@dataclass
class PairSet:
    """All sequences of one split in one index space, with their positive / negative masks."""

    sequences: list[TrainingSequence]
    features: torch.Tensor
    masks: torch.Tensor | None
    offsets: np.ndarray
    pair_masks: list[PairMasks]
    queries: np.ndarray  # global indices of keyframes with a positive and a negative

    @classmethod
    def build(cls, sequences: list[TrainingSequence], config: TrainConfig,
              masks_of: Callable[[TrainingSequence], PairMasks] | None = None) -> PairSet:
        """``masks_of``: another pair rule than the labels' (self-supervised training)."""
        offsets = np.concatenate([[0], np.cumsum([len(s) for s in sequences])]).astype(np.int64)
        masks_list, queries = [], []
        for s, off in zip(sequences, offsets):
            if masks_of is not None:
                m = masks_of(s)
                masks_list.append(m)
                queries.append(valid_queries(m.positives, m.negatives) + off)
                continue
            overlap = s.keyframe_overlap if config.use_ground_truth else None
            m = pair_masks(s.submap, s.index, s.labels, config.same_submap_window, overlap, s.keyframe_threshold)
            masks_list.append(m)
            queries.append(valid_queries(m.positives, m.negatives) + off)
        features = torch.cat([s.features for s in sequences])
        masks = torch.cat([s.masks for s in sequences]) if sequences[0].masks is not None else None
        return cls(sequences, features, masks, offsets, masks_list,
                   np.concatenate(queries) if queries else np.zeros(0, np.int64))

    def sequence_of(self, index: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.offsets, index, side="right") - 1


def describe(backbone: Backbone, pairs: PairSet, indices: np.ndarray | None = None, batch: int = 256,
             grad: bool = False) -> torch.Tensor:
    """Descriptors from the cached trunk activations (all keyframes, or ``indices``)."""
    idx = np.arange(len(pairs.features)) if indices is None else indices
    out = []
    device = next(backbone.parameters()).device
    with torch.set_grad_enabled(grad):
        for start in range(0, len(idx), batch):
            sel = torch.from_numpy(idx[start:start + batch])
            masks = pairs.masks[sel].float().to(device) if pairs.masks is not None else None
            out.append(backbone.describe_features(pairs.features[sel].float().to(device), masks))
    return torch.cat(out) if out else torch.zeros(0, backbone.dim, device=device)


def per_sequence(pairs: PairSet, queries: np.ndarray, pick: Callable[[int, np.ndarray], np.ndarray]) -> np.ndarray:
    """Global indices from ``pick(k, local_queries) -> local indices``, run on each sequence's queries:
    pairs never cross sequences."""
    out = np.full(len(queries), -1, np.int64)
    seq = pairs.sequence_of(queries)
    for k in np.unique(seq):
        sel = np.flatnonzero(seq == k)
        off = pairs.offsets[k]
        out[sel] = pick(int(k), queries[sel] - off) + off
    return out


def draw_positives(descriptors: np.ndarray, pairs: PairSet, queries: np.ndarray, rng: np.random.Generator,
                   per_submap: int) -> np.ndarray:
    """One random positive (global index) per global query: a near keyframe of its own submap or one
    of the ``per_submap`` nearest keyframes of a covisible submap."""
    def pick(k: int, local: np.ndarray) -> np.ndarray:
        off, end = pairs.offsets[k], pairs.offsets[k + 1]
        m = pairs.pair_masks[k]
        if per_submap > 0:
            cross = nearest_per_submap(descriptors[off:end], m.cross, pairs.sequences[k].submap, local, per_submap)
        else:
            cross = m.cross[local]
        pool = np.zeros_like(m.near)
        pool[local] = m.near[local] | cross
        return random_positives(pool, local, rng)

    return per_sequence(pairs, queries, pick)


def draw_negatives(pairs: PairSet, queries: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniformly drawn negative (global index) per global query, within its own sequence."""
    return per_sequence(pairs, queries, lambda k, local: random_negatives(pairs.pair_masks[k].negatives, local, rng))


def mine_negatives(descriptors: np.ndarray, pairs: PairSet, queries: np.ndarray) -> np.ndarray:
    """The hardest negative (global index) of each global query, within its own sequence."""
    return per_sequence(pairs, queries, lambda k, local: hardest_negatives(
        descriptors[pairs.offsets[k]:pairs.offsets[k + 1]], pairs.pair_masks[k].negatives, local))


def draw_nearby_negatives(pairs: PairSet, queries: np.ndarray, rng: np.random.Generator, window: int) -> np.ndarray:
    """One random negative (global index) per global query from submaps near it in time."""
    return per_sequence(pairs, queries, lambda k, local: nearby_negatives(
        pairs.pair_masks[k].negatives, pairs.sequences[k].submap, local, rng, window))


def pair_loss(backbone: Backbone, head: PlaceMLP, pairs: PairSet, q: np.ndarray, p: np.ndarray, n: np.ndarray,
              grad: bool, n_random: np.ndarray | None = None, random_weight: float = 0.0,
              descriptors: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cross-entropy of (q, p) -> same against (q, n) -> different; also the two P(same).

    With ``n_random``, the negative half of the loss is split between the hardest negative and a
    uniformly drawn one (weight ``random_weight``): a head that only ever sees near-duplicates as
    negatives has never learnt that a very different place is different. ``descriptors``: every
    keyframe's, when the backbone is frozen (computed once instead of per step).
    """
    groups = [q, p, n] if n_random is None else [q, p, n, n_random]
    unique, inverse = np.unique(np.concatenate(groups), return_inverse=True)
    with torch.set_grad_enabled(grad):
        d = (descriptors[torch.from_numpy(unique).to(descriptors.device)] if descriptors is not None
             else describe(backbone, pairs, unique, batch=len(unique) or 1, grad=grad))
        idx = np.split(inverse, len(groups))
        diffs = [d[idx[0]] - d[i] for i in idx[1:]]
        logits = head(torch.cat(diffs))
        k = len(q)
        target = torch.cat([torch.ones(k), torch.zeros(len(logits) - k)]).long().to(logits.device)
        each = F.cross_entropy(logits, target, reduction="none")
        loss = 0.5 * each[:k].mean() + 0.5 * (1 - random_weight) * each[k:2 * k].mean()
        if n_random is not None:
            loss = loss + 0.5 * random_weight * each[2 * k:].mean()
    prob = torch.softmax(logits.detach(), dim=-1)[:, 1]
    return loss, prob[:k], prob[k:2 * k]


@dataclass
class TrainResult:
    backbone: Backbone
    head: PlaceMLP
    pretrained: Backbone  # the backbone before fine-tuning: the untrained cosine baseline
    history: list[dict]
    best_epoch: int
    seconds: float
    temperature: dict | None = None  # the fitted logit temperature and its likelihoods (``temperature.py``)


class Trainer:
    def __init__(self, backbone: Backbone, train: PairSet, val: PairSet, config: TrainConfig,
                 log: Callable[[dict], None] = lambda event: None,
                 on_queries: Callable[[int], None] = lambda n: None, head: PlaceMLP | None = None):
        """``head``: start from this trained head (fine-tuning a checkpoint) instead of a fresh one."""
        self.backbone, self.train_set, self.val_set, self.config = backbone, train, val, config
        self.log, self.on_queries = log, on_queries
        self.device = resolve_device(config.device)
        backbone.to(self.device)
        self.pretrained = copy.deepcopy(backbone).eval()
        torch.manual_seed(config.seed)
        self.head = (head if head is not None else PlaceMLP((backbone.dim, *HIDDEN, 2))).to(self.device)
        self.fine_tuning = head is not None  # then the starting model competes with the trained epochs
        # lr_backbone = 0 trains the head alone: descriptors are fixed, computed once per split
        self.frozen = config.lr_backbone == 0
        if self.frozen:
            for p in backbone.tail_parameters():
                p.requires_grad_(False)
        self.rng = np.random.default_rng(config.seed)
        self._fixed: dict[int, torch.Tensor] = {}
        self.optimizer = torch.optim.AdamW(
            [{"params": backbone.tail_parameters(), "lr": config.lr_backbone},
             {"params": self.head.parameters(), "lr": config.lr_head}], weight_decay=config.weight_decay)
        # fixed validation positives: the validation loss changes only through the model
        self.val_queries = val.queries
        base = describe(self.pretrained, val).cpu().numpy()  # fixed validation positives, mined once
        self.val_pos = draw_positives(base, val, val.queries, np.random.default_rng(config.seed + 1),
                                      config.positives_per_submap)
        self.val_random = draw_negatives(val, val.queries, np.random.default_rng(config.seed + 2))
        self.val_nearby = (draw_nearby_negatives(val, val.queries, np.random.default_rng(config.seed + 3),
                                                 config.nearby_negative_submaps)
                           if config.nearby_negative_submaps else None)

    def other_negatives(self, d: np.ndarray, pairs: PairSet, queries: np.ndarray) -> np.ndarray:
        """The training negative beside the random one: the hardest by descriptor, or a nearby one."""
        window = self.config.nearby_negative_submaps
        if not window:
            return mine_negatives(d, pairs, queries)
        return draw_nearby_negatives(pairs, queries, self.rng, window)

    def validation_negatives(self, d: np.ndarray) -> np.ndarray:
        """The same on the validation split, where nearby negatives are drawn once: its loss then
        changes only through the model."""
        if self.config.nearby_negative_submaps:
            return self.val_nearby
        return mine_negatives(d, self.val_set, self.val_queries)

    def _descriptors(self, pairs: PairSet) -> torch.Tensor:
        if not self.frozen:
            return describe(self.backbone, pairs)
        key = id(pairs)
        if key not in self._fixed:
            self._fixed[key] = describe(self.backbone, pairs)
        return self._fixed[key]

    def validation(self) -> dict:
        self.backbone.eval()
        self.head.eval()
        full = self._descriptors(self.val_set)
        d = full.cpu().numpy()
        neg = self.validation_negatives(d)
        weight = self.config.random_negative_weight
        losses, pos_p, neg_p = [], [], []
        for start in range(0, len(self.val_queries), 256):
            s = slice(start, start + 256)
            loss, pp, pn = pair_loss(self.backbone, self.head, self.val_set, self.val_queries[s], self.val_pos[s],
                                     neg[s], grad=False, n_random=self.val_random[s] if weight > 0 else None,
                                     random_weight=weight, descriptors=full if self.frozen else None)
            losses.append(float(loss) * len(pp))
            pos_p.append(pp.cpu().numpy())
            neg_p.append(pn.cpu().numpy())
        pos_p, neg_p = np.concatenate(pos_p), np.concatenate(neg_p)
        return {"val_loss": sum(losses) / max(len(pos_p), 1), "val_auc_hard": roc_auc(pos_p, neg_p),
                "val_acc_hard": float(0.5 * ((pos_p > 0.5).mean() + (neg_p <= 0.5).mean()))}

    def epoch(self, epoch: int) -> dict:
        cfg = self.config
        queries = self.rng.choice(self.train_set.queries, size=cfg.queries_per_epoch,
                                  replace=len(self.train_set.queries) < cfg.queries_per_epoch)
        losses = []
        start_time = time.perf_counter()
        for block_start in range(0, len(queries), cfg.remine_every):
            block = queries[block_start:block_start + cfg.remine_every]
            self.backbone.eval()
            full = self._descriptors(self.train_set)
            d = full.cpu().numpy()
            pos = draw_positives(d, self.train_set, block, self.rng, cfg.positives_per_submap)
            neg = self.other_negatives(d, self.train_set, block)
            rand = draw_negatives(self.train_set, block, self.rng) if cfg.random_negative_weight > 0 else None
            self.backbone.train()
            self.head.train()
            for s in range(0, len(block), cfg.batch_size):
                sl = slice(s, s + cfg.batch_size)
                loss, _, _ = pair_loss(self.backbone, self.head, self.train_set, block[sl], pos[sl], neg[sl], grad=True,
                                       n_random=None if rand is None else rand[sl],
                                       random_weight=cfg.random_negative_weight,
                                       descriptors=full if self.frozen else None)
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                losses.append(loss.item())
                self.on_queries(len(block[sl]))
            self.log({"event": "block", "epoch": epoch, "queries": int(block_start + len(block)),
                      "train_loss": float(np.mean(losses[-max(1, len(block) // cfg.batch_size):]))})
        return {"train_loss": float(np.mean(losses)), "epoch_seconds": time.perf_counter() - start_time}

    def run(self) -> TrainResult:
        with intra_op():  # large batches: torch's own threads, not the loop's workers
            return self._run()

    def _run(self) -> TrainResult:
        t0 = time.perf_counter()
        history = [{"epoch": 0, **self.validation()}]  # untrained: a reference, kept only when fine-tuning
        self.log({"event": "epoch", **history[0]})
        best = (history[0]["val_loss"] if self.fine_tuning else float("inf"), 0, self._state())
        budget = self.config.max_minutes * 60.0
        for epoch in range(1, self.config.max_epochs + 1):
            if budget and epoch > 1:
                spent = time.perf_counter() - t0
                per_epoch = spent / (epoch - 1)  # includes the validations
                if spent + per_epoch > budget:
                    self.log({"event": "budget", "epoch": epoch, "spent_seconds": spent, "budget_seconds": budget})
                    break
            stats = {"epoch": epoch, **self.epoch(epoch), **self.validation()}
            history.append(stats)
            self.log({"event": "epoch", **stats})
            if stats["val_loss"] < best[0]:
                best = (stats["val_loss"], epoch, self._state())
            elif epoch - best[1] >= self.config.patience:
                break
        self._restore(best[2])
        self.backbone.eval()
        self.head.eval()
        temperature = None
        if self.config.temperature:
            from colonslam.training.temperature import fit_temperature, fold_temperature

            t, temperature = fit_temperature(*validation_margins(self))
            fold_temperature(self.head, t)
            self.log({"event": "temperature", **temperature})
        for model in (self.backbone, self.head, self.pretrained):
            model.cpu()
        return TrainResult(self.backbone, self.head, self.pretrained, history, best[1], time.perf_counter() - t0,
                           temperature)

    def _state(self) -> tuple[dict, dict]:
        return self.backbone.tail_state(), copy.deepcopy(self.head.state_dict())

    def _restore(self, state: tuple[dict, dict]) -> None:
        self.backbone.load_tail_state(state[0])
        self.head.load_state_dict(state[1])


def validation_margins(trainer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Logit margins (same - different), targets and loss weights of the validation pairs the
    trainer scores its epochs on: fixed positives, hardest negatives, random negatives."""
    val, queries = trainer.val_set, trainer.val_queries
    trainer.backbone.eval()
    trainer.head.eval()
    d = describe(trainer.backbone, val)
    hard = trainer.validation_negatives(d.cpu().numpy())
    w = trainer.config.random_negative_weight
    groups = [(trainer.val_pos, 1, 0.5), (hard, 0, 0.5 * (1 - w))]
    if w > 0:
        groups.append((trainer.val_random, 0, 0.5 * w))
    margins, targets, weights = [], [], []
    with torch.no_grad():
        for other, target, weight in groups:
            keep = other >= 0
            logits = trainer.head(d[queries[keep]] - d[other[keep]])
            margins.append((logits[:, 1] - logits[:, 0]).cpu().numpy())
            targets.append(np.full(int(keep.sum()), target))
            weights.append(np.full(int(keep.sum()), weight / max(int(keep.sum()), 1)))
    return np.concatenate(margins), np.concatenate(targets), np.concatenate(weights)
