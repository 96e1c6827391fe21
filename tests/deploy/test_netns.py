"""Two hosts on one machine: the robot PC and the camera PC as network namespaces (as root).

``ip netns`` makes ``tmsbot-r<pid>`` (the router, the simulator, the robot driver) and
``tmsbot-c<pid>`` (the camera, and a probe standing for the head tracker and an observer),
joined by a veth pair (10.199.0.1 and .2): nothing is shared but that link. Everything runs on
the lab configs: TLS with mutual certificates from ``tmsbot certs``, user/password, the
generated access control. Frames cross twice (sim -> camera -> probe), a forged joint command
from the camera PC never arrives, and its e-stop button stops the driver on the robot PC.
Skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tmsbot.services.security.acl import Layout, client_config, router_config
from tmsbot.services.security.certs import Host, make_lab
from tmsbot.services.security.lab import new_passwords, write_json5, write_secrets

from support import REPO, tmsbot_command

pytestmark = [pytest.mark.slow, pytest.mark.e2e, pytest.mark.privileged]

ROBOT_IP, CAMERA_IP = "10.199.0.1", "10.199.0.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def _why_not() -> str | None:
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("openssl") is None:
        return "no openssl command for the certificates"
    probe = f"tmsbot-p{os.getpid()}"
    made = _ip("netns", "add", probe)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


@pytest.fixture
def namespaces():
    reason = _why_not()
    if reason:
        pytest.skip(reason)
    robot, camera = f"tmsbot-r{os.getpid()}", f"tmsbot-c{os.getpid()}"
    try:
        for ns in (robot, camera):
            assert _ip("netns", "add", ns).returncode == 0
        veth = _ip(
            "link",
            "add",
            "tmsr0",
            "netns",
            robot,
            "type",
            "veth",
            "peer",
            "name",
            "tmsc0",
            "netns",
            camera,
        )
        if veth.returncode != 0:
            pytest.skip(f"no veth pair: {veth.stderr.strip()}")
        for ns, dev, ip in ((robot, "tmsr0", ROBOT_IP), (camera, "tmsc0", CAMERA_IP)):
            assert _ip("-n", ns, "addr", "add", f"{ip}/24", "dev", dev).returncode == 0
            assert _ip("-n", ns, "link", "set", dev, "up").returncode == 0
            assert _ip("-n", ns, "link", "set", "lo", "up").returncode == 0
        yield robot, camera
    finally:
        for ns in (robot, camera):
            _ip("netns", "del", ns)


def test_the_secured_stack_across_two_namespaces(namespaces, processes, tmp_path):
    robot, camera = namespaces
    certs = tmp_path / "certs"
    make_lab(certs, [Host("robot-pc", ROBOT_IP), Host("camera-pc", CAMERA_IP)])
    passwords = new_passwords()
    write_secrets(tmp_path / "secrets", passwords)
    layout = Layout(
        router_address=ROBOT_IP,
        users_file=str(tmp_path / "secrets" / "users.txt"),
        certs_dir=str(certs),
    )
    router = write_json5(tmp_path / "router-tls.json5", router_config(layout, tls=True))
    clients = {
        host: write_json5(tmp_path / f"client-{host}.json5", client_config(layout, host))
        for host in ("robot-pc", "camera-pc")
    }
    logs = tmp_path / "logs"
    logs.mkdir()

    def run(ns: str, name: str, argv: list[str], user: str | None = None):
        env = {}
        if user:
            env = {"TMSBOT_BUS_USER": user, "TMSBOT_BUS_PASSWORD": passwords[user]}
        out = (logs / f"{name}.log").open("w")
        return processes.start(["ip", "netns", "exec", ns, *argv], env=env, stdout=out, cwd=REPO)

    run(robot, "router", [*tmsbot_command(), "router", "-c", str(router)])
    for service in ("sim", "robot-driver"):
        run(
            robot,
            service,
            [*tmsbot_command(), "run", service, "-c", str(clients["robot-pc"])],
            service,
        )
    run(
        camera,
        "camera",
        [*tmsbot_command(), "run", "camera", "-c", str(clients["camera-pc"])],
        "camera",
    )
    probe = processes.start(
        [
            "ip", "netns", "exec", camera, sys.executable,
            str(Path(__file__).with_name("netns_probe.py")),
            str(clients["camera-pc"]), str(tmp_path / "secrets" / "users.txt"),
            "--seconds", "150",
        ],
        stderr=subprocess.PIPE,
    )  # fmt: skip
    out, err = probe.communicate(timeout=200)
    assert probe.returncode == 0, err.decode()[-2000:]
    result = json.loads(out.decode().strip().splitlines()[-1])
    print(json.dumps(result))
    logs_text = {p.name: p.read_text()[-1500:] for p in logs.iterdir()}
    assert result["crossed"] == [
        "camera/depth",
        "sim/depth",
        "robot_driver/joint_state",
        "robot_driver/health",
    ], logs_text
    assert result["fence_arrived"] is True
    assert result["forged_joint_commands_arrived"] is False
    assert result["driver_stopped_for_estop"] is True, logs_text
    assert (
        "event=estop_relayed from=tmsbot/bench/head_tracker/estop"
        in (logs / "router.log").read_text()
    )
