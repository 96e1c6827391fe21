"""head_tracker service."""
