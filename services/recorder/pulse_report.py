"""The report's "pulses" section: from the recorded ``stimulator/pulse`` messages (and the
simulator's truth, when recorded, for scoring only), how many pulses, how many on target,
where they landed, which were held back and why, and how well the trains kept time. Pure
apart from :func:`pulses_from_recording`, which reads an MCAP.

Timing figures (ms): ``lateness`` is each pulse's stamp minus the time its (hold-shifted)
schedule wanted it; ``interval_error`` is, for two consecutive pulses of the same train with
no hold or pause between them, the time between their stamps minus the planned time between
them (the protocol's own jitter: what p99 <= 1 ms is about).
"""

from __future__ import annotations

import collections
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from tmsbot.schemas.stimulation import Pulse, StimulatorState
from tmsbot.schemas.tracking import SimTruth

PULSE_TOPIC = "stimulator/pulse"
STATE_TOPIC = "stimulator/state"
TRUTH_TOPIC = "sim/truth/state"


def _stats(values: np.ndarray, digits: int = 4) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0}
    a = np.abs(v)
    return {
        "n": int(v.size),
        "rms": round(float(np.sqrt(np.mean(v * v))), digits),
        "p50": round(float(np.percentile(a, 50)), digits),
        "p99": round(float(np.percentile(a, 99)), digits),
        "max": round(float(a.max()), digits),
    }


class PulseCollector:
    """Keeps, from a recording's messages as they pass, what the "pulses" section needs: the
    pulse and stimulator-state payloads, and the truth samples near the pulses (the last
    ``truth_before`` before the first pulse or state, then all), so a recording with no
    stimulation keeps none of its truth."""

    def __init__(self, truth_before: int = 90) -> None:
        self._pairs: list[tuple[str, bytes]] = []
        self._truth: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=truth_before)
        self._started = False

    def passing(self, key: str, log_time_ns: int, payload: bytes) -> tuple[str, int, bytes]:
        """Look at one ``(key, log_time_ns, payload)`` and hand it on unchanged."""
        if key.endswith("/" + PULSE_TOPIC) or key.endswith("/" + STATE_TOPIC):
            if not self._started:
                self._pairs.extend(self._truth)
                self._started = True
            self._pairs.append((key, payload))
        elif key.endswith("/" + TRUTH_TOPIC):
            (self._pairs if self._started else self._truth).append((key, payload))
        return key, log_time_ns, payload

    def messages(self) -> tuple[list[Pulse], list[StimulatorState], list[SimTruth]]:
        """(pulses, states, truth) kept so far (invalid payloads skipped)."""
        pulses, states, truth, _ = split_messages(self._pairs)
        return pulses, states, truth


def split_messages(
    messages: Iterable[tuple[str, bytes]],
) -> tuple[list[Pulse], list[StimulatorState], list[SimTruth], int]:
    """Pulses, states and truth samples from ``(key, payload)`` pairs, and how many of those
    keys' payloads failed validation (counted, skipped)."""
    pulses, states, truth, invalid = [], [], [], 0
    for key, payload in messages:
        try:
            if key.endswith("/" + PULSE_TOPIC):
                pulses.append(Pulse.from_json(payload))
            elif key.endswith("/" + STATE_TOPIC):
                states.append(StimulatorState.from_json(payload))
            elif key.endswith("/" + TRUTH_TOPIC):
                truth.append(SimTruth.from_json(payload))
        except ValidationError:
            invalid += 1
    return pulses, states, truth, invalid


def pulses_from_recording(path: str | Path) -> list[Pulse]:
    """Every valid recorded pulse of an MCAP file, in file order."""
    from tmsbot.services.recorder.reader import RecordingReader

    reader = RecordingReader(path)
    pulses, _, _, _ = split_messages((m.key, m.payload) for m in reader.messages())
    return pulses


