"""The public DA datasets' loaders, on tiny fixtures written in their published layouts."""

import cv2
import numpy as np
import pytest

from m2da.data import DataError
from m2da.gaze_data import BDDA, DADA2000, DATASETS, DREyeVE


def write_video(path, frames, fourcc):
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (w, h))
    assert writer.isOpened(), f"OpenCV cannot write {path}"
    for f in frames:
        writer.write(f if f.ndim == 3 else cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    writer.release()


def blob(i, shape=(48, 64)):
    """A grey map with a bright spot that moves with i."""
    m = np.zeros(shape, np.uint8)
    cv2.circle(m, (10 + 8 * i, 24), 6, 255, -1)
    return cv2.GaussianBlur(m, (0, 0), 3)


def scenes(n, shape=(48, 64)):
    return [np.full((*shape, 3), 40 * i, np.uint8) for i in range(n)]


def test_dreyeve_layout(tmp_path):
    for run, n in (("01", 4), ("02", 3)):
        write_video(tmp_path / run / "video_garmin.avi", scenes(n), "MJPG")
        write_video(tmp_path / run / "video_saliency.avi", [blob(i) for i in range(n)], "MJPG")
    ds = DREyeVE(tmp_path)
    assert len(ds) == 7 and ds.domain == "dreyeve"
    image, saliency = ds[2]
    assert image.shape == (48, 64, 3) and saliency.shape == (48, 64) and saliency.max() == pytest.approx(1.0)
    assert np.argmax(saliency.max(axis=0)) == pytest.approx(26, abs=3)  # the spot of frame 2


def test_bdda_layout(tmp_path):
    write_video(tmp_path / "camera_videos" / "1001.mp4", scenes(3), "mp4v")
    write_video(tmp_path / "gazemap_videos" / "1001_pure_hm.mp4", [blob(i) for i in range(3)], "mp4v")
    write_video(tmp_path / "camera_videos" / "1002.mp4", scenes(2), "mp4v")  # no gaze map: left out
    ds = BDDA(tmp_path, every=1)
    assert len(ds) == 3
    _, saliency = ds[1]
    assert np.argmax(saliency.max(axis=0)) == pytest.approx(18, abs=3)


def test_dada_layout(tmp_path):
    clip = tmp_path / "10" / "001"
    (clip / "images").mkdir(parents=True)
    (clip / "maps").mkdir()
    for i in range(3):
        cv2.imwrite(str(clip / "images" / f"{i:04d}.png"), scenes(3)[i])
        cv2.imwrite(str(clip / "maps" / f"{i:04d}.png"), blob(i))
    cv2.imwrite(str(clip / "images" / "0099.png"), scenes(1)[0])  # no map: left out
    ds = DADA2000(tmp_path)
    assert len(ds) == 3 and set(DATASETS) == {"dreyeve", "bdda", "dada"}
    _, saliency = ds[0]
    assert saliency.max() == pytest.approx(1.0)


def test_wrong_layouts_say_what_they_expected(tmp_path):
    with pytest.raises(DataError, match="not a folder"):
        DREyeVE(tmp_path / "missing")
    with pytest.raises(DataError, match="video_garmin.avi"):
        DREyeVE(tmp_path)
    with pytest.raises(DataError, match="camera_videos"):
        BDDA(tmp_path)
