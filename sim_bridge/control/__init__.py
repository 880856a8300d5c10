"""The FINken's embedded flight controller: targets -> attitude -> body rates -> motor mix (vectorised over copters)."""

from .controller import MODES, ControllerGains, FlightController, VehicleModel
from .modes import FlightMode
from .mixer import Mixer

__all__ = ["MODES", "ControllerGains", "FlightController", "FlightMode", "Mixer", "VehicleModel"]
