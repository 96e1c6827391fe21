"""Tests of schemas/geometry.py: poses round-trip and reject what is not a rigid pose."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from tmsbot.schemas.base import Header
from tmsbot.schemas.geometry import (
    Pose,
    Transform,
    check_transform,
    check_transforms,
    invert,
    look_at,
    pose_error,
    pose_from_vector,
    project_to_so3,
    quaternion_from_rotation,
    rotation_angle_rad,
    rotation_from_quaternion,
    rotation_from_vector,
    rotation_vector,
    vector_from_pose,
)

from support import random_T


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        T = random_T(rng)
        pose = Pose.from_json(Pose.from_matrix(T).to_json())
        np.testing.assert_allclose(pose.to_matrix(), T, atol=1e-12)


def test_quaternion_matches_scipy():
    rng = np.random.default_rng(1)
    for _ in range(100):
        R = Rotation.random(random_state=rng.integers(1 << 31))
        q = quaternion_from_rotation(R.as_matrix())
        q_ref = R.as_quat()
        q_ref = q_ref if q_ref[3] >= 0 else -q_ref
        np.testing.assert_allclose(q, q_ref, atol=1e-12)


def test_near_unit_quaternion_is_normalised():
    pose = Pose(position_m=(0, 0, 0), orientation_xyzw=(0, 0, 0, 1.0005))
    assert pose.orientation_xyzw == (0.0, 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "payload, field, message",
    [
        ('{"position_m":[0,0,NaN],"orientation_xyzw":[0,0,0,1]}', "position_m", "finite"),
        ('{"position_m":[0,0,Infinity],"orientation_xyzw":[0,0,0,1]}', "position_m", "finite"),
        ('{"position_m":[0,0],"orientation_xyzw":[0,0,0,1]}', "position_m", "required"),
        ('{"position_m":[0,0,0],"orientation_xyzw":[0,0,0,0.5]}', "orientation_xyzw", "unit"),
        ('{"position_m":[0,0,0],"orientation_xyzw":[0,0,NaN,1]}', "orientation_xyzw", "finite"),
        ('{"position_m":[0,0,0],"orientation_xyzw":[0,0,0,1],"scale":2}', "scale", "Extra"),
    ],
)
def test_pose_rejects_bad_input(payload, field, message):
    with pytest.raises(ValidationError, match=message) as info:
        Pose.from_json(payload)
    assert field in str(info.value)


def test_from_matrix_rejects_non_rigid():
    with pytest.raises(ValueError, match=r"T must be \(4, 4\), got \(3, 4\)"):
        Pose.from_matrix(np.eye(4)[:3])
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        Pose.from_matrix(T)


def test_transform_names_both_frames():
    header = Header(stamp_ns=5, seq=0, frame_id="base")
    t = Transform(
        header=header, parent_frame="base", child_frame="cam", pose=Pose.from_matrix(np.eye(4))
    )
    back = Transform.from_json(t.to_json())
    assert (back.parent_frame, back.child_frame) == ("base", "cam")
    with pytest.raises(ValidationError, match="child_frame"):
        Transform.from_json(
            b'{"header":{"stamp_ns":1,"seq":0,"frame_id":"b"},"parent_frame":"b",'
            b'"child_frame":"","pose":{"position_m":[0,0,0],"orientation_xyzw":[0,0,0,1]}}'
        )


def test_invert_single_and_stack():
    rng = np.random.default_rng(3)
    T = np.stack([random_T(rng) for _ in range(5)])
    np.testing.assert_allclose(invert(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(invert(T[0]), np.linalg.inv(T[0]), atol=1e-12)


def test_rotation_angle_is_accurate_near_zero_and_pi():
    for angle in (1e-9, 1e-4, 0.3, np.pi - 1e-6):
        R = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
        assert rotation_angle_rad(R) == pytest.approx(angle, rel=1e-6)
    R = Rotation.from_rotvec(np.outer([0.1, 0.2, 0.3], [0, 0, 1.0])).as_matrix()
    np.testing.assert_allclose(rotation_angle_rad(R), [0.1, 0.2, 0.3], atol=1e-12)


def test_pose_error_distance_and_angle():
    A = np.eye(4)
    B = np.eye(4)
    B[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix()
    B[:3, 3] = [0.003, 0.004, 0.0]
    d, a = pose_error(A, B)
    assert d == pytest.approx(0.005) and a == pytest.approx(0.2)


def test_project_to_so3_repairs_printed_rotations():
    rng = np.random.default_rng(4)
    R = np.stack([Rotation.random(random_state=i).as_matrix() for i in range(10)])
    printed = np.round(R, 6) + rng.normal(scale=1e-7, size=R.shape)
    P = project_to_so3(printed)
    err = np.abs(np.swapaxes(P, 1, 2) @ P - np.eye(3)).max()
    assert err < 1e-12 and np.all(np.linalg.det(P) > 0)
    np.testing.assert_allclose(P, R, atol=2e-6)


@pytest.mark.parametrize(
    "T, message",
    [
        (np.eye(3), r"T must be \(4, 4\), got \(3, 3\)"),
        (np.diag([1.0, 1.0, np.nan, 1.0]), r"T must be finite, got nan at \[2, 2\]"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
        (np.diag([1.0, 1.1, 1.0, 1.0]), "not orthonormal"),
    ],
)
def test_check_transform_names_what_is_wrong(T, message):
    with pytest.raises(ValueError, match=message):
        check_transform(T)


def test_check_transforms_names_the_bad_index():
    T = np.stack([np.eye(4)] * 4)
    T[2, 0, 3] = np.inf
    with pytest.raises(ValueError, match=r"M\[2\] must be finite"):
        check_transforms(T, "M")


def scipy_quaternion(R):
    q = Rotation.from_matrix(R).as_quat()
    return q if q[3] >= 0 else -q


def test_fast_rotation_conversions_match_scipy():
    """The float paths (one rotation, a few) give scipy's results to rounding, and what they
    do not take (near pi, not orthonormal within 1e-12, stacks, non-finite) goes to scipy."""
    rng = np.random.default_rng(9)
    Rs = list(Rotation.random(300, random_state=rng.integers(1 << 31)).as_matrix())
    for scale in (1e-14, 1e-9, 1e-6, 1e-3, 0.5, 2.9, 3.05, np.pi - 1e-9):
        for _ in range(20):
            axis = rng.normal(size=3)
            Rs.append(Rotation.from_rotvec(scale * axis / np.linalg.norm(axis)).as_matrix())
    # Ties between the diagonal and the trace pick scipy's formula too.
    Rs += [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    for R in Rs:
        np.testing.assert_allclose(quaternion_from_rotation(R), scipy_quaternion(R), atol=1e-15)
        np.testing.assert_allclose(
            rotation_vector(R), Rotation.from_matrix(R).as_rotvec(), rtol=1e-12, atol=1e-15
        )
    for n in (1, 5, 16, 17):
        stack = np.stack(Rs[:n])
        np.testing.assert_allclose(
            rotation_vector(stack), Rotation.from_matrix(stack).as_rotvec(), atol=1e-14
        )
        np.testing.assert_allclose(
            rotation_angle_rad(stack), [rotation_angle_rad(R) for R in stack], atol=1e-15
        )
    # 1e-9 off orthonormal: scipy projects it onto SO(3) (an SVD); so do these, through scipy.
    R = Rs[0].copy()
    R[0, 0] += 1e-9
    np.testing.assert_array_equal(rotation_vector(R), Rotation.from_matrix(R).as_rotvec())
    np.testing.assert_array_equal(quaternion_from_rotation(R), scipy_quaternion(R))
    for w in [np.zeros(3), np.array([1e-300, 0, 0])] + [
        rng.normal(size=3) * 10 ** rng.uniform(-12, 1) for _ in range(300)
    ]:
        np.testing.assert_allclose(
            rotation_from_vector(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-15
        )
    W = rng.normal(size=(4, 3))
    np.testing.assert_array_equal(rotation_from_vector(W), Rotation.from_rotvec(W).as_matrix())
    for q in [rng.normal(size=4) for _ in range(300)] + [np.array([0, 0, 0, 2.0])]:
        np.testing.assert_allclose(
            rotation_from_quaternion(q), Rotation.from_quat(q).as_matrix(), atol=1e-15
        )
    with pytest.raises(ValueError):
        rotation_from_quaternion([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        quaternion_from_rotation(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="rotation"):
        quaternion_from_rotation(np.diag([1.0, 1.0, -1.0]))
    T = random_T(rng)
    np.testing.assert_allclose(invert(T), invert(T[None])[0], atol=1e-15)


def test_pose_vectors_round_trip_and_reject():
    T = random_T(np.random.default_rng(1))
    np.testing.assert_allclose(pose_from_vector(vector_from_pose(T)), T, atol=1e-12)
    with pytest.raises(ValueError, match="must be 7 numbers"):
        pose_from_vector([0, 0, 0])
    with pytest.raises(ValueError, match="quaternion must have norm 1"):
        pose_from_vector([0, 0, 0, 0, 0, 0, 2])
    with pytest.raises(ValueError, match="T_flange_coil must be finite"):
        pose_from_vector([0, 0, float("nan"), 0, 0, 0, 1], "T_flange_coil")


def test_look_at_points_z_at_the_target_and_keeps_up_in_the_image():
    eye, target = np.array([1.0, 0.35, 0.75]), np.array([0.45, 0.0, 0.35])
    T = look_at(eye, target)
    check_transform(T)
    np.testing.assert_allclose(T[:3, 3], eye, atol=1e-15)
    z = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(T[:3, 2], z, atol=1e-12)
    assert T[:3, 0] @ [0.0, 0.0, 1.0] == pytest.approx(0.0, abs=1e-12)  # x level
    assert T[:3, 1] @ [0.0, 0.0, 1.0] < 0.0  # image y (down) points down
    with pytest.raises(ValueError, match="eye and target must differ"):
        look_at(eye, eye)
    with pytest.raises(ValueError, match="up must not be parallel"):
        look_at(np.zeros(3), np.array([0.0, 0.0, 1.0]))
