"""Training samples from driving shards (`m2da.data`): model inputs and targets, with the
paper's augmentation (random scale 0.9-1.1 of the crops, colour jitter).

    ds = ShardDataset(paths, cfg, augment=True)
    loader = DataLoader(ds, batch_sampler=ShardBatches(ds, batch_size=8, seed=epoch))

Shards are read whole and kept in a small cache, so batches are drawn shard group by
shard group (ShardBatches, `mix` shards at a time) rather than uniformly over the whole
set. mix=0 draws them uniformly, with every shard held in memory (`cache_shards=0`; about
1.4 MB a frame, 10 GB for our 7,083): training the traffic head's signal branch with
everything else frozen reached a validation red light BCE of 0.09 so, and 0.21 with
batches from 2 or 8 shards at a time (each stretch of batches is a few episodes' lights).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
import torch

from .config import M2DAConfig
from .data import lidar_of, read_shard
from .preprocess import center_crop, lidar_bev, signal_band

CACHE_SHARDS = 3
GROUP_SHARDS = 2  # shards mixed in one stretch of batches


class ShardDataset(torch.utils.data.Dataset):
    """Item -> (inputs, targets), both dicts of tensors without a batch axis:
    inputs 'left', 'front', 'right' (3, s, s) float in [0, 1], 'lidar' (2, rows, cols),
    'target_point' (2,), and 'front_signals' (3, rows, cols) with a signal branch; targets
    'waypoints' (W, 2), 'objects' (G, G, 7), 'traffic' (3,),
    'attention' (1, h, w) at the DA input size (when the model has DA)."""

    def __init__(self, paths: list[str | Path], cfg: M2DAConfig, augment: bool = False, seed: int = 0,
                 cache_shards: int = CACHE_SHARDS):
        self.paths = [Path(p) for p in paths]
        self.cfg, self.augment = cfg, augment
        self.cache_shards = cache_shards or len(self.paths)  # 0: all
        self.rng = np.random.default_rng(seed)
        self.index: list[tuple[int, int]] = []
        for s, path in enumerate(self.paths):
            with np.load(path, allow_pickle=False) as z:
                n = len(z["stamp"])
            self.index += [(s, i) for i in range(n)]
        self._cache: OrderedDict[int, dict] = OrderedDict()

    def __len__(self) -> int:
        return len(self.index)

    def shard(self, s: int) -> dict:
        if s not in self._cache:
            self._cache[s] = read_shard(self.paths[s])
            while len(self._cache) > self.cache_shards:
                self._cache.popitem(last=False)
        self._cache.move_to_end(s)
        return self._cache[s]

    def __getitem__(self, k: int) -> tuple[dict, dict]:
        s, i = self.index[k]
        shard, cam = self.shard(s), self.cfg.camera
        scale = self.rng.uniform(0.9, 1.1) if self.augment else 1.0
        inputs = {}
        views = (("left", cam.side_resize, cam.side_crop), ("front", cam.front_resize, cam.front_crop),
                 ("right", cam.side_resize, cam.side_crop))
        for name, resize, crop in views:
            image = center_crop(shard[name][i], resize * scale, crop)
            if self.augment:
                image = self._jitter(image)
            inputs[name] = torch.from_numpy(image).permute(2, 0, 1).float().div_(255)
        if self.cfg.heads.traffic_signals:
            band = signal_band(shard["front"][i], cam)
            inputs["front_signals"] = torch.from_numpy(self._jitter(band) if self.augment else band) \
                .permute(2, 0, 1).float().div_(255)
        inputs["lidar"] = torch.from_numpy(lidar_bev(lidar_of(shard, i), self.cfg.lidar))
        inputs["target_point"] = torch.from_numpy(shard["target_point"][i].astype(np.float32))
        targets = {"waypoints": torch.from_numpy(shard["waypoints"][i].astype(np.float32)),
                   "objects": torch.from_numpy(shard["object_map"][i].astype(np.float32)),
                   "traffic": torch.from_numpy(shard["traffic"][i].astype(np.float32))}
        if self.cfg.attention is not None:
            targets["attention"] = torch.from_numpy(self.attention_target(shard["attention"][i], scale))[None]
        return inputs, targets

    def attention_target(self, full: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """The full-front-image target (150, 200) uint8 -> the DA input's view, float32."""
        return crop_attention(full.astype(np.float32) / 255, self.cfg, scale)

    def _jitter(self, image: np.ndarray) -> np.ndarray:
        """Brightness, contrast and saturation each scaled by 0.8-1.2."""
        b, c, s = self.rng.uniform(0.8, 1.2, 3)
        x = image.astype(np.float32) * b
        x = (x - x.mean()) * c + x.mean()
        grey = x.mean(axis=2, keepdims=True)
        x = (x - grey) * s + grey
        return np.clip(x, 0, 255).astype(np.uint8)


