"""robot_driver service."""
