"""RTDE's wire format as a Universal Robots controller speaks it: package types, the output and
input variables and their types, the controller's state values and the package framing.

As Universal Robots documents it: request protocol version ``V``, controller version ``v``,
output set-up ``O`` (frequency + variable names; types or ``NOT_FOUND``), input set-up ``I``
(types or ``IN_USE`` when another client holds a register), start ``S``, pause ``P``, data
packages ``U`` both ways, big-endian. The servers of ``sim.ur_servers`` speak it; the
controller of ``sim.ur_controller`` fills the variables.
"""

from __future__ import annotations

import re
import socket
import struct
from dataclasses import dataclass

import numpy as np

# RTDE package types (UR's RTDE guide).
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_VECTOR6D = (
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_qdd",
    "actual_current",
    "actual_moment",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "joint_temperatures",
    "actual_joint_voltage",
    "ft_raw_wrench",
    "payload_inertia",
    "actual_current_window",
    "actual_current_as_torque",
    "joint_position_deviation_ratio",
)
_VECTOR3D = (
    "actual_tool_accelerometer",
    "payload_cog",
    "elbow_position",
    "elbow_velocity",
)
_DOUBLE = (
    "timestamp",
    "actual_execution_time",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "payload",
    "tool_analog_input0",
    "tool_analog_input1",
    "tool_output_voltage",
    "tool_output_current",
    "tool_temperature",
    "tcp_force_scalar",
)
_UINT32 = (
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
    "output_bit_registers0_to_31",
    "output_bit_registers32_to_63",
    "input_bit_registers0_to_31",
    "input_bit_registers32_to_63",
    "analog_io_types",
    "tool_analog_input_types",
)
OUTPUT_TYPES: dict[str, str] = (
    {name: "VECTOR6D" for name in _VECTOR6D}
    | {name: "VECTOR3D" for name in _VECTOR3D}
    | {name: "DOUBLE" for name in _DOUBLE}
    | {name: "UINT32" for name in _UINT32}
    | {
        "actual_digital_input_bits": "UINT64",
        "actual_digital_output_bits": "UINT64",
        "robot_mode": "INT32",
        "safety_mode": "INT32",
        "tool_mode": "UINT8",
        "joint_mode": "VECTOR6INT32",
    }
)
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
REGISTER = re.compile(r"(input|output)_(int|double)_register_(\d+)$")
N_REGISTERS = 48

# runtime_state, robot_mode, safety_mode values (UR's RTDE guide).
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
JOINT_MODE_RUNNING = 253
#: safety_status_bits: bit 0 normal mode, bit 2 protective stopped.
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE = 1 << 0, 1 << 2


def output_type(name: str) -> str | None:
    """RTDE type of an output variable the emulator serves, or None (``NOT_FOUND``)."""
    if (m := REGISTER.match(name)) and int(m.group(3)) < N_REGISTERS:
        return "INT32" if m.group(2) == "int" else "DOUBLE"
    return OUTPUT_TYPES.get(name)


def input_type(name: str) -> str | None:
    """RTDE type of an input variable a client may set, or None (``NOT_FOUND``)."""
    if (m := REGISTER.match(name)) and m.group(1) == "input" and int(m.group(3)) < N_REGISTERS:
        return "INT32" if m.group(2) == "int" else "DOUBLE"
    return INPUT_TYPES.get(name)


def ur_pose(T: np.ndarray) -> list[float]:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector rad) of a (4, 4) transform."""
    from scipy.spatial.transform import Rotation

    return [*T[:3, 3].tolist(), *Rotation.from_matrix(T[:3, :3]).as_rotvec().tolist()]


def recv_exact(conn: socket.socket, n: int) -> bytes:
    """Exactly ``n`` bytes from ``conn``; ConnectionError when the peer closes first."""
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("peer closed")
        data += chunk
    return data


def package(kind: int, payload: bytes) -> bytes:
    """One RTDE package: its big-endian header (size, type) and ``payload``."""
    return struct.pack(">HB", 3 + len(payload), kind) + payload


@dataclass
class Recipe:
    """A client's output or input recipe: variable names and their RTDE types."""

    names: list[str]
    types: list[str]

    @property
    def fmt(self) -> str:
        return ">" + "".join(FORMATS[t] for t in self.types)
