"""The lockstep world: N JSBSim FINkens with their flight controllers, stepped together in one process.

`World.step()` advances every copter by whole physics steps (>= 200 Hz); the sim clock is `World.time_s`.
Pacing against wall time (`--speed k`) belongs to the runtime loop; in-process the world runs as fast as
it can and is deterministic for a given seed. Seeded gusts (an Ornstein-Uhlenbeck acceleration per copter,
as in the batch simulator) are applied as forces when the mission's simulator section asks for them
(`fidelity = "realistic"` and `gust_accel_sd_mps2 > 0`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission

from spoc_fleet.core.episode import formation
from .control import MODES, ControllerGains, FlightController, Mixer, VehicleModel
from .control.controller import ACC, ATT, GUIDED, HOLD, IDLE, LAND, POS, TAKEOFF, VEL, GRAVITY
from .jsbsim.fdm import FinkenFDM
from .jsbsim.params import FinkenParams, load_params

MIN_PHYSICS_RATE_HZ = 200.0


@dataclass
class VehicleState:
    """One copter's state. SI units, NED world (origin on the ground at the site), FRD body."""

    time_s: float
    position_ned: np.ndarray  # (3,)
    velocity_ned: np.ndarray  # (3,)
    accel_ned: np.ndarray  # (3,) kinematic acceleration
    attitude_rpy_rad: np.ndarray  # roll, pitch, yaw (yaw clockwise from north)
    body_rates_rad_s: np.ndarray  # (3,)
    specific_force_body: np.ndarray  # (3,) what an IMU accelerometer reads (~(0, 0, -9.81) at rest)
    armed: bool
    on_ground: bool
    throttle: float  # mean motor command 0..1
    mode: str  # "idle" | "takeoff" | "hold" | "land" | "guided"


