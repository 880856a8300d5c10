"""SPOC fleet: evolve sensor layouts and swarm behaviour, simulate, fly and export them."""

from .core import __version__

__all__ = ["__version__"]
