"""Tests of services/bus.py on real zenoh sessions over loopback (multicast off)."""

import asyncio
import json
import threading
import time

import numpy as np
import pytest

from tmsbot.schemas import (
    DepthFrame,
    EStop,
    Header,
    HeadPose,
    JointState,
    OperatorRequest,
    Pose,
    SafetyEvent,
    ServoCommand,
    Target,
)
from tmsbot.schemas.keys import REGISTRY
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.bus_admission import Counters
from tmsbot.services.bus_config import MAX_MESSAGE_BYTES, zenoh_config
from tmsbot.services.service import RefusalEvents

from support import connected, wait_until


def target(pub, z: float = 0.1) -> Target:
    return Target(
        header=pub.header(stamp_ns=time.time_ns(), frame_id="head"),
        T_head_coil=Pose(position_m=(0, 0, z), orientation_xyzw=(0, 0, 0, 1)),
    )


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


# ---- the boundary rules (issue 21): each test fails without its rule ----------------------


def joint_state(pub, stamp_ns: int | None = None, seq: int | None = None, q0: float = 0.1):
    header = pub.header(stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns, frame_id="j")
    if seq is not None:
        header.seq = seq
    return JointState(header=header, position_rad=(q0, 0.0, 0.0, 0.0, 0.0, 0.0))


async def joints_connected(sub, pub):
    """Meet, then take what connected() delivered (so the checks below start clean)."""
    await connected(sub, pub, lambda: joint_state(pub))
    await asyncio.sleep(0.2)
    while sub.poll() is not None:
        pass


def refused(bus: Bus, sub, kind: str) -> int:
    return bus.counters.snapshot()["refused"].get(sub.key_expr, {}).get(kind, 0)


def test_future_and_stale_stamps_are_refused_and_counted(listen_settings, connect_settings):
    """A stamp one hour ahead (or 2^63 - 1) is refused as ``future``, not taken as fresh; one
    older than the key's max age as ``stale``; neither replaces the newest good state."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("robot_driver/joint_state", wake=False)
            pub = a.publisher("robot_driver/joint_state")
            await joints_connected(sub, pub)
            pub.put(joint_state(pub, q0=0.2))
            await asyncio.sleep(0.2)
            assert sub.poll().position_rad[0] == 0.2
            now = time.time_ns()
            max_age_ns = REGISTRY["robot_driver/joint_state"].max_age_s * 1e9
            pub.put(joint_state(pub, stamp_ns=now + 3600 * 10**9, q0=0.3))
            pub.put(joint_state(pub, stamp_ns=2**63 - 1, q0=0.3))
            pub.put(joint_state(pub, stamp_ns=int(now - 2 * max_age_ns), q0=0.4))
            pub.put(joint_state(pub, stamp_ns=0, q0=0.4))
            # Within the skew allowance ahead: accepted (clocks of two machines differ a little).
            pub.put(joint_state(pub, stamp_ns=time.time_ns() + 10**6, q0=0.5))
            await asyncio.sleep(0.3)
            assert refused(b, sub, "future") == 2 and refused(b, sub, "stale") == 2
            assert sub.peek().position_rad[0] == 0.5

    asyncio.run(main())


def test_replayed_and_reordered_stream_messages_are_refused_per_publisher(
    listen_settings, connect_settings
):
    """seq must grow per publisher: a replayed or older message is dropped and counted; another
    publisher of the same session (its own source id) counts apart; a copy of another
    publisher's message (same stamp) is refused whatever its seq."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("head_tracker/pose")
            pub = a.publisher("head_tracker/pose")
            other = a.publisher("head_tracker/pose")

            def pose(p, seq: int, x: float) -> HeadPose:
                header = p.header(time.time_ns(), "cam")
                header.seq = seq
                T = Pose(position_m=(x, 0.0, 1.0), orientation_xyzw=(0, 0, 0, 1))
                return HeadPose(header=header, state="TRACKING", T_cam_head=T)

            n = iter(range(100, 200))
            await connected(sub, pub, lambda: pose(pub, next(n), 0.0))
            seq = next(n) + 10
            pub.put(pose(pub, seq, 0.1))
            assert (await sub.get(timeout=2)).T_cam_head.position_m[0] == 0.1
            pub.put(pose(pub, seq, 0.2))  # replayed seq
            pub.put(pose(pub, seq - 5, 0.3))  # reordered: older
            await asyncio.sleep(0.3)
            assert sub.poll() is None and refused(b, sub, "replayed") == 2
            other.put(pose(other, 0, 0.4))  # another publisher starts at 0: its own order
            assert (await sub.get(timeout=2)).T_cam_head.position_m[0] == 0.4
            # A copy of another publisher's message with a new seq: its stamp gives it away.
            sent = pose(other, 1, 0.6)
            other.put(sent)
            assert (await sub.get(timeout=2)).T_cam_head.position_m[0] == 0.6
            copy = sent.model_copy(update={"header": sent.header.model_copy(update={"seq": 10**6})})
            pub.put(copy)
            await asyncio.sleep(0.3)
            assert sub.poll() is None and refused(b, sub, "replayed") == 3
            assert refused(b, sub, "second_publisher") == 0

    asyncio.run(main())


