import numpy as np
import pytest

from m2da.config import CameraConfig, LidarConfig
from m2da.preprocess import (
    SensorError,
    bev_cell_center,
    bev_obstacles,
    camera_views,
    center_crop,
    lidar_bev,
    signal_band,
    static_obstacles,
)


def test_camera_views_shapes_and_centre():
    cfg = CameraConfig()
    frame = np.zeros((600, 800, 3), np.uint8)
    frame[290:310, 390:410] = 255  # a white square in the middle stays in the middle
    views = camera_views(frame, frame, frame, cfg)
    assert views["front"].shape == (224, 224, 3) and views["left"].shape == (128, 128, 3)
    ys, xs = np.nonzero(views["front"][..., 0] > 128)
    assert abs(ys.mean() - 111.5) < 1.5 and abs(xs.mean() - 111.5) < 1.5


def test_crop_keeps_the_configured_fraction():
    # resize short side 600 -> 256, crop 224: the crop spans 600 * 224 / 256 = 525 source rows
    frame = np.zeros((600, 800, 3), np.uint8)
    frame[:, :, 1] = np.arange(600)[:, None] * 255 // 599
    crop = center_crop(frame, 256, 224)
    top, bottom = float(crop[0, 0, 1]) * 599 / 255, float(crop[-1, 0, 1]) * 599 / 255
    assert abs(top - 37.5) < 4 and abs(bottom - 562.5) < 4


def test_bad_image_is_rejected():
    with pytest.raises(SensorError, match=r"shape \(600, 800\)"):
        center_crop(np.zeros((600, 800), np.uint8), 256, 224)


def test_lidar_bev_cells_and_channels():
    cfg = LidarConfig()
    points = np.array([[10.0, 0.0, 0.0, 1.0],   # ground, 10 m ahead
                       [10.0, 0.0, 1.0, 1.0],   # above the split
                       [-3.9, 15.9, 0.1, 1.0],  # near the back-left corner
                       [30.0, 0.0, 0.0, 1.0],   # beyond the area: dropped
                       [5.0, 0.0, 9.0, 1.0],    # above max height: dropped
                       [np.nan, 0.0, 0.0, 1.0]], np.float32)
    bev = lidar_bev(points, cfg)
    assert bev.shape == (2, 256, 256) and bev.dtype == np.float32
    row, col = int((28 - 10) / 0.125), int((16 - 0) / 0.125)
    assert bev[0, row, col] == pytest.approx(1 / 5) and bev[1, row, col] == pytest.approx(1 / 5)
    assert bev_cell_center(row, col, cfg) == pytest.approx((10 - 0.0625, 0 - 0.0625))
    assert bev[0, 255, 0] == pytest.approx(1 / 5)
    assert bev.sum() == pytest.approx(3 / 5)


def test_lidar_counts_clip():
    cfg = LidarConfig()
    points = np.tile([[10.0, 0.0, 0.0]], (50, 1)).astype(np.float32)
    assert lidar_bev(points, cfg).max() == 1.0


def test_bev_obstacles_are_the_cells_with_enough_points_above_the_ground():
    cfg = LidarConfig()
    points = np.array([[10.0, 0.0, 1.0]] * 3 + [[10.0, 2.0, 1.0]]  # a pole; one stray point
                      + [[6.0, 0.0, 0.0]] * 5, np.float32)  # ground
    boxes = bev_obstacles(lidar_bev(points, cfg), cfg, 2)
    assert boxes == pytest.approx(np.array([[10 - 0.0625, -0.0625]]))
    assert len(bev_obstacles(lidar_bev(points, cfg), cfg, 1)) == 2
    assert len(bev_obstacles(lidar_bev(points, cfg), cfg, 4)) == 0
    # what the controller takes: these cells, none without a BEV (no LiDAR read) or at 0 points
    assert static_obstacles(lidar_bev(points, cfg), cfg, 2) == pytest.approx(boxes)
    assert static_obstacles(None, cfg, 2) is None and static_obstacles(lidar_bev(points, cfg), cfg, 0) is None


def test_lidar_bad_shape():
    with pytest.raises(SensorError, match=r"shape \(10, 2\)"):
        lidar_bev(np.zeros((10, 2), np.float32), LidarConfig())


def test_signal_band_is_the_configured_region_at_any_camera_resolution():
    cfg = CameraConfig()  # region rows 0.2-0.6, cols 0.1-0.9 -> 120 x 320
    half = np.random.default_rng(0).integers(0, 255, (300, 400, 3), dtype=np.uint8)
    assert (signal_band(half, cfg) == half[60:180, 40:360]).all()  # the shards' 400 x 300: no resampling
    full = np.repeat(np.repeat(half, 2, 0), 2, 1)  # the same scene at 800 x 600
    assert np.abs(signal_band(full, cfg).astype(int) - half[60:180, 40:360]).max() <= 1
    lamp = np.zeros((600, 800, 3), np.uint8)
    lamp[200:204, 400:402, 0] = 255  # a red lamp of 4 x 2 pixels keeps its colour when halved
    band = signal_band(lamp, cfg)
    assert band[..., 0].max() == 255 and band[..., 1].max() == 0
    with pytest.raises(SensorError, match=r"shape \(600, 800\)"):
        signal_band(np.zeros((600, 800), np.uint8), cfg)
