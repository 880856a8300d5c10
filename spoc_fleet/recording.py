"""Rerun recordings (`.rrd`) of a swarm run over sim time: copters, trails, sensor cones, range rays, forces.

Rays and forces are recomputed from the recorded poses with the one sensing and behaviour
implementation (noise-free), unless the caller passes the readings the copters really had.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .core.behaviour import swarm_force
from .core.fileio import atomic_path
from .core.genome import Genome, genome_arrays
from .core.mission import Mission
from .core.episode import sense, sensor_bearings

TRAIL_S = 5.0
TRAJECTORY_COLUMNS = ("t_s", "copter", "north_m", "east_m", "down_m")


def write_trajectory_csv(path: Path, times_s, positions_ned, field: str = "--trajectory-out") -> None:
    """CSV with columns t_s,copter,north_m,east_m,down_m (copter 0 is the leader); positions (T, C, 3)."""
    pos = np.asarray(positions_ned)
    with atomic_path(Path(path), field) as tmp, open(tmp, "w") as f:
        f.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        for ti, t in enumerate(times_s):
            for c in range(pos.shape[1]):
                n, e, d = pos[ti, c]
                f.write(f"{t:.3f},{c},{n:.4f},{e:.4f},{d:.4f}\n")


def _cone_outline(mount, bearing, half_fov, range_m, n=8):
    """A wedge outline in the horizontal plane: apex, arc, apex (N, 3)."""
    ang = np.linspace(bearing - half_fov, bearing + half_fov, n)
    arc = np.stack([mount[0] + range_m * np.cos(ang), mount[1] + range_m * np.sin(ang), np.full(n, mount[2])], -1)
    return np.vstack([mount, arc, mount])


def write_rerun(path: Path, times_s, positions_ned, genome: Genome, mission: Mission, yaws_rad=None,
                readings_m=None, detected=None, application_id: str = "spoc_fleet", every: int = 1) -> None:
    """Write a recording of positions (T, C, 3) at times (T,); yaws (T, C) default to the mission's heading."""
    import rerun as rr

    times_s = np.asarray(times_s, float)
    pos = np.asarray(positions_ned, float)
    t_n, c = pos.shape[:2]
    genes = genome_arrays([genome], mission)
    if yaws_rad is None:
        yaws_rad = np.full((t_n, c), math.radians(mission.scenario.initial_yaw_deg))
    if readings_m is None:  # noise-free readings at the recorded poses
        readings_m, detected, bearing = sense(pos, yaws_rad, genes, mission)  # (T, C, S)
    else:
        bearing = sensor_bearings(yaws_rad, genes)
    leader = np.zeros((t_n, c, 2))
    leader[:, 0] = mission.leader_force_ne
    rep = lambda x: np.repeat(x, t_n, axis=0)  # noqa: E731
    forces = swarm_force(rep(genes.ar_id), rep(genes.pa), rep(genes.pb), rep(genes.pc), readings_m, detected,
                         bearing, leader)
    colours = np.array([[150, 150, 150]] + [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
                                            [148, 103, 189], [140, 86, 75], [227, 119, 194]] * (c // 7 + 1))[:c]
    r_frame = mission.vehicle.frame_radius_m
    rec = rr.RecordingStream(application_id, recording_id=f"{genome.sha256()[:16]}")
    with atomic_path(Path(path), "rerun recording") as tmp:
        rec.save(str(tmp))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)  # NED
        rec.log("world/info", rr.TextDocument(f"AR {genome.ar_function}, Pa={genome.pa:.3g}, Pb={genome.pb:.3g}, "
                                              f"{genome.n_enabled} sensors, {c} copters, genome {genome.sha256()[:12]}"),
                static=True)
        trail_n = max(2, int(TRAIL_S / max(np.median(np.diff(times_s)) if t_n > 1 else 1.0, 1e-6)))
        for k in range(0, t_n, every):
            rec.set_time("sim_time", duration=float(times_s[k]))
            p = pos[k]
            rec.log("world/copters", rr.Points3D(p, colors=colours, radii=r_frame,
                                                 labels=["leader"] + [str(i) for i in range(1, c)]))
            lo = max(0, k - trail_n)
            rec.log("world/trails", rr.LineStrips3D([pos[lo : k + 1, i] for i in range(c)], colors=colours))
            cones, rays = [], []
            for i in range(c):
                for s in np.flatnonzero(genes.enabled[0]):
                    b = bearing[k, i, s]
                    mount = p[i] + r_frame * np.array([math.cos(b), math.sin(b), 0.0])
                    cones.append(_cone_outline(mount, b, genes.half_fov_rad[0, s], genes.range_m[0, s]))
                    if detected[k, i, s]:
                        rays.append((mount, readings_m[k, i, s] * np.array([math.cos(b), math.sin(b), 0.0])))
            rec.log("world/cones", rr.LineStrips3D(cones, colors=[[80, 120, 255, 60]], radii=0.01))
            if rays:
                rec.log("world/rays", rr.Arrows3D(origins=[o for o, _ in rays], vectors=[v for _, v in rays],
                                                  colors=[[255, 200, 0]], radii=0.02))
            else:
                rec.log("world/rays", rr.Clear(recursive=False))
            vec = np.concatenate([forces[k], np.zeros((c, 1))], axis=1)
            rec.log("world/forces", rr.Arrows3D(origins=p, vectors=vec, colors=[[220, 30, 30]], radii=0.03))
        rec.flush()
        rec.disconnect()


class LiveRecording:
    """Copters and their trails streamed to a rerun viewer while they fly (`fly --rerun`).

    `spawn=True` starts a viewer (needs a display); otherwise the stream goes to `path` (same data).
    """

    def __init__(self, n_copters: int, spawn: bool = True, path: Path | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("spoc_fleet_fly_live")
        if spawn:
            self.rec.spawn()
        else:
            self.rec.save(str(path))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        self.trails: list[list] = [[] for _ in range(n_copters)]

    def pose(self, copter_id: int, time_s: float, position_ned) -> None:
        rr = self.rr
        if not 0 <= copter_id < len(self.trails):
            return
        trail = self.trails[copter_id]
        trail.append(tuple(position_ned))
        del trail[:-50]  # 5 s at 10 Hz
        self.rec.set_time("sim_time", duration=float(time_s))
        colour = [150, 150, 150] if copter_id == 0 else [31, 119, 180]
        self.rec.log(f"world/copter/{copter_id}", rr.Points3D([position_ned], colors=[colour], radii=0.18))
        if len(trail) > 1:
            self.rec.log(f"world/trail/{copter_id}", rr.LineStrips3D([trail], colors=[colour]))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
