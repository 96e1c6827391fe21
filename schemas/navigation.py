"""Neuronavigation on the bus: the plan (head model and planned coil targets), the registration
of the MRI to the tracker's head frame, and the live error of the coil against the plan.

Frames: MRI is the T1's world (RAS); H the head tracker's head frame (``reference_stamp_ns``
names which one); C the project's coil frame (z toward the head, handle along -x). Poses are
in metres; the planned target's ``matsimnibs`` stays in SimNIBS's own units (mm, its axes).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from tmsbot.schemas.base import MAX_INT64, Finite, Header, Message, NonNegativeFinite
from tmsbot.schemas.geometry import Pose

#: Largest distance (mm) a figure of the navigator may take: beyond it the value is no error
#: but a wrong frame.
MAX_NAV_MM = 1e4


class PlannedCoil(Message):
    """One planned coil target of the plan."""

    name: str = Field(max_length=64)
    #: Where it came from (file and format).
    source: str = Field(default="", max_length=256)
    #: SimNIBS ``matsimnibs``, row-major (16 numbers): coil axes and centre (mm) in the T1's
    #: world (RAS), z into the head, y along the handle.
    matsimnibs: tuple[Finite, ...] = Field(min_length=16, max_length=16)
    #: The same target as the project's coil frame C in MRI metres (``targets.T_mri_c_m``).
    T_mri_coil: Pose
    #: The cortical point it aims at (RAS mm), ``depth_mm`` below the coil centre.
    cortex_mm: tuple[Finite, Finite, Finite]
    depth_mm: NonNegativeFinite = Field(le=200.0)


class NavigationPlan(Message):
    """The plan in use: the head model, what registration can use of it, the targets."""

    header: Header
    head_model: str = Field(max_length=512)
    vertices: int = Field(ge=0, le=MAX_INT64)
    has_nose: bool
    defaced: bool
    #: What a registration can use of this head model, in words (the face check's).
    usable_for_registration: str = Field(default="", max_length=512)
    targets: list[PlannedCoil] = Field(min_length=1, max_length=64)
    #: Index in ``targets`` of the one the coil goes to.
    active: int = Field(default=0, ge=0, le=63)

    @field_validator("active")
    @classmethod
    def _active_in_range(cls, value: int, info):
        targets = info.data.get("targets")
        if targets is not None and value >= len(targets):
            raise ValueError(f"active must index targets (0..{len(targets) - 1}), got {value}")
        return value


#: Most triangles a drawn scalp may have (``ScalpMesh``): enough for a viewer, small on the bus.
MAX_DRAWN_TRIANGLES = 20_000


class ScalpMesh(Message):
    """The plan's scalp surface as a viewer draws it (``navigator/scalp``), in the T1's world
    (RAS) in metres, ``header.frame_id`` "mri": the surface registration used, decimated.

    ``vertices`` is (V, 3) float32 little-endian metres, ``triangles`` (F, 3) uint32
    little-endian vertex indices.
    """

    header: Header
    #: The head model it was drawn from (as the plan's ``head_model``).
    head_model: str = Field(default="", max_length=512)
    vertex_count: int = Field(ge=3, le=3 * MAX_DRAWN_TRIANGLES)
    triangle_count: int = Field(ge=1, le=MAX_DRAWN_TRIANGLES)
    vertices: bytes
    triangles: bytes

    @model_validator(mode="after")
    def _consistent(self):
        if len(self.vertices) != self.vertex_count * 12:
            raise ValueError(
                f"vertices must hold {self.vertex_count} x 3 float32 = "
                f"{self.vertex_count * 12} bytes, got {len(self.vertices)}"
            )
        if len(self.triangles) != self.triangle_count * 12:
            raise ValueError(
                f"triangles must hold {self.triangle_count} x 3 uint32 = "
                f"{self.triangle_count * 12} bytes, got {len(self.triangles)}"
            )
        v, f = self.to_arrays()
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices must be finite")
        if int(f.max()) >= self.vertex_count:
            raise ValueError(f"a triangle indexes vertex {int(f.max())} of {self.vertex_count}")
        return self

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) float32 metres and (F, 3) uint32 indices, read-only views."""
        v = np.frombuffer(self.vertices, dtype="<f4").reshape(self.vertex_count, 3)
        f = np.frombuffer(self.triangles, dtype="<u4").reshape(self.triangle_count, 3)
        return v, f

    @classmethod
    def from_arrays(
        cls, header: Header, vertices_m: np.ndarray, triangles: np.ndarray, head_model: str = ""
    ) -> ScalpMesh:
        """From (V, 3) vertices (m) and (F, 3) vertex indices."""
        v = np.ascontiguousarray(vertices_m, dtype="<f4")
        f = np.ascontiguousarray(triangles, dtype="<u4")
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"need (V, 3) vertices and (F, 3) triangles, got {v.shape}, {f.shape}")
        return cls(
            header=header, head_model=head_model[:512], vertex_count=len(v),
            triangle_count=len(f), vertices=v.tobytes(), triangles=f.tobytes(),
        )  # fmt: skip


