"""Image -> network input, shared by training and inference; global descriptors with a cache.

Preprocessing (the same for every backbone, only the normalisation statistics differ):
1. the field-of-view mask (``masks.border_mask``: inside the scope's black border);
2. crop to the view's bounding box, so the round or octagonal view fills the frame whatever the
   camera's resolution or border width;
3. resize to ``input_size`` x ``input_size`` (area interpolation);
4. normalise with the backbone's mean / std and set pixels outside the view to 0 (the mean colour),
   so the border carries no signal; the resized mask also weights the CNN's global pooling.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as Seq

import cv2
import numpy as np
import torch

from colonslam.features.backbones import Backbone
from colonslam.features.cache import ArrayCache, config_key, image_digest
from colonslam.features.device import resolve_device
from colonslam.features.masks import MaskConfig, border_mask
from colonslam.io.model import Keyframe
from colonslam.threads import parallel_map

PREPROCESS_VERSION = 1  # bump when preprocessing changes, so cached results are recomputed


def field_of_view_crop(image: np.ndarray, mask_config: MaskConfig = MaskConfig()
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The image cropped to its field of view, and the (rim-eroded) view mask over that crop.

    The crop is the bounding box of the view itself, not of the eroded mask, whose erosion scales
    with the image size: the same view inside a wider black frame gives the same crop.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    ys, xs = np.nonzero(grey > mask_config.border_threshold)  # the view's hull has the same box
    if len(ys) < 16:  # a black frame: keep everything rather than fail on one bad keyframe
        return image, np.ones(image.shape[:2], bool)
    crop = image[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    # The mask of the crop alone, framed in black so the rim erodes evenly even where the view
    # touches the image edge: identical for the same view in any frame.
    pad = 2 + max(crop.shape[:2]) // 32
    framed = cv2.copyMakeBorder(crop, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    return crop, border_mask(framed, mask_config)[pad:-pad, pad:-pad]


def preprocess(image: np.ndarray, size: int, mean: Seq[float], std: Seq[float],
               mask_config: MaskConfig = MaskConfig()) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 (H, W, 3) -> (3, size, size) float32 network input and (size, size) float32 mask."""
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    crop, mask = field_of_view_crop(image, mask_config)
    resized = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    mask = cv2.resize(mask.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    x = (resized - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    x *= (mask > 0.5)[..., None]
    return np.ascontiguousarray(x.transpose(2, 0, 1)), mask


def preprocess_key(size: int, mask_config: MaskConfig) -> tuple:
    """What the network input depends on: the version of this code, the size, the border settings."""
    return (PREPROCESS_VERSION, size, mask_config.border_threshold, mask_config.border_erode_px)


def batched(items: Seq, size: int):
    for start in range(0, len(items), size):
        yield items[start:start + size]


class DescriptorExtractor:
    """Global descriptors of keyframes, computed once per image content and configuration.

    ``disk_dir`` keeps them across runs (one small .npz per image under ``<disk_dir>/descriptors``),
    which is what makes re-running a map or an ablation cost nothing.
    """

    def __init__(self, backbone: Backbone, model_id: str, disk_dir=None, batch_size: int = 8,
                 mask_config: MaskConfig = MaskConfig(), device: torch.device | str | None = "cpu"):
        self.device = resolve_device(device)
        self.backbone = backbone.to(self.device).eval()
        self.batch_size = batch_size
        self.mask_config = mask_config
        cfg = backbone.config
        self.key = config_key("descriptor", preprocess_key(cfg.input_size, mask_config), cfg.name, cfg.pooling,
                              cfg.gem_p, backbone.weights_id, model_id)
        self.cache = ArrayCache("descriptors", max_items=20_000, disk_dir=disk_dir)

    @property
    def dim(self) -> int:
        return self.backbone.dim

    def prepare(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return preprocess(image, self.backbone.config.input_size, self.backbone.mean, self.backbone.std,
                          self.mask_config)

    @torch.no_grad()
    def describe_images(self, images: Seq[np.ndarray]) -> np.ndarray:
        """(N, D) float32 L2-normalised descriptors of RGB images (no caching)."""
        out = []
        for chunk in batched(list(images), self.batch_size):
            inputs, masks = zip(*(self.prepare(im) for im in chunk))
            d = self.backbone(torch.from_numpy(np.stack(inputs)).to(self.device),
                              torch.from_numpy(np.stack(masks)).to(self.device))
            out.append(d.float().cpu().numpy())
        return np.concatenate(out).astype(np.float32) if out else np.zeros((0, self.dim), np.float32)

    def describe(self, keyframes: Seq[Keyframe], progress: Callable[[int], None] | None = None) -> np.ndarray:
        """(N, D) descriptors of keyframes; only images not in the cache are read and run."""
        keys = [f"{image_digest(kf.image_path)}-{self.key}" for kf in keyframes]
        result: list[np.ndarray | None] = []
        todo = []
        for i, key in enumerate(keys):
            hit = self.cache.get(key)
            result.append(None if hit is None else hit["d"])
            if hit is None:
                todo.append(i)

        def run(chunk: list[int]) -> np.ndarray:
            descriptors = self.describe_images([keyframes[i].load_image() for i in chunk])
            if progress:
                progress(len(chunk))
            return descriptors

        chunks = list(batched(todo, self.batch_size))  # the same batches on any number of workers
        for chunk, descriptors in zip(chunks, parallel_map(run, chunks)):
            for i, d in zip(chunk, descriptors):
                self.cache.put(keys[i], {"d": d})
                result[i] = d
        if not keyframes:
            return np.zeros((0, self.dim), np.float32)
        return np.stack(result).astype(np.float32)
