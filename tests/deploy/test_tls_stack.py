"""TLS where the stack file asks (``[stack] tls = true``): the secured stack on mutual TLS.

The wiring (services/security/lab.py ``secure_demo_stack``): the router listens on TLS on
loopback, the certificates are made once in the state folder and kept, and every process
presents its user's host's certificate (the camera's the camera PC's), since the router's
access control binds each user to its host's name. Then a real ``tmsbot up`` of that stack file
(router, camera, stimulator): both services' heartbeats reach an observer on TLS, which they
could not if either presented the wrong host's certificate (default deny), and a client
without TLS gets no session. Skipped without openssl (a skip fails under CI).
"""

from __future__ import annotations

import json
import shutil
import stat
import textwrap
import threading

import pytest
import zenoh

from tmsbot.services.demo.run import DemoOptions, demo_stack
from tmsbot.services.security.lab import ONE_MACHINE_HOSTS, read_passwords, secure_demo_stack

from support import free_port, tmsbot_command, wait_until

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the certs")


def _tls_stack(tmp_path, port: int):
    stack = demo_stack(DemoOptions(out=tmp_path / "run"), port)
    stack.stack.tls = True
    operator = secure_demo_stack(stack, tmp_path / "run", port, tmp_path / "secrets",
                                 tmp_path / "certs")  # fmt: skip
    return stack, operator


def _tls_of(config_file: str) -> dict:
    return json.loads(open(config_file).read())["transport"]["link"]["tls"]


def test_each_process_presents_its_hosts_certificate(tmp_path):
    port = free_port()
    stack, operator = _tls_stack(tmp_path, port)
    certs = (tmp_path / "certs").resolve()
    router = json.loads((tmp_path / "run" / "zenoh" / "router.json5").read_text())
    assert router["listen"]["endpoints"] == [f"tls/127.0.0.1:{port}"]
    assert router["transport"]["link"]["tls"]["listen_certificate"] == f"{certs}/robot-pc.pem"
    subjects = {s["id"]: s for s in router["access_control"]["subjects"]}
    assert subjects["camera"]["cert_common_names"] == ["camera-pc"]
    env = stack.stack.env
    assert json.loads(env["TMSBOT_BUS_CONNECT"]) == [f"tls/127.0.0.1:{port}"]
    assert _tls_of(env["TMSBOT_BUS_CONFIG_FILE"])["connect_certificate"] == f"{certs}/robot-pc.pem"
    by_name = {spec.name: spec for spec in stack.process}
    assert by_name["router"].command[-2:] == ["-l", f"tls/127.0.0.1:{port}"]
    for name, host in (("camera", "camera-pc"), ("head-tracker", "camera-pc")):
        config = by_name[name].env["TMSBOT_BUS_CONFIG_FILE"]
        assert _tls_of(config)["connect_certificate"] == f"{certs}/{host}.pem", name
    for name in ("sim", "motion-compensator", "robot-driver", "recorder"):
        assert "TMSBOT_BUS_CONFIG_FILE" not in by_name[name].env, name  # the stack's: robot PC
    assert operator["connect"] == [f"tls/127.0.0.1:{port}"]
    for host in ONE_MACHINE_HOSTS:
        assert stat.S_IMODE((certs / f"{host}.key").stat().st_mode) == 0o600
    # Made once, then kept: a second start uses the same CA.
    ca = (certs / "ca.pem").read_bytes()
    _tls_stack(tmp_path, port)
    assert (certs / "ca.pem").read_bytes() == ca


STACK = """
    [stack]
    rig = "bench"
    stop_timeout_s = 5.0
    tls = true

    [[process]]
    name = "router"
    command = "tmsbot router -l tcp/127.0.0.1:{port}"
    ready_tcp = "127.0.0.1:{port}"

    [[process]]
    name = "camera"
    command = "tmsbot run camera"
    depends_on = ["router"]

    [[process]]
    name = "stimulator"
    command = "tmsbot run stimulator"
    depends_on = ["router"]
"""


@pytest.mark.slow
def test_tmsbot_up_runs_the_stack_on_tls(tmp_path, processes):
    port = free_port()
    stack_file = tmp_path / "stack.toml"
    stack_file.write_text(textwrap.dedent(STACK.format(port=port)))
    state = tmp_path / "state"
    up = processes.start(
        [*tmsbot_command(), "up", "--stack", str(stack_file), "--log-dir", str(tmp_path / "logs")],
        env={"TMSBOT_STATE_DIR": str(state)},
        stdout=(tmp_path / "up.log").open("w"),
    )
    zdir = state / "up" / "zenoh"
    assert wait_until(lambda: (zdir / "client.json5").exists(), 30), "no secured configs"
    passwords = read_passwords(state / "secrets" / "users.txt")
    conf = zenoh.Config.from_file(str(zdir / "client.json5"))
    observer = {"user": "observer", "password": passwords["observer"]}
    conf.insert_json5("transport/auth/usrpwd", json.dumps(observer))
    heard: set[str] = set()
    lock = threading.Lock()

    def on_health(sample) -> None:
        with lock:
            heard.add(str(sample.key_expr).split("/")[2])

    session = None
    try:
        assert wait_until(lambda: _opens(conf), 30), "no TLS session with the router"
        session = zenoh.open(conf)
        session.declare_subscriber("tmsbot/bench/*/health", on_health)
        assert wait_until(lambda: heard >= {"camera", "stimulator"}, 60), heard
        # The same router without TLS: no session, whatever the password.
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        plain.insert_json5("connect/timeout_ms", "2000")
        plain.insert_json5("scouting/multicast/enabled", "false")
        plain.insert_json5("transport/auth/usrpwd", json.dumps(observer))
        with pytest.raises(zenoh.ZError):
            zenoh.open(plain)
    finally:
        if session is not None:
            session.close()
        up.terminate()
        up.wait(timeout=30)


def _opens(conf: zenoh.Config) -> bool:
    try:
        zenoh.open(conf).close()
        return True
    except zenoh.ZError:
        return False
