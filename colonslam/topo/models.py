"""Loading the place scorer and the matcher a configuration asks for, each once per process.

The features package owns the models; this module only picks which ones a mode needs, so that
an ablation over seven variants loads the network, the retrieval baseline and LightGlue once
and shares their per-keyframe caches across all rows. The device and the matcher's settings are
those of the run's resolved settings (``topo.settings``), so a run can say which it used.
"""

from __future__ import annotations

from colonslam.topo.config import SLAMConfig
from colonslam.topo.settings import Settings, resolve


class Models:
    def __init__(self, config: Settings | SLAMConfig):
        resolved = resolve(config)
        self.checkpoint = resolved.loop.checkpoint
        self.acceptance = resolved.loop.acceptance  # picks the scorer's calibration (network@best, ...)
        self.cache_dir = resolved.loop.cache_dir
        self.device = resolved.device
        self.settings = resolved.matcher
        self._scorers: dict[str, object] = {}
        self._matcher = None

    def scorer(self, mode: str):
        if mode not in self._scorers:
            from colonslam.features.checkpoint import load_scorer

            self._scorers[mode] = load_scorer(mode=mode, checkpoint=self.checkpoint, cache_dir=self.cache_dir,
                                              device=self.device, acceptance=self.acceptance)
        return self._scorers[mode]

    def matcher(self):
        if self._matcher is None:
            from colonslam.features.matching import load_matcher

            self._matcher = load_matcher(self.settings.matcher, self.settings.config, cache_dir=self.cache_dir,
                                         device=self.device)
        return self._matcher

    def for_config(self, config: Settings | SLAMConfig):
        """(scorer or None, matcher or None) for the config's mode."""
        scorer = self.scorer(config.scorer_mode) if config.scorer_mode else None
        matcher = self.matcher() if config.uses_lightglue else None
        return scorer, matcher

    def describe(self, config: Settings | SLAMConfig) -> str:
        """One line for the console: the device, and the matcher settings when the mode uses LightGlue."""
        from colonslam.features.device import describe_device

        line = f"device {describe_device(self.device)}"
        if config.uses_lightglue:
            line = f"{line}; {self.settings.describe()}"
        requested = config.requested if isinstance(config, Settings) else config
        if config.uses_network and config.score_rule != "votes" and requested.th_sim is None:
            line += (f"; score_rule {config.score_rule} with the checkpoint's th_sim, which was calibrated for the "
                     "vote: sweep it (colonslam evaluate --sweep SEQ --set score_rule=...)")
        return line


# Models loaded in this process, reused by every later task the process runs (one per worker).
_MODELS: dict[tuple, object] = {}
_LOADED: set[tuple] = set()


def _model_key(config: SLAMConfig) -> tuple:
    return (config.checkpoint, config.cache_dir, config.device, config.profile, config.matcher, config.max_keypoints,
            config.max_image_side, config.prefilter, config.lg_adaptive)


def process_models(config: Settings | SLAMConfig):
    """This process's ``Models`` for the config's model settings (each model loads on first use)."""
    options = config.loop if isinstance(config, Settings) else config  # ``Settings.matcher`` is the matcher's settings
    key = _model_key(options)
    return _MODELS[key] if key in _MODELS else _MODELS.setdefault(key, Models(config))


def worker_models(config: Settings | SLAMConfig):
    """(scorer, matcher, loaded_now) for the config, loading each model once per process."""
    models = process_models(config)
    options = config.loop if isinstance(config, Settings) else config
    need = (*_model_key(options), options.scorer_mode, options.uses_lightglue)
    loaded_now = need not in _LOADED
    scorer, matcher = models.for_config(config)
    _LOADED.add(need)
    return scorer, matcher, loaded_now
