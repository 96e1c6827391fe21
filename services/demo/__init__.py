"""tmsbot demo: the whole simulated closed loop, stage by stage, with a report at the end."""
