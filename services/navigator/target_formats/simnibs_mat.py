"""A SimNIBS session ``.mat`` (``simnibs_simulation_*.mat``): the TMS position lists' matsimnibs.

Layout from SimNIBS's writer and reader (``simnibs/simulation/sim_struct.py``:
``SESSION.sim_struct2mat`` / ``read_mat_struct``, ``TMSLIST.sim_struct2mat``, ``POSITION``;
saved with ``scipy.io.savemat`` by ``save_matlab_sim_struct``): top-level ``type`` 'SESSION'
and ``poslist``, a cell of structs each with ``type`` 'TMSLIST', ``fnamecoil`` and ``pos``, a
struct array of (type 'POSITION', name, date, matsimnibs, didt, fnamefem, centre, pos_ydir,
distance). A position given only by ``centre``/``pos_ydir`` (no matsimnibs) needs SimNIBS's
head mesh to resolve and is refused here with that reason.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_POS_DTYPE = np.dtype(
    [
        ("type", "O"),
        ("name", "O"),
        ("date", "O"),
        ("matsimnibs", "O"),
        ("didt", "O"),
        ("fnamefem", "O"),
        ("centre", "O"),
        ("pos_ydir", "O"),
        ("distance", "O"),
    ]
)


def _unwrap(x: object) -> object:
    """scipy.io.loadmat wraps every field in object/1x1 arrays: peel them."""
    while isinstance(x, np.ndarray) and x.dtype == object and x.size == 1:
        x = x.reshape(-1)[0]
    return x


def _text(x: object) -> str:
    x = _unwrap(x)
    if isinstance(x, np.ndarray):
        return "".join(str(c) for c in x.ravel()) if x.size else ""
    return "" if x is None else str(x)


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Every position with a matsimnibs in every TMSLIST of the session."""
    import scipy.io

    path = Path(path)
    mat = scipy.io.loadmat(str(path))
    if "poslist" not in mat:
        raise ValueError(f"{path.name}: no 'poslist': not a SimNIBS session .mat")
    out = []
    poslists = mat["poslist"]
    for PL in poslists.ravel() if poslists.size else []:
        PL = _unwrap(PL)
        if _text(PL["type"]) != "TMSLIST":
            continue
        pos = _unwrap(PL["pos"])
        for k, p in enumerate(np.atleast_1d(pos).ravel()):
            name = _text(p["name"]) or f"pos{k}"
            M = _unwrap(p["matsimnibs"])
            M = np.asarray(M, dtype=np.float64) if M is not None else np.zeros(0)
            if M.size == 0:
                raise ValueError(
                    f"{path.name}: position {name!r} has no matsimnibs (only centre/pos_ydir, "
                    "which SimNIBS resolves on its head mesh): export it with matsimnibs"
                )
            out.append((name, M.reshape(4, 4)))
    return out


def write(path: str | Path, targets: list[tuple[str, np.ndarray]], fnamecoil: str = "") -> Path:
    """Write a SESSION with one TMSLIST of the targets, as SimNIBS's ``sim_struct2mat`` does."""
    import scipy.io

    pos = np.empty((len(targets),), dtype=_POS_DTYPE)
    for k, (name, M) in enumerate(targets):
        pos[k] = ("POSITION", name, "", np.asarray(M, dtype=np.float64), 1e6, "", [], [], 4.0)
    poslist = {"type": "TMSLIST", "fnamecoil": fnamecoil, "suppl": [], "pos": pos}
    mat = {"type": "SESSION", "date": "", "subpath": "", "fnamehead": "", "poslist": [poslist]}
    scipy.io.savemat(str(path), mat)
    return Path(path)
