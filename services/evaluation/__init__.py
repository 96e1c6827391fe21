"""The lab's acceptance test, judged without the simulator's truth: the phantom robot's joint
log (``tmsbot run phantom``), the robot-to-robot calibration (``tmsbot calibrate robots``) and
the evaluation of a recording against the phantom's kinematics (``tmsbot evaluate``)."""
