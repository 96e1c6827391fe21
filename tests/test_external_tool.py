"""The README's promise: an external tool reads the bus with plain zenoh-python and json, on the
secured bus (the default of ``tmsbot demo`` and ``tmsbot up``) as the read-only observer."""

import asyncio
import json
import socket
import subprocess
import sys
import time

from tmsbot.schemas import Pose, Target
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.security.acl import Layout, router_config
from tmsbot.services.security.lab import lab_passwords, write_json5

from support import REPO, wait_until

EXAMPLE = REPO / "deploy" / "examples" / "plain_zenoh_echo.py"


def test_plain_zenoh_example_reads_a_tmsbot_key_as_the_observer(tmp_path, port, processes):
    imports = [
        line for line in EXAMPLE.read_text().splitlines() if line.startswith(("import", "from"))
    ]
    assert imports == ["import json", "import queue", "import sys", "import zenoh"]
    # The secured bus as a first start makes it: passwords in the state folder, the router's
    # generated config.
    passwords, users_file = lab_passwords(tmp_path / "state" / "secrets")
    config = write_json5(
        tmp_path / "router.json5",
        router_config(Layout(port=port, users_file=str(users_file)), tls=False),
    )
    processes.tmsbot("router", "-c", str(config), stdout=(tmp_path / "router.log").open("w"))

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15), (tmp_path / "router.log").read_text()
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = BusSettings(
        mode="client",
        connect=[endpoint],
        listen=[],
        multicast_scouting=False,
        user="motion-compensator",
        password=passwords["motion-compensator"],
    )
    observer_env = users_file.parent / "observer.env"

    async def main():
        async with Bus(settings, "motion-compensator") as bus:
            pub = bus.publisher("motion_compensator/target")
            # Without the observer's login the router lets it in nowhere.
            refused = processes.start(
                [sys.executable, str(EXAMPLE), endpoint, pub.key_expr, "1"],
                stderr=subprocess.PIPE,
            )
            proc = processes.start(
                [sys.executable, str(EXAMPLE), endpoint, pub.key_expr, "3", str(observer_env)],
                stderr=subprocess.PIPE,
            )
            deadline = time.monotonic() + 20
            while proc.poll() is None and time.monotonic() < deadline:
                pub.put(
                    Target(
                        header=pub.header(time.time_ns(), "head"),
                        T_head_coil=Pose(position_m=(0, 0, 0.1), orientation_xyzw=(0, 0, 0, 1)),
                    )
                )
                await asyncio.sleep(0.1)
            out, err = proc.communicate(timeout=5)
            assert proc.returncode == 0, err.decode()
            lines = [json.loads(line) for line in out.decode().splitlines()]
            assert len(lines) == 3
            assert lines[0]["key"] == pub.key_expr
            assert lines[0]["fields"] == ["T_head_coil", "header", "name"]
            _, refused_err = refused.communicate(timeout=30)
            assert refused.returncode != 0 and b"ZError" in refused_err, refused_err[-500:]

    asyncio.run(main())
