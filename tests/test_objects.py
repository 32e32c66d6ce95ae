import numpy as np
import pytest

from m2da import objects
from m2da.config import ObjectMapConfig

CFG = ObjectMapConfig()


def test_encode_decode_round_trip():
    agents = np.array([[12.3, 4.4, 0.3, 4.6, 1.9, 5.0],
                       [3.6, -7.2, -2.0, 0.6, 0.6, 1.2],
                       [25.0, 0.0, 0.0, 4.0, 2.0, 1.0]], np.float32)  # beyond the grid: left out
    grid = objects.encode(agents, CFG)
    assert grid.shape == (20, 20, 7) and grid[..., 0].sum() == 2
    row, col = int((20 - 12.3) // 1), int((10 - 4.4) // 1)
    assert grid[row, col, 0] == 1 and grid[row, col, 1] == pytest.approx(12.3 - (20 - row - 0.5), abs=1e-5)
    det = objects.decode(grid, CFG)
    got = det[np.argsort(-det[:, 0])]
    assert got[:, :6] == pytest.approx(agents[:2], abs=1e-5)
    assert np.all(got[:, 6] == 1.0)


def test_decode_keeps_peaks_above_threshold():
    grid = np.zeros((20, 20, 7), np.float32)
    grid[5, 5, 0], grid[5, 6, 0], grid[4, 5, 0] = 0.97, 0.95, 0.92  # one agent smeared over 3 cells
    grid[15, 15, 0] = 0.6  # below threshold
    grid[5, 5, 4:6] = (4.5, 2.0)
    det = objects.decode(grid, CFG)
    assert len(det) == 1 and det[0, 6] == pytest.approx(0.97)
    assert det[0, 0] == pytest.approx(20 - 5.5) and det[0, 1] == pytest.approx(10 - 5.5)
    assert len(objects.decode(grid, CFG, threshold=0.5)) == 2


def test_two_agents_in_one_cell_keep_the_nearer():
    agents = np.array([[10.9, 0.9, 0, 4, 2, 1], [10.5, 0.5, 0, 4, 2, 2]], np.float32)
    grid = objects.encode(agents, CFG)
    assert grid[..., 0].sum() == 1 and grid[..., 6].max() == 2


def test_decode_rejects_a_bad_shape():
    with pytest.raises(ValueError, match=r"shape \(20, 20, 6\)"):
        objects.decode(np.zeros((20, 20, 6)), CFG)
