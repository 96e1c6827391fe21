"""PyBullet world emulating a UR robot, a Kinect v2 and a moving head, with ground truth."""
