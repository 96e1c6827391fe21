"""Planned coil targets: the SimNIBS ``matsimnibs`` convention, a target from a cortical point
and a handle direction, the metres the robot side wants, and the loader of every target file.

``matsimnibs`` (SimNIBS ``simnibs/mesh_tools/mesh_io.py``, ``Msh.calc_matsimnibs``): a 4x4 whose
columns are the coil's x, y, z axes and its centre, in the T1's world coordinates (RAS, mm);
z points into the head along the scalp's normal, y along the handle, x = y cross z; the centre
sits ``distance`` mm out along the normal from the scalp point (SimNIBS's default 4 mm: hair
and casing).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tmsbot.services.navigator.checks import TargetRefusedError, check_target
from tmsbot.services.navigator.head_model import ScalpSurface

#: SimNIBS's default distance (mm) of the coil centre out from the scalp (``POSITION.distance``).
DEFAULT_OFFSET_MM = 4.0
#: Radius (mm) over which the scalp's normal under the coil is averaged: a coil's footprint,
#: so a facet's tilt does not tilt the coil.
NORMAL_RADIUS_MM = 10.0
#: A target made here keeps the coil's face and rims this far off the scalp (mm): 1 mm above
#: what the import checks refuse (``checks.MIN_COIL_CLEARANCE_MM``).
PLAN_CLEARANCE_MM = 4.0


@dataclass(frozen=True)
class PlannedTarget:
    """A coil target in SimNIBS's convention.

    Attributes
    ----------
    name : str
        The planner's label.
    matsimnibs : (4, 4) float64
        Coil axes and centre (mm) in the T1's world (RAS); z into the head, y along the handle.
    source : str
        File and format it came from.
    checks : dict
        What the import checks measured (``checks.check_target``), empty before checking.
    """

    name: str
    matsimnibs: np.ndarray
    source: str = ""
    checks: dict = field(default_factory=dict)

    @property
    def T_mri_coil_m(self) -> np.ndarray:
        """(4, 4) the coil in MRI world coordinates in metres (the robot side's unit)."""
        return T_mri_coil_m(self.matsimnibs)


def T_mri_coil_m(matsimnibs: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_mri_coil`` in metres from a ``matsimnibs`` in mm (SimNIBS's coil axes)."""
    T = np.array(matsimnibs, dtype=np.float64)
    T[:3, 3] *= 1e-3
    return T


#: The project's coil frame C (z out of the coil's bottom face toward the head, the handle
#: leaving along -x, origin at the bottom face's centre) in SimNIBS's coil axes (z into the
#: head, handle along +y, origin at the same face): a quarter turn about z.
R_SIMNIBS_C = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def T_mri_c_m(matsimnibs: np.ndarray) -> np.ndarray:
    """(4, 4) the project's coil frame C in MRI metres from a ``matsimnibs`` (mm): what the
    compensator needs, ``T_head_coil = T_head_mri @ T_mri_c_m(plan)``."""
    T = T_mri_coil_m(matsimnibs)
    T[:3, :3] = T[:3, :3] @ R_SIMNIBS_C
    return T


def checked(
    targets: list[PlannedTarget], scalp: ScalpSurface, expected_side: str | None = None
) -> list[PlannedTarget]:
    """Every target through ``checks.check_target``; the cleaned targets with their checks.

    Raises
    ------
    TargetRefusedError
        The first target refused (its name and reason in the message).
    """
    out = []
    for t in targets:
        M, report = check_target(t.matsimnibs, scalp, t.name or "target", expected_side)
        out.append(PlannedTarget(t.name, M, t.source, report))
    return out


def scalp_normal(scalp: ScalpSurface, index: int, radius_mm: float = NORMAL_RADIUS_MM):
    """(3,) unit outward normal of the scalp averaged over ``radius_mm`` around a vertex."""
    from scipy.spatial import cKDTree

    v = scalp.vertices_mm
    near = cKDTree(v).query_ball_point(v[index], radius_mm)
    n = scalp.vertex_normals[near].sum(axis=0)
    return n / np.linalg.norm(n)


def target_from_cortical_point(
    scalp: ScalpSurface,
    cortex_mm: np.ndarray,
    handle_direction: np.ndarray,
    offset_mm: float = DEFAULT_OFFSET_MM,
    name: str = "target",
) -> PlannedTarget:
    """The coil centred on the scalp above a cortical point, z along the local inward normal,
    y along the handle, ``offset_mm`` out from the skin (hair and coil casing), or further
    out where a rim of the coil would otherwise come nearer the scalp than
    ``PLAN_CLEARANCE_MM`` (a curved head under a flat coil).

    "Above" is the scalp point nearest the cortical point (SimNIBS projects a centre the same
    way, to the nearest skin node); the normal is averaged over ``NORMAL_RADIUS_MM``.

    Parameters
    ----------
    scalp : ScalpSurface
        The head model (RAS, mm).
    cortex_mm : (3,) array
        The cortical target (RAS, mm).
    handle_direction : (3,) array
        Direction of the handle (RAS); its part along the normal is removed.
    offset_mm : float
        Coil centre's distance out from the scalp along the normal (mm), >= 0.

    Raises
    ------
    ValueError
        Non-finite input, a negative offset, a handle along the normal.
    """
    p = np.asarray(cortex_mm, dtype=np.float64)
    h = np.asarray(handle_direction, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"cortex_mm must be a finite (3,), got {p!r}")
    if h.shape != (3,) or not np.all(np.isfinite(h)) or np.linalg.norm(h) < 1e-9:
        raise ValueError(f"handle_direction must be a finite non-zero (3,), got {h!r}")
    if not np.isfinite(offset_mm) or offset_mm < 0.0:
        raise ValueError(f"offset_mm must be >= 0, got {offset_mm}")
    i, _ = scalp.nearest(p)
    skin = scalp.vertices_mm[int(i[0])]
    normal = scalp_normal(scalp, int(i[0]))
    z = -normal
    y = h / np.linalg.norm(h)
    y = y - (y @ z) * z
    if np.linalg.norm(y) < np.sin(np.radians(5.0)):
        raise ValueError(
            "handle_direction is within 5 deg of the scalp's normal: it sets no handle direction"
        )
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2] = x, y, z
    M[:3, 3] = skin + offset_mm * normal
    from tmsbot.services.navigator.clearance import offset_for_clearance

    M, _ = offset_for_clearance(M, scalp, PLAN_CLEARANCE_MM)
    return PlannedTarget(name, M, source="cortical point")


def target_depth_point(matsimnibs: np.ndarray, depth_mm: float) -> np.ndarray:
    """(3,) the point ``depth_mm`` below the coil centre along its z (RAS, mm): the cortical
    spot a target aims at (TRE is scored there)."""
    M = np.asarray(matsimnibs, dtype=np.float64)
    return M[:3, 3] + depth_mm * M[:3, 2]


def load_targets(path: str | Path, fmt: str | None = None) -> list[PlannedTarget]:
    """Every target of a planned-target file, in SimNIBS's convention (unchecked: see
    ``checked``).

    ``fmt`` None guesses from the suffix: ``.json``/``.csv`` matsimnibs, ``.mat`` SimNIBS
    session, ``.xml`` Localite, ``.txt`` Brainsight, ``.mrk`` ANT, ``.mkss`` InVesalius.

    Raises
    ------
    ValueError
        A missing file, an unknown format, or what the format's reader refuses.
    """
    from tmsbot.services.navigator.target_formats import FORMATS, format_of

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"target file {path} does not exist")
    fmt = format_of(path) if fmt is None else fmt
    if fmt not in FORMATS:
        raise ValueError(f"unknown target format {fmt!r}; known: {sorted(FORMATS)}")
    pairs = FORMATS[fmt].read(path)
    if not pairs:
        raise ValueError(f"{path.name} holds no coil target")
    return [PlannedTarget(n, np.asarray(M, float), f"{path.name} ({fmt})") for n, M in pairs]


__all__ = [
    "DEFAULT_OFFSET_MM",
    "PlannedTarget",
    "TargetRefusedError",
    "T_mri_c_m",
    "T_mri_coil_m",
    "checked",
    "load_targets",
    "target_depth_point",
    "target_from_cortical_point",
]
