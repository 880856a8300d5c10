"""The swarm phase of a batch of runs as one compiled function: no Python per tick.

Per run and control tick: sector sensing (each ordered pair of copters once, only the sonars whose cone can
hold that bearing, a neighbour grid for big swarms) -> sonar noise and dropouts -> Algorithm 1 -> acceleration
command into the latency ring buffer. Per physics step: first-order lag, drag, Ornstein-Uhlenbeck gust, speed
limit, collisions among the pairs that can meet within the tick. Randomness is counter-based (`rng`), so no draw
is stored and a run gives the same result in any batch.

Algorithm 1 and 3 are not written here: `cone_test`, `sonar_error` (spoc_fleet sensing), `ar_magnitude` and
`acceleration_scalar` (spoc_fleet behaviour) are compiled from the same source the numpy API runs.
"""

from __future__ import annotations

import hashlib
import inspect
import math
from pathlib import Path

import numba
import numpy as np

from spoc_fleet.core import behaviour, episode as episode_model, sensing
from spoc_fleet.core.rebind import rebound

from . import rng
from .rng import STREAM_GUST, STREAM_SONAR, gust_draws, sonar_draws, stream_key

def compile_kernel(fn):
    """numba-compile a plain-Python kernel of spoc_fleet (which imports no numba), and the kernels it calls.

    The kernel's own code object is compiled with its module's globals, except that every function of that
    module it calls is replaced by that function compiled the same way, so the source stays the one numpy runs.
    """
    callees = {name: compile_kernel(callee) for name in fn.__code__.co_names
               if inspect.isfunction(callee := fn.__globals__.get(name)) and callee.__module__ == fn.__module__}
    clone = rebound(fn, **callees)
    return numba.njit(error_model="numpy")(clone)


KERNELS = (sensing.cone_test, sensing.sonar_error, behaviour.ar_magnitude, behaviour.damped_force_scalar,
           behaviour.acceleration_scalar, episode_model.centres_collide)
cone_test, sonar_error, ar_magnitude, damped_force_scalar, acceleration_scalar, centres_collide = (
    compile_kernel(k) for k in KERNELS)

SECTOR_BINS = 64  # angular bins of the sector lookup: bin -> the sonars whose cone overlaps it
GRID_MIN_COPTERS = 32  # from this swarm size on, pairs come from a neighbour grid instead of all pairs


@numba.njit(cache=True, inline="always")
def diamond_angle(u, v):
    """A monotone stand-in for atan2(v, u) in [0, 4) (0 at +u, 1 at +v, ...): one division, no trig."""
    if v >= 0.0:
        return v / (u + v) if u >= 0.0 else 1.0 - u / (v - u)
    return 2.0 - v / (-u - v) if u < 0.0 else 3.0 + u / (u - v)


@numba.njit(cache=True)
def _diamond_to_rad(d):
    """The angle [rad] of diamond angle d (the inverse of `diamond_angle`)."""
    q = int(d)
    f = d - q
    u, v = (1.0 - f, f) if q % 4 == 0 else ((-f, 1.0 - f) if q % 4 == 1 else ((f - 1.0, -f) if q % 4 == 2 else (f, f - 1.0)))
    a = math.atan2(v, u)
    return a if a >= 0.0 or q == 0 else a + 2.0 * math.pi


@numba.njit(cache=True)
def _sector_table(yaw_rad, half_fov_rad, enabled, bins):
    """CSR table: sensors whose cone (yaw +- half FOV, in the copter frame) overlaps bin k, the bins being equal
    steps of the diamond angle (so a bearing's bin needs no atan2); each bin's true angles decide membership."""
    ns = yaw_rad.shape[0]
    step = 4.0 / bins
    start = np.zeros(bins + 1, np.int64)
    members = np.empty(bins * ns, np.int64)
    n = 0
    for k in range(bins):
        start[k] = n
        lo = _diamond_to_rad(k * step)
        hi = 2.0 * math.pi if k == bins - 1 else _diamond_to_rad((k + 1) * step)
        centre, half_width = 0.5 * (lo + hi), 0.5 * (hi - lo)
        for s in range(ns):
            if not enabled[s]:
                continue
            d = (yaw_rad[s] - centre + math.pi) % (2.0 * math.pi) - math.pi
            if abs(d) <= half_fov_rad[s] + half_width + 1e-6:
                members[n] = s
                n += 1
    start[bins] = n
    return start, members


