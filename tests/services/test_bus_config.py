"""Tests of services/bus_config.py: settings into a zenoh config, and the largest message
zenoh takes in (real sessions on loopback, multicast off)."""

import asyncio
import json

from tmsbot.schemas.keys import REGISTRY
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.bus_config import MAX_MESSAGE_BYTES, zenoh_config


def test_config_from_settings():
    conf = zenoh_config(BusSettings(mode="client", connect=["tcp/127.0.0.1:1"], listen=[]))
    assert '"client"' in conf.get_json("mode")
    assert "tcp/127.0.0.1:1" in conf.get_json("connect/endpoints")
    assert conf.get_json("scouting/multicast/enabled") == "false"
    # Gossiping peers dial one way only (eclipse-zenoh/zenoh#2806).
    strategy = json.loads(conf.get_json("scouting/gossip/autoconnect_strategy"))
    assert strategy == {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def test_zenoh_drops_messages_beyond_the_largest_legal_payload(listen_settings, connect_settings):
    """Our sessions (and the router) take in no message larger than MAX_MESSAGE_BYTES: an
    8 MB payload is dropped by zenoh while reassembled, and the link goes on carrying."""
    conf = zenoh_config(listen_settings)
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES
    assert max(spec.max_payload_bytes for spec in REGISTRY.values()) < MAX_MESSAGE_BYTES

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            seen: list[int] = []
            b.subscribe_raw("tmsbot/**", lambda k, p, t: seen.append(len(p)), in_loop=False)
            pub = a.publisher("camera/depth")
            await pub.wait_matched(5)
            key = b.key("camera/depth")

            def oversized() -> int:
                return b.counters.snapshot()["refused"].get(key, {}).get("oversized", 0)

            pub.put_raw(b"x" * 8_000_000)
            # A depth frame's key drops under congestion (CongestionControl.DROP): on a loaded
            # machine one of these was lost in transit, so each is sent until it arrives.
            for _ in range(50):
                pub.put_raw(b"x" * (MAX_MESSAGE_BYTES - 4096))
                await asyncio.sleep(0.1)
                if oversized():
                    break
            for _ in range(100):
                pub.put_raw(b"x" * 10)
                await asyncio.sleep(0.1)
                if 10 in seen:
                    break
            assert 8_000_000 not in seen and seen[-1] == 10, seen
            # What zenoh let through but the key does not allow: dropped unparsed, counted.
            assert oversized() >= 1

    asyncio.run(main())
