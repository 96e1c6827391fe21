"""The contact-mode part of the report: the true coil-scalp force against the set force, lost
contact, and the coil's error tangent to the scalp (the axial error is the force loop's to set).

Gathered from ``sim/truth/wrench`` (the simulator's true contact wrench), ``sim/truth/state``
(coil and target poses) and the motion compensator's heartbeat (``contact_force_n``, present
in contact mode). A recording without a true wrench has no force section.

The figures cover the tracking window from 1 s after the true force first reaches the set
force (the loop's settling, ``tests/services/motion_compensator/test_force.py``: within 1 s of
the touch) to the last tracking goal; before that the coil is seeking the scalp from hover.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tmsbot.schemas.geometry import invert, rotation_angle_rad

WRENCH_TRUTH_NAME = "sim/truth/wrench"
SETTLE_S = 1.0
#: Below this true force (N) the coil is not touching the scalp.
CONTACT_MIN_N = 0.05
TARGETS = {"force_rms_n": 0.5, "force_max_n": 8.0, "lost_contact_ms": 100.0}


@dataclass
class ForceData:
    """Per rig: ``truth`` [(stamp_ns, axial force N)], ``tangent`` [(stamp_ns, tangential mm,
    angle deg, axial mm)] of the coil in the target frame, ``set_n`` from the heartbeat,
    ``events`` the compensator's force events (retracts, re-arms)."""

    truth: list[tuple[int, float]] = field(default_factory=list)
    tangent: list[tuple[int, float, float, float]] = field(default_factory=list)
    set_n: float | None = None
    #: The compensator's ``force`` events and its retracts of any kind (in contact a pose
    #: gate's refusal retracts too): (stamp_ns, action, "kind: detail").
    events: list[tuple[int, str, str]] = field(default_factory=list)


def collect_message(force: dict[str, ForceData], name: str, rig: str, message) -> None:
    """Keep what the force section needs from one decoded message."""
    if name == WRENCH_TRUTH_NAME:
        d = force.setdefault(rig, ForceData())
        d.truth.append((message.header.stamp_ns, -float(message.force_tool_n[2])))
    elif name == "sim/truth/state" and message.T_base_target is not None:
        d = force.setdefault(rig, ForceData())
        T = invert(message.T_base_target.to_matrix()) @ message.T_base_coil.to_matrix()
        d.tangent.append(
            (
                message.header.stamp_ns,
                1e3 * float(np.hypot(T[0, 3], T[1, 3])),
                float(np.degrees(rotation_angle_rad(T[:3, :3]))),
                1e3 * float(T[2, 3]),
            )
        )
    elif name == "motion_compensator/safety" and (
        message.kind == "force" or message.action == "retract"
    ):
        d = force.setdefault(rig, ForceData())
        d.events.append(
            (message.header.stamp_ns, message.action, f"{message.kind}: {message.detail}")
        )
    elif name == "motion_compensator/health" and "contact_force_n" in message.detail:
        force.setdefault(rig, ForceData()).set_n = float(message.detail["contact_force_n"])


def _window(d: ForceData, track_window_ns: tuple[int, int] | None):
    if track_window_ns is None or not d.truth or d.set_n is None:
        return None
    lo, hi = track_window_ns
    truth = np.array(sorted(d.truth), dtype=float)
    inside = (truth[:, 0] >= lo) & (truth[:, 0] <= hi)
    reached = np.flatnonzero(inside & (truth[:, 1] >= d.set_n))
    if reached.size == 0:
        return None
    return int(truth[reached[0], 0] + SETTLE_S * 1e9), hi


