"""Tests for services/recorder/foxglove_navigation.py through the converter: the MRI scalp,
the planned targets and the registration as a viewer (``tmsbot view``, a Foxglove export) gets
them."""

import numpy as np
import open3d as o3d

from tmsbot.schemas.base import Header
from tmsbot.schemas.geometry import Pose
from tmsbot.schemas.navigation import (
    NavigationPlan,
    NavigationRegistration,
    PlannedCoil,
    ScalpMesh,
)
from tmsbot.services.navigator.drawn_scalp import scalp_message
from tmsbot.services.navigator.head_model import ScalpSurface
from tmsbot.services.recorder.foxglove import FoxgloveConverter, schemas

KEY = "tmsbot/lab/navigator/{}"
T0 = 1_700_000_000_000_000_000


def decode(message):
    """A converter's message decoded with its schema's own protobuf descriptors."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = schemas()[message.topic]
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(
        message.data
    )


def sphere_scalp() -> ScalpSurface:
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=90.0, resolution=40)
    return ScalpSurface(np.asarray(mesh.vertices) + [0.0, 10.0, 20.0],
                        np.asarray(mesh.triangles), source="sphere")  # fmt: skip


def header(stamp_ns, frame_id="mri", seq=0):
    return Header(stamp_ns=stamp_ns, frame_id=frame_id, seq=seq)


def planned(name, centre_mm):
    T = np.eye(4)
    T[:3, 3] = np.asarray(centre_mm) * 1e-3
    matsimnibs = np.eye(4)
    matsimnibs[:3, 3] = centre_mm
    cortex_mm = (centre_mm[0], centre_mm[1], centre_mm[2] - 20.0)
    return PlannedCoil(
        name=name,
        matsimnibs=tuple(matsimnibs.ravel()),
        T_mri_coil=Pose.from_matrix(T),
        cortex_mm=cortex_mm,
        depth_mm=20.0,
    )


def plan_message(stamp_ns, seq=0):
    return NavigationPlan(
        header=header(stamp_ns, seq=seq), head_model="sphere", vertices=1, has_nose=False,
        defaced=False, active=1,
        targets=[planned("C3", (-50.0, 0.0, 80.0)), planned("C4", (50.0, 0.0, 80.0))],
    )  # fmt: skip


def test_the_scalp_is_drawn_on_the_mri_frame_decimated_and_sent_again_when_due():
    scalp = sphere_scalp()
    mesh = scalp_message(header(T0), scalp, max_triangles=600)
    assert mesh.triangle_count <= 600 < len(scalp.triangles)
    v, _ = mesh.to_arrays()
    np.testing.assert_allclose(np.linalg.norm(v - [0.0, 0.01, 0.02], axis=1), 0.09, atol=0.004)
    c = FoxgloveConverter(robot_model=None)
    out = [m for m in c.convert(KEY.format("scalp"), mesh.to_json(), T0) if m.topic == "/viz/scene"]
    entity = next(e for m in out for e in decode(m).entities if e.id == "mri/scalp")
    assert entity.frame_id == "mri" and entity.frame_locked
    assert len(entity.triangles[0].indices) == 3 * mesh.triangle_count
    assert len(entity.triangles[0].points) == mesh.vertex_count
    # Unchanged and not yet due: not sent again; due (5 s of log time later): sent.
    again = ScalpMesh.from_json(mesh.to_json())
    assert not [m for m in c.convert(KEY.format("scalp"), again.to_json(), T0 + 10**9)
                if any(e.id == "mri/scalp" for e in decode(m).entities)]  # fmt: skip
    later = c.convert(KEY.format("scalp"), again.to_json(), T0 + 6 * 10**9)
    assert [m for m in later if any(e.id == "mri/scalp" for e in decode(m).entities)]


def test_the_plan_draws_every_target_and_puts_the_active_coil_on_its_frame():
    c = FoxgloveConverter(robot_model=None)
    out = c.convert(KEY.format("plan"), plan_message(T0).to_json(), T0)
    tf = [t for m in out if m.topic == "/viz/tf" for t in decode(m).transforms]
    plan_tf = next(t for t in tf if t.child_frame_id == "plan")
    assert plan_tf.parent_frame_id == "mri"
    assert (plan_tf.translation.x, plan_tf.translation.z) == (0.05, 0.08)  # C4, the active one
    entities = {e.id: e for m in out if m.topic == "/viz/scene" for e in decode(m).entities}
    assert {"plan/C3", "plan/C4", "plan/coil"} <= set(entities)
    c3 = entities["plan/C3"]
    assert c3.frame_id == "mri"
    np.testing.assert_allclose([c3.spheres[0].pose.position.x, c3.spheres[0].pose.position.z],
                               [-0.05, 0.06])  # fmt: skip
    assert entities["plan/coil"].frame_id == "plan"
    assert entities["plan/C4"].spheres[0].color.r == 1.0 > entities["plan/C3"].spheres[0].color.b
    # The plan again (the navigator sends it every second): the frame, not the entities.
    again = c.convert(KEY.format("plan"), plan_message(T0 + 10**9, seq=1).to_json(), T0 + 10**9)
    assert [m.topic for m in again] == ["/viz/tf"]


def test_an_accepted_registration_puts_the_mri_on_the_head_and_a_refusal_is_logged():
    c = FoxgloveConverter(robot_model=None)
    T = np.eye(4)
    T[:3, 3] = [0.001, -0.002, 0.003]
    accepted = NavigationRegistration(
        header=header(T0, "head"), state="accepted", T_head_mri=Pose.from_matrix(T),
        T_mri_coil=Pose.from_matrix(np.eye(4)), target_name="C4", surface_rms_mm=0.8,
        predicted_tre_target_mm=0.6,
    )  # fmt: skip
    out = c.convert(KEY.format("registration"), accepted.to_json(), T0)
    tf = next(t for m in out if m.topic == "/viz/tf" for t in decode(m).transforms)
    assert (tf.parent_frame_id, tf.child_frame_id) == ("head", "mri")
    assert tf.translation.y == -0.002
    logs = [decode(m) for m in out if m.topic == "/viz/log"]
    assert len(logs) == 1 and "accepted" in logs[0].message and "0.60 mm" in logs[0].message
    # The same state again: no new log line.
    again = accepted.model_copy(update={"header": header(T0 + 1, "head", 1)})
    assert not [m for m in c.convert(KEY.format("registration"), again.to_json(), T0 + 1)
                if m.topic == "/viz/log"]  # fmt: skip
    refused = NavigationRegistration(header=header(T0 + 2, "head", 2), state="refused",
                                     reason="mirrored fit")  # fmt: skip
    out = c.convert(KEY.format("registration"), refused.to_json(), T0 + 2)
    assert not [m for m in out if m.topic == "/viz/tf"]
    (line,) = [decode(m) for m in out if m.topic == "/viz/log"]
    assert "refused: mirrored fit" in line.message and line.level == 3  # WARNING


def test_a_scalp_message_that_does_not_add_up_is_refused():
    import pytest
    from pydantic import ValidationError

    good = scalp_message(header(T0), sphere_scalp(), max_triangles=600)
    with pytest.raises(ValidationError, match="triangles must hold"):
        ScalpMesh.model_validate(good.model_dump() | {"triangle_count": good.triangle_count + 1})
    v, f = good.to_arrays()
    bad = f.copy()
    bad[0, 0] = good.vertex_count
    with pytest.raises(ValidationError, match="indexes vertex"):
        ScalpMesh.from_arrays(header(T0), v, bad)
