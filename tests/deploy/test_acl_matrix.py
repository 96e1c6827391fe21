"""The secured bus refuses by zenoh itself: every user x every key, puts, receipts, queries, e-stop.

One router runs the generated config (deploy/zenoh/secured/router.json5 with fresh passwords and
a free port); each user opens ONE raw zenoh client session and tries every key. Puts are
``session.put`` without a declared publisher, so the client always sends them: what stops a
forbidden one is the router, not the client library. A put counts as refused when it has not
reached a subscriber that is sent everything (the observer's ``tmsbot/**``) by the time a later
put of the same session (a fence, which zenoh keeps in order behind it) has.
"""

from __future__ import annotations

import threading
import time

import pytest

from tmsbot.schemas.base import Header
from tmsbot.schemas.keys import REGISTRY
from tmsbot.schemas.system import EStop
from tmsbot.services.security.policy import USERS, engage_keys, may_put, receives, user

from support import wait_until

RIG = "bench"
#: Registry-style names: every registered key and every user's e-stop button.
NAMES = list(dict.fromkeys([*REGISTRY, *engage_keys()]))
#: Wildcard puts would reach a subscriber of any key they include: nobody may make them.
WILDCARDS = [
    "tmsbot/**",
    f"tmsbot/{RIG}/**",
    "tmsbot/*/ik_solver/*",
    f"tmsbot/{RIG}/robot_driver/*",
    f"tmsbot/{RIG}/*/estop",
]


def full(name: str) -> str:
    return f"tmsbot/{RIG}/{name}"


