"""The cohesive-flight feasibility study (docs/evolution.md): its stability bound and its ablation finding."""

import math

import numpy as np
import pytest

from spoc_fleet.core.mission import apply_settings, load_mission
from spoc_fleet.feasibility import ABLATION_GENOME, CLEAN_ACCEL, stability_bound_n_per_m, success_rates, uniform_genome


def _closed_loop_poles(k_n_per_m, latency_s, lag_s, drag_per_s, mass_kg):
    """Poles of m s^2 + m c s + k e^(-s tau) / (1 + s T) = 0 with a (2, 2) Pade approximant of the delay."""
    t = latency_s
    num = np.array([t * t / 12, -t / 2, 1.0])  # e^(-s t) ~ num / den
    den = np.array([t * t / 12, t / 2, 1.0])
    plant = np.polymul(np.polymul([lag_s, 1.0], [mass_kg, mass_kg * drag_per_s, 0.0]), den)
    return np.roots(np.polyadd(plant, k_n_per_m * num))


def test_the_bound_separates_stable_from_unstable_stiffness():
    m = load_mission()
    sim, mass = m.simulator, 0.548
    k = stability_bound_n_per_m(sim.latency_s, sim.response_lag_s, sim.drag_per_s, mass)
    assert 0.3 < k < 0.4  # measured 0.36 N/m
    assert _closed_loop_poles(0.9 * k, sim.latency_s, sim.response_lag_s, sim.drag_per_s, mass).real.max() < 0
    assert _closed_loop_poles(1.1 * k, sim.latency_s, sim.response_lag_s, sim.drag_per_s, mass).real.max() > 0


def test_the_bound_falls_with_delay_and_vanishes_without_it():
    b = [stability_bound_n_per_m(lat, 0.3, 0.25, 0.548) for lat in (0.0, 0.05, 0.1, 0.2)]
    assert all(x > y for x, y in zip(b, b[1:]))
    assert stability_bound_n_per_m(0.0, 0.0, 0.25, 0.548) == math.inf


@pytest.mark.parametrize("added, cohesive", [((), True), (("simulator.latency_s=0.1",), False),
                                             (("simulator.response_lag_s=0.3",), False)])
def test_the_delays_alone_break_cohesive_flight(added, cohesive):
    """The documented ablation: one genome flies cohesive flight with acceleration control and no delays, and
    collides once the thesis's latency or lag alone is added back (leader 0.3 N)."""
    m = apply_settings(load_mission(), ["scenario.leader_force_n=0.3", *CLEAN_ACCEL, *added])
    ok, col = success_rates([uniform_genome(*ABLATION_GENOME)], m, 8)
    assert ok.mean() >= 0.9 if cohesive else (ok.mean() == 0 and col.mean() >= 0.9)
