"""The force loop of contact mode: the coil's offset along its own axis that holds a set force.

Pure: wrench samples (stamp, flange-frame wrench) in; the axial offset ``dz_m`` of the coil
from its taught (hover) target, and verdicts, out. The compensator puts the offset into every
goal, ``T_head_coil @ Tz(dz_m)``: the head motion is fed forward by the goal itself (the target
rides on the tracked head), so this loop only trims what tracking leaves along the axis.

States (``ForceLoop.state``):

- ``idle``: no contact wanted; every reading goes into the free-air window that zeroes the
  bias. ``engage()`` takes the window's mean as the bias (refused if the window is short or
  not quiet: a coil that is touching, or a sensor that is not settled, is no free air).
- ``engaged``: each reading moves ``dz_m`` at ``gain * (set - measured)`` m/s, clipped to
  ``max_in_speed_m_s`` inward (the seek toward the scalp before the first touch) and
  ``max_out_speed_m_s`` outward, within ``[min_offset_m, max_offset_m]``.
- ``releasing``: ``dz_m`` returns to 0 (hover) at ``release_speed_m_s``; then ``idle``.

Verdicts of a reading (kind ``force``): above ``limit_n`` once zeroed, whatever the state (the
coil must back off); a step larger than ``max_jump_n`` between the median of the newest
``jump_window`` readings and the median of the ``jump_window`` before them (a bias step or a
knock: the level moves and stays); ``frozen_samples`` readings in a row bit-identical (a real
sensor's noise never repeats; a dead driver thread does). :meth:`check_age` says ``stale``
for no reading younger than ``max_age_ms``.

Why medians and not one sample to the next: the scalp's damping turns the coil's velocity
ripple into force at once (20 N s/m: 50 mm/s is 1 N), so the true force of a coil following a
turning head changes by up to 1.8 N between two readings (``tmsbot demo --contact-force 3
--profile sudden_turns``, 10-40 ms between readings on the loaded demo machine; random_smooth:
1.3 N), and a 1.5 N one-sample rule retracted the coil in the first turn. The median step over
4 readings stayed below 0.9 N in both runs, while a bias step moves it by the whole step within
two readings of a 4 N step (three of a 2 N one): the rule keeps its 1.5 N and loses 8-16 ms.

Readings that repeat the previous one bit for bit never go into the free-air window (a
frozen sensor repeats the reading it froze at, maybe in contact: zeroed on it, the loop took a
3 N push for free air and its first fresh reading for a -3 N jump).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.force import wrench_in_frame
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.safety_types import Verdict


@dataclass(frozen=True)
class ForceLimits:
    """The loop's set point, gains and limits (N, m, m/s, ms); see the module docstring.

    No defaults: the one source of every value is the service's settings
    (:meth:`from_settings`), so a test of the loop tests the thresholds the product uses.
    """

    set_n: float
    limit_n: float
    gain_m_s_per_n: float
    max_in_speed_m_s: float
    max_out_speed_m_s: float
    release_speed_m_s: float
    min_offset_m: float
    max_offset_m: float
    max_age_ms: float
    max_jump_n: float
    jump_window: int
    frozen_samples: int
    zero_window_s: float
    zero_min_samples: int
    zero_max_std_n: float

    @classmethod
    def from_settings(cls, s: MotionCompensatorSettings) -> ForceLimits:
        """The limits of a compensator with settings ``s`` (its ``force_*`` fields)."""
        return cls(
            set_n=s.contact_force_n,
            limit_n=s.force_limit_n,
            gain_m_s_per_n=s.force_gain_m_s_per_n,
            max_in_speed_m_s=s.force_max_in_speed_m_s,
            max_out_speed_m_s=s.force_max_out_speed_m_s,
            release_speed_m_s=s.force_release_speed_m_s,
            min_offset_m=s.force_min_offset_m,
            max_offset_m=s.force_max_offset_m,
            max_age_ms=s.max_wrench_age_ms,
            max_jump_n=s.force_max_jump_n,
            jump_window=s.force_jump_window,
            frozen_samples=s.force_frozen_samples,
            zero_window_s=s.force_zero_window_s,
            zero_min_samples=s.force_zero_min_samples,
            zero_max_std_n=s.force_zero_max_std_n,
        )


class ForceLoop:
    """Axial force control from flange wrench readings (see the module docstring).

    Parameters
    ----------
    limits : ForceLimits
    T_flange_coil : (4, 4) ndarray
        The coil in the flange frame (m): readings are turned into the coil frame with it.
    """

    def __init__(self, limits: ForceLimits, T_flange_coil: np.ndarray) -> None:
        self.limits = limits
        self.T_flange_coil = np.asarray(T_flange_coil, dtype=np.float64)
        self.state = "idle"
        self.dz_m = 0.0
        #: Bias (6,) removed from every reading: force N, torque N m, flange frame.
        self.bias: np.ndarray | None = None
        #: Newest reading: (stamp_ns, axial force N after bias removal, or raw before zeroing).
        self.last: tuple[int, float] | None = None
        self._raw: np.ndarray | None = None
        self._same = 0
        self._free_air: collections.deque[tuple[int, np.ndarray]] = collections.deque()
        #: Axial force of the newest 2 * jump_window readings, bias not removed (N).
        self._recent: collections.deque[float] = collections.deque(maxlen=2 * limits.jump_window)

    # ----------------------------------------------------------------- readings
    def axial_force_n(self, wrench_flange: np.ndarray) -> float:
        """The push along the coil's +z (N, > 0 pressing) of a raw reading (6,), bias removed
        (if zeroed)."""
        raw = self._axial_raw_n(np.asarray(wrench_flange, dtype=np.float64))
        return raw if self.bias is None else raw - self._axial_raw_n(self.bias)

    def _axial_raw_n(self, wrench_flange: np.ndarray) -> float:
        """The push along the coil's +z (N) of a wrench (6,), bias not removed."""
        return -float(wrench_in_frame(wrench_flange, self.T_flange_coil)[2])

    def on_reading(self, stamp_ns: int, wrench_flange: np.ndarray) -> tuple[str, Verdict] | None:
        """Take a raw reading (6,) (force N, torque N m, flange frame) measured at
        ``stamp_ns``; in ``engaged`` move the offset.

        Returns None, or ``("limit", verdict)`` for a force above the limit (the coil must back
        off) or ``("fault", verdict)`` for a reading not to be trusted; the offset is then
        left where it was."""
        L = self.limits
        w = np.asarray(wrench_flange, dtype=np.float64)
        previous = self.last
        repeated = self._raw is not None and np.array_equal(w, self._raw)
        self._same = self._same + 1 if repeated else 0
        self._raw = w.copy()
        raw = self._axial_raw_n(w)
        force = raw if self.bias is None else raw - self._axial_raw_n(self.bias)
        self.last = (stamp_ns, force)
        if previous is not None and stamp_ns - previous[0] > L.max_age_ms * 1e6:
            self._recent.clear()  # no step across a gap: the stale verdict covers it
        self._recent.append(raw)
        if self.state == "idle" and not repeated:
            self._free_air.append((stamp_ns, w))
        while self._free_air and stamp_ns - self._free_air[0][0] > L.zero_window_s * 1e9:
            self._free_air.popleft()
        if self._same + 1 >= L.frozen_samples:
            self._free_air.clear()
            return "fault", Verdict(
                "force", f"F/T sensor frozen: {self._same + 1} identical readings"
            )
        step = self._step_n()
        if step is not None and abs(step[1] - step[0]) > L.max_jump_n:
            self._recent.clear()  # one verdict per step
            return "fault", Verdict(
                "force",
                f"implausible force jump {step[0]:.2f} -> {step[1]:.2f} N (median of "
                f"{L.jump_window} readings before and after, > {L.max_jump_n:.1f} N): bias "
                "step or sensor fault",
            )
        if self.bias is not None and force > L.limit_n:
            return "limit", Verdict(
                "force", f"contact force {force:.1f} N > limit {L.limit_n:.1f} N"
            )
        if previous is None or stamp_ns <= previous[0]:
            return None
        dt_s = min((stamp_ns - previous[0]) * 1e-9, 0.05)
        if self.state == "engaged":
            speed = np.clip(L.gain_m_s_per_n * (L.set_n - force), -L.max_out_speed_m_s,
                            L.max_in_speed_m_s)  # fmt: skip
            self.dz_m = float(np.clip(self.dz_m + speed * dt_s, L.min_offset_m, L.max_offset_m))
        return None

    def _step_n(self) -> tuple[float, float] | None:
        """(median before, median after) of the two newest ``jump_window`` runs of axial
        force (N, bias removed if zeroed), or None while fewer readings are kept."""
        n = self.limits.jump_window
        if len(self._recent) < 2 * n:
            return None
        r = np.fromiter(self._recent, dtype=np.float64)
        offset = 0.0 if self.bias is None else self._axial_raw_n(self.bias)
        return float(np.median(r[:n])) - offset, float(np.median(r[n:])) - offset

    def check_age(self, t_now_ns: int) -> Verdict | None:
        """``stale`` (kind ``force``) if no reading is younger than ``max_age_ms``."""
        max_ns = self.limits.max_age_ms * 1e6
        if self.last is None or t_now_ns - self.last[0] > max_ns:
            age = "none" if self.last is None else f"{(t_now_ns - self.last[0]) / 1e6:.0f} ms old"
            return Verdict("force", f"no fresh F/T reading ({age})")
        return None

    # ----------------------------------------------------------------- state
    def engage(self, t_now_ns: int) -> Verdict | None:
        """Zero the bias on the free-air window and start holding the set force; a verdict
        if the window cannot zero the sensor."""
        L = self.limits
        if self.state == "engaged":
            return None
        stale = self.check_age(t_now_ns)
        if stale is not None:
            return stale
        window = [w for t, w in self._free_air if t_now_ns - t <= L.zero_window_s * 1e9 + 1e8]
        if len(window) < L.zero_min_samples:
            return Verdict("force", f"cannot zero the F/T sensor: {len(window)} free-air readings")
        W = np.stack(window)
        axial = -np.array([wrench_in_frame(w, self.T_flange_coil)[2] for w in W])
        if float(axial.std()) > L.zero_max_std_n:
            return Verdict(
                "force",
                f"cannot zero the F/T sensor: free-air force varies {axial.std():.2f} N "
                f"(> {L.zero_max_std_n:.2f} N)",
            )
        self.bias = W.mean(axis=0)
        self.state = "engaged"
        if self.last is not None:
            self.last = (self.last[0], self.axial_force_n(self._raw))
        return None

    def release(self) -> None:
        """Return to hover (``dz_m`` -> 0 at the release speed, see :meth:`step_release`)."""
        if self.state == "engaged" or (self.state == "idle" and self.dz_m != 0.0):
            self.state = "releasing"

    def reset(self) -> None:
        """Forget the offset at once (after a backing-off retract: the coil is held away)."""
        self.state, self.dz_m = "idle", 0.0
        self._free_air.clear()

    def step_release(self, dt_s: float) -> None:
        """While ``releasing``: move the offset toward 0; ``idle`` once there."""
        if self.state != "releasing":
            return
        step = self.limits.release_speed_m_s * dt_s
        self.dz_m = 0.0 if abs(self.dz_m) <= step else self.dz_m - np.sign(self.dz_m) * step
        if self.dz_m == 0.0:
            self.state = "idle"
            self._free_air.clear()  # the readings while releasing were no free air
