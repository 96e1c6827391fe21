"""SimNIBS ``matsimnibs`` 4x4s as JSON or CSV (our exchange format for a bare pose).

The matrix is SimNIBS's (``simnibs/simulation/sim_struct.py``, ``POSITION.matsimnibs``: "4x4
matrix defining coil center and orientation in simnibs coordinate system"), row-major.

JSON: a 4x4 list of rows; or ``{"name": ..., "matsimnibs": 4x4}``; or a list of those; or
``{"targets": [...]}`` (what ``write`` writes). CSV: a header ``name,m00,m01,...,m33`` and one
row-major line a target (what ``write`` writes), or a bare 4x4 of 4 lines of 4 numbers (as
``numpy.savetxt(..., delimiter=",")`` writes one).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

_COLUMNS = [f"m{i}{j}" for i in range(4) for j in range(4)]


def _matrix(value: object, where: str) -> np.ndarray:
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: matsimnibs must be numbers, got {value!r}") from exc
    if M.shape != (4, 4):
        raise ValueError(f"{where}: matsimnibs must be 4x4, got shape {M.shape}")
    return M


def _read_json(path: Path) -> list[tuple[str, np.ndarray]]:
    doc = json.loads(path.read_text())
    if isinstance(doc, dict) and "targets" in doc:
        doc = doc["targets"]
    if isinstance(doc, dict):
        doc = [doc]
    elif isinstance(doc, list) and doc and not isinstance(doc[0], dict):
        doc = [{"matsimnibs": doc}]
    out = []
    for k, item in enumerate(doc):
        if not isinstance(item, dict) or "matsimnibs" not in item:
            raise ValueError(f"{path.name}: entry {k} has no 'matsimnibs'")
        name = str(item.get("name", f"target{k}"))
        out.append((name, _matrix(item["matsimnibs"], f"{path.name} entry {k}")))
    return out


def _read_csv(path: Path) -> list[tuple[str, np.ndarray]]:
    rows = [r for r in csv.reader(path.read_text().splitlines()) if r and not r[0].startswith("#")]
    if not rows:
        return []
    if rows[0][0].strip().lower() == "name":
        header = [c.strip() for c in rows[0]]
        if header[1:] != _COLUMNS:
            raise ValueError(f"{path.name}: header must be name,{','.join(_COLUMNS)}")
        out = []
        for k, r in enumerate(rows[1:], start=1):
            if len(r) != 17:
                raise ValueError(f"{path.name} row {k}: 17 fields wanted, got {len(r)}")
            values = [float(x) for x in r[1:]]
            out.append((r[0], _matrix(np.reshape(values, (4, 4)), f"{path.name} row {k}")))
        return out
    return [(path.stem, _matrix([[float(x) for x in r] for r in rows], path.name))]


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """The targets of a matsimnibs ``.json`` or ``.csv``."""
    path = Path(path)
    return _read_json(path) if path.suffix.lower() == ".json" else _read_csv(path)


def write(path: str | Path, targets: list[tuple[str, np.ndarray]]) -> Path:
    """Write targets as ``.json`` or ``.csv`` (by the suffix), 17 significant digits."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        doc = {"targets": [{"name": n, "matsimnibs": np.asarray(M).tolist()} for n, M in targets]}
        path.write_text(json.dumps(doc, indent=1))
    else:
        lines = ["name," + ",".join(_COLUMNS)]
        for n, M in targets:
            lines.append(n + "," + ",".join(repr(float(x)) for x in np.asarray(M).ravel()))
        path.write_text("\n".join(lines) + "\n")
    return path
