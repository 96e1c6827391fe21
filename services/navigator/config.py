"""Settings of ``tmsbot plan`` and of the navigator node (env prefix ``TMSBOT_NAVIGATOR_``):
the head model, the planned targets, the checks' side, the coil's offset, the depth of the
cortical target, and the node's registration, slip check and live error. The registration's
own parameters and limits are ``registration_types.RegistrationSettings``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class NavigatorSettings(BaseSettings):
    """What ``tmsbot plan`` and the registration read when no flag says otherwise."""

    model_config = SettingsConfigDict(env_prefix="TMSBOT_NAVIGATOR_")

    head_model: Path | None = Field(None, description="Head model file (.msh, .stl, .nii, ...).")
    target_file: Path | None = Field(None, description="Planned-target file (any format).")
    expected_side: Literal["left", "right", "midline"] | None = Field(
        None, description="Hemisphere every target must be on; None: from each target's name."
    )
    coil_offset_mm: float = Field(
        4.0, ge=0.0, le=30.0, description="Coil centre out from the scalp (hair, casing), mm."
    )
    marching_cubes_step: int = Field(1, ge=1, le=4, description="T1 surface step, voxels.")
    tre_depth_mm: float = Field(20.0, gt=0.0, description="Depth of the cortical target, mm.")

    # ---- the node (``tmsbot run navigator``)
    target_name: str = Field("", description="Target of the plan to go to; empty: the first.")
    register_frames: int = Field(10, ge=1, le=300, description="Depth frames per registration.")
    max_tre_mm: float = Field(2.0, gt=0.0, description="Largest predicted TRE accepted, mm.")
    retry_s: float = Field(5.0, gt=0.0, description="A refused registration is retried after.")
    crop_radius_m: float = Field(0.15, gt=0.0, description="Head cloud: ball around H, m.")
    max_axes_deg: float = Field(
        45.0, gt=0.0, le=180.0, description="Fit's axes from 'faces the camera, head up', deg."
    )
    slip_period_s: float = Field(0.45, ge=0.0, description="Re-fit period; 0: no slip check.")
    slip_frames: int = Field(5, ge=1, le=300, description="Depth frames per slip re-fit.")
    slip_window: int = Field(4, ge=1, le=100, description="Re-fits a slip is averaged over.")
    slip_min_mm: float = Field(1.5, gt=0.0, description="Smallest drift called a slip, mm.")
    error_rate_hz: float = Field(10.0, gt=0.0, le=100.0, description="Live error rate, Hz.")
