"""Localite TMS Navigator ``InstrumentMarker`` / ``TriggerMarkers`` XML.

From SimNIBS's parser and writer (``simnibs/utils/nnav.py``, class ``localite``, read at commit
c2ce64c of github.com/simnibs/simnibs): ``<InstrumentMarkerList coordinateSpace="RAS|LPS">``,
each ``<InstrumentMarker><Marker description=...><Matrix4D data00=... data33=.../>``
(TriggerMarker files: ``<TriggerMarker description=...><Matrix4D .../>``). Localite's coil axes
differ from SimNIBS's by a permutation, its own inverse:
``matsimnibs = lps2ras @ M_localite @ P`` with ``P`` = [[0,0,1],[0,-1,0],[1,0,0]] (Localite x
is SimNIBS z, into the head; y reversed) and ``lps2ras`` = diag(-1, -1, 1) for an LPS file
(DICOM-based projects), the identity for RAS (NIfTI-based).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

#: Coil axes Localite <-> SimNIBS (``nnav.localite._simnibs2localite``), its own inverse.
SIMNIBS2LOCALITE = np.array(
    [[0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
#: LPS <-> RAS (``nnav._lps2ras``), its own inverse.
LPS2RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
#: The pose Localite writes for a coil it did not track (skipped, as SimNIBS does).
UNTRACKED = np.array([[0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)


def _matrix4d(node: ET.Element, where: str) -> np.ndarray:
    M = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            v = node.get(f"data{i}{j}")
            if v is None:
                raise ValueError(f"{where}: Matrix4D lacks data{i}{j}")
            M[i, j] = float(v)
    return M


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Every tracked marker of an InstrumentMarker or TriggerMarker file, in SimNIBS's axes
    and RAS."""
    path = Path(path)
    root = ET.parse(path).getroot()
    space = (root.get("coordinateSpace") or "").upper()
    if space not in ("RAS", "LPS"):
        raise ValueError(
            f"{path.name}: coordinateSpace {space or 'missing'!r}; Localite files are RAS "
            "(NIfTI projects) or LPS (DICOM projects)"
        )
    flip = LPS2RAS if space == "LPS" else np.eye(4)
    out = []
    for k, im in enumerate(root.iter("InstrumentMarker")):
        marker = im.find("Marker")
        if marker is None or marker.find("Matrix4D") is None:
            raise ValueError(f"{path.name}: InstrumentMarker {k} has no Marker/Matrix4D")
        M = _matrix4d(marker.find("Matrix4D"), f"{path.name} marker {k}")
        out.append((marker.get("description") or f"marker{k}", M))
    for k, tm in enumerate(root.iter("TriggerMarker")):
        node = tm.find("Matrix4D")
        if node is None:
            raise ValueError(f"{path.name}: TriggerMarker {k} has no Matrix4D")
        M = _matrix4d(node, f"{path.name} trigger {k}")
        if np.array_equal(M, UNTRACKED):
            continue
        out.append((tm.get("description") or f"trigger{k}", M))
    return [(n, flip @ M @ SIMNIBS2LOCALITE) for n, M in out]


def write(
    path: str | Path, targets: list[tuple[str, np.ndarray]], coordinate_space: str = "RAS"
) -> Path:
    """An InstrumentMarkerList as SimNIBS's ``localite.write`` writes it (17 decimals)."""
    space = coordinate_space.upper()
    if space not in ("RAS", "LPS"):
        raise ValueError(f"coordinate_space must be RAS or LPS, got {coordinate_space!r}")
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<InstrumentMarkerList coordinateSpace="{space}">',
        "    <!--written by tmsbot-->",
    ]
    for idx, (name, M) in enumerate(targets):
        im = np.asarray(M, dtype=np.float64) @ SIMNIBS2LOCALITE
        if space == "LPS":
            im = LPS2RAS @ im
        cells = " ".join(f'data{i}{j}="{im[i, j]:+1.17f}"' for i in range(4) for j in range(4))
        lines += [
            f'    <InstrumentMarker alwaysVisible="false" index="{idx}" selected="false">',
            f'        <Marker additionalInformation="" color="#ff0000" description="{name}" '
            'set="true">',
            f"            <Matrix4D {cells}/>",
            "        </Marker>",
            "    </InstrumentMarker>",
        ]
    lines.append("</InstrumentMarkerList>")
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)
