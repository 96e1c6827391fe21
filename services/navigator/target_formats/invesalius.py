"""InVesalius 3 Navigator marker file ``.mkss`` (tab-separated text).

From InVesalius's writer and reader (github.com/invesalius/invesalius3, read at commit
ca9aef7: ``invesalius/gui/task_navigator.py`` ``OnSaveMarkers`` / ``GetMarkersFromFile`` /
``ParseValue``; ``invesalius/data/markers/marker.py`` ``Marker.to_csv_header`` /
``to_csv_row``; ``invesalius/constants.py`` ``MARKER_FILE_MAGICK_STRING``,
``CURRENT_MARKER_FILE_VERSION`` 5; ``invesalius/data/imagedata_utils.py``
``convert_invesalius_to_world``; ``invesalius/data/coordinates.py``
``coordinates_to_transformation_matrix``): a first line ``##INVESALIUS3_MARKER_FILE_<version>``,
a header of quoted field names, one tab-separated row a marker. ``x, y, z, alpha, beta, gamma``
are InVesalius's internal space (voxel axes in mm, y reversed); the row also carries
``x_world .. gamma_world``: the pose in the image's world (scanner, mm), Euler angles in
degrees, static x-y-z axes ('sxyz': R = Rz(gamma) Ry(beta) Rx(alpha)). We read the world
columns, which need no image to interpret, and write both.

Coil axes: InVesalius's coil z points out of the head (``marker_transformator.py``: "move
closer" is -z), SimNIBS's into it. We keep y (the handle) and reverse x and z, the same
half-turn as Brainsight's; no public converter between the two exists to check this against,
so the ``.mkss`` axes are the one convention here not confirmed by a second source.
Caveat: for a left-handed (radiological) affine, InVesalius's own world columns are computed
with every axis negated (``control.py`` removes the scale through ``decompose_matrix``), so
they are not the NIfTI world; we write the true world and read the columns as they are.
Marker types (``MarkerType``): 0 fiducial, 1 landmark, 2 brain target, 3 coil target, 4 coil
pose; coil targets and poses are read as targets, fiducials by ``read_fiducials``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

MAGIC = "##INVESALIUS3_MARKER_FILE_"
SUPPORTED_VERSIONS = (0, 1, 2, 3, 4, 5)
SIMNIBS2INVESALIUS = np.diag([-1.0, 1.0, -1.0, 1.0])
_COIL_TYPES = (3, 4)
#: ``Marker`` fields in file order (without version, marker_uuid, visualization), then world.
FIELDS = [
    "marker_id", "x", "y", "z", "alpha", "beta", "gamma", "r", "g", "b", "size", "label",
    "x_seed", "y_seed", "z_seed", "is_target", "is_point_of_interest", "session_id",
    "x_cortex", "y_cortex", "z_cortex", "alpha_cortex", "beta_cortex", "gamma_cortex",
    "marker_type", "z_rotation", "z_offset", "mep_value", "brain_target_list", "timestamp",
    "x_world", "y_world", "z_world", "alpha_world", "beta_world", "gamma_world",
]  # fmt: skip
_STRINGS = ("label", "timestamp")


def _parse(value: str) -> object:
    """InVesalius's ``ParseValue`` for the scalar kinds a marker row holds."""
    v = value.strip()
    if v in ("None", "N/A"):
        return None
    if v in ("True", "False"):
        return v == "True"
    if v == "[]":
        return []
    try:
        return float(v) if ("." in v or "e" in v.lower()) else int(v)
    except ValueError:
        return v[1:-1] if len(v) >= 2 and v[0] == v[-1] and v[0] in "\"'" else v


def _rows(path: Path) -> tuple[int, list[dict]]:
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith(MAGIC):
        raise ValueError(f"{path.name}: no '{MAGIC}<version>' first line: not an InVesalius file")
    version = int(lines[0].rsplit("_", 1)[-1])
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"{path.name}: marker file version {version}; known {SUPPORTED_VERSIONS}")
    names = [_parse(n) for n in lines[1].strip().split("\t")]
    rows = [dict(zip(names, map(_parse, ln.split("\t")), strict=False)) for ln in lines[2:]]
    return version, [r for r in rows if r]


