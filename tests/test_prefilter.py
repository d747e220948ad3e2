"""The mutual-nearest-neighbour pre-filter in front of LightGlue.

The counting is checked against a brute-force reference; the bound on constructed scenes where
the answer is known by construction (a warped copy of a texture is the same place, another
seed is not), with the real XFeat + LighterGlue matcher deciding what passes th_LG.
"""

from __future__ import annotations

import numpy as np
import pytest

from colonslam.features import prefilter as prefilter_module
from colonslam.features.local import ExtractorConfig
from colonslam.features.matching import LightGlueMatcher, MatcherConfig
from colonslam.features.prefilter import (
    PrefilterConfig,
    minimum_count,
    mutual_counts,
    screen,
)
from tests.test_matching import keyframe, texture, warp


def unit(rng: np.random.Generator, n: int, d: int = 16) -> np.ndarray:
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def brute_force(q: np.ndarray, c: np.ndarray, floor: float) -> int:
    if len(q) == 0 or len(c) == 0:
        return 0
    sim = q @ c.T
    count = 0
    for i in range(len(q)):
        j = int(np.argmax(sim[i]))
        if int(np.argmax(sim[:, j])) == i and sim[i, j] > floor:
            count += 1
    return count


def test_mutual_counts_match_brute_force_across_chunks(monkeypatch):
    rng = np.random.default_rng(0)
    query = unit(rng, 40)
    # candidates of different sizes, one empty, one sharing 25 noisy copies of query descriptors
    shared = query[:25] + 0.05 * rng.normal(size=(25, 16)).astype(np.float32)
    shared /= np.linalg.norm(shared, axis=1, keepdims=True)
    candidates = [unit(rng, 30), np.zeros((0, 16), np.float32), np.concatenate([shared, unit(rng, 12)]),
                  unit(rng, 7)]
    floors = [0.0, 0.5, 0.9]
    monkeypatch.setattr(prefilter_module, "PAIR_BLOCK_BYTES", 4 * 40 * 37 * 2)  # two candidates per chunk
    counts = mutual_counts(query, candidates, floors)
    expected = [[brute_force(query, c, f) for f in floors] for c in candidates]
    assert counts.tolist() == expected
    assert counts[2, 2] >= 25 > counts[0, 2]  # the shared copies are found, chance neighbours fall at 0.9
    assert mutual_counts(query, candidates, 0.9).tolist() == [row[2] for row in expected]


def test_screen_keeps_pairs_at_the_bound_best_first():
    config = PrefilterConfig(enabled=True, min_similarity=0.8, ratio=0.5)
    assert minimum_count(100, config) == 50
    assert screen([10, 50, 49, 300, 120], 100, config) == [3, 4, 1]
    assert screen([10, 50, 49], 100, PrefilterConfig(enabled=False)) == [0, 1, 2]


@pytest.fixture(scope="module")
def screened_matcher(one_torch_thread) -> LightGlueMatcher:
    config = MatcherConfig(extractor=ExtractorConfig(max_keypoints=512, batch_size=2),
                           prefilter=PrefilterConfig(enabled=True))
    return LightGlueMatcher("xfeat+lighterglue", config)


def test_prefilter_never_drops_a_pair_lightglue_accepts(screened_matcher, tmp_path):
    """Same places (warped copies, milder to harsher) and different places (other seeds of the same
    kind of texture: LightGlue finds 35-80 matches there, below th_LG but not hopeless)."""
    queries, same, different = [], [], []
    for seed in range(3):
        base = texture(seed)
        query = keyframe(tmp_path, f"q{seed}", base)
        for k, (angle, shift) in enumerate([(4, (5, -3)), (15, (20, 14)), (35, (45, -30))]):
            same.append((query, keyframe(tmp_path, f"q{seed}_w{k}", warp(base, angle, shift))))
        for other in range(3):
            different.append((query, keyframe(tmp_path, f"q{seed}_o{other}", texture(100 + 10 * seed + other))))
        queries.append(query)
    blank = keyframe(tmp_path, "blank", np.full((256, 256, 3), 120, np.uint8))  # nothing to match
    pairs = same + different + [(q, blank) for q in queries]
    th = screened_matcher.threshold
    counts = [screened_matcher.count_matches(a, b) for a, b in pairs]
    accepted = {n for n, c in enumerate(counts) if c > th}
    assert len(accepted) >= 6, counts  # the constructed same places do pass LightGlue
    assert not accepted & set(range(len(same), len(pairs)))
    kept = screened_matcher.screen_pairs(pairs, th)
    assert accepted <= set(kept), (counts, kept)  # the requirement: nothing LightGlue accepts is dropped
    assert set(kept[:len(accepted)]) == accepted, (counts, kept)  # ... and those go to LightGlue first
    assert not set(kept) & set(range(len(same) + len(different), len(pairs)))  # hopeless pairs skipped
    assert screened_matcher.pairs_screened == len(pairs)


def test_identical_decisions_with_and_without_the_prefilter_on_the_tiny_colon(tiny_sequence, one_torch_thread):
    """LightGlue + prior on the tiny simulated colon with the CPU profile's matcher and no pair
    budget: the screen changes which pairs LightGlue sees, never where a submap goes. At 512
    keypoints (half the profile's, for CI time) images share fewer mutual neighbours, so the bound
    bites harder than at the profile's 1024. The second run shares the first's match counts (a
    memo), so it matches only the pairs the screen skipped."""
    import dataclasses

    from colonslam.features.presets import matcher_config
    from colonslam.io import read_sequence
    from colonslam.topo.config import SLAMConfig
    from colonslam.topo.slam import map_sequence
    from colonslam.topo.store import MatchMemo

    sequence = read_sequence(tiny_sequence)
    config = SLAMConfig(mode="lightglue", prior=True, lg_max_pairs=0)
    cpu = matcher_config("cpu")
    matcher = LightGlueMatcher("xfeat+lighterglue", dataclasses.replace(
        cpu, extractor=dataclasses.replace(cpu.extractor, max_keypoints=512)))
    assert matcher.prefilter.enabled
    memo = MatchMemo()
    screened = map_sequence(sequence, config, None, matcher, match_memo=memo)
    with_filter = matcher.pairs_matched
    matcher.prefilter = dataclasses.replace(matcher.prefilter, enabled=False)
    plain = map_sequence(sequence, config, None, matcher, match_memo=memo)
    skipped = matcher.pairs_matched - with_filter
    assert [(d.node, d.new_node, d.trigger) for d in screened.decisions] == \
        [(d.node, d.new_node, d.trigger) for d in plain.decisions]
    assert any(d.trigger == "lightglue" for d in plain.decisions)  # the colon does exercise trigger a
    assert skipped > 0, (with_filter, skipped)  # the screen did spare LightGlue calls
    print(f"LightGlue pairs: {with_filter} with the pre-filter, {with_filter + skipped} without")
