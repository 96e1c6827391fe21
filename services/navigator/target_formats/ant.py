"""ANT Neuro visor2 marker file ``.mrk`` (JSON).

From SimNIBS's parser and writer (``simnibs/utils/nnav.py``, class ``ant``, read at commit
c2ce64c of github.com/simnibs/simnibs): ``{"Configuration": {"SourceInfo": ...,
"AssociatedImageInfo": {"NIfTI_quatern", "NIfTI_qoffset", "NIfTI_pixdim"}}, "TargetMarkers":
[{"CoilTarget": {"Name", "CoordinateSystem": "ASSOCIATED_IMAGE", "PositionalUnit": "mm",
"CoilAxesConvention": "simnibs", "CoilInfo": {...}, "CoilPose": {"RigidTransformMatrix4x4":
4x4}}}]}``. SimNIBS asserts the coordinate system, unit and axes convention; so do we, with a
reason.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Every CoilTarget (in the associated image's world, SimNIBS axes, mm)."""
    path = Path(path)
    doc = json.loads(path.read_text())
    targets = doc.get("TargetMarkers") if isinstance(doc, dict) else None
    if targets is None:
        raise ValueError(f"{path.name}: no 'TargetMarkers': not an ANT marker file")
    out = []
    for k, t in enumerate(targets):
        ct = t.get("CoilTarget") if isinstance(t, dict) else None
        if ct is None:
            continue  # SimNIBS skips markers that are not coil targets too
        where = f"{path.name} target {k}"
        if ct.get("CoordinateSystem") != "ASSOCIATED_IMAGE":
            raise ValueError(
                f"{where}: CoordinateSystem {ct.get('CoordinateSystem')!r}; only "
                "ASSOCIATED_IMAGE is the T1's world"
            )
        if ct.get("PositionalUnit") != "mm":
            raise ValueError(f"{where}: PositionalUnit {ct.get('PositionalUnit')!r}; mm wanted")
        if ct.get("CoilAxesConvention") != "simnibs":
            raise ValueError(
                f"{where}: CoilAxesConvention {ct.get('CoilAxesConvention')!r}; only 'simnibs' "
                "is defined"
            )
        M = (ct.get("CoilPose") or {}).get("RigidTransformMatrix4x4")
        if M is None:
            raise ValueError(f"{where}: no CoilPose.RigidTransformMatrix4x4")
        out.append((str(ct.get("Name", f"target{k}")), np.asarray(M, dtype=np.float64)))
    return out


def write(
    path: str | Path, targets: list[tuple[str, np.ndarray]], image_info: dict | None = None
) -> Path:
    """A marker file as SimNIBS's ``ant.write`` writes it (``image_info``: the T1 header's
    quatern, qoffset, pixdim, as SimNIBS's ``ant._imageinfo_from_nifti`` reads them)."""
    doc = {
        "Configuration": {
            "SourceInfo": {"AppName": "tmsbot", "AppVersion": "0.1.0"},
            "AssociatedImageInfo": image_info
            or {"NIfTI_quatern": [0.0] * 3, "NIfTI_qoffset": [0.0] * 3, "NIfTI_pixdim": [0.0] * 4},
        },
        "TargetMarkers": [
            {
                "CoilTarget": {
                    "Name": name,
                    "CoordinateSystem": "ASSOCIATED_IMAGE",
                    "PositionalUnit": "mm",
                    "CoilAxesConvention": "simnibs",
                    "CoilInfo": {"Type": "", "Id": ""},
                    "CoilPose": {"RigidTransformMatrix4x4": np.asarray(M, float).tolist()},
                }
            }
            for name, M in targets
        ],
    }
    Path(path).write_text(json.dumps(doc))
    return Path(path)
