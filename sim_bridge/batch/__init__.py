"""The vectorised batch simulator: many runs of the swarm phase at once, for evolution."""

from spoc_fleet.core.backend import BatchResult
from spoc_fleet.core.episode import formation

from .simulator import BACKEND, simulate

__all__ = ["BACKEND", "BatchResult", "formation", "simulate"]
