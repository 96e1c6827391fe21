"""The product's import rules (tests/import_graph.py): no simulator in the product, no sideways
imports between services, schemas and robot at the bottom. Checked on the source text; shown
to fail on planted imports, in a synthetic tree and in a copy of this one."""

import shutil
import textwrap

from import_graph import check

from support import REPO

PYPROJECT = """
[tool.setuptools]
package-dir = { "tmsbot.schemas" = "schemas", "tmsbot.robot" = "robot", "tmsbot.services" = "services", "tmsbot.sim" = "sim" }
"""  # noqa: E501


def _write(root, files: dict[str, str]) -> None:
    (root / "pyproject.toml").write_text(PYPROJECT)
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))


def _found(root) -> set[tuple[str, int, str]]:
    return {(str(v.path), v.line, v.rule) for v in check(root)}


def test_the_product_keeps_its_import_rules():
    violations = check(REPO)
    assert violations == [], "\n".join(str(v) for v in violations)


def test_planted_imports_in_a_synthetic_tree_are_each_found(tmp_path):
    rooms = ("camera", "calibrator", "recorder", "robot_driver", "demo", "common")
    files = {f"services/{room}/__init__.py": "" for room in rooms}
    files |= {
        "services/__init__.py": "",
        "services/service.py": 'SERVICES = {"sim": "tmsbot.sim.node:SimService"}\n',
        "services/bus.py": "from tmsbot.schemas import base\n",
        "services/camera/node.py": """\
            from tmsbot.services.common import depth_correction
            from tmsbot.sim.kinect import Intrinsics


            def load():
                import tmsbot.sim.world

                return tmsbot.sim.world
            """,
        "services/camera/cli.py": "from tmsbot.services.recorder import reader\n",
        "services/camera/replay.py": "from tmsbot.services.recorder.reader import read_messages\n",
        "services/camera/by_name.py": """\
            import importlib

            SPEC = "tmsbot.sim.depth_calibration:calibrate_depth_sim"
            DOC = "prose may name tmsbot.sim.kinect freely"
            """,
        "services/recorder/x.py": "from ..calibrator import board\nfrom . import writer\n",
        "services/robot_driver/node.py": "from tmsbot.services import motion_compensator, bus\n"
        "from tmsbot.services.camera.node import load\n",
        "services/demo/run.py": "from tmsbot.services.camera import node\nimport tmsbot.sim\n",
        "schemas/__init__.py": "",
        "schemas/a.py": "from tmsbot.services.bus import Bus\nfrom tmsbot.schemas import base\n",
        "robot/__init__.py": "from tmsbot.schemas.geometry import invert\n",
        "robot/b.py": "from tmsbot.services.ports import free_port\n",
        "sim/__init__.py": "",
        "sim/node.py": "from tmsbot.services.camera import node\n",
    }
    # motion_compensator is a room only when it has a package folder.
    files["services/motion_compensator/__init__.py"] = ""
    _write(tmp_path, files)
    assert _found(tmp_path) == {
        ("services/camera/node.py", 2, "imports the simulator"),
        ("services/camera/node.py", 6, "imports the simulator"),
        ("services/camera/by_name.py", 3, "names the simulator"),
        ("services/recorder/x.py", 1, "sideways service import"),
        ("services/robot_driver/node.py", 1, "sideways service import"),
        ("services/robot_driver/node.py", 2, "sideways service import"),
        ("services/demo/run.py", 2, "imports the simulator"),
        ("schemas/a.py", 1, "tmsbot.schemas imports up"),
        ("robot/b.py", 1, "tmsbot.robot imports up"),
    }


def test_planted_imports_in_a_copy_of_this_tree_fail_the_check(tmp_path):
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    for folder in ("schemas", "robot", "services", "sim"):
        shutil.copytree(REPO / folder, tmp_path / folder, ignore=ignore)
    assert check(tmp_path) == []
    camera = tmp_path / "services/camera/node.py"
    camera.write_text(camera.read_text() + "\nfrom tmsbot.sim.world import SimWorld\n")
    driver = tmp_path / "services/robot_driver/node.py"
    driver.write_text(
        driver.read_text() + "\nfrom tmsbot.services.motion_compensator.goal import coil_goal\n"
    )
    assert _found(tmp_path) == {
        ("services/camera/node.py", len(camera.read_text().splitlines()), "imports the simulator"),
        (
            "services/robot_driver/node.py",
            len(driver.read_text().splitlines()),
            "sideways service import",
        ),
    }
