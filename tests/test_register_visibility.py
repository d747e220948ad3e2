"""The free-space test: a fit few correspondences agree on is kept when the clouds sit on each other's
walls, refused when the moved cloud lies in space the other submap's cameras saw through."""

from dataclasses import replace

import numpy as np
from register_fakes import CAMERA, LookAlikeMatcher, tilt, true_placement, tube

from colonslam.register.geometry import rotation_angle_deg
from colonslam.register.maps import register_map
from colonslam.register.pair import RegisterConfig, estimate_pair, passes
from colonslam.register.store import read_registration_file
from colonslam.register.visibility import Visibility, visibility


def test_a_right_fit_with_few_agreeing_matches_is_kept_by_the_free_space_test():
    sequence, matcher, truths = tube([(0, 10), (4, 14)], seed=2, wrong=0.7)  # ~ a quarter of matches right
    config = RegisterConfig()
    estimate = estimate_pair(sequence[1], sequence[0], CAMERA, matcher, config)
    assert config.relaxed_inlier_ratio <= estimate.inliers / estimate.correspondences < config.min_inlier_ratio
    assert estimate.ok, estimate.note
    assert estimate.seen is not None and estimate.seen.checked > 1000 and estimate.seen.free_share < 0.02
    assert "in front of the other's wall" in estimate.note
    _, rotation, _ = true_placement(truths, 1, 0)
    assert rotation_angle_deg(estimate.rotation, rotation) < 1.0
    refused = estimate_pair(sequence[1], sequence[0], CAMERA, matcher, replace(config, visibility=False))
    assert not refused.ok and refused.seen is None and "needs 100 and 40%" in refused.note


def test_a_consistent_wrong_fit_is_refused_by_the_free_space_test():
    sequence, base, truths = tube([(0, 10), (4, 14)], seed=2, wrong=0.7)
    matcher = LookAlikeMatcher(base, tilt(25.0, 9.0))  # the matches agree on a fit turned by 25 degrees
    config = RegisterConfig()
    estimate = estimate_pair(sequence[1], sequence[0], CAMERA, matcher, config)
    _, rotation, _ = true_placement(truths, 1, 0)
    assert abs(rotation_angle_deg(estimate.rotation, rotation) - 25.0) < 2.0  # the fit found the wrong motion
    assert not estimate.ok
    assert estimate.seen is not None and estimate.seen.free_share > 0.2
    assert "in front of the other's wall" in estimate.note
    # the inlier share alone, lowered as far, would have placed it
    assert estimate_pair(sequence[1], sequence[0], CAMERA, matcher,
                         replace(config, min_inlier_ratio=config.relaxed_inlier_ratio, visibility=False)).ok


def test_visibility_counts_moved_points_on_and_in_front_of_the_wall():
    sequence, _, truths = tube([(0, 10), (4, 14)], seed=4)
    scale, rotation, translation = true_placement(truths, 1, 0)
    right = visibility(sequence[1], sequence[0], CAMERA, scale, rotation, translation)
    assert right.checked > 1000 and right.free_share < 0.02
    # shrunk to a tenth about its own centre, the cloud floats in the lumen the other's cameras looked down
    centre = np.median(scale * np.asarray(sequence[1].points, np.float64) @ rotation.T + translation, axis=0)
    shrunk = visibility(sequence[1], sequence[0], CAMERA, 0.1 * scale, rotation, 0.1 * translation + 0.9 * centre)
    assert shrunk.free_share > 0.5
    # moved far away, nothing is seen: no evidence, so the test does not vouch for it
    away = visibility(sequence[1], sequence[0], CAMERA, scale, rotation, translation + 1e4)
    assert away == Visibility() and away.free_share == 1.0
    config = RegisterConfig()
    assert passes(right, config) and not passes(shrunk, config) and not passes(away, config) \
        and not passes(None, config)


def test_the_free_space_settings_are_recorded_so_older_files_are_computed_again(tmp_path):
    sequence, matcher, _ = tube([(0, 10), (4, 14)], seed=5)
    without = register_map(tmp_path, [[0, 1]], sequence, matcher, {"matcher": "landmarks"},
                           config=RegisterConfig(visibility=False))
    assert without.computed == 1
    recorded = read_registration_file(tmp_path).settings["register"]
    assert recorded["visibility"] is False and recorded["max_free_share"] == RegisterConfig().max_free_share
    again = register_map(tmp_path, [[0, 1]], sequence, matcher, {"matcher": "landmarks"}, config=RegisterConfig())
    assert (again.computed, again.reused) == (1, 0)
