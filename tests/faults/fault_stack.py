"""The fault suite's stack: every service under the supervisor, an operator, a watcher, metrics.

One :class:`FaultStack` runs for the whole suite: the supervisor in a thread, the demo operator on
an asyncio loop in another thread, and a :class:`Watch` (its own zenoh session) that keeps what
the faults are judged by: ground truth, joint state, safety events, goals, head poses, heartbeats.
Every time is wall-clock ns (``time.time_ns``), the clock every stamp on the bus uses.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from tmsbot.schemas import (
    CoilGoal,
    HeadPose,
    Health,
    JointCommand,
    JointState,
    SafetyEvent,
    SimTruth,
    Target,
)
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.bus_config import zenoh_config
from tmsbot.services.robot_driver.config import RobotDriverSettings

#: Processes of the stack whose heartbeat names them (supervisor name -> key prefix).
SERVICES = {
    "sim": "sim",
    "camera": "camera",
    "head-tracker": "head_tracker",
    "calibrator": "calibrator",
    "ik-solver": "ik_solver",
    "motion-compensator": "motion_compensator",
    "robot-driver": "robot_driver",
    "recorder": "recorder",
}
#: The arm stands still when every joint is slower than this (rad/s) for STILL_FOR_S.
STILL_RAD_S = 1e-3
STILL_FOR_S = 0.25
#: Tracking is back when the coil is this close to the target (mm).
RECOVERED_MM = 2.0


def now_ns() -> int:
    return time.time_ns()


@dataclass
class Row:
    """One fault's figures, as printed in the summary table."""

    fault: str
    survived: bool = False
    lost_dropped: int | None = None
    lost_gaps: int | None = None
    coil_jump_mm: float | None = None
    hold_s: float | None = None
    recover_s: float | None = None
    kinds: list[str] = field(default_factory=list)
    note: str = ""
    #: [t0, t1] wall-clock ns of the fault window (gaps are counted in it at the end)
    window_ns: tuple[int, int] = (0, 0)
    dropped_before: int | None = None
    #: Where the seq gaps were, one per stream with a gap: {"key", "publisher", "missing"
    #: (count), "seqs" (the missing ones, as text)}.
    gap_streams: list[dict] = field(default_factory=list)

    def as_json(self) -> dict:
        return asdict(self)


