"""One simulated copter as a MAVLink autopilot on its own UDP socket (what PX4 / ArduPilot SITL look like).

As PX4 SITL, vehicle i sends to 127.0.0.1:(base_port + i) — a client listens with
`udpin://0.0.0.0:<port>` — and answers whoever talks to it. It wears one of two identities
(`identity.py`: every PX4/ArduPilot difference is a field there, read here). The vehicle is driven by the
runtime's single loop: `receive()` when its socket is readable, `update(time_s)` after every physics step; it
never blocks and never raises on what a peer sends (bad frames, unknown messages, wrong values are counted in
`stats`).

`MavlinkVehicle` composes one part per concern, each in its own module and owning its own state (`_init_*`):
`link` (socket, peers, dispatch), `param_protocol`, `commands` (arm, modes, take-off), `reboot`, `streams`
(what is sent when), `telemetry` and `distance_sensors` (the messages), `offboard` (setpoints, their timeout,
lockstep) and `gcs_failsafe`. The message, command and builder tables below are the union of theirs.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from spoc_fleet.core.fc_params import sim_copter_sysid

from . import ardupilot as ap
from .commands import Commands
from .distance_sensors import DistanceSensors
from .gcs_failsafe import GcsFailsafe
from .identity import IDLE, TAKEOFF, Identity
from .link import Link
from .offboard import Offboard
from .param_protocol import ParamProtocol
from .params import ParamTable
from .reboot import Reboot
from .streams import Streams
from .telemetry import Telemetry

# chosen: the FINken's home lab, Otto-von-Guericke-Universitaet Magdeburg (the thesis's swarm lab), ~55 m AMSL
DEFAULT_ORIGIN_LLA = (52.1395, 11.6455, 55.0)
PARTS = (Link, ParamProtocol, Commands, Reboot, Streams, Telemetry, DistanceSensors, Offboard, GcsFailsafe)


def _merged(table: str) -> dict:
    """One dispatch table from the parts' own (message id -> handler, command -> handler, message id -> builder)."""
    out: dict = {}
    for part in PARTS:
        out.update(getattr(part, table, {}))
    return out


class MavlinkVehicle(Link, ParamProtocol, Commands, Reboot, Streams, Telemetry, DistanceSensors, Offboard,
                     GcsFailsafe):
    """A MAVLink autopilot face for one `SimVehicle` of the world."""

    _handlers = _merged("HANDLERS")
    _commands = _merged("COMMANDS")
    _builders = _merged("BUILDERS")

    def __init__(self, copter_id: int, sim_vehicle, identity: Identity, params: ParamTable, *,
                 base_port: int = 14540, target_host: str = "127.0.0.1", bind_host: str = "0.0.0.0",
                 sysid: int | None = None, home_ned=(0.0, 0.0, 0.0), origin_lla=DEFAULT_ORIGIN_LLA,
                 sensors=(), sonar_interval_s: float = 0.1, min_distance_m: float = 0.0,
                 takeoff_alt_m: float = 5.0, instances=(), firmware: str = "spoc-fork"):
        self.copter_id = copter_id
        self.vehicle = sim_vehicle
        self.identity = identity
        self.params = params
        self.sysid = sysid if sysid is not None else sim_copter_sysid(copter_id)
        self.home_ned = np.asarray(home_ned, float)
        self.origin_lla = origin_lla
        self.sensors = tuple(sensors)  # (genome index, yaw_rad, fov_rad, range_m) of each enabled sensor
        # ArduPilot: the flight controller's rangefinder instances (spoc_fleet.core.rangefinders), altitude sonar first
        self.instances = tuple(instances)
        # the firmware's spelling of the companion link's stream rates and of the GCS id (SR2_/SYSID_MYGCS up
        # to 4.6 and in the fork, MAV3_/MAV_GCS_SYSID in 4.7)
        self.stream_prefix, self.gcs_sysid_param = ap.companion_names(firmware)
        self.sysid_param = ap.sysid_param(firmware) if identity.sysid_at_once else None
        self.takeoff_param, self.takeoff_param_to_m = ap.takeoff_param(firmware, identity)
        self.flight_sw_version = ap.flight_sw_version(firmware, identity)
        self.min_distance_m = min_distance_m
        self.ranges_m: np.ndarray | None = None  # latest readings per genome sensor, set by the runtime
        self.default_takeoff_alt_m = takeoff_alt_m
        self.stats: Counter[str] = Counter()
        self.mode = IDLE
        self.time_s = 0.0
        self._was_armed = False
        self.events: list[tuple[str, str]] = []  # (text, level) for the run's event log; the runtime publishes them
        self._init_link(target_host, base_port, bind_host)
        self._init_streams(sonar_interval_s)
        self._init_param_protocol()
        self._init_gcs_failsafe()
        self._init_distance_sensors()
        self._init_offboard()
        self._init_reboot()

    def update(self, time_s: float) -> None:
        """After a physics step: mode bookkeeping, the setpoint failsafe, and the streams that are due."""
        self.time_s = time_s
        st = self.vehicle.state()
        self._state = st
        if self.rebooting:
            self._was_armed = st.armed
            return
        if self._was_armed and not st.armed:  # disarmed by the vehicle itself (touchdown, idle timeout)
            self._disarmed()
        self._was_armed = st.armed
        if self.mode == TAKEOFF and st.mode != "takeoff":
            self.mode = self.identity.mode_after_takeoff
        self._setpoint_failsafe(time_s)
        if self.identity.gcs_failsafe:
            self._gcs_failsafe_check(st)
        self.service()
        self._send_due(time_s)
