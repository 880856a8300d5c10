"""The domain that everything else stands on: genome, mission, behaviour, sensing, objectives, messages and
the bus, fleet files, the control law, errors and file I/O. Imports no other project package."""

__version__ = "0.1.0"