RegistrationState = Literal["registering", "accepted", "refused", "slipped"]


class NavigationRegistration(Message):
    """The registration of the MRI to the head frame H, and what it is worth.

    Only ``accepted`` carries a ``T_head_mri`` that may be acted on; ``refused`` and ``slipped``
    say why not (``reason``), and a compensator that follows the plan then has no target.
    """

    header: Header
    state: RegistrationState
    reason: str = Field(default="", max_length=512)
    #: The head frame H this registration is in (the tracker's ``reference_stamp_ns``).
    reference_stamp_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    #: MRI (RAS, metres) into H (metres); present when accepted.
    T_head_mri: Pose | None = None
    #: The active target as the coil frame C in MRI metres (the plan's ``T_mri_coil``), so a
    #: consumer computes ``T_head_coil = T_head_mri @ T_mri_coil`` from this message alone.
    T_mri_coil: Pose | None = None
    target_name: str = Field(default="", max_length=64)
    surface_rms_mm: NonNegativeFinite = Field(default=0.0, le=MAX_NAV_MM)
    inlier_fraction: NonNegativeFinite = Field(default=0.0, le=1.0)
    #: Predicted RMS error (mm) at the cortical target and at the coil centre.
    predicted_tre_target_mm: NonNegativeFinite = Field(default=0.0, le=MAX_NAV_MM)
    predicted_tre_coil_mm: NonNegativeFinite = Field(default=0.0, le=MAX_NAV_MM)
    #: Depth frames fused into the cloud, its points, and the wall time of the fit (s).
    frames: int = Field(default=0, ge=0, le=10_000)
    points: int = Field(default=0, ge=0, le=MAX_INT64)
    duration_s: NonNegativeFinite = Field(default=0.0, le=3600.0)
    #: Stamp of the newest depth frame in the cloud (its head pose is the registration's).
    cloud_stamp_ns: int = Field(default=0, ge=0, le=MAX_INT64)

    @field_validator("T_head_mri")
    @classmethod
    def _pose_only_when_accepted(cls, value, info):
        if value is not None and info.data.get("state") != "accepted":
            raise ValueError("T_head_mri is carried only by an accepted registration")
        return value


class NavigationError(Message):
    """The coil against the plan, in NaviNIBS's terms, with the on-target flag.

    Errors of the measured coil (robot forward kinematics, through the calibration and the head
    pose) against the planned coil ``T_head_mri @ T_mri_coil``: at the cortical target (the
    measured coil's axis meets the plane through the target, normal to the planned axis), at
    the coil centre (the same at depth 0), the depth offset along the planned axis (positive:
    farther out than planned), the angle of the coil's axis from the planned one (the scalp's
    normal) and the handle's angle about it.
    """

    header: Header
    reference_stamp_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    target_name: str = Field(default="", max_length=64)
    target_error_mm: NonNegativeFinite = Field(le=MAX_NAV_MM)
    coil_error_mm: NonNegativeFinite = Field(le=MAX_NAV_MM)
    depth_offset_mm: Finite = Field(ge=-MAX_NAV_MM, le=MAX_NAV_MM)
    angle_from_normal_deg: NonNegativeFinite = Field(le=180.0)
    handle_angle_deg: NonNegativeFinite = Field(le=180.0)
    on_target: bool
