"""SimNIBS session .mat: the layout SimNIBS's own reader walks, and a centre-only position."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from tmsbot.services.navigator.target_formats import simnibs_mat


def test_layout_is_the_one_simnibs_reads(tmp_path, c3):
    path = simnibs_mat.write(tmp_path / "simnibs_simulation_0001.mat", [("C3", c3)])
    mat = scipy.io.loadmat(str(path))
    # sim_struct.SESSION.read_mat_struct / TMSLIST.read_mat_struct / POSITION.read_mat_struct
    (PL,) = list(mat["poslist"][0])
    assert PL["type"][0] == "TMSLIST"
    (pos,) = list(PL[0][0]["pos"][0])
    np.testing.assert_allclose(np.array(pos["matsimnibs"].tolist()), c3)


def test_position_without_matsimnibs_is_refused(tmp_path):
    pos = np.empty((1,), dtype=simnibs_mat._POS_DTYPE)
    pos[0] = ("POSITION", "C3", "", [], 1e6, "", [10.0, 20.0, 30.0], [10.0, 0.0, 30.0], 4.0)
    mat = {"type": "SESSION", "poslist": [{"type": "TMSLIST", "fnamecoil": "", "pos": pos}]}
    scipy.io.savemat(str(tmp_path / "s.mat"), mat)
    with pytest.raises(ValueError, match="no matsimnibs.*centre/pos_ydir"):
        simnibs_mat.read(tmp_path / "s.mat")


def test_not_a_session(tmp_path):
    scipy.io.savemat(str(tmp_path / "x.mat"), {"a": 1})
    with pytest.raises(ValueError, match="not a SimNIBS session"):
        simnibs_mat.read(tmp_path / "x.mat")
