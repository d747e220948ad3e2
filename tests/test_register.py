"""Node registration on a synthetic tube with known frames: recovery, failure with a reason, chaining, reuse."""

import numpy as np
import pytest
from register_fakes import CAMERA, true_placement, tube

from colonslam.register.geometry import extent, pixel_rays, project, rotation_angle_deg, sim3_ransac, umeyama
from colonslam.register.maps import register_map
from colonslam.register.node import register_node, register_nodes
from colonslam.register.pair import RegisterConfig
from colonslam.register.store import read_registration_file
from colonslam.register.turns import upright


def _errors(placement, truths, submap, reference, sequence):
    scale, rotation, translation = true_placement(truths, submap, reference)
    points = np.asarray(sequence[submap].points, np.float64)
    centre = np.median(points, axis=0)
    shift = np.linalg.norm(placement.apply(centre[None])[0] - (scale * rotation @ centre + translation))
    return (rotation_angle_deg(placement.rotation, rotation), abs(placement.scale / scale - 1),
            shift / (scale * extent(points)))


def test_rays_invert_projection():
    rng = np.random.default_rng(0)
    for camera in (CAMERA, type(CAMERA)("kannala_brandt", 320, 256, 120.0, 118.0, 160.0, 128.0,
                                        [0.05, -0.01, 0.002, 0.0])):
        uv = rng.uniform([0, 0], [319, 255], (200, 2))
        back, inside = project(camera, pixel_rays(camera, uv) * rng.uniform(1, 50, (200, 1)))
        assert inside.all() and np.allclose(back, uv, atol=1e-6)


def test_umeyama_and_ransac_recover_a_similarity_among_outliers():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(300, 3)) * [5, 3, 1]
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    target = 2.5 * source @ rotation.T + [1, -2, 3]
    scale, r, t = umeyama(source, target)
    assert scale == pytest.approx(2.5) and np.allclose(r, rotation) and np.allclose(t, [1, -2, 3])
    target[:120] = rng.normal(size=(120, 3)) * 10  # 40 % outliers
    scale, r, t, mask = sim3_ransac(source, target, np.full(300, 0.05), rng)
    assert mask[120:].all() and not mask[:120].any()
    assert scale == pytest.approx(2.5) and rotation_angle_deg(r, rotation) < 1e-4


def test_two_submaps_recover_the_known_similarity():
    sequence, matcher, truths = tube([(0, 10), (4, 14)], seed=2)
    reg = register_node(3, [0, 1], sequence, matcher)
    assert (reg.node, reg.reference, reg.members) == (3, 0, [0, 1])
    reference, placed = reg.placement(0), reg.placement(1)
    assert reference.registered and np.allclose(reference.matrix(), np.eye(4))
    assert placed.registered and placed.via is None, placed.note
    rotation, scale, shift = _errors(placed, truths, 1, 0, sequence)
    assert rotation < 1.0 and scale < 0.02 and shift < 0.02
    assert placed.inliers >= 100 and 0 < placed.residual < 0.02
    # the truth maps the submap's cloud onto the reference's; so does the estimate (30 % wrong matches)
    s, r, t = true_placement(truths, 1, 0)
    points = np.asarray(sequence[1].points, np.float64)
    assert np.median(np.linalg.norm(placed.apply(points) - (s * points @ r.T + t), axis=1)) < 0.02 * extent(
        sequence[0].points)


def test_a_submap_that_does_not_match_stays_in_its_frame_with_a_reason():
    sequence, matcher, _ = tube([(0, 10), (4, 14), (120, 130), (6, 16)], seed=3, without_points=(3,))
    reg = register_node(0, [0, 2, 3, 1], sequence, matcher)
    far, bare, near = reg.placement(2), reg.placement(3), reg.placement(1)
    assert not far.registered and np.allclose(far.matrix(), np.eye(4))
    assert "LightGlue matches" in far.note and "submap 0" in far.note
    assert not bare.registered and "no 3D points" in bare.note
    assert near.registered
    assert reg.registered == [0, 1]


