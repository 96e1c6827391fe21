"""One producer per key on the secured bus: the generated access control (tests/deploy/conftest.py's
router, fresh passwords) lets a user declare only its own liveliness token, and a second session
holding the camera's credentials is refused by every consumer as a second publisher."""

from __future__ import annotations

import asyncio
import queue
import time

import zenoh

from tmsbot.schemas import CameraIntrinsics
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.publisher_lock import token_key

from support import wait_until

INTRINSICS = CameraIntrinsics(width=512, height=424, fx=365.0, fy=365.0, cx=256.0, cy=212.0)


def settings(router, user: str) -> BusSettings:
    return BusSettings(
        mode="client",
        connect=[router.endpoint],
        listen=[],
        multicast_scouting=False,
        user=user,
        password=router.passwords[user],
    )


def test_a_user_declares_only_its_own_liveliness_token(secured_router):
    seen: queue.Queue = queue.Queue()
    observer = secured_router.session("observer")
    camera = secured_router.session("camera")
    try:
        # history: the tokens already alive when the subscription reaches the router are
        # reported too. Without it a token the router registered first was never seen (the
        # camera declares right after this; the set stayed empty for 15 s in clean-clone CI
        # run h3, 2026-12-24, at load ~2).
        observer.liveliness().declare_subscriber(
            "tmsbot/bench/*/alive/*",
            lambda s: seen.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        zid = str(camera.zid())
        forged = camera.liveliness().declare_token(token_key("bench", "sim", zid))
        own = camera.liveliness().declare_token(token_key("bench", "camera", zid))
        got = set()
        wanted = (token_key("bench", "camera", zid), True)
        # Until its own token arrives (3 s was too short at load 7-14), then 1 s more for
        # the forged one, declared first, to show up if the router let it through.
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            if wanted in got:
                deadline = min(deadline, time.monotonic() + 1.0)
            try:
                got.add(seen.get(timeout=0.1))
            except queue.Empty:
                continue
        assert wanted in got
        # (this session's forged token only: history may report other sessions' tokens)
        assert not any(key == token_key("bench", "sim", zid) for key, _ in got), got
        forged.undeclare()
        own.undeclare()
    finally:
        camera.close()
        observer.close()


def test_the_cameras_credentials_from_a_second_session_are_refused_as_a_second_publisher(
    secured_router,
):
    """The camera's own session (a tmsbot bus, its token) owns ``camera/intrinsics``; a second
    session with the camera's password (plain zenoh, as a stolen password would be used) puts
    valid intrinsics there: the router lets it (the user may put its keys), the head tracker's
    subscription refuses every one, counted as ``second_publisher``."""

    async def main():
        async with (
            Bus(settings(secured_router, "head-tracker"), "head-tracker") as consumer,
            Bus(settings(secured_router, "camera"), "camera") as camera,
        ):
            sub = consumer.subscribe("camera/intrinsics")
            pub = camera.publisher("camera/intrinsics")
            deadline = time.monotonic() + 10
            while sub.peek() is None and time.monotonic() < deadline:
                pub.put(INTRINSICS)
                await asyncio.sleep(0.1)
            assert sub.peek() == INTRINSICS
            owner = str(camera.session.zid())
            assert sub.admission.lock.owner == owner
            assert consumer.sessions.holds(owner, "camera")
            thief = secured_router.session("camera")
            try:
                forged = INTRINSICS.model_copy(update={"fx": 380.0, "fy": 380.0}).to_json()
                for _ in range(50):
                    thief.put(consumer.key("camera/intrinsics"), forged)
                    await asyncio.sleep(0.01)

                def counted() -> int:
                    refused = consumer.counters.snapshot()["refused"]
                    return refused.get(sub.key_expr, {}).get("second_publisher", 0)

                assert await asyncio.to_thread(wait_until, lambda: counted() == 50, 5), counted()
                assert sub.peek().fx == 365.0 and not sub.admission.lock.contested
                pub.put(INTRINSICS.model_copy(update={"fx": 366.0, "fy": 366.0}))
                assert await asyncio.to_thread(wait_until, lambda: sub.peek().fx == 366.0, 3)
            finally:
                thief.close()

    asyncio.run(main())