def truth_at_pulses(pulses: list[Pulse], truth: list[SimTruth]) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's own coil error (mm, deg) at each pulse: the truth sample nearest in
    time (NaN where it has none). Scoring only: the stimulator never reads the truth."""
    samples = sorted(
        (t.header.stamp_ns, t.coil_error_mm, t.coil_error_deg)
        for t in truth
        if t.coil_error_mm is not None
    )
    mm = np.full(len(pulses), np.nan)
    deg = np.full(len(pulses), np.nan)
    if not samples:
        return mm, deg
    stamps = np.array([s[0] for s in samples])
    for i, p in enumerate(pulses):
        j = int(np.searchsorted(stamps, p.header.stamp_ns))
        j = min(
            range(max(0, j - 1), min(len(samples), j + 1)),
            key=lambda k: abs(stamps[k] - p.header.stamp_ns),
        )
        mm[i], deg[i] = samples[j][1], samples[j][2]
    return mm, deg


def interval_errors_ms(pulses: list[Pulse]) -> np.ndarray:
    """Stamp interval minus planned interval (ms) of consecutive scheduled pulses of one
    train with nothing held between them."""
    out = []
    for a, b in zip(pulses, pulses[1:], strict=False):
        if a.planned_index < 0 or b.planned_index != a.planned_index + 1 or a.train != b.train:
            continue
        if b.held_ms > 0:
            continue
        planned = b.due_ns - a.due_ns
        out.append((b.header.stamp_ns - a.header.stamp_ns - planned) / 1e6)
    return np.array(out)


def pulse_summary(
    pulses: list[Pulse],
    states: list[StimulatorState] | None = None,
    truth: list[SimTruth] | None = None,
) -> dict[str, Any]:
    """The "pulses" section (JSON-serialisable); ``{"count": 0}`` when there are none."""
    pulses = sorted(pulses, key=lambda p: p.header.stamp_ns)
    if not pulses:
        return {"count": 0}
    errors = [p.error for p in pulses if p.error is not None]
    dist = np.array([e.distance_mm for e in errors])
    rot = np.array([e.rotation_deg for e in errors])
    scheduled = [p for p in pulses if p.planned_index >= 0]
    lateness = np.array([(p.header.stamp_ns - p.due_ns) / 1e6 for p in scheduled])
    held = collections.Counter(p.hold_reason for p in pulses if p.held_ms > 0)
    last = states[-1] if states else None
    out: dict[str, Any] = {
        "count": len(pulses),
        "protocol": pulses[-1].protocol,
        "backend": pulses[-1].backend,
        "on_target_fraction": round(sum(p.on_target for p in pulses) / len(pulses), 5),
        "fired_while_disabled": sum(not p.enabled for p in pulses),
        "while_lost": sum(p.tracking_state != "TRACKING" for p in pulses),
        "without_error": len(pulses) - len(errors),
        "error_mm": _stats(dist),
        "error_deg": _stats(rot),
        "target_error_mm": _stats(np.array([e.target_error_mm for e in errors])),
        "angular_error_deg": _stats(np.array([e.angular_error_deg for e in errors])),
        "twist_error_deg": _stats(np.array([e.twist_error_deg for e in errors])),
        "held_back_pulses": dict(held),
        "held_ms": _stats(np.array([p.held_ms for p in pulses if p.held_ms > 0])),
        "lateness_ms": _stats(lateness),
        "interval_error_ms": _stats(interval_errors_ms(pulses)),
        "coil_pose_gap_ms": _stats(np.array([p.coil_pose_gap_ms for p in pulses])),
        "head_pose_gap_ms": _stats(np.array([p.head_pose_gap_ms for p in pulses])),
        "record_latency_ms": _stats(np.array([p.record_latency_ms for p in pulses])),
    }
    if last is not None:
        out["session"] = {
            "state": last.state,
            "planned": last.pulses_planned,
            "fired": last.pulses_fired,
            "held_back": last.held_back,
            "skipped": last.skipped,
            "refused_triggers": last.refused_triggers,
            "detail": last.detail,
        }
    if truth:
        mm, deg = truth_at_pulses(pulses, truth)
        ok = np.isfinite(mm)
        out["truth_error_mm"] = _stats(mm[ok])
        out["truth_error_deg"] = _stats(deg[ok])
    return out


def plot_pulses(pulses: list[Pulse], path: str | Path) -> Path:
    """One PNG: each pulse's coil error (mm, deg) against the session's time, off-target
    pulses in red, held-back pulses marked with how long they waited (matplotlib through
    ``plots._pyplot``, the recorder's one import of it)."""
    from tmsbot.services.recorder.plots import _pyplot

    plt = _pyplot()
    pulses = sorted(pulses, key=lambda p: p.header.stamp_ns)
    path = Path(path)
    fig, (ax_mm, ax_deg, ax_held) = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    if pulses:
        t0 = pulses[0].header.stamp_ns
        t_s = np.array([(p.header.stamp_ns - t0) / 1e9 for p in pulses])
        mm = np.array([p.error.distance_mm if p.error else np.nan for p in pulses])
        deg = np.array([p.error.rotation_deg if p.error else np.nan for p in pulses])
        off = np.array([not p.on_target for p in pulses])
        held = np.array([p.held_ms for p in pulses])
        for ax, v, unit in ((ax_mm, mm, "mm"), (ax_deg, deg, "deg")):
            ax.plot(t_s[~off], v[~off], ".", ms=3, label="on target")
            ax.plot(t_s[off], v[off], "r.", ms=5, label="off target")
            ax.set_ylabel(f"coil error ({unit})")
        ax_mm.legend(loc="upper right")
        ax_held.bar(t_s[held > 0], held[held > 0], width=0.3, color="tab:orange")
    ax_held.set_ylabel("held back (ms)")
    ax_held.set_xlabel("time from the first pulse (s)")
    ax_mm.set_title(f"pulses: {len(pulses)}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


#: What a stimulation session must meet (the report's pulse checks).
PULSE_TARGETS = {
    "on_target_fraction": 0.99,
    "truth_error_rms_mm": 1.0,
    "truth_error_rms_deg": 0.5,
    "interval_error_p99_ms": 1.0,
}


def pulse_checks(report: dict[str, Any], make_check) -> list:
    """Target checks of a run with pulses (``make_check(name, value, limit, unit)``), or []:
    off-target fraction, the per-pulse coil error against the simulator's truth (when it was
    recorded), pulses while not tracking or while the gate was closed, train timing."""
    p = report.get("pulses") or {}
    if not p.get("count"):
        return []
    on = p.get("on_target_fraction")
    checks = [
        make_check(
            "pulses off target", None if on is None else round(1.0 - on, 5),
            round(1.0 - PULSE_TARGETS["on_target_fraction"], 5), "of pulses",
        ),
        make_check("pulses while not tracking", float(p.get("while_lost", 0)), 0.0, "pulses"),
        make_check("pulses fired while disabled", float(p.get("fired_while_disabled", 0)), 0.0,
                   "pulses"),
        make_check("pulse interval error p99", (p.get("interval_error_ms") or {}).get("p99"),
                   PULSE_TARGETS["interval_error_p99_ms"], "ms"),
    ]  # fmt: skip
    if "truth_error_mm" in p:
        checks += [
            make_check("per-pulse coil error RMS", p["truth_error_mm"].get("rms"),
                       PULSE_TARGETS["truth_error_rms_mm"], "mm"),
            make_check("per-pulse coil error RMS", (p.get("truth_error_deg") or {}).get("rms"),
                       PULSE_TARGETS["truth_error_rms_deg"], "deg"),
        ]  # fmt: skip
    return checks


def pulse_rows(report: dict[str, Any]) -> list[tuple[str, str, str]]:
    """Summary rows of a run with pulses, or []."""
    p = report.get("pulses") or {}
    if not p.get("count"):
        return []
    truth = p.get("truth_error_mm") or {}
    session = p.get("session") or {}
    held = sum((p.get("held_back_pulses") or {}).values())
    return [
        (
            f"pulses ({p.get('protocol', '')}, {p.get('backend', '')})",
            f"{p['count']} fired of {session.get('planned', '?')}, "
            f"{100 * p.get('on_target_fraction', 0):.1f} % on target, {held} held back",
            ">= 99 % on target",
        ),
        (
            "per-pulse coil error RMS (truth)",
            f"{truth.get('rms', float('nan')):.2f} mm / "
            f"{(p.get('truth_error_deg') or {}).get('rms', float('nan')):.2f} deg",
            "<= 1 mm / 0.5 deg",
        ),
        (
            "pulse interval error p99",
            f"{(p.get('interval_error_ms') or {}).get('p99', float('nan')):.2f} ms",
            "<= 1 ms",
        ),
    ]
