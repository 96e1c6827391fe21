"""camera service."""
