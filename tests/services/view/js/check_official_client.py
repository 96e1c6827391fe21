"""A manual check, kept out of the suite (it needs node and packages fetched once with network,
and under CI a skipped test fails): the official ``@foxglove/ws-protocol`` client, as Foxglove
Studio 1.x and Lichtblick use it, against ``tmsbot view`` with the simulator and the camera.

``ws_protocol_client.cjs`` offers ``foxglove.websocket.v1`` only, subscribes to every channel
and decodes every message (protobuf by protobufjs from the advertised descriptors, JSON); this
script runs the stack as tests/services/view/test_view.py does, checks what the client decoded
and prints one JSON object (exit 1 on a failed check)::

    npm install --prefix tests/services/view/js --no-package-lock   # once; node_modules/ is ignored
    .venv/bin/python tests/services/view/js/check_official_client.py
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

JS_DIR = Path(__file__).resolve().parent
sys.path[:0] = [str(JS_DIR.parent), str(JS_DIR.parents[2])]  # test_view, support

from test_view import (  # noqa: E402
    OWN_TOPICS,
    RIG,
    TIMEOUT_S,
    VIZ_TOPICS,
    running_view,
    safety_events,
    stop_view,
)


async def run_node(url: str, bus_port: int) -> dict:
    """The node client's summary, with the test's safety events on the bus meanwhile."""
    host, port = url.removeprefix("ws://").split(":")
    deadline = time.monotonic() + TIMEOUT_S
    while True:  # node gives up at once on a refused connection: wait for the view first
        try:
            _, writer = await asyncio.open_connection(host, int(port))
            writer.close()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"no view at {url}") from None
            await asyncio.sleep(0.1)
    stop = asyncio.Event()
    events = asyncio.create_task(safety_events(bus_port, stop))
    try:
        node = await asyncio.create_subprocess_exec(
            "node",
            str(JS_DIR / "ws_protocol_client.cjs"),
            url,
            str(TIMEOUT_S),
            *sorted(VIZ_TOPICS | OWN_TOPICS),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        out, err = await asyncio.wait_for(node.communicate(), TIMEOUT_S + 30)
    finally:
        stop.set()
        await events
    if node.returncode != 0:
        raise SystemExit(f"node client exit {node.returncode}: {out[-2000:]} {err[-2000:]}")
    return json.loads(out)


def failed_checks(result: dict, summary: dict) -> list[str]:
    """What the client should have decoded and did not (empty: all held)."""
    topics = result["topics"]
    depth = topics.get("/viz/depth", {}).get("sample", {})
    checks = {
        "offered and accepted foxglove.websocket.v1": result["subprotocol"]
        == "foxglove.websocket.v1",
        "served by our server": result["serverInfo"]["metadata"]["fg-library"] == "tmsbot-view",
        "every expected topic advertised": set(topics) >= VIZ_TOPICS | OWN_TOPICS,
        "every advertised topic decoded": all(t["count"] > 0 for t in topics.values()),
        "depth is 512x424 16UC1": [depth.get(k) for k in ("width", "height", "encoding")]
        == [512, 424, "16UC1"],
        "tf has transforms": "transforms" in topics.get("/viz/tf", {}).get("fields", []),
        "scene has entities": "entities" in topics.get("/viz/scene", {}).get("fields", []),
        "the safety event's detail": topics.get(f"tmsbot/{RIG}/supervisor/safety", {})
        .get("sample", {})
        .get("detail")
        == "a test's event",
        # "dropped": the probe that waited for the port, which sent no request.
        "one connection to our server": summary["connections"] == {"websocket_v1": 1, "dropped": 1},
    }
    return [name for name, held in checks.items() if not held]


def main() -> None:
    if shutil.which("node") is None or not (JS_DIR / "node_modules/@foxglove/ws-protocol").is_dir():
        raise SystemExit(f"needs node and: npm install --prefix {JS_DIR} --no-package-lock")
    with running_view() as (url, bus_port, view):
        result = asyncio.run(run_node(url, bus_port))
        summary = stop_view(view)
    versions = {
        name: json.loads((JS_DIR / "node_modules" / name / "package.json").read_text())["version"]
        for name in ("@foxglove/ws-protocol", "ws", "protobufjs")
    }
    versions["node"] = subprocess.run(
        ["node", "--version"], capture_output=True, text=True, check=True
    ).stdout.strip()
    failed = failed_checks(result, summary)
    print(
        json.dumps(
            {
                "check": "official_ws_protocol_client",
                "versions": versions,
                "subprotocol": result["subprotocol"],
                "decoded": {t: v["count"] for t, v in sorted(result["topics"].items())},
                "failed": failed,
            }
        )
    )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
