"""Where the UR arms' URDF descriptions (example-robot-data) lie on this machine.

The files are the ROS-industrial ``ur_description`` of example-robot-data: the URDF whose
``base`` link is the DH base of :mod:`tmsbot.robot.model`, and its link meshes. The simulator
loads them into PyBullet; the recorder draws their meshes on the link frames of
:mod:`tmsbot.robot.urdf_links`.
"""

from __future__ import annotations

from pathlib import Path

#: URDF file of each model inside ``ur_description/urdf``.
URDF_FILES: dict[str, str] = {
    "ur3": "ur3_robot.urdf",
    "ur5": "ur5_robot.urdf",
    "ur10": "ur10_robot.urdf",
}


def ur_description_dir() -> Path:
    """Folder ``.../example-robot-data/robots/ur_description`` of the installed package.

    example-robot-data is a cmeel wheel: its files live under ``<site-packages>/cmeel.prefix``.

    Raises
    ------
    FileNotFoundError
        If example-robot-data is not installed.
    """
    import site
    import sysconfig

    roots = [sysconfig.get_paths()["purelib"], *site.getsitepackages()]
    for root in roots:
        path = Path(root) / "cmeel.prefix/share/example-robot-data/robots/ur_description"
        if path.is_dir():
            return path
    raise FileNotFoundError(f"example-robot-data ur_description not found under {roots}")


def robots_dir() -> Path:
    """Folder ``.../example-robot-data/robots`` that ``package://example-robot-data/robots``
    names."""
    return ur_description_dir().parent


def urdf_path(model: str) -> Path:
    """The URDF file of ``model`` (``"ur3"``, ``"ur5"``, ``"ur10"``).

    Raises
    ------
    ValueError
        If ``model`` has no URDF here.
    FileNotFoundError
        If example-robot-data is not installed.
    """
    if model not in URDF_FILES:
        raise ValueError(f"model must be one of {sorted(URDF_FILES)}, got {model!r}")
    return ur_description_dir() / "urdf" / URDF_FILES[model]