class Inbox:
    """Samples of one or more subscribers: (key, payload), in arrival order."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def __call__(self, sample) -> None:
        with self._cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cond.notify_all()

    def wait(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not any(predicate(k, p) for k, p in self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def snapshot(self) -> list[tuple[str, bytes]]:
        with self._cond:
            return list(self.items)


def put_until_seen(
    session, inbox: Inbox, key: str, payload: bytes, timeout_s: float = 5, seen=None
) -> bool:
    """Put until ``inbox`` has it, or has a sample ``seen(key, payload)`` accepts (the first put
    may beat the subscriber's route)."""
    seen = seen or (lambda k, p: (k, p) == (key, payload))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        session.put(key, payload)
        if inbox.wait(seen, 0.1):
            return True
    return False


def estop(engaged: bool, reason: str = "") -> bytes:
    header = Header(stamp_ns=time.time_ns(), seq=0, frame_id="none")
    return EStop(header=header, engaged=engaged, reason=reason).to_json()


@pytest.fixture(scope="module")
def sessions(secured_router):
    """One session per user, and a sink (the observer's second session) sent everything."""
    opened = {u.name: secured_router.session(u.name) for u in USERS}
    sink_session = secured_router.session("observer")
    sink = Inbox()
    sink_session.declare_subscriber("tmsbot/**", sink)
    try:
        yield opened, sink
    finally:
        for s in (*opened.values(), sink_session):
            s.close()


def test_every_user_puts_only_the_keys_it_owns(sessions, capsys):
    opened, sink = sessions
    checked = refused = 0
    failures = []
    for u in USERS:
        session = opened[u.name]
        allowed = set(may_put(u))
        forbidden = f"forbidden from {u.name}".encode()
        for name in NAMES:
            checked += 1
            if name in allowed:
                if not put_until_seen(session, sink, full(name), f"{u.name}:{name}".encode()):
                    failures.append(f"{u.name} could not put its own {name}")
            else:
                refused += 1
                for _ in range(3):
                    session.put(full(name), forbidden)
        for key_expr in WILDCARDS:
            checked += 1
            refused += 1
            session.put(key_expr, forbidden)
        fence = f"fence {u.name}".encode()
        assert put_until_seen(session, sink, full(u.engage_key), fence), u.name
        leaked = sorted({k for k, p in sink.snapshot() if p == forbidden})
        if leaked:
            failures.append(f"{u.name} put keys it does not own: {leaked}")
    with capsys.disabled():
        print(
            f"\nacl put matrix: {checked} (user, key) pairs checked for {len(USERS)} users, "
            f"{checked - refused} allowed puts arrived, {refused} refused by the router"
        )
    assert failures == []


def test_the_driver_cannot_publish_joint_commands_only_the_ik_solver_can():
    assert "ik_solver/joint_command" not in may_put(user("robot-driver"))
    publishers = [u.name for u in USERS if "ik_solver/joint_command" in may_put(u)]
    assert publishers == ["ik-solver"]
    assert [u.name for u in USERS if "robot_driver/servo" in may_put(u)] == ["robot-driver"]


def test_every_user_is_sent_only_what_it_consumes(sessions, capsys):
    opened, sink = sessions
    inboxes = {name: Inbox() for name in opened}
    for u in USERS:
        # As the services do: the recorder and the tools subscribe to tmsbot/**, services to
        # each key (here: every key, to see which the router sends them).
        for key_expr in ["tmsbot/**"] if u.reads_all else [full(n) for n in NAMES]:
            opened[u.name].declare_subscriber(key_expr, inboxes[u.name])
    owner = {n: u for u in USERS for n in may_put(u)}
    # Declared publishers, as the services use: they send only where the router says a
    # subscriber is, so this also checks that the router tells them of tmsbot/**.
    publishers = {n: opened[owner[n].name].declare_publisher(full(n)) for n in NAMES}
    payload = b"receipt"
    missing = []
    for key_name in NAMES:
        expected = [u.name for u in USERS if receives(u, key_name)]
        deadline = time.monotonic() + 5
        key = full(key_name)

        def arrived(k, p, key=key):
            return (k, p) == (key, payload)

        while True:
            publishers[key_name].put(payload)
            if all(inboxes[n].wait(arrived, 0.05) for n in expected):
                break
            if time.monotonic() > deadline:
                missing.append(key_name)
                break
    # A fence every user is sent, after every put above: what was not there before it is not coming.
    fence = b"fence"
    for name, inbox in inboxes.items():
        assert put_until_seen(opened["sim"], inbox, full("sim/health"), fence), name
    checked = 0
    wrong = []
    for u in USERS:
        got = {k for k, p in inboxes[u.name].snapshot() if p == payload}
        for key_name in NAMES:
            if key_name in may_put(u):
                continue  # its own puts reach its own subscribers inside the session
            checked += 1
            if (full(key_name) in got) != receives(u, key_name):
                wrong.append(f"{u.name} {'got' if full(key_name) in got else 'missed'} {key_name}")
    with capsys.disabled():
        print(f"\nacl receive matrix: {checked} (user, key-it-does-not-put) pairs checked")
    assert missing == []
    assert wrong == []


def test_anyone_engages_the_estop_only_the_operator_releases(sessions, secured_router):
    opened, _ = sessions
    got = Inbox()
    opened["robot-driver"].declare_subscriber(full("operator/estop"), got)
    camera = opened["camera"]
    # A release by a non-operator: on operator/estop refused by zenoh, on its button by the relay.
    for _ in range(3):
        camera.put(full("operator/estop"), estop(False, "camera forges a release"))
        camera.put(full("camera/estop"), estop(False, "camera asks a release"))
    # An engage on its button is relayed (a new message, on operator/estop).
    engaged = lambda k, p: EStop.from_json(p).engaged  # noqa: E731
    assert put_until_seen(camera, got, full("camera/estop"), estop(True, "smoke"), 10, engaged)
    first = EStop.from_json(got.snapshot()[0][1])
    assert first.engaged and first.reason == "camera: smoke"
    # Released only by the operator; a camera release in between never arrives.
    camera.put(full("operator/estop"), estop(False, "camera again"))
    camera.put(full("camera/estop"), estop(False, "camera again"))
    release = estop(False, "operator releases")
    assert put_until_seen(opened["operator"], got, full("operator/estop"), release)
    messages = [EStop.from_json(p) for _, p in got.snapshot()]
    releases = [m.reason for m in messages if not m.engaged]
    assert releases == ["operator releases"]
    # The relay logs its refusal in the router's process, unordered with the operator's
    # release reaching the driver: wait for the line rather than read the log at once.
    assert wait_until(
        lambda: "release from camera refused" in secured_router.log.read_text(), 5.0
    ), secured_router.log.read_text()


def test_only_the_calibrator_answers_and_only_its_consumers_ask(sessions):
    opened, _ = sessions
    key = full("calibrator/result")

    def answer(text: bytes):
        return lambda query: query.reply(key, text)

    queryables = [
        opened["calibrator"].declare_queryable(key, answer(b"calibration")),
        opened["camera"].declare_queryable(key, answer(b"forged by camera")),
    ]

    def replies(name: str) -> list[bytes]:
        return [r.ok.payload.to_bytes() for r in opened[name].get(key, timeout=0.5) if r.ok]

    try:
        deadline = time.monotonic() + 10
        while not replies("head-tracker") and time.monotonic() < deadline:
            time.sleep(0.1)
        for asker in ("head-tracker", "motion-compensator"):
            assert replies(asker) == [b"calibration"], asker
        for asker in ("observer", "ik-solver", "robot-driver", "operator"):
            assert replies(asker) == [], asker
        # The camera's query never leaves it: only its own queryable (in its session) answers.
        assert replies("camera") == [b"forged by camera"]
    finally:
        for q in queryables:
            q.undeclare()
