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


@pytest.mark.slow
def test_an_unauthorised_joint_command_does_not_move_the_simulated_arm(
    secured_router, processes, tmp_path
):
    """The simulator and the driver on the secured bus: the operator user's joint commands are
    dropped by zenoh, so the arm stays; the same command from the ik-solver user moves it."""
    import json
    import time

    import numpy as np

    from tmsbot.schemas import Header, JointCommand, JointState
    from tmsbot.sim.world import Q_HOME

    users = _users()
    endpoint = f"tcp/127.0.0.1:{secured_router}"
    for service in ("sim", "robot-driver"):
        processes.tmsbot(
            "run",
            service,
            env={
                "TMSBOT_BUS_MODE": "client",
                "TMSBOT_BUS_CONNECT": json.dumps([endpoint]),
                "TMSBOT_BUS_LISTEN": "[]",
                "TMSBOT_BUS_USER": service,
                "TMSBOT_BUS_PASSWORD": users[service],
            },
        )
    states: queue.Queue = queue.Queue()
    q_goal = Q_HOME + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1])

    def command(seq: int) -> bytes:
        return JointCommand(
            header=Header(stamp_ns=time.time_ns(), seq=seq, frame_id="joints"),
            status="ok",
            position_rad=tuple(float(x) for x in q_goal),
        ).to_json()

    def newest_q() -> np.ndarray:
        q = None
        while not states.empty():
            q = states.get_nowait()
        return q

    with (
        _session(secured_router, "recorder", users["recorder"]) as watcher,
        _session(secured_router, "operator", users["operator"]) as operator,
        _session(secured_router, "ik-solver", users["ik-solver"]) as solver,
    ):
        watcher.declare_subscriber(
            "tmsbot/bench/robot_driver/joint_state",
            lambda s: states.put(
                np.asarray(JointState.from_json(s.payload.to_bytes()).position_rad)
            ),
        )
        assert wait_until(lambda: not states.empty(), 40), "the driver never reported the arm"
        # Two seconds of valid joint commands from a user the rules do not allow.
        deadline = time.monotonic() + 2.0
        seq = 0
        while time.monotonic() < deadline:
            operator.put(JOINT, command(seq))
            seq += 1
            time.sleep(0.03)
        np.testing.assert_allclose(newest_q(), Q_HOME, atol=1e-6)
        # The same commands from the ik-solver user move the arm to the goal.
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            solver.put(JOINT, command(seq))
            seq += 1
            time.sleep(0.03)
        np.testing.assert_allclose(newest_q(), q_goal, atol=1e-3)
