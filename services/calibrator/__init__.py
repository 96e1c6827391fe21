"""calibrator service."""
