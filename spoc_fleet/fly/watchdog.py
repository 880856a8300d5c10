"""The agent's own watchdog: hold (then land) when its control loop stalls while MAVSDK keeps the setpoint alive.

MAVSDK resends the last offboard setpoint every 50 ms from its own thread (offboard_impl.cpp,
SEND_INTERVAL_S) for as long as the process lives, so neither ArduPilot's GUID_TIMEOUT nor PX4's offboard
loss timeout fires when only the agent's control loop hangs: the copter would keep the last acceleration.
This thread does not need the event loop: it watches the loop's ticks and, when they stop for `timeout_s`
(wall), calls `on_stall` from its own thread (the agent stops offboard = hold, or lands).
"""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger("spoc_fleet.agent")


class ControlWatchdog:
    def __init__(self, timeout_s: float, on_stall, clock=time.monotonic):
        self.timeout_s = float(timeout_s)
        self.on_stall = on_stall
        self.clock = clock
        self._last = clock()
        self._armed = False
        self.fired = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control-watchdog", daemon=True)
        self._thread.start()

    def tick(self) -> None:
        """The control loop ran (call once per iteration)."""
        self._last = self.clock()

    def arm(self) -> None:
        """Watch from now on (offboard streaming has started)."""
        self._last = self.clock()
        self._armed = True

    def disarm(self) -> None:
        self._armed = False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        period = min(0.05, self.timeout_s / 4)
        while not self._stop.wait(period):
            age = self.clock() - self._last
            if self._armed and not self.fired.is_set() and age > self.timeout_s:
                self.fired.set()
                try:
                    self.on_stall(age)
                except Exception as exc:  # the watchdog must never die silently
                    log.error("watchdog action failed: %s", exc)
