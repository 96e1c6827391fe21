"""ik_solver service."""
