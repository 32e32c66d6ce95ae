"""Tracked agents against the truth: matching, errors, identity switches."""

import numpy as np

from client.foxglove import Agents
from sim_client.tracking_eval import TrackingEval


def agents(ids, xy, v):
    n = len(ids)
    tracks = np.column_stack([np.asarray(xy, float).reshape(n, 2), np.zeros((n, 1)), np.full((n, 2), 4.0)])
    return Agents(0, np.zeros((0, 7)), np.array(ids), tracks, np.asarray(v, float).reshape(n, 2),
                  np.zeros((n, 0, 2)), np.zeros(n))


def truth(ids, xy, v, kinds):
    n = len(ids)
    boxes = np.column_stack([np.asarray(xy, float).reshape(n, 2), np.zeros((n, 1)), np.full((n, 2), 4.0)])
    return {"boxes": boxes, "kinds": np.array(kinds, dtype=object), "velocity": np.asarray(v, float).reshape(n, 2),
            "ids": np.array(ids)}


def test_errors_switches_misses_and_false_tracks():
    ev = TrackingEval()
    world = truth([7, 8, 9], [[10, 0], [5, 3], [50, 0]], [[2, 0], [0, 0], [0, 0]], ["vehicle", "pedestrian", "vehicle"])
    ev.update(agents([1, 2], [[10.5, 0], [5, 3]], [[1.5, 0], [0, 0]]), world)   # 9 is outside the area
    ev.update(agents([1, 3], [[10, 0.3], [5, 3]], [[2, 0], [0, 0]]), world)     # 8 is now track 3: a switch
    ev.update(agents([1, 4, 5], [[10, 0], [15, -8], [25, 12]], [[2, 0], [0, 0], [1, 0]]), world)
    # 8 missed, track 4 is nothing; track 5 is outside the area, where no actor is truth
    s = ev.summary()
    assert s["frames"] == 3 and s["matches"] == 5
    assert s["identity_switches"] == 1 and s["missed_actors"] == 1 and s["unmatched_tracks"] == 1
    np.testing.assert_allclose(s["position_error_mean_m"], (0.5 + 0 + 0.3 + 0 + 0) / 5)
    np.testing.assert_allclose(s["velocity_error_mean_mps"], 0.5 / 5)


def test_static_actors_and_far_tracks_are_not_matched():
    ev = TrackingEval()
    ev.update(agents([1], [[10, 0]], [[0, 0]]), truth([5], [[14, 0]], [[0, 0]], ["static"]))
    s = ev.summary()
    assert s["matches"] == 0 and s["unmatched_tracks"] == 1 and s["missed_actors"] == 0
    assert s["position_error_mean_m"] is None
