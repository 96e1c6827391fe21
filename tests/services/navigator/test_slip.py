"""Slip of the head reference: no event on fresh views of a still head, an event within 2 s
when the tracker's head frame is re-initialised 3 mm off; the rule on plain arrays."""

from __future__ import annotations

import numpy as np
import pytest
from navigator_scene import make_case

from tmsbot.schemas.geometry import make_transform
from tmsbot.services.navigator.registration import register_face
from tmsbot.services.navigator.slip import SlipMonitor

#: A re-fit needs ~10 frames of the camera (0.33 s at 30 Hz) and ~0.1 s of ICP.
REFIT_PERIOD_NS = 450_000_000


def test_rule_on_arrays():
    target = np.array([[0.0, 0.0, 100.0]])
    mon = SlipMonitor(np.eye(4), tre_in_use_mm=0.5, targets_mri_mm=target, window=3)
    rng = np.random.default_rng(0)
    for k in range(20):  # noise of 0.5 mm a re-fit: never a slip
        jitter = make_transform(np.eye(3), rng.normal(0.0, 0.5e-3 / np.sqrt(3), 3))
        assert mon.update(jitter, 0.5, k) is None
    shifted = make_transform(np.eye(3), [0.004, 0.0, 0.0])
    events = [mon.update(shifted, 0.5, 100 + k) for k in range(3)]
    # One shifted re-fit among three still ones is not a slip; by the window's end it is.
    assert events[0] is None
    (event,) = [e for e in events if e is not None]
    assert event.drift_mm > event.limit_mm >= 1.5
    assert event.first_stamp_ns < event.stamp_ns
    assert mon.update(shifted, 0.5, 200) is None and mon.event is event  # latched
    mon.accept(shifted, 0.5)
    assert mon.event is None
    assert mon.update(np.full((4, 4), np.nan), 0.5, 300) is None
    with pytest.raises(ValueError, match="window must be >= 1"):
        SlipMonitor(np.eye(4), 0.5, target, window=0)


@pytest.mark.slow
def test_still_head_no_event_and_a_3_mm_slip_within_2_s():
    case = make_case("average", seed=300)
    reg = register_face(case.scalp, case.cloud_m)
    tre = float(reg.predicted_tre_mm(case.target_mri_mm)[0])
    mon = SlipMonitor(reg.T_frame_mri, tre, case.target_mri_mm)
    stamp = 0
    for seed in range(301, 307):  # fresh frames of the still head: no slip
        view = make_case("average", seed=seed)
        refit = register_face(case.scalp, view.cloud_m, T_init=reg.T_frame_mri)
        stamp += REFIT_PERIOD_NS
        assert mon.update(refit.T_frame_mri, refit.predicted_tre_mm(case.target_mri_mm)[0],
                          stamp) is None, mon.limit_mm()  # fmt: skip
    # The tracker re-initialised 3 mm off: every later cloud is 3 mm shifted in its frame.
    off = make_transform(np.eye(3), np.array([0.002, -0.002, 0.001]) * 3.0 / np.sqrt(9.0))
    slip_at = stamp
    event = None
    for seed in range(307, 315):
        view = make_case("average", seed=seed)
        cloud = view.cloud_m @ off[:3, :3].T + off[:3, 3]
        refit = register_face(case.scalp, cloud, T_init=reg.T_frame_mri)
        stamp += REFIT_PERIOD_NS
        event = mon.update(refit.T_frame_mri, refit.predicted_tre_mm(case.target_mri_mm)[0], stamp)
        if event is not None:
            break
    assert event is not None, "a 3 mm slip went unnoticed"
    assert (event.stamp_ns - slip_at) * 1e-9 <= 2.0
    assert 2.0 < event.drift_mm < 4.5
