"""The zenoh configurations in deploy/zenoh load in eclipse-zenoh and say what they promise."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from tmsbot.schemas.keys import REGISTRY

from support import REPO

ZENOH = REPO / "deploy" / "zenoh"


def _get(path: Path, key: str):
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


@pytest.mark.parametrize(
    "name",
    ["peer.json5", "router.json5", "client.json5", "secured/router.json5", "secured/client.json5"],
)
def test_config_loads_with_multicast_off(name: str):
    path = ZENOH / name
    assert _get(path, "scouting/multicast/enabled") is False


def test_peer_config_connects_to_the_local_router():
    assert _get(ZENOH / "peer.json5", "mode") == "peer"
    assert _get(ZENOH / "peer.json5", "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    strategy = _get(ZENOH / "peer.json5", "scouting/gossip/autoconnect_strategy")
    assert strategy == {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def test_modes():
    assert _get(ZENOH / "router.json5", "mode") == "router"
    assert _get(ZENOH / "client.json5", "mode") == "client"
    assert _get(ZENOH / "secured/router.json5", "mode") == "router"


def test_secured_dictionary_holds_every_user_the_rules_name():
    path = ZENOH / "secured" / "router.json5"
    dictionary = REPO / _get(path, "transport/auth/usrpwd/dictionary_file")
    users = dict(line.split(":", 1) for line in dictionary.read_text().splitlines() if line)
    subjects = _get(path, "access_control/subjects")
    named = {u for s in subjects for u in (s.get("usernames") or [])}
    assert named == {"ik-solver", "robot-driver"}
    assert named <= set(users)


def test_secured_bus_rule_covers_every_registry_key_but_joint_commands():
    """Default deny: a registry key no allow rule includes would be silently dropped."""
    rules = {r["id"]: r for r in _get(ZENOH / "secured" / "router.json5", "access_control/rules")}
    open_keys = [zenoh.KeyExpr(k) for k in rules["bus"]["key_exprs"]]
    for name in REGISTRY:
        full = zenoh.KeyExpr(f"tmsbot/bench/{name}")
        covered = any(k.includes(full) for k in open_keys)
        assert covered is (name != "ik_solver/joint_command"), name
