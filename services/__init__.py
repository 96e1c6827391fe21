"""tmsbot services: the bus runtime, the service base and one subpackage per service."""
