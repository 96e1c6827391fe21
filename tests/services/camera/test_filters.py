"""Tests for services/camera/filters.py: temporal median and depth-edge filter."""

import numpy as np
import pytest

from tmsbot.services.camera.filters import (
    DepthFilter,
    TemporalMedian,
    _median3,
    _median_sorted,
    drop_depth_edges,
)


def test_median3_equals_sorted_median_of_valid_values():
    rng = np.random.default_rng(0)
    frames = rng.integers(1, 5000, size=(3, 60, 70)).astype(np.uint16)
    frames[rng.random(frames.shape) < 0.4] = 0  # every mix of valid counts
    np.testing.assert_array_equal(_median3(frames), _median_sorted(frames))
    a, b, c = 1000, 0, 1010
    np.testing.assert_array_equal(_median_sorted(np.array([[[a]], [[b]], [[c]]], np.uint16)), [[a]])


def test_temporal_median_removes_a_one_frame_spike_and_keeps_holes():
    rng = np.random.default_rng(1)
    med = TemporalMedian(3)
    frames = [(900 + rng.integers(-2, 3, (40, 50))).astype(np.uint16) for _ in range(3)]
    frames[1][10, 10] = 2000  # a spike in one frame
    frames[2][20, 20] = 0  # a hole in the newest frame
    out = [med.apply(f) for f in frames]
    assert out[2][10, 10] < 905  # the spike is outvoted
    assert out[2][20, 20] == 0  # holes are never filled from older frames
    valid = out[2] > 0
    assert valid.sum() == valid.size - 1 and np.abs(out[2][valid].astype(int) - 900).max() <= 2
    # First frame: nothing to vote with, the frame itself.
    np.testing.assert_array_equal(out[0], frames[0])


def test_temporal_median_restarts_on_size_change_and_reset():
    med = TemporalMedian(3)
    med.apply(np.full((4, 4), 500, np.uint16))
    out = med.apply(np.full((5, 6), 700, np.uint16))
    np.testing.assert_array_equal(out, np.full((5, 6), 700))
    med.reset()
    np.testing.assert_array_equal(med.apply(np.full((5, 6), 800, np.uint16)), 800)


def test_drop_depth_edges_zeroes_both_sides_of_a_step_only():
    depth = np.full((10, 10), 1000, np.uint16)
    depth[:, 5:] = 1500  # a 500 mm step between columns 4 and 5
    depth[2, 2] = 1010  # a small step is kept
    depth[7, 7] = 0  # invalid neighbours do not make edges
    out = drop_depth_edges(depth, 30)
    assert np.all(out[:, 4] == 0) and np.all(out[:, 5] == 0)
    keep = np.ones_like(depth, bool)
    keep[:, 4:6] = False
    np.testing.assert_array_equal(out[keep], depth[keep])
    assert depth[0, 4] == 1000  # the input is left alone


def test_depth_filter_is_off_by_default_and_chains():
    depth = np.full((8, 8), 1000, np.uint16)
    off = DepthFilter()
    assert not off.active and off.apply(depth) is depth
    depth[:, 4:] = 2000
    on = DepthFilter(temporal_median_frames=3, edge_jump_mm=50)
    assert on.active
    out = on.apply(depth)
    assert np.all(out[:, 3:5] == 0) and out[0, 0] == 1000


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: drop_depth_edges(np.zeros((4, 4), np.float32), 10), "uint16"),
        (lambda: drop_depth_edges(np.zeros(4, np.uint16), 10), r"\(H, W\)"),
        (lambda: drop_depth_edges(np.zeros((4, 4), np.uint16), 0), "jump_mm must be > 0"),
        (lambda: TemporalMedian(1), "n_frames must be >= 2"),
        (lambda: DepthFilter(-1, 0), "must be >= 0"),
    ],
)
def test_rejections(call, match):
    with pytest.raises(ValueError, match=match):
        call()
