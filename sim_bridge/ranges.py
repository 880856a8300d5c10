"""Proximity readings of the world's copters from their true poses (thesis Algorithm 3 + the sonar noise).

The one sensing implementation (`spoc_fleet.core.sensing`) with a batch of one run; the same readings feed
the Zenoh `ranges` messages and the MAVLink DISTANCE_SENSOR stream, as on the real copter where one
sonar reading reaches both the flight controller and the companion.
"""

from __future__ import annotations

import numpy as np

from spoc_fleet.core.genome import Genome, genome_arrays
from spoc_fleet.core.messages import RangesMessage
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.episode import sense


def true_and_noisy_ranges(positions_ned, yaws_rad, genome: Genome, mission: Mission, normal, uniform):
    """Readings of every sensor of every copter: positions (C, 3), yaws (C,), draws (C, S) -> (C, S) twice.

    Returns (readings_m, detected); a disabled sensor, or one that sees nothing, reads its range.
    """
    noisy, det, _ = sense(np.asarray(positions_ned, float)[None], np.asarray(yaws_rad, float)[None],
                          genome_arrays([genome], mission), mission, np.asarray(normal)[None], np.asarray(uniform)[None])
    return noisy[0], det[0]


class RangeService:
    """Samples the swarm's ranges at the catalogue's update rate, with one seeded generator for the run."""

    def __init__(self, genome: Genome, mission: Mission, n_copters: int, rng: np.random.Generator,
                 source: str = ""):
        self.genome = genome
        self.mission = mission
        self.n_copters = n_copters
        self.rng = rng
        self.source = source
        self.interval_s = 1.0 / mission.sensors.update_rate_hz
        self.next_due_s = 0.0
        self.enabled_index = tuple(int(i) for i in np.flatnonzero(genome.enabled))
        self.max_range_m = tuple(float(genome.sensors[i].range_m) for i in self.enabled_index)
        self._genes = genome_arrays([genome], mission)
        self._sha = genome.sha256()
        self.latest_m: np.ndarray = np.broadcast_to(self._genes.range_m[0], (n_copters, self._genes.range_m.shape[1])).copy()
        self.latest_time_s = -1.0

    def due(self, time_s: float) -> bool:
        return time_s + 1e-9 >= self.next_due_s

    def sample(self, time_s: float, positions_ned, yaws_rad) -> np.ndarray:
        """Draw one reading per sensor of every copter now; (C, S) metres, disabled sensors at their range."""
        s = self._genes.range_m.shape[1]
        normal = self.rng.standard_normal((self.n_copters, s))
        uniform = self.rng.random((self.n_copters, s))
        self.latest_m, _ = true_and_noisy_ranges(positions_ned, yaws_rad, self.genome, self.mission, normal, uniform)
        self.latest_time_s = time_s
        while self.next_due_s <= time_s + 1e-9:
            self.next_due_s += self.interval_s
        return self.latest_m

    def message(self, copter_id: int) -> RangesMessage:
        """The latest readings of one copter as a bus message (enabled sensors only)."""
        row = self.latest_m[copter_id]
        return RangesMessage(
            copter_id=copter_id,
            time_s=max(self.latest_time_s, 0.0),
            source=self.source,
            sensor_index=self.enabled_index,
            ranges_m=tuple(min(float(row[i]), m) for i, m in zip(self.enabled_index, self.max_range_m)),
            max_range_m=self.max_range_m,
            genome_sha256=self._sha,
        )
