"""Settings of the phantom robot's joint logger (env prefix ``TMSBOT_PHANTOM_``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class PhantomLogSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_PHANTOM_", extra="forbid")

    #: The phantom robot's controller (its RTDE server); the simulator's phantom_host.
    host: str = "127.0.0.3"
    #: The model the log says it is (robots.json's phantom model must agree).
    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: RTDE output rate asked of the controller (CB3 at most 125 Hz, e-Series 500 Hz).
    frequency_hz: float = Field(default=125.0, gt=0, le=500)
    #: How often the receive interface is polled for a new state (ms).
    poll_period_ms: float = Field(default=1.0, gt=0, le=20)
    #: Window (s) over which the controller's clock is tied to this host's (the least
    #: receive delay in it): longer follows drift more slowly, shorter lets delay in.
    clock_window_s: float = Field(default=5.0, gt=0)
    #: Added to every stamp (ms): a logging PC whose clock is off (tests of ``tmsbot evaluate``).
    clock_offset_ms: float = 0.0
    #: Seconds to keep retrying the first connection (the controller may still be starting).
    connect_timeout_s: float = Field(default=30.0, gt=0)
