"""A run's settings, resolved once: the options as asked for, and what each of them comes to.

``SLAMConfig`` holds what a user asked for, where None means "not given: the profile decides".
``resolve_settings`` (config file, ``--set``, profile, device) and ``resolve`` (an already built
SLAMConfig) turn it into a frozen ``Settings``: the device, the matcher profile's choices and every
pair budget filled in, so that ``ColonSLAM``, the models it loads and the map's record all read
the same values and no later stage picks a default of its own.

th_sim, when not given, is the calibrated threshold of the scorer the run uses. That scorer is the
checkpoint's, whose thresholds are read from the file without building the network, so a mode that
uses the network resolves th_sim, and place_th and covisibility_threshold which follow it, to
numbers here. A scorer handed to the loop instead of loaded (a test's table, the ground-truth
oracle) brings its own calibration: ``resolve(config, scorer=...)`` binds that one.

``requested`` keeps the options as given, because map.json records them so (a later localization
pins only what the map left to its profile, ``config_for_reuse``; th_sim_used says what was used).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from colonslam.topo.config import SLAMConfig, resolved_acceptance, slam_config

if TYPE_CHECKING:
    import torch

    from colonslam.features.presets import MatcherSettings


@dataclass(frozen=True)
class Settings:
    """What a run uses. ``loop`` is a SLAMConfig with no profile-decided option left unset; its
    options are also read directly (``settings.m`` is ``settings.loop.m``)."""

    requested: SLAMConfig  # as given (None: left to the profile), recorded as is in map.json
    loop: SLAMConfig  # the same, resolved: matcher, keypoints, image side, pre-filter, th_lg, budgets, rule
    matcher: MatcherSettings  # the LightGlue matcher the profile and options pick, on the run's device

    @property
    def device(self) -> torch.device:
        return self.matcher.device

    @property
    def lg_max_pairs(self) -> int | None:
        """LightGlue pairs per submap, None for no cap."""
        return self.loop.lg_max_pairs or None

    @property
    def lg_max_screened(self) -> int | None:
        """Candidate pairs per submap reaching the pre-filter and LightGlue, None for all."""
        return self.loop.lg_max_screened or None

    @property
    def acceptance(self) -> str:
        """The loop's rule: voting (the public code's loop) always takes the best node."""
        return "best" if self.loop.mode == "voting" else self.loop.acceptance

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or "loop" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.__dict__["loop"], name)


def unbudgeted(config: SLAMConfig) -> dict:
    """The options that ask for the paper's LightGlue budgets, whatever the profile: every candidate
    pair tried and one pair over th_LG enough (for a ``dataclasses.replace``; options already given
    stay). An exact matcher (the ceilings) or a test's table of match counts is run so."""
    from colonslam.features.presets import PRESETS

    paper = PRESETS["paper"]
    budgets = {"lg_max_pairs": paper.max_pairs or 0, "lg_min_pairs": paper.min_pairs,
               "lg_max_screened": paper.max_screened or 0}
    return {k: v for k, v in budgets.items() if getattr(config, k) is None}


def scorer_th_sim(scorer, mode: str) -> float:
    """The th_sim a loaded scorer was calibrated with for a loop mode (full may have its own)."""
    return float(getattr(scorer, "loop_thresholds", {}).get(mode, scorer.threshold))


def similarity_thresholds(requested: SLAMConfig, acceptance: str, scorer=None) -> dict:
    """th_sim, place_th and covisibility_threshold as the loop uses them, for a mode that uses the
    network: the options given, else th_sim calibrated for the scorer (``scorer``'s own, else the
    checkpoint's for this mode and acceptance rule) and the other two equal to it. Empty for a mode
    without the network, which never reads them."""
    if not requested.uses_network:
        return {}
    th_sim = requested.th_sim
    if th_sim is None:
        if scorer is not None:
            th_sim = scorer_th_sim(scorer, requested.mode)
        else:
            from colonslam.features.checkpoint import loop_th_sim

            th_sim = loop_th_sim(requested.checkpoint, requested.mode, acceptance)
    return {"th_sim": th_sim, "place_th": th_sim if requested.place_th is None else requested.place_th,
            "covisibility_threshold": th_sim if requested.covisibility_threshold is None
            else requested.covisibility_threshold}


def resolve(config: SLAMConfig | Settings | None = None, scorer=None) -> Settings:
    """The settings a SLAMConfig comes to on this machine. A Settings is returned as it is, unless
    ``scorer`` (a scorer the loop is handed) must bind the th_sim the options left to calibration."""
    from colonslam.features.device import resolve_device
    from colonslam.features.presets import matcher_settings

    if isinstance(config, Settings):
        if scorer is None or config.requested.th_sim is not None or not config.requested.uses_network:
            return config
        thresholds = similarity_thresholds(config.requested, config.loop.acceptance, scorer)
        return dataclasses.replace(config, loop=dataclasses.replace(config.loop, **thresholds))
    requested = config if config is not None else SLAMConfig()
    device = resolve_device(requested.device)
    matcher = matcher_settings(requested.profile, device, requested.matcher, requested.max_keypoints,
                               requested.max_image_side, requested.prefilter, requested.lg_adaptive,
                               th_lg=requested.th_lg, max_pairs=requested.lg_max_pairs,
                               min_pairs=requested.lg_min_pairs, max_screened=requested.lg_max_screened)
    m = matcher.config
    loop = dataclasses.replace(
        requested, profile=matcher.profile, device=str(device), matcher=matcher.matcher,
        max_keypoints=m.extractor.max_keypoints, max_image_side=m.extractor.resize or 0,
        prefilter=m.prefilter.enabled, th_lg=m.threshold, lg_max_pairs=matcher.max_pairs or 0,
        lg_min_pairs=matcher.min_pairs, lg_max_screened=(matcher.max_screened or 0) if requested.uses_network else 0,
        acceptance=resolved_acceptance(requested))
    loop = dataclasses.replace(loop, **similarity_thresholds(requested, loop.acceptance, scorer))
    return Settings(requested, loop, matcher)


def resolve_settings(config_file: str | None = None, sets: list[str] | tuple[str, ...] = (),
                     profile: str | None = None, device: str | None = None, *, mode: str | None = None,
                     no_prior: bool = False, base: SLAMConfig | None = None) -> Settings:
    """A command's settings: defaults (or ``base``) < config file < ``--set`` < flags (``profile``,
    ``device``, ``mode``, ``no_prior``; None: not given), checked, then resolved for this machine."""
    config = slam_config(config_file, sets, mode, no_prior, base=base)
    given = {k: v for k, v in {"profile": profile, "device": device}.items() if v is not None}
    if given:
        from colonslam.config import apply_overrides

        config = apply_overrides(config, given, source="--" + "/--".join(given))
    return resolve(config)
