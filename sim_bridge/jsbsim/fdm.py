"""One JSBSim FINken: load the package model, set its masses from the mission and genome, step it.

Hot path is `step()`: motor commands in, one JSBSim frame, state out through cached property nodes
(no string lookups per step). Units at this edge: JSBSim speaks feet and pounds, we speak SI/NED/FRD.
"""

from __future__ import annotations

import math
from pathlib import Path

import jsbsim
import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.constants import GRAVITY_MPS2

from .params import FinkenParams, load_params
from .xmlgen import (
    N_TO_LBF,
    POINTMASS_BATTERY,
    POINTMASS_CENTRE,
    POINTMASS_ROTOR0,
    SONAR_SLOTS,
    pointmass_outer0,
    pointmass_sonar0,
)

FT = 0.3048
KG_TO_LBS = 2.2046226218
M_TO_IN = 1.0 / 0.0254
SLUG_FT2_TO_KG_M2 = 1.3558179483
SLUG_TO_KG = 14.5939029
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
ROOT_DIR = str(Path(__file__).parent)
_TWO_PI = 2.0 * math.pi

_STATE_PROPS = (
    "position/lat-geod-rad", "position/long-gc-rad", "position/h-agl-ft",
    "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
)
_logger_quiet = False


def _quiet_jsbsim() -> None:
    """JSBSim logs its banner and load messages to stdout; keep only errors (once per process)."""
    global _logger_quiet
    if not _logger_quiet:
        jsbsim.set_logger(jsbsim.DefaultLogger(jsbsim.LogLevel.ERROR))
        _logger_quiet = True


def mission_weight_n(fdm) -> float:
    return fdm["inertia/mass-slugs"] * SLUG_TO_KG * GRAVITY_MPS2


def sonar_layout(genome: Genome, mission: Mission) -> list[tuple[float, float]]:
    """(kg, yaw_rad) of each of the 16 sonar slots: one sensor_kg mass per enabled sensor, 0 for the rest."""
    slots = [(0.0, 0.0)] * SONAR_SLOTS
    for i, s in enumerate(genome.sensors):
        if s.enabled:
            slots[i] = (mission.sensors.sensor_kg, s.yaw_rad)
    return slots


