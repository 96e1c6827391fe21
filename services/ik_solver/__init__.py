"""ik_solver service: the node answering coil goals with joints from tmsbot.robot, `tmsbot kin`."""
