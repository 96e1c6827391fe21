"""Tests of services/bus.py on real zenoh sessions over loopback (multicast off)."""

import asyncio
import time

import numpy as np
import pytest

from tmsbot.schemas import DepthFrame, Header
from tmsbot.services.bus import Bus, BusSettings

from support import connected, target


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