def pose_of(pub, x: float) -> HeadPose:
    T = Pose(position_m=(x, 0.0, 1.0), orientation_xyzw=(0, 0, 0, 1))
    return HeadPose(header=pub.header(time.time_ns(), "cam"), state="TRACKING", T_cam_head=T)


def test_a_key_is_taken_from_one_session_and_a_second_is_refused_and_counted(
    listen_settings, connect_settings
):
    """The first publisher session owns a one-producer key while its token lives: a second
    session's valid messages, and raw ones without source info, are refused
    (``second_publisher``), announced once as "second publisher on KEY"; a key with many
    producers (the operator's requests) is taken from both."""

    async def main():
        async with (
            Bus(listen_settings, "head-tracker") as owner,
            Bus(connect_settings, "consumer") as b,
            Bus(connect_settings, "intruder") as intruder,
        ):
            sub = b.subscribe("head_tracker/pose")
            pub = owner.publisher("head_tracker/pose")
            forged = intruder.publisher("head_tracker/pose")
            await connected(sub, pub, lambda: pose_of(pub, 0.0))
            await forged.wait_matched(5)
            for _ in range(5):
                forged.put(pose_of(forged, 0.9))
                pub.put_raw(pose_of(pub, 0.8).to_json())  # no source info: anonymous
            pub.put(pose_of(pub, 0.1))
            assert (await sub.get(timeout=2)).T_cam_head.position_m[0] == 0.1
            await asyncio.sleep(0.3)
            assert sub.poll() is None
            assert refused(b, sub, "second_publisher") == 10
            events = RefusalEvents().update(b.counters.snapshot()["refused"], time.time_ns())
            assert events == [("second_publisher", "refuse", f"second publisher on {sub.key_expr}")]
            assert sub.admission.lock.owner == str(owner.session.zid())

            requests = b.subscribe("operator/request")
            mine, theirs = (
                owner.publisher("operator/request"),
                forged._bus.publisher("operator/request"),
            )

            def request(p) -> OperatorRequest:
                return OperatorRequest(header=p.header(time.time_ns(), "none"), action="hold")

            await connected(requests, mine, lambda: request(mine))
            theirs.put(request(theirs))
            assert (await requests.get(timeout=2)).action == "hold"
            assert refused(b, requests, "second_publisher") == 0

    asyncio.run(main())


def test_a_restarted_producer_is_taken_once_its_old_token_is_gone(
    listen_settings, connect_settings
):
    """The owner's session closes (as a killed process's does); a new session of the producer
    is accepted at its first message, well within 2 s of the old one's end."""

    async def main():
        async with Bus(listen_settings, "consumer") as b:
            sub = b.subscribe("robot_driver/joint_state")
            first = Bus(connect_settings, "robot-driver").open()
            pub = first.publisher("robot_driver/joint_state")
            await joints_connected(sub, pub)
            old_zid = str(first.session.zid())
            assert wait_until(lambda: b.sessions.has_token(old_zid), 2)
            first.close()
            closed = time.monotonic()
            async with Bus(connect_settings, "robot-driver") as second:
                pub2 = second.publisher("robot_driver/joint_state")
                got = await connected(sub, pub2, lambda: joint_state(pub2, q0=0.7))
                taken_s = time.monotonic() - closed
            assert got.position_rad[0] == 0.7
            assert taken_s < 2.0, taken_s
            assert sub.admission.lock.owner != old_zid and not sub.admission.lock.contested

    asyncio.run(main())


