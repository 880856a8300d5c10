"""The collision rule of thesis 6.1 at one instant, for the JSBSim backend and the lockstep world alike."""

from __future__ import annotations

import numpy as np

from spoc_fleet.core.mission import Mission


def collided_now(positions_ned, mission: Mission) -> bool:
    """Thesis 6.1 at one instant: two centres closer than the collision distance, or a copter below the floor."""
    p = np.asarray(positions_ned, float)
    d = p[:, None, :2] - p[None, :, :2]
    iu = np.triu_indices(p.shape[0], 1)
    return bool(np.any((d * d).sum(-1)[iu] < mission.vehicle.collision_distance_m ** 2)
                or np.any(p[:, 2] > -mission.scenario.collision_min_altitude_m))
