"""``simulate --vary``: per-seed settings are deterministic, differ between seeds and yield to --set."""

import dataclasses

from colonslam.sim.profiles import profile_config
from colonslam.sim.sequences import simulation_config
from colonslam.sim.variety import RESOLUTIONS, varied_config


def configure(seed: int, vary: bool = True, sets: tuple[str, ...] = ()):
    return simulation_config("demo", seed, vary, None, sets)


def test_variation_is_a_function_of_the_seed():
    base = profile_config("demo")
    assert varied_config(base, 1100) == varied_config(profile_config("demo"), 1100)
    drawn = [varied_config(base, s) for s in range(1100, 1120)]
    assert len({(c.render.width, c.render.height) for c in drawn}) >= 3
    assert len({c.appearance.mucosa_tint for c in drawn}) == len(drawn)
    assert all((c.render.width, c.render.height) in RESOLUTIONS for c in drawn)
    # what the variation must not touch: the ground truth and the sequence layout
    assert all(c.ground_truth == base.ground_truth and c.sequences == base.sequences for c in drawn)
    assert all(c.slam == base.slam for c in drawn)
    assert base == profile_config("demo")  # the profile itself is not mutated


def test_set_overrides_win_over_the_variation_and_no_vary_is_the_profile():
    varied = configure(1101, sets=("render.width=640", "appearance.vessel_contrast=0.3"))
    assert varied.render.width == 640 and varied.appearance.vessel_contrast == 0.3
    assert varied.render.fov_deg == varied_config(profile_config("demo"), 1101).render.fov_deg
    assert configure(1101, vary=False) == profile_config("demo")
    assert dataclasses.asdict(profile_config("demo"))["appearance"]["mucosa_tint"] == (1.0, 1.0, 1.0)
