"""Tests of services/calibrator/detection.py: the detect step's verdicts."""

import numpy as np

from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.detection import analyse_frames

K = np.array([[365.0, 0, 255.5], [0, 365.0, 211.5], [0, 0, 1]])


def test_a_blank_view_says_no_corner_grid():
    blank = np.zeros((2, 424, 512), np.uint16)
    seen = analyse_frames(blank, blank, K, bd.Checkerboard(7, 5, 0.03), CalibratorSettings())
    assert seen == "not_found: no 7x5 corner grid in the IR image"
