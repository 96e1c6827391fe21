"""PNG figures of a report: latency histograms, errors over time, head and coil trajectories.

matplotlib (Agg backend) is imported here and nowhere else.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmsbot.services.recorder.report import (
    END_TO_END_STAGE,
    TARGET_P50_MS,
    TARGET_P99_MS,
    ReportData,
    coil_errors,
    head_errors,
    primary_rig,
    stage_latencies,
)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _t0(data: ReportData) -> int:
    return data.first_log_ns or 0


def plot_latency(data: ReportData, path: Path) -> Path:
    """One histogram per hop and one for the end-to-end latency (ms)."""
    plt = _pyplot()
    lat = stage_latencies(data)
    panels = list(lat["stage"].items()) + [
        (f"end to end: frame -> {END_TO_END_STAGE}", lat["since_frame"][END_TO_END_STAGE])
    ]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels)), squeeze=False)
    for ax, (title, values) in zip(axes[:, 0], panels, strict=True):
        if values.size:
            ax.hist(values, bins=min(100, max(10, values.size // 10)), color="tab:blue")
            ax.axvline(np.percentile(values, 50), color="k", lw=1, label="p50")
            ax.axvline(np.percentile(values, 99), color="r", lw=1, label="p99")
            ax.legend(loc="upper right", fontsize=7)
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(f"{title} (n={values.size})", fontsize=9)
        ax.set_xlabel("ms")
    axes[-1, 0].axvline(TARGET_P50_MS, color="g", ls="--", lw=1)
    axes[-1, 0].axvline(TARGET_P99_MS, color="orange", ls="--", lw=1)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_errors(data: ReportData, path: Path) -> Path:
    """Head-tracking error and coil-to-target error over time (mm and deg)."""
    plt = _pyplot()
    t0 = _t0(data)
    head = head_errors(data)
    coil = coil_errors(data)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, (title, t, mm, deg) in zip(
        axes,
        [
            ("head tracking error", head.stamp_ns, head.position_mm, head.orientation_deg),
            ("coil to target error (tracking)", coil.stamp_ns, coil.error_mm, coil.error_deg),
        ],
        strict=True,
    ):
        ts = (np.asarray(t, dtype=float) - t0) / 1e9
        ax.plot(ts, mm, color="tab:blue", lw=1)
        ax.set_ylabel("mm", color="tab:blue")
        twin = ax.twinx()
        twin.plot(ts, deg, color="tab:red", lw=1)
        twin.set_ylabel("deg", color="tab:red")
        ax.set_title(f"{title} (n={len(ts)})", fontsize=9)
    axes[-1].set_xlabel("s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_trajectories(data: ReportData, path: Path) -> Path:
    """Head position (tracker vs truth, camera frame) and coil position (goal vs truth, base)."""
    plt = _pyplot()
    rig = primary_rig(data)
    t0 = _t0(data)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    series = [
        (
            axes[0],
            "head position in camera frame",
            [(s, T) for s, st, T, _ in data.tracker.get(rig, []) if st == "TRACKING"],
            [(row[0], row[1]) for row in data.truth.get(rig, [])],
            "tracker",
        ),
        (
            axes[1],
            "coil position in base frame",
            [(s, T) for s, _, T in data.goals.get(rig, [])],
            [(row[0], row[2]) for row in data.truth.get(rig, [])],
            "goal",
        ),
    ]
    for ax, title, estimate, truth, label in series:
        for rows, style, name in [(estimate, "-", label), (truth, ":", "truth")]:
            if not rows:
                continue
            rows = sorted(rows, key=lambda r: r[0])
            ts = (np.asarray([r[0] for r in rows], dtype=float) - t0) / 1e9
            xyz = np.stack([r[1][:3, 3] for r in rows]) * 1e3
            for i, axis in enumerate("xyz"):
                ax.plot(ts, xyz[:, i], style, lw=1, color=f"C{i}", label=f"{name} {axis}")
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("mm")
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    axes[-1].set_xlabel("s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_plots(data: ReportData, directory: str | Path) -> list[Path]:
    """Write ``latency.png``, ``errors.png`` and ``trajectories.png`` into ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return [
        plot_latency(data, directory / "latency.png"),
        plot_errors(data, directory / "errors.png"),
        plot_trajectories(data, directory / "trajectories.png"),
    ]
