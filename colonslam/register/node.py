"""A node's members placed in its first submap's frame, directly or through members already placed.

Members are tried in the order they joined the node. Each is matched against the reference
first; when that fails (two submaps of a place need not overlap, only each overlap a third), it
is matched against other members already placed, most mutual neighbours first, and its transform
is composed through theirs. Passes repeat while they place someone, so a member placed late can
still carry one tried earlier. A member nothing places stays in its own frame with the reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from colonslam.io.model import Sequence
from colonslam.register.model import NodeRegistration, SubmapPlacement, compose
from colonslam.register.pair import (
    FeatureMatcher,
    PairEstimate,
    RegisterConfig,
    Screens,
    best_turn,
    estimate_pair,
    usable,
)
from colonslam.register.store import RegistrationFile


def register_node(node: int, members: list[int], sequence: Sequence, matcher: FeatureMatcher,
                  config: RegisterConfig | None = None) -> NodeRegistration:
    config = config or RegisterConfig()
    reference = members[0]
    placements: dict[int, SubmapPlacement] = {reference: SubmapPlacement.identity(reference, "reference",
                                                                                   registered=True)}
    if len(members) == 1:
        return NodeRegistration(node, reference, list(members), placements)
    camera = sequence.camera
    reason = usable(sequence[reference], camera)
    if reason is not None:
        for s in members[1:]:
            placements[s] = SubmapPlacement.identity(s, f"the reference submap {reference} cannot be registered "
                                                        f"to: {reason.replace('the submap', 'it')}")
        return NodeRegistration(node, reference, list(members), placements)
    screens = Screens(matcher, config)
    tried: dict[tuple[int, int], PairEstimate] = {}
    turned: dict[int, set[int]] = {}  # per submap, the members its turned images were fitted against
    failed_turns: dict[int, list[str]] = {}
    pending = []
    for s in members[1:]:
        reason = usable(sequence[s], camera)
        if reason is None:
            pending.append(s)
        else:
            placements[s] = SubmapPlacement.identity(s, reason)
    progress = True
    while pending and progress:
        progress = False
        for s in list(pending):
            placed = [m for m in members if m in placements and placements[m].registered]
            untried = [m for m in placed if (s, m) not in tried]
            if not untried:
                continue
            budget = config.max_tries - sum(1 for (a, _) in tried if a == s)
            if budget <= 0:
                continue
            first = [reference] if reference in untried else []
            rest = [m for m in untried if m != reference]
            rest.sort(key=lambda m: -int(screens.screen(sequence[s], sequence[m]).max(initial=0)))
            estimate = None
            for target in (first + rest)[:budget]:
                estimate = estimate_pair(sequence[s], sequence[target], camera, matcher, config, screens)
                tried[(s, target)] = estimate
                if estimate.ok:
                    break
            if (estimate is None or not estimate.ok) and config.turns and screens.can_turn():
                estimate = _turned(s, placed, sequence, camera, matcher, config, screens, turned)
                if estimate is not None and not estimate.ok:
                    failed_turns.setdefault(s, []).append(estimate.note)
            if estimate is not None and estimate.ok:
                placements[s] = _placed(s, estimate, placements[estimate.target], estimate.target == reference)
                pending.remove(s)
                progress = True
    for s in pending:
        placements[s] = SubmapPlacement.identity(s, _failure(s, tried, failed_turns.get(s, [])))
    return NodeRegistration(node, reference, list(members), {s: placements[s] for s in members})


def _turned(s: int, placed: list[int], sequence: Sequence, camera, matcher: FeatureMatcher, config: RegisterConfig,
            screens: Screens, turned: dict[int, set[int]]) -> PairEstimate | None:
    """One fit of the submap's turned images, against the placed member whose screen promises most
    (the upright images having failed against those tried): a rolled revisit costs one more fit."""
    targets = [sequence[m] for m in placed if m not in turned.setdefault(s, set())]
    if not targets:
        return None
    choice = best_turn(sequence[s], targets, screens, config)
    if choice is None:
        return None
    target, k = choice
    turned[s].add(target.id)
    return estimate_pair(sequence[s], target, camera, matcher, config, screens, turns=k)


def _placed(submap: int, estimate: PairEstimate, via: SubmapPlacement, direct: bool) -> SubmapPlacement:
    pair = SubmapPlacement(submap, True, estimate.scale, estimate.rotation, estimate.translation)
    scale, rotation, translation = compose(via, pair)
    return SubmapPlacement(submap=submap, registered=True, scale=scale, rotation=rotation, translation=translation,
                           inliers=estimate.inliers, residual=estimate.residual,
                           note=estimate.note if direct else f"{estimate.note}, placed through it",
                           via=None if direct else estimate.target)


def _failure(submap: int, tried: dict[tuple[int, int], PairEstimate], turned: list[str]) -> str:
    notes = [e.note for (s, _), e in tried.items() if s == submap] + turned
    if not notes:
        return "no member of the node was placed that it could be matched against"
    return "not registered: " + "; ".join(notes)


@dataclass
class MapRegistration:
    """The registrations of a map's nodes; how many nodes of several submaps were reused or computed, and the time."""

    registrations: dict[int, NodeRegistration]
    reused: int
    computed: int
    seconds: float


def register_nodes(nodes: list[list[int]], sequence: Sequence, matcher: FeatureMatcher | Callable[[], FeatureMatcher],
                   config: RegisterConfig | None = None, previous: RegistrationFile | None = None,
                   settings: dict | None = None) -> MapRegistration:
    """Every node registered, reusing ``previous`` for a node with the same members when the settings match.

    ``matcher`` may be a factory, called only if some node has to be computed (loading LightGlue
    costs seconds; a map whose nodes are all reused never pays it).
    """
    config = config or RegisterConfig()
    start = time.perf_counter()
    old: dict[tuple[int, ...], NodeRegistration] = {}
    if previous is not None and previous.settings == (settings or {}):
        old = {tuple(r.members): r for r in previous.registrations.values()}
    regs: dict[int, NodeRegistration] = {}
    reused = computed = 0
    loaded = None
    for node, members in enumerate(nodes):
        found = old.get(tuple(members))
        if found is not None:
            regs[node] = NodeRegistration(node, found.reference, list(found.members), dict(found.placements))
            reused += len(members) > 1
            continue
        if len(members) > 1 and loaded is None:
            loaded = matcher() if callable(matcher) and not hasattr(matcher, "features") else matcher
        regs[node] = register_node(node, members, sequence, loaded, config)
        computed += len(members) > 1
    return MapRegistration(regs, reused, computed, time.perf_counter() - start)

