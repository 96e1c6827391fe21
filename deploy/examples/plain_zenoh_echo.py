"""Read any tmsbot key with nothing but zenoh-python and json: no tmsbot import at all.

python plain_zenoh_echo.py tcp/127.0.0.1:7447 'tmsbot/bench/head_tracker/pose' [COUNT [ENV_FILE]]

The bus is secured by default: ENV_FILE is the read-only observer's login, made at the first
secured start (``~/.local/state/tmsbot/secrets/observer.env``: ``TMSBOT_BUS_USER=observer``,
``TMSBOT_BUS_PASSWORD=...``). The observer reads every key and may put none. Without ENV_FILE
the example joins an open bus (``tmsbot demo --open``, ``tmsbot up --open``).
"""

import json
import queue
import sys

import zenoh

endpoint, key_expr = sys.argv[1], sys.argv[2]
count = int(sys.argv[3]) if len(sys.argv) > 3 else 10

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
if len(sys.argv) > 4:
    with open(sys.argv[4]) as env_file:
        login = dict(line.strip().split("=", 1) for line in env_file if "=" in line)
    credentials = {"user": login["TMSBOT_BUS_USER"], "password": login["TMSBOT_BUS_PASSWORD"]}
    conf.insert_json5("transport/auth/usrpwd", json.dumps(credentials))

samples = queue.Queue()
with zenoh.open(conf) as session:
    # The callback runs on zenoh's thread: only hand the sample over.
    session.declare_subscriber(
        key_expr, lambda s: samples.put((str(s.key_expr), s.payload.to_bytes()))
    )
    for _ in range(count):
        key, payload = samples.get(timeout=30)
        message = json.loads(payload)
        header = message.get("header", {})
        print(
            json.dumps({"key": key, "stamp_ns": header.get("stamp_ns"), "fields": sorted(message)})
        )
