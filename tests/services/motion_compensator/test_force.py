"""Tests of contact mode: services/motion_compensator/force.py and its use in compensator.py.

A small closed loop stands for the rig: goals reach the coil after a transport delay and a
first-order lag (ik, the driver's smoothing, the arm), the coil presses on a scalp 5 mm below
the taught hover target (1 N/mm, 20 N s/m, as sim/scalp.py), and a sensor at 125 Hz reads the
push with a bias and noise, seeded.
"""

from collections import deque

import numpy as np
import pytest

from tmsbot.schemas.geometry import invert
from tmsbot.services.motion_compensator.compensator import Compensator
from tmsbot.services.motion_compensator.compensator_io import CoilPose, HeadSample
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.motion_compensator.force import ForceLimits, ForceLoop

# The rig of test_compensator.py: the head 0.8 m in front of the camera, the target on its crown.
T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
TARGET = (0.0, 0.0, 0.125, 1.0, 0.0, 0.0, 0.0)
T_HEAD_TARGET = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.0], [0, 0, -1, 0.125], [0, 0, 0, 1.0]])
FRAME_NS = 33_333_333
T0_NS = 1_700_000_000_000_000_000

SENSOR_NS = 8_000_000
GAP_M = 0.005
STIFFNESS_N_M = 1000.0
DAMPING_N_S_M = 20.0
BIAS = np.array([0.8, -1.2, 1.5, 0.02, -0.05, 0.01])
NOISE = np.array([0.05] * 3 + [0.002] * 3)
#: The force loop's limits as the product builds them (the compensator's default settings).
PRODUCT_LIMITS = ForceLimits.from_settings(MotionCompensatorSettings())


class Rig:
    """The compensator in a loop with a delayed, lagging coil on a compliant scalp.

    ``surface_m(t_s)``: where the scalp is along the target's axis (m from the hover target,
    into the head), moved without the tracker seeing it (a head pushing into the coil).
    """

    def __init__(self, mode: str = "contact", seed: int = 0, **kw) -> None:
        s = MotionCompensatorSettings(
            predict=False, target_T_head_coil=TARGET, initial_mode="track", target_mode=mode, **kw
        )
        self.c = Compensator(s, T0_NS)
        self.c.on_calibration(T_BASE_CAM, T0_NS)
        self.rng = np.random.default_rng(seed)
        self.t_ns = T0_NS
        self.axial_m = 0.0  # the coil along the target axis, from the hover target
        self.commanded_m = 0.0
        self.pending: deque[tuple[int, float]] = deque()
        self.depth_m = 0.0
        self.surface = lambda t_s: GAP_M
        self.frozen: np.ndarray | None = None
        self.bias = BIAS.copy()
        self.sensor_on = True
        self.poses_on = True
        #: The head's shift along the camera x (m) at t_s: tangential to the target's axis.
        self.head_x = lambda t_s: 0.0
        self.force_n: list[tuple[float, float]] = []  # (t_s, true force N)
        self.goals, self.events = [], []

    def coil(self) -> CoilPose:
        T = T_HEAD_TARGET.copy()
        T[:3, 3] += self.axial_m * T[:3, 2]
        return CoilPose(self.t_ns, T_BASE_CAM @ T_CAM_HEAD @ T)

    def _take(self, out) -> None:
        for g in out.goals:
            T_head_goal = invert(T_BASE_CAM @ T_CAM_HEAD) @ g.T_base_coil
            axial = float((T_head_goal[:3, 3] - T_HEAD_TARGET[:3, 3]) @ T_HEAD_TARGET[:3, 2])
            self.pending.append((self.t_ns + 40_000_000, axial))  # ik + driver + arm delay
            self.goals.append((self.t_ns, g.mode, axial))
        self.events += out.events

    def run(self, seconds: float) -> None:
        dt_ns = 1_000_000
        end = self.t_ns + int(seconds * 1e9)
        while self.t_ns < end:
            self.t_ns += dt_ns
            t = self.t_ns
            while self.pending and self.pending[0][0] <= t:
                self.commanded_m = self.pending.popleft()[1]
            # 50 ms first-order lag: the driver's command smoothing.
            self.axial_m += (self.commanded_m - self.axial_m) * (dt_ns * 1e-9 / 0.05)
            depth = self.axial_m - self.surface((t - T0_NS) * 1e-9)
            rate = (depth - self.depth_m) / (dt_ns * 1e-9)
            self.depth_m = depth
            force = max(0.0, STIFFNESS_N_M * depth + DAMPING_N_S_M * rate) if depth > 0 else 0.0
            self.force_n.append(((t - T0_NS) * 1e-9, force))
            if self.poses_on and (t - T0_NS) % FRAME_NS < dt_ns:
                T_cam_head = T_CAM_HEAD.copy()
                T_cam_head[0, 3] += self.head_x((t - T0_NS) * 1e-9)
                pose = HeadSample(t, T_cam_head, 1, source_stamp_ns=t)
                self._take(self.c.on_head_pose(pose, t, self.coil()))
            if (t - T0_NS) % 20_000_000 < dt_ns:
                self._take(self.c.on_tick(0.02, t, self.coil()))
            if self.sensor_on and (t - T0_NS) % SENSOR_NS < dt_ns:
                w = np.zeros(6)
                w[2] = -force  # the scalp pushes the coil back along -z (flange z = coil z)
                w = w + self.bias + self.rng.normal(0.0, 1.0, 6) * NOISE
                if self.frozen is not None:
                    w = self.frozen
                self._take(self.c.on_wrench(t, w, t, self.coil()))

    def forces(self, after_s: float) -> np.ndarray:
        return np.array([f for t, f in self.force_n if t >= after_s])

    def kinds(self) -> list[tuple[str, str]]:
        return [(e.kind, e.action) for e in self.events]


