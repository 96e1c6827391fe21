"""The fault suite's session: one stack for every fault, a row per fault, a table at the end."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import psutil
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from fault_stack import FaultStack, Row, format_table, window_gaps  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
OUT = REPO / "out" / "faults"

ROWS: list[Row] = []
_TIMES: dict[str, float] = {}


@pytest.fixture(scope="session")
def calibration_file(tmp_path_factory) -> Path:
    """A calibration made in-process on a simulated rig (~15 s), served by the calibrator."""
    from calibration import make_calibration

    _TIMES.setdefault("start", time.monotonic())
    return make_calibration(tmp_path_factory.mktemp("calibration") / "calibration.json")


@pytest.fixture(scope="session")
def stack(calibration_file):
    """The whole stack, tracking a breathing head, for the whole suite; reaped at the end."""
    import shutil

    if OUT.exists():
        shutil.rmtree(OUT)
    OUT.mkdir(parents=True)
    started = time.monotonic()
    stack = FaultStack(OUT / "run", calibration_file)
    try:
        stack.start()
        _TIMES["stack_ready_s"] = time.monotonic() - started
        yield stack
    finally:
        stack.stop()
        (OUT / "progress.log").write_text("\n".join(stack.log_lines) + "\n")
        window_gaps(stack.recordings, ROWS)
        left = []
        for pid in stack.all_pids:
            try:
                p = psutil.Process(pid)
                if p.status() != psutil.STATUS_ZOMBIE:
                    left.append((pid, p.name()))
            except psutil.NoSuchProcess:
                pass
        _TIMES["left_processes"] = len(left)
        assert not left, f"stack processes left after stop: {left}"


@pytest.fixture
def fault_rows() -> list[Row]:
    """Every fault row recorded so far in this session."""
    return ROWS


@pytest.fixture
def record():
    """Append a row to the session table (call it with the row once measured)."""

    def add(row: Row) -> Row:
        ROWS.append(row)
        return row

    return add


def pytest_sessionstart(session) -> None:
    # Only called when this conftest is loaded at start-up (``pytest tests/faults``); in a
    # whole-suite run the calibration fixture, the suite's first, sets the start instead.
    _TIMES["start"] = time.monotonic()


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    if not ROWS:
        return
    run_s = time.monotonic() - _TIMES.get("start", time.monotonic())
    terminalreporter.section("fault injection summary")
    terminalreporter.write_line(format_table(ROWS))
    terminalreporter.write_line(
        f"suite run time {run_s:.0f} s (stack ready after {_TIMES.get('stack_ready_s', 0):.0f} s)"
        f", cpus {os.cpu_count()}, logs in {OUT / 'run' / 'logs'}"
    )
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "summary.json").write_text(
        json.dumps(
            {
                "run_s": round(run_s, 1),
                **{k: v for k, v in _TIMES.items() if k != "start"},
                "rows": [r.as_json() for r in ROWS],
            },
            indent=2,
        )  # fmt: skip
        + "\n"
    )
