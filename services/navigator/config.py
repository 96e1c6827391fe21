"""Settings of ``tmsbot plan`` (env prefix ``TMSBOT_NAVIGATOR_``): the head model, the planned
targets, the checks' side, the coil's offset and the depth of the cortical target. The
registration's own parameters and limits are ``registration.RegistrationSettings``."""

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
