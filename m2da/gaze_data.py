"""Loaders for the public driver-attention datasets in their published layouts. Each is one
domain for the DA predictor's domain-adaptive layers. Items are (image HxWx3 uint8 RGB,
saliency HxW float32 in [0, 1]).

    DR(eye)VE   <root>/<NN>/video_garmin.avi and <root>/<NN>/video_saliency.avi (frame by frame)
    BDD-A       <root>/camera_videos/<id>.mp4 and <root>/gazemap_videos/<id>_pure_hm.mp4
    DADA-2000   <root>/<category>/<clip>/images/<k>.(png|jpg) and .../maps/<k>.(png|jpg)

Videos are read with OpenCV; frames past the shorter video of a pair are left out.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .data import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


class GazeDataset:
    """A list of (image source, map source, frame index) items; `domain` names it."""

    domain = ""

    def __init__(self, root: str | Path, every: int = 1):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.domain} root {str(self.root)!r} is not a folder")
        self.every = max(int(every), 1)
        self.items = self._items()
        if not self.items:
            raise DataError(f"{self.domain} root {str(self.root)!r}: no image/map pairs in the published layout "
                             f"({type(self).__doc__.strip().splitlines()[0]})")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        image_src, map_src, index = self.items[k]
        image = _read(image_src, index, colour=True)
        saliency = _read(map_src, index, colour=False).astype(np.float32)
        if saliency.shape != image.shape[:2]:
            saliency = cv2.resize(saliency, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)
        peak = saliency.max()
        return image, saliency / peak if peak > 0 else saliency

    def _items(self) -> list:
        raise NotImplementedError

    def _video_pairs(self, pairs: list[tuple[Path, Path]]) -> list:
        items = []
        for video, maps in pairs:
            n = min(_frame_count(video), _frame_count(maps))
            items += [(video, maps, i) for i in range(0, n, self.every)]
        return items


class DREyeVE(GazeDataset):
    """<root>/<NN>/video_garmin.avi with <root>/<NN>/video_saliency.avi."""

    domain = "dreyeve"

    def _items(self) -> list:
        runs = sorted(p for p in self.root.iterdir() if p.is_dir() and (p / "video_garmin.avi").exists()
                      and (p / "video_saliency.avi").exists())
        return self._video_pairs([(r / "video_garmin.avi", r / "video_saliency.avi") for r in runs])


class BDDA(GazeDataset):
    """<root>/camera_videos/<id>.mp4 with <root>/gazemap_videos/<id>_pure_hm.mp4."""

    domain = "bdda"

    def _items(self) -> list:
        cams, maps = self.root / "camera_videos", self.root / "gazemap_videos"
        if not cams.is_dir() or not maps.is_dir():
            return []
        pairs = [(v, maps / f"{v.stem}_pure_hm.mp4") for v in sorted(cams.glob("*.mp4"))]
        return self._video_pairs([(v, m) for v, m in pairs if m.exists()])


class DADA2000(GazeDataset):
    """<root>/<category>/<clip>/images/<k> with <root>/<category>/<clip>/maps/<k>."""

    domain = "dada"

    def _items(self) -> list:
        items = []
        for images in sorted(self.root.glob("*/*/images")):
            maps = {p.stem: p for p in (images.parent / "maps").glob("*") if p.suffix.lower() in IMAGE_SUFFIXES}
            frames = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.stem in maps)
            items += [(p, maps[p.stem], None) for p in frames[::self.every]]
        return items


DATASETS = {cls.domain: cls for cls in (DREyeVE, BDDA, DADA2000)}


def _frame_count(video: Path) -> int:
    cap = cv2.VideoCapture(str(video))
    try:
        if not cap.isOpened():
            raise DataError(f"video {str(video)!r} does not open")
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def _read(source: Path, index: int | None, colour: bool) -> np.ndarray:
    if index is None:
        img = cv2.imread(str(source), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    else:
        cap = cv2.VideoCapture(str(source))
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, img = cap.read()
        cap.release()
        if ok and not colour:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        img = img if ok else None
    if img is None:
        raise DataError(f"{str(source)!r}{'' if index is None else f' frame {index}'} could not be read")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if colour else img
