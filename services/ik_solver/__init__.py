"""ik_solver service: closed-form UR3/UR5/UR10 kinematics (kinematics.py), `tmsbot kin` (cli.py)."""
