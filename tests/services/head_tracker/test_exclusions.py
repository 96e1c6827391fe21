"""Tests for services/head_tracker/exclusions.py: the pixels of known objects blanked."""

import numpy as np

from tmsbot.sim.kinect import Intrinsics

K = Intrinsics()


def test_exclusions_blank_exactly_the_pixels_of_known_objects():
    from tmsbot.services.head_tracker.cloud import depth_to_points
    from tmsbot.services.head_tracker.exclusions import CapsuleExclusion, Exclusion, mask_exclusions

    k = (K.fx, K.fy, K.cx, K.cy)
    depth = np.full((K.height, K.width), 1000, dtype=np.uint16)  # a wall 1 m away
    T_cam_box = np.eye(4)
    T_cam_box[:3, 3] = [0.05, -0.02, 1.0]
    box = Exclusion(T_cam_box, np.array([-0.03, -0.04, -0.01]), np.array([0.03, 0.04, 0.01]))
    masked = mask_exclusions(depth, k, (box,))
    assert masked is not depth and np.array_equal(mask_exclusions(depth, k, ()), depth)
    p = depth_to_points(depth, *k).reshape(K.height, K.width, 3)
    inside = box.inside(p)
    assert 400 < inside.sum() < 1000  # 6 x 8 cm at 1 m: ~22 x 29 pixels
    np.testing.assert_array_equal(masked == 0, inside)
    # A capsule (an arm link) the same way; a clip region keeps the rest of the image.
    link = CapsuleExclusion(np.array([-0.3, 0.1, 1.0]), np.array([-0.1, 0.1, 1.0]), 0.03)
    masked = mask_exclusions(depth, k, (link,))
    np.testing.assert_array_equal(masked == 0, link.inside(p))
    clip = (0, 0, int(K.cx) - 70, K.height)  # the link spans u = cx - 121 ... cx - 25
    clipped = mask_exclusions(depth, k, (link,), clip)
    assert 0 < (clipped == 0).sum() < (masked == 0).sum()
    assert not (clipped[:, clip[2] :] == 0).any()
