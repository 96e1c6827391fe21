"""The neuronavigation keys in Foxglove: the MRI scalp, the planned targets and the registration.

- ``navigator/scalp`` (``ScalpMesh``): the scalp registration used, a triangle list on the
  ``mri`` frame (entity ``mri/scalp``).
- ``navigator/plan``: each planned target's cortical point (a sphere) and the coil's axis from
  the planned coil centre down to it, on ``mri`` (entities ``plan/<name>``; the active target
  orange, the others grey); the active coil as a frame ``plan`` under ``mri`` with the coil's
  mesh on it (entity ``plan/coil``), so it can be compared with the ``coil`` drawn at the
  robot's.
- ``navigator/registration``: an accepted one is the transform ``head`` -> ``mri``
  (``T_head_mri``), which puts the scalp and plan on the tracked head; a change of its state is
  a ``/viz/log`` line (refused or slipped: a warning with the reason).

Pure: foxglove's message classes in, (topic, message) pairs out. The scene entities are sent
when their message changes and every ``resend_s`` (a late-joining viewer gets them too).
"""

from __future__ import annotations

import hashlib

import numpy as np

from tmsbot.services.recorder.foxglove import _frame_transform, _pose, _stamp
from tmsbot.services.recorder.foxglove_scene import frame_mesh_entity

#: Colours (RGBA 0-1) of the MRI scalp, the active target and the others.
SCALP_RGBA = (0.85, 0.75, 0.65, 0.5)
ACTIVE_RGBA = (1.0, 0.55, 0.1, 1.0)
OTHER_RGBA = (0.6, 0.6, 0.6, 0.8)


def _point(fm, xyz) -> object:
    return fm.Point3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _color(fm, rgba) -> object:
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _at(fm, xyz) -> object:
    """A ``Pose`` at ``xyz`` (m), unrotated."""
    return _pose(fm, np.block([[np.eye(3), np.reshape(xyz, (3, 1))], [np.zeros((1, 3)), 1.0]]))


def scalp_entity(fm, mesh, stamp_ns: int):
    """The ``mri/scalp`` ``SceneEntity`` of a ``ScalpMesh`` (triangles on frame ``mri``)."""
    v, f = mesh.to_arrays()
    return frame_mesh_entity(fm, "mri", "mri/scalp", (v, f), SCALP_RGBA, stamp_ns)


def plan_entities(fm, plan, stamp_ns: int) -> list:
    """Per planned target: a sphere at its cortical point and a line along the coil's axis
    from the planned coil centre to it (frame ``mri``, metres); the active coil's mesh on
    frame ``plan``."""
    from tmsbot.robot.coil import coil_mesh

    ts = _stamp(fm, stamp_ns)
    out = []
    for i, target in enumerate(plan.targets):
        rgba = ACTIVE_RGBA if i == plan.active else OTHER_RGBA
        cortex_m = np.asarray(target.cortex_mm, float) * 1e-3
        centre_m = target.T_mri_coil.to_matrix()[:3, 3]
        out.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id="mri",
                id=f"plan/{target.name}",
                frame_locked=True,
                spheres=[
                    fm.SpherePrimitive(
                        pose=_at(fm, cortex_m),
                        size=fm.Vector3(x=0.004, y=0.004, z=0.004),
                        color=_color(fm, rgba),
                    )
                ],
                lines=[
                    fm.LinePrimitive(
                        type=fm.LinePrimitiveLineType.LineStrip,
                        pose=_at(fm, np.zeros(3)),
                        thickness=0.0015,
                        scale_invariant=False,
                        points=[_point(fm, centre_m), _point(fm, cortex_m)],
                        color=_color(fm, rgba),
                    )
                ],
                texts=[
                    fm.TextPrimitive(
                        pose=_at(fm, cortex_m),
                        billboard=True,
                        font_size=12.0,
                        scale_invariant=True,
                        color=_color(fm, rgba),
                        text=target.name,
                    )
                ],
            )
        )
    out.append(frame_mesh_entity(fm, "plan", "plan/coil", coil_mesh(24), ACTIVE_RGBA, stamp_ns))
    return out


class NavigationDrawing:
    """Turns the navigator's messages into Foxglove messages (see the module).

    Parameters
    ----------
    fm
        Foxglove's message classes (``foxglove.messages``).
    resend_s
        The scalp's and the plan's entities are sent again after this long (s of log time)
        even when unchanged.
    """

    def __init__(self, fm, resend_s: float = 5.0) -> None:
        self.fm = fm
        self.resend_ns = int(resend_s * 1e9)
        self._sent: dict[str, tuple[bytes, int]] = {}
        self._state: str | None = None

    def _changed(self, what: str, digest: bytes, log_ns: int) -> bool:
        last = self._sent.get(what)
        if last is not None and last[0] == digest and 0 <= log_ns - last[1] < self.resend_ns:
            return False
        self._sent[what] = (digest, log_ns)
        return True

    def scalp(self, mesh, log_ns: int) -> list[tuple[str, object]]:
        """A ``SceneUpdate`` of the scalp, when new or due."""
        digest = hashlib.blake2b(mesh.vertices + mesh.triangles, digest_size=16).digest()
        if not self._changed("scalp", digest, log_ns):
            return []
        entity = scalp_entity(self.fm, mesh, mesh.header.stamp_ns)
        return [("/viz/scene", self.fm.SceneUpdate(entities=[entity]))]

    def plan(self, plan, log_ns: int) -> list[tuple[str, object]]:
        """The active coil's frame ``plan`` under ``mri``; the targets' entities when new or
        due."""
        fm = self.fm
        active = plan.targets[plan.active]
        out: list[tuple[str, object]] = [("/viz/tf", _transforms(fm, plan.header.stamp_ns, [
            ("mri", "plan", active.T_mri_coil)]))]  # fmt: skip
        digest = plan.model_copy(update={"header": None}).model_dump_json().encode()
        if self._changed("plan", digest, log_ns):
            entities = plan_entities(fm, plan, plan.header.stamp_ns)
            out.append(("/viz/scene", fm.SceneUpdate(entities=entities)))
        return out

    def registration(self, registration, log_ns: int) -> list[tuple[str, object]]:
        """``head`` -> ``mri`` when accepted; a log line when its state changed."""
        fm = self.fm
        out: list[tuple[str, object]] = []
        stamp = registration.header.stamp_ns
        if registration.state == "accepted" and registration.T_head_mri is not None:
            out.append(("/viz/tf", _transforms(fm, stamp, [
                ("head", "mri", registration.T_head_mri)])))  # fmt: skip
        if registration.state != self._state:
            self._state = registration.state
            text = f"registration {registration.state}"
            if registration.state == "accepted":
                text += (
                    f": surface RMS {registration.surface_rms_mm:.2f} mm, predicted TRE at "
                    f"{registration.target_name or 'the target'} "
                    f"{registration.predicted_tre_target_mm:.2f} mm"
                )
            elif registration.reason:
                text += f": {registration.reason}"
            level = (
                fm.LogLevel.Warning
                if registration.state in ("refused", "slipped")
                else fm.LogLevel.Info
            )
            out.append(("/viz/log", fm.Log(timestamp=_stamp(fm, stamp), level=level,
                                           message=text, name="navigator")))  # fmt: skip
        return out


def _transforms(fm, stamp_ns: int, items) -> object:
    """One ``FrameTransforms`` of ``(parent, child, Pose)`` items."""
    return fm.FrameTransforms(
        transforms=[_frame_transform(fm, stamp_ns, p, c, pose) for p, c, pose in items]
    )
