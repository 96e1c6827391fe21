"""Tests of services/bus.py on real zenoh sessions over loopback (multicast off)."""

import asyncio
import json
import time

import numpy as np
import pytest

from tmsbot.schemas import DepthFrame, Header, Pose, SafetyEvent, Target
from tmsbot.services.bus import Bus, BusSettings, zenoh_config


def target(pub, z: float = 0.1) -> Target:
    return Target(
        header=pub.header(stamp_ns=time.time_ns(), frame_id="head"),
        T_head_coil=Pose(position_m=(0, 0, z), orientation_xyzw=(0, 0, 0, 1)),
    )


async def connected(sub, pub, make, timeout_s: float = 5.0):
    """Publish until the subscriber sees one message: sessions need a moment to meet."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(make())
        try:
            return await sub.get(timeout=0.2)
        except TimeoutError:
            continue
    raise AssertionError("sessions never met")


def test_typed_publish_receive_and_malformed_dropped(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target")
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            sent = target(pub, z=0.2)
            pub.put(sent)
            got = await sub.get(timeout=2)
            assert got.T_head_coil == sent.T_head_coil
            assert got.header.seq == sent.header.seq and got.header.sent_ns > 0
            # Malformed payloads: each one counted and dropped; the subscription keeps working.
            for bad in (b"{not json", b'{"header": 1}', b"\xff\xfe"):
                pub.put_raw(bad)
                with pytest.raises(TimeoutError):
                    await sub.get(timeout=0.3)
            assert b.counters.invalid[sub.key_expr] == 3
            good = target(pub, z=0.3)
            pub.put(good)
            assert (await sub.get(timeout=2)).T_head_coil.position_m == (0, 0, 0.3)

    asyncio.run(main())


def test_nan_pose_is_never_delivered(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target")
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            good = target(pub).to_json()
            pub.put_raw(good.replace(b"0.1", b"NaN"))
            with pytest.raises(TimeoutError):
                await sub.get(timeout=0.3)
            assert b.counters.invalid[sub.key_expr] == 1

    asyncio.run(main())


def test_streams_keep_only_the_newest(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target")
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            for i in range(20):
                pub.put(target(pub, z=float(i)))
            await asyncio.sleep(0.5)
            newest = await sub.get(timeout=1)
            assert newest.T_head_coil.position_m[2] == 19.0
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


def test_depth_frames_travel_intact_through_shared_memory(listen_settings, connect_settings):
    """Depth frames arrive pixel for pixel. zenoh's transport optimisation (on in its default
    config, which the bus keeps) copies payloads over 3 kB into shared memory for peers on this
    machine: a ~580 kB depth frame is not written through a TCP socket (0.70 vs 1.12 ms a hop,
    measured here). The pool is made lazily, so the first frames may go as bytes. A pose goes
    as bytes."""
    depth = np.random.default_rng(1).integers(0, 4500, (424, 512), dtype=np.uint16)
    in_shm: dict[str, list[bool]] = {"depth": [], "target": []}

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            for name, kind in (("camera/depth", "depth"), ("motion_compensator/target", "target")):
                b.session.declare_subscriber(
                    b.key(name), lambda s, k=kind: in_shm[k].append(s.payload.as_shm() is not None)
                )
            sub = b.subscribe("camera/depth")
            pub = a.publisher("camera/depth")

            def frame():
                return DepthFrame.from_array(pub.header(time.time_ns(), "cam"), depth)

            got = await connected(sub, pub, frame)
            np.testing.assert_array_equal(got.to_array(), depth)
            for _ in range(10):
                pub.put(frame())
                await asyncio.sleep(0.05)
            np.testing.assert_array_equal((await sub.get(timeout=1.0)).to_array(), depth)
            a.publisher("motion_compensator/target").put(target(pub))
            await asyncio.sleep(0.2)

    asyncio.run(main())
    assert in_shm["depth"][-1] and sum(in_shm["depth"]) >= 8
    assert in_shm["target"] == [False]


def test_unknown_key_names_are_refused(listen_settings):
    async def main():
        async with Bus(listen_settings, "a") as a:
            with pytest.raises(ValueError, match="unknown key"):
                a.publisher("nobody/nothing")
            with pytest.raises(ValueError, match="unknown key"):
                a.subscribe("nobody/nothing")

    asyncio.run(main())


def test_close_is_idempotent_and_closes_the_session(listen_settings):
    async def main():
        bus = Bus(listen_settings, "a").open()
        session = bus.session
        bus.publisher("motion_compensator/target")
        bus.close()
        bus.close()
        assert session.is_closed()

    asyncio.run(main())


def test_config_from_settings():
    conf = zenoh_config(BusSettings(mode="client", connect=["tcp/127.0.0.1:1"], listen=[]))
    assert '"client"' in conf.get_json("mode")
    assert "tcp/127.0.0.1:1" in conf.get_json("connect/endpoints")
    assert conf.get_json("scouting/multicast/enabled") == "false"
    # Gossiping peers dial one way only (eclipse-zenoh/zenoh#2806).
    strategy = json.loads(conf.get_json("scouting/gossip/autoconnect_strategy"))
    assert strategy == {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def test_bad_rig_is_refused():
    with pytest.raises(ValueError, match="rig must match"):
        Bus(BusSettings(rig="Bad Rig"))


def test_header_helper_numbers_messages(listen_settings):
    async def main():
        async with Bus(listen_settings, "a") as a:
            pub = a.publisher("motion_compensator/target")
            seqs = [pub.header(1, "head").seq for _ in range(3)]
            assert seqs == [0, 1, 2]
            assert isinstance(pub.header(1, "head"), Header)

    asyncio.run(main())


def test_wait_matched_until_a_remote_subscriber_is_known(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            pub = a.publisher("motion_compensator/target")
            assert not pub.matched
            with pytest.raises(TimeoutError):
                await pub.wait_matched(0.2)
            sub = b.subscribe("motion_compensator/target")
            await pub.wait_matched(5)
            pub.put(target(pub))  # the first put after the match is delivered
            assert (await sub.get(timeout=2)).T_head_coil.position_m[2] == pytest.approx(0.1)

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
                pub.put(target(pub, z=float(i)))
            bad = target(pub, z=0.5).to_json()
            pub.put_raw(bad.replace(b"0.5", b"NaN"))
            pub.put_raw(b"{not json")
            await asyncio.sleep(0.5)
            # Validated on arrival: both bad ones counted, neither replaced the newest good one.
            assert b.counters.invalid[sub.key_expr] == 2
            assert sub.peek().T_head_coil.position_m[2] == 19.0
            assert sub.poll().T_head_coil.position_m[2] == 19.0
            assert sub.poll() is None  # taken once
            assert sub.last_recv_ns > 0
            pub.put(target(pub, z=7.0))
            assert (await sub.get(timeout=2)).T_head_coil.position_m[2] == 7.0
            with pytest.raises(ValueError, match="drain"):
                sub.drain()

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
                pub.put(target(pub, z=float(i)))
                await asyncio.sleep(0.01)
            pub.put_raw(b"{not json")
            await asyncio.sleep(0.3)
            got = sub.drain()
            assert [m.T_head_coil.position_m[2] for m, _ in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
            stamps = [t for _, t in got]
            assert stamps == sorted(stamps) and stamps[0] >= t0 and stamps[-1] - stamps[0] > 3e7
            assert b.counters.invalid[sub.key_expr] == 1
            assert sub.peek().T_head_coil.position_m[2] == 4.0 and sub.drain() == []
            for i in range(12):
                pub.put(target(pub, z=float(i)))
            await asyncio.sleep(0.3)
            assert sub.peek().T_head_coil.position_m[2] == 11.0
            assert [m.T_head_coil.position_m[2] for m, _ in sub.drain()] == list(range(4, 12))
            assert b.counters.dropped[sub.key_expr] == 4

    asyncio.run(main())
