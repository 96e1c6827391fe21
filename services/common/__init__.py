"""Pieces more than one service uses that are neither messages (schemas) nor the robot model:
the depth correction (fitted by the calibrator, applied by the camera) and the one run-time
door to the simulator."""