def crop_attention(full: np.ndarray, cfg: M2DAConfig, scale: float = 1.0) -> np.ndarray:
    """A map (H, W) over the whole front image -> the region the front crop sees, resized to
    the DA input size (h, w) float32 (the same region `center_crop` takes of the image)."""
    cam = cfg.camera
    h, w = full.shape
    side = min(h, w) * cam.front_crop / (cam.front_resize * scale)
    top, left = (h - side) / 2, (w - side) / 2
    region = full[int(round(top)):int(round(top + side)), int(round(left)):int(round(left + side))]
    size = tuple(cfg.attention.input_size)
    return cv2.resize(np.ascontiguousarray(region, np.float32), (size[1], size[0]), interpolation=cv2.INTER_LINEAR)


class GazeSamples(torch.utils.data.Dataset):
    """A public DA dataset (m2da.gaze_data) as DA training samples: ({'front': (3, f, f)},
    {'attention': (1, h, w)}), cropped like the simulator's front camera."""

    def __init__(self, gaze, cfg: M2DAConfig, indices: list[int]):
        self.gaze, self.cfg, self.indices = gaze, cfg, indices
        self.domain = gaze.domain

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> tuple[dict, dict]:
        image, saliency = self.gaze[self.indices[k]]
        cam = self.cfg.camera
        front = center_crop(image, cam.front_resize, cam.front_crop)
        return ({"front": torch.from_numpy(front).permute(2, 0, 1).float().div_(255)},
                {"attention": torch.from_numpy(crop_attention(saliency, self.cfg))[None]})


class ShardBatches(torch.utils.data.Sampler):
    """Batches of indices drawn from `mix` shards at a time (0: all of this process's at
    once, uniformly), shards and frames in a seeded random order; `rank` / `world` give a
    process its share of the shards (DDP)."""

    def __init__(self, dataset: ShardDataset, batch_size: int, seed: int = 0, rank: int = 0, world: int = 1,
                 drop_last: bool = True, mix: int = GROUP_SHARDS):
        self.dataset, self.batch_size, self.seed = dataset, batch_size, seed
        self.rank, self.world, self.drop_last = rank, world, drop_last
        self.mix = mix or len(dataset.paths)

    def __iter__(self):
        rng = np.random.default_rng(self.seed)
        shards = rng.permutation(len(self.dataset.paths))[self.rank::self.world]
        by_shard: dict[int, list[int]] = {}
        for k, (s, _) in enumerate(self.dataset.index):
            by_shard.setdefault(s, []).append(k)
        for g in range(0, len(shards), self.mix):
            pool = np.concatenate([by_shard.get(int(s), []) for s in shards[g:g + self.mix]]).astype(int)
            pool = rng.permutation(pool)
            stop = len(pool) - len(pool) % self.batch_size if self.drop_last else len(pool)
            for b in range(0, stop, self.batch_size):
                yield pool[b:b + self.batch_size].tolist()

    def __len__(self) -> int:
        shards = np.random.default_rng(self.seed).permutation(len(self.dataset.paths))[self.rank::self.world]
        counts = {}
        for s, _ in self.dataset.index:
            counts[s] = counts.get(s, 0) + 1
        total = 0
        for g in range(0, len(shards), self.mix):
            n = sum(counts.get(int(s), 0) for s in shards[g:g + self.mix])
            total += n // self.batch_size if self.drop_last else -(-n // self.batch_size)
        return total
