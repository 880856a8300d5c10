"""Thesis Algorithm 1: attraction-repulsion (AR) forces from sonar readings. The one implementation.

Two layers, one source. The scalar kernels (`ar_i`, `ar_ii`, `ar_iii`, `ar_magnitude`, `acceleration_scalar`)
are plain Python on floats (`math`): numba compiles them for the batch episode, and the companion agent runs
them as they are (`spoc_fleet.core.control`: 16 sensors, one copter, no numpy in its process). The batched
numpy API (`ar_force`, `swarm_force`, ...) runs the same kernels on arrays (`ar_iii` with numpy's exp, see
`_on_arrays`) and imports numpy only when called, so importing this module costs a companion nothing.
Arrays are batch first: (B, C, S) = runs, copters, sensors. Frames: NED, yaw clockwise from north,
forces as (north, east) in newtons. A positive AR magnitude attracts towards the sensed copter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from math import exp, sqrt

from .rebind import rebound

AR_I, AR_II, AR_III = 0, 1, 2  # the kernels' integer codes (numba compiles the branches of ar_magnitude on them)


def ar_i(r, pa, pb):
    """AR I (Eq. 4.1): r (Pa - Pb/r^2)."""
    return pa * r - pb / r


def ar_ii(r, pa, pb):
    """AR II (Eq. 4.2): r (Pa/r - Pb/r^2)."""
    return pa - pb / r


def ar_iii(r, pa, pb, pc):
    """AR III, Gazi-Passino (Eq. 4.3): r (Pa - Pb exp(-r^2/Pc)); Pc = inf and Pc = 0 are its limits.
    Scalars (math's exp); `ar_force` runs this code on arrays with numpy's exp."""
    return r * (pa - pb * exp(-(r * r) / pc))


def ar_magnitude(ar_id, r, pa, pb, pc):
    """AR magnitude F(r) of one reading (scalars: numba compiles it for the batch episode, the agent runs it)."""
    if ar_id == AR_I:
        return ar_i(r, pa, pb)
    if ar_id == AR_II:
        return ar_ii(r, pa, pb)
    if pc == 0.0:  # the Pa = 0 limit, exp(-r^2/0) = 0, which numpy and numba reach by IEEE division; plain
        return r * pa  # Python raises ZeroDivisionError instead
    return ar_iii(r, pa, pb, pc)


@dataclass(frozen=True)
class ARFunction:
    """One AR function of the closed set: what every other module reads about it (names, checks, plots, files)."""

    name: str  # as genomes, experiments and the CLI spell it
    id: int  # the kernels' integer code
    kernel: object  # the scalar formula (ar_i, ar_ii, ar_iii)
    formula: str  # as sheets and plots print it
    equation: str  # the thesis's equation number
    reference_pa_pb: tuple[float, float]  # the thesis's hand-designed reference (6.4)
    has_comfort_distance: bool  # F = 0 at the mission's comfort distance: Pc from it, genes ordered Pa <= Pb
    marker: str  # matplotlib marker in the evolution figures


AR = {f.name: f for f in (
    ARFunction("I", AR_I, ar_i, "F(r) = r (Pa - Pb / r^2)", "4.1", (2.0, 1.0), False, "s"),
    ARFunction("II", AR_II, ar_ii, "F(r) = r (Pa / r - Pb / r^2)", "4.2", (2.0, 1.0), False, "^"),
    ARFunction("III", AR_III, ar_iii, "F(r) = r (Pa - Pb exp(-r^2 / Pc))", "4.3", (1.0, 2.0), True, "D"),
)}
AR_FUNCTIONS = tuple(AR)  # ("I", "II", "III")


def parse_ar_function(name, field: str = "ar_function") -> ARFunction:
    """The AR function called `name` ("III", "ar3" and "AR III" too); a SpocInputError naming `field` otherwise."""
    from .choices import check_choice

    key = name.upper().replace(" ", "").removeprefix("AR") if isinstance(name, str) else name
    key = {str(f.id + 1): n for n, f in AR.items()}.get(key, key)  # "AR3" is AR III
    if key not in AR:
        check_choice(name, field, AR_FUNCTIONS)
    return AR[key]


def damped_force_scalar(fx, fy, vx_mps, vy_mps, damping_n_s_per_m):
    """The swarm force (north, east) [N] minus damping x the copter's own velocity (beyond the thesis, issue 24):
    a delayed spring (the AR forces reach the motors 0.1 s late through a 0.3 s lag) is undamped, and a velocity
    term gives the loop the phase margin back (docs/evolution.md). Scalars: the compiled batch episode, the agent."""
    return fx - damping_n_s_per_m * vx_mps, fy - damping_n_s_per_m * vy_mps


def acceleration_scalar(fx, fy, mass_kg, max_accel_mps2):
    """`acceleration_command` for one copter's force (north, east): scalars (the compiled batch episode, the agent)."""
    ax, ay = fx / mass_kg, fy / mass_kg
    norm = sqrt(ax * ax + ay * ay)
    if norm > max_accel_mps2:
        return ax * (max_accel_mps2 / norm), ay * (max_accel_mps2 / norm)
    return ax, ay


@lru_cache(maxsize=None)
def _on_arrays(kernel):
    """A scalar kernel's own code with numpy's exp and sqrt in place of math's: the batched API evaluates the one
    formula on arrays (as numba compiles it for scalars), so no formula is written twice."""
    import numpy as np

    return rebound(kernel, exp=np.exp, sqrt=np.sqrt)


def ar_force(ar_id, r_m, pa, pb, pc):
    """AR magnitude F(r) (thesis Eqs. 4.1-4.3, `ar_i`, `ar_ii`, `ar_iii`); all arguments broadcast together."""
    import numpy as np

    r = np.asarray(r_m, dtype=float)
    ar_id = np.asarray(ar_id)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        values = [_on_arrays(f.kernel)(r, pa, pb, pc) if f.has_comfort_distance else f.kernel(r, pa, pb) for f in AR.values()]
        return np.select([ar_id == f.id for f in AR.values()], values)


def ar3_repulsion_peak_m(pa, pb, pc, comfort_m):
    """Distance of AR III's strongest repulsion inside (0, comfort): (B,) arrays -> (B,) metres.

    The Gazi-Passino force r (Pa - Pb exp(-r^2/Pc)) is zero at r = 0 and at the comfort distance and most
    negative in between; below that peak the repulsion fades, so copters that come close push apart less.
    """
    import numpy as np

    frac = np.linspace(0.0, 1.0, 1025)[1:-1]
    r = np.asarray(comfort_m, float)[..., None] * frac
    f = ar_force(AR_III, r, np.asarray(pa, float)[..., None], np.asarray(pb, float)[..., None],
                 np.asarray(pc, float)[..., None])
    r = np.broadcast_to(r, f.shape)
    return np.take_along_axis(r, np.argmin(f, axis=-1)[..., None], axis=-1)[..., 0]


def world_bearing(copter_yaw_rad, sensor_yaw_rad):
    """World bearing of each sensor axis, (B, C) + (B, S) -> (B, C, S), radians clockwise from north."""
    import numpy as np

    return np.asarray(copter_yaw_rad)[..., :, None] + np.asarray(sensor_yaw_rad)[..., None, :]


def swarm_force(ar_id, pa, pb, pc, readings_m, detected, bearing_rad, leader_force_ne=None, axes=None,
                min_reading_m=None, velocity_ne=None, damping_n_s_per_m=None):
    """Algorithm 1: sum of F(reading) along each detecting sensor's world bearing, plus the leader's force, minus
    the genome's damping x each copter's own velocity (`damped_force_scalar`, beyond the thesis).

    ar_id, pa, pb, pc: (B,); readings_m, detected, bearing_rad: (B, C, S); leader_force_ne: (B, C, 2) or None
    (zero for followers); axes: (cos, sin) of bearing_rad if already known; min_reading_m: (B,) or None, readings
    below it count as it (the ablation's "held-at-peak" AR III); velocity_ne (B, C, 2) m/s and damping_n_s_per_m
    (B,), or None (no damping). Returns (B, C, 2) force north/east in N.
    """
    import numpy as np

    shape = (-1,) + (1,) * (np.ndim(readings_m) - 1)
    if min_reading_m is not None:
        readings_m = np.maximum(readings_m, np.reshape(min_reading_m, shape))
    f = ar_force(
        np.reshape(ar_id, shape), readings_m, np.reshape(pa, shape), np.reshape(pb, shape), np.reshape(pc, shape)
    )
    f = np.where(detected, f, 0.0)
    cos_b, sin_b = axes if axes is not None else (np.cos(bearing_rad), np.sin(bearing_rad))
    force = np.stack([(f * cos_b).sum(axis=-1), (f * sin_b).sum(axis=-1)], axis=-1)
    if leader_force_ne is not None:
        force = force + leader_force_ne
    if velocity_ne is not None and damping_n_s_per_m is not None:
        c = np.reshape(damping_n_s_per_m, (-1,) + (1,) * (np.ndim(readings_m) - 2))
        force = np.stack(damped_force_scalar(force[..., 0], force[..., 1], velocity_ne[..., 0], velocity_ne[..., 1], c),
                         axis=-1)
    return force


def limit_norm(vec, max_norm):
    """Scale vectors (..., D) down to at most `max_norm` in length, keeping their direction."""
    import numpy as np

    norm = np.linalg.norm(vec, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(norm > max_norm, max_norm / norm, 1.0)
    return vec * scale


def acceleration_command(force_ne, mass_kg, max_accel_mps2):
    """Acceleration = force / the genome's mass, limited in magnitude: (B, C, 2), (B,) -> (B, C, 2)."""
    import numpy as np

    accel = force_ne / np.reshape(mass_kg, (-1,) + (1,) * (np.ndim(force_ne) - 1))
    return limit_norm(accel, max_accel_mps2)

