"""The vectorised batch simulator: many runs of the swarm phase at once, for evolution."""

from .simulator import BatchResult, formation, simulate

__all__ = ["BatchResult", "formation", "simulate"]
