"""The README's promise: an external tool reads the bus with plain zenoh-python and json."""

import asyncio
import json
import subprocess
import sys
import time

from tmsbot.schemas import Pose, Target
from tmsbot.services.bus import Bus

from support import REPO

EXAMPLE = REPO / "deploy" / "examples" / "plain_zenoh_echo.py"


def test_plain_zenoh_example_reads_a_tmsbot_key(listen_settings, port, processes):
    imports = [
        line for line in EXAMPLE.read_text().splitlines() if line.startswith(("import", "from"))
    ]
    assert imports == ["import json", "import queue", "import sys", "import zenoh"]

    async def main():
        async with Bus(listen_settings, "test") as bus:
            pub = bus.publisher("motion_compensator/target")
            proc = processes.start(
                [sys.executable, str(EXAMPLE), f"tcp/127.0.0.1:{port}", pub.key_expr, "3"],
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

    asyncio.run(main())