class FinkenFDM:
    """A JSBSim FDM of one FINken, placed at `initial_ned` (metres from the site origin, z = 0 on the ground)."""

    def __init__(self, mission: Mission, genome: Genome, dt_s: float, initial_ned=(0.0, 0.0, 0.0),
                 initial_yaw_rad: float = 0.0, params: FinkenParams | None = None):
        _quiet_jsbsim()
        self.params = params or load_params()
        self.rotor_count = self.params.rotor_count
        fdm = jsbsim.FGFDMExec(ROOT_DIR)
        fdm.set_debug_level(0)
        if not fdm.load_model("finken"):
            raise RuntimeError(f"JSBSim could not load the FINken model from {ROOT_DIR}")
        self.fdm = fdm
        self._set_masses(mission, genome)
        lat0 = math.radians(self.params.site.latitude_deg)
        self._lat0, self._lon0 = lat0, math.radians(self.params.site.longitude_deg)
        s2 = math.sin(lat0) ** 2
        self._r_north = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5  # meridian radius
        self._r_east = WGS84_A / math.sqrt(1 - WGS84_E2 * s2) * math.cos(lat0)  # parallel radius
        n0, e0, d0 = (float(x) for x in initial_ned)
        fdm.set_dt(dt_s)
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/lat-geod-rad"] = self._lat0 + n0 / self._r_north
        fdm["ic/long-gc-rad"] = self._lon0 + e0 / self._r_east
        fdm["ic/psi-true-rad"] = float(initial_yaw_rad)
        for k in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec",
                  "ic/phi-rad", "ic/theta-rad"):
            fdm[k] = 0.0
        # h-agl of the CG: feet on the ground plus the altitude asked for
        fdm["ic/h-agl-ft"] = 1.0 / FT  # provisional: run_ic computes the CG first
        fdm.run_ic()
        cg_z_m = fdm["inertia/cg-z-in"] * 0.0254  # structural z up: the CG sits this far above the centre plane
        self.rest_height_m = self.params.ground.foot_below_m + cg_z_m  # CG above the ground on uncompressed feet
        # on the ground: start on feet compressed by the static load, so the contacts report weight at once
        sag_m = 0.0 if d0 < 0 else mission_weight_n(fdm) / (4 * self.params.ground.spring_n_per_m)
        fdm["ic/h-agl-ft"] = (self.rest_height_m + max(-d0, 0.0) - sag_m) / FT
        fdm.run_ic()
        pm = fdm.get_property_manager()
        self._state_nodes = [pm.get_node(p) for p in _STATE_PROPS]
        self._cmd_nodes = [pm.get_node(f"fcs/motor-cmd-norm[{i}]") for i in range(self.rotor_count)]
        self._wow_nodes = [pm.get_node(f"contact/unit[{i}]/WOW") for i in range(4)]
        self._gust_nodes = [pm.get_node("external_reactions/gust_north/magnitude"),
                            pm.get_node("external_reactions/gust_east/magnitude")]
        self._run = fdm.run
        self.mass_kg = fdm["inertia/mass-slugs"] * SLUG_TO_KG
        self.inertia_kg_m2 = np.array([fdm[f"inertia/{k}-slugs_ft2"] * SLUG_FT2_TO_KG_M2 for k in ("ixx", "iyy", "izz")])
        self.cg_body_m = np.array([-fdm["inertia/cg-x-in"], fdm["inertia/cg-y-in"], -fdm["inertia/cg-z-in"]]) * 0.0254

    def _set_masses(self, mission: Mission, genome: Genome) -> None:
        """Table 2.1 masses from the mission and one sonar per enabled sensor of the genome, at their places."""
        fdm, v, g = self.fdm, mission.vehicle, self.params.geometry

        def put(idx: int, kg: float, xyz_body=None):
            fdm[f"inertia/pointmass-weight-lbs[{idx}]"] = kg * KG_TO_LBS
            if xyz_body is not None:
                x, y, z = xyz_body
                fdm[f"inertia/pointmass-location-X-inches[{idx}]"] = -x * M_TO_IN
                fdm[f"inertia/pointmass-location-Y-inches[{idx}]"] = y * M_TO_IN
                fdm[f"inertia/pointmass-location-Z-inches[{idx}]"] = -z * M_TO_IN

        if v.rotor_count != self.rotor_count:
            raise SpocInputError("vehicle.rotor_count", f"the JSBSim FINken has {self.rotor_count} rotors "
                                                        f"(got {v.rotor_count})")
        put(POINTMASS_CENTRE, v.centre_frame_kg)
        put(POINTMASS_BATTERY, v.battery_kg, (0.0, 0.0, g.battery_below_m))
        for i in range(self.rotor_count):
            put(POINTMASS_ROTOR0 + i, v.rotor_kg)
        n_outer, r = g.outer_frame_points, v.frame_radius_m
        for k in range(n_outer):
            a = 2 * math.pi * k / n_outer
            put(pointmass_outer0(self.params) + k, v.outer_frame_kg / n_outer, (r * math.cos(a), r * math.sin(a), 0.0))
        for s, (kg, yaw) in enumerate(sonar_layout(genome, mission)):
            put(pointmass_sonar0(self.params) + s, kg, (r * math.cos(yaw), r * math.sin(yaw), 0.0))

    # ---- hot path ------------------------------------------------------------------------
    def step(self, motor_cmd, gust_force_ne_n=None) -> list[float]:
        """Apply motor commands (0..1 each), run one JSBSim frame, return the raw state (SI, see `_STATE_PROPS`)."""
        for node, u in zip(self._cmd_nodes, motor_cmd):
            node.set_double_value(u)
        if gust_force_ne_n is not None:
            self._gust_nodes[0].set_double_value(gust_force_ne_n[0] * N_TO_LBF)
            self._gust_nodes[1].set_double_value(gust_force_ne_n[1] * N_TO_LBF)
        self._run()
        return self.read()

    def read(self) -> list[float]:
        """[north, east, down, vn, ve, vd, roll, pitch, yaw, p, q, r] in m, m/s, rad (yaw in (-pi, pi]), rad/s."""
        lat, lon, h_ft, vn, ve, vd, phi, theta, psi, p, q, r = (n.get_double_value() for n in self._state_nodes)
        return [(lat - self._lat0) * self._r_north, (lon - self._lon0) * self._r_east,
                self.rest_height_m - h_ft * FT, vn * FT, ve * FT, vd * FT, phi, theta,
                psi - _TWO_PI if psi > math.pi else psi, p, q, r]

    def feet_on_ground(self) -> int:
        return sum(1 for n in self._wow_nodes if n.get_double_value() > 0.5)