def test_a_tokenless_owner_holds_the_key_only_while_it_is_heard(listen_settings, connect_settings):
    """Raw samples (no source info, no token: one anonymous session) own a key while they come;
    a publisher that is not the key's producer is refused meanwhile and taken after the
    anonymous one has been silent for the hold (2 s)."""

    async def main():
        async with (
            Bus(listen_settings, "tool") as tool,
            Bus(connect_settings, "consumer") as b,
            Bus(connect_settings, "other-tool") as other,
        ):
            sub = b.subscribe("robot_driver/joint_state")
            raw = tool.publisher("robot_driver/joint_state")
            late = other.publisher("robot_driver/joint_state")

            class Raw:
                def put(self, message):
                    raw.put_raw(message.to_json())

            await connected(sub, Raw(), lambda: joint_state(raw))
            assert sub.admission.lock.owner == "anonymous"
            await late.wait_matched(5)
            late.put(joint_state(late, q0=0.3))
            await asyncio.sleep(0.3)
            assert sub.poll() is None and refused(b, sub, "second_publisher") == 1
            await asyncio.sleep(2.1)
            got = await connected(sub, late, lambda: joint_state(late, q0=0.4))
            assert got.position_rad[0] == 0.4 and not sub.admission.lock.contested

    asyncio.run(main())


def test_out_of_limit_joint_set_point_is_refused(listen_settings, connect_settings):
    """1e308 rad is finite but no joint angle: refused (invalid), never queued for the arm."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("robot_driver/servo", latest=False, maxsize=8, wake=False)
            pub = a.publisher("robot_driver/servo")

            def servo(q0: float) -> ServoCommand:
                header = pub.header(time.time_ns(), "joints")
                return ServoCommand(header=header, position_rad=(q0, 0, 0, 0, 0, 0))

            await connected(sub, pub, lambda: servo(0.1))
            sub.drain()
            good = servo(0.1).to_json()
            for bad in (b"1e308", b"-1e308", b"7.0"):
                pub.put_raw(good.replace(b"0.1", bad, 1))
            await asyncio.sleep(0.3)
            assert sub.drain() == [] and b.counters.invalid[sub.key_expr] == 3

    asyncio.run(main())


def test_oversized_payload_is_dropped_unparsed_and_counted(listen_settings, connect_settings):
    """A payload larger than its key declares is counted ``oversized`` and never decoded (not
    ``invalid``); one just under the limit is decoded (and here refused as invalid)."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("motion_compensator/target")
            raw_seen: list[str] = []
            b.subscribe_raw(
                f"{b.key('motion_compensator/target')}", lambda k, p, t: raw_seen.append(k)
            )
            pub = a.publisher("motion_compensator/target")
            await connected(sub, pub, lambda: target(pub))
            limit = REGISTRY["motion_compensator/target"].max_payload_bytes
            pub.put_raw(b"x" * (limit + 1))
            pub.put_raw(b"x" * limit)
            await asyncio.sleep(0.5)
            assert refused(b, sub, "oversized") == 2  # the subscription's and the raw one's
            assert b.counters.invalid[sub.key_expr] == 1
            assert sub.poll() is None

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


def test_estop_engage_is_never_refused_for_its_stamp(listen_settings, connect_settings):
    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            sub = b.subscribe("operator/estop")
            pub = a.publisher("operator/estop")

            def estop(engaged: bool, stamp_ns: int) -> EStop:
                return EStop(header=pub.header(stamp_ns, "none"), engaged=engaged)

            await connected(sub, pub, lambda: estop(False, time.time_ns()))
            pub.put(estop(False, 0))  # a release with an absurd stamp: refused
            pub.put(estop(True, 0))  # an engage: taken whatever its stamp
            assert (await sub.get(timeout=2)).engaged
            assert refused(b, sub, "stale") == 1

    asyncio.run(main())


