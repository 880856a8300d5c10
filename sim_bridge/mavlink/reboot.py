"""MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as the real ArduCopter does it (`ardupilot.FORCE_REBOOT_MAGIC`, `REBOOT_S`):
refused while armed, ACK, silent and deaf for the measured 1.2 s, then up again with its parameters kept and the
values ArduPilot reads at boot only (PRX1_TYPE, RNGFNDn_TYPE) read anew. docs/simulation-mavlink.md."""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from . import ardupilot as ap
from .commands import _int
from .identity import IDLE


class Reboot:
    """The reboot command, the rebooting state every other part checks (`rebooting`), and the boot."""

    def _init_reboot(self) -> None:
        """Wall time the rebooted firmware is up again; sim time of the last boot (time_boot_ms counts from it);
        the values read at boot only."""
        self._rebooting_until: float | None = None
        self._reboot_after_ack = False
        self._boot_s = 0.0
        self._boot_values = self._boot_snapshot()

    def _cmd_reboot(self, p) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as GCS_Common.cpp handle_preflight_reboot (ardupilot.FORCE_REBOOT_MAGIC):
        FAILED while armed (param6 = the magic forces it: the motors stop), UNSUPPORTED unless param1 is 1 or 3,
        else ACCEPTED and, once the ACK is out, the reboot (`_begin_reboot`)."""
        if not self.identity.reboots:
            return mav.MAV_RESULT_UNSUPPORTED
        armed = self.vehicle.state().armed
        if armed and _int(p[5]) != ap.FORCE_REBOOT_MAGIC:
            return mav.MAV_RESULT_FAILED
        if p[0] not in ap.REBOOT_ACTIONS:
            return mav.MAV_RESULT_UNSUPPORTED
        if armed:
            self.vehicle.disarm(force=True)
        self._reboot_after_ack = True
        return mav.MAV_RESULT_ACCEPTED

    def _begin_reboot(self) -> None:
        """The firmware stops: silent, deaf, for ardupilot.REBOOT_S of wall time (what a ground station waits in)."""
        self.stats["reboots"] += 1
        self._rebooting_until = time.monotonic() + ap.REBOOT_S
        self._param_queue = None

    @property
    def rebooting(self) -> bool:
        """True while the firmware reboots; the first call after REBOOT_S boots it (`_boot`)."""
        if self._rebooting_until is None:
            return False
        if time.monotonic() < self._rebooting_until:
            return True
        self._boot()
        return False

    def _boot(self) -> None:
        """Up again as the real SITL comes back: parameters kept (eeprom), boot-only values read now, disarmed in
        STABILIZE, requested message rates and the GCS-failsafe state gone, time_boot_ms from 0, no peers."""
        self._rebooting_until = None
        self._boot_s = self.time_s
        self._boot_values = self._boot_snapshot()
        self.mode = IDLE  # INITIAL_MODE 0 = STABILIZE
        self._following, self._pending_setpoint, self._last_setpoint_s = False, None, -math.inf
        self._accel_target = np.zeros(3)
        self._interval_override.clear()
        self._refresh_intervals()
        self._next_due = dict.fromkeys(self._next_due, self.time_s)
        self._gcs_heartbeat_s, self._gcs_failsafe = None, False
        self._proximity_ever_valid.clear()
        self._peers.seen.clear()

    def _boot_snapshot(self) -> dict[str, float | None]:
        """The values ArduPilot reads at boot only (ardupilot.PROXIMITY_TYPE, each instance's RNGFNDn_TYPE)."""
        names = [ap.PROXIMITY_TYPE] + [row.prefix + "TYPE" for row in self.instances]
        return {n: self.params.get(n) for n in names}

    def _instance_enabled(self, row) -> bool:
        """A rangefinder instance sends only if its driver was found at boot and its TYPE is not 0 now."""
        name = row.prefix + "TYPE"
        at_boot, now = self._boot_values.get(name), self.params.get(name)
        return (at_boot is None or at_boot != 0) and (now is None or now != 0)

    COMMANDS = {mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot}
