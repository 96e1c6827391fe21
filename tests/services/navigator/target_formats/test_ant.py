"""ANT .mrk: the fields SimNIBS asserts are refused with a reason when they differ."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tmsbot.services.navigator.target_formats import ant


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("PositionalUnit", "m", "PositionalUnit 'm'; mm wanted"),
        ("CoordinateSystem", "MNI", "only ASSOCIATED_IMAGE"),
        ("CoilAxesConvention", "ant", "only 'simnibs'"),
    ],
)
def test_refusals(tmp_path, c3, field, value, match):
    path = ant.write(tmp_path / "t.mrk", [("C3", c3)])
    doc = json.loads(path.read_text())
    doc["TargetMarkers"][0]["CoilTarget"][field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=match):
        ant.read(path)


def test_non_coil_markers_are_skipped(tmp_path, c3):
    path = ant.write(tmp_path / "t.mrk", [("C3", c3)])
    doc = json.loads(path.read_text())
    doc["TargetMarkers"].insert(0, {"Landmark": {"Name": "nasion"}})
    path.write_text(json.dumps(doc))
    ((name, M),) = ant.read(path)
    assert name == "C3"
    np.testing.assert_allclose(M, c3)
