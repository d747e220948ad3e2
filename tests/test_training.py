"""Training L: the positive/negative rule, hardest-negative mining, a few steps lower the loss,
checkpoint round trip, threshold calibration on the loop's own rule, the CLI end to end."""

from __future__ import annotations

import copy
import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from colonslam.errors import WeightsError
from colonslam.features.backbones import BackboneConfig, build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import PlaceNetwork, load_checkpoint, save_checkpoint
from colonslam.features.network import HIDDEN, PlaceMLP
from colonslam.io import CovisibilityLabels, Keyframe, Sequence, Submap, write_sequence
from colonslam.io.images import write_image
from colonslam.training.calibration import LoopDecisions, best_loop_threshold, emulate_localization, roc_auc
from colonslam.training.data import from_sequence, pair_masks
from colonslam.training.loop import (
    PairSet,
    TrainConfig,
    Trainer,
    describe,
    draw_negatives,
    draw_positives,
    mine_negatives,
    pair_loss,
)
from colonslam.training.mining import hardest_negatives, nearby_negatives, nearest_per_submap, valid_queries

SMALL = BackboneConfig(input_size=128)


def _octagon(size: int) -> np.ndarray:
    mask = np.zeros((size, size), np.uint8)
    c = int(size * 0.2)
    pts = np.array([[c, 0], [size - 1 - c, 0], [size - 1, c], [size - 1, size - 1 - c], [size - 1 - c, size - 1],
                    [c, size - 1], [0, size - 1 - c], [0, c]], np.int32)
    cv2.fillConvexPoly(mask, pts, 1)
    return mask.astype(bool)


def _place_texture(rng: np.random.Generator, size: int = 200) -> np.ndarray:
    base = rng.uniform(60, 200, 3)
    img = np.tile(base, (size, size, 1)).astype(np.float32)
    for _ in range(int(rng.integers(6, 12))):  # blobs and streaks of distinct colours
        colour = rng.uniform(20, 250, 3)
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        axes = tuple(int(v) for v in rng.integers(8, 40, 2))
        cv2.ellipse(img, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour.tolist(), -1)
    noise = cv2.GaussianBlur(rng.normal(0, 25, (size, size, 3)).astype(np.float32), (0, 0), 3)
    return np.clip(img + noise, 0, 255)


def make_place_sequence(root: Path, seed: int, places: list[int], keyframes: int = 5, size: int = 96
                        ) -> Sequence:
    """A labelled sequence: submap i images place ``places[i]`` (a distinct texture), its keyframes a
    sliding, re-lit crop of it behind an octagonal scope border; labels group submaps by place."""
    rng = np.random.default_rng(seed)
    textures = {p: _place_texture(rng) for p in sorted(set(places))}
    border = _octagon(size)
    src = Path(tempfile.mkdtemp(prefix="places-src-"))
    submaps = []
    for i, place in enumerate(places):
        folder = src / f"{i:03d}" / "KeyFrames"
        folder.mkdir(parents=True)
        x0, y0 = rng.integers(0, 200 - size - 4 * keyframes, 2)
        gain = rng.uniform(0.8, 1.2)
        kfs = []
        for k in range(keyframes):
            crop = textures[place][y0 + 4 * k:y0 + 4 * k + size, x0 + 4 * k:x0 + 4 * k + size] * gain
            image = np.where(border[..., None], np.clip(crop, 0, 255), 12).astype(np.uint8)
            path = folder / f"f_{100 * i + k:05d}.png"
            write_image(path, image)
            kfs.append(Keyframe(path, 100 * i + k))
        submaps.append(Submap(i, f"{i:03d}", kfs))
    lines = {}
    for i, p in enumerate(places):
        lines.setdefault(p, []).append(i)
    labels = CovisibilityLabels([ids for ids in lines.values() if len(ids) > 1])
    written = write_sequence(Sequence(f"places-{seed}", src, submaps, labels=labels), root)
    shutil.rmtree(src)
    return written


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def backbone():
    torch.manual_seed(0)
    return build_backbone(SMALL)


@pytest.fixture(scope="module")
def sequences(tmp_path_factory, backbone):
    root = tmp_path_factory.mktemp("train")
    cache = ArrayCache("trunk")
    train = [from_sequence(make_place_sequence(root / f"s{i}", 10 + i, places), backbone, cache)
             for i, places in enumerate([[0, 1, 2, 3, 1, 4, 2, 0], [0, 1, 2, 0, 3, 1, 4, 3]])]
    val = [from_sequence(make_place_sequence(root / "v", 20, [0, 1, 2, 1, 3, 0, 2]), backbone, cache)]
    return train, val