class Watch:
    """A zenoh session that records what the suite judges faults by (decoded on zenoh's thread)."""

    def __init__(self, settings: BusSettings, rig: str) -> None:
        self.prefix = f"tmsbot/{rig}"
        self.lock = threading.Lock()
        self.truth: list[tuple[int, int, np.ndarray, float | None, float | None]] = []
        self.joints: list[tuple[int, float]] = []
        #: The same joint states by their own stamp (the simulator's clock): (stamp, max |qd|,
        #: q (6,) rad), for :func:`arm_speeds`.
        self.joint_stamps: list[tuple[int, float, np.ndarray]] = []
        self.safety: list[tuple[int, SafetyEvent]] = []
        self.goals: list[tuple[int, CoilGoal]] = []
        self.poses: list[tuple[int, HeadPose]] = []
        self.targets: list[tuple[int, int]] = []  # (receive time, Target stamp)
        self.health: dict[str, tuple[int, Health]] = {}
        self.raw: dict[str, bytes] = {}
        self.session = zenoh.open(zenoh_config(settings))
        self._subs = []
        sub = self.session.declare_subscriber
        self._subs.append(sub(f"{self.prefix}/sim/truth/state", self._on_truth))
        self._subs.append(sub(f"{self.prefix}/sim/joint_state", self._on_joints))
        self._subs.append(sub(f"{self.prefix}/*/safety", self._on_safety))
        self._subs.append(sub(f"{self.prefix}/motion_compensator/goal", self._on_goal))
        self._subs.append(sub(f"{self.prefix}/head_tracker/pose", self._on_pose))
        self._subs.append(sub(f"{self.prefix}/*/health", self._on_health))
        self._subs.append(sub(f"{self.prefix}/motion_compensator/target", self._on_target))
        for name in ("camera/depth", "camera/intrinsics", "calibrator/result", "sim/depth",
                     "robot_driver/coil_pose", "robot_driver/joint_state", "robot_driver/servo",
                     "ik_solver/joint_command", "sim/ir", "sim/joint_state"):  # fmt: skip
            self._subs.append(sub(f"{self.prefix}/{name}", self._keep_raw(name)))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()

    # ---- callbacks (zenoh threads): decode, keep, never raise ----
    @staticmethod
    def _decode(model, sample):
        try:
            return model.from_json(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - the suite injects bad payloads on purpose
            return None

    def _on_truth(self, sample) -> None:
        m = self._decode(SimTruth, sample)
        if m is not None:
            T = m.T_base_coil.to_matrix()
            with self.lock:
                self.truth.append((now_ns(), m.header.stamp_ns, T, m.coil_error_mm,
                                   m.coil_clearance_mm))  # fmt: skip

    def _on_joints(self, sample) -> None:
        m = self._decode(JointState, sample)
        if m is not None and m.header.frame_id == "joints":
            qd = float(np.abs(m.velocity_rad_s).max())
            with self.lock:
                self.joints.append((now_ns(), qd))
                self.joint_stamps.append((m.header.stamp_ns, qd, np.array(m.position_rad)))

    def _on_safety(self, sample) -> None:
        m = self._decode(SafetyEvent, sample)
        if m is not None:
            with self.lock:
                self.safety.append((now_ns(), m))

    def _on_goal(self, sample) -> None:
        m = self._decode(CoilGoal, sample)
        if m is not None:
            with self.lock:
                self.goals.append((now_ns(), m))

    def _on_pose(self, sample) -> None:
        m = self._decode(HeadPose, sample)
        if m is not None:
            with self.lock:
                self.poses.append((now_ns(), m))
                self.raw["head_tracker/pose"] = sample.payload.to_bytes()

    def _on_target(self, sample) -> None:
        m = self._decode(Target, sample)
        if m is not None:
            with self.lock:
                self.targets.append((now_ns(), m.header.stamp_ns))

    def _on_health(self, sample) -> None:
        m = self._decode(Health, sample)
        if m is not None:
            name = str(sample.key_expr).split("/")[2]
            with self.lock:
                self.health[name] = (now_ns(), m)

    def _keep_raw(self, name: str):
        def keep(sample) -> None:
            self.raw[name] = sample.payload.to_bytes()

        return keep

    # ---- queries ----
    def since(self, series: str, t0_ns: int, t1_ns: int | None = None, key: int = 0) -> list:
        """Items of ``series`` whose field ``key`` (0: the receive time) is in [t0, t1]."""
        with self.lock:
            items = list(getattr(self, series))
        return [x for x in items if x[key] >= t0_ns and (t1_ns is None or x[key] <= t1_ns)]

    def stamped(self, series: str, t0_ns: int, t1_ns: int | None = None) -> list:
        """Items of ``series`` (``truth`` or ``joint_stamps``) *stamped* in [t0, t1], in stamp
        order. Receive times are the suite's own clock: while a restarted service starts up,
        the suite's process receives simulator frames over a second late, so a window in
        receive time holds frames measured before it, and two streams cannot be compared in
        it. The stamps are the simulator's clock, when each state was measured."""
        key = 1 if series == "truth" else 0
        return sorted(self.since(series, t0_ns, t1_ns, key), key=lambda x: x[key])

    def beat(self, service: str) -> tuple[int, Health] | None:
        with self.lock:
            return self.health.get(service)

    def coil_error_mm(self) -> float | None:
        with self.lock:
            return self.truth[-1][3] if self.truth else None


FRAME_NS = 1e9 / 30
#: The fastest the coil may be driven (m/s): the robot-driver's limit on its set-points. The
#: compensator's goals keep to 60 mm/s, but its retract goal (30 mm back along the coil axis
#: in one goal) does not, nor does the catch-up after an ik-solver or driver restart: those
#: run at this limit.
MAX_COIL_SPEED_M_S = RobotDriverSettings.model_fields["max_coil_speed_m_s"].default
#: How much the simulated arm's lag behind its set-points varies from one truth frame to the
#: next (s): each frame found the arm at the set-point stamped 0.3 to 20.8 ms before it (963
#: frames while the set-points moved faster than 40 mm/s, 14 compensator and head-tracker
#: restarts on one fault stack at 9bfe43e, a busy 2-core machine): the arm steps in 8 ms
#: control periods, a set-point takes effect one period after it arrives, and set-points
#: reach the suite's watch 1-15 ms after their stamp. So one frame of truth can hold up to
#: 1/30 s + 20.5 ms of the set-points' motion.
ARM_LAG_SPREAD_S = 0.021
#: Largest coil motion in one frame period a fault may cause, recovery (re-teach, approach)
#: included: the driver's limit over a frame period and the lag spread, 80 mm/s x 54 ms =
#: 4.3 mm. Measured in those restarts: 3.74 mm at most; every frame above 2.7 mm followed the
#: compensator's retract goal, sent in 3 of 6 head-tracker restarts (the held coil >2 mm
#: closer to the new reference's head than the target allows), the 3 others 1.93 mm at
#: most. The 4.3 mm that once raised this bound to 5 (a head-tracker restart, not kept) is
#: what such a retract gives with the whole spread; before 9bfe43e the driver also stepped a
#: whole period at each late cycle (up to 109 mm/s between two set-points, measured).
MAX_JUMP_MM = 1e3 * MAX_COIL_SPEED_M_S * (FRAME_NS * 1e-9 + ARM_LAG_SPREAD_S)


def coil_jump_mm(truth: list) -> float:
    """Largest change of the true coil position in one camera frame (mm).

    Between consecutive truth frames, scaled to one frame period when frames were skipped in
    between (a busy simulator drops frames; two frames' motion is not a jump).
    """
    if len(truth) < 2:
        return 0.0
    p = np.array([t[2][:3, 3] for t in truth])
    stamps = np.array([t[1] for t in truth], dtype=np.float64)
    frames = np.maximum(np.diff(stamps) / FRAME_NS, 1.0)
    return float(1e3 * (np.linalg.norm(np.diff(p, axis=0), axis=1) / frames).max())


def coil_travel_mm(truth: list) -> float:
    """Largest distance of the true coil position from its first position in ``truth`` (mm)."""
    if len(truth) < 2:
        return 0.0
    p = np.array([t[2][:3, 3] for t in truth])
    return float(1e3 * np.linalg.norm(p - p[0], axis=1).max())


def arm_speeds(joint_stamps: list) -> list[tuple[int, float]]:
    """(stamp, speed rad/s) per joint state of ``Watch.joint_stamps`` (in stamp order): the
    larger of the reported max |qd| and the speed its positions show since the state before.

    The reported velocity alone is not enough: a simulated arm that reaches each set-point
    within a control period reports 0 there (as the simulator's arm did before it took the
    set-points' velocity: every joint state said 0.0 rad/s while the coil moved), and
    "still" then means "hopping from set-point to set-point"."""
    out = []
    for (t_a, _, q_a), (t_b, qd_b, q_b) in zip(joint_stamps, joint_stamps[1:], strict=False):
        if t_b > t_a:
            out.append((t_b, max(qd_b, float(np.abs(q_b - q_a).max()) / ((t_b - t_a) * 1e-9))))
    return out


def first_still_ns(joints: list) -> int | None:
    """Time at which the arm has stood still for STILL_FOR_S (None if it never did), from
    (time, speed rad/s) pairs: receive times (``Watch.joints``) or stamps (:func:`arm_speeds`)."""
    start = None
    for t, qd in joints:
        if qd < STILL_RAD_S:
            start = t if start is None else start
            if t - start >= STILL_FOR_S * 1e9:
                return start
        else:
            start = None
    return None


#: Stacks started and not yet stopped in this test session.
RUNNING: list[FaultStack] = []


def stop_running_stacks() -> None:
    """Stop every stack still running (a suite's shared one), so a test that needs a stack of
    its own does not share two cores with a second whole stack."""
    for stack in list(RUNNING):
        stack.stop()


class FaultStack:
    """The stack under the supervisor, an operator on its own loop thread, and a Watch."""

    def __init__(self, out: Path, calibration_file: Path, rig: str = "faults") -> None:
        from tmsbot.services.demo.run import DemoOptions, demo_stack
        from tmsbot.services.supervisor.supervise import Supervisor

        from support import free_port

        self.out = out
        self.rig = rig
        self.port = free_port()
        self.recordings = out / "recordings"
        options = DemoOptions(
            out=out,
            calibration_file=calibration_file,
            rig=rig,
            extra_sets={
                # Let the simulated head turn as fast as test_06 asks: a head moving faster
                # than allowed, through the camera and the tracker (see test_06_motion.py).
                "sim": ["max_head_speed_m_s=0.3", "max_head_speed_deg_s=200"],
                # The compensator keeps its defaults (0.10 m/s, 90 deg/s): test_06 turns the
                # head faster than that with "sudden_turns turn_s=0.25".
            },
        )
        (out / "logs").mkdir(parents=True, exist_ok=True)
        import shutil

        shutil.copy(calibration_file, out / "calibration.json")
        self.stack = demo_stack(options, self.port)
        for spec in self.stack.process:
            if spec.name == "ik-solver":
                spec.watchdog_s = 20.0  # its session may not rejoin after the lease test
            if spec.name == "recorder":
                # The production layout (deploy/stack.toml): one timestamped file per recorder
                # start, so a restarted recorder never reopens the file a killed one left.
                spec.command = [c for c in spec.command if not c.startswith("path=")]
                while spec.command[-1] == "--set":
                    spec.command.pop()
                spec.command = [
                    c if not c.startswith("directory=") else f"directory={self.recordings}"
                    for c in spec.command
                ]
        self._sup_log = (out / "logs" / "supervisor.log").open("w")
        self.supervisor = Supervisor(self.stack, log_dir=out / "logs", out=self._sup_log, tty=False)
        self._sup_thread = threading.Thread(target=self.supervisor.run, daemon=True)
        self.settings = BusSettings(
            rig=rig, connect=[f"tcp/127.0.0.1:{self.port}"], listen=["tcp/127.0.0.1:0"]
        )
        self.loop = asyncio.new_event_loop()
        self._loop_thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.bus: Bus | None = None
        self.operator = None
        self.watch: Watch | None = None
        self.pubs: dict = {}
        self.all_pids: set[int] = set()
        self.log_lines: list[str] = []

    # ---- life cycle ----
    def progress(self, text: str) -> None:
        self.log_lines.append(f"{time.strftime('%H:%M:%S')} {text}")

    def start(self) -> None:
        from tmsbot.services.demo.operator import DemoOperator

        RUNNING.append(self)
        self._sup_thread.start()
        self._loop_thread.start()

        async def open_bus():
            self.bus = Bus(self.settings, "faults").open()
            self.operator = DemoOperator(self.bus, self.progress)

        self.call(open_bus(), 30)
        self.watch = Watch(self.settings, self.rig)
        self.call(self.operator.wait_for_services(list(SERVICES), timeout_s=90), 100)
        self.call(self.operator.mount_coil(), 10)
        self.call(self.operator.wait_for_tracking(timeout_s=30), 35)
        time.sleep(1.0)
        self.engage(teach=True)
        self.request("head_motion", "breathing")
        time.sleep(1.0)

    def stop(self) -> None:
        """Stop the stack (idempotent)."""
        if self not in RUNNING:
            return
        RUNNING.remove(self)
        with contextlib.suppress(Exception):
            self.remember_pids()
        self.supervisor.request_stop()
        self._sup_thread.join(timeout=40)
        if self.watch is not None:
            self.watch.close()
        if self.bus is not None:
            self.loop.call_soon_threadsafe(self.bus.close)
            time.sleep(0.3)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._loop_thread.join(timeout=5)
        self._sup_log.close()

    def remember_pids(self) -> None:
        for m in self.supervisor.table.values():
            self.all_pids.update(m.pids)

    def call(self, coro, timeout_s: float):
        """Run ``coro`` on the fault stack's loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    # ---- operator ----
    def request(self, action: str, detail: str = "", **fields) -> None:
        self.loop.call_soon_threadsafe(lambda: self.operator.request(action, detail, **fields))

    def publisher(self, name: str):
        if name not in self.pubs:

            async def make():
                return self.bus.publisher(name)

            self.pubs[name] = self.call(make(), 5)
        return self.pubs[name]

    def engage(self, teach: bool) -> None:
        """Teach the target (if asked) and approach it; returns once goals are ``track``."""
        if teach:
            self.call(self.operator.wait_for_tracking(timeout_s=20), 25)
            for _ in range(8):  # a freshly started tracker may not be steady yet: teach again
                time.sleep(0.5)
                t = now_ns() - int(0.5e9)
                self.call(self.operator.teach_target(), 10)
                time.sleep(0.5)
                if any(stamp > t for _, stamp in self.watch.since("targets", t)):
                    break
            else:
                raise AssertionError("the compensator refused every teach (see its log)")
        self.call(self.operator.approach(timeout_s=40), 45)

    # ---- stack ----
    def pid(self, process: str) -> int | None:
        return self.supervisor.table[process].pid

    def wait_restarted(self, process: str, old_pid: int, timeout_s: float = 30) -> int:
        """Wait for a new pid of ``process`` and, for a service, a heartbeat from it."""
        deadline = time.monotonic() + timeout_s
        service = SERVICES.get(process)
        while time.monotonic() < deadline:
            pid = self.pid(process)
            if pid is not None and pid != old_pid:
                if service is None:
                    return pid
                beat = self.watch.beat(service)
                if beat is not None and beat[1].pid == pid:
                    return pid
            time.sleep(0.05)
        raise AssertionError(f"{process} not restarted within {timeout_s} s (was pid {old_pid})")

    def all_alive(self, after_ns: int, timeout_s: float = 15.0) -> tuple[bool, str]:
        """Every process up, every service heartbeating from its current pid after ``after_ns``."""
        deadline = time.monotonic() + timeout_s
        why = ""
        while time.monotonic() < deadline:
            bad = []
            for name, m in self.supervisor.table.items():
                if m.state != "up" or m.pid is None:
                    bad.append(f"{name}:{m.state}")
                    continue
                service = SERVICES.get(name)
                if service is not None:
                    beat = self.watch.beat(service)
                    if beat is None or beat[0] < after_ns or beat[1].pid != m.pid:
                        bad.append(f"{name}:no fresh heartbeat")
            if not bad:
                return True, ""
            why = ", ".join(bad)
            time.sleep(0.2)
        return False, why

    def recorder_dropped(self) -> int | None:
        beat = self.watch.beat("recorder")
        return None if beat is None else int(beat[1].detail.get("dropped", "0"))

    def invalid_counts(self) -> dict[str, dict[str, int]]:
        with self.watch.lock:
            return {s: dict(h.invalid) for s, (_, h) in self.watch.health.items()}

    def ik_follows(self, after_ns: int) -> bool:
        """True if the newest joint command is an ``ok`` answer to a compensator goal stamped
        after ``after_ns``: the loop runs through the ik-solver again (a coil that stands still
        near its target would pass the error test alone)."""
        with self.watch.lock:
            raw = self.watch.raw.get("ik_solver/joint_command")
        if raw is None:
            return False
        try:
            command = JointCommand.from_json(raw)
        except ValueError:
            return False
        return (
            command.status == "ok"
            and command.goal_source == "motion_compensator"
            and command.header.stamp_ns > after_ns
        )

    def tracking(self, after_ns: int) -> int | None:
        """Time (ns) tracking was back after ``after_ns``: a track goal, the ik-solver answering
        the compensator again, then coil error < 2 mm."""
        goals = [t for t, g in self.watch.since("goals", after_ns) if g.mode == "track"]
        if not goals or not self.ik_follows(after_ns):
            return None
        for t, _, _, err, _ in self.watch.since("truth", goals[0]):
            if err is not None and err < RECOVERED_MM:
                return max(t, goals[0])
        return None

    def wait_tracking(self, after_ns: int, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t = self.tracking(after_ns)
            if t is not None:
                return t
            time.sleep(0.1)
        return None

    def ensure_tracking(self) -> None:
        """Precondition of every fault: the loop tracks (re-engage if a previous fault left it)."""
        t = now_ns() - int(0.5e9)
        if self.wait_tracking(t, 3.0) is None:
            self.progress("not tracking before the fault: re-engaging")
            self.engage(teach=True)
            if self.wait_tracking(now_ns() - int(0.5e9), 10.0) is None:
                raise AssertionError("cannot get the loop tracking before the fault")

    def kill_group(self, pid: int, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)

    # ---- measuring one fault ----
    def begin(self, fault: str) -> tuple[Row, int]:
        self.ensure_tracking()
        row = Row(fault=fault, dropped_before=self.recorder_dropped())
        return row, now_ns()

    def finish(
        self,
        row: Row,
        t0_ns: int,
        t_fault_end_ns: int,
        recover_timeout_s: float = 30.0,
        reengage: str | None = None,
    ) -> Row:
        """Wait for recovery after the fault ended; fill the row (hold, jump, survived...).

        ``reengage``: None (the loop must resume by itself), "approach" or "teach" (what an
        operator must do after this fault: by design, a new head frame needs a new teach).
        """
        if reengage is not None:
            with contextlib.suppress(Exception):
                self.engage(teach=reengage == "teach")
        t_back = self.wait_tracking(t_fault_end_ns, recover_timeout_s)
        t1 = t_back if t_back is not None else now_ns()
        alive, why = self.all_alive(after_ns=t_fault_end_ns)
        truth = self.watch.since("truth", t0_ns, t1)
        row.coil_jump_mm = round(coil_jump_mm(truth), 3)
        events = [e for t, e in self.watch.since("safety", t0_ns, t1)]
        row.kinds = sorted({e.kind for e in events if e.action != "resume"})
        holds = [t for t, e in self.watch.since("safety", t0_ns, t1) if e.action != "resume"]
        still = first_still_ns(self.watch.since("joints", t0_ns, t1))
        first = min([x for x in (holds[:1] + [still]) if x is not None], default=None)
        row.hold_s = None if first is None else round((first - t0_ns) / 1e9, 3)
        row.recover_s = None if t_back is None else round((t_back - t0_ns) / 1e9, 3)
        row.survived = alive and t_back is not None
        row.window_ns = (t0_ns, t1)
        dropped = self.recorder_dropped()
        if dropped is not None and row.dropped_before is not None:
            row.lost_dropped = max(dropped - row.dropped_before, 0) if dropped >= 0 else None
        if not alive:
            row.note += f" not alive: {why}"
        if t_back is None:
            row.note += f" no recovery within {recover_timeout_s:.0f} s"
        contacts = [e for t, e in self.watch.since("safety", t0_ns, t1) if e.kind == "contact"]
        if contacts:
            row.note += f" CONTACT x{len(contacts)}"
        row.note = row.note.strip()
        return row

    def contacts(self, t0_ns: int, t1_ns: int | None = None) -> list:
        return [
            e for t, e in self.watch.since("safety", t0_ns, t1_ns)
            if e.kind == "contact" and e.action == "stop"
        ]  # fmt: skip

    def min_clearance_mm(self, t0_ns: int, t1_ns: int | None = None) -> float | None:
        values = [c for *_, c in self.watch.since("truth", t0_ns, t1_ns) if c is not None]
        return min(values) if values else None


def window_gaps(recordings: Path, rows: list[Row]) -> None:
    """Fill ``lost_gaps`` of each row: forward seq jumps per (key, publisher) in its window.

    The recording names each message's publisher (zenoh's source id). Messages without one
    (``anonymous``: the suite's injected copies and forgeries, sent raw as a plain zenoh
    client would) belong to no publisher's stream and are not judged here: their seqs are
    whatever the fault put in them."""
    from tmsbot.services.recorder.reader import RecordingReader

    per_key: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for path in sorted(recordings.glob("*.mcap")):
        try:
            for m in RecordingReader(path).messages():
                if "/health" in m.key:  # heartbeats are counted by the supervisor, not here
                    continue
                if m.publisher == "anonymous":
                    continue
                try:
                    seq = json.loads(m.payload)["header"]["seq"]
                except Exception:  # noqa: BLE001 - injected bad payloads are recorded too
                    continue
                per_key.setdefault((m.key, m.publisher), []).append((m.log_time_ns, int(seq)))
        except Exception as error:  # noqa: BLE001 - a file the suite could not read is a finding
            for row in rows:
                row.note += f" recording {path.name} unreadable: {error!r}"
    for series in per_key.values():
        series.sort()
    for row in rows:
        t0, t1 = row.window_ns
        if not t1:
            continue
        gaps = 0
        row.gap_streams = []
        for (key, publisher), series in per_key.items():
            seqs = [s for t, s in series if t0 <= t <= t1]
            missing = [(a + 1, b - 1) for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1]
            if missing:
                n = sum(hi - lo + 1 for lo, hi in missing)
                gaps += n
                where = ", ".join(f"{lo}" if lo == hi else f"{lo}-{hi}" for lo, hi in missing)
                row.gap_streams.append(
                    {"key": key, "publisher": publisher[:8], "missing": n, "seqs": where}
                )
        row.lost_gaps = gaps


def format_table(rows: list[Row]) -> str:
    head = ("fault", "survived", "dropped", "seq gaps", "jump mm", "hold s", "recover s",
            "events", "note")  # fmt: skip
    lines = []
    cells = []
    for r in rows:

        def f(x, fmt="{:.2f}"):
            return "-" if x is None else fmt.format(x)

        cells.append((r.fault, "yes" if r.survived else "NO", f(r.lost_dropped, "{}"),
                      f(r.lost_gaps, "{}"), f(r.coil_jump_mm), f(r.hold_s), f(r.recover_s),
                      ",".join(r.kinds) or "-", r.note[:60]))  # fmt: skip
    widths = [max(len(str(c[i])) for c in [head, *cells]) for i in range(len(head))]
    for c in [head, *cells]:
        lines.append("  ".join(str(x).ljust(w) for x, w in zip(c, widths, strict=True)))
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def pause(pid: int, seconds: float) -> None:
    """SIGSTOP ``pid`` for ``seconds``, then SIGCONT (always)."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
