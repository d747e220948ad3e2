"""Loading the place scorer and the matcher a configuration asks for, each once per process.

The features package owns the models; this module only picks which ones a mode needs, so that
an ablation over seven variants loads the network, the retrieval baseline and LightGlue once
and shares their per-keyframe caches across all rows.
"""

from __future__ import annotations

import dataclasses

from colonslam.topo.config import SLAMConfig


class Models:
    def __init__(self, config: SLAMConfig):
        self.checkpoint = config.checkpoint
        self.cache_dir = config.cache_dir
        self.matcher_name = config.matcher
        self.max_keypoints = config.max_keypoints
        self._scorers: dict[str, object] = {}
        self._matcher = None

    def scorer(self, mode: str):
        if mode not in self._scorers:
            from colonslam.features.checkpoint import load_scorer

            self._scorers[mode] = load_scorer(mode=mode, checkpoint=self.checkpoint, cache_dir=self.cache_dir)
        return self._scorers[mode]

    def matcher(self):
        if self._matcher is None:
            from colonslam.features.matching import MatcherConfig, load_matcher

            config = MatcherConfig()
            if self.max_keypoints is not None:
                config = dataclasses.replace(config, extractor=dataclasses.replace(
                    config.extractor, max_keypoints=self.max_keypoints))
            self._matcher = load_matcher(self.matcher_name, config, cache_dir=self.cache_dir)
        return self._matcher

    def for_config(self, config: SLAMConfig):
        """(scorer or None, matcher or None) for the config's mode."""
        scorer = self.scorer(config.scorer_mode) if config.scorer_mode else None
        matcher = self.matcher() if config.uses_lightglue else None
        return scorer, matcher
