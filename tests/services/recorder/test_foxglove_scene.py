"""Tests for services/recorder/foxglove_scene.py: the static models and the frames they ride."""

from pathlib import Path

import foxglove.messages as fm
import numpy as np

from tmsbot.services.recorder.foxglove import schemas
from tmsbot.services.recorder.foxglove_scene import scene_entities
from tmsbot.services.recorder.urdf import UrdfMesh, ur_meshes


def decoded(entities):
    """The entities as Foxglove reads them: encoded, then decoded with the schema's own
    protobuf descriptors (nothing of ours)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schemas()["/viz/scene"].data).file:
        pool.Add(file)
    scene = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))
    return scene.FromString(fm.SceneUpdate(entities=entities).encode()).entities


def test_every_model_rides_its_frame_and_a_missing_mesh_file_is_left_out():
    missing = UrdfMesh("ghost_link", Path("/no/such/mesh.stl"), np.eye(4), (1.0, 1.0, 1.0))
    entities = decoded(scene_entities(fm, 1_700_000_000_123_456_789, [*ur_meshes("ur5"), missing]))
    frames = {e.id: e.frame_id for e in entities}
    assert frames["head"] == "truth/head" and frames["coil"] == "coil"
    assert frames["truth/coil"] == "truth/coil" and frames["target"] == "target"
    assert frames["arm/wrist_3_link"] == "arm/wrist_3_link" and "arm/ghost_link" not in frames
    assert len([i for i in frames if i.startswith("arm/")]) == 7
    assert all(e.frame_locked for e in entities)
    stamp = entities[0].timestamp
    assert (stamp.seconds, stamp.nanos) == (1_700_000_000, 123_456_789)


def test_without_the_simulator_there_is_no_head(monkeypatch):
    from tmsbot.services.common import simulator

    def missing(module, name):
        raise simulator.SimulatorMissingError(f"tmsbot.sim.{module} cannot be imported")

    monkeypatch.setattr(simulator, "simulator_attr", missing)
    ids = {e.id for e in decoded(scene_entities(fm, 0, []))}
    assert ids == {"coil", "truth/coil", "target"}
