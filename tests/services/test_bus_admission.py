"""Tests of services/bus_admission.py on real zenoh sessions over loopback (multicast off):
each rule a message must pass, and the counts of what was refused."""

import asyncio
import threading
import time

import pytest

from tmsbot.schemas import EStop, HeadPose, JointState, OperatorRequest, Pose, ServoCommand
from tmsbot.schemas.keys import REGISTRY
from tmsbot.services.bus import Bus
from tmsbot.services.bus_admission import Counters
from tmsbot.services.service import RefusalEvents

from support import connected, refused, target, wait_until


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
