"""The secured bus (deploy/zenoh/secured): zenoh's usrpwd + access_control refuse, not our code.

A router process runs the shipped config (dictionary path made absolute, port made free); every
other session is a client with its own credentials, on raw zenoh sessions (no tmsbot logic in
the way): only the ik-solver user's joint commands reach the robot-driver user's subscriber.
"""

from __future__ import annotations

import queue
import socket

import pytest
import zenoh

from tmsbot.services.bus import BusSettings, zenoh_config

from support import REPO, wait_until

SECURED = REPO / "deploy" / "zenoh" / "secured"
JOINT = "tmsbot/bench/ik_solver/joint_command"


def _users() -> dict[str, str]:
    lines = (SECURED / "users.txt").read_text().splitlines()
    return dict(line.split(":", 1) for line in lines if line)


@pytest.fixture
def secured_router(processes, port, tmp_path) -> int:
    text = (SECURED / "router.json5").read_text()
    text = text.replace('"deploy/zenoh/secured/users.txt"', f'"{SECURED / "users.txt"}"')
    config = tmp_path / "router.json5"
    config.write_text(text)
    processes.tmsbot("router", "-c", str(config), "-l", f"tcp/127.0.0.1:{port}")

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15), "secured router did not start"
    return port


def _session(port: int, user: str | None, password: str | None) -> zenoh.Session:
    settings = BusSettings(
        mode="client",
        connect=[f"tcp/127.0.0.1:{port}"],
        listen=[],
        multicast_scouting=False,
        user=user,
        password=password,
    )
    return zenoh.open(zenoh_config(settings))


@pytest.mark.parametrize(
    ("user", "password"),
    [("ik-solver", "wrong-password"), ("intruder", "whatever"), (None, None)],
)
def test_wrong_or_missing_credentials_cannot_open_a_session(secured_router, user, password):
    with pytest.raises(zenoh.ZError):
        _session(secured_router, user, password)


def test_only_the_ik_solver_user_reaches_the_robot_driver(secured_router):
    users = _users()
    got: queue.Queue = queue.Queue()
    recorded: queue.Queue = queue.Queue()
    with (
        _session(secured_router, "robot-driver", users["robot-driver"]) as driver,
        _session(secured_router, "recorder", users["recorder"]) as recorder,
        _session(secured_router, "ik-solver", users["ik-solver"]) as solver,
        _session(secured_router, "operator", users["operator"]) as operator,
    ):
        driver.declare_subscriber(
            "tmsbot/bench/**", lambda s: got.put((str(s.key_expr), s.payload.to_bytes()))
        )
        recorder.declare_subscriber("tmsbot/**", lambda s: recorded.put(str(s.key_expr)))

        # The ik-solver user's commands arrive (retry until the routes are in place).
        def arrived() -> bool:
            solver.put(JOINT, b"ik-solver")
            try:
                return got.get(timeout=0.1) == (JOINT, b"ik-solver")
            except queue.Empty:
                return False

        assert wait_until(arrived, 10)
        # The operator's session works (a put it may make arrives)...
        assert wait_until(lambda: _put_arrives(operator, "tmsbot/bench/operator/estop", got), 10)
        _drain(got)
        # ...but its joint commands, direct or through a wildcard key, never do.
        for key_expr in (JOINT, "tmsbot/bench/ik_solver/*", "tmsbot/**"):
            for _ in range(10):
                operator.put(key_expr, b"operator")
        solver.put(JOINT, b"ik-solver again")  # a marker that arrives after them
        seen = _collect(got, until=(JOINT, b"ik-solver again"))
        assert [p for _, p in seen if p == b"operator"] == []
        assert seen[-1] == (JOINT, b"ik-solver again")
        # Only the driver receives joint commands: the recorder's tmsbot/** gets everything else.
        recorded_keys = set(_collect_all(recorded))
        assert "tmsbot/bench/operator/estop" in recorded_keys
        assert JOINT not in recorded_keys


def _put_arrives(session: zenoh.Session, key_expr: str, got: queue.Queue) -> bool:
    session.put(key_expr, b"probe")
    try:
        return got.get(timeout=0.1)[0] == key_expr
    except queue.Empty:
        return False


def _drain(q: queue.Queue) -> None:
    wait_until(lambda: False, 0.3)
    while not q.empty():
        q.get_nowait()


def _collect(q: queue.Queue, until: tuple[str, bytes], timeout_s: float = 5.0) -> list:
    seen = []
    while True:
        item = q.get(timeout=timeout_s)
        seen.append(item)
        if item == until:
            return seen


def _collect_all(q: queue.Queue) -> list:
    wait_until(lambda: False, 0.3)
    items = []
    while not q.empty():
        items.append(q.get_nowait())
    return items
