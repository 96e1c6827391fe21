"""``tmsbot run phantom``: the phantom robot's joints over RTDE onto ``phantom/joint_state``.

The phantom rig (sim/phantom.py) serves its emulated controller in this process and steps in
real time; the logger is a real ``tmsbot`` process with the real ur_rtde library; a zenoh
session on loopback collects what it publishes.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from tmsbot.schemas import JointState
from tmsbot.services.bus_config import zenoh_config
from tmsbot.services.ports import free_loopback_host

from support import Processes, connect_bus, free_port, wait_until

pytest.importorskip("rtde_receive")

ISOLATED = {"TMSBOT_BUS_CONNECT": "[]", "TMSBOT_BUS_MULTICAST_SCOUTING": "false"}


@pytest.mark.slow
def test_the_logger_publishes_each_state_at_the_time_it_was_measured(processes: Processes):
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.phantom import PhantomRig, serve_phantom

    rig = PhantomRig("ur5")
    host = free_loopback_host()
    servers = serve_phantom(rig, host)
    rig.play(make_profile("sudden_turns", hold_s=0.2))
    # (q, host time of its rig time) of every period: the rig keeps real time from mono0 (it
    # catches up in a burst when this process was held up, as the simulator does).
    history: list[tuple[bytes, int]] = []
    stop = threading.Event()
    wall0_ns, mono0 = time.time_ns(), time.monotonic()

    def step() -> None:
        while not stop.is_set():
            target = time.monotonic() - mono0
            while rig.t_s + rig.dt <= target:
                rig.advance(rig.t_s + rig.dt)
                history.append((rig.robot.q().tobytes(), wall0_ns + round(rig.t_s * 1e9)))
            time.sleep(0.002)

    stepper = threading.Thread(target=step, daemon=True)
    stepper.start()
    port = free_port()
    received: list[bytes] = []
    try:
        processes.tmsbot(
            "run", "phantom", "--set", f"host={host}", "-l", f"tcp/127.0.0.1:{port}", env=ISOLATED
        )
        with zenoh.open(zenoh_config(connect_bus(port))) as session:
            session.declare_subscriber(
                "tmsbot/bench/phantom/joint_state",
                lambda sample: received.append(bytes(sample.payload.to_bytes())),
            )
            assert wait_until(lambda: len(received) >= 400, timeout_s=40), len(received)
    finally:
        stop.set()
        stepper.join(timeout=2)
        servers.close()
        rig.close()
    states = [JointState.model_validate_json(p) for p in received]
    assert {s.model for s in states} == {"ur5"}
    stamps = np.array([s.header.stamp_ns for s in states])
    assert np.all(np.diff(stamps) > 0)
    # Each state is stamped with the host time the arm had it (its rig time), not the time
    # it was received: compare on the states the arm had once
    # (moving; a hold repeats its joints).
    seen: dict[bytes, list[int]] = {}
    for q, wall_ns in history:
        seen.setdefault(q, []).append(wall_ns)
    late_ms = []
    for s, stamp in zip(states, stamps, strict=True):
        walls = seen.get(np.asarray(s.position_rad).tobytes())
        assert walls is not None, "a published state the arm never had"
        if len(walls) == 1:
            late_ms.append((stamp - walls[0]) / 1e6)
    late_ms = np.asarray(late_ms)
    spread = np.percentile(late_ms, [5, 50, 95]).round(2).tolist()
    print(
        json.dumps({"states": len(states), "compared": late_ms.size, "late_ms_p5_p50_p95": spread})
    )
    assert late_ms.size > 100
    # Within a few ms: the emulator's RTDE stream sends on a 2 ms schedule of its own, not
    # right after each cycle as a controller does, so the least delay is that phase.
    assert np.percentile(late_ms, 5) > -1.0 and np.percentile(late_ms, 95) < 6.0
