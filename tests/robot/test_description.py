"""Tests for robot/description.py: example-robot-data's UR URDFs are found."""

import pytest

from tmsbot.robot.description import URDF_FILES, robots_dir, urdf_path


def test_every_models_urdf_is_installed():
    for model in URDF_FILES:
        path = urdf_path(model)
        assert path.is_file() and path.read_text().lstrip().startswith("<?xml")
        assert path.is_relative_to(robots_dir())


def test_unknown_model_names_the_known_ones():
    with pytest.raises(ValueError, match=r"model must be one of \['ur10', 'ur3', 'ur5'\]"):
        urdf_path("ur7")
