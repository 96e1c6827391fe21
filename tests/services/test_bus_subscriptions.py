"""Tests of services/bus_subscriptions.py on real zenoh sessions over loopback (multicast
off): what each storage keeps and how each wake mode hands it to the reader."""

import asyncio
import threading
import time

import pytest

from tmsbot.schemas import OperatorRequest, SafetyEvent
from tmsbot.services.bus import Bus

from support import connected, refused, target


def test_streams_keep_only_the_newest(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target")
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            for i in range(20):
                pub.put(target(pub, z=i / 10))  # metres: inside the workspace
            await asyncio.sleep(0.5)
            newest = await sub.get(timeout=1)
            assert newest.T_head_coil.position_m[2] == 1.9
            assert sub.poll() is None  # nothing older is waiting

    asyncio.run(main())


def test_commands_are_queued_in_order(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/safety")
            pub = a.publisher("motion_compensator/safety")

            def event(detail: str) -> SafetyEvent:
                return SafetyEvent(
                    header=pub.header(time.time_ns(), "base"),
                    source="test",
                    kind="stale",
                    action="hold",
                    detail=detail,
                )

            await connected(sub, pub, lambda: event("hello"))
            while sub.poll() is not None:
                pass
            for i in range(50):
                pub.put(event(str(i)))
            got = [(await sub.get(timeout=2)).detail for _ in range(50)]
            assert got == [str(i) for i in range(50)]

    asyncio.run(main())


def test_unwoken_stream_keeps_the_newest_valid_and_counts_every_bad_one(
    listen_settings, connect_settings
):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target", wake=False)
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            assert sub.poll() is None  # the one connected() returned was taken
            for i in range(20):
                pub.put(target(pub, z=i / 10))  # metres: inside the workspace
            bad = target(pub, z=0.5).to_json()
            pub.put_raw(bad.replace(b"0.5", b"NaN"))
            pub.put_raw(b"{not json")
            await asyncio.sleep(0.5)
            # Validated on arrival: both bad ones counted, neither replaced the newest good one.
            assert b.counters.invalid[sub.key_expr] == 2
            assert sub.peek().T_head_coil.position_m[2] == 1.9
            assert sub.poll().T_head_coil.position_m[2] == 1.9
            assert sub.poll() is None  # taken once
            assert sub.last_recv_ns > 0
            pub.put(target(pub, z=0.7))
            assert (await sub.get(timeout=2)).T_head_coil.position_m[2] == 0.7
            with pytest.raises(ValueError, match="drain"):
                sub.drain()
            with pytest.raises(TypeError, match="woken"):
                await sub.wait(0.1)

    asyncio.run(main())


def test_a_callback_subscription_hands_each_valid_message_over_on_zenohs_thread(
    listen_settings, connect_settings
):
    """callback=: every valid message reaches the callback as it is admitted, on zenoh's
    thread (not the loop's), bad ones are counted and never handed over, and a callback that
    raises loses that sample only."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            got: list[tuple[float, int, int]] = []

            def on_target(message, recv_ns):
                z = message.T_head_coil.position_m[2]
                if z == 0.5:
                    raise RuntimeError("a handler's bug")
                got.append((z, recv_ns, threading.get_ident()))

            sub = b.subscribe("motion_compensator/target", callback=on_target)
            pub = a.publisher("motion_compensator/target")
            await pub.wait_matched(5)
            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:  # sessions meet
                pub.put(target(pub, z=0.1))
                await asyncio.sleep(0.05)
            got.clear()
            pub.put(target(pub, z=0.5))  # the callback raises
            pub.put_raw(target(pub, z=0.2).to_json().replace(b"0.2", b"NaN"))
            for z in (0.3, 0.4):
                pub.put(target(pub, z=z))
            await asyncio.sleep(0.5)
            assert [z for z, _, _ in got] == [0.3, 0.4]
            assert all(recv_ns > 0 for _, recv_ns, _ in got)
            assert {ident for _, _, ident in got} != {threading.get_ident()}
            assert b.counters.invalid[sub.key_expr] == 1
            assert sub.peek().T_head_coil.position_m[2] == 0.4 and sub.poll() is None
            with pytest.raises(TypeError, match="not read with get"):
                await sub.get(timeout=0.1)

    asyncio.run(main())


def test_a_lazy_stream_decodes_only_the_newest_and_only_when_taken(
    listen_settings, connect_settings
):
    """eager=False: samples wait undecoded and only the newest is admitted, when taken: a bad
    one superseded before anything took it is never parsed (not counted), a bad newest is
    counted when taken and leaves peek() at the last good one."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target", eager=False)
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            await asyncio.sleep(0.2)
            while sub.poll() is not None:  # what meeting delivered
                pass
            pub.put_raw(b"{not json")  # superseded by the good ones below, never parsed
            for i in range(5):
                pub.put(target(pub, z=i / 10))  # metres: inside the workspace
            await asyncio.sleep(0.3)
            assert b.counters.invalid[sub.key_expr] == 0
            assert sub.poll().T_head_coil.position_m[2] == 0.4
            assert sub.poll() is None  # taken once
            pub.put_raw(b"{not json")
            await asyncio.sleep(0.3)
            assert b.counters.invalid[sub.key_expr] == 0  # not taken yet: not parsed
            assert sub.poll() is None and b.counters.invalid[sub.key_expr] == 1
            assert sub.peek().T_head_coil.position_m[2] == 0.4
            pub.put(target(pub, z=0.7))
            assert (await sub.get(timeout=2)).T_head_coil.position_m[2] == 0.7

    asyncio.run(main())


def test_unwoken_queue_keeps_every_valid_message_with_its_arrival_time(
    listen_settings, connect_settings
):
    """A loop that runs late (a simulated controller) drains every set-point that arrived
    meanwhile, in order and with its receive time; bad ones are counted, overflow is dropped
    oldest first and counted."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target", latest=False, maxsize=8, wake=False)
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            assert sub.drain() == []
            t0 = time.time_ns()
            for i in range(5):
                pub.put(target(pub, z=i / 10))  # metres: inside the workspace
                await asyncio.sleep(0.01)
            pub.put_raw(b"{not json")
            await asyncio.sleep(0.3)
            got = sub.drain()
            assert [m.T_head_coil.position_m[2] for m, _ in got] == [0.0, 0.1, 0.2, 0.3, 0.4]
            stamps = [t for _, t in got]
            assert stamps == sorted(stamps) and stamps[0] >= t0 and stamps[-1] - stamps[0] > 3e7
            assert b.counters.invalid[sub.key_expr] == 1
            assert sub.peek().T_head_coil.position_m[2] == 0.4 and sub.drain() == []
            for i in range(12):
                pub.put(target(pub, z=i / 10))  # metres: inside the workspace
            await asyncio.sleep(0.3)
            assert sub.peek().T_head_coil.position_m[2] == 1.1
            assert [m.T_head_coil.position_m[2] for m, _ in sub.drain()] == [
                i / 10 for i in range(4, 12)
            ]
            assert b.counters.dropped[sub.key_expr] == 4

    asyncio.run(main())


def test_command_queue_is_bounded_and_drops_the_oldest(listen_settings, connect_settings):
    """While the loop is busy, commands beyond ``maxsize`` drop oldest first, counted."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("operator/request", maxsize=4)
            pub = a.publisher("operator/request")

            def request(detail: str) -> OperatorRequest:
                return OperatorRequest(
                    header=pub.header(time.time_ns(), "base"), action="hold", detail=detail
                )

            await connected(sub, pub, lambda: request("hello"))
            while sub.poll() is not None:
                pass
            for i in range(10):
                pub.put(request(str(i)))
            time.sleep(0.5)  # the loop is blocked: everything waits in the bounded deque
            await asyncio.sleep(0.1)
            got = []
            while (m := sub.poll()) is not None:
                got.append(m.detail)
            assert got == ["6", "7", "8", "9"]
            assert refused(b, sub, "overflow") == 6 and b.counters.dropped[sub.key_expr] == 6

    asyncio.run(main())


def test_wait_returns_on_arrival_without_taking_and_false_on_timeout(
    listen_settings, connect_settings
):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            for latest in (True, False):  # a stream and a command queue
                sub = b.subscribe("motion_compensator/target", latest=latest)
                pub = a.publisher("motion_compensator/target")
                await connected(sub, pub, lambda p=pub: target(p))
                while sub.poll() is not None:
                    pass
                assert await sub.wait(0.2) is False
                waiter = asyncio.create_task(sub.wait(5.0))
                await asyncio.sleep(0.05)
                assert not waiter.done()
                pub.put(target(pub, z=0.4))
                assert await asyncio.wait_for(waiter, 2.0) is True
                assert await sub.wait(0.0) is True  # still waiting to be taken
                assert sub.poll().T_head_coil.position_m == (0, 0, 0.4)
                assert await sub.wait(0.0) is False
                sub.close()

    asyncio.run(main())
