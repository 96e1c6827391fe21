"""How a process joins the bus: its settings and their translation into a zenoh config."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from tmsbot.schemas.keys import DEFAULT_RIG, FRAME_PAYLOAD_BYTES

#: The default one-machine bus: every process connects to a router on loopback.
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class BusSettings(BaseSettings):
    """How a process joins the bus (env prefix ``TMSBOT_BUS_``; lists as JSON)."""

    model_config = SettingsConfigDict(env_prefix="TMSBOT_BUS_", extra="forbid")

    rig: str = DEFAULT_RIG
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    #: A zenoh JSON5 config file; its settings apply, and only the fields above that are given
    #: explicitly (env vars, flags) override them.
    config_file: Path | None = None
    #: Username and password for zenoh's usrpwd authentication (secured deployments).
    user: str | None = None
    password: str | None = None
    #: A stamp may be ahead of this process's clock by this much (ms) before it is refused as
    #: from the future: stamps are wall-clock time of the machine that measured (every
    #: process of one machine shares the clock; across machines, NTP keeps them within ms).
    clock_skew_allowance_ms: float = Field(default=50.0, ge=0)
    #: This process is fed a recording (``tmsbot play`` republishes payloads as recorded):
    #: stamps older than their key's age bound and sequence numbers that go back (a file holds
    #: several runs of a publisher, a second pass starts again) are accepted. Future stamps,
    #: sizes and validation are still checked. Never set for a process that moves the arm.
    replay: bool = False


#: Largest message zenoh itself takes in (``transport/link/rx/max_message_size``), bytes: the
#: largest legal payload (a depth frame, ``FRAME_PAYLOAD_BYTES``) and a margin. A router or
#: peer drops a larger one while reassembling it off TCP, so an 8 MB payload is not forwarded
#: to every subscriber nor reassembled in each (zenoh's default is 1 GiB). Between processes
#: of one machine zenoh may hand a payload over in shared memory, where this bound does not
#: apply: the subscription's own size check then drops it, unparsed and uncopied.
MAX_MESSAGE_BYTES = FRAME_PAYLOAD_BYTES + 1024 * 1024
_DEFAULT_MAX_MESSAGE_BYTES = 1 << 30


def limit_message_size(conf: zenoh.Config) -> zenoh.Config:
    """Set zenoh's largest accepted message to :data:`MAX_MESSAGE_BYTES` unless the config
    already chose one (a config file that sets it decides)."""
    current = json.loads(conf.get_json("transport/link/rx/max_message_size"))
    if current == _DEFAULT_MAX_MESSAGE_BYTES:
        conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    return conf


#: See :func:`zenoh_config`; deploy/zenoh/peer.json5 says the same.
GOSSIP_AUTOCONNECT_STRATEGY = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """Translate settings into a ``zenoh.Config`` (config file first, then explicit fields)."""
    if settings.config_file:
        # The file decides; only fields given explicitly (env, flags) override it.
        conf = zenoh.Config.from_file(str(settings.config_file))
        given = settings.model_fields_set
    else:
        conf = zenoh.Config()
        given = {"mode", "multicast_scouting", "connect", "listen"}
    if "mode" in given:
        conf.insert_json5("mode", json.dumps(settings.mode))
    if "multicast_scouting" in given:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if "connect" in given and settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if "listen" in given and settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if not settings.config_file:
        # Peers that learn of each other by gossip dial one way only (the greater zenoh id
        # dials). Both dialing let a session whose lease expired on one side (a process
        # stalled past the 10 s lease) be merged into the stale transport on reconnect: in
        # the fault suite the ik-solver came back but never again received the compensator's
        # goals (zenoh issue eclipse-zenoh/zenoh#2806, open upstream).
        conf.insert_json5(
            "scouting/gossip/autoconnect_strategy", json.dumps(GOSSIP_AUTOCONNECT_STRATEGY)
        )
    if settings.user is not None:
        conf.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": settings.user, "password": settings.password or ""}),
        )
    return limit_message_size(conf)
