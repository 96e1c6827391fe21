"""The meshes of a UR arm's URDF links, to draw the arm in Foxglove on the links' frames.

Pure apart from reading the URDF text: which mesh file hangs on which link, its pose in the
link frame and its scale. The link frames themselves come from the robot model
(:func:`tmsbot.robot.urdf_links.urdf_link_frames`), not from the URDF's joints.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import make_transform


@dataclass(frozen=True)
class UrdfMesh:
    """A link's mesh: file (absolute path), pose in the link frame (4, 4, m), scale per axis."""

    link: str
    path: Path
    T_link_mesh: np.ndarray
    scale: tuple[float, float, float]


def _origin(element: ET.Element | None) -> np.ndarray:
    if element is None:
        return np.eye(4)
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in element.get("rpy", "0 0 0").split()]
    # URDF rpy is fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll).
    return make_transform(Rotation.from_euler("xyz", rpy).as_matrix(), np.asarray(xyz))


def read_meshes(
    text: str, mesh_root: Path | None = None, geometry: str = "collision"
) -> list[UrdfMesh]:
    """Every link mesh of a URDF.

    Parameters
    ----------
    text
        URDF XML.
    mesh_root
        Folder that ``package://<pkg>/`` stands for (mesh paths are made absolute with it);
        absolute file names are kept.
    geometry
        ``collision`` (small STL files, the default) or ``visual`` meshes.

    Raises
    ------
    ValueError
        If ``geometry`` is neither, or the text is not XML.
    """
    if geometry not in ("collision", "visual"):
        raise ValueError(f"geometry must be 'collision' or 'visual', got {geometry!r}")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:
        raise ValueError(f"URDF is not XML: {error}") from error
    meshes = []
    for link in root.findall("link"):
        for item in link.findall(geometry):
            mesh = item.find("geometry/mesh")
            if mesh is None:
                continue
            name = mesh.get("filename", "")
            if name.startswith("package://"):
                package_path = name[len("package://") :].split("/", 1)[1]
                path = (mesh_root or Path("/")) / package_path
            else:
                path = Path(name.removeprefix("file://"))
            scale = tuple(float(v) for v in mesh.get("scale", "1 1 1").split())
            meshes.append(UrdfMesh(link.get("name"), path, _origin(item.find("origin")), scale))
    return meshes


def ur_meshes(model: str = "ur5", geometry: str = "collision") -> list[UrdfMesh]:
    """The link meshes of example-robot-data's UR URDF, the one the simulator loads.

    Raises
    ------
    ValueError
        Unknown model.
    FileNotFoundError
        If example-robot-data is not installed.
    """
    from tmsbot.robot.description import robots_dir, urdf_path

    # package://example-robot-data/robots/...: the package folder holds robots_dir().
    return read_meshes(urdf_path(model).read_text(), robots_dir().parent, geometry)
