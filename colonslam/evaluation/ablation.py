"""The paper's Table 1: every method variant on every labelled sequence, P/R and runtime.

Per-keyframe work (global descriptors, local features) is done once per sequence before any row
is timed and reported on its own line, so each row's runtime is the loop's own cost with warm
caches, comparable across rows. No pair result is shared between rows. ``ablation_into`` runs
the table into a folder: each row's map is saved there, and a rerun into the same folder scores
a row from its saved map when nothing the row depends on changed (``relevant``: its options;
``resolved``: the checkpoint's weights and threshold, the matcher's settings a profile resolves to).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

from colonslam.errors import MapError, OutputError, SequenceError, warn
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.evaluation.tables import TABLE1, AblationResult, Row, Variant, machine_description, to_csv, to_markdown
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import Sequence
from colonslam.io.paths import check_regular_file
from colonslam.topo.config import SLAMConfig, config_from_map
from colonslam.topo.map import Decision, TopologicalMap, load_map, save_map
from colonslam.topo.scoring import sample_indices
from colonslam.topo.slam import ColonSLAM, map_sequence


def variant_config(base: SLAMConfig, variant: Variant) -> SLAMConfig:
    return dataclasses.replace(base, mode=variant.mode, prior=variant.prior)


def warm_up(sequence: Sequence, scorers: list, matcher, lg_images: str) -> float:
    """Describe every keyframe with every scorer and extract the LightGlue images' features."""
    start = time.perf_counter()
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    for scorer in scorers:
        scorer.describe(keyframes)
    if matcher is not None:
        sampled = [s.keyframes[i] for s in sequence.submaps for i in sample_indices(len(s.keyframes), lg_images)]
        features = getattr(matcher, "features", None)
        if callable(features):
            features(sampled)
    return time.perf_counter() - start


def run_variant(sequence: Sequence, config: SLAMConfig, scorer, matcher,
                on_decision: Callable[[Decision], None] | None = None) -> tuple[TopologicalMap, list[float], float]:
    """One row's map, per-submap latencies (ms) and runtime (s): the sum of the submaps' times, which
    the saved map keeps too, so a row reused from its map reports the same runtime."""
    tmap = map_sequence(sequence, config, scorer, matcher, on_decision=on_decision)
    latencies = [d.elapsed_ms for d in tmap.decisions]
    return tmap, latencies, sum(latencies) / 1000.0


def row_from_map(variant: Variant, sequence: Sequence, tmap: TopologicalMap) -> Row:
    """A row rebuilt from a saved map: its decisions hold every per-submap time."""
    latencies = [d.elapsed_ms for d in tmap.decisions]
    return Row(variant, sequence.name, len(sequence), evaluate_nodes(tmap.nodes, sequence.labels),
               sum(latencies) / 1000.0, latencies, len(tmap.nodes))


def run_ablation(sequences: list[Sequence], base: SLAMConfig, models, variants=TABLE1,
                 on_row: Callable[[Row], None] | None = None,
                 on_map: Callable[[Variant, Sequence, TopologicalMap], None] | None = None,
                 reuse: Callable[[Variant, Sequence, SLAMConfig], TopologicalMap | None] | None = None,
                 warmup_known: dict[str, float] | None = None,
                 on_progress: Callable[[Variant, Sequence, int], None] | None = None) -> AblationResult:
    """``reuse`` may hand back a row's map already computed with the same configuration (the
    row is then scored, not re-run); ``warmup_known`` gives those sequences' extraction times.
    ``on_progress(variant, sequence, submaps)`` is told of every submap decided (a reused row:
    all of its submaps at once), for a progress display."""
    for sequence in sequences:
        if sequence.labels is None:
            raise SequenceError(sequence.root / "labels.txt", "the ablation needs ground-truth labels")
    rows: list[Row] = []
    warmup: dict[str, float] = {}
    needed = [variant_config(base, v) for v in variants]
    scorer_modes = sorted({c.scorer_mode for c in needed if c.scorer_mode})
    uses_matcher = any(c.uses_lightglue for c in needed)
    for sequence in sequences:
        saved = {v: reuse(v, sequence, c) if reuse is not None else None for v, c in zip(variants, needed)}
        if all(m is not None for m in saved.values()) and sequence.name in (warmup_known or {}):
            warmup[sequence.name] = warmup_known[sequence.name]
        else:
            scorers = [models.scorer(mode) for mode in scorer_modes]
            warmup[sequence.name] = warm_up(sequence, scorers, models.matcher() if uses_matcher else None,
                                            base.lg_images)
        for variant, config in zip(variants, needed):
            if saved[variant] is not None:
                row = row_from_map(variant, sequence, saved[variant])
                rows.append(row)
                if on_progress is not None:
                    on_progress(variant, sequence, len(sequence))
                if on_row is not None:
                    on_row(row)
                continue
            scorer, matcher = models.for_config(config)
            tick = (lambda d, v=variant, q=sequence: on_progress(v, q, 1)) if on_progress is not None else None
            tmap, latencies, runtime = run_variant(sequence, config, scorer, matcher, on_decision=tick)
            row = Row(variant, sequence.name, len(sequence), evaluate_nodes(tmap.nodes, sequence.labels),
                      runtime, latencies, len(tmap.nodes))
            rows.append(row)
            if on_map is not None:
                on_map(variant, sequence, tmap)
            if on_row is not None:
                on_row(row)
    return AblationResult(rows, [s.name for s in sequences], list(variants), warmup)


# Parameters a row without a place scorer / without LightGlue does not depend on.
SCORER_FIELDS = {"th_sim", "top_k", "score_rule", "coverage_fraction", "checkpoint", "covisibility_filter", "covisibility_threshold",
                 "vote_threshold", "vote_candidates", "vote_lightglue"}
