"""Composition (services/bus_exchange.py LocalExchange, services/service.py serve_composed, the
CLI's ``tmsbot run a b c``): real zenoh sessions on loopback, real processes."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import time

import pytest

from tmsbot.schemas import OperatorRequest, Pose, Target
from tmsbot.services.bus import Bus
from tmsbot.services.bus_exchange import LocalExchange

from support import connected, tmsbot_command


def target(pub, z: float = 0.1, seq_from=None) -> Target:
    header = pub.header(stamp_ns=time.time_ns(), frame_id="head")
    if seq_from is not None:
        header.seq = seq_from
    return Target(
        header=header, T_head_coil=Pose(position_m=(0, 0, z), orientation_xyzw=(0, 0, 0, 1))
    )


def test_composed_services_hand_objects_over_and_other_processes_get_each_once(
    listen_settings, connect_settings
):
    async def main():
        exchange = LocalExchange(connect_settings)
        async with (
            Bus(listen_settings, "outside") as outside,
            Bus(connect_settings, "a", exchange=exchange) as a,
            Bus(connect_settings, "b", exchange=exchange) as b,
        ):
            assert a.session is b.session  # one zenoh session for the composed services
            local = b.subscribe("motion_compensator/target", latest=False)
            remote = outside.subscribe("motion_compensator/target", latest=False)
            pub = a.publisher("motion_compensator/target")
            await connected(remote, pub, lambda: target(pub))
            while local.poll() is not None:  # the meeting's messages
                pass
            sent = target(pub, z=0.2)
            pub.put(sent)
            got = await local.get(timeout=1)
            assert got is sent  # handed over, not encoded and decoded
            assert (await remote.get(timeout=2)).T_head_coil == sent.T_head_coil
            await asyncio.sleep(0.3)
            assert local.poll() is None and remote.poll() is None  # exactly once each
            # A message from another process reaches the composed subscription once, via zenoh
            # (a key the composed process does not publish: the target is taken from it).
            requests = b.subscribe("operator/request")
            out_pub = outside.publisher("operator/request")

            def request(detail: str) -> OperatorRequest:
                header = out_pub.header(stamp_ns=time.time_ns(), frame_id="none")
                return OperatorRequest(header=header, action="hold", detail=detail)

            first = await connected(requests, out_pub, lambda: request("meet"))
            assert first.detail == "meet"
            while requests.poll() is not None:
                pass
            out_pub.put(request("once"))
            assert (await requests.get(timeout=2)).detail == "once"
            await asyncio.sleep(0.3)
            assert requests.poll() is None
            # The stamp and order checks still apply to handed-over objects: a replay is refused.
            pub.put(target(pub, z=0.7, seq_from=0))
            await asyncio.sleep(0.1)
            assert local.poll() is None
            assert b.counters.snapshot()["refused"][local.key_expr]["replayed"] >= 1
        assert exchange.session is None  # the last bus closed the shared session

    asyncio.run(main())


def test_a_composed_process_runs_each_service_with_its_own_health(processes, port, listen_settings):
    async def heartbeats():
        beats = {}
        async with Bus(listen_settings, "probe") as bus:
            subs = {s: bus.subscribe(f"{s}/health") for s in ("ik_solver", "motion_compensator")}
            proc = processes.tmsbot(
                "run", "ik-solver", "motion-compensator",
                "--set", "ik-solver.model=ur10", "--set", "motion-compensator.predict=false",
                stdout=subprocess.DEVNULL,
                env={
                    "TMSBOT_BUS_CONNECT": json.dumps([f"tcp/127.0.0.1:{port}"]),
                    "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
                },
            )  # fmt: skip
            deadline = time.monotonic() + 60
            while len(beats) < 2 and time.monotonic() < deadline and proc.poll() is None:
                for name, sub in subs.items():
                    message = sub.poll()
                    if message is not None:
                        beats[name] = message
                await asyncio.sleep(0.1)
        return proc, beats

    proc, beats = asyncio.run(heartbeats())
    assert set(beats) == {"ik_solver", "motion_compensator"}, (proc.poll(), beats)
    assert beats["ik_solver"].pid == beats["motion_compensator"].pid == proc.pid
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["ik-solver", "motion-compensator", "--set", "model=ur10"], "SERVICE.name=value"),
        (["ik-solver", "recorder"], "run it in its own process"),
        (["ik-solver", "ik-solver"], "runs once per process"),
    ],
)
def test_composition_refuses_what_it_cannot_run(args, message):
    proc = subprocess.run(
        [*tmsbot_command(), "run", *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0
    assert message in proc.stdout + proc.stderr
