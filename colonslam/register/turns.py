"""Features of a keyframe turned by a quarter turn, in the upright image's pixels.

XFeat's and ALIKED's descriptors are not rotation invariant, and an endoscope rolls freely: a
place seen again with the scope turned by a third of a circle gives LightGlue only a few, mostly
wrong, matches (on a simulated revisit rolled by 115 degrees, 93 matches and none of them right;
with one image turned by 90 degrees, 490 matches and 436 right). Registration, which needs many
right matches and has time for a few more images, therefore also tries one submap's images
turned by 90, 180 and 270 degrees when the upright ones do not register it. The keypoints are
mapped back to the upright image, so lifting and the fit are unchanged.
"""

from __future__ import annotations

import numpy as np

from colonslam.features.local import LocalFeatures


def upright(keypoints: np.ndarray, turns: int, width: int, height: int) -> np.ndarray:
    """Pixels of an image turned ``turns`` quarter turns counter-clockwise (``np.rot90``), in the upright image."""
    x, y = keypoints[:, 0], keypoints[:, 1]
    turns %= 4
    if turns == 0:
        return keypoints
    if turns == 1:
        out = (width - 1 - y, x)
    elif turns == 2:
        out = (width - 1 - x, height - 1 - y)
    else:
        out = (y, height - 1 - x)
    return np.stack(out, axis=1).astype(keypoints.dtype)


def turned_features(matcher, keyframes, turns: int) -> list:
    """Each keyframe's features computed on its image turned by ``turns`` quarter turns, keypoints upright.

    A matcher that knows how (a test's) answers itself; otherwise its extractor runs on the turned
    images, and its feature cache keeps the result under the image's key and the turn.
    """
    own = getattr(matcher, "turned_features", None)
    if own is not None:
        return own(keyframes, turns)
    if turns % 4 == 0:
        return matcher.features(keyframes)
    out: list = [None] * len(keyframes)
    todo = []
    for n, kf in enumerate(keyframes):
        key = f"{matcher.feature_key(kf)}-turn{turns % 4}"
        found = matcher.cache.get(key)
        if found is not None:
            out[n] = LocalFeatures.from_arrays(found)
        else:
            todo.append((n, kf, key))
    if todo:
        images = [kf.load_image() for _, kf, _ in todo]
        turned = [np.ascontiguousarray(np.rot90(image, turns)) for image in images]
        for (n, _, key), image, feats in zip(todo, images, matcher.extractor.extract(turned)):
            height, width = image.shape[:2]
            fixed = LocalFeatures(upright(feats.keypoints, turns, width, height), feats.descriptors, feats.scores,
                                  np.array([width, height], dtype=np.asarray(feats.image_size).dtype))
            matcher.cache.put(key, fixed.to_arrays())
            out[n] = fixed
    return out
