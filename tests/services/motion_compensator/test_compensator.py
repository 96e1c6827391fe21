"""Tests of services/motion_compensator/compensator.py: the pure core, with plain arrays."""

import numpy as np
import pytest

from tmsbot.schemas.geometry import invert
from tmsbot.services.motion_compensator.compensator import Compensator
from tmsbot.services.motion_compensator.compensator_io import CoilPose, HeadSample
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.safety_types import Verdict

T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
#: On the crown, coil z pointing down into the head: (x, y, z, qx, qy, qz, qw).
TARGET = (0.0, 0.0, 0.125, 1.0, 0.0, 0.0, 0.0)
T_HEAD_TARGET = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.0], [0, 0, -1, 0.125], [0, 0, 0, 1.0]])
FRAME_NS = 33_333_333
T0_NS = 1_700_000_000_000_000_000


def settings(**kw) -> MotionCompensatorSettings:
    kw.setdefault("predict", False)
    return MotionCompensatorSettings(**kw)


def head_at(dx_m: float = 0.0) -> np.ndarray:
    T = T_CAM_HEAD.copy()
    T[0, 3] += dx_m
    return T


def sample(stamp_ns: int, dx_m: float = 0.0, state: str = "TRACKING", ref: int = 1):
    T = head_at(dx_m) if state == "TRACKING" else None
    return HeadSample(stamp_ns, T, ref, state=state, source_stamp_ns=stamp_ns)


def coil_at_target(stamp_ns: int, dx_m: float = 0.0) -> CoilPose:
    return CoilPose(stamp_ns, T_BASE_CAM @ head_at(dx_m) @ T_HEAD_TARGET)


