"""Payload builders for the fault suite: malformed variants of real messages, re-stamped copies."""

from __future__ import annotations

import copy
import json

#: Every key a service subscribes to (and validates), with the subscribing services.
SUBSCRIBED = {
    "sim/depth": ["camera"],
    "sim/ir": ["camera"],
    "sim/joint_state": ["robot_driver"],
    "sim/safety": ["robot_driver"],
    "camera/depth": ["head_tracker"],
    "camera/intrinsics": ["head_tracker"],
    "head_tracker/pose": ["motion_compensator"],
    "calibrator/result": ["motion_compensator"],
    "calibrator/goal": ["ik_solver"],
    "motion_compensator/goal": ["ik_solver"],
    "robot_driver/coil_pose": ["motion_compensator"],
    "robot_driver/joint_state": ["ik_solver"],
    "ik_solver/joint_command": ["robot_driver"],
    "robot_driver/servo": ["sim"],
    "operator/request": ["motion_compensator", "robot_driver", "sim", "head_tracker", "calibrator"],
    "operator/estop": ["motion_compensator", "robot_driver"],
}


def _numbers(obj, path=()):
    """Paths of lists of numbers in a JSON object (the header left out)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k != "header":
                yield from _numbers(v, (*path, k))
    elif isinstance(obj, list) and obj and all(isinstance(x, (int, float)) for x in obj):
        if not all(isinstance(x, bool) for x in obj):
            yield path
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, (*path, i))


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


def _find_key(obj, name, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == name:
                return (*path, k)
            found = _find_key(v, name, (*path, k))
            if found:
                return found
    return None


def malformed(template: bytes) -> dict[str, bytes]:
    """Invalid variants of one valid message: every one of them must be refused."""
    out = {
        "wrong_json": b'{"header": {"stamp_ns": 1, ',
        "wrong_schema": b'{"header": 7, "unexpected": [1, 2, 3]}',
        "not_an_object": b"[1, 2, 3]",
    }
    obj = json.loads(template)
    paths = list(_numbers(obj))
    if paths:
        for name, value in (("nan", float("nan")), ("inf", float("inf"))):
            bad = copy.deepcopy(obj)
            _get(bad, paths[0])[0] = value
            out[name] = json.dumps(bad).encode()
        bad = copy.deepcopy(obj)
        _get(bad, paths[0]).pop()
        out["wrong_length"] = json.dumps(bad).encode()
    q = _find_key(obj, "orientation_xyzw")
    if q:
        bad = copy.deepcopy(obj)
        _get(bad, q[:-1])[q[-1]] = [x * 1.5 + 0.1 for x in _get(obj, q)]
        out["non_unit_quaternion"] = json.dumps(bad).encode()
    if isinstance(obj.get("data"), str):  # bulk frames: the pixels cut short
        bad = copy.deepcopy(obj)
        bad["data"] = bad["data"][: len(bad["data"]) // 2 // 4 * 4]
        out["wrong_length"] = json.dumps(bad).encode()
    if "header" in obj:
        bad = copy.deepcopy(obj)
        bad["header"]["stamp_ns"] = -5
        out["negative_stamp"] = json.dumps(bad).encode()
    return out


def oversized(template: bytes, size_bytes: int = 20_000_000) -> bytes:
    """A syntactically valid JSON message padded with an unknown 20 MB field."""
    obj = json.loads(template)
    obj["padding"] = "x" * size_bytes
    return json.dumps(obj).encode()


def restamped(template: bytes, stamp_ns: int | None = None, **header) -> bytes:
    """A copy of a real message with header fields replaced."""
    obj = json.loads(template)
    if stamp_ns is not None:
        obj["header"]["stamp_ns"] = stamp_ns
        if obj["header"].get("source_stamp_ns"):
            obj["header"]["source_stamp_ns"] = stamp_ns
    obj["header"].update(header)
    return json.dumps(obj).encode()