def test_a_submap_that_misses_the_reference_is_placed_through_another_member():
    sequence, matcher, truths = tube([(0, 10), (20, 30), (40, 50)], seed=4)
    reg = register_node(0, [0, 2, 1], sequence, matcher)
    chained = reg.placement(2)
    assert chained.registered and chained.via == 1, chained.note
    assert reg.placement(1).via is None
    rotation, scale, shift = _errors(chained, truths, 2, 0, sequence)
    assert rotation < 2.0 and scale < 0.04 and shift < 0.04


def test_only_changed_nodes_are_registered_again(tmp_path):
    sequence, matcher, _ = tube([(0, 10), (4, 14), (40, 50), (44, 54), (48, 58)], seed=5)
    settings = {"matcher": "landmarks"}
    first = register_map(tmp_path, [[0, 1], [2, 3]], sequence, matcher, settings)
    assert (first.computed, first.reused) == (2, 0)
    stored = read_registration_file(tmp_path)
    assert sorted(stored.registrations) == [0, 1] and stored.settings["matcher"] == "landmarks"
    before = matcher.pairs_matched
    again = register_map(tmp_path, [[0, 1], [2, 3, 4]], sequence, matcher, settings)
    assert (again.computed, again.reused) == (1, 1)
    assert again.registrations[1].members == [2, 3, 4] and again.registrations[1].placement(4).registered
    kept, old = again.registrations[0].placement(1), stored.registrations[0].placement(1)
    assert np.array_equal(kept.rotation, old.rotation) and kept.scale == old.scale
    spent = matcher.pairs_matched - before
    assert 0 < spent
    # nothing changed: nothing matched, and a factory that is never needed is never called
    unchanged = register_map(tmp_path, [[0, 1], [2, 3, 4]], sequence, lambda: pytest.fail("loaded"), settings)
    assert (unchanged.computed, unchanged.reused) == (0, 2)
    # other settings (another matcher): everything again
    other = register_map(tmp_path, [[0, 1], [2, 3, 4]], sequence, matcher, {"matcher": "other"})
    assert (other.computed, other.reused) == (2, 0)
    assert register_map(tmp_path, [[0, 1], [2, 3, 4]], sequence, matcher, {"matcher": "other"},
                        recompute=True).computed == 2


def test_single_submap_nodes_need_no_matcher():
    sequence, _, _ = tube([(0, 10), (40, 50)], seed=6)
    result = register_nodes([[0], [1]], sequence, lambda: pytest.fail("loaded"))
    assert [r.registered for r in result.registrations.values()] == [[0], [1]]


def test_a_rolled_revisit_is_registered_with_its_images_turned():
    sequence, matcher, truths = tube([(0, 10), (4, 14)], seed=7, rolls={1: 1})
    placed = register_node(0, [0, 1], sequence, matcher).placement(1)
    assert placed.registered and "turned by 270 degrees" in placed.note, placed.note
    rotation, scale, shift = _errors(placed, truths, 1, 0, sequence)
    assert rotation < 1.0 and scale < 0.02 and shift < 0.02
    upright_only = register_node(0, [0, 1], sequence, matcher, RegisterConfig(turns=False)).placement(1)
    assert not upright_only.registered and "0 LightGlue matches" in upright_only.note


def test_turned_keypoints_map_back_to_the_upright_image():
    rng = np.random.default_rng(2)
    width, height = 7, 5
    image = rng.integers(0, 255, (height, width))
    ys, xs = np.mgrid[0:height, 0:width]
    for turns in range(4):
        turned = np.rot90(image, turns)
        ty, tx = np.mgrid[0:turned.shape[0], 0:turned.shape[1]]
        back = upright(np.stack([tx.ravel(), ty.ravel()], 1).astype(float), turns, width, height).astype(int)
        assert np.array_equal(image[back[:, 1], back[:, 0]], turned.ravel())
