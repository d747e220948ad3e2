"""The simulator's place definition, and the ceiling it must pass: a perfect localizer scores ~1.

The label rule is checked on constructed camera views (where the right answer is known by
construction), the ceiling on freshly simulated colons through the real loop and metric.
"""

from __future__ import annotations

import numpy as np
import pytest

from colonslam.cli import main
from colonslam.evaluation.oracle import (
    GroundTruthScorer,
    Knowledge,
    ceiling,
    pair_auc,
    place_pairs,
)
from colonslam.io import read_sequence
from colonslam.sim.config import GroundTruthConfig
from colonslam.sim.groundtruth import (
    KeyframeCells,
    keyframe_covisibility,
    keyframe_covisibility_of,
    labels_from_places,
    observed_cells,
    places_from_overlap,
    read_ground_truth,
    submap_overlap,
)
from colonslam.training.data import pair_masks

CONFIG = GroundTruthConfig()


def view(s_from: float, s_to: float, range_mm: float = 30.0, pixels: int = 60_000) -> tuple[np.ndarray, np.ndarray]:
    """The cells one keyframe observes when it sees the whole circumference between two arc lengths."""
    rng = np.random.default_rng(int(s_from * 7 + s_to))
    s = rng.uniform(s_from, s_to, pixels)
    theta = rng.uniform(0, 2 * np.pi, pixels)
    return observed_cells(s, theta, np.full(pixels, range_mm), CONFIG)


def places_of(submaps: list[list[tuple[float, float]]]) -> list[list[int]]:
    """Places of submaps given as lists of keyframe views (s_from, s_to)."""
    per_keyframe = [view(*v) for views in submaps for v in views]
    owner = np.array([i for i, views in enumerate(submaps) for _ in views])
    overlap = submap_overlap(KeyframeCells.from_lists(per_keyframe), owner, len(submaps))
    return places_from_overlap(overlap, CONFIG.place_threshold)


def stretch(centre: float, wobble: float = 0.0, keyframes: int = 6, depth: float = 60.0) -> list[tuple[float, float]]:
    """Keyframes looking up the lumen from around ``centre``, moving back and forth by ``wobble`` mm."""
    offsets = wobble * np.sin(np.linspace(0, 2 * np.pi, keyframes))
    return [(centre + o - 10.0, centre + o + depth) for o in offsets]


def test_a_slow_back_and_forth_over_one_stretch_is_one_place():
    submaps = [stretch(300.0, wobble=w) for w in (4.0, 8.0, 3.0, 10.0, 6.0)]
    assert places_of(submaps) == [[0, 1, 2, 3, 4]]


def test_two_stretches_that_never_overlap_are_two_places():
    places = places_of([stretch(200.0), stretch(500.0), stretch(203.0), stretch(497.0)])
    assert places == [[0, 2], [1, 3]]
    assert labels_from_places(places_of([stretch(200.0), stretch(500.0)])).places == []  # nothing revisited


def test_a_withdrawal_pass_over_an_insertion_stretch_joins_its_place():
    insertion = [stretch(100.0), stretch(300.0), stretch(500.0)]
    withdrawal = [stretch(505.0, wobble=5.0), stretch(296.0, wobble=5.0), stretch(102.0, wobble=5.0)]
    assert places_of(insertion + withdrawal) == [[0, 5], [1, 4], [2, 3]]


def test_a_slow_withdrawal_does_not_chain_into_one_place():
    """Consecutive submaps that share only the strip at their boundary are different places, so a
    place never spreads along the colon by chaining; a shift of a few mm is still the same place."""
    withdrawal = [stretch(600.0 - 35.0 * k, wobble=3.0) for k in range(8)]
    assert places_of(withdrawal) == [[k] for k in range(8)]
    creeping = [stretch(600.0 - 4.0 * k, wobble=2.0) for k in range(4)]
    assert places_of(creeping) == [[0, 1, 2, 3]]


def test_far_wall_that_still_covers_pixels_counts_as_seen():
    """The wall up the lumen, seen from afar, is what links the boundary keyframes of two submaps."""
    far = view(400.0, 460.0, range_mm=120.0)
    near = view(400.0, 460.0, range_mm=25.0)
    assert len(far[0]) == len(near[0]) > 0
    beyond = view(400.0, 460.0, range_mm=CONFIG.max_range_mm + 1.0)
    assert len(beyond[0]) == 0
    sliver = view(400.0, 460.0, pixels=CONFIG.min_pixels_per_cell * 20)  # < min pixels per cell
    assert len(sliver[0]) == 0