MATCHER_FIELDS = {"th_lg", "lg_images", "lg_max_nodes", "lg_max_pairs", "matcher", "max_keypoints", "profile",
                  "max_image_side", "prefilter", "lg_adaptive", "lg_min_pairs", "lg_max_screened"}
# ... and those that need both: a scorer ranking the pairs LightGlue is given (not LightGlue alone).
RANKED_FIELDS = {"lg_max_screened"}


# What a run resolves beyond its options (map.json keeps it): the models' identities and the
# thresholds and budgets actually used. A changed checkpoint or profile default shows only here.
SCORER_USED = ("scorer", "scorer_id", "th_sim_used")
MATCHER_USED = ("matcher_used", "th_lg_used", "lg_max_pairs_used", "lg_min_pairs_used", "lg_max_screened_used",
                "matcher_settings")


def relevant(config: SLAMConfig) -> dict:
    """The parameters a row's result depends on (caches and map-reuse settings never matter)."""
    ignore = {"cache_dir", "lost_after"}
    ignore |= set() if config.scorer_mode else SCORER_FIELDS
    ignore |= set() if config.uses_lightglue else MATCHER_FIELDS
    ignore |= set() if config.uses_lightglue and config.scorer_mode else RANKED_FIELDS
    return {k: v for k, v in dataclasses.asdict(config).items() if k not in ignore}


def resolved(config: SLAMConfig, models) -> dict:
    """What a row of ``config`` would record with ``models`` beyond its options (``*_USED``)."""
    scorer, matcher = models.for_config(config)
    recorded = ColonSLAM(config, scorer, matcher).recorded_config()
    keys = (SCORER_USED if config.scorer_mode else ()) + (MATCHER_USED if config.uses_lightglue else ())
    return {k: recorded.get(k) for k in keys}


def saved_row(folder: Path, sequence: Sequence, config: SLAMConfig, models=None) -> TopologicalMap | None:
    """The map saved in ``folder`` when it was built from ``sequence`` with the same relevant
    parameters as ``config`` and, given ``models``, the same models, thresholds and budgets
    (``resolved``; only worked out once the options match), else None. A map that does not record
    them, or one of the options the row depends on (an older version's), is run again."""
    if not (folder / "map.json").exists():
        return None
    try:
        tmap = load_map(folder)
    except MapError:
        return None
    same = (tmap.sequence_root == Path(sequence.root).resolve() and tmap.num_submaps == len(sequence)
            and set(relevant(config)) <= set(tmap.config)
            and relevant(config_from_map(tmap.config)) == relevant(config)
            and (models is None
                 or all(_same_json(tmap.config.get(k), v) for k, v in resolved(config, models).items())))
    return tmap if same else None


def _same_json(recorded, value) -> bool:
    """Equal once both went through JSON (tuples are lists there)."""
    return json.loads(json.dumps(recorded, default=str)) == json.loads(json.dumps(value, default=str))


def read_warmup(path: Path) -> dict:
    """Warm-up times already recorded in this folder; a damaged file only loses them."""
    check_regular_file(path, OutputError, "warm-up record")
    try:
        known = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        known = None
    if not isinstance(known, dict) or not all(isinstance(v, (int, float)) for v in known.values()):
        warn(path, "unreadable; the warm-up times it held are measured again")
        return {}
    return known


def unique_names(sequences: list[Sequence]) -> None:
    """Two sequences with one name would share a column: number them."""
    names = [s.name for s in sequences]
    if len(set(names)) != len(names):
        for i, s in enumerate(sequences):
            s.name = f"{s.name}#{i}"


def ablation_into(out: str | Path, sequences: list[Sequence], base: SLAMConfig, models,
                  runner: Callable[..., AblationResult] = run_ablation, on_row: Callable[[Row], None] | None = None,
                  on_reused: Callable[[Variant, Sequence, Path], None] | None = None,
                  variants: tuple[Variant, ...] = TABLE1) -> AblationResult:
    """``colonslam evaluate --ablation``: the table into ``out`` (``ablation.csv``, ``ablation.md``,
    ``maps/<sequence>/<row>/``, ``fig3_<sequence>.png``, ``warmup.json``).

    ``runner`` has ``run_ablation``'s signature (the batch executor's parallel version fits) and
    gets ``variants``: the rows to compute (the saved maps of other rows stay in ``maps/``).
    """
    out = Path(out)
    unique_names(sequences)
    warmup_file = out / "warmup.json"
    known = read_warmup(warmup_file)

    def on_map(variant: Variant, sequence: Sequence, tmap: TopologicalMap) -> None:
        save_map(tmap, out / "maps" / sequence.name / variant.key)
        if variant.mode == "full":
            from colonslam.evaluation.figures import plot_chain_and_graph

            plot_chain_and_graph(tmap, out / f"fig3_{sequence.name}.png",
                                 evaluate_nodes(tmap.nodes, sequence.labels), title=f"{sequence.name} · full")

    def reuse(variant: Variant, sequence: Sequence, config: SLAMConfig) -> TopologicalMap | None:
        folder = out / "maps" / sequence.name / variant.key
        tmap = saved_row(folder, sequence, config, models)
        if tmap is not None and on_reused is not None:
            on_reused(variant, sequence, folder)
        return tmap

    result = runner(sequences, base, models, on_row=on_row, on_map=on_map, reuse=reuse, warmup_known=known,
                    variants=variants)
    atomic_write_text(warmup_file, json.dumps(known | result.warmup_s, indent=1) + "\n")
    atomic_write_text(out / "ablation.csv", to_csv(result))
    atomic_write_text(out / "ablation.md", to_markdown(result, machine_description()))
    return result
