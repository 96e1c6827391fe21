"""Tests of schemas/keys.py: every key is a valid zenoh key, one producer per key."""

import json

import pytest
import zenoh

from tmsbot.schemas.keys import DEFAULT_RIG, REGISTRY, SERVICES, all_keys, key, spec_for_key


def test_every_key_is_a_valid_canonical_zenoh_key():
    for full in all_keys():
        assert str(zenoh.KeyExpr(full)) == full
        assert full == full.lower()
        assert full.startswith(f"tmsbot/{DEFAULT_RIG}/")
        assert "*" not in full and "$" not in full


def test_no_two_producers_share_a_key():
    keys = all_keys("rig2")
    assert len(keys) == len(set(keys))
    producers = {}
    for name, spec in REGISTRY.items():
        producers.setdefault(key(name), set()).add(spec.producer)
    assert all(len(p) == 1 for p in producers.values())


def test_producers_are_known_services_or_the_operator():
    for spec in REGISTRY.values():
        assert spec.producer in SERVICES or spec.producer == "operator", spec.name


def test_every_model_has_a_json_schema():
    for spec in REGISTRY.values():
        schema = spec.model.model_json_schema()
        json.dumps(schema)
        assert schema["type"] == "object"


def test_truth_keys_live_under_sim_truth():
    for name, spec in REGISTRY.items():
        assert (spec.kind == "truth") == name.startswith("sim/truth/")


def test_key_lookup_and_errors():
    assert key("head_tracker/pose", "lab1") == "tmsbot/lab1/head_tracker/pose"
    assert spec_for_key("tmsbot/lab1/head_tracker/pose").name == "head_tracker/pose"
    assert spec_for_key("tmsbot/lab1/nobody/nothing") is None
    assert spec_for_key("other/lab1/head_tracker/pose") is None
    with pytest.raises(ValueError, match="unknown key 'head/pose'"):
        key("head/pose")
    with pytest.raises(ValueError, match="rig must match"):
        key("head_tracker/pose", "Lab 1")