def force_section(
    force: dict[str, ForceData], rig: str | None, track_window_ns: tuple[int, int] | None
) -> dict[str, Any] | None:
    """The report's ``force`` section, or None (no contact-mode run in the recording)."""
    d = force.get(rig) if rig is not None else None
    if d is None or not d.truth or d.set_n is None:
        return None
    window = _window(d, track_window_ns)
    out: dict[str, Any] = {
        "set_n": d.set_n,
        "window_ns": list(window) if window else None,
        "settle_s": SETTLE_S,
        "targets": TARGETS,
        "retracts": sum(1 for _, action, _ in d.events if action == "retract"),
        "re_engaged": sum(
            1 for _, action, what in d.events if action == "resume" and what.startswith("force")
        ),
        "events": [f"{action}: {detail}" for _, action, detail in sorted(d.events)][:20],
    }
    if window is None:
        return out | {"n": 0, "note": "the true force never reached the set force"}
    truth = np.array(sorted(d.truth), dtype=float)
    truth = truth[(truth[:, 0] >= window[0]) & (truth[:, 0] <= window[1])]
    error = truth[:, 1] - d.set_n
    touching = truth[:, 1] > CONTACT_MIN_N
    lost_ms = 0.0
    start = None
    for t, on in zip(truth[:, 0], touching, strict=True):
        if not on and start is None:
            start = t
        elif on and start is not None:
            lost_ms, start = max(lost_ms, (t - start) / 1e6), None
    if start is not None:
        lost_ms = max(lost_ms, (truth[-1, 0] - start) / 1e6)
    tan = np.array(sorted(d.tangent), dtype=float)
    tan = tan[(tan[:, 0] >= window[0]) & (tan[:, 0] <= window[1])] if tan.size else tan

    def rms(x: np.ndarray) -> float | None:
        return round(float(np.sqrt(np.mean(x**2))), 3) if x.size else None

    return out | {
        "n": int(truth.shape[0]),
        "rms_error_n": rms(error),
        "mean_n": round(float(truth[:, 1].mean()), 3),
        "max_n": round(float(truth[:, 1].max()), 3),
        "min_n": round(float(truth[:, 1].min()), 3),
        "lost_contact_max_ms": round(lost_ms, 1),
        "lost_contact_fraction": round(float(1.0 - touching.mean()), 4),
        "tangential": {
            "n": int(tan.shape[0]),
            "rms_mm": rms(tan[:, 1]) if tan.size else None,
            "max_mm": round(float(tan[:, 1].max()), 3) if tan.size else None,
            "rms_deg": rms(tan[:, 2]) if tan.size else None,
            "axial_mean_mm": round(float(tan[:, 3].mean()), 3) if tan.size else None,
        },
    }


def force_checks(report: dict[str, Any], make_check) -> list:
    """Target checks of a contact-mode run (``make_check(name, value, limit, unit)``), or []."""
    f = report.get("force")
    if not f:
        return []
    tan = f.get("tangential") or {}
    return [
        make_check("force error RMS", f.get("rms_error_n"), TARGETS["force_rms_n"], "N"),
        make_check("force max", f.get("max_n"), TARGETS["force_max_n"], "N"),
        make_check("lost contact", f.get("lost_contact_max_ms"), TARGETS["lost_contact_ms"], "ms"),
        make_check("tangential coil error RMS", tan.get("rms_mm"), 1.0, "mm"),
        make_check("tangential coil error RMS", tan.get("rms_deg"), 0.5, "deg"),
    ]


def force_rows(report: dict[str, Any]) -> list[tuple[str, str, str]]:
    """Summary rows of a contact-mode run, or []."""
    f = report.get("force")
    if not f or not f.get("n"):
        return [] if not f else [("contact force", f.get("note", "n/a"), "")]
    tan = f.get("tangential") or {}
    return [
        (
            f"contact force (set {f['set_n']:g} N)",
            f"RMS error {f['rms_error_n']:.2f} N, max {f['max_n']:.2f} N, mean {f['mean_n']:.2f} N",
            "RMS <= 0.5 N, max <= 8 N",
        ),
        ("lost contact, longest", f"{f['lost_contact_max_ms']:.0f} ms", "<= 100 ms"),
        (
            "force retracts / re-engaged",
            f"{f.get('retracts', 0)} / {f.get('re_engaged', 0)}",
            "a retract is followed by contact again",
        ),
        (
            "tangential coil error RMS",
            f"{tan.get('rms_mm', 0):.2f} mm / {tan.get('rms_deg', 0):.2f} deg "
            f"(axial {tan.get('axial_mean_mm', 0):+.1f} mm)",
            "<= 1 mm / 0.5 deg",
        ),
    ]


def plot_force(force: dict[str, ForceData], rig: str | None, t0_ns: int, path: Path) -> Path | None:
    """``force.png``: the true contact force against the set force, and the tangential coil
    error, over the run; None without a force section."""
    d = force.get(rig) if rig is not None else None
    if d is None or not d.truth or d.set_n is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = np.array(sorted(d.truth), dtype=float)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(12, 6), sharex=True)
    t = (truth[:, 0] - t0_ns) / 1e9
    ax.plot(t, truth[:, 1], lw=0.7, label="true contact force (sim/truth/wrench)")
    ax.axhline(d.set_n, color="g", ls="--", lw=0.8, label=f"set {d.set_n:g} N")
    ax.axhline(TARGETS["force_max_n"], color="r", ls=":", lw=0.8, label="never above 8 N")
    ax.set_ylabel("N")
    ax.legend(loc="upper right", fontsize=8)
    if d.tangent:
        tan = np.array(sorted(d.tangent), dtype=float)
        ts = (tan[:, 0] - t0_ns) / 1e9
        bx.plot(ts, tan[:, 1], lw=0.7, label="tangential error mm")
        bx.plot(ts, tan[:, 2], lw=0.7, label="orientation error deg")
        bx.legend(loc="upper right", fontsize=8)
    bx.set_xlabel("s since the recording's first message")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
