"""The ColonSLAM loop (DESIGN.md §4.3): each incoming submap is localized in a node or starts one.

Online by construction: ``ColonSLAM(config).process(submap)`` decides one submap
with what the map holds so far and returns the ``Decision`` it applied. Descriptors of each
keyframe are computed once (the scorer caches them by image; the map keeps its own matrix), so
a submap costs one batched similarity call over its search window plus LightGlue on the
network's best candidates, stopping at the first success.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import networkx as nx
import numpy as np

from colonslam.config import to_dict
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.model import Keyframe, Submap
from colonslam.topo.config import SLAMConfig, validate
from colonslam.topo.map import Decision, TopologicalMap
from colonslam.topo.scoring import (Candidate, largest_covisible_set, max_per_node, sample_indices,
                                    segment_offsets, topk_mean_per_submap, vote, voting_ranking, voting_scores)
from colonslam.topo.store import DescriptorStore, SimilarityMemo, window_similarity

NUM_CANDIDATES_RECORDED = 5
# Default for ``scorer`` / ``matcher``: load what the mode needs, so ``ColonSLAM(config)`` alone is
# the online API. An explicit None stays an error when the mode needs the model.
LOAD = object()


class MatchMemo:
    """(image a, image b) -> match count, shared by runs that would otherwise match a pair twice."""

    def __init__(self):
        self.counts: dict[tuple[str, str], int] = {}


@dataclass
class Localization:
    """Outcome of searching one submap in a window of the map."""

    node: int | None  # node id, None when neither trigger fired
    trigger: str  # "lightglue" | "network" | "none"
    score_l: float | None = None
    lg_matches: int | None = None
    candidates: list[dict] = field(default_factory=list)


class ColonSLAM:
    def __init__(self, config: SLAMConfig | None = None, scorer=LOAD, matcher=LOAD, *,
                 memo: SimilarityMemo | None = None, match_memo: MatchMemo | None = None,
                 tmap: TopologicalMap | None = None):
        self.config = config or SLAMConfig()
        validate(self.config)
        if scorer is LOAD or matcher is LOAD:
            from colonslam.topo.models import Models

            models = Models(self.config)
            if scorer is LOAD:
                scorer = models.scorer(self.config.scorer_mode) if self.config.scorer_mode else None
            if matcher is LOAD:
                matcher = models.matcher() if self.config.uses_lightglue else None
        if self.config.uses_network and scorer is None:
            raise ConfigError("config", f"mode {self.config.mode!r} needs a place scorer")
        if self.config.uses_lightglue and matcher is None:
            raise ConfigError("config", f"mode {self.config.mode!r} needs a LightGlue matcher")
        self.scorer = scorer if self.config.uses_network else None
        self.matcher = matcher if self.config.uses_lightglue else None
        self.th_sim = self.config.th_sim if self.config.th_sim is not None else (
            float(scorer.threshold) if scorer is not None else None)
        self.th_lg = self.config.th_lg
        self.map = tmap if tmap is not None else TopologicalMap(config=self.recorded_config())
        self.store = DescriptorStore()
        self.memo = memo
        self.match_memo = match_memo
        self._keyframes: dict[int, list[Keyframe]] = {}  # per map submap: its kept keyframes
        self._sampled: dict[int, list[int]] = {}  # per map submap: which of them LightGlue tries

    def recorded_config(self) -> dict:
        """Every parameter of the run, with the thresholds actually used (what map.json keeps)."""
        recorded = to_dict(self.config)
        recorded["th_sim_used"] = self.th_sim
        recorded["scorer"] = getattr(self.scorer, "name", None)
        recorded["matcher_used"] = getattr(self.matcher, "name", None)
        return recorded

    # --- the online API
    def process(self, submap: Submap) -> Decision:
        start = time.perf_counter()
        keyframes, descriptors = self.admit(submap)
        previous = self.map.position
        if previous is None:
            decision = Decision(submap=submap.id, node=0, new_node=True, trigger="first")
        else:
            window, lg_order = self.search_window(previous, self.config.m if self.config.prior else None)
            found = self.search(submap.id, keyframes, descriptors, window, lg_order)
            if found.node is None:
                node, new_node = len(self.map.nodes), True
            else:
                node, new_node = found.node, False
            decision = Decision(submap=submap.id, node=node, new_node=new_node, trigger=found.trigger,
                                score_l=found.score_l, lg_matches=found.lg_matches, window=window,
                                candidates=found.candidates, previous_position=previous)
        self.map.apply(decision)
        self.remember(submap.id, keyframes, descriptors)
        decision.elapsed_ms = (time.perf_counter() - start) * 1000.0
        return decision

    def run(self, submaps: Iterable[Submap], on_decision: Callable[[Decision], None] | None = None
            ) -> TopologicalMap:
        for submap in submaps:
            decision = self.process(submap)
            if on_decision is not None:
                on_decision(decision)
        return self.map

    # --- building blocks (map reuse composes these too)
    def admit(self, submap: Submap) -> tuple[list[Keyframe], np.ndarray | None]:
        """The keyframes the submap is represented by, and their descriptors (computed once)."""
        keyframes = list(submap.keyframes)
        if not keyframes:
            raise SequenceError(submap.path or submap.name, f"submap {submap.id} has no keyframes")
        if self.scorer is None:
            return keyframes, None
        descriptors = np.asarray(self.scorer.describe(keyframes), dtype=np.float32)
        if len(descriptors) != len(keyframes):
            raise ValueError(f"scorer returned {len(descriptors)} descriptors for {len(keyframes)} keyframes")
        if self.config.covisibility_filter and len(keyframes) > 1:
            threshold = self.config.covisibility_threshold
            threshold = self.th_sim if threshold is None else threshold
            keep = largest_covisible_set(np.asarray(self.scorer.similarity(descriptors, descriptors)), threshold)
            keyframes = [keyframes[i] for i in keep]
            descriptors = descriptors[keep]
        return keyframes, descriptors

    def remember(self, submap_id: int, keyframes: list[Keyframe], descriptors: np.ndarray | None) -> None:
        if descriptors is not None:
            self.store.add(submap_id, descriptors)
        if self.matcher is not None:
            self._keyframes[submap_id] = keyframes
            self._sampled[submap_id] = sample_indices(len(keyframes), self.config.lg_images)

    def search_window(self, center: int, hops: int | None) -> tuple[list[int], list[int]]:
        """The window (sorted node ids) and the order LightGlue alone would try it in.

        With the prior: nearest first, then newest. Without: newest first (no topology used).
        """
        if hops is None:
            window = list(range(len(self.map.nodes)))
            return window, sorted(window, reverse=True)
        distance = nx.single_source_shortest_path_length(self.map.graph, center, cutoff=hops)
        return sorted(distance), sorted(distance, key=lambda n: (distance[n], -n))

    def search(self, submap_id: int, keyframes: list[Keyframe], descriptors: np.ndarray | None,
               window: list[int], lg_order: list[int]) -> Localization:
        """Apply the mode's triggers to one submap over the given window of nodes."""
        mode = self.config.mode
        if mode == "lightglue":
            return self._lightglue_only(keyframes, lg_order, _Budget(self.config.lg_max_pairs))
        members = [self.map.nodes[n] for n in window]
        submaps = [s for group in members for s in group]
        sim = window_similarity(self.scorer, submap_id, descriptors, self.store, submaps, self.memo)
        lengths = np.array([self.store.length(s) for s in submaps], dtype=np.int64)
        columns = dict(zip(submaps, segment_offsets(lengths).tolist())) if submaps else {}
        budget = _Budget(self.config.lg_max_pairs)
        if mode == "voting":
            return self._voting(keyframes, sim, window, members, columns, budget)
        node_scores = max_per_node(topk_mean_per_submap(sim, lengths, self.config.top_k),
                                   np.array([len(g) for g in members]))
        verdict = vote(node_scores)
        candidates = [c.to_dict(window) for c in verdict.ranking[:NUM_CANDIDATES_RECORDED]]
        network_node = None
        if verdict.best is not None and verdict.score_l > self.th_sim:
            network_node = window[verdict.best]
        if mode == "full":
            order = [window[c.node] for c in verdict.ranking]
            if self.config.lg_max_nodes is not None:
                order = order[: self.config.lg_max_nodes]
            for node in order:
                count = self.verify(keyframes, node, sim, columns, budget)
                if count is not None:  # trigger a; preferred over trigger b when both fire
                    return Localization(node, "lightglue", verdict.score_l, count, candidates)
        if network_node is not None:
            return Localization(network_node, "network", verdict.score_l, None, candidates)
        return Localization(None, "none", verdict.score_l, None, candidates)

    def _lightglue_only(self, keyframes: list[Keyframe], order: list[int], budget: "_Budget") -> Localization:
        for node in order:
            count = self.verify(keyframes, node, budget=budget)
            if count is not None:
                return Localization(node, "lightglue", None, count)
        return Localization(None, "none")

    def _voting(self, keyframes: list[Keyframe], sim: np.ndarray, window: list[int], members: list[list[int]],
                columns: dict[int, int], budget: "_Budget") -> Localization:
        per_node = np.array([sum(self.store.length(s) for s in group) for group in members])
        ranking: list[Candidate] = voting_ranking(voting_scores(sim, per_node, self.th_sim))
        candidates = [c.to_dict(window) for c in ranking[:NUM_CANDIDATES_RECORDED]]
        best = ranking[0].score if ranking else None
        for candidate in ranking[: self.config.vote_candidates]:
            if candidate.score <= self.config.vote_threshold:
                break  # sorted: no later candidate has enough votes
            node = window[candidate.node]
            if self.matcher is None:
                return Localization(node, "network", best, None, candidates)
            count = self.verify(keyframes, node, sim, columns, budget)
            if count is not None:
                return Localization(node, "network", best, count, candidates)
        return Localization(None, "none", best, None, candidates)

    def verify(self, keyframes: list[Keyframe], node: int, sim: np.ndarray | None = None,
               columns: dict[int, int] | None = None, budget: "_Budget | None" = None) -> int | None:
        """LightGlue trigger against one node: the first image pair above th_LG, or None.

        With the window's similarities, pairs are tried most-similar first (same outcome when
        every pair is tried, fewer LightGlue calls before a success); ``budget`` caps the pairs
        tried for one submap across all its candidate nodes.
        """
        query_idx = sample_indices(len(keyframes), self.config.lg_images)
        pairs = [(q, s, j) for q in query_idx for s in self.map.nodes[node] for j in self._sampled.get(s, [])]
        if not pairs:
            return None
        if sim is not None and columns is not None:
            pairs.sort(key=lambda p: -float(sim[p[0], columns[p[1]] + p[2]]))
        if self.match_memo is None and sim is None and (budget is None or budget.left is None):
            queries = [keyframes[q] for q in query_idx]
            references = [self._keyframes[s][j] for s in self.map.nodes[node] for j in self._sampled.get(s, [])]
            found = self.matcher.first_match_above(queries, references, self.th_lg)
            return None if found is None else int(found[1])
        for q, s, j in pairs:
            if budget is not None and not budget.take():
                return None
            count = self._count(keyframes[q], self._keyframes[s][j])
            if count > self.th_lg:
                return count
        return None

    def _count(self, a: Keyframe, b: Keyframe) -> int:
        if self.match_memo is None:
            return int(self.matcher.count_matches(a, b))
        key = (str(a.image_path), str(b.image_path))
        count = self.match_memo.counts.get(key)
        if count is None:
            count = self.match_memo.counts[key] = int(self.matcher.count_matches(a, b))
        return count


class _Budget:
    """LightGlue pairs left for the current submap (None: unlimited)."""

    def __init__(self, pairs: int | None):
        self.left = pairs

    def take(self) -> bool:
        if self.left is None:
            return True
        if self.left <= 0:
            return False
        self.left -= 1
        return True
