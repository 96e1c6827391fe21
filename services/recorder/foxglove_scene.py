"""The static scene of a tmsbot recording in Foxglove: the meshes that move with their frames.

The coil (``tmsbot.robot.coil``) on ``coil`` and ``truth/coil``, an arrow along the coil's +z
on ``target``, the arm's URDF link meshes (STL, embedded) on ``arm/<link>``, and the
simulator's head on ``truth/head`` where the simulator is installed (looked up by name: the
recorder does not import the simulator). Pure: foxglove's message classes in, entities out.
"""

from __future__ import annotations

import logging

import numpy as np

from tmsbot.services.recorder.foxglove import _pose, _stamp

log = logging.getLogger("tmsbot.recorder")


def _simulated_head() -> tuple[np.ndarray, np.ndarray] | None:
    """The simulator's default head mesh ((V, 3) m, (F, 3) faces) drawn on ``truth/head``, or
    None where the simulator is not installed (a real rig's recording has no truth frames).
    Looked up by name: the recorder does not import the simulator."""
    from tmsbot.services.common.simulator import SimulatorMissingError, simulator_attr

    try:
        return simulator_attr("head_model", "head_mesh")(3)
    except SimulatorMissingError as error:
        log.info("event=foxglove_no_simulated_head error=%r", error)
        return None


def frame_mesh_entity(fm, frame_id: str, entity_id: str, mesh, rgba, stamp_ns: int):
    """A frame-locked ``SceneEntity`` of one triangle mesh ((V, 3) m, (F, 3) indices) on
    ``frame_id``, coloured ``rgba`` (0-1)."""
    vertices, faces = mesh
    return fm.SceneEntity(
        timestamp=_stamp(fm, stamp_ns),
        frame_id=frame_id,
        id=entity_id,
        frame_locked=True,
        triangles=[
            fm.TriangleListPrimitive(
                pose=_pose(fm, np.eye(4)),
                points=[fm.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in vertices],
                color=fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                indices=np.asarray(faces, dtype=np.int64).ravel().tolist(),
            )
        ],
    )


def scene_entities(fm, stamp_ns: int, arm_meshes) -> list:
    """Foxglove ``SceneEntity`` messages of the static models, each frame-locked.

    Parameters
    ----------
    fm
        Foxglove's message classes (``foxglove.messages``).
    stamp_ns
        Their timestamp (ns).
    arm_meshes : list of UrdfMesh
        The arm's link meshes (``services/recorder/urdf.py``); a missing file is left out.
    """
    from tmsbot.robot.coil import coil_mesh

    ts = _stamp(fm, stamp_ns)

    def mesh_on(frame_id, entity_id, mesh, rgba):
        return frame_mesh_entity(fm, frame_id, entity_id, mesh, rgba, stamp_ns)

    coil = coil_mesh(24)
    head = _simulated_head()
    entities = [] if head is None else [mesh_on("truth/head", "head", head, (0.95, 0.8, 0.7, 0.6))]
    entities += [
        mesh_on("coil", "coil", coil, (0.2, 0.4, 0.9, 0.9)),
        mesh_on("truth/coil", "truth/coil", coil, (0.2, 0.8, 0.3, 0.35)),
        fm.SceneEntity(
            timestamp=ts,
            frame_id="target",
            id="target",
            frame_locked=True,
            arrows=[
                fm.ArrowPrimitive(
                    # Foxglove's arrow points along +x: turn it onto the coil's +z.
                    pose=_pose(
                        fm,
                        np.array([[0, 0, -1, 0], [0, 1, 0, 0], [1, 0, 0, -0.05], [0, 0, 0, 1.0]]),
                    ),
                    shaft_length=0.04,
                    shaft_diameter=0.004,
                    head_length=0.01,
                    head_diameter=0.01,
                    color=fm.Color(r=1.0, g=0.2, b=0.2, a=1.0),
                )
            ],
        ),
    ]
    for mesh in arm_meshes:
        if not mesh.path.exists():
            continue
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=f"arm/{mesh.link}",
                id=f"arm/{mesh.link}",
                frame_locked=True,
                models=[
                    fm.ModelPrimitive(
                        pose=_pose(fm, mesh.T_link_mesh),
                        scale=fm.Vector3(x=mesh.scale[0], y=mesh.scale[1], z=mesh.scale[2]),
                        color=fm.Color(r=0.7, g=0.7, b=0.75, a=1.0),
                        override_color=True,
                        media_type="model/stl",
                        data=mesh.path.read_bytes(),
                    )
                ],
            )
        )
    return entities