def test_zeroing_removes_the_bias_and_refuses_without_free_air():
    rng = np.random.default_rng(2)
    loop = ForceLoop(PRODUCT_LIMITS, np.eye(4))
    t = T0_NS
    assert loop.engage(t) is not None  # no reading at all: stale
    for _ in range(5):
        t += SENSOR_NS
        loop.on_reading(t, BIAS + rng.normal(0.0, 1.0, 6) * NOISE)
    assert "free-air readings" in loop.engage(t).detail
    for _ in range(40):
        t += SENSOR_NS
        loop.on_reading(t, BIAS + rng.normal(0.0, 1.0, 6) * NOISE)
    assert loop.engage(t) is None and loop.state == "engaged"
    np.testing.assert_allclose(loop.bias, BIAS, atol=0.03)  # 38 readings of 0.05 N noise
    pressed = loop.bias + [0, 0, -2.0, 0, 0, 0]
    assert loop.axial_force_n(pressed) == pytest.approx(2.0, abs=1e-9)


def test_a_repeated_reading_is_no_free_air():
    """A frozen sensor repeats the reading it froze at (maybe 3 N in contact): zeroed on it,
    the loop would take that push for free air."""
    loop = ForceLoop(PRODUCT_LIMITS, np.eye(4))
    t = T0_NS
    pressed = BIAS + [0.0, 0.0, -3.0, 0.0, 0.0, 0.0]
    for _ in range(15):
        t += SENSOR_NS
        loop.on_reading(t, pressed)
    assert "1 free-air readings" in loop.engage(t).detail
    rng = np.random.default_rng(4)
    for _ in range(40):  # unfrozen: fresh readings of free air, the window's 0.3 s
        t += SENSOR_NS
        loop.on_reading(t, BIAS + rng.normal(0.0, 1.0, 6) * NOISE)
    assert loop.engage(t) is None
    assert abs(loop.last[1]) < 0.2  # zeroed on free air, not on the frozen 3 N


def test_a_damped_ripple_is_no_jump_and_a_bias_step_is():
    """The scalp's damping turns the coil's velocity ripple into force at once: readings
    that swing 1.8 N from one to the next (sudden_turns' worst) are no sensor fault; a
    2 N step of the level is, within three readings."""
    rng = np.random.default_rng(5)
    loop = ForceLoop(PRODUCT_LIMITS, np.eye(4))
    t = T0_NS
    for _ in range(40):
        t += SENSOR_NS
        loop.on_reading(t, BIAS + rng.normal(0.0, 1.0, 6) * NOISE)
    assert loop.engage(t) is None
    for i in range(260):
        t += SENSOR_NS
        # The touch (3 N in 0.5 s), then a 30 Hz ripple of +-0.9 N.
        ripple = 0.9 * np.sin(2 * np.pi * 30.0 * i * SENSOR_NS * 1e-9) if i >= 60 else 0.0
        w = loop.bias + [0.0, 0.0, -(3.0 * min(i / 60, 1.0) + ripple), 0.0, 0.0, 0.0]
        assert loop.on_reading(t, w + rng.normal(0.0, 1.0, 6) * NOISE) is None, i
    results = []
    for _ in range(3):  # the level steps from 3 to 5 N
        t += SENSOR_NS
        w = loop.bias + [0.0, 0.0, -5.0, 0.0, 0.0, 0.0] + rng.normal(0.0, 1.0, 6) * NOISE
        results.append(loop.on_reading(t, w))
    faults = [r for r in results if r is not None]
    assert faults and faults[0][0] == "fault" and "jump" in faults[0][1].detail, results


