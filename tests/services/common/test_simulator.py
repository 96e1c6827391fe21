"""Tests for services/common/simulator.py: the simulator looked up by name, or said missing."""

import pytest

from tmsbot.services.common.simulator import SimulatorMissingError, simulator_attr


def test_a_simulator_function_is_found_by_name():
    head_mesh = simulator_attr("head_model", "head_mesh")
    vertices, faces = head_mesh(1)
    assert vertices.shape[1] == 3 and faces.shape[1] == 3


def test_a_missing_module_is_said_missing_and_a_wrong_name_is_an_error():
    with pytest.raises(SimulatorMissingError, match=r"tmsbot\.sim\.no_such_module cannot be"):
        simulator_attr("no_such_module", "x")
    with pytest.raises(AttributeError, match="no_such_function"):
        simulator_attr("head_model", "no_such_function")