def test_pair_rule_positives_and_negatives():
    submap = np.array([0, 0, 0, 0, 1, 1, 2, 2, 3])
    index = np.array([0, 1, 2, 3, 0, 1, 0, 1, 0])
    labels = CovisibilityLabels([[0, 2]])
    m = pair_masks(submap, index, labels, same_submap_window=1)
    pos, neg = m.positives, m.negatives
    assert m.near[0, 1] and not m.near[0, 2] and not pos[0, 2] and not neg[0, 2]  # same submap: near only
    assert m.cross[0, 6] and m.cross[7, 3] and not m.cross[0, 1]  # labelled covisible submaps
    assert neg[0, 4] and neg[4, 6] and neg[8, 0] and not neg[0, 6]  # unlabelled other submaps
    assert not pos.diagonal().any() and not neg.diagonal().any()
    assert (pos == pos.T).all() and not (pos & neg).any()
    assert list(valid_queries(pos, neg)) == list(range(8))  # a one-keyframe submap has no positive
    # simulator ground truth per keyframe: of the labelled pair (0, 2) only keyframes 0 and 6 saw a
    # common wall; keyframes 4 (submap 1) and 8 (submap 3) saw a common wall across a place boundary
    overlap = np.eye(9)
    for i, j, v in [(0, 6, 0.6), (1, 7, 0.05), (4, 8, 0.4)]:
        overlap[i, j] = overlap[j, i] = v
    g = pair_masks(submap, index, labels, 1, overlap, keyframe_threshold=0.1)
    assert g.cross[0, 6] and not g.cross[1, 7] and not g.cross[0, 7]  # same place and a common wall
    assert not g.negatives[1, 7]  # same place, no common wall: neither
    assert not g.negatives[4, 8] and not g.cross[4, 8]  # a common wall across places: neither
    assert g.negatives[0, 4] and g.negatives[4, 6]
    assert g.near[0, 1] and g.near[4, 5]  # the same submap keeps its window rule


def test_positives_are_the_nearest_keyframes_of_each_labelled_submap():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(9, 8)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    submap = np.array([0, 1, 1, 1, 1, 2, 2, 2, 2])
    cross = np.zeros((9, 9), bool)
    cross[0, 1:] = True
    picked = nearest_per_submap(d, cross, submap, np.array([0]), k=2)[0]
    sims = d[0] @ d.T
    for s in (1, 2):
        cols = np.flatnonzero(submap == s)
        assert set(np.flatnonzero(picked & (submap == s))) == set(cols[np.argsort(-sims[cols])[:2]])
    cross[0, 5:] = False  # only submap 1 is covisible: nothing from submap 2
    assert not nearest_per_submap(d, cross, submap, np.array([0]), k=2)[0, 5:].any()