def _rotation_nb(rpy):
    """(3, 3) body -> NED rotation for ZYX Euler angles."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def _vec3(ned, field: str) -> np.ndarray:
    v = np.asarray(ned, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise SpocInputError(field, f"must be three finite numbers (north, east, down), got {ned!r}")
    return v


class SimVehicle:
    """One copter of a world: its JSBSim model plus its slot in the world's flight controller."""

    def __init__(self, world: "World", index: int, fdm: FinkenFDM):
        self._world = world
        self._i = index
        self.copter_id = index
        self.fdm = fdm
        self.mass_kg = fdm.mass_kg
        self._cache = None

    # ---- reading -----------------------------------------------------------------------
    def state(self) -> VehicleState:
        """The copter's state now. Cached until the world steps or a command changes it; its arrays are read-only."""
        w, i = self._world, self._i
        ctl = w.controller
        key = (w.steps, bool(ctl.armed[i]), int(ctl.mode[i]))
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        att = w._att[i].copy()
        acc = w._acc[i].copy()
        f_body = _rotation_nb(att).T @ (acc - np.array([0.0, 0.0, GRAVITY]))
        st = VehicleState(
            time_s=w.time_s,
            position_ned=w._pos[i].copy(),
            velocity_ned=w._vel[i].copy(),
            accel_ned=acc,
            attitude_rpy_rad=att,
            body_rates_rad_s=w._rates[i].copy(),
            specific_force_body=f_body,
            armed=bool(ctl.armed[i]),
            on_ground=bool(w._feet[i] >= 3),
            throttle=float(ctl.throttle[i]),
            mode=MODES[int(ctl.mode[i])],
        )
        for a in (st.position_ned, st.velocity_ned, st.accel_ned, st.attitude_rpy_rad, st.body_rates_rad_s,
                  st.specific_force_body):
            a.setflags(write=False)
        self._cache = (key, st)
        return st

    @property
    def mode(self) -> str:
        return MODES[int(self._world.controller.mode[self._i])]

    @property
    def armed(self) -> bool:
        return bool(self._world.controller.armed[self._i])

    # ---- commands ----------------------------------------------------------------------
    def arm(self) -> tuple[bool, str]:
        """Arm after the pre-arm checks (disarmed, on the ground, level, still); False and the reason otherwise."""
        w, i, ctl, g = self._world, self._i, self._world.controller, self._world.controller.gains
        if ctl.armed[i]:
            return False, "already armed"
        if w._feet[i] < 3:
            return False, "not landed: the copter is flying"
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(w._att[i, 0]) * math.cos(w._att[i, 1])))))
        if tilt > g.arm_max_tilt_deg:
            return False, f"not level: leaning {tilt:.0f} deg (at most {g.arm_max_tilt_deg:.0f} deg)"
        speed = float(np.linalg.norm(w._vel[i]))
        if speed > g.arm_max_speed_mps:
            return False, f"moving at {speed:.1f} m/s (at most {g.arm_max_speed_mps} m/s)"
        ctl.armed[i] = True
        ctl.mode[i] = IDLE
        ctl.idle_timer[i] = 0.0
        ctl.p_target[i] = w._pos[i]
        ctl.yaw_ref[i] = w._att[i, 2]
        ctl.set_kind(i, POS, POS)
        ctl.reinit[i] = True
        return True, "armed"

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        """Disarm on the ground; in the air only with force (the motors stop and it falls)."""
        w, i, ctl = self._world, self._i, self._world.controller
        if not ctl.armed[i]:
            return True, "already disarmed"
        if w._feet[i] < 3 and not force:
            return False, "flying: land first (or force)"
        ctl.armed[i] = False
        ctl.mode[i] = IDLE
        return True, "disarmed"

    def takeoff(self, altitude_m: float) -> tuple[bool, str]:
        """Climb to `altitude_m` above the ground origin over the current spot, then hold there."""
        w, i, ctl = self._world, self._i, self._world.controller
        try:
            alt = float(altitude_m)
        except (TypeError, ValueError):
            return False, f"altitude must be a number (got {altitude_m!r})"
        if not math.isfinite(alt) or not 0.0 < alt <= 100.0:
            return False, f"altitude must lie in (0, 100] m (got {altitude_m!r})"
        if not ctl.armed[i]:
            return False, "not armed"
        if w._feet[i] < 3 and ctl.mode[i] != IDLE:
            return False, "already flying"
        ctl.mode[i] = TAKEOFF
        ctl.braking[i] = False
        ctl.p_target[i] = (w._pos[i, 0], w._pos[i, 1], -alt)
        ctl.climb_limit[i] = ctl.gains.takeoff_speed_mps
        ctl.set_kind(i, POS, POS)
        ctl.reinit[i] = True
        return True, f"taking off to {alt:g} m"

    def hold(self) -> None:
        """Brake to a stop at the acceleration limit, then hold that position (and the current altitude)."""
        w, i, ctl = self._world, self._i, self._world.controller
        if not ctl.armed[i]:
            return
        ctl.mode[i] = HOLD
        ctl.p_target[i] = w._pos[i]
        ctl.braking[i] = True
        ctl.climb_limit[i] = ctl.gains.max_speed_up_mps
        ctl.set_kind(i, POS, POS)

    def land(self) -> None:
        """Descend at the land speed over the current spot; disarm on touchdown."""
        w, i, ctl = self._world, self._i, self._world.controller
        if not ctl.armed[i]:
            return
        ctl.mode[i] = LAND
        ctl.braking[i] = True
        ctl.p_target[i] = w._pos[i]
        ctl.set_kind(i, POS, VEL)

    def _guided(self, yaw_rad) -> bool:
        ctl, i = self._world.controller, self._i
        if not ctl.armed[i]:
            return False
        if yaw_rad is not None:
            y = float(yaw_rad)
            if not math.isfinite(y):
                raise SpocInputError("yaw_rad", f"must be finite (got {yaw_rad!r})")
            ctl.yaw_ref[i] = y
        ctl.mode[i] = GUIDED
        ctl.braking[i] = False
        ctl.climb_limit[i] = ctl.gains.max_speed_up_mps
        return True

    def _set_target(self, kind: int, ned, field: str, yaw_rad) -> bool:
        """Guided, both axis groups of `kind` (POS, VEL, ACC) to the NED target `ned`; False when disarmed."""
        v = _vec3(ned, field)
        if not self._guided(yaw_rad):
            return False
        ctl, i = self._world.controller, self._i
        ctl.set_kind(i, kind, kind)
        {POS: ctl.p_target, VEL: ctl.v_target, ACC: ctl.a_target}[kind][i] = v
        return True

    def set_position_target(self, ned, yaw_rad=None) -> bool:
        """Fly to a NED position (speed- and acceleration-limited). False (ignored) when disarmed."""
        return self._set_target(POS, ned, "position_ned", yaw_rad)

    def set_velocity_target(self, ned, yaw_rad=None) -> bool:
        """Fly at a NED velocity (limited). False (ignored) when disarmed."""
        return self._set_target(VEL, ned, "velocity_ned", yaw_rad)

    def set_acceleration_target(self, ned, yaw_rad=None) -> bool:
        """Guided acceleration (MAVSDK set_acceleration_ned): track this NED acceleration within the limits."""
        return self._set_target(ACC, ned, "acceleration_ned", yaw_rad)

    def set_attitude_target(self, roll_rad: float, pitch_rad: float, yaw_rad=None) -> bool:
        """Hold a roll/pitch attitude (tilt-limited) at the current altitude; for step responses and SET_ATTITUDE_TARGET."""
        if not self._guided(yaw_rad):
            return False
        ctl, i = self._world.controller, self._i
        if ctl.kind_h[i] != ATT:
            ctl.set_kind(i, ATT, POS)
            ctl.p_target[i] = self._world._pos[i]
        ctl.att_target[i] = (float(roll_rad), float(pitch_rad))
        return True


