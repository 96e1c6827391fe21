"""Controller time to host time by the least delay (services/evaluation/clock.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from tmsbot.services.evaluation.clock import ControllerClock


def test_stamps_are_the_measurement_times_free_of_the_delay_jitter():
    rng = np.random.default_rng(3)
    offset_ns = 1_798_000_000_000_000_000  # host epoch time at the controller's start
    t_s = np.arange(0.0, 20.0, 0.008)  # 125 Hz
    # Each state arrives 0.3 ms (the least delay) to ~8 ms late: link, the stream thread, polling.
    delay_ns = 300_000 + rng.exponential(2e6, t_s.size).astype(np.int64)
    clock = ControllerClock(window_s=5.0)
    stamps = np.array(
        [
            clock.stamp_ns(t, offset_ns + round(t * 1e9) + d)
            for t, d in zip(t_s, delay_ns, strict=True)
        ]
    )
    truth = offset_ns + np.round(t_s * 1e9).astype(np.int64)
    error_ms = (stamps - truth)[t_s > 1.0] / 1e6  # after the first second's samples
    assert_allclose(error_ms, 0.3, atol=0.05)  # the least delay remains, the jitter does not
    raw_ms = (truth + delay_ns - truth)[t_s > 1.0] / 1e6
    assert raw_ms.std() > 1.5  # what stamping at receipt would have carried


def test_a_restarted_controller_starts_the_window_again():
    clock = ControllerClock(window_s=5.0)
    for t in np.arange(100.0, 101.0, 0.008):
        clock.stamp_ns(t, round(t * 1e9) + 1_000_000)
    # Restarted: its clock from 0 again, the host's offset now another.
    assert clock.stamp_ns(0.0, 5_000_000_000) == 5_000_000_000


def test_the_window_must_be_positive():
    with pytest.raises(ValueError, match="window_s must be > 0"):
        ControllerClock(window_s=0.0)
