"""Readers and writers of other navigators' planned-target files, one module a format, each
with ``read(path) -> list[(name, matsimnibs)]`` and ``write(path, targets)`` in SimNIBS's
coil convention (``targets``' docstring) and the T1's world coordinates (RAS, mm)."""

from __future__ import annotations

from pathlib import Path

from tmsbot.services.navigator.target_formats import (
    ant,
    brainsight,
    invesalius,
    localite,
    matsimnibs,
    simnibs_mat,
)

#: Format name -> module.
FORMATS = {
    "matsimnibs": matsimnibs,
    "simnibs_mat": simnibs_mat,
    "localite": localite,
    "brainsight": brainsight,
    "ant": ant,
    "invesalius": invesalius,
}

_SUFFIX = {
    ".json": "matsimnibs",
    ".csv": "matsimnibs",
    ".mat": "simnibs_mat",
    ".xml": "localite",
    ".txt": "brainsight",
    ".mrk": "ant",
    ".mkss": "invesalius",
}


def format_of(path: str | Path) -> str:
    """The format of a target file from its suffix.

    Raises
    ------
    ValueError
        An unknown suffix (the known ones are named).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in _SUFFIX:
        raise ValueError(
            f"{Path(path).name}: unknown target file suffix {suffix!r}; known: "
            + ", ".join(f"{s} ({f})" for s, f in _SUFFIX.items())
        )
    return _SUFFIX[suffix]