@numba.njit(cache=True)
def _grid(px, py, cell):
    """Copters sorted by neighbour-grid cell: (sorted cell keys, copter order, cell x, cell y)."""
    nc = px.shape[0]
    cx = np.empty(nc, np.int64)
    cy = np.empty(nc, np.int64)
    keys = np.empty(nc, np.int64)
    for i in range(nc):
        cx[i] = int(math.floor(px[i] / cell))
        cy[i] = int(math.floor(py[i] / cell))
        keys[i] = (cx[i] + (1 << 30)) * (1 << 32) + (cy[i] + (1 << 30))
    order = np.argsort(keys)
    return keys[order], order, cx, cy


@numba.njit(cache=True)
def _neighbours(i, px, py, sorted_keys, order, cx, cy, out):
    """Copters in the 3 x 3 grid cells around copter i (i itself excluded) into out; returns their count."""
    n = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            key = (cx[i] + dx + (1 << 30)) * (1 << 32) + (cy[i] + dy + (1 << 30))
            k = np.searchsorted(sorted_keys, key)
            while k < sorted_keys.shape[0] and sorted_keys[k] == key:
                j = order[k]
                if j != i:
                    out[n] = j
                    n += 1
                k += 1
    return n


# The model's scalars, packed into one float64 vector `fp` and one int64 vector `ip` (see simulator._episode).
(F_DT, F_ALPHA, F_DRAG, F_GUST_DECAY, F_GUST_KICK, F_MAX_SPEED, F_MAX_ACCEL, F_COLLISION, F_FRAME, F_MIN_READING,
 F_NOISE_SD, F_NOISE_FRACTION, F_RESOLUTION, F_DROPOUT, F_YAW, F_LEADER_N, F_LEADER_E, F_VELOCITY_TAU,
 F_VELOCITY_GAIN) = range(19)
(I_TICKS, I_SUBSTEPS, I_RECORD_EVERY, I_DELAY_STEPS, I_TRUE_NEIGHBOURS, I_RECIPROCAL) = range(6)


@numba.njit(cache=True)
def _copter_step(i, tx, ty, g0, g1, px, py, vel, acc, gust, dt, alpha, drag, gust_decay, gust_kick, max_speed,
                 max_accel, vel_tau):
    """One physics step of copter i towards the delayed command (tx, ty): an acceleration, or with vel_tau > 0
    a velocity setpoint followed by an acceleration-limited first-order loop; then lag, gust (g0, g1 the
    step's standard normals), drag, speed limit, position."""
    if vel_tau > 0.0:
        tx, ty = (tx - vel[i, 0]) / vel_tau, (ty - vel[i, 1]) / vel_tau
        norm2 = tx * tx + ty * ty
        if norm2 > max_accel * max_accel:
            scale = max_accel / math.sqrt(norm2)
            tx, ty = tx * scale, ty * scale
    acc[i, 0] += (tx - acc[i, 0]) * alpha
    acc[i, 1] += (ty - acc[i, 1]) * alpha
    gust[i, 0] += -gust[i, 0] * gust_decay + gust_kick * g0
    gust[i, 1] += -gust[i, 1] * gust_decay + gust_kick * g1
    vel[i, 0] += (acc[i, 0] - drag * vel[i, 0] + gust[i, 0]) * dt
    vel[i, 1] += (acc[i, 1] - drag * vel[i, 1] + gust[i, 1]) * dt
    speed2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]
    if speed2 > max_speed * max_speed:
        scale = max_speed / math.sqrt(speed2)
        vel[i, 0] *= scale
        vel[i, 1] *= scale
    px[i] += vel[i, 0] * dt
    py[i] += vel[i, 1] * dt


