"""Shared pieces of the navigator's tests: the library head in a known MRI world, the C3
target the fixtures hold, the fixtures' folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tmsbot.schemas.geometry import invert
from tmsbot.services.navigator.head_model import ScalpSurface
from tmsbot.sim.head_library import head_shape
from tmsbot.sim.mri_phantom import default_T_mri_head, head_in_mri_mm

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="session")
def scalp() -> ScalpSurface:
    """sim.head_library's 'average' head in sim.mri_phantom's default MRI world (RAS, mm)."""
    h = head_shape("average")
    return ScalpSurface(head_in_mri_mm(h, invert(default_T_mri_head())), h.triangles, "average")


@pytest.fixture(scope="session")
def c3() -> np.ndarray:
    """The C3 matsimnibs every target fixture encodes (fixtures/expected_c3.json)."""
    return np.array(json.loads((FIXTURES / "expected_c3.json").read_text())["matsimnibs"])
