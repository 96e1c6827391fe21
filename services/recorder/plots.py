"""Figures of a report a person can read: motion at millimetre scale, phases shaded, no lines
across gaps, stacked latency per stage, error histograms; and one ``report.html`` with them.

matplotlib (Agg backend) is imported here and nowhere else. Times on every x axis are seconds
since the recording's first message; the phases (calibrate, approach, track) are the goal
intervals of :func:`~tmsbot.services.recorder.analyses.phases`.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

import numpy as np

from tmsbot.services.recorder.analyses import (
    coil_errors,
    frame_breakdown,
    head_errors,
    phases,
    primary_rig,
    tracking_states_in_window,
)
from tmsbot.services.recorder.report_data import ReportData
from tmsbot.services.recorder.targets import (
    TARGET_P50_MS,
    TARGET_P99_MS,
    TARGETS,
    check_targets,
    summary_rows,
)

PHASE_COLOURS = {
    "calibrate": "#f2d7a6",
    "approach": "#c7dcf0",
    "track": "#cfe8c9",
    "retract": "#f0c7c7",
}
#: A series with a gap longer than this (s) between samples is drawn as two lines.
MAX_GAP_S = 0.25


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _seconds(data: ReportData, stamps_ns) -> np.ndarray:
    return (np.asarray(stamps_ns, dtype=float) - (data.first_log_ns or 0)) / 1e9


def gapped(
    t_s: np.ndarray, y: np.ndarray, max_gap_s: float = MAX_GAP_S
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with a NaN row inserted wherever consecutive times are more than
    ``max_gap_s`` apart, so matplotlib breaks the line there instead of drawing across.

    Parameters
    ----------
    t_s : (n,)
        Sorted times (s).
    y : (n,) or (n, k)
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    if t_s.size < 2:
        return t_s, y
    cut = np.flatnonzero(np.diff(t_s) > max_gap_s) + 1
    nan_row = np.full((1,) + y.shape[1:], np.nan)
    t_out = np.insert(t_s, cut, np.nan)
    y_out = np.insert(y, cut, nan_row, axis=0)
    return t_out, y_out


def shade_phases(ax, data: ReportData, label: bool = False) -> None:
    """Shade every phase interval of the primary rig on ``ax`` (and name it if ``label``)."""
    for name, start, end in phases(data):
        a, b = _seconds(data, [start, end])
        ax.axvspan(a, b, color=PHASE_COLOURS.get(name, "#dddddd"), alpha=0.6, lw=0, zorder=0)
        if label:
            ax.text(
                (a + b) / 2,
                0.98,
                name,
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
                color="0.3",
            )


def plot_motion(data: ReportData, path: Path) -> Path:
    """Head and coil position as motion from their start (mm), estimate against truth.

    Head: the tracked head origin in the camera frame and where the truth puts that point
    (offset at each reference's first tracked frame), minus the first tracked value. Coil: the
    compensator's goal and the simulated coil in the base frame, minus the truth coil position
    at the first goal. LOST head poses in the tracking phase are marked with red ticks.
    """
    plt = _pyplot()
    rig = primary_rig(data)
    head = head_errors(data, rig)
    fig, axes = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True)
    ax = axes[0]
    shade_phases(ax, data, label=True)
    if head.stamp_ns.size:
        t = _seconds(data, head.stamp_ns)
        p0 = head.position_track_m[0]
        for series, style, name in [
            (head.position_true_m, ":", "truth"),
            (head.position_track_m, "-", "tracker"),
        ]:
            tt, yy = gapped(t, (series - p0) * 1e3)
            for i, axis in enumerate("xyz"):
                ax.plot(tt, yy[:, i], style, lw=1.2, color=f"C{i}", label=f"{name} {axis}")
    coil = coil_errors(data, rig)
    lost = tracking_states_in_window(data, coil.window_ns, rig)["lost_stamps_ns"]
    if lost:
        ax.plot(
            _seconds(data, lost),
            np.zeros(len(lost)),
            "|",
            color="red",
            ms=10,
            label="head not tracked",
        )
    ax.set_title("head motion from its first tracked pose, camera frame", fontsize=10)
    ax.set_ylabel("mm")
    ax.legend(fontsize=7, ncol=4, loc="lower left")
    ax.grid(alpha=0.3)

    ax = axes[1]
    shade_phases(ax, data)
    goals = sorted(data.goals.get(rig, []), key=lambda g: g[0])
    truth = sorted(data.truth.get(rig, []), key=lambda r: r[0])
    if goals and truth:
        truth_t = np.asarray([r[0] for r in truth], dtype=np.int64)
        truth_p = np.stack([r[2][:3, 3] for r in truth])
        ref = truth_p[min(np.searchsorted(truth_t, goals[0][0]), len(truth_t) - 1)]
        goal_t = np.asarray([g[0] for g in goals], dtype=np.int64)
        goal_p = np.stack([g[2][:3, 3] for g in goals])
        mounted = truth_t >= goal_t[0]  # before the first goal the board, not the coil, is on
        for t_ns, series, style, name in [
            (truth_t[mounted], truth_p[mounted], ":", "truth"),
            (goal_t, goal_p, "-", "goal"),
        ]:
            tt, yy = gapped(_seconds(data, t_ns), (series - ref) * 1e3)
            for i, axis in enumerate("xyz"):
                ax.plot(tt, yy[:, i], style, lw=1.2, color=f"C{i}", label=f"{name} {axis}")
        ax.legend(fontsize=7, ncol=4, loc="lower left")
    ax.set_title("coil motion from the first goal, base frame", fontsize=10)
    ax.set_ylabel("mm")
    ax.set_xlabel("s since the recording started")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_errors(data: ReportData, path: Path) -> Path:
    """Coil-to-target and head-tracking error over time (mm, deg) and their histograms."""
    plt = _pyplot()
    head = head_errors(data)
    coil = coil_errors(data)
    fig = plt.figure(figsize=(12, 7.5))
    grid = fig.add_gridspec(2, 3, width_ratios=[3, 1, 1])
    rows = [
        (
            "coil to target (simulator truth), tracking phase",
            coil.stamp_ns,
            coil.error_mm,
            coil.error_deg,
            None,
            None,
        ),
        (
            "head tracking (offset at first frame; dashed: fitted)",
            head.stamp_ns,
            head.position_mm,
            head.orientation_deg,
            head.position_fit_mm,
            head.orientation_fit_deg,
        ),
    ]
    limits = [(TARGETS["coil_rms_mm"], TARGETS["coil_max_mm"]), (TARGETS["head_rms_mm"], None)]
    for r, (title, stamps, mm, deg, mm_fit, deg_fit) in enumerate(rows):
        ax = fig.add_subplot(grid[r, 0])
        shade_phases(ax, data, label=r == 0)
        t = _seconds(data, stamps)
        tt, yy = gapped(t, np.column_stack([mm, deg]) if t.size else np.zeros((0, 2)))
        ax.plot(tt, yy[:, 0] if yy.size else [], color="tab:blue", lw=1, label="mm")
        twin = ax.twinx()
        twin.plot(tt, yy[:, 1] if yy.size else [], color="tab:red", lw=1, label="deg")
        if mm_fit is not None and t.size:
            tt, yf = gapped(t, np.column_stack([mm_fit, deg_fit]))
            ax.plot(tt, yf[:, 0], "--", color="tab:blue", lw=0.8)
            twin.plot(tt, yf[:, 1], "--", color="tab:red", lw=0.8)
        rms_limit, max_limit = limits[r]
        ax.axhline(rms_limit, color="tab:blue", ls="-.", lw=0.8)
        if max_limit is not None:
            ax.axhline(max_limit, color="k", ls="-.", lw=0.8)
        ax.set_ylabel("mm", color="tab:blue")
        twin.set_ylabel("deg", color="tab:red")
        ax.set_ylim(bottom=0)
        twin.set_ylim(bottom=0)
        ax.set_title(f"{title} (n={t.size})", fontsize=9)
        for c, (values, unit, colour) in enumerate(
            [(mm, "mm", "tab:blue"), (deg, "deg", "tab:red")]
        ):
            hax = fig.add_subplot(grid[r, 1 + c])
            values = np.asarray(values, dtype=float)
            if values.size:
                hax.hist(values, bins=40, color=colour, alpha=0.8)
                rms = float(np.sqrt(np.mean(values**2)))
                hax.axvline(rms, color="k", lw=1)
                hax.set_title(f"RMS {rms:.2f}, max {values.max():.2f} {unit}", fontsize=8)
            else:
                hax.text(0.5, 0.5, "no data", ha="center", va="center", transform=hax.transAxes)
            hax.set_xlabel(unit)
    fig.axes[0].set_xlabel("s since the recording started")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_latency(data: ReportData, path: Path) -> Path:
    """Per tracked frame, the latency stacked by stage over time, and the end-to-end histogram."""
    plt = _pyplot()
    stamps, names, ms = frame_breakdown(data)
    fig, (ax, hax) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 1.2]})
    if stamps.size:
        t = _seconds(data, stamps)
        cut = np.flatnonzero(np.diff(t) > MAX_GAP_S) + 1
        for i, (a, b) in enumerate(zip(np.r_[0, cut], np.r_[cut, t.size], strict=True)):
            ax.stackplot(
                t[a:b], ms[a:b].T, colors=[f"C{k}" for k in range(len(names))],
                labels=names if i == 0 else (), lw=0,
            )  # fmt: skip
        total = ms.sum(axis=1)
        p50, p99 = np.percentile(total, [50, 99])
        medians = np.median(ms, axis=0)
        ax.set_title(
            "frame -> joint command by stage (median "
            + ", ".join(f"{n.split(' ')[0]} {m:.1f}" for n, m in zip(names, medians, strict=True))
            + " ms)",
            fontsize=9,
        )
        hax.hist(total, bins=60, color="tab:gray")
        hax.axvline(p50, color="k", lw=1, label=f"p50 {p50:.1f}")
        hax.axvline(p99, color="r", lw=1, label=f"p99 {p99:.1f}")
        hax.axvline(
            TARGET_P50_MS, color="k", ls="--", lw=0.8, label=f"target p50 {TARGET_P50_MS:g}"
        )
        hax.axvline(
            TARGET_P99_MS, color="r", ls="--", lw=0.8, label=f"target p99 {TARGET_P99_MS:g}"
        )
        hax.legend(fontsize=7)
        ax.legend(fontsize=7, loc="upper left")
    else:
        ax.text(0.5, 0.5, "no tracked frames", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("s since the recording started")
    ax.set_ylabel("ms")
    hax.set_xlabel("end-to-end ms")
    hax.set_title(f"end to end (n={stamps.size})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_plots(data: ReportData, directory: str | Path) -> list[Path]:
    """Write ``motion.png``, ``errors.png`` and ``latency.png`` into ``directory`` (and
    ``force.png`` for a contact-mode run)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    pngs = [
        plot_motion(data, directory / "motion.png"),
        plot_errors(data, directory / "errors.png"),
        plot_latency(data, directory / "latency.png"),
    ]
    from tmsbot.services.recorder.force_report import plot_force

    t0_ns = data.first_log_ns or 0
    force = plot_force(data.force, primary_rig(data), t0_ns, directory / "force.png")
    return pngs + ([force] if force is not None else [])


def write_html(report: dict[str, Any], pngs: list[Path], path: str | Path) -> Path:
    """One self-contained ``report.html``: the summary table, the targets, the plots (inline)."""
    path = Path(path)
    checks = check_targets(report)
    missed = [c.describe() for c in checks if not c.met]
    rows = "".join(
        f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td><td>{html.escape(c)}</td></tr>"
        for a, b, c in summary_rows(report)
    )
    verdict = (
        "<p class=ok>every target met</p>"
        if not missed
        else "<p class=bad>targets missed: " + html.escape("; ".join(missed)) + "</p>"
    )
    images = "".join(
        f'<h2>{html.escape(p.stem)}</h2><img alt="{html.escape(p.stem)}" '
        f'src="data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}">'
        for p in pngs
    )
    phase_text = ", ".join(
        f"{p['name']} {p['start_s']:.0f}-{p['end_s']:.0f} s" for p in report.get("phases") or []
    )
    file_info = report.get("file") or {}
    path.write_text(
        "<!doctype html><meta charset=utf-8><title>tmsbot report</title>"
        "<style>body{font-family:sans-serif;max-width:1250px;margin:auto}"
        "td{padding:2px 12px;border-bottom:1px solid #ddd}.ok{color:green}.bad{color:#b00}"
        "img{max-width:100%}</style>"
        f"<h1>tmsbot report</h1><p>{html.escape(str(file_info.get('path', '')))}: "
        f"{report.get('n_messages')} messages on {report.get('n_keys')} keys, "
        f"{report.get('duration_s')} s; phases: {html.escape(phase_text or 'none')}</p>"
        f"<table><tr><th>what</th><th>measured</th><th>target</th></tr>{rows}</table>"
        f"{verdict}{images}\n"
    )
    return path