@numba.njit(cache=True)
def vehicle_response(commands_ne, substeps, delay_steps, dt, alpha, drag, max_speed):
    """One copter in calm air through a program of acceleration commands (ticks, 2), already limited: the
    episode's latency and `_copter_step`. Returns velocities and north/east positions (ticks, 2) at each tick's end
    (sim_bridge.calibration fits the vehicle model with it)."""
    n = commands_ne.shape[0]
    px, py = np.zeros(1), np.zeros(1)
    vel, acc, gust = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))
    out_v, out_p = np.empty((n, 2)), np.empty((n, 2))
    for k in range(n):
        for sub in range(substeps):
            src = k * substeps + sub - delay_steps
            tx = commands_ne[src // substeps, 0] if src >= 0 else 0.0
            ty = commands_ne[src // substeps, 1] if src >= 0 else 0.0
            _copter_step(0, tx, ty, 0.0, 0.0, px, py, vel, acc, gust, dt, alpha, drag, 0.0, 0.0, max_speed, 0.0, 0.0)
        out_v[k, 0], out_v[k, 1] = vel[0, 0], vel[0, 1]
        out_p[k, 0], out_p[k, 1] = px[0], py[0]
    return out_v, out_p


@numba.njit(cache=True, error_model="numpy")
def _run(b, pos0, seeds, sensor_yaw, half_fov, cos2_half, range_m, enabled, ar_id, pa, pb, pc, damping, mass, hold_m,
         fp, ip, rec, collided, first_collision):
    nc, ns = pos0.shape[1], sensor_yaw.shape[1]
    ticks, substeps, record_every, delay_steps = ip[I_TICKS], ip[I_SUBSTEPS], ip[I_RECORD_EVERY], ip[I_DELAY_STEPS]
    true_neighbours, reciprocal = ip[I_TRUE_NEIGHBOURS] != 0, ip[I_RECIPROCAL] != 0
    dt, alpha, drag, max_speed, max_accel = fp[F_DT], fp[F_ALPHA], fp[F_DRAG], fp[F_MAX_SPEED], fp[F_MAX_ACCEL]
    gust_decay, gust_kick, r_frame, min_reading = fp[F_GUST_DECAY], fp[F_GUST_KICK], fp[F_FRAME], fp[F_MIN_READING]
    vel_tau, vel_gain, copter_yaw = fp[F_VELOCITY_TAU], fp[F_VELOCITY_GAIN], fp[F_YAW]
    px = pos0[b, :, 0].copy()
    py = pos0[b, :, 1].copy()
    pz = pos0[b, :, 2].copy()
    vel = np.zeros((nc, 2))
    acc = np.zeros((nc, 2))
    gust = np.zeros((nc, 2))
    force = np.zeros((nc, 2))
    nbuf = delay_steps // substeps + 2  # latency ring buffer of commands, in ticks
    cmd = np.zeros((nbuf, nc, 2))
    sonar_key = stream_key(seeds[b], STREAM_SONAR)
    gust_key = stream_key(seeds[b], STREAM_GUST)

    cos_b = np.cos(copter_yaw + sensor_yaw[b])
    sin_b = np.sin(copter_yaw + sensor_yaw[b])
    start, members = _sector_table(sensor_yaw[b] % (2.0 * math.pi), half_fov[b], enabled[b], SECTOR_BINS)
    cos_yaw, sin_yaw = math.cos(copter_yaw), math.sin(copter_yaw)  # world -> copter frame, for the bearing's bin
    bins_per_diamond = SECTOR_BINS / 4.0
    longest = 0.0
    for s in range(ns):
        if enabled[b, s] and range_m[b, s] > longest:
            longest = range_m[b, s]
    reach_sense = longest + r_frame  # a copter a sonar sees is within its range of the apex, so within range + R
    reach_coll = fp[F_COLLISION] + 2.0 * max_speed * dt * substeps  # pairs that can meet before the next tick
    reach = max(reach_sense, reach_coll) * (1.0 + 1e-9)
    use_grid = nc >= GRID_MIN_COPTERS
    nbr = np.empty(nc, np.int64)
    pairs = np.empty((nc * (nc - 1) // 2 + 1, 2), np.int64)
    best = np.empty(ns)
    who = np.full((nc, ns), -1, np.int64)  # the copter each sensor detects (reciprocal sensing)
    f_sensor = np.zeros((nc, ns))
    sees = np.zeros((nc, nc) if reciprocal else (1, 1), np.bool_)
    rmax2 = range_m[b] * range_m[b]
    collision_m = fp[F_COLLISION]
    cell_x = np.empty(0, np.int64)
    cell_y = np.empty(0, np.int64)
    sorted_keys = np.empty(0, np.int64)
    order = np.empty(0, np.int64)

    for k in range(ticks):
        if k % record_every == 0:
            r = k // record_every
            for i in range(nc):
                rec[b, r, i, 0] = px[i]
                rec[b, r, i, 1] = py[i]
                rec[b, r, i, 2] = pz[i]
        if use_grid:
            sorted_keys, order, cell_x, cell_y = _grid(px, py, reach)
        npairs = 0
        for i in range(nc):
            force[i, 0] = fp[F_LEADER_N] if i == 0 else 0.0
            force[i, 1] = fp[F_LEADER_E] if i == 0 else 0.0
            for s in range(ns):
                best[s] = rmax2[s]
                who[i, s] = -1
            if use_grid:
                nn = _neighbours(i, px, py, sorted_keys, order, cell_x, cell_y, nbr)
            else:
                nn = nc - 1
                for m in range(nn):
                    nbr[m] = m if m < i else m + 1
            for m in range(nn):
                j = nbr[m]
                rx = px[j] - px[i]
                ry = py[j] - py[i]
                rz = pz[j] - pz[i]
                h2 = rx * rx + ry * ry
                if j > i and not collided[b] and h2 < reach_coll * reach_coll:
                    pairs[npairs, 0] = i
                    pairs[npairs, 1] = j
                    npairs += 1
                if h2 >= reach_sense * reach_sense or h2 == 0.0:
                    continue
                rel2 = h2 + rz * rz
                if true_neighbours:  # the ablation's sensor: true distance and bearing within the longest range
                    dist = math.sqrt(rel2)
                    if dist < longest:
                        f = ar_magnitude(ar_id[b], max(dist, hold_m[b]), pa[b], pb[b], pc[b])
                        bearing = math.atan2(ry, rx)
                        force[i, 0] += f * math.cos(bearing)
                        force[i, 1] += f * math.sin(bearing)
                    continue
                phi = diamond_angle(rx * cos_yaw + ry * sin_yaw, ry * cos_yaw - rx * sin_yaw)
                kb = min(int(phi * bins_per_diamond), SECTOR_BINS - 1)
                for q in range(start[kb], start[kb + 1]):
                    s = members[q]
                    d2, inside = cone_test(rx, ry, rel2, cos_b[s], sin_b[s], cos2_half[b, s], r_frame)
                    if inside and d2 < best[s]:
                        best[s] = d2
                        who[i, s] = j
            if true_neighbours:
                continue
            for s in range(ns):
                if not enabled[b, s] or best[s] >= rmax2[s]:
                    who[i, s] = -1
                    continue
                true_m = max(math.sqrt(best[s]), min_reading)
                normal, uniform = sonar_draws(sonar_key, k, i, s)
                reading, still = sonar_error(true_m, True, range_m[b, s], normal, uniform, fp[F_NOISE_SD],
                                             fp[F_NOISE_FRACTION], fp[F_RESOLUTION], min_reading, fp[F_DROPOUT])
                if not still:
                    who[i, s] = -1
                    continue
                f = ar_magnitude(ar_id[b], max(reading, hold_m[b]), pa[b], pb[b], pc[b])
                f_sensor[i, s] = f
                force[i, 0] += f * cos_b[s]
                force[i, 1] += f * sin_b[s]
        if reciprocal and not true_neighbours:  # copter j feels the reaction of a detection it does not make itself
            sees[:, :] = False
            for i in range(nc):
                for s in range(ns):
                    if who[i, s] >= 0:
                        sees[i, who[i, s]] = True
            for i in range(nc):
                for s in range(ns):
                    j = who[i, s]
                    if j >= 0 and not sees[j, i]:
                        force[j, 0] -= f_sensor[i, s] * cos_b[s]
                        force[j, 1] -= f_sensor[i, s] * sin_b[s]
        slot = k % nbuf
        for i in range(nc):
            if damping[b] != 0.0:  # the genome's damping on the copter's own velocity (0: the thesis's behaviour)
                force[i, 0], force[i, 1] = damped_force_scalar(force[i, 0], force[i, 1], vel[i, 0], vel[i, 1],
                                                               damping[b])
            if vel_tau > 0.0:  # velocity control: the setpoint is gain x force, limited to the top speed
                vx, vy = force[i, 0] * vel_gain, force[i, 1] * vel_gain
                norm = math.sqrt(vx * vx + vy * vy)
                scale = max_speed / norm if norm > max_speed else 1.0
                cmd[slot, i, 0], cmd[slot, i, 1] = vx * scale, vy * scale
            else:
                cmd[slot, i, 0], cmd[slot, i, 1] = acceleration_scalar(force[i, 0], force[i, 1], mass[b], max_accel)

        for sub in range(substeps):
            step = k * substeps + sub
            src = step - delay_steps
            for i in range(nc):
                tx = cmd[(src // substeps) % nbuf, i, 0] if src >= 0 else 0.0
                ty = cmd[(src // substeps) % nbuf, i, 1] if src >= 0 else 0.0
                g0, g1 = gust_draws(gust_key, step, i)
                _copter_step(i, tx, ty, g0, g1, px, py, vel, acc, gust, dt, alpha, drag, gust_decay, gust_kick,
                             max_speed, max_accel, vel_tau)
            if not collided[b]:
                for q in range(npairs):
                    i, j = pairs[q, 0], pairs[q, 1]
                    dx = px[i] - px[j]
                    dy = py[i] - py[j]
                    if centres_collide(dx, dy, collision_m):
                        collided[b] = True
                        first_collision[b] = (step + 1) * dt
                        break
    last = rec.shape[1] - 1
    for i in range(nc):
        rec[b, last, i, 0] = px[i]
        rec[b, last, i, 1] = py[i]
        rec[b, last, i, 2] = pz[i]


@numba.njit(cache=True, error_model="numpy")
def run_episodes(pos0, seeds, sensor_yaw, half_fov, cos2_half, range_m, enabled, ar_id, pa, pb, pc, damping, mass,
                 hold_m, fp, ip, rec, collided, first_collision):
    """Every run b of the batch, one after the other, filling rec (B, T, C, 3), collided, first_collision.

    pos0 (B, C, 3); seeds (B,) uint64; per-run genes (B,) (damping in N s/m) and sensors (B, S); hold_m (B,) the AR III hold
    distance (0: none); fp, ip the model's scalars (F_*, I_*).
    """
    for b in range(pos0.shape[0]):
        _run(b, pos0, seeds, sensor_yaw, half_fov, cos2_half, range_m, enabled, ar_id, pa, pb, pc, damping, mass,
             hold_m, fp, ip, rec, collided, first_collision)


def _drop_stale_cache() -> None:
    """numba keys a cached function on its own file only; the episode compiles code of spoc_fleet's sensing,
    behaviour and episode model and of `rng` into itself, so drop the cached episode when any of those sources (or
    numba) changed."""
    stamp = hashlib.sha256("\0".join([numba.__version__] + [inspect.getsource(m) for m in (sensing, behaviour,
                                                                                          episode_model, rng)])
                           .encode()).hexdigest()
    for fn in (run_episodes, _run):
        cache = getattr(fn, "_cache", None)
        path = getattr(cache, "cache_path", None)
        if not path:
            continue
        mark = Path(path) / f"{fn.__module__}.{fn.__name__}.sources-sha256"
        try:
            if not mark.exists() or mark.read_text() != stamp:
                cache.flush()
                mark.write_text(stamp)
        except OSError:  # a read-only cache location: numba itself then uses the user-wide cache dir
            pass


_drop_stale_cache()