class World:
    """N copters of one genome, stepped in lockstep at `physics_rate_hz`; deterministic for a seed."""

    def __init__(self, genome: Genome, mission: Mission, n_copters: int | None = None, seed: int = 0,
                 physics_rate_hz: float = 200.0, initial_positions_ned=None,
                 gains: ControllerGains | None = None, params: FinkenParams | None = None,
                 initial_yaw_rad: float | None = None):
        if not (math.isfinite(physics_rate_hz) and MIN_PHYSICS_RATE_HZ <= physics_rate_hz <= 5000.0):
            raise SpocInputError("physics_rate_hz", f"must lie in [{MIN_PHYSICS_RATE_HZ:g}, 5000] Hz "
                                                    f"(got {physics_rate_hz!r})")
        c = int(n_copters if n_copters is not None else mission.scenario.swarm_size)
        if c < 1:
            raise SpocInputError("n_copters", f"must be at least 1 (got {n_copters!r})")
        if initial_positions_ned is None:
            init = formation(c, mission)
            init[:, 2] = 0.0  # on the ground
        else:
            init = np.asarray(initial_positions_ned, dtype=float)
            if init.shape != (c, 3) or not np.all(np.isfinite(init)):
                raise SpocInputError("initial_positions_ned", f"must be {c} rows of finite (north, east, down)")
        self.genome, self.mission, self.seed = genome, mission, int(seed)
        self.params = params or load_params()
        self.dt_s = 1.0 / physics_rate_hz
        self.physics_rate_hz = float(physics_rate_hz)
        self.steps = 0
        yaw0 = math.radians(mission.scenario.initial_yaw_deg) if initial_yaw_rad is None else float(initial_yaw_rad)
        fdms = [FinkenFDM(mission, genome, self.dt_s, init[k], yaw0, self.params) for k in range(c)]
        self._fdms = fdms
        self.vehicles = [SimVehicle(self, k, f) for k, f in enumerate(fdms)]
        m = self.params.motors
        mixer = Mixer(self.params.rotor_positions_body_m(), m.rotor_spin_ccw, m.yaw_torque_per_thrust_m,
                      m.max_thrust_per_motor_n, m.thrust_expo)
        model = VehicleModel(np.array([f.mass_kg for f in fdms]), np.stack([f.inertia_kg_m2 for f in fdms]), mixer)
        self.controller = FlightController(model, gains or ControllerGains.for_mission(mission), init,
                                           np.full(c, yaw0))
        raw = np.array([f.read() for f in fdms])
        self._pos, self._vel, self._att, self._rates = raw[:, 0:3], raw[:, 3:6], raw[:, 6:9], raw[:, 9:12]
        self._acc = np.zeros((c, 3))
        self._feet = np.array([f.feet_on_ground() for f in fdms])
        # airborne start (e.g. the batch simulator's formation at altitude): armed and holding
        for k in np.flatnonzero(init[:, 2] < -0.05):
            ctl = self.controller
            ctl.armed[k] = True
            ctl.mode[k] = HOLD
            ctl.p_target[k] = init[k]
        sim = mission.simulator
        self._rng = np.random.default_rng(self.seed)
        self._gusty = sim.fidelity == "realistic" and sim.gust_accel_sd_mps2 > 0
        self._gust = np.zeros((c, 2))
        self._gust_decay = self.dt_s / sim.gust_time_constant_s
        self._gust_kick = sim.gust_accel_sd_mps2 * math.sqrt(2.0 * self.dt_s / sim.gust_time_constant_s)
        self._mass = model.mass_kg

    @property
    def time_s(self) -> float:
        return self.steps * self.dt_s

    @property
    def n_copters(self) -> int:
        return len(self.vehicles)

    def step(self, n: int = 1) -> None:
        """Advance every copter by n physics steps in lockstep."""
        ctl, dt, fdms = self.controller, self.dt_s, self._fdms
        for _ in range(int(n)):
            cmd = ctl.update(self._pos, self._vel, self._att, self._rates, self._feet, dt).tolist()
            if self._gusty:
                self._gust += -self._gust * self._gust_decay + self._gust_kick * self._rng.standard_normal(
                    self._gust.shape)
                force = (self._gust * self._mass[:, None]).tolist()
                raw = [f.step(u, fg) for f, u, fg in zip(fdms, cmd, force)]
            else:
                raw = [f.step(u) for f, u in zip(fdms, cmd)]
            raw = np.array(raw)
            vel = raw[:, 3:6]
            self._acc = (vel - self._vel) / dt
            self._pos, self._vel, self._att, self._rates = raw[:, 0:3], vel, raw[:, 6:9], raw[:, 9:12]
            self._feet = np.array([f.feet_on_ground() for f in fdms])
            self.steps += 1

    def run_until(self, time_s: float) -> None:
        """Step until the sim clock reaches `time_s` (whole steps)."""
        n = int(round((time_s - self.time_s) / self.dt_s))
        if n > 0:
            self.step(n)

    def states(self) -> list[VehicleState]:
        return [v.state() for v in self.vehicles]

    def positions_ned(self) -> np.ndarray:
        """(C, 3) true positions, for sensing."""
        return self._pos.copy()

    def velocities_ned(self) -> np.ndarray:
        return self._vel.copy()

    def yaws_rad(self) -> np.ndarray:
        """(C,) true headings, clockwise from north."""
        return self._att[:, 2].copy()

    def drain_events(self) -> list[tuple[int, str]]:
        """What happened since the last call (take-off complete, landed and disarmed, auto-disarm)."""
        return self.controller.drain_events()
