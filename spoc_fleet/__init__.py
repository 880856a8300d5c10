"""SPOC fleet: evolve sensor layouts and swarm behaviour, simulate, fly and export them."""

__version__ = "0.1.0"
