"""Draw docs/images/pipeline.png: the services of one tmsbot rig and the keys between them.

Run from the repository root: ``.venv/bin/python docs/images/pipeline.py``. The boxes are the
processes of ``deploy/stack.toml``; the labels are registry names (``schemas/keys.py``).
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).with_name("pipeline.png")

#: name -> (x centre, y centre, colour); axes units, figure 13 x 5.4, boxes 1.9 x 0.84.
BOXES = {
    "sim\n(PyBullet arm, Kinect model,\nmoving head, truth)": (1.2, 4.3, "#e8e8e8"),
    "camera": (1.2, 2.4, "#cfe3f7"),
    "head-tracker": (4.1, 2.4, "#cfe3f7"),
    "motion-compensator": (7.1, 2.4, "#cfe3f7"),
    "ik-solver": (10.1, 2.4, "#cfe3f7"),
    "robot-driver": (10.1, 4.3, "#cfe3f7"),
    "operator / demo\n(teach, track, e-stop)": (4.1, 0.5, "#f7cfcf"),
    "calibrator\n(intrinsics, hand-eye)": (7.1, 0.5, "#cfe3f7"),
    "stimulator\n(pulses, gated)": (10.1, 0.5, "#f7e3cf"),
    "recorder\n(subscribes to tmsbot/**:\nMCAP, report)": (12.6, 1.45, "#e3f7cf"),
}
HALF_W = 0.95


def box_edge(name: str, dx: float = 0.0, dy: float = 0.0) -> tuple[float, float]:
    x, y, _ = BOXES[name]
    return x + dx, y + dy


def main() -> None:
    fig, ax = plt.subplots(figsize=(13, 5.4))
    ax.set_xlim(0, 13.6)
    ax.set_ylim(-0.2, 5.2)
    ax.axis("off")
    names = {n.split("\n")[0].split(" ")[0]: n for n in BOXES}
    for name, (x, y, colour) in BOXES.items():
        ax.add_patch(
            FancyBboxPatch(
                (x - HALF_W, y - 0.42), 2 * HALF_W, 0.84, boxstyle="round,pad=0.05",
                facecolor=colour, edgecolor="#333333",
            )
        )  # fmt: skip
        ax.text(x, y, name, ha="center", va="center", fontsize=9)

    def arrow(a: str, b: str, label: str, start=(0, 0), end=(0, 0), rad=0.0, at=0.5, off=(0, 0)):
        p = box_edge(names[a], *start)
        q = box_edge(names[b], *end)
        ax.add_patch(
            FancyArrowPatch(
                p, q, arrowstyle="-|>", mutation_scale=14, color="#1f4e79",
                connectionstyle=f"arc3,rad={rad}", linewidth=1.4,
            )
        )  # fmt: skip
        mx = p[0] + (q[0] - p[0]) * at + off[0]
        my = p[1] + (q[1] - p[1]) * at + off[1]
        ax.text(mx, my, label, ha="center", va="center", fontsize=7.5, color="#1f4e79",
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 1})  # fmt: skip

    above = (0, 0.32)
    arrow("sim", "camera", "sim/depth, sim/ir", (0, -0.47), (0, 0.47))
    arrow("camera", "head-tracker", "camera/depth", (1.0, 0), (-1.0, 0), off=above)
    arrow("head-tracker", "motion-compensator", "head_tracker/pose\nT_cam_head", (1.0, 0),
          (-1.0, 0), off=(0, 0.4))  # fmt: skip
    arrow("motion-compensator", "ik-solver", "motion_compensator/goal\nT_base_coil", (1.0, 0),
          (-1.0, 0), off=(0, 0.4))  # fmt: skip
    arrow("ik-solver", "robot-driver", "ik_solver/joint_command", (0, 0.47), (0, -0.47))
    arrow("robot-driver", "sim", "robot_driver/servo (set-points)", (-1.0, 0.15), (1.0, 0.15),
          off=(0, 0.22))  # fmt: skip
    arrow("sim", "robot-driver", "sim/joint_state, sim/wrench", (1.0, -0.15), (-1.0, -0.15),
          off=(0, -0.22))  # fmt: skip
    arrow("robot-driver", "motion-compensator", "robot_driver/coil_pose,\nrobot_driver/wrench",
          (-0.6, -0.47), (0.4, 0.47), at=0.5, off=(-0.5, 0.05))  # fmt: skip
    arrow("calibrator", "motion-compensator", "calibrator/result\nT_base_cam", (0, 0.47),
          (0, -0.47))  # fmt: skip
    arrow("operator", "motion-compensator", "operator/request,\noperator/estop", (0.9, 0.2),
          (-0.6, -0.47), at=0.45)  # fmt: skip
    arrow("motion-compensator", "stimulator", "target, head and\ncoil poses", (0.6, -0.47),
          (-0.6, 0.47))  # fmt: skip
    ax.text(
        6.8, 5.05,
        "one process each on a zenoh bus; keys tmsbot/<rig>/<producer>/<topic>; "
        "every message carries the depth frame's stamp",
        ha="center", fontsize=9, style="italic",
    )  # fmt: skip
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(OUT)


if __name__ == "__main__":
    main()
