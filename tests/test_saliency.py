import math

import numpy as np
import pytest

from m2da import saliency


def test_kld_by_hand():
    pred = np.ones((2, 2))
    gt = np.array([[1.0, 0.0], [0.0, 0.0]])
    assert saliency.kld(pred, gt) == pytest.approx(math.log(4))
    assert saliency.kld(gt * 3, gt) == pytest.approx(0.0, abs=1e-12)


def test_cc_by_hand():
    a = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert saliency.cc(a, 2 * a + 1) == pytest.approx(1.0)
    assert saliency.cc(a, -a) == pytest.approx(-1.0)
    one = np.array([[1.0, 0.0], [0.0, 0.0]])
    other = np.array([[0.0, 1.0], [0.0, 0.0]])
    assert saliency.cc(one, other) == pytest.approx(-1 / 3)


def test_sim_by_hand():
    pred = np.array([[1.0, 0.0], [0.0, 0.0]])
    gt = np.array([[0.5, 0.5], [0.0, 0.0]])
    assert saliency.sim(pred, gt) == pytest.approx(0.5)
    assert saliency.sim(gt, gt) == pytest.approx(1.0)


def test_nss_by_hand():
    pred = np.array([[1.0, 2.0], [3.0, 4.0]])
    fix = np.array([[0, 0], [0, 1]])
    assert saliency.nss(pred, fix) == pytest.approx(1.5 / math.sqrt(5 / 3))


def test_auc_judd_by_hand():
    pred = np.array([[0.1, 0.4], [0.35, 0.8]])
    fix = np.array([[0, 0], [1, 1]])
    assert saliency.auc_judd(pred, fix) == pytest.approx(0.875)
    perfect = np.array([[0.0, 0.1], [0.9, 1.0]])
    assert saliency.auc_judd(perfect, fix) == pytest.approx(1.0)
    # ties count as above threshold, as in the benchmark's code without jitter
    tied = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert saliency.auc_judd(tied, fix) == pytest.approx(0.75)


def test_bad_maps_are_rejected():
    with pytest.raises(ValueError, match="equal 2-D shapes"):
        saliency.cc(np.ones((2, 2)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="no fixations"):
        saliency.nss(np.ones((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        saliency.kld(np.full((2, 2), np.nan), np.ones((2, 2)))
