"""Brainsight (Rogue Research) target and sample export, tab-separated ``.txt``.

From SimNIBS's parser and writer (``simnibs/utils/nnav.py``, class ``brainsight``, read at
commit c2ce64c of github.com/simnibs/simnibs): ``# Version: N`` and ``# Coordinate system: ...``
header lines, then ``# Target Name`` (or ``# Sample Name``) with the columns ``Loc. X``, ``Loc.
Y``, ``Loc. Z``, ``m0n0`` .. ``m2n2`` (``m{column}n{row}``: m0 is the coil's x axis), tab
separated. Only NIfTI world coordinates are the T1's: ``NIfTI:Aligned`` (versions <= 13) or
``NIfTI:Q:...``/``NIfTI:S:...`` (version 14, Brainsight 2.5.3); the "Brainsight" space (LPS
from a voxel corner) and "World" are refused with that reason. Coil axes: Brainsight's x and z
are SimNIBS's reversed, ``matsimnibs = M_brainsight @ diag(-1, 1, -1, 1)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SIMNIBS2BRAINSIGHT = np.diag([-1.0, 1.0, -1.0, 1.0])
_COLUMNS = ["Loc. X", "Loc. Y", "Loc. Z"] + [f"m{c}n{r}" for c in range(3) for r in range(3)]


def _space_ok(version: int, space: str) -> bool:
    s = space.lower()
    if version >= 14:
        return s.startswith("nifti:q:") or s.startswith("nifti:s:")
    return s == "nifti:aligned"


def _pose(row: dict[str, str]) -> np.ndarray:
    M = np.eye(4)
    for c in range(3):
        for r in range(3):
            M[r, c] = float(row[f"m{c}n{r}"])
    M[:3, 3] = [float(row["Loc. X"]), float(row["Loc. Y"]), float(row["Loc. Z"])]
    return M @ SIMNIBS2BRAINSIGHT


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Targets and samples (named ``sample:<name>``) in SimNIBS's axes and the T1's world."""
    path = Path(path)
    version, space, units = -1, "", ""
    out: list[tuple[str, np.ndarray]] = []
    columns: list[str] | None = None
    prefix = ""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("# Version:"):
            version = int(line.split(":", 1)[1])
        elif line.startswith("# Coordinate system:"):
            space = line.split(":", 1)[1].strip()
        elif line.startswith("# Units:"):
            units = line.split(":", 1)[1].strip()
        elif line.startswith("# Target Name") or line.startswith("# Sample Name"):
            columns = line[2:].split("\t")
            missing = [c for c in _COLUMNS if c not in columns]
            if missing:
                raise ValueError(f"{path.name}: columns {missing} missing")
            prefix = "" if line.startswith("# Target") else "sample:"
        elif line.startswith("#"):
            continue
        elif line.strip() and columns is not None:
            if version == -1:
                raise ValueError(f"{path.name}: no '# Version:' line: not a Brainsight export")
            if not _space_ok(version, space):
                raise ValueError(
                    f"{path.name}: coordinate system {space!r} (version {version}) is not the "
                    "T1's world; export as NIfTI:Aligned (version <= 13) or NIfTI:Q/S (14)"
                )
            if units and not units.lower().startswith("millimetre"):
                raise ValueError(f"{path.name}: units {units!r}; millimetres are wanted")
            values = line.rstrip("\n").split("\t")
            row = dict(zip(columns, values, strict=False))
            out.append((prefix + values[0], _pose(row)))
    if version == -1:
        raise ValueError(f"{path.name}: no '# Version:' line: not a Brainsight export")
    return out


def write(path: str | Path, targets: list[tuple[str, np.ndarray]]) -> Path:
    """A version-12 ``NIfTI:Aligned`` target export as SimNIBS's ``brainsight.write`` writes
    it, with 17 significant digits instead of its 4 decimals (so a round trip is exact)."""
    lines = [
        "# Version: 12",
        "# Coordinate system: NIfTI:Aligned",
        "# Created by: tmsbot",
        "# Units: millimetres, degrees, milliseconds, and microvolts",
        "# Encoding: UTF-8",
        "# Notes: Each column is delimited by a tab. Each value within a column is delimited "
        "by a semicolon.",
        "# Target Name\t" + "\t".join(_COLUMNS),
    ]
    for name, M in targets:
        B = np.asarray(M, dtype=np.float64) @ SIMNIBS2BRAINSIGHT
        cells = [B[0, 3], B[1, 3], B[2, 3]] + [B[r, c] for c in range(3) for r in range(3)]
        lines.append(name + "\t" + "\t".join(repr(float(x)) for x in cells))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)
