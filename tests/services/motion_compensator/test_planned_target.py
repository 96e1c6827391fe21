"""Tests of the compensator's plan target source (compensator.Compensator.on_planned_target,
node.MotionCompensatorService.on_registration): the navigator's accepted registration is the
target, anything else is none and nothing moves."""

import numpy as np

from tmsbot.schemas import Pose, now_ns
from tmsbot.schemas.base import Header
from tmsbot.schemas.navigation import NavigationRegistration
from tmsbot.services.motion_compensator.compensator import Compensator
from tmsbot.services.motion_compensator.compensator_io import CoilPose, HeadSample
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings

T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
#: The MRI in H (RAS -> +x nose, +y left) and the planned coil in the MRI: on the crown.
T_HEAD_MRI = np.array([[0, 1, 0, 0.002], [-1, 0, 0, -0.001], [0, 0, 1, 0.003], [0, 0, 0, 1.0]])
T_MRI_COIL = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.0], [0, 0, -1, 0.122], [0, 0, 0, 1.0]])
FRAME_NS = 33_333_333
T0_NS = 1_700_000_000_000_000_000
REF = 7


def planned(initial_mode: str = "track") -> Compensator:
    s = MotionCompensatorSettings(
        predict=False, target_source="navigator", initial_mode=initial_mode
    )
    c = Compensator(s, T0_NS)
    c.on_calibration(T_BASE_CAM, T0_NS)
    return c


def pose(t: int, ref: int = REF) -> HeadSample:
    return HeadSample(t, T_CAM_HEAD, ref, source_stamp_ns=t)


def coil(t: int) -> CoilPose:
    return CoilPose(t, T_BASE_CAM @ T_CAM_HEAD @ T_HEAD_MRI @ T_MRI_COIL)


def test_an_accepted_registration_is_the_target_and_tracking_follows_it():
    c = planned()
    t = T0_NS + FRAME_NS
    out = c.on_planned_target(T_HEAD_MRI @ T_MRI_COIL, REF, t, t)
    assert out.target_changed and out.events == []
    np.testing.assert_allclose(c.T_head_coil, T_HEAD_MRI @ T_MRI_COIL, atol=1e-12)
    t += FRAME_NS
    out = c.on_head_pose(pose(t), t, coil(t))
    assert [g.mode for g in out.goals] == ["track"]
    np.testing.assert_allclose(
        out.goals[0].T_base_coil, T_BASE_CAM @ T_CAM_HEAD @ T_HEAD_MRI @ T_MRI_COIL, atol=1e-12
    )
    # The same registration again (the navigator republishes it) changes nothing.
    assert not c.on_planned_target(T_HEAD_MRI @ T_MRI_COIL, REF, t, t).target_changed


def test_a_refused_registration_never_sets_a_target_and_nothing_moves():
    c = planned()
    t = T0_NS
    for _ in range(5):
        t += FRAME_NS
        out = c.on_planned_target(None, REF, t, t, "registration refused: poor")
        assert out.goals == [] and not out.target_changed
        out = c.on_head_pose(pose(t), t, coil(t))
        assert out.goals == []
        assert c.T_head_coil is None
    c.on_request("approach", t, t, coil(t))
    for _ in range(10):
        t += FRAME_NS
        assert c.on_tick(FRAME_NS * 1e-9, t, coil(t)).goals == []
    assert c.goals == 0


def test_a_slip_after_acceptance_drops_the_target_and_holds_once():
    c = planned()
    t = T0_NS + FRAME_NS
    c.on_planned_target(T_HEAD_MRI @ T_MRI_COIL, REF, t, t)
    t += FRAME_NS
    assert c.on_head_pose(pose(t), t, coil(t)).goals
    out = c.on_planned_target(None, REF, t, t, "registration slipped: 3.0 mm")
    assert [(e.kind, e.action) for e in out.events] == [("no_target", "hold")]
    assert "slipped" in out.events[0].detail and c.mode == "hold" and c.T_head_coil is None
    assert c.on_planned_target(None, REF, t, t, "again").events == []  # said once
    t += FRAME_NS
    assert c.on_head_pose(pose(t), t, coil(t)).goals == []


def test_teaching_is_refused_when_the_target_is_the_plans():
    c = planned("hold")
    t = T0_NS + FRAME_NS
    c.on_head_pose(pose(t), t, coil(t))
    out = c.on_request("teach_target", t, t, coil(t))
    assert [e.kind for e in out.events] == ["no_target"] and c.T_head_coil is None


def test_a_planned_target_inside_the_head_model_is_refused():
    c = planned()
    deep = T_HEAD_MRI @ T_MRI_COIL
    deep[:3, 3] = [0.0, 0.0, 0.05]  # 70 mm inside the 120 mm sphere
    out = c.on_planned_target(deep, REF, T0_NS, T0_NS)
    assert c.T_head_coil is None and not out.target_changed


def test_a_registration_of_another_head_reference_holds_by_the_reference_gate():
    c = planned()
    t = T0_NS + FRAME_NS
    c.on_planned_target(T_HEAD_MRI @ T_MRI_COIL, REF, t, t)
    t += FRAME_NS
    out = c.on_head_pose(pose(t, ref=REF + 1), t, coil(t))
    assert out.goals == [] and [e.kind for e in out.events] == ["lost"]


def test_the_node_turns_a_registration_message_into_the_target():
    from tmsbot.services.motion_compensator.node import MotionCompensatorService

    class _Bus:  # the node's constructor keeps the bus; on_registration never touches it
        pass

    s = MotionCompensatorSettings(predict=False, target_source="navigator")
    node = MotionCompensatorService(s, _Bus())
    header = Header(stamp_ns=now_ns(), seq=1, frame_id="head")
    accepted = NavigationRegistration(
        header=header,
        state="accepted",
        reference_stamp_ns=REF,
        T_head_mri=Pose.from_matrix(T_HEAD_MRI),
        T_mri_coil=Pose.from_matrix(T_MRI_COIL),
    )
    out = node.on_registration(accepted, now_ns())
    assert out.target_changed
    np.testing.assert_allclose(node.core.T_head_coil, T_HEAD_MRI @ T_MRI_COIL, atol=1e-9)
    refused = NavigationRegistration(
        header=header, state="refused", reason="poor", T_mri_coil=Pose.from_matrix(T_MRI_COIL)
    )
    node.on_registration(refused, now_ns())
    assert node.core.T_head_coil is None
