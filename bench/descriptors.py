"""Benchmark of the localization network L on this machine (CPU).

Prints:
1. descriptor extraction, images/s (preprocessing + backbone), per backbone and thread count:
   EfficientNet-Lite0, -Lite1 and -Lite2 at their native sizes (ImageNet weights; time against
   Lite0's), each one's cached-trunk tail alone (what training runs), and
   EndoFM's ViT-B/16 (random weights: the same compute as the real checkpoint, which cannot be
   downloaded here);
2. MLP pair scores/s: the scorer's batched call (first layer factorised) against scoring each
   (query, map) difference as its own MLP input, for one 15-keyframe submap against growing maps;
3. training time per epoch (10k queries, re-mining every 2500): measured on a slice of an epoch
   over synthetic cached activations of 6000 keyframes and extrapolated; the shipped model's real
   epoch times are in assets/README.md.

    .venv/bin/python bench/descriptors.py [--quick]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.features.backbones import EFFICIENTNETS, Backbone, BackboneConfig, build_backbone  # noqa: E402
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint  # noqa: E402
from colonslam.features.descriptors import DescriptorExtractor  # noqa: E402
from colonslam.features.endofm import TimeSformer, ViTConfig  # noqa: E402
from colonslam.features.network import PlaceMLP, head_dims  # noqa: E402
from colonslam.io.model import CovisibilityLabels  # noqa: E402
from colonslam.training.data import TrainingSequence  # noqa: E402
from colonslam.training.loop import PairSet, TrainConfig, Trainer  # noqa: E402


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def scope_images(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    images = []
    for _ in range(n):
        img = (rng.random((256, 320, 3)) * 60 + 120).astype(np.uint8)
        img[:40, :40] = img[-40:, -40:] = 10  # a dark border the mask removes
        images.append(img)
    return images


def bench_extraction(threads: int, quick: bool) -> None:
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    images = scope_images(8 if quick else 16, rng)
    baseline = None
    for name in EFFICIENTNETS:
        backbone = build_backbone(BackboneConfig(name=name))  # at its native size
        size = backbone.config.input_size
        extractor = DescriptorExtractor(backbone, "bench", batch_size=8)
        extractor.describe_images(images[:2])
        t = best_of(lambda: extractor.describe_images(images), 2)
        t_pre = best_of(lambda: [extractor.prepare(im) for im in images], 2)
        x = torch.from_numpy(np.stack([extractor.prepare(im)[0] for im in images]))
        with torch.no_grad():
            feats = backbone.trunk(x)
            t_tail = best_of(lambda: backbone.describe_features(feats), 3)
        baseline = baseline or t
        print(f"  {name} at {size} px, {threads} thread(s): {len(images) / t:6.1f} images/s end to end "
              f"(x{t / baseline:.2f} Lite0's time; preprocessing {len(images) / t_pre:6.0f} images/s); "
              f"cached-trunk tail {len(images) / t_tail:6.0f} images/s")
    vit = Backbone(BackboneConfig(name="endofm"), TimeSformer(ViTConfig()).eval(), "random")
    vit_extractor = DescriptorExtractor(vit, "bench", batch_size=4)
    few = images[:4]
    vit_extractor.describe_images(few[:1])
    t = best_of(lambda: vit_extractor.describe_images(few), 2)
    print(f"  endofm ViT-B/16,     {threads} thread(s): {len(few) / t:6.1f} images/s end to end")


def pair_heads() -> dict[str, PlaceMLP]:
    """One plain head, and the shipped head run dense and block by block (as NetworkScorer runs it)."""
    dense = load_checkpoint(DEFAULT_CHECKPOINT).head.float().eval()
    grouped = copy.deepcopy(dense)
    dense.run_blocks = False
    blocks = grouped.freeze_blocks()
    return {"one head": PlaceMLP().eval(), f"shipped {head_dims(dense)}, dense": dense,
            f"shipped, {blocks} blocks (as run)": grouped}


def bench_pairs(threads: int, heads: dict[str, PlaceMLP]) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(15, 1280), dim=1)
    for r_count in (150, 1500):
        r = torch.nn.functional.normalize(torch.randn(r_count, 1280), dim=1)
        pairs = 15 * r_count
        seconds = {}
        for name, head in heads.items():
            seconds[name] = best_of(lambda: head.same_probability(q, r), 3)

            def naive():
                with torch.no_grad():
                    g = (q[:, None, :] - r[None, :, :]).reshape(-1, 1280)
                    return torch.softmax(head(g), -1)[:, 1].reshape(15, r_count)

            t_naive = best_of(naive, 3)
            print(f"  {threads} thread(s), 15 x {r_count:4d}, {name}: batched {pairs / seconds[name] / 1e3:7.0f} k pairs/s, "
                  f"one MLP input per pair {pairs / t_naive / 1e3:7.0f} k pairs/s (x{t_naive / seconds[name]:.1f})")
        one, full, run = seconds.values()
        print(f"  {threads} thread(s), 15 x {r_count:4d}: the shipped head costs x{run / one:.1f} one head "
              f"(x{full / one:.1f} dense)")


def synthetic_pairs(num_sequences: int, keyframes: int, rng: np.random.Generator) -> PairSet:
    sequences = []
    for s in range(num_sequences):
        submaps = keyframes // 15
        submap = np.repeat(np.arange(submaps), 15)
        index = np.tile(np.arange(15), submaps)
        places = [[i, i + submaps // 2] for i in range(0, submaps // 2, 3)]
        sequences.append(TrainingSequence(
            f"synthetic-{s}", submap, index, CovisibilityLabels(places),
            torch.from_numpy(rng.random((len(submap), 192, 7, 7), np.float32) * 2).half(),
            torch.ones(len(submap), 7, 7).half(), []))
    return PairSet.build(sequences, TrainConfig())


def bench_epoch(threads: int, quick: bool) -> None:
    from colonslam.training.loop import describe, draw_positives, mine_negatives, pair_loss

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    pairs = synthetic_pairs(12, 500, rng)
    config = TrainConfig(batch_size=32)
    trainer = Trainer(build_backbone(BackboneConfig()), pairs, pairs, config)
    t = time.perf_counter()
    d = describe(trainer.backbone, pairs).numpy()
    block = rng.choice(pairs.queries, 2500)
    pos, neg = draw_positives(d, pairs, block, rng, config.positives_per_submap), mine_negatives(d, pairs, block)
    t_mine = time.perf_counter() - t
    steps = 8 if quick else 24
    trainer.backbone.train()
    t = time.perf_counter()
    for s in range(steps):
        sl = slice(32 * s, 32 * s + 32)
        loss, _, _ = pair_loss(trainer.backbone, trainer.head, pairs, block[sl], pos[sl], neg[sl], grad=True)
        trainer.optimizer.zero_grad()
        loss.backward()
        trainer.optimizer.step()
    t_train = (time.perf_counter() - t) / (32 * steps)
    per_epoch = t_train * 10_000 + 4 * t_mine
    print(f"  {threads} thread(s), {len(pairs.features)} keyframes: {1 / t_train:5.1f} queries/s "
          f"(3 images each, forward + backward), re-mining pass {t_mine:5.1f} s -> "
          f"{per_epoch / 60:4.1f} min per 10k-query epoch")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer images and queries")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    from colonslam.evaluation.tables import machine_description

    print(f"ColonSLAM localization network benchmark on {machine_description()}")
    print("1. descriptor extraction (320x256 input -> the backbone's size)")
    for threads in args.threads:
        bench_extraction(threads, args.quick)
    print("2. MLP head, one query submap (15 keyframes) against a map")
    heads = pair_heads()
    for threads in args.threads:
        bench_pairs(threads, heads)
    print("3. training epoch on cached trunk activations")
    for threads in args.threads:
        bench_epoch(threads, args.quick)


if __name__ == "__main__":
    main()
