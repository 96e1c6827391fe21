"""Is the phantom log fit to judge the coil by? Its clock, its gaps and its robot model (pure).

Nothing is evaluated on mismatched clocks: the phantom's stamps must be the coil rig's time.
Two independent tests say whether they are:

- **receipt**: the recorder stamps every message with its own receive time (``log_time``); a
  state is received after it was measured, by a few ms on a lab's network. A median
  ``log_time - stamp`` below ``-MAX_EARLY_MS`` or above ``MAX_LATE_MS`` is a clock offset
  between the phantom's logging PC and the recording PC.
- **motion**: the head tracker's poses are stamped by the coil rig's camera clock; the head's
  angular speed is the same whichever frame it is seen in, so the lag maximising the
  cross-correlation of the tracker's and the phantom's angular speeds is the clock offset
  (plus the tracker's small delay); beyond ``MAX_MOTION_LAG_MS`` it is refused.

Gaps: intervals between phantom states longer than ``GAP_MS`` are named; the evaluation
interpolates across those up to 1 s (their effect on the RMS is part of its predicted
uncertainty), leaves longer ones out, and refuses a log that is too much gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A state received more than this before its stamp (ms): the stamp's clock runs ahead.
MAX_EARLY_MS = 5.0
#: A median receive delay beyond this (ms) is named: the logger lags, or its clock runs behind.
MAX_LATE_MS = 100.0
#: Beyond this (ms) it is a clock offset, whatever the motion says.
MAX_LATE_FATAL_MS = 1000.0
#: The tracker's motion may lag the phantom's by at most this much (ms; its own delay is
#: a frame or two of processing, the stamps are exposure times).
MAX_MOTION_LAG_MS = 25.0
#: An interval between phantom states longer than this (ms) is a gap.
GAP_MS = 20.0
#: At most this fraction of the window may be gaps.
MAX_GAP_FRACTION = 0.2


@dataclass(frozen=True)
class Finding:
    """One thing wrong with the input: ``kind`` (clock_offset, gap, model, ...), whether it
    stops the evaluation, and a sentence naming it."""

    kind: str
    fatal: bool
    detail: str

    def as_dict(self) -> dict:
        return {"kind": self.kind, "fatal": self.fatal, "detail": self.detail}


def model_findings(log_models: set[str], expected: str, what: str) -> list[Finding]:
    """A log whose states name another robot model than the calibration's."""
    other = sorted(m for m in log_models if m != expected)
    if not other:
        return []
    return [
        Finding(
            "model",
            True,
            f"the {what} log is of a {'/'.join(other)}, the calibration of a {expected}: "
            "its kinematics would put the robot elsewhere",
        )
    ]


def receipt_findings(stamp_ns: np.ndarray, log_time_ns: np.ndarray) -> tuple[list[Finding], float]:
    """Clock offset by receipt (module docstring); also the median delay (ms). Received
    before its stamp: the stamp's clock runs ahead (fatal). Late by more than
    :data:`MAX_LATE_MS`: the logger fell behind or its clock runs behind; fatal beyond
    :data:`MAX_LATE_FATAL_MS`, else named (the motion check decides)."""
    delay_ms = (np.asarray(log_time_ns, np.int64) - np.asarray(stamp_ns, np.int64)) / 1e6
    median = float(np.median(delay_ms))
    what = (
        f"the phantom log's stamps are {median:+.1f} ms from the recorder's receive times "
        f"(median; expected 0 to {MAX_LATE_MS:g} ms)"
    )
    if median < -MAX_EARLY_MS or median > MAX_LATE_FATAL_MS:
        return [
            Finding("clock_offset", True, what + ": its clock is offset from the coil rig's")
        ], median
    if median > MAX_LATE_MS:
        return [Finding("late_log", False, what + ": the logger fell behind, or its clock")], median
    return [], median


def motion_findings(lag_ms: float | None) -> list[Finding]:
    """Clock offset by motion (module docstring), from the tracker-behind-phantom lag (ms)."""
    if lag_ms is None:
        return [
            Finding(
                "clock_unchecked",
                False,
                "the head hardly moved: the clocks could not be compared by motion",
            )
        ]
    if abs(lag_ms) > MAX_MOTION_LAG_MS:
        return [
            Finding(
                "clock_offset",
                True,
                f"the head tracker's motion is {lag_ms:+.1f} ms behind the phantom log's "
                f"(cross-correlation of the head's angular speed; at most {MAX_MOTION_LAG_MS:g} "
                "ms expected): the two clocks disagree",
            )
        ]
    return []


def gaps(stamp_ns: np.ndarray, window_ns: tuple[int, int]) -> list[tuple[float, float]]:
    """``(start_s, duration_ms)`` of every interval longer than :data:`GAP_MS` between states
    inside the window (start from the window's start), the window's ends included."""
    lo, hi = window_ns
    t = np.asarray(stamp_ns, np.int64)
    t = np.concatenate([[lo], t[(t > lo) & (t < hi)], [hi]])
    d_ms = np.diff(t) / 1e6
    idx = np.flatnonzero(d_ms > GAP_MS)
    return [(round((t[i] - lo) / 1e9, 3), round(float(d_ms[i]), 1)) for i in idx]


def gap_findings(stamp_ns: np.ndarray, window_ns: tuple[int, int]) -> list[Finding]:
    """Each gap named (not fatal: left out); fatal when gaps fill much of the window."""
    found = gaps(stamp_ns, window_ns)
    if not found:
        return []
    span_ms = (window_ns[1] - window_ns[0]) / 1e6
    total_ms = sum(d for _, d in found)
    listed = ", ".join(f"{d:.0f} ms at {s:.2f} s" for s, d in found[:10])
    more = f" and {len(found) - 10} more" if len(found) > 10 else ""
    findings = [
        Finding(
            "gap",
            False,
            f"{len(found)} gap(s) in the phantom log ({listed}{more}; {total_ms:.0f} ms in "
            "all): joints interpolated across those up to 1 s (their effect is in the "
            "predicted uncertainty), longer ones left out",
        )
    ]
    if total_ms > MAX_GAP_FRACTION * span_ms:
        findings.append(
            Finding(
                "gap",
                True,
                f"the phantom log is missing {100 * total_ms / span_ms:.0f} % of the tracking "
                f"window (at most {100 * MAX_GAP_FRACTION:.0f} %)",
            )
        )
    return findings


def drop_gaps(stamp_ns: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Mask of evaluation times ``t_ns`` not inside a gap of the log ``stamp_ns``."""
    j = np.clip(np.searchsorted(stamp_ns, t_ns), 1, len(stamp_ns) - 1)
    return (stamp_ns[j] - stamp_ns[j - 1]) / 1e6 <= GAP_MS
