"""The ColonSLAM loop (docs/algorithm.md): each incoming submap is localized in a node or starts one.

Online by construction: ``ColonSLAM(config).process(submap)`` decides one submap with what the
map holds so far and returns the ``Decision`` it applied; ``run`` is the loop over a sequence
that every caller (``colonslam run``, the ablation, the threshold sweep) shares. Descriptors of
each keyframe are computed once (the scorer caches them by image; the map keeps its own matrix),
so a submap costs one batched similarity call over its search window plus LightGlue on the
network's best candidates, stopping at the first success. The rules themselves are in
``topo/rules.py``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from itertools import takewhile

import numpy as np

from colonslam.config import to_dict
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.model import Keyframe, Sequence, Submap
from colonslam.memory import release_free_memory
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap
from colonslam.topo.rules import (
    Window,
    majority_agrees,
    member_scores,
    score_l,
    search_window,
    trigger_a_confirmed,
    trigger_b,
)
from colonslam.topo.scoring import largest_covisible_set, sample_indices, segment_offsets, voting_ranking, voting_scores
from colonslam.topo.settings import Settings, resolve
from colonslam.topo.store import DescriptorStore, MatchMemo, SimilarityMemo, window_similarity

NUM_CANDIDATES_RECORDED = 5
# Default for ``scorer`` / ``matcher``: load what the mode needs, so ``ColonSLAM(config)`` alone is
# the online API. An explicit None stays an error when the mode needs the model.
LOAD = object()


@dataclass
class Localization:
    """Outcome of searching one submap in a window of the map."""

    node: int | None  # node id, None when neither trigger fired
    trigger: str  # "lightglue" | "network" | "none"
    score_l: float | None = None
    lg_matches: int | None = None
    candidates: list[dict] = field(default_factory=list)

    def decision(self, submap: int, window: Window, previous: int | None, *, new_node: bool,
                 adds_edge: bool = True) -> Decision:
        return Decision(submap=submap, node=self.node, new_node=new_node, trigger=self.trigger,
                        score_l=self.score_l, lg_matches=self.lg_matches, window=window.nodes,
                        candidates=self.candidates, previous_position=previous, adds_edge=adds_edge)


class ColonSLAM:
    """The loop over one map. ``config`` is a resolved ``Settings`` or a SLAMConfig, resolved here by
    the same function (``topo.settings.resolve``); ``scorer`` and ``matcher`` default to the models
    those settings name (a scorer handed in binds th_sim when the options leave it to calibration)."""

    def __init__(self, config: Settings | SLAMConfig | None = None, scorer=LOAD, matcher=LOAD, *,
                 memo: SimilarityMemo | None = None, match_memo: MatchMemo | None = None,
                 tmap: TopologicalMap | None = None):
        # a scorer handed in brings its own calibration; a loaded one is the checkpoint's, as resolved
        self.settings = resolve(config, scorer=None if scorer is LOAD else scorer)
        self.config = self.settings.loop
        if scorer is LOAD or matcher is LOAD:
            from colonslam.topo.models import Models

            models = Models(self.settings)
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
        self.th_sim = self.config.th_sim  # a number wherever the network is used (topo.settings)
        self.th_lg = self.config.th_lg
        self.lg_max_pairs = self.settings.lg_max_pairs
        self.lg_max_screened = self.settings.lg_max_screened
        self.lg_min_pairs = self.config.lg_min_pairs
        self.acceptance = self.settings.acceptance
        self.place_th = self.config.place_th
        self.map = tmap if tmap is not None else TopologicalMap(config=self.recorded_config())
        self.store = DescriptorStore()
        self.memo = memo
        self.match_memo = match_memo
        self._keyframes: dict[int, list[Keyframe]] = {}  # per map submap: its kept keyframes
        self._sampled: dict[int, list[int]] = {}  # per map submap: which of them LightGlue tries

    def recorded_config(self) -> dict:
        """Every parameter of the run, with the thresholds actually used (what map.json keeps)."""
        recorded = to_dict(self.settings.requested)
        recorded["th_sim_used"] = self.th_sim
        recorded["scorer"] = getattr(self.scorer, "name", None)
        recorded["scorer_id"] = getattr(self.scorer, "identity", None)
        recorded["matcher_used"] = getattr(self.matcher, "name", None)
        recorded["th_lg_used"] = self.th_lg if self.matcher is not None else None
        recorded["lg_max_pairs_used"] = self.lg_max_pairs if self.matcher is not None else None
        recorded["lg_min_pairs_used"] = self.lg_min_pairs if self.matcher is not None else None
        recorded["lg_max_screened_used"] = self.lg_max_screened if self.matcher is not None else None
        recorded["acceptance_used"] = self.acceptance
        recorded["place_th_used"] = self.place_th if self.acceptance == "majority" else None
        recorded["device_used"] = str(_device_of(self.scorer, self.matcher))
        settings = getattr(self.matcher, "settings", None)
        if callable(settings):  # the matcher's own, and the budgets its profile gave the loop
            m = self.settings.matcher
            recorded["matcher_settings"] = {**settings(), "max_pairs": m.max_pairs, "min_pairs": m.min_pairs}
        return recorded

    # --- the online API
    def process(self, submap: Submap) -> Decision:
        start, start_cpu = time.perf_counter(), time.process_time()
        keyframes, descriptors = self.admit(submap)
        previous = self.map.position
        if previous is None:
            decision = Decision(submap=submap.id, node=None, new_node=True, trigger="first")
        else:
            window = search_window(self.map, previous, self.config.m if self.config.prior else None)
            found = self.search(submap.id, keyframes, descriptors, window)
            decision = found.decision(submap.id, window, previous, new_node=found.node is None)
        self.map.apply(decision)
        self.remember(submap.id, keyframes, descriptors)
        release_free_memory()  # a long run's resident size follows what the map holds, not the heap's leftovers
        decision.elapsed_ms = (time.perf_counter() - start) * 1000.0
        decision.cpu_ms = (time.process_time() - start_cpu) * 1000.0
        return decision

    def run(self, submaps: Iterable[Submap], on_decision: Callable[[Decision], None] | None = None
            ) -> TopologicalMap:
        """The loop over submaps, in order (``on_decision`` sees each decision as it is made)."""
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
            keep = largest_covisible_set(np.asarray(self.scorer.similarity(descriptors, descriptors)),
                                         self.config.covisibility_threshold)
            keyframes = [keyframes[i] for i in keep]
            descriptors = descriptors[keep]
        return keyframes, descriptors

    def remember(self, submap_id: int, keyframes: list[Keyframe], descriptors: np.ndarray | None) -> None:
        if descriptors is not None:
            self.store.add(submap_id, descriptors)
        if self.matcher is not None:
            self._keyframes[submap_id] = keyframes
            self._sampled[submap_id] = sample_indices(len(keyframes), self.config.lg_images)

    def search(self, submap_id: int, keyframes: list[Keyframe], descriptors: np.ndarray | None,
               window: Window) -> Localization:
        """Apply the mode's triggers to one submap over the given window of nodes.

        With ``acceptance="majority"`` a node a trigger names must also pass ``place_check``; a
        node that fails it is passed over (LightGlue's: the network's candidates are tried next).
        """
        mode = self.config.mode
        if mode == "lightglue":
            found = self.lightglue(keyframes, window.lightglue_order,
                                   accept=lambda node, member: self.place_check(node, keyframes, {member}))
            return Localization(None, "none") if found is None else Localization(found[0], "lightglue", None, found[1])
        members = [self.map.nodes[n] for n in window.nodes]
        submaps = [s for group in members for s in group]
        sim = window_similarity(self.scorer, submap_id, descriptors, self.store, submaps, self.memo)
        lengths = [self.store.length(s) for s in submaps]
        columns = dict(zip(submaps, segment_offsets(np.array(lengths, np.int64)).tolist())) if submaps else {}
        if mode == "voting":
            return self._voting(keyframes, sim, window, members, columns)
        verdict = score_l(sim, lengths, [len(g) for g in members], self.config.top_k, self.config.score_rule,
                          self.config.coverage_fraction)
        candidates = [c.to_dict(window.nodes) for c in verdict.ranking[:NUM_CANDIDATES_RECORDED]]
        # each submap's own score_L, for the place check only (the paper's rule never asks for it)
        scores = (dict(zip(submaps, member_scores(sim, lengths, self.config.top_k).tolist()))
                  if submaps and self.acceptance == "majority" else {})
        if mode == "full":  # trigger a first: preferred over trigger b when both fire
            order = [window.nodes[c.node] for c in verdict.ranking][: self.config.lg_max_nodes]

            def accept(node: int, member: int) -> bool:
                return self.place_check(node, keyframes, {member}, scores, sim, columns)
            passes = [{}]
            if self.in_band(verdict.score_l):  # L unsure: a second pass over the next most similar pairs
                passes.append({"skip": self.lg_max_pairs, "budget": self.config.band_pairs})
            for extra in passes:
                found = self.lightglue(keyframes, order, sim, columns, accept=accept, **extra)
                if found is not None:
                    return Localization(found[0], "lightglue", verdict.score_l, found[1], candidates)
        if trigger_b(verdict.score_l, self.th_sim):
            if self.acceptance == "best":
                return Localization(window.nodes[verdict.best], "network", verdict.score_l, None, candidates)
            for candidate in verdict.ranking:  # best first: the first that fires and most of whose members agree
                if not trigger_b(candidate.score, self.th_sim):
                    break
                node = window.nodes[candidate.node]
                if self.place_check(node, keyframes, set(), scores, sim, columns):
                    return Localization(node, "network", verdict.score_l, None, candidates)
        return Localization(None, "none", verdict.score_l, None, candidates)

    def in_band(self, score: float | None) -> bool:
        """score_L just below th_sim, where the band's extra LightGlue pairs are spent."""
        band = self.config.lg_band
        return bool(band) and score is not None and self.th_sim is not None and self.th_sim - band < score <= self.th_sim

    def place_check(self, node: int, keyframes: list[Keyframe], confirmed: set[int],
                    scores: dict[int, float] | None = None, sim: np.ndarray | None = None,
                    columns: dict[int, int] | None = None) -> bool:
        """Does the submap agree with most of the node's submaps (always True with acceptance "best")?

        A member agrees when a trigger already matched it (``confirmed``), when its score_L
        (``scores``) exceeds place_th, or when LightGlue passes th_LG on one of its ``check_pairs``
        most similar image pairs (without similarities: first/middle/last pairs in order). This is
        the rule the evaluation applies to the map, so a wrong merge is refused where it would count.
        """
        if self.acceptance == "best":
            return True
        scores = scores or {}
        # cheap answers first, then LightGlue on the most similar members, so its pairs are spent last
        members = sorted(self.map.nodes[node], key=lambda m: (m not in confirmed, -scores.get(m, 0.0)))

        def agrees(member: int) -> bool:
            if member in confirmed:
                return True
            if member in scores and self.place_th is not None and scores[member] > self.place_th:
                return True
            return self.matcher is not None and self._member_matches(member, keyframes, sim, columns)

        return majority_agrees(members, agrees)

    def _member_matches(self, member: int, keyframes: list[Keyframe], sim: np.ndarray | None,
                        columns: dict[int, int] | None) -> bool:
        budget = self.config.check_pairs
        if budget <= 0:
            return False
        theirs = self._keyframes[member]
        if sim is not None and columns is not None and member in columns:
            block = sim[:, columns[member]:columns[member] + len(theirs)]
            flat = np.argsort(-block, axis=None, kind="stable")[:budget]
            pairs = [(int(q), int(j)) for q, j in zip(*np.unravel_index(flat, block.shape))]
        else:
            mine = sample_indices(len(keyframes), self.config.lg_images)
            pairs = [(q, j) for q, j in zip(mine, self._sampled[member])][:budget]
        count = self._pair_counter([(keyframes[q], theirs[j]) for q, j in pairs])
        return any(count(keyframes[q], theirs[j]) > self.th_lg for q, j in pairs)

    def _voting(self, keyframes: list[Keyframe], sim: np.ndarray, window: Window, members: list[list[int]],
                columns: dict[int, int]) -> Localization:
        """The public code's rule: nodes with enough votes, best first, each verified by LightGlue."""
        per_node = np.array([sum(self.store.length(s) for s in group) for group in members])
        ranking = voting_ranking(voting_scores(sim, per_node, self.th_sim))
        candidates = [c.to_dict(window.nodes) for c in ranking[:NUM_CANDIDATES_RECORDED]]
        best = ranking[0].score if ranking else None
        eligible = [window.nodes[c.node] for c in takewhile(lambda c: c.score > self.config.vote_threshold,
                                                              ranking[: self.config.vote_candidates])]
        if eligible and self.matcher is None:
            return Localization(eligible[0], "network", best, None, candidates)
        found = self.lightglue(keyframes, eligible, sim, columns) if eligible else None
        if found is not None:
            return Localization(found[0], "network", best, found[1], candidates)
        return Localization(None, "none", best, None, candidates)

    def lightglue(self, keyframes: list[Keyframe], nodes: list[int], sim: np.ndarray | None = None,
                  columns: dict[int, int] | None = None, accept: Callable[[int, int], bool] | None = None,
                  skip: int | None = None, budget: int | None = None) -> tuple[int, int] | None:
        """Trigger a over candidate nodes in order: (node, match count) of the first success, or None.

        Each node contributes its image pairs (the sampled images of the submap against those of
        the node's submaps), most similar first when the window's similarities are given; at most
        ``lg_max_pairs`` pairs are tried for one submap over all its candidate nodes (the config's,
        else the matcher profile's budget). The pre-filter, when the matcher has one on, drops the
        pairs that cannot pass th_LG and ranks the rest within each node before the budget applies.
        With ``lg_min_pairs`` > 1 a node needs that many pairs over th_LG (``trigger_a_confirmed``):
        a node with one passing pair gets up to ``lg_max_pairs`` more of its own pairs to show it.
        Given similarities, only the ``lg_max_screened`` most similar pairs of the whole window are
        candidates at all: a window holding most of the map would otherwise cost a screen of every
        image pair in it (their order stays: node by node, most similar first).
        """
        query_idx = sample_indices(len(keyframes), self.config.lg_images)
        ranked = sim is not None and columns is not None
        pairs: list[tuple[int, int, int, int]] = []  # (node, query keyframe, map submap, its keyframe)
        similarity: list[float] = []  # of each pair, when ranked
        for node in nodes:
            mine = [(node, q, s, j) for q in query_idx for s in self.map.nodes[node] for j in self._sampled[s]]
            if ranked:  # most similar first (stable: ties keep their order)
                scores = [float(sim[q, columns[s] + j]) for _, q, s, j in mine]
                order = sorted(range(len(mine)), key=lambda k: -scores[k])
                mine = [mine[k] for k in order]
                similarity += [scores[k] for k in order]
            pairs += mine
        if ranked and self.lg_max_screened and len(pairs) > self.lg_max_screened:
            chosen = np.sort(np.argsort(-np.asarray(similarity), kind="stable")[: self.lg_max_screened])
            pairs = [pairs[n] for n in chosen]
        images = [(keyframes[q], self._keyframes[s][j]) for _, q, s, j in pairs]
        screen = getattr(self.matcher, "screen_pairs", None)
        if screen is not None and images:  # the pre-filter: only pairs that can still pass, best first per node
            rank = {node: k for k, node in enumerate(nodes)}
            kept = sorted(screen(images, self.th_lg), key=lambda n: rank[pairs[n][0]])
            pairs, images = [pairs[n] for n in kept], [images[n] for n in kept]
        # one pair over th_LG (min_pairs 1, the paper's rule) reaches only the budget's pairs; more pairs
        # per node may reach beyond it, for a node that already has one
        if skip:
            pairs, images = pairs[skip:], images[skip:]
        limit = self.lg_max_pairs if budget is None else budget
        reach = images if self.lg_min_pairs > 1 else images[:limit]
        check = None if accept is None else (lambda index: accept(pairs[index][0], pairs[index][2]))
        found = trigger_a_confirmed(images, [p[0] for p in pairs], self._pair_counter(reach), self.th_lg,
                                    self.lg_min_pairs, limit, check)
        return None if found is None else (pairs[found[0]][0], found[1])

    def _pair_counter(self, images: list[tuple[Keyframe, Keyframe]]) -> Callable[[Keyframe, Keyframe], int]:
        """The match count trigger a asks for, pair by pair in order.

        Through the memo when there is one; otherwise, when the matcher takes several pairs at once
        (a GPU batch, or one pair per CPU worker), the pairs ahead in the list are matched together
        as the trigger reaches them. A count asked for is the same either way; the pairs matched
        ahead and never asked for cost time, not decisions.
        """
        if self.match_memo is not None:
            return self.match_memo.counter(self.matcher)
        step = getattr(self.matcher, "pairs_at_once", 1)
        if step <= 1 or not hasattr(self.matcher, "count_batch"):
            return self.matcher.count_matches
        keys = [(str(a.image_path), str(b.image_path)) for a, b in images]
        position = {key: k for k, key in reversed(list(enumerate(keys)))}
        ahead: dict[tuple[str, str], int] = {}

        def count(a: Keyframe, b: Keyframe) -> int:
            key = (str(a.image_path), str(b.image_path))
            if key not in ahead:
                start = position.get(key)
                chunk = images[start:start + step] if start is not None else [(a, b)]
                ahead.update(zip(keys[start:start + step] if start is not None else [key],
                                 self.matcher.count_batch(chunk)))
            return ahead[key]
        return count


def map_sequence(sequence: Sequence, config: Settings | SLAMConfig, scorer=LOAD, matcher=LOAD, *,
                 memo: SimilarityMemo | None = None, match_memo: MatchMemo | None = None,
                 on_decision: Callable[[Decision], None] | None = None) -> TopologicalMap:
    """The topological map of a whole sequence (the map records the sequence it was built from)."""
    tmap = ColonSLAM(config, scorer, matcher, memo=memo, match_memo=match_memo).run(sequence.submaps, on_decision)
    tmap.sequence_root = sequence.root
    return tmap


def _device_of(*models) -> str:
    """The device the loaded models run on ("cpu" for models that do not say, such as test fakes)."""
    for model in models:
        device = getattr(model, "device", None)
        if device is not None:
            return str(device)
    return "cpu"