def test_places_are_single_linkage_in_time():
    overlap = np.eye(5)
    for i, j, v in [(0, 1, 0.8), (1, 2, 0.8), (0, 2, 0.1), (3, 0, 0.5), (3, 1, 0.6), (4, 2, 0.4)]:
        overlap[i, j] = overlap[j, i] = v
    # 2 joins 1's place through 1 (the loop does the same: a node scores as its best submap);
    # 3 overlaps 0 and 1, both in that place; 4 overlaps only 2, below the threshold
    assert places_from_overlap(overlap, 0.5) == [[0, 1, 2, 3], [4]]
    assert places_from_overlap(overlap, 0.95) == [[0], [1], [2], [3], [4]]


def test_keyframe_cells_round_trip(tmp_path):
    cells = KeyframeCells.from_lists([view(0, 60), view(30, 90), view(500, 560)])
    cells.save(tmp_path / "cells.npz")
    again = KeyframeCells.load(tmp_path / "cells.npz")
    assert np.array_equal(again.cells, cells.cells) and np.array_equal(again.offsets, cells.offsets)
    covis = keyframe_covisibility(again)
    assert covis[0, 1] > 0.3 and covis[0, 2] == 0 and np.allclose(np.diag(covis), 1)


def _ceiling_by_key(sequence_root, noises=(0.0,)):
    result = ceiling(read_sequence(sequence_root), noises=noises)
    return {(row.key, row.noise): row for row in result.rows}


def _assert_perfect(rows):
    for key in ("submap/network", "submap/network+prior", "submap/lightglue", "submap/lightglue+prior",
                "submap/full+prior"):
        ev = rows[(key, 0.0)].evaluation
        assert ev.precision >= 0.95 and ev.recall >= 0.95, (key, ev.summary())


def test_a_perfect_localizer_scores_the_tiny_colon_perfectly(tiny_sequence):
    rows = _ceiling_by_key(tiny_sequence, noises=(0.0, 0.3))
    _assert_perfect(rows)
    # a noisy localizer ranks worse and cannot score better than the exact one
    assert rows[("submap/network", 0.3)].auc < rows[("submap/network", 0.0)].auc == 1.0
    assert rows[("submap/network", 0.3)].evaluation.f05 <= rows[("submap/network", 0.0)].evaluation.f05


@pytest.mark.slow
def test_a_perfect_localizer_scores_a_demo_colon_perfectly(demo_colon):
    """Any whole demo colon (the session's, seed 3000): the oracle's ceiling is a property of the loop."""
    root = demo_colon
    sequence = read_sequence(root)
    assert len(sequence) == 35 and len(sequence.labels.revisited_places()) >= 5
    _assert_perfect(_ceiling_by_key(root))
    truth = read_ground_truth(root)
    assert truth.statistics["local_revisits"] >= 3 and truth.statistics["long_term_revisits"] >= 3


