"""Settings of the stimulator service (env prefix ``TMSBOT_STIMULATOR_``).

Defaults run the simulated stimulator with the iTBS protocol at 50 %MSO, started by an
``operator/stimulation`` request (or at once with ``autostart=true``), pulses held back while
the coil is off target.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class StimulatorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_STIMULATOR_", extra="forbid")

    backend: Literal["sim", "magstim", "magventure", "external"] = "sim"
    #: A named protocol (itbs, rtms10, single) or the path of a .toml/.json protocol file.
    protocol: str = "itbs"
    #: Intensity for a named protocol (a file carries its own).
    intensity_pct_mso: float = Field(default=50.0, gt=0.0, le=100.0)
    #: Start the protocol once the service is up (else wait for a ``start`` request).
    autostart: bool = False
    #: A pulse due while the gate is closed waits (``hold``) or is dropped (``skip``).
    hold_policy: Literal["hold", "skip"] = "hold"

    # --- gate (services/stimulator/gate.py) ---
    on_target_mm: float = Field(default=1.0, gt=0)
    #: The gate carries a growing coil error forward by its rate over the head pose's age
    #: plus this (ms), to the pulse's own time (services/stimulator/gate.py). iTBS under
    #: sudden_turns, one quiet run each: 10 ms 99.7 % on target (2 of 600 pulses 1.5-1.58 mm
    #: off), 25 ms 100 % (at most 1.44 mm; 8 held back, 60 ms median).
    gate_lookahead_ms: float = Field(default=25.0, ge=0, le=200)
    on_target_deg: float = Field(default=2.0, gt=0)
    off_target_mm: float = Field(default=1.5, gt=0)
    off_target_deg: float = Field(default=3.0, gt=0)
    #: The coil and head poses the gate looks at must be at most this old (ms).
    max_pose_age_ms: float = Field(default=100.0, gt=0)
    #: Contact mode: a pulse only while the axial force is within the band (N).
    contact: bool = False
    force_min_n: float = Field(default=1.0, ge=0)
    force_max_n: float = Field(default=6.0, gt=0)

    # --- timing ---
    #: The last part of the wait for a pulse is spent polling the clock, not sleeping:
    #: asyncio's sleep wakes up to a millisecond or more late.
    spin_ms: float = Field(default=2.0, ge=0, le=20)
    #: A pulse's record waits at most this long (ms) for the coil and head poses after it,
    #: to interpolate rather than take the newest before it.
    max_record_wait_ms: float = Field(default=150.0, ge=0, le=1000)
    state_period_s: float = Field(default=0.5, gt=0)
    calibration_query_timeout_s: float = Field(default=2.0, ge=0)

    # --- device limits (None: the backend's model, services/stimulator/device.py) ---
    max_rate_hz: float | None = Field(default=None, gt=0)
    recharge_full_s: float | None = Field(default=None, ge=0)
    max_intensity_pct_mso: float | None = Field(default=None, gt=0, le=100)

    # --- real devices and the external trigger ---
    #: A real device's command that takes longer than this (s) stops the session.
    device_timeout_s: float = Field(default=3.0, gt=0)
    #: Serial port of a Magstim/MagVenture, or of the external trigger's serial line.
    serial_port: str = ""
    #: MagVenture model: sets the rate limit (R30 30 Hz, X100 100 Hz).
    magventure_model: Literal["x100", "r30"] = "x100"
    #: How the external trigger arrives: LSL markers or bytes on a serial line.
    external_source: Literal["lsl", "serial"] = "lsl"
    lsl_trigger_stream: str = "tmsbot_stimulator_triggers"
    lsl_enable_stream: str = "tmsbot_stimulator_enable"
    #: External triggers closer than 1 / this are refused (a storm), and counted (Hz).
    #: None: the device's own maximum rate.
    max_trigger_rate_hz: float | None = Field(default=None, gt=0)