def test_replay_setting_accepts_recorded_stamps_and_restarted_sequences(
    listen_settings, connect_settings
):
    """A process fed ``tmsbot play`` (``replay=True``) takes old stamps and seqs that go back;
    a stamp from the future is still refused."""

    async def main():
        settings = connect_settings.model_copy(update={"replay": True})
        async with Bus(listen_settings, "a") as a, Bus(settings, "b") as b:
            sub = b.subscribe("robot_driver/joint_state")
            pub = a.publisher("robot_driver/joint_state")
            await joints_connected(sub, pub)
            old = time.time_ns() - 3600 * 10**9
            pub.put_raw(joint_state(pub, stamp_ns=old, seq=5, q0=0.2).to_json())
            assert (await sub.get(timeout=2)).position_rad[0] == 0.2
            pub.put_raw(joint_state(pub, stamp_ns=old, seq=0, q0=0.3).to_json())
            assert (await sub.get(timeout=2)).position_rad[0] == 0.3
            pub.put(joint_state(pub, stamp_ns=time.time_ns() + 3600 * 10**9))
            await asyncio.sleep(0.3)
            assert sub.poll() is None and refused(b, sub, "future") == 1

    asyncio.run(main())


def test_counters_updated_from_many_threads_lose_nothing():
    """zenoh's threads and the loop count at once: every count arrives (a bare ``+=`` on a
    Counter from two threads can lose updates)."""
    counters = Counters()
    n, threads = 20_000, 4

    def hammer():
        for _ in range(n):
            counters.count(counters.received, "k")
            counters.refuse("k", "stale", "old")

    workers = [threading.Thread(target=hammer) for _ in range(threads)]
    for w in workers:
        w.start()
    snapshots = [counters.snapshot() for _ in range(100)]
    for w in workers:
        w.join()
    assert counters.snapshot()["received"]["k"] == n * threads
    assert counters.snapshot()["refused"]["k"]["stale"] == n * threads
    assert all(s["received"].get("k", 0) <= n * threads for s in snapshots)


def test_refusal_events_once_per_change():
    events = RefusalEvents(quiet_s=1.0)
    key = "tmsbot/x/head_tracker/pose"
    assert events.update({}, 0) == []
    started = events.update({key: {"stale": 3}}, 10**8)
    assert [(k, a) for k, a, _ in started] == [("stale", "refuse")]
    assert events.update({key: {"stale": 50}}, 5 * 10**8) == []  # still refused: no new event
    both = events.update({key: {"stale": 50, "future": 1}}, 10**9)
    assert [(k, a) for k, a, _ in both] == [("future", "refuse")]
    over = events.update({key: {"stale": 50, "future": 1}}, int(1.6e9))
    assert [(k, a) for k, a, _ in over] == [("stale", "resume")] and "50 stale" in over[0][2]
    again = events.update({key: {"stale": 51, "future": 1}}, int(2.1e9))
    assert {(k, a) for k, a, _ in again} == {("future", "resume"), ("stale", "refuse")}


def test_zenoh_drops_messages_beyond_the_largest_legal_payload(listen_settings, connect_settings):
    """Our sessions (and the router) take in no message larger than MAX_MESSAGE_BYTES: an
    8 MB payload is dropped by zenoh while reassembled, and the link goes on carrying."""
    conf = zenoh_config(listen_settings)
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES
    assert max(spec.max_payload_bytes for spec in REGISTRY.values()) < MAX_MESSAGE_BYTES

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            seen: list[int] = []
            b.subscribe_raw("tmsbot/**", lambda k, p, t: seen.append(len(p)), in_loop=False)
            pub = a.publisher("camera/depth")
            await pub.wait_matched(5)
            for size in (8_000_000, MAX_MESSAGE_BYTES - 4096, 10):
                pub.put_raw(b"x" * size)
            # The last one's arrival, not a fixed second (a loaded machine took longer).
            for _ in range(100):
                if 10 in seen:
                    break
                await asyncio.sleep(0.1)
            assert 8_000_000 not in seen and seen[-1] == 10, seen
            key = b.key("camera/depth")
            # What zenoh let through but the key does not allow: dropped unparsed, counted.
            assert b.counters.snapshot()["refused"][key]["oversized"] == 1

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
