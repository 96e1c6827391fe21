"""matsimnibs JSON and CSV: the shapes accepted and the ones refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tmsbot.services.navigator.target_formats import matsimnibs


def test_json_shapes(tmp_path, c3):
    for doc in (c3.tolist(), {"name": "C3", "matsimnibs": c3.tolist()},
                [{"name": "C3", "matsimnibs": c3.tolist()}]):  # fmt: skip
        (tmp_path / "t.json").write_text(json.dumps(doc))
        ((_, M),) = matsimnibs.read(tmp_path / "t.json")
        np.testing.assert_allclose(M, c3)


def test_refusals(tmp_path):
    (tmp_path / "t.json").write_text(json.dumps({"matsimnibs": [[1, 0, 0], [0, 1, 0]]}))
    with pytest.raises(ValueError, match=r"must be 4x4, got shape \(2, 3\)"):
        matsimnibs.read(tmp_path / "t.json")
    (tmp_path / "t.csv").write_text("name,a,b\nx,1,2\n")
    with pytest.raises(ValueError, match="header must be name,m00"):
        matsimnibs.read(tmp_path / "t.csv")