def world_pose(row: dict) -> np.ndarray | None:
    """(4, 4) the marker's pose in the image's world from the ``*_world`` columns (InVesalius
    axes), or None when the row has none (an old file or an image without affine)."""
    keys = ("x_world", "y_world", "z_world", "alpha_world", "beta_world", "gamma_world")
    values = [row.get(k) for k in keys]
    if any(v is None for v in values):
        return None
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("xyz", values[3:], degrees=True).as_matrix()
    M[:3, 3] = values[:3]
    return M


def read(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Coil targets and coil poses, in SimNIBS's axes and the image's world (mm).

    Raises
    ------
    ValueError
        A file that is not a marker file, or a coil target without world coordinates.
    """
    path = Path(path)
    _, rows = _rows(path)
    out = []
    for k, row in enumerate(rows):
        if row.get("marker_type") not in _COIL_TYPES:
            continue
        M = world_pose(row)
        if M is None:
            raise ValueError(
                f"{path.name}: coil target {row.get('label') or k!r} has no world coordinates "
                "(x_world..gamma_world): save the markers again with the image's affine loaded"
            )
        out.append((str(row.get("label") or f"marker{k}"), M @ SIMNIBS2INVESALIUS))
    return out


def read_fiducials(path: str | Path) -> dict[str, np.ndarray]:
    """The fiducials (marker type 0: labels such as NAI, LEI, REI) in the image's world (mm)."""
    _, rows = _rows(Path(path))
    return {
        str(r.get("label")): np.array([r["x_world"], r["y_world"], r["z_world"]], dtype=float)
        for r in rows
        if r.get("marker_type") == 0 and r.get("x_world") is not None
    }


def _fmt(name: str, value: object) -> str:
    if name in _STRINGS:
        return f'"{value}"'
    return repr(value) if isinstance(value, float) else str(value)


def write(
    path: str | Path,
    targets: list[tuple[str, np.ndarray]],
    affine: np.ndarray,
    shape: tuple[int, int, int],
) -> Path:
    """A version-5 marker file of coil targets, internal and world columns as InVesalius
    writes them; ``affine`` and ``shape`` are the T1's (the internal space needs both).
    Angles are written with 17 digits (InVesalius writes Python's repr too)."""
    A = np.asarray(affine, dtype=np.float64)
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    A_noscale = A.copy()
    # InVesalius removes the voxel scaling (control.py: transformations.decompose_matrix, then
    # compose without scale); decompose_matrix negates every axis of a left-handed affine (a
    # radiological image), so its rotation stays proper.
    R = A[:3, :3] / spacing
    A_noscale[:3, :3] = -R if np.linalg.det(R) < 0.0 else R
    inv = np.linalg.inv(A_noscale)
    lines = [f"{MAGIC}5", "\t".join(f'"{f}"' for f in FIELDS)]
    for k, (name, M) in enumerate(targets):
        W = np.asarray(M, dtype=np.float64) @ SIMNIBS2INVESALIUS
        V = inv @ W  # voxel axes, mm
        pos = V[:3, 3].copy()
        pos[1] = spacing[1] * (shape[1] - 1) - pos[1]  # InVesalius's y is reversed
        ang = Rotation.from_matrix(V[:3, :3]).as_euler("xyz", degrees=True)
        ang_w = Rotation.from_matrix(W[:3, :3]).as_euler("xyz", degrees=True)
        values = {
            "marker_id": k, "x": pos[0], "y": pos[1], "z": pos[2],
            "alpha": ang[0], "beta": ang[1], "gamma": ang[2], "r": 0.0, "g": 1.0, "b": 0.0,
            "size": 2, "label": name, "x_seed": 0, "y_seed": 0, "z_seed": 0,
            "is_target": False, "is_point_of_interest": False, "session_id": 1,
            "x_cortex": None, "y_cortex": None, "z_cortex": None, "alpha_cortex": None,
            "beta_cortex": None, "gamma_cortex": None, "marker_type": 3, "z_rotation": 0.0,
            "z_offset": 0.0, "mep_value": None, "brain_target_list": [], "timestamp": "",
            "x_world": W[0, 3], "y_world": W[1, 3], "z_world": W[2, 3],
            "alpha_world": ang_w[0], "beta_world": ang_w[1], "gamma_world": ang_w[2],
        }  # fmt: skip
        lines.append("\t".join(_fmt(f, _as_float(values[f])) for f in FIELDS))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def _as_float(v: object) -> object:
    return float(v) if isinstance(v, np.floating) else v