def test_hardest_negative_is_the_closest_non_positive():
    d = np.array([[1, 0, 0], [0.99, 0.14, 0], [0.8, 0.6, 0], [0.6, 0.8, 0], [0, 1, 0]], np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    negatives = np.ones((5, 5), bool)
    np.fill_diagonal(negatives, False)
    negatives[0, 1] = negatives[1, 0] = False  # 1 is 0's positive: closest, but not a negative
    hard = hardest_negatives(d, negatives)
    assert hard[0] == 2 and hard[1] == 2 and hard[4] == 3
    negatives[3] = False
    assert hardest_negatives(d, negatives, np.array([3, 0]))[0] == -1


def test_nearby_negatives_come_from_submaps_close_in_time():
    submap = np.repeat(np.arange(10), 2)  # 10 submaps of 2 keyframes
    negatives = submap[:, None] != submap[None, :]
    negatives[:, 2:4] = False  # submap 1 is the same place as everything: never a negative
    queries = np.array([0, 1, 10, 19])
    rng = np.random.default_rng(0)
    for _ in range(50):
        picked = nearby_negatives(negatives, submap, queries, rng, window=2)
        assert all(negatives[q, n] for q, n in zip(queries, picked))
        # submap 0's only negative within 2 submaps is submap 2; submap 5's lie in 3..7
        assert submap[picked[0]] == 2 and submap[picked[1]] == 2
        assert 3 <= submap[picked[2]] <= 7 and submap[picked[2]] != 5
        assert submap[picked[3]] in (7, 8)
    negatives[0, 4:6] = False  # no negative near the first query: it draws from the whole sequence
    far = {int(submap[nearby_negatives(negatives, submap, queries, rng, window=2)[0]]) for _ in range(200)}
    assert far and min(far) > 2


def test_auc_and_loop_threshold_by_hand():
    assert roc_auc(np.array([0.9, 0.8]), np.array([0.1, 0.2])) == 1.0
    assert roc_auc(np.array([0.5]), np.array([0.5])) == 0.5
    assert abs(roc_auc(np.array([0.3, 0.9]), np.array([0.5])) - 0.5) < 1e-9
    # submaps: two good localizations (0.9, 0.8), one wrong winner at 0.85, one new place at 0.3
    decisions = LoopDecisions(np.array([0.9, 0.8, 0.85, 0.3]), np.array([True, True, False, False]),
                              np.array([True, True, True, False]))
    t, stats = best_loop_threshold(decisions, beta=0.5)  # F0.5 prefers the one sure localization
    assert 0.85 <= t < 0.9 and stats["precision"] == 1.0 and stats["recall"] == pytest.approx(1 / 3)
    t, stats = best_loop_threshold(decisions, beta=1.0)  # F1 accepts the wrong winner to get both right ones
    assert 0.3 <= t < 0.8 and stats["precision"] == pytest.approx(2 / 3) and stats["recall"] == pytest.approx(2 / 3)
    assert decisions.counts(0.86) == (1, 0, 2)


def test_emulated_loop_matches_the_voting_rule():
    # 3 submaps of 2 keyframes; submap 2 revisits submap 0
    sim = np.full((6, 6), 0.1, np.float32)
    sim[4:6, 0:2] = [[0.9, 0.7], [0.8, 0.6]]
    sim[4:6, 2:4] = [[0.2, 0.95], [0.1, 0.1]]
    labels = CovisibilityLabels([[0, 2]])
    out = emulate_localization(sim, np.array([2, 2, 2]), labels, k=3)
    # submap 2: keyframe 4 scores 0.8 vs 0.575, keyframe 5 0.7 vs 0.1: both vote for submap 0
    assert out.winner_correct.tolist() == [False, True] and out.has_positive.tolist() == [False, True]
    assert out.score[1] == pytest.approx(np.median([0.8, 0.7]))


def test_training_steps_lower_the_loss_and_checkpoint_round_trip(sequences, backbone, tmp_path):
    train, val = sequences
    config = TrainConfig(backbone=SMALL, queries_per_epoch=96, remine_every=48, batch_size=16, max_epochs=3,
                         patience=3, lr_head=2e-3, lr_backbone=2e-4, seed=3)
    train_set = PairSet.build(train, config)
    val_set = train_set  # the tiny validation textures are unseen places: early stopping would keep epoch 0
    rng = np.random.default_rng(0)
    q = rng.choice(train_set.queries, 48, replace=False)
    d = describe(backbone, train_set).numpy()
    p, n = draw_positives(d, train_set, q, rng, 3), mine_negatives(d, train_set, q)
    events = []
    trainer = Trainer(backbone, train_set, val_set, config, log=events.append)
    before = pair_loss(backbone, trainer.head, train_set, q, p, n, grad=False)[0].item()
    result = trainer.run()
    after = pair_loss(result.backbone, result.head, train_set, q, p, n, grad=False)[0].item()
    assert after < 0.8 * before, (before, after)
    assert [e["epoch"] for e in events if e["event"] == "epoch"] == [0, 1, 2, 3]
    losses = [h["val_loss"] for h in result.history]
    assert result.best_epoch == 1 + int(np.argmin(losses[1:]))  # the best trained epoch is the one kept
    # the random-negative share splits the negative half of the loss, and only that
    r = draw_negatives(train_set, q, np.random.default_rng(1))
    seq, off = train_set.sequence_of(q), train_set.offsets
    assert np.array_equal(train_set.sequence_of(r), seq)
    assert all(train_set.pair_masks[k].negatives[a - off[k], b - off[k]] for k, a, b in zip(seq, q, r))
    hard_only = pair_loss(backbone, trainer.head, train_set, q, p, n, grad=False)[0].item()
    assert pair_loss(backbone, trainer.head, train_set, q, p, n, False, r, 0.0)[0].item() == pytest.approx(hard_only)
    assert pair_loss(backbone, trainer.head, train_set, q, p, n, False, r, 1.0)[0].item() == pytest.approx(
        pair_loss(backbone, trainer.head, train_set, q, p, r, grad=False)[0].item())
    # the tail moved, the trunk did not
    tuned, base = result.backbone.tail_state(), result.pretrained.tail_state()
    assert any(not torch.equal(tuned[k], base[k]) for k in tuned)
    trunk_before = dict(result.pretrained.network.named_parameters())
    for name, p in result.backbone.network.named_parameters():
        if not name.startswith(result.backbone.network.tail_prefixes()):
            assert torch.equal(p, trunk_before[name]), name

    network = PlaceNetwork(result.backbone, result.head, {"network": 0.7, "retrieval": 0.8}, {"note": "test"})
    path = tmp_path / "L.pt"
    save_checkpoint(path, network, half=False)
    loaded = load_checkpoint(path)
    assert loaded.thresholds == {"network": 0.7, "retrieval": 0.8} and loaded.info["note"] == "test"
    x = val_set.features[:6].float()
    m = val_set.masks[:6].float()
    with torch.no_grad():
        a, b = result.backbone.describe_features(x, m), loaded.backbone.describe_features(x, m)
        assert torch.allclose(a, b, atol=1e-6)
        assert torch.allclose(result.head(a[:3] - a[3:]), loaded.head(b[:3] - b[3:]), atol=1e-6)
    save_checkpoint(path, network, half=True)  # float16: small differences only
    half = load_checkpoint(path)
    with torch.no_grad():
        c = half.backbone.describe_features(x, m)
    assert (c - a).abs().max() < 5e-3
    assert path.stat().st_size < 8e6


def test_checkpoint_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="bad.pt"):
        load_checkpoint(bad)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(WeightsError, match="not a ColonSLAM"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(WeightsError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_train_command_end_to_end(tmp_path):
    from colonslam.cli import main

    root = tmp_path / "data"
    root.mkdir()
    make_place_sequence(root / "train" / "a", 30, [0, 1, 2, 1, 3, 0], keyframes=4)
    make_place_sequence(root / "val", 31, [0, 1, 0, 2, 1], keyframes=4)
    out = tmp_path / "L.pt"
    code = main(["train", "--sequences", str(root / "train"), "--val", str(root / "val"), "--out", str(out),
                 "--cache-dir", str(tmp_path / "cache"), "--set", "backbone.input_size=96",
                 "--set", "queries_per_epoch=32", "--set", "remine_every=16", "--set", "batch_size=16",
                 "--set", "max_epochs=1"])
    assert code == 0 and out.is_file()
    log = [json.loads(line) for line in (tmp_path / "L.pt.log.jsonl").read_text().splitlines()]
    assert [e["event"] for e in log][:2] == ["data", "epoch"] and log[-1]["event"] == "calibration"
    assert log[0]["device"].startswith("cpu")  # no CUDA here: auto trains on the CPU and says so
    network = load_checkpoint(out)
    assert set(network.thresholds) == {"network", "retrieval", "retrieval-pretrained"}
    assert all(0.0 <= t <= 1.0 for t in network.thresholds.values())
    assert network.info["config"]["queries_per_epoch"] == 32
    assert any((tmp_path / "cache" / "trunk").iterdir())
    # --init: a fresh head on that checkpoint's backbone (frozen here: the tail stays the same)
    again = tmp_path / "L2.pt"
    assert main(["train", "--sequences", str(root / "train"), "--val", str(root / "val"), "--out", str(again),
                 "--init", str(out), "--cache-dir", str(tmp_path / "cache"), "--set", "backbone.input_size=96",
                 "--set", "queries_per_epoch=32", "--set", "remine_every=16", "--set", "batch_size=16",
                 "--set", "max_epochs=1", "--set", "lr_backbone=0"]) == 0
    second = load_checkpoint(again)
    assert second.info["initial_checkpoint"] == str(out)
    first_tail, second_tail = network.backbone.tail_state(), second.backbone.tail_state()
    assert all(torch.equal(first_tail[k], second_tail[k]) for k in first_tail)
    assert not all(torch.equal(a, b) for a, b in zip(network.head.state_dict().values(),
                                                     second.head.state_dict().values()))
    # a bad option is one line and exit code 2
    assert main(["train", "--sequences", str(root / "train"), "--val", str(root / "val"), "--out", str(out),
                 "--set", "no_such_option=1"]) == 2
    assert main(["train", "--sequences", str(root / "nope"), "--val", str(root / "val"), "--out", str(out)]) == 2
    if not torch.cuda.is_available():  # asking for a GPU that is not there: one line, before any work
        assert main(["train", "--sequences", str(root / "train"), "--val", str(root / "val"), "--out",
                     str(tmp_path / "L3.pt"), "--set", "device=cuda"]) == 2
        assert not (tmp_path / "L3.pt").exists()


def test_head_only_training_keeps_the_backbone_and_stops_at_the_time_budget(sequences, backbone):
    train, _ = sequences
    config = TrainConfig(backbone=SMALL, queries_per_epoch=64, remine_every=32, batch_size=16, max_epochs=4,
                         patience=4, lr_head=2e-3, lr_backbone=0.0, seed=1, max_minutes=1e-6, temperature=True)
    train_set = PairSet.build(train, config)
    events = []
    head_before = PlaceMLP((backbone.dim, *HIDDEN, 2))
    trainer = Trainer(copy.deepcopy(backbone), train_set, train_set, config, log=events.append)
    head_before.load_state_dict(trainer.head.state_dict())
    result = trainer.run()
    assert [e["epoch"] for e in events if e["event"] == "epoch"] == [0, 1]  # the budget stopped epoch 2
    assert any(e["event"] == "budget" for e in events)
    tuned, base = result.backbone.tail_state(), backbone.tail_state()
    assert all(torch.equal(tuned[k], base[k]) for k in tuned)  # lr_backbone = 0: the tail never moved
    moved = [not torch.equal(a, b) for a, b in zip(result.head.state_dict().values(),
                                                  head_before.state_dict().values())]
    assert any(moved)
    temperature = next(e for e in events if e["event"] == "temperature")
    assert temperature["nll"] <= temperature["nll_at_1"] and result.temperature == {
        k: v for k, v in temperature.items() if k != "event"}


def test_nearby_negatives_replace_the_hardest_and_stay_fixed_on_validation(sequences, backbone):
    train, _ = sequences
    config = TrainConfig(backbone=SMALL, queries_per_epoch=32, remine_every=32, batch_size=16, max_epochs=1,
                         lr_backbone=0.0, nearby_negative_submaps=1, seed=3)
    pairs = PairSet.build(train, config)
    trainer = Trainer(backbone, pairs, pairs, config)
    d = describe(backbone, pairs).numpy()
    assert trainer.validation_negatives(d) is trainer.val_nearby  # the validation loss moves only with the model
    # training on the validation split's own queries still draws afresh (no split recognised by identity)
    assert trainer.other_negatives(d, pairs, trainer.val_queries) is not trainer.val_nearby
    drawn = trainer.other_negatives(d, pairs, pairs.queries)
    assert not np.array_equal(drawn, mine_negatives(d, pairs, pairs.queries))  # not the hardest any more
    seq, off = pairs.sequence_of(pairs.queries), pairs.offsets
    for k, a, b in zip(seq, pairs.queries - off[seq], drawn - off[seq]):
        m, submap = pairs.pair_masks[k], pairs.sequences[k].submap
        assert m.negatives[a, b]
        if (m.negatives[a] & (np.abs(submap - submap[a]) <= 1)).any():
            assert abs(submap[a] - submap[b]) <= 1
    assert trainer.run().best_epoch == 1


def test_recalibration_keeps_the_seeds_that_chose_the_network(sequences, backbone, tmp_path):
    from colonslam.features.checkpoint import load_checkpoint
    from colonslam.training.threshold import recalibrate_network

    _, val = sequences
    network = PlaceNetwork(backbone, PlaceMLP((backbone.dim, 8, 2)), {"network": 0.5},
                           {"val_seeds": [2000], "train_seeds": [1000]})
    out = tmp_path / "recal.pt"
    result = recalibrate_network(network, [val[0].keyframes[0].image_path.parents[2]], out)
    assert set(result) == {"network", "retrieval", "retrieval-pretrained"}
    stored = load_checkpoint(out)
    assert stored.info["val_seeds"] == [2000]  # an early-stopping seed is still "used" after re-calibration
    assert stored.thresholds["network"] == result["network"]["threshold"]
