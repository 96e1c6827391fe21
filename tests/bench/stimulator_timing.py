"""Train timing of the stimulator process with the simulated stimulator: an iTBS-shaped
protocol (3 pulses at 50 Hz every 200 ms, 2 s on; trains 3 s apart to keep the run short),
fed poses on target by a fake rig on a loopback bus. Prints one JSON object: the pulses
section of the report (lateness = stamp - due, interval error = stamp interval - planned).

    python tests/bench/stimulator_timing.py [--trains 3] [--spin-ms 2] [--rt 50]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tmsbot.schemas import CalibrationResult, Header, HeadPose, Pose, Target
from tmsbot.schemas.geometry import Transform
from tmsbot.schemas.stimulation import Pulse, StimulationRequest, StimulatorState
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.ports import free_port
from tmsbot.services.recorder.pulse_report import pulse_summary

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from support import fixed_calibration  # noqa: E402 - tests/support.py, found from here

T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
T_HEAD_TARGET = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.0], [0, 0, -1, 0.125], [0, 0, 0, 1.0]])


def calibration(header: Header) -> CalibrationResult:
    return fixed_calibration(T_BASE_CAM, header)


async def feed(bus: Bus) -> None:
    head, coil = bus.publisher("head_tracker/pose"), bus.publisher("robot_driver/coil_pose")
    target, calib = bus.publisher("motion_compensator/target"), bus.publisher("calibrator/result")
    T = Pose.from_matrix(T_BASE_CAM @ T_CAM_HEAD @ T_HEAD_TARGET)
    tick = 0
    while True:
        t = time.time_ns()
        if tick % 125 == 0:
            calib.put(calibration(calib.header(t, "base")))
            target.put(
                Target(header=target.header(t, "head"), T_head_coil=Pose.from_matrix(T_HEAD_TARGET))
            )
        if tick % 4 == 0:
            head.put(
                HeadPose(
                    header=head.header(t, "cam"),
                    state="TRACKING",
                    T_cam_head=Pose.from_matrix(T_CAM_HEAD),
                )
            )
        coil.put(
            Transform(
                header=coil.header(t, "base"), parent_frame="base", child_frame="coil", pose=T
            )
        )
        tick += 1
        await asyncio.sleep(0.008)


async def main(args) -> dict:
    port = free_port()
    settings = BusSettings(connect=[], listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    folder = tempfile.TemporaryDirectory()
    protocol = Path(folder.name) / "itbs_short.toml"
    protocol.write_text(
        f'name = "itbs_short"\nintensity_pct_mso = 50\npulses_per_burst = 3\n'
        f"pulse_rate_hz = 50\nbursts_per_train = 10\nburst_rate_hz = 5\n"
        f"n_trains = {args.trains}\ntrain_interval_s = 3\n"
    )
    cmd = [
        sys.executable,
        "-m",
        "tmsbot.services.cli",
        "stimulator",
        "run",
        "-e",
        f"tcp/127.0.0.1:{port}",
        "-l",
        "tcp/127.0.0.1:0",
        "--set",
        f"protocol={protocol}",
        "--set",
        f"spin_ms={args.spin_ms}",
        "--log-level",
        "WARNING",
    ]
    proc = subprocess.Popen(cmd, start_new_session=True, env=dict(os.environ))
    if args.rt:  # as the stack runs its loop services (deploy/stack.toml: fifo 50-60)
        os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(args.rt))
    try:
        async with Bus(settings, "bench") as bus:
            pulses = bus.subscribe("stimulator/pulse", Pulse, latest=False, maxsize=4096)
            states = bus.subscribe("stimulator/state", StimulatorState)
            health = bus.subscribe("stimulator/health")
            request = bus.publisher("operator/stimulation")
            feeder = asyncio.create_task(feed(bus))
            await health.get(timeout=30)
            await health.get(timeout=5)
            await asyncio.sleep(1.0)
            request.put(
                StimulationRequest(header=request.header(time.time_ns(), "none"), action="start")
            )
            got = []
            async with asyncio.timeout(30 + 3 * args.trains):
                while len(got) < 30 * args.trains:
                    got.append(await pulses.get())
            state = await states.get(timeout=5)
            feeder.cancel()
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=10)
        folder.cleanup()
    summary = pulse_summary(got, [state])
    keep = (
        "count",
        "on_target_fraction",
        "lateness_ms",
        "interval_error_ms",
        "coil_pose_gap_ms",
        "record_latency_ms",
    )
    load = os.getloadavg()[0]
    return {
        "spin_ms": args.spin_ms,
        "rt": args.rt,
        "load1": load,
        "trains": args.trains,
        **{k: summary[k] for k in keep},
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--trains", type=int, default=3)
    parser.add_argument("--spin-ms", type=float, default=2.0)
    parser.add_argument("--rt", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    print(json.dumps(asyncio.run(main(parser.parse_args()))))
