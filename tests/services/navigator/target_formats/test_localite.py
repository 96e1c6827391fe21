"""Localite XML: LPS and RAS files, the coil-axes permutation, untracked trigger markers."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from tmsbot.services.navigator.target_formats import localite


def _raw(path) -> np.ndarray:
    m = ET.parse(path).getroot().find(".//Matrix4D")
    return np.array([[float(m.get(f"data{i}{j}")) for j in range(4)] for i in range(4)])


def test_lps_and_ras_files_hold_the_same_pose(tmp_path, c3):
    ras = localite.write(tmp_path / "InstrumentMarker_ras.xml", [("C3", c3)], "RAS")
    lps = localite.write(tmp_path / "InstrumentMarker_lps.xml", [("C3", c3)], "LPS")
    # LPS negates x and y of the position and of every axis.
    np.testing.assert_allclose(_raw(lps), np.diag([-1.0, -1.0, 1.0, 1.0]) @ _raw(ras), atol=1e-14)
    # Localite's x axis is SimNIBS's z (into the head), its y is SimNIBS's -y.
    np.testing.assert_allclose(_raw(ras)[:3, 0], c3[:3, 2], atol=1e-14)
    np.testing.assert_allclose(_raw(ras)[:3, 1], -c3[:3, 1], atol=1e-14)
    for path in (ras, lps):
        ((name, M),) = localite.read(path)
        assert name == "C3"
        np.testing.assert_allclose(M, c3, atol=1e-12)


def test_trigger_markers_skip_the_untracked_coil(tmp_path, c3):
    im = c3 @ localite.SIMNIBS2LOCALITE

    def cells(A: np.ndarray) -> str:
        return " ".join(f'data{i}{j}="{float(A[i, j])!r}"' for i in range(4) for j in range(4))

    tracked = f'<TriggerMarker description="p1"><Matrix4D {cells(im)}/></TriggerMarker>'
    untracked = f'<TriggerMarker description="p2"><Matrix4D {cells(localite.UNTRACKED)}/>'
    (tmp_path / "TriggerMarkers_Coil0_20261224.xml").write_text(
        '<?xml version="1.0"?>\n<TriggerMarkerList coordinateSpace="RAS">\n'
        f"{tracked}\n{untracked}</TriggerMarker>\n</TriggerMarkerList>\n"
    )
    out = localite.read(tmp_path / "TriggerMarkers_Coil0_20261224.xml")
    assert [n for n, _ in out] == ["p1"]
    np.testing.assert_allclose(out[0][1], c3, atol=1e-12)


def test_refusals(tmp_path):
    (tmp_path / "a.xml").write_text('<InstrumentMarkerList coordinateSpace="MNI"/>')
    with pytest.raises(ValueError, match="coordinateSpace 'MNI'"):
        localite.read(tmp_path / "a.xml")
    with pytest.raises(ValueError, match="RAS or LPS"):
        localite.write(tmp_path / "b.xml", [], "XYZ")
