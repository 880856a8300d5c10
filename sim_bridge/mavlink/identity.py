"""The two autopilot identities the MAVLink vehicle can wear: ArduPilot Copter and PX4.

Each maps the vehicle's flight modes to its custom_mode numbers (what HEARTBEAT shows and
DO_SET_MODE / SET_MODE ask for), and knows how that autopilot takes off and encodes parameters.
Numbers from ArduPilot's `Copter/mode.h` and PX4's `px4_custom_mode.h` (PROTOCOLS.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from ..control.modes import FlightMode

# The vehicle's own flight modes (what the copter does), independent of the autopilot's numbering.
IDLE, TAKEOFF, GUIDED, HOLD, BRAKE, LAND = (FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.GUIDED, FlightMode.HOLD,
                                            FlightMode.BRAKE, FlightMode.LAND)


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL, PX4_AUTO, PX4_ACRO, PX4_OFFBOARD, PX4_STABILIZED = 1, 2, 3, 4, 5, 6, 7
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_LAND = 1, 2, 3, 4, 5, 6

APM_STABILIZE, APM_ALT_HOLD, APM_GUIDED, APM_LOITER, APM_RTL, APM_LAND, APM_POSHOLD, APM_BRAKE = 0, 2, 4, 5, 6, 9, 16, 17


@dataclass(frozen=True)
class Identity:
    name: str
    autopilot: int  # MAV_AUTOPILOT_*
    mode_to_custom: dict[FlightMode, int]
    custom_to_mode: dict[int, FlightMode]
    param_bytewise: bool  # PX4 packs integer parameters bit for bit into the float; ArduPilot casts
    takeoff_param: str  # the parameter that holds the take-off altitude when the command gives none
    extra_params: tuple[tuple[str, float, int, str], ...] = field(default=())

    def custom_mode(self, mode: FlightMode) -> int:
        return self.mode_to_custom[mode]

    def mode_for(self, custom_main: int, custom_sub: int = 0) -> FlightMode | None:
        """The vehicle mode a DO_SET_MODE (param2 main, param3 sub) asks for, or None when not supported."""
        if self.autopilot == mav.MAV_AUTOPILOT_PX4:
            return self.custom_to_mode.get(px4_mode(int(custom_main), int(custom_sub)))
        return self.custom_to_mode.get(int(custom_main))

    def mode_for_custom(self, custom_mode: int) -> FlightMode | None:
        """The vehicle mode of a SET_MODE message's full custom_mode."""
        return self.custom_to_mode.get(int(custom_mode))

    @property
    def capabilities(self) -> int:
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
        return caps | (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.param_bytewise
                       else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)


ARDUPILOT = Identity(
    name="ardupilot",
    autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    # ArduPilot takes off in GUIDED and stays there; MAVSDK's offboard start asks for GUIDED, stop for BRAKE.
    mode_to_custom={IDLE: APM_STABILIZE, TAKEOFF: APM_GUIDED, GUIDED: APM_GUIDED, HOLD: APM_LOITER,
                    BRAKE: APM_BRAKE, LAND: APM_LAND},
    custom_to_mode={APM_STABILIZE: IDLE, APM_GUIDED: GUIDED, APM_LOITER: HOLD, APM_POSHOLD: HOLD,
                    APM_ALT_HOLD: HOLD, APM_BRAKE: BRAKE, APM_LAND: LAND},
    param_bytewise=False,
    takeoff_param="PILOT_TKOFF_ALT",
)

PX4 = Identity(
    name="px4",
    autopilot=mav.MAV_AUTOPILOT_PX4,
    mode_to_custom={IDLE: px4_mode(PX4_AUTO, PX4_AUTO_LOITER), TAKEOFF: px4_mode(PX4_AUTO, PX4_AUTO_TAKEOFF),
                    GUIDED: px4_mode(PX4_OFFBOARD), HOLD: px4_mode(PX4_AUTO, PX4_AUTO_LOITER),
                    BRAKE: px4_mode(PX4_AUTO, PX4_AUTO_LOITER), LAND: px4_mode(PX4_AUTO, PX4_AUTO_LAND)},
    custom_to_mode={px4_mode(PX4_OFFBOARD): GUIDED, px4_mode(PX4_AUTO, PX4_AUTO_LOITER): HOLD,
                    px4_mode(PX4_POSCTL): HOLD, px4_mode(PX4_AUTO, PX4_AUTO_LAND): LAND,
                    px4_mode(PX4_AUTO, PX4_AUTO_TAKEOFF): TAKEOFF},
    param_bytewise=True,
    takeoff_param="MIS_TAKEOFF_ALT",
)

IDENTITIES = {"ardupilot": ARDUPILOT, "px4": PX4}