def tracking(**kw) -> Compensator:
    c = Compensator(settings(target_T_head_coil=TARGET, initial_mode="track", **kw), T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    return c


def test_track_sends_the_chained_goal_for_each_tracked_pose():
    c = tracking()
    t = T0_NS
    for i in range(3):
        t += FRAME_NS
        out = c.on_head_pose(sample(t, dx_m=0.001 * i), t, coil_at_target(t))
        assert [g.mode for g in out.goals] == ["track"] and out.events == []
        np.testing.assert_allclose(
            out.goals[0].T_base_coil, T_BASE_CAM @ head_at(0.001 * i) @ T_HEAD_TARGET, atol=1e-12
        )
        assert out.goals[0].stamp_ns == t and out.goals[0].source_stamp_ns == t
    assert c.goals == 3


def test_prediction_leads_a_moving_head_by_its_age_and_the_downstream_delay():
    c = tracking(predict=True, downstream_delay_ms=50.0)
    speed_m_s = 0.03
    t = T0_NS
    for i in range(6):
        t = T0_NS + i * FRAME_NS
        out = c.on_head_pose(sample(t, dx_m=speed_m_s * i * FRAME_NS * 1e-9), t, None)
    x_goal = (invert(T_BASE_CAM) @ out.goals[0].T_base_coil @ invert(T_HEAD_TARGET))[0, 3]
    x_now = speed_m_s * 5 * FRAME_NS * 1e-9
    np.testing.assert_allclose(x_goal - x_now, speed_m_s * 0.050, atol=1e-6)


def test_stale_lost_and_no_calibration_hold_once_per_transition():
    c = Compensator(settings(target_T_head_coil=TARGET, initial_mode="track"), T0_NS)
    t = T0_NS + FRAME_NS
    out = c.on_head_pose(sample(t), t, None)
    assert out.goals == [] and [e.kind for e in out.events] == ["no_calibration"]
    c.on_calibration(T_BASE_CAM, t)
    # A pose older than max_pose_age_ms (100 ms) when handled: stale, no goal.
    t += FRAME_NS
    out = c.on_head_pose(sample(t - 150_000_000), t, None)
    assert out.goals == [] and [(e.kind, e.action) for e in out.events] == [("stale", "hold")]
    t += FRAME_NS
    out = c.on_head_pose(sample(t - 150_000_000), t, None)
    assert out.events == []  # announced once, not per frame
    t += FRAME_NS
    out = c.on_head_pose(sample(t, state="LOST"), t, None)
    assert out.goals == [] and [e.kind for e in out.events] == ["lost"]
    t += FRAME_NS
    out = c.on_head_pose(sample(t), t, None)
    assert len(out.goals) == 1 and [e.kind for e in out.events] == ["resume"]
    # No pose at all for longer than max_pose_age_ms is said on the tick.
    out = c.on_tick(0.02, t + 200_000_000, None)
    assert [e.kind for e in out.events] == ["stale"]


def test_a_pose_in_another_frame_raises_and_refuse_announces_it():
    c = tracking()
    bad = HeadSample(T0_NS, T_CAM_HEAD, 1, frame_id="base")
    with pytest.raises(ValueError, match="frame 'base'"):
        c.on_head_pose(bad, T0_NS, None)
    out = c.refuse(Verdict("invalid", "frame"), T0_NS)
    assert [e.kind for e in out.events] == ["invalid"]


def test_a_head_too_fast_is_refused_and_retracts_when_asked():
    c = tracking(retract_on_kinds=("speed",))
    t = T0_NS
    for _ in range(3):
        t += FRAME_NS
        last = c.on_head_pose(sample(t), t, coil_at_target(t)).goals[0]
    t += FRAME_NS
    out = c.on_head_pose(sample(t, dx_m=0.03), t, coil_at_target(t))  # 0.9 m/s
    assert [(e.kind, e.action) for e in out.events] == [("speed", "retract")]
    assert [g.mode for g in out.goals] == ["retract"]
    expected = last.T_base_coil.copy()
    expected[:3, 3] -= 0.03 * expected[:3, 2]
    np.testing.assert_allclose(out.goals[0].T_base_coil, expected, atol=1e-12)
    assert c.mode == "hold"
    t += FRAME_NS
    assert c.on_head_pose(sample(t, dx_m=0.03), t, coil_at_target(t)).goals == []


def test_a_goal_jump_beyond_the_step_limit_is_refused():
    c = tracking()
    t = T0_NS + FRAME_NS
    assert c.on_head_pose(sample(t), t, coil_at_target(t)).goals
    # The head stands still but the calibration moves 20 mm: more than max_step_m (5 mm) plus
    # what the head may move at its speed limit in a frame (3.3 mm).
    T_moved = T_BASE_CAM.copy()
    T_moved[0, 3] += 0.02
    c.on_calibration(T_moved, t)
    t += FRAME_NS
    out = c.on_head_pose(sample(t), t, None)  # the step from the last goal, not from the coil
    assert out.goals == [] and [e.kind for e in out.events] == ["step"]


def test_teach_takes_the_fitted_head_pose_at_the_request_stamp():
    c = Compensator(settings(), T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    rng = np.random.default_rng(0)
    t = T0_NS
    for _ in range(20):  # a still head with 0.2 mm of tracking noise
        t += FRAME_NS
        c.on_head_pose(sample(t, dx_m=float(rng.normal(0.0, 2e-4))), t, None)
    assert c.mode == "hold" and c.T_head_coil is None
    coil = coil_at_target(t)
    out = c.on_request("teach_target", t - 5 * FRAME_NS, t, coil)
    assert out.target_changed and out.goals == []
    # The fit over the window averages the noise: well within one frame's 0.2 mm sigma.
    np.testing.assert_allclose(c.T_head_coil, T_HEAD_TARGET, atol=1.5e-4)
    assert c.target_reference_ns == 1


def test_teach_is_refused_without_calibration_near_pose_or_coil_and_inside_the_head():
    c = Compensator(settings(), T0_NS)
    t = T0_NS + FRAME_NS
    c.on_head_pose(sample(t), t, None)
    out = c.on_request("teach_target", t, t, coil_at_target(t))
    assert [e.kind for e in out.events] == ["no_calibration"]
    c.on_calibration(T_BASE_CAM, t)
    out = c.on_request("teach_target", t - 10**9, t, coil_at_target(t))
    assert [e.kind for e in out.events] == ["stale"]  # no head pose near the stamp
    out = c.on_request("teach_target", t, t, None)
    assert out.events == [] and c.T_head_coil is None  # same kind: latched, still refused
    deep = T_BASE_CAM @ T_CAM_HEAD  # the coil at the head's centre: 120 mm inside the model
    out = c.on_request("teach_target", t, t, None, T_base_coil=deep)
    assert [e.kind for e in out.events] == ["proximity"] and c.T_head_coil is None


def taught_and_tracking(**kw) -> tuple[Compensator, int]:
    """A compensator taught at the coil on the still head (reference 1), tracking; its clock."""
    c = Compensator(settings(**kw), T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    t = T0_NS
    for _ in range(5):
        t += FRAME_NS
        c.on_head_pose(sample(t), t, None)
    c.on_request("teach_target", t, t, coil_at_target(t))
    c.on_request("track", t, t, None)
    t += FRAME_NS
    assert c.on_head_pose(sample(t), t, coil_at_target(t)).goals
    return c, t


def test_a_new_head_reference_voids_the_taught_target():
    c, t = taught_and_tracking()
    t += FRAME_NS
    out = c.on_head_pose(sample(t, ref=2), t, coil_at_target(t))
    assert out.goals == [] and [e.kind for e in out.events] == ["lost"]
    assert "teach again" in out.events[0].detail


def test_a_new_head_frame_does_not_retract_the_held_coil_for_its_shift_alone():
    """After a tracker restart the new head frame's origin sits a few mm from the old one:
    the held coil is judged against its own clearance at the new frame's first pose, not the
    old target's depth (3 of 6 restarts in the fault suite retracted for the shift alone);
    a head that then comes into the coil still backs it off."""
    # The bar is the target's own clearance (5 mm here), as for a coil taught on the scalp.
    c, t = taught_and_tracking(min_clearance_m=0.01)

    def new_frame(stamp_ns: int, up_m: float) -> HeadSample:
        T = T_CAM_HEAD.copy()
        T[2, 3] += up_m  # the head frame's z points at the coil on the crown: "closer"
        return HeadSample(stamp_ns, T, 2, state="TRACKING", source_stamp_ns=stamp_ns)

    held = coil_at_target(t).T_base_coil
    for up_m in (0.003, 0.0035, 0.003):  # the frame shift (3 mm > the 2 mm margin), noise
        t += FRAME_NS
        out = c.on_head_pose(new_frame(t, up_m), t, CoilPose(t, held))
        assert [g.mode for g in out.goals] == [], out.goals
    t += FRAME_NS
    out = c.on_head_pose(new_frame(t, 0.0055), t, CoilPose(t, held))  # 2.5 mm further in
    assert [g.mode for g in out.goals] == ["retract"]


def test_approach_follows_a_path_to_the_target_then_tracks():
    c = Compensator(settings(target_T_head_coil=TARGET, approach_rate_hz=50.0), T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    # The coil starts 80 mm above the target along the head's z (outside the head).
    start = T_HEAD_TARGET.copy()
    start[2, 3] += 0.08
    coil = T_BASE_CAM @ T_CAM_HEAD @ start
    t = T0_NS
    c.on_request("approach", t, t, None)
    modes, last = [], None
    for _ in range(2000):
        t += 20_000_000
        c.on_head_pose(sample(t), t, CoilPose(t, coil))
        out = c.on_tick(0.02, t, CoilPose(t, coil))
        modes += [g.mode for g in out.goals]
        if out.goals:
            last = coil = out.goals[-1].T_base_coil  # a perfect arm: the coil is at the goal
        if c.mode == "track":
            break
    assert c.mode == "track" and modes and set(modes) == {"approach"}
    np.testing.assert_allclose(last, T_BASE_CAM @ T_CAM_HEAD @ T_HEAD_TARGET, atol=1e-4)
    t += 20_000_000
    assert [g.mode for g in c.on_head_pose(sample(t), t, CoilPose(t, coil)).goals] == ["track"]


def test_approach_without_a_coil_pose_or_head_holds_and_says_why():
    c = Compensator(settings(target_T_head_coil=TARGET), T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    c.on_request("approach", T0_NS, T0_NS, None)
    out = c.on_tick(0.02, T0_NS, None)
    assert out.goals == [] and [e.kind for e in out.events] == ["lost"]  # no head pose yet
    t = T0_NS + FRAME_NS
    c.on_head_pose(sample(t), t, None)
    out = c.on_tick(0.02, t, None)
    assert out.goals == [] and [e.kind for e in out.events] == ["stale"]
    assert "coil pose" in out.events[0].detail


def test_hold_request_stops_goals_and_track_resumes():
    c = tracking()
    t = T0_NS + FRAME_NS
    c.on_request("hold", t, t, None)
    assert c.on_head_pose(sample(t), t, coil_at_target(t)).goals == []
    c.on_request("track", t, t, None)
    t += FRAME_NS
    assert len(c.on_head_pose(sample(t), t, coil_at_target(t)).goals) == 1


def test_estop_holds_everything_and_its_release_waits_for_a_request():
    c = tracking()
    t = T0_NS + FRAME_NS
    out = c.on_estop(True, "", t)
    assert [(e.kind, e.action) for e in out.events] == [("estop", "stop")]
    assert c.on_head_pose(sample(t), t, coil_at_target(t)).goals == []
    out = c.on_request("track", t, t, None)
    assert [e.kind for e in out.events] == ["estop"] and c.mode == "hold"
    out = c.on_estop(False, "", t)
    assert [e.kind for e in out.events] == ["resume"]
    t += FRAME_NS
    assert c.on_head_pose(sample(t), t, coil_at_target(t)).goals == []  # still holding
    c.on_request("track", t, t, None)
    t += FRAME_NS
    assert len(c.on_head_pose(sample(t), t, coil_at_target(t)).goals) == 1


def _pause_then_reappear(c: Compensator, t: int, pause_s: float, moved_m: float):
    """Track a still head, pause ``pause_s`` (no pose; the coil held at the target), then the
    head reappears ``moved_m`` along x. Returns (clock, the held coil (4, 4), the output)."""
    for _ in range(5):
        t += FRAME_NS
        c.on_head_pose(sample(t), t, coil_at_target(t))
    held = coil_at_target(t).T_base_coil
    t += int(pause_s * 1e9)
    out = c.on_head_pose(sample(t, dx_m=moved_m), t, CoilPose(t, held))
    return t, held, out


def _follow(c: Compensator, t: int, coil: np.ndarray, moved_m: float, ticks: int = 2000):
    """A perfect arm following the compensator's goals at 50 Hz, the head still at
    ``moved_m``. Returns (goals, events, clock)."""
    goals, events = [], []
    for _ in range(ticks):
        t += 20_000_000
        out = c.on_head_pose(sample(t, dx_m=moved_m), t, CoilPose(t, coil))
        out_tick = c.on_tick(0.02, t, CoilPose(t, coil))
        for o in (out, out_tick):
            goals += o.goals
            events += o.events
            if o.goals:
                coil = o.goals[-1].T_base_coil
        if c.mode == "track" and goals and goals[-1].mode == "track":
            break
    return goals, events, t


@pytest.mark.parametrize(("pause_s", "moved_m"), [(3.0, 0.008), (10.0, 0.04)])
def test_a_step_hold_after_a_pause_reapproaches_by_itself_paced(pause_s, moved_m):
    """After a pause the head is more than a step from the held coil: the step gate still
    refuses the jump, then a paced re-approach brings the coil to the target and tracking
    resumes, every goal within the step limit of the one before. Before ``resume=auto`` the
    compensator held for good here (the fault suite's camera SIGSTOP failed 1 run in 3-5)."""
    c = tracking()
    t, held, out = _pause_then_reappear(c, T0_NS, pause_s, moved_m)
    assert out.goals == [] and [(e.kind, e.action) for e in out.events] == [("step", "hold")]
    assert c.mode == "approach"
    goals, events, t = _follow(c, t, held, moved_m)
    resumes = [e for e in events if e.kind == "resume"]
    assert len(resumes) == 1 and "re-approach after a step hold" in resumes[0].detail, events
    assert f"after {pause_s * 1e3:.0f} ms" in resumes[0].detail
    assert [g.mode for g in goals[:-1]] == ["approach"] * (len(goals) - 1)
    assert goals[-1].mode == "track" and c.mode == "track"
    s = c.settings
    previous = held
    for g in goals:
        step_m = float(np.linalg.norm(g.T_base_coil[:3, 3] - previous[:3, 3]))
        assert step_m <= s.max_step_m, step_m
        previous = g.T_base_coil
    np.testing.assert_allclose(
        goals[-1].T_base_coil, T_BASE_CAM @ head_at(moved_m) @ T_HEAD_TARGET, atol=1e-4
    )
    # Paced at the approach speed: no faster than approach_speed_m_s over the path.
    duration_s = (goals[-1].stamp_ns - goals[0].stamp_ns) * 1e-9
    assert moved_m / duration_s <= s.approach_speed_m_s * 1.01


def test_a_step_hold_after_a_pause_waits_for_the_operator_with_resume_operator():
    c = tracking(resume="operator")
    t, held, out = _pause_then_reappear(c, T0_NS, 3.0, 0.008)
    assert [e.kind for e in out.events] == ["step"] and c.mode == "track"
    goals, events, _ = _follow(c, t, held, 0.008, ticks=100)
    assert goals == [] and events == []  # held, said once


def test_a_jump_between_quick_goals_stays_a_hold():
    """A step refused against a goal of a moment ago (no pause) is no reason to move on."""
    c = tracking()
    t = T0_NS + FRAME_NS
    c.on_head_pose(sample(t), t, coil_at_target(t))
    T_moved = T_BASE_CAM.copy()
    T_moved[0, 3] += 0.02
    c.on_calibration(T_moved, t)
    t += FRAME_NS
    out = c.on_head_pose(sample(t), t, None)
    assert [e.kind for e in out.events] == ["step"] and c.mode == "track"


def test_an_operator_request_cancels_a_reapproach():
    c = tracking()
    t, held, _ = _pause_then_reappear(c, T0_NS, 3.0, 0.02)
    assert c.mode == "approach"
    c.on_request("hold", t, t, CoilPose(t, held))
    assert c.mode == "hold" and c._rejoining is None


def test_a_reapproach_is_planned_on_steady_poses_not_on_the_first_one_after_a_stall():
    """After a stall the tracker's first pose can be a wrong registration (the fault suite saw
    a 65 mm goal jump for a 40 mm move, LOST on the next frame): the re-approach waits for
    ``plan_steady_poses`` consistent poses and is planned in their head frame."""
    c = tracking()
    t, held, out = _pause_then_reappear(c, T0_NS, 10.0, 0.065)  # the wrong first pose
    assert [e.kind for e in out.events] == ["step"] and c.mode == "approach"
    assert c.on_tick(0.02, t, CoilPose(t, held)).goals == []  # not planned on it
    t += FRAME_NS
    c.on_head_pose(sample(t, state="LOST"), t, CoilPose(t, held))
    goals, events, _ = _follow(c, t, held, 0.04)
    resumes = [e for e in events if e.kind == "resume" and "re-approach" in e.detail]
    assert len(resumes) == 1 and "40.0 mm from the target" in resumes[0].detail, resumes
    assert goals[-1].mode == "track"
    np.testing.assert_allclose(
        goals[-1].T_base_coil, T_BASE_CAM @ head_at(0.04) @ T_HEAD_TARGET, atol=1e-4
    )


def test_a_path_whose_next_pose_jumps_is_planned_again_from_the_coil():
    """The head estimate moves 20 mm while a path is followed (seen after a wrong pose was
    corrected): the path is planned again from the coil, not caught up with in a straight
    line by the speed limit (which once cut into the head)."""
    c = tracking()
    t, held, _ = _pause_then_reappear(c, T0_NS, 3.0, 0.03)
    coil = held
    for _ in range(20):  # start the re-approach and follow it a little
        t += 20_000_000
        c.on_head_pose(sample(t, dx_m=0.03), t, CoilPose(t, coil))
        out = c.on_tick(0.02, t, CoilPose(t, coil))
        if out.goals:
            coil = out.goals[-1].T_base_coil
    assert c.mode == "approach" and c.path is not None
    t += 1_000_000_000  # a second without poses; then the head is seen 20 mm further
    c.on_head_pose(sample(t, dx_m=0.05), t, CoilPose(t, coil))
    out = c.on_tick(0.02, t, CoilPose(t, coil))
    assert out.goals == [] and c.path is None  # refused as a step, to be planned again
    goals, events, _ = _follow(c, t, coil, 0.05)
    assert any("re-approach" in e.detail for e in events), events
    first = goals[0].T_base_coil[:3, 3]
    assert np.linalg.norm(first - coil[:3, 3]) <= c.settings.max_step_m  # from the coil
    assert goals[-1].mode == "track"


def test_a_camera_that_moved_holds_the_coil_and_says_to_recheck_the_calibration():
    """The tracker flags a knocked camera (the room moved against its reference): the head's
    apparent motion is the camera's, so no goal follows it; tracking resumes once the flag
    clears (the camera returned)."""
    c = tracking()
    t = T0_NS
    for _ in range(3):
        t += FRAME_NS
        c.on_head_pose(sample(t), t, coil_at_target(t))
    knocked = []
    for _ in range(5):  # the apparent head moves 2 mm with the camera
        t += FRAME_NS
        moved = HeadSample(t, head_at(0.002), 1, source_stamp_ns=t, camera_moved=True)
        knocked.append(c.on_head_pose(moved, t, coil_at_target(t)))
    assert all(o.goals == [] for o in knocked)
    events = [e for o in knocked for e in o.events]
    assert [(e.kind, e.action) for e in events] == [("camera_moved", "hold")]
    assert "re-check the calibration" in events[0].detail
    t += FRAME_NS
    back = c.on_head_pose(sample(t), t, coil_at_target(t))
    assert [g.mode for g in back.goals] == ["track"] and back.events[0].kind == "resume"


def test_prediction_takes_the_trackers_filtered_velocity_when_the_pose_carries_one():
    """Poses of a still head that say (from the tracker's filter) it moves at 30 mm/s along the
    camera's x: the goal leads by that speed times the horizon; with ``predict_velocity="fit"``
    the poses' own fit (still) is used and the goal does not lead."""
    for source, lead_m in (("tracker", 0.03 * 0.050), ("fit", 0.0)):
        c = tracking(predict=True, downstream_delay_ms=50.0, predict_velocity=source)
        v = np.array([0.0, 0.0, 0.0, 0.03, 0.0, 0.0])
        for i in range(6):
            t = T0_NS + i * FRAME_NS
            s = HeadSample(t, head_at(), 1, source_stamp_ns=t, velocity_cam=v)
            out = c.on_head_pose(s, t, None)
        x_goal = (invert(T_BASE_CAM) @ out.goals[0].T_base_coil @ invert(T_HEAD_TARGET))[0, 3]
        np.testing.assert_allclose(x_goal, lead_m, atol=1e-9, err_msg=source)
