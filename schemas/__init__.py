"""Message contract between tmsbot services: pydantic models and the key registry."""