def test_contact_settles_on_a_static_head_within_one_second():
    rig = Rig()
    rig.run(4.0)
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    t = np.array([t for t, _ in rig.force_n])
    f = np.array([f for _, f in rig.force_n])
    touch_s = t[np.argmax(f > 0)]
    outside = np.nonzero(np.abs(f - 3.0) > 0.3)[0]
    settled_s = t[outside[-1]] - touch_s
    assert settled_s <= 1.0, f"settled {settled_s:.2f} s after the first touch"
    late = rig.forces(3.0)
    assert abs(late.mean() - 3.0) < 0.05 and late.std() < 0.1, (late.mean(), late.std())
    # The bias (1.5 N along z) was zeroed: else the loop would hold 3 + 1.5 N.
    np.testing.assert_allclose(rig.c.force.bias[2], BIAS[2], atol=0.05)
    assert all(mode == "track" for _, mode, _ in rig.goals)  # contact goals travel as track


def test_force_above_the_limit_backs_off_along_the_axis_and_holds():
    rig = Rig(force_limit_n=6.0)
    rig.run(3.0)
    # The head pushes into the coil at 60 mm/s, unseen by the tracker (no feed-forward).
    rig.surface = lambda t_s: GAP_M - float(np.clip(t_s - 3.0, 0.0, 0.3)) * 0.06
    rig.run(1.0)
    assert ("force", "retract") in rig.kinds(), rig.kinds()
    assert rig.c.mode == "hold"
    retracts = [a for _, mode, a in rig.goals if mode == "retract"]
    assert len(retracts) == 1
    # 30 mm back along the axis from the last contact goal.
    last_contact = [a for _, mode, a in rig.goals if mode == "track"][-1]
    assert retracts[0] == pytest.approx(last_contact - 0.03, abs=1e-6)
    assert max(f for _, f in rig.force_n) < 6.0 + 3.0  # the limit plus the loop's delay
    # The head went back (the push is over): force_reapproach_s later the coil approaches
    # the target again, announced, and touches at the set force.
    rig.surface = lambda t_s: GAP_M
    n_events = len(rig.events)
    rig.run(6.0)
    later = [(e.kind, e.action, e.detail) for e in rig.events[n_events:]]
    assert any(k == "force" and a == "resume" and "approach" in d for k, a, d in later), later
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(9.5).mean() - 3.0) < 0.1


def test_frozen_sensor_stops_the_loop_and_returns_to_hover():
    rig = Rig()
    rig.run(3.0)
    rig.frozen = np.array(BIAS + [0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    rig.run(1.5)
    assert ("force", "retract") in rig.kinds()
    details = [e.detail for e in rig.events if e.kind == "force"]
    assert any("frozen" in d for d in details), details
    assert rig.c.force.state == "idle" and rig.c.force.dz_m == 0.0
    assert rig.goals[-1][2] == pytest.approx(0.0, abs=1e-9)  # back at the hover target
    assert rig.forces(4.3).max() == 0.0  # off the scalp
    # Still frozen: no zeroing on repeated readings, the coil stays at hover.
    rig.run(1.0)
    assert rig.c.force.state == "idle" and rig.forces(4.6).max() == 0.0
    # The sensor comes back: re-zeroed in free air, contact again, announced.
    rig.frozen = None
    rig.run(2.5)
    resumes = [e.detail for e in rig.events if (e.kind, e.action) == ("force", "resume")]
    assert resumes and "frozen" in resumes[-1], resumes
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(7.5).mean() - 3.0) < 0.1


def test_bias_step_and_stale_wrench_return_to_hover():
    rig = Rig()
    rig.run(3.0)
    rig.bias = rig.bias + [0.0, 0.0, -4.0, 0.0, 0.0, 0.0]  # reads as 4 N more push
    rig.run(1.5)
    details = [e.detail for e in rig.events if e.kind == "force"]
    assert any("jump" in d for d in details), details
    assert max(f for t, f in rig.force_n if t >= 3.0) < 3.5  # it pulled back, never pressed
    # Back at hover the new bias is zeroed away: contact again at the true 3 N.
    rig.run(2.0)
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(6.0).mean() - 3.0) < 0.1
    rig = Rig(seed=1)
    rig.run(3.0)
    rig.sensor_on = False
    rig.run(1.5)
    details = [e.detail for e in rig.events if e.kind == "force"]
    assert "no fresh F/T reading" in details[-1] and rig.c.force.state == "idle"
    assert rig.forces(4.3).max() == 0.0 and rig.c.force.dz_m == 0.0
    # A stale link is no sensor fault: with fresh readings it re-zeroes and touches again.
    rig.sensor_on = True
    rig.run(2.5)
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(6.5).mean() - 3.0) < 0.1


