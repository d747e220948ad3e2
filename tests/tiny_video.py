"""The tiny simulated video that the front end's and the live run's tests both read (3 submaps, 5 fps)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from colonslam.frontend.config import FrontendConfig
from colonslam.sim.video import VideoConfig, simulate_video

FPS = 5.0
SEED = 5


def video_config():
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import with_submaps

    config = with_submaps(profile_config("tiny"), 3)
    return dataclasses.replace(
        config, render=dataclasses.replace(config.render, width=192, height=160, threads=1),
        trajectory=dataclasses.replace(config.trajectory, explore_to_mm=170.0))


def frontend_config(**source) -> FrontendConfig:
    """Every frame of the 5-fps video; 256 keypoints (half the default) keep the test at a minute or so on 2 cores."""
    config = FrontendConfig()
    return dataclasses.replace(config, source=dataclasses.replace(config.source, fps=FPS, stride=1, **source),
                               tracking=dataclasses.replace(config.tracking, max_keypoints=256))


def simulate_tiny_video(out: Path) -> Path:
    simulate_video(out, video_config(), seed=SEED, video=VideoConfig(fps=FPS, sequence=False))
    return out
