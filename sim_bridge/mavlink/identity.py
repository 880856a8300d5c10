"""The two autopilot identities the MAVLink vehicle can wear: ArduPilot Copter and PX4.

Each maps the vehicle's flight modes to its custom_mode numbers (what HEARTBEAT shows and
DO_SET_MODE / SET_MODE ask for), and holds every other way the two autopilots differ as data or a small
callable: take-off, setpoint handling and its timeout, yaw, streams, extra messages, the GCS failsafe, the
rangefinder messages, the version it reports. The vehicle (`vehicle.py`) reads these fields; it never asks
which autopilot it is. Numbers from ArduPilot's `Copter/mode.h` and PX4's `px4_custom_mode.h` (PROTOCOLS.md);
the ArduPilot behaviours from its source as named in `ardupilot.py`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from ..control.modes import FlightMode
from . import ardupilot as ap
from .params import ParamEntry, ardupilot_identity_params, px4_params

# The vehicle's own flight modes (what the copter does), independent of the autopilot's numbering.
IDLE, TAKEOFF, GUIDED, HOLD, BRAKE, LAND = (FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.GUIDED, FlightMode.HOLD,
                                            FlightMode.BRAKE, FlightMode.LAND)


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_SETPOINT_TIMEOUT_S = 0.5  # PX4 identity: no setpoint for this long while following them -> hold
# messages only the ArduPilot identity sends (MAVSDK asks ArduPilot for EKF_STATUS_REPORT with set_rate_health)
APM_EXTRA_MESSAGES = (mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT)


def _version(major: int, minor: int, patch: int) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major, minor, patch, FIRMWARE_VERSION_TYPE_OFFICIAL (255)."""
    return (major << 24) | (minor << 16) | (patch << 8) | 255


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
    takeoff_param_to_m: float  # its unit in m (ArduPilot's PILOT_TKOFF_ALT is in cm, PX4's MIS_TAKEOFF_ALT in m)
    # DO_SET_MODE (param2 main, param3 sub) -> the full custom_mode (PX4 packs both, ArduPilot has main only)
    custom_mode_of: Callable[[int, int], int]
    # MAV_CMD_NAV_TAKEOFF: ArduPilot takes off only in GUIDED, param7 the altitude above home; PX4 in any mode,
    # param7 AMSL and NaN for "the take-off parameter's altitude"
    takeoff_needs_guided: bool
    takeoff_alt_amsl: bool
    mode_after_takeoff: FlightMode  # ArduPilot stays in GUIDED after its take-off; PX4 holds (AUTO.LOITER)
    # GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned (ArduPilot): setpoints only in GUIDED, and
    # an unsupported frame or a force setpoint stops the copter; PX4 ignores what it cannot follow
    guided_setpoint_checks: bool
    guided_entry_clears_targets: bool  # ModeGuided::init zeroes the targets (ArduPilot)
    offboard_needs_setpoints: bool  # PX4 refuses OFFBOARD without a setpoint in the last setpoint timeout
    setpoint_timeout_s: Callable[[object], float]  # from the parameter table: GUID_TIMEOUT (ArduPilot) or 0.5 s
    # what the loss of setpoints does: GUIDED = stop and stay in GUIDED, silently (ArduPilot); HOLD = leave
    # offboard for hold with a STATUSTEXT (PX4)
    setpoint_timeout_mode: FlightMode
    auto_yaw: bool  # a setpoint without yaw turns the copter as WP_YAW_BEHAVIOR says (ArduPilot); PX4 holds yaw
    # streams: True = by SRn_ stream groups (REQUEST_DATA_STREAM, nothing by default, HEARTBEAT at 1 Hz always:
    # ArduPilot); False = PX4's default set at fixed rates on every link
    stream_groups: bool
    extra_messages: tuple[int, ...]  # messages only this autopilot sends
    gcs_failsafe: bool  # FS_GCS_ENABLE / FS_GCS_TIMEOUT on heartbeats of the GCS id (ArduPilot)
    rangefinder_instances: bool  # DISTANCE_SENSOR per flight-controller rangefinder instance (ArduPilot)
    flight_sw_version: int  # AUTOPILOT_VERSION.flight_sw_version
    # parameters: does the firmware choice (stock Copter 4.x or the fork) apply (ArduPilot), or does the identity
    # always serve the fork's file (PX4); the firmware defaults served first, and the identity's own ids last
    firmwares: bool
    firmware_defaults: Callable[[], list[ParamEntry]]
    identity_params: Callable[[int, float], list[ParamEntry]]  # (system id, take-off altitude m)
    extra_params: tuple[tuple[str, float, int, str], ...] = field(default=())
    # arming refusals: the modes it will not arm in, and how a refusal reads (ArduPilot: AP_Arming::arm runs its
    # checks with "Arm: " before each failure, arm_checks says "<MODE> mode not armable", and
    # handle_command_component_arm_disarm answers MAV_RESULT_FAILED)
    unarmable_modes: tuple[FlightMode, ...] = (LAND,)
    arm_text: str = "PreArm: {}"
    arm_mode_text: str = "vehicle in {} mode"
    arm_refused_result: int = mav.MAV_RESULT_DENIED
    # ArduPilot never changes mode on a disarm (after a landing it stays in LAND, not armable); PX4 goes idle
    disarm_keeps_mode: bool = False
    # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN reboots it (ArduPilot: GCS_Common.cpp handle_preflight_reboot, the vehicle's
    # `_cmd_reboot`); PX4 answers UNSUPPORTED here
    reboots: bool = False
    # a PARAM_SET of its own system id (MAV_SYSID / SYSID_THISMAV) takes effect at once (ArduPilot: GCS::update_send
    # copies the parameter into mavlink_system.sysid every loop), the confirming PARAM_VALUE already from the new id
    sysid_at_once: bool = False

    def flown_firmware(self, firmware: str) -> str:
        """The firmware whose parameters the copters serve when `firmware` is asked for: the choice itself where it
        applies (ArduPilot), else the fork's file (PX4). The one rule for the world, fly --sim and rehearse."""
        return firmware if self.firmwares else "spoc-fork"

    def custom_mode(self, mode: FlightMode) -> int:
        return self.mode_to_custom[mode]

    def mode_for(self, custom_main: int, custom_sub: int = 0) -> FlightMode | None:
        """The vehicle mode a DO_SET_MODE (param2 main, param3 sub) asks for, or None when not supported."""
        return self.custom_to_mode.get(self.custom_mode_of(int(custom_main), int(custom_sub)))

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
    takeoff_param_to_m=0.01,
    custom_mode_of=lambda main, sub: main,
    takeoff_needs_guided=True,
    takeoff_alt_amsl=False,
    mode_after_takeoff=GUIDED,
    guided_setpoint_checks=True,
    guided_entry_clears_targets=True,
    offboard_needs_setpoints=False,
    setpoint_timeout_s=ap.guided_timeout_s,
    setpoint_timeout_mode=GUIDED,
    auto_yaw=True,
    stream_groups=True,
    extra_messages=APM_EXTRA_MESSAGES,
    gcs_failsafe=True,
    rangefinder_instances=True,
    flight_sw_version=_version(4, 5, 7),
    firmwares=True,
    firmware_defaults=ap.firmware_params,
    identity_params=ardupilot_identity_params,
    unarmable_modes=(BRAKE, LAND),  # ArduCopter mode_brake.h / mode_land allows_arming() false (+ RTL, AUTO, ...)
    arm_text="Arm: {}",
    arm_mode_text="{} mode not armable",
    arm_refused_result=mav.MAV_RESULT_FAILED,
    disarm_keeps_mode=True,
    reboots=True,
    sysid_at_once=True,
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
    takeoff_param_to_m=1.0,
    custom_mode_of=px4_mode,
    takeoff_needs_guided=False,
    takeoff_alt_amsl=True,
    mode_after_takeoff=HOLD,
    guided_setpoint_checks=False,
    guided_entry_clears_targets=False,
    offboard_needs_setpoints=True,
    setpoint_timeout_s=lambda params: PX4_SETPOINT_TIMEOUT_S,
    setpoint_timeout_mode=HOLD,
    auto_yaw=False,
    stream_groups=False,
    extra_messages=(),
    gcs_failsafe=False,
    rangefinder_instances=False,
    flight_sw_version=_version(1, 15, 0),
    firmwares=False,
    firmware_defaults=list,
    identity_params=px4_params,
)

IDENTITIES = {"ardupilot": ARDUPILOT, "px4": PX4}  # one per core.firmware.AUTOPILOTS (tests/test_closed_sets.py)
