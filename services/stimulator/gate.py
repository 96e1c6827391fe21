"""Whether a pulse may fire now: the coil on target (with hysteresis), the head tracked, no
safety hold, fresh inputs and, in contact mode, the force in its band. Pure.

What the node feeds it, all from the bus (the simulator's truth is never read: it only scores
the report):

- the coil's error to the plan, :func:`record.navigator_error` of the *measured* coil pose
  in the head frame, ``inv(T_base_cam @ T_cam_head) @ T_base_coil``, against the taught
  target ``T_head_coil`` (``motion_compensator/target``): ``T_base_coil`` from the arm's
  joints (``robot_driver/coil_pose``, not the compensator's goal, which says where the coil
  should go, not where it is), ``T_cam_head`` and its state from ``head_tracker/pose``,
  ``T_base_cam`` from ``calibrator/result``;
- the ages of the newest coil and head poses;
- safety holds: a ``hold``, ``retract`` or ``stop`` on ``motion_compensator/safety`` or
  ``robot_driver/safety`` until that source says ``resume``; an engaged ``operator/estop``;
- the axial force from ``robot_driver/wrench`` (contact mode only).

Thresholds default to NaviNIBS's on-target window: on below 1 mm and 2 deg, off above 1.5 mm
or 3 deg (the coil must come back further than it may drift before the gate reopens, so a
coil at the edge does not chatter).

The error is judged where it will be when the pulse fires, not where it was: the gate sees
the error at the newest head pose's stamp (``head_age_ms`` old) and the record scores it at the
pulse's own time, so a growing error is carried forward by its rate over that age plus
``lookahead_ms``. Without it, in a ``sudden_turns`` iTBS demo 7 of 600 pulses were fired by an
open gate and recorded 1.5-1.6 mm off target (98.8 % on target).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GateSettings:
    on_mm: float = 1.0
    on_deg: float = 2.0
    off_mm: float = 1.5
    off_deg: float = 3.0
    max_pose_age_ms: float = 100.0
    contact: bool = False
    force_min_n: float = 1.0
    force_max_n: float = 6.0
    #: How far past the head pose's age the error is carried forward by its rate (ms).
    lookahead_ms: float = 25.0

    def __post_init__(self) -> None:
        if not (0 < self.on_mm <= self.off_mm and 0 < self.on_deg <= self.off_deg):
            raise ValueError(
                "gate thresholds must be 0 < on <= off, got "
                f"on {self.on_mm} mm / {self.on_deg} deg, off {self.off_mm} mm / {self.off_deg} deg"
            )
        if self.contact and not (0 <= self.force_min_n < self.force_max_n):
            raise ValueError(
                f"force band must be 0 <= min < max, got {self.force_min_n}-{self.force_max_n} N"
            )


@dataclass(frozen=True)
class GateInputs:
    """One look at the rig. ``error_mm``/``error_deg`` None: no error can be computed (the
    reason then says why: no target, no calibration, no coil or head pose)."""

    error_mm: float | None
    error_deg: float | None
    tracking_state: str
    coil_age_ms: float
    head_age_ms: float
    holds: tuple[str, ...] = ()
    estop: bool = False
    force_n: float | None = None
    missing: str = ""
    #: When the error was measured (the head pose's stamp, ns): its rate between two looks.
    stamp_ns: int = 0


@dataclass(frozen=True)
class Verdict:
    open: bool
    reason: str  # "" when open; else one word (a hold-back's key) and a detail after ':'

    @property
    def kind(self) -> str:
        return self.reason.split(":", 1)[0]


class Gate:
    """The pulse enable: ``update(inputs)`` returns a :class:`Verdict`; ``on_target`` keeps
    the hysteresis state between updates. Reasons, first that applies: ``estop``,
    ``safety_hold``, ``lost`` (tracking not TRACKING), ``no_input``, ``stale``, ``force``,
    ``off_target``."""

    def __init__(self, settings: GateSettings | None = None) -> None:
        self.settings = settings or GateSettings()
        self.on_target = False
        #: (stamp ns, mm, deg) of the last error measured, and its growth rate (mm/s, deg/s).
        self._last: tuple[int, float, float] | None = None
        self._rate = (0.0, 0.0)

    def ahead(self, x: GateInputs) -> tuple[float, float]:
        """The error carried forward to the pulse: ``error + max(rate, 0) * (head age +
        lookahead)`` (mm, deg); the rate from the last two measurements of it."""
        if x.stamp_ns and self._last is not None and x.stamp_ns > self._last[0]:
            dt_s = (x.stamp_ns - self._last[0]) * 1e-9
            self._rate = ((x.error_mm - self._last[1]) / dt_s, (x.error_deg - self._last[2]) / dt_s)
        if x.stamp_ns and (self._last is None or x.stamp_ns > self._last[0]):
            self._last = (x.stamp_ns, x.error_mm, x.error_deg)
        horizon_s = (max(x.head_age_ms, 0.0) + self.settings.lookahead_ms) * 1e-3
        return (
            x.error_mm + max(self._rate[0], 0.0) * horizon_s,
            x.error_deg + max(self._rate[1], 0.0) * horizon_s,
        )

    def update(self, x: GateInputs) -> Verdict:
        s = self.settings
        if x.error_mm is not None:
            mm, deg = self.ahead(x)
            if self.on_target:
                self.on_target = mm <= s.off_mm and deg <= s.off_deg
            else:
                self.on_target = mm < s.on_mm and deg < s.on_deg
        else:
            self.on_target = False
            self._last, self._rate = None, (0.0, 0.0)
        if x.estop:
            return Verdict(False, "estop")
        if x.holds:
            return Verdict(False, f"safety_hold: {', '.join(sorted(x.holds))}")
        if x.tracking_state != "TRACKING":
            return Verdict(False, f"lost: tracking {x.tracking_state}")
        if x.error_mm is None:
            return Verdict(False, f"no_input: {x.missing}")
        age_ms = max(x.coil_age_ms, x.head_age_ms)
        if age_ms > s.max_pose_age_ms:
            return Verdict(False, f"stale: pose {age_ms:.0f} ms old > {s.max_pose_age_ms:g}")
        if s.contact:
            if x.force_n is None:
                return Verdict(False, "force: no wrench")
            if not s.force_min_n <= x.force_n <= s.force_max_n:
                return Verdict(
                    False,
                    f"force: {x.force_n:.1f} N outside {s.force_min_n:g}-{s.force_max_n:g} N",
                )
        if not self.on_target:
            return Verdict(False, f"off_target: {x.error_mm:.2f} mm, {x.error_deg:.2f} deg")
        return Verdict(True, "")
