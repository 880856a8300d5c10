"""ArduPilot's GCS failsafe (ArduCopter/events.cpp failsafe_gcs_check): heartbeats of the GCS id (SYSID_MYGCS /
MAV_GCS_SYSID) counted, and LAND when they stop for FS_GCS_TIMEOUT while flying, judged on sim and wall time
(`ardupilot.gcs_heartbeat_lost`). The PX4 identity has none."""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from spoc_fleet.core.fc_params import is_gcs_sysid

from . import ardupilot as ap
from .identity import LAND


class GcsFailsafe:
    """Watches the GCS id's heartbeats and lands the copter when they stop."""

    def _init_gcs_failsafe(self) -> None:
        self._gcs_heartbeat_s: float | None = None  # last HEARTBEAT from SYSID_MYGCS (GCS failsafe)
        self._gcs_heartbeat_wall_s = 0.0
        self._gcs_failsafe = False

    def _on_heartbeat(self, m) -> None:
        if self.identity.gcs_failsafe and is_gcs_sysid(self.params, self.gcs_sysid_param, m.get_srcSystem()):
            self._gcs_heartbeat_s = self.time_s  # GCS::sysid_mygcs_seen (only SYSID_MYGCS / MAV_GCS_SYSID counts)
            self._gcs_heartbeat_wall_s = time.monotonic()

    def _gcs_failsafe_check(self, st) -> None:
        """ArduCopter/events.cpp failsafe_gcs_check: with FS_GCS_ENABLE set, once a HEARTBEAT from SYSID_MYGCS has
        been seen, none for FS_GCS_TIMEOUT s while armed and flying -> the failsafe action. 5 = LAND; the others
        (RTL, SmartRTL, brake) are not modelled here and land too."""
        enable = int(self.params.get("FS_GCS_ENABLE") or 0)
        if not enable or self._gcs_heartbeat_s is None:
            return
        timeout_s = float(self.params.get("FS_GCS_TIMEOUT") or 5.0)
        lost = ap.gcs_heartbeat_lost(self.time_s - self._gcs_heartbeat_s,
                                     time.monotonic() - self._gcs_heartbeat_wall_s, timeout_s)
        if lost and not self._gcs_failsafe and st.armed and not st.on_ground and self.mode != LAND:
            self._gcs_failsafe = True
            self.stats["gcs_failsafes"] += 1
            self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_CRITICAL, b"GCS Failsafe"))
            self._set_mode(LAND)
            gcs = int(self.params.get(self.gcs_sysid_param) or 255)
            self.events.append((f"flight controller: GCS failsafe, landing (no heartbeat from system {gcs} "
                                f"for {timeout_s:g} s)", "error"))
        elif not lost:
            self._gcs_failsafe = False

    HANDLERS = {mav.MAVLINK_MSG_ID_HEARTBEAT: _on_heartbeat}