def test_hover_mode_behaves_as_before_whatever_the_sensor_says():
    hover = Rig(mode="hover")
    hover.run(2.0)
    plain = Rig(mode="hover")
    plain.sensor_on = False
    plain.run(2.0)
    assert hover.goals == plain.goals and len(hover.goals) > 50
    assert all(a == pytest.approx(0.0, abs=1e-12) for _, _, a in hover.goals)
    assert hover.c.mode == "track" and hover.events == [] and hover.forces(0.0).max() == 0.0


def test_a_sensor_that_keeps_failing_is_not_retried_past_the_budget():
    rig = Rig(force_max_rearms=2)
    t_s = 3.0
    rig.run(t_s)
    for _ in range(3):
        rig.bias = rig.bias + [0.0, 0.0, -4.0, 0.0, 0.0, 0.0]
        rig.run(3.0)
    holds = [e.detail for e in rig.events if (e.kind, e.action) == ("force", "hold")]
    assert any("re-arms" in d for d in holds), holds
    assert rig.c.mode == "track" and rig.c.force.state == "idle"
    assert rig.forces(11.5).max() == 0.0  # at hover, waiting for the operator


def test_a_gap_in_the_head_poses_backs_off_without_a_goal_jump_then_contact_again():
    """The wrench and the head poses stop together (a starved machine): pressed on a head
    not seen, the coil backs off; the loop's release of its offset meanwhile is no goal jump
    for the step gate (counted as one, with the last goal over 500 ms old, every goal after
    was refused), and once poses come again the coil approaches and touches again."""
    rig = Rig()
    rig.run(3.0)
    assert rig.c.force.state == "engaged" and rig.c.force.dz_m > 0.007
    rig.sensor_on = rig.poses_on = False
    rig.run(0.8)
    kinds = rig.kinds()
    assert ("stale", "retract") in kinds, kinds
    rig.sensor_on = rig.poses_on = True
    rig.run(8.0)  # 1 s wait, the approach from 30 mm back, the seek
    steps = [e.detail for e in rig.events if e.kind == "step"]
    assert not steps, steps
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(11.0).mean() - 3.0) < 0.1


def test_a_head_too_fast_to_follow_in_contact_backs_the_coil_off_then_contact_again():
    """Held pressed while the head goes on too fast to follow, the head would press the
    coil: in contact a pose gate's refusal retracts; once the head may be followed again
    the coil approaches and touches again, announced."""
    rig = Rig()
    rig.run(3.0)
    # 20 mm out and back at 0.2 m/s (twice the compensator's 0.10 m/s limit).
    rig.head_x = lambda t_s: 0.02 * max(0.0, 1.0 - abs(t_s - 3.1) / 0.1)
    n_events = len(rig.events)
    rig.run(0.5)
    kinds = [(e.kind, e.action) for e in rig.events[n_events:]]
    assert ("speed", "retract") in kinds, kinds
    assert rig.c.mode == "hold" and rig.c.force.dz_m == 0.0
    assert [m for _, m, _ in rig.goals].count("retract") == 1
    rig.run(6.0)
    resumes = [e.detail for e in rig.events if (e.kind, e.action) == ("force", "resume")]
    assert any("approaching" in d for d in resumes), resumes
    assert rig.c.mode == "contact" and rig.c.force.state == "engaged"
    assert abs(rig.forces(9.0).mean() - 3.0) < 0.1


def test_the_loop_takes_every_limit_from_the_settings():
    """One source: each ForceLimits field is a compensator setting (the wrench age once
    disagreed, 50 ms here against 100 ms in the settings the product ran with)."""
    s = MotionCompensatorSettings(max_wrench_age_ms=70.0, force_limit_n=6.0, contact_force_n=2.0)
    limits = ForceLimits.from_settings(s)
    assert (limits.max_age_ms, limits.limit_n, limits.set_n) == (70.0, 6.0, 2.0)
    c = Compensator(s, T0_NS)
    assert c.force.limits == limits
    with pytest.raises(TypeError):
        ForceLimits()  # no defaults of its own
