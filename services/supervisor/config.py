"""Settings of the supervisor (env prefix ``TMSBOT_SUPERVISOR_``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_stack_file() -> Path:
    """``deploy/stack.toml`` of the source tree this package runs from (editable install)."""
    return Path(__file__).resolve().parents[2] / "deploy" / "stack.toml"


class SupervisorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_SUPERVISOR_", extra="forbid")

    #: The launch spec; default: deploy/stack.toml next to the sources.
    stack_file: Path = Field(default_factory=default_stack_file)
    #: Status refresh period on a terminal (one log line per change otherwise).
    status_period_s: float = Field(default=1.0, gt=0)
    #: A service whose last heartbeat is older than this is shown as "silent".
    heartbeat_timeout_s: float = Field(default=3.0, gt=0)
    #: The whole stack's resident memory target (shown next to the measured sum).
    rss_target_bytes: int = Field(default=2 * 1024**3, gt=0)