def test_the_ceiling_command_prints_every_variant(tiny_sequence, tmp_path, capsys):
    assert main(["evaluate", "--ceiling", str(tiny_sequence), "--noise", "0,0.2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Perfect-knowledge ceiling" in out and "LightGlue" in out
    lines = (tmp_path / "ceiling.csv").read_text().splitlines()
    assert lines[0].startswith("variant,sequence,noise")
    assert any(line.startswith("submap/network,tiny,0.0,") for line in lines)
    assert main(["evaluate", "--ceiling", str(tiny_sequence), "--noise", "lots"]) == 2
    assert main(["evaluate", "--ceiling", str(tmp_path)]) == 2  # not a simulated sequence
    assert len(capsys.readouterr().err.strip().splitlines()) == 2


def test_the_oracle_scorer_knows_places_and_the_noise_is_fixed_per_pair(tiny_sequence):
    sequence = read_sequence(tiny_sequence)
    knowledge = Knowledge.from_ground_truth(read_ground_truth(tiny_sequence))
    exact = GroundTruthScorer(knowledge)
    noisy, again = GroundTruthScorer(knowledge, noise=0.2, seed=3), GroundTruthScorer(knowledge, noise=0.2, seed=3)
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    d = exact.describe(keyframes)
    sim = exact.similarity(d, d)
    owner = np.array([s.id for s in sequence.submaps for _ in s.keyframes])
    assert np.allclose(sim, knowledge.submap_overlap[owner][:, owner])
    # every submap that is not the first of its place overlaps an earlier member enough (single linkage)
    for place in sequence.labels.places:
        for k, s in enumerate(place[1:], start=1):
            assert max(knowledge.submap_overlap[s, e] for e in place[:k]) >= knowledge.place_threshold
    positive, negative = place_pairs(knowledge, sequence.labels)
    assert pair_auc(sim, positive, negative) > 0.95
    assert np.array_equal(noisy.similarity(d, d), again.similarity(d, d))
    assert not np.array_equal(noisy.similarity(d, d), sim)


def test_training_pairs_agree_with_the_labels(tiny_sequence):
    """One notion of "same place": positives across submaps lie on one label line and saw a common
    wall; negatives lie on different lines and share no wall."""
    sequence = read_sequence(tiny_sequence)
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    submap = np.array([s.id for s in sequence.submaps for _ in s.keyframes])
    index = np.array([i for s in sequence.submaps for i in range(len(s.keyframes))])
    overlap, threshold = keyframe_covisibility_of(tiny_sequence, keyframes)
    masks = pair_masks(submap, index, sequence.labels, 3, overlap, threshold)
    labels = sequence.labels
    a, b = np.nonzero(masks.cross)
    assert len(a) > 0
    assert all(labels.covisible(int(submap[i]), int(submap[j])) for i, j in zip(a, b))
    assert (overlap[a, b] >= threshold).all()
    a, b = np.nonzero(masks.negatives)
    assert not any(labels.covisible(int(submap[i]), int(submap[j])) for i, j in zip(a, b))
    assert (overlap[a, b] < threshold).all() and (submap[a] != submap[b]).all()


def test_a_perfect_localizer_reuses_a_map_perfectly(tiny_sequence, tmp_path):
    """Map reuse under the same labels: the first six submaps make the map, the last four are a
    second exploration; with the ground truth as L every second-pass submap lands in its place."""
    import dataclasses
    import shutil

    from colonslam.evaluation.reuse import evaluate_reuse
    from colonslam.topo.config import SLAMConfig
    from colonslam.topo.reuse import localize
    from colonslam.topo.slam import map_sequence

    split = 6
    folders = sorted(p for p in tiny_sequence.iterdir() if (p / "KeyFrames").is_dir())
    for name, part in (("first", folders[:split]), ("second", folders[split:])):
        for folder in part:
            shutil.copytree(folder, tmp_path / name / folder.name)
    knowledge = Knowledge.from_ground_truth(read_ground_truth(tiny_sequence))
    scorer = GroundTruthScorer(knowledge)
    config = SLAMConfig(mode="network", prior=True, th_sim=knowledge.place_threshold - 1e-6)
    first, second = read_sequence(tmp_path / "first"), read_sequence(tmp_path / "second")
    tmap = map_sequence(first, config, scorer, None)
    labels = read_sequence(tiny_sequence).labels
    places = [[s for s in place if s < split] for place in labels.places if place[0] < split]
    places += [[s] for s in range(split) if not any(s in place for place in places)]
    assert sorted(tmap.nodes) == sorted(places)
    result = localize(tmap, first, second, scorer, None, dataclasses.replace(config))
    positives = {j: {i for i in range(split) if labels.covisible(split + j, i)} for j in range(len(folders) - split)}
    ev = evaluate_reuse(result.decisions, tmap.nodes, positives)
    assert ev.tp == len(folders) - split and ev.fp == 0, ev.outcome


def test_the_scorer_ceilings_are_the_ceiling_rows_of_their_level(tiny_sequence):
    from colonslam.evaluation.oracle import scorer_ceiling

    sequence = read_sequence(tiny_sequence)
    rows = _ceiling_by_key(tiny_sequence)
    for level in ("submap", "keyframe"):
        ev = scorer_ceiling(sequence, level=level)
        assert ev.outcome == rows[(f"{level}/network+prior", 0.0)].evaluation.outcome, level
    # knowing only the wall each image saw is never better than knowing the places
    assert scorer_ceiling(sequence, level="keyframe").f05 <= scorer_ceiling(sequence).f05 == 1.0


def test_the_coverage_rule_keeps_the_place_level_ceiling(tiny_sequence):
    # With the place relation as L every keyframe of a submap scores alike, so asking most of them
    # to agree must rebuild the labelled places exactly as the paper's vote does.
    from colonslam.evaluation.oracle import scorer_ceiling
    from colonslam.topo.config import SLAMConfig

    sequence = read_sequence(tiny_sequence)
    covered = scorer_ceiling(sequence, SLAMConfig(score_rule="coverage"))
    assert covered.outcome == scorer_ceiling(sequence).outcome
    assert covered.precision == 1.0 and covered.recall == 1.0
