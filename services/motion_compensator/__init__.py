"""motion_compensator service."""
