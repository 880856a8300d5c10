"""Ranges and poses on Zenoh: they match the sensing implementation for the same poses; bad messages are dropped."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.runtime import SimConfig, SimRuntime
from spoc_fleet.core.bus import zenoh_config
from sim_helpers import free_tcp_port, free_udp_base, wait_sim_time, world_factory
from spoc_fleet.core.behaviour import world_bearing
from spoc_fleet.core.genome import genome_arrays
from spoc_fleet.core.messages import (POSE_SCHEMA, RANGES_SCHEMA, BusDecoder, PoseMessage, RangesMessage, fleet_keys,
                                 pose_key, ranges_key)
from spoc_fleet.core.sensing import cone_ranges

FLEET = "zt"


def ranges_msg(**kw):
    base = dict(copter_id=2, time_s=1.5, source="abc", sensor_index=(0, 3), ranges_m=(1.2, 7.0),
                max_range_m=(7.0, 7.0), genome_sha256="f" * 64)
    return RangesMessage(**{**base, **kw})


def test_messages_round_trip_and_carry_their_schema():
    r = ranges_msg()
    data = json.loads(r.to_bytes())
    assert data["schema"] == RANGES_SCHEMA and data["ranges_m"] == [1.2, 7.0]
    dec = BusDecoder(FLEET)
    assert dec.decode(ranges_key(FLEET, 2), r.to_bytes()) == r
    assert r.detected() == (True, False)
    p = PoseMessage(copter_id=0, time_s=0.1, position_ned_m=(1, 2, -5), velocity_ned_mps=(0, 0, 0),
                    attitude_rpy_rad=(0, 0, 0.5))
    assert json.loads(p.to_bytes())["schema"] == POSE_SCHEMA
    assert dec.decode(pose_key(FLEET, 0), p.to_bytes()).yaw_rad == 0.5
    assert dec.accepted == 2 and dec.dropped_total == 0


@pytest.mark.parametrize("key,payload,reason", [
    (ranges_key(FLEET, 2), b"\xff\xfe not json", "malformed"),
    (ranges_key(FLEET, 2), b"[1, 2, 3]", "malformed"),
    (ranges_key(FLEET, 2), b'{"schema": "spoc.ranges/1", "copter_id": 2}', "malformed"),
    (ranges_key(FLEET, 2), ranges_msg().to_bytes().replace(b"1.2", b"NaN"), "malformed"),
    (ranges_key(FLEET, 2), ranges_msg().to_bytes().replace(b"1.2", b"9.5"), "malformed"),  # beyond max range
    (ranges_key(FLEET, 2), ranges_msg().to_bytes()[:-1] + b',"extra":1}', "malformed"),
    (ranges_key(FLEET, 2), ranges_msg().to_bytes().replace(b"[0,3]", b"[0]"), "malformed"),
    (ranges_key(FLEET, 2), ranges_msg().to_bytes().replace(b"spoc.ranges/1", b"spoc.ranges/2"), "foreign"),
    (pose_key(FLEET, 2), ranges_msg().to_bytes(), "foreign"),  # a ranges message on the pose key
    (ranges_key(FLEET, 3), ranges_msg().to_bytes(), "foreign"),  # copter 2's message on copter 3's key
    (ranges_key("other", 2), ranges_msg().to_bytes(), "foreign"),
    (f"spoc/{FLEET}/copter/x/ranges", ranges_msg().to_bytes(), "foreign"),
    (f"spoc/{FLEET}/cmd/start", b"{}", "foreign"),
])
def test_decoder_drops_and_counts_bad_messages(key, payload, reason, caplog):
    dec = BusDecoder(FLEET)
    assert dec.decode(key, payload) is None
    assert dec.dropped == {reason: 1}
    assert dec.decode(key, payload) is None
    assert dec.dropped[reason] == 2
    assert sum("dropped" in r.message for r in caplog.records) == 1  # logged once, not per message


class Collector:
    def __init__(self, session, fleet):
        self.dec = BusDecoder(fleet)
        self.lock = threading.Lock()
        self.msgs = []
        self.sub = session.declare_subscriber(fleet_keys(fleet), self._on)

    def _on(self, sample):
        with self.lock:
            m = self.dec.decode(str(sample.key_expr), sample.payload.to_bytes())
            if m is not None:
                self.msgs.append(m)

    def take(self):
        with self.lock:
            return list(self.msgs)


@pytest.fixture
def bus_sim(ref3, mission):
    made = []

    def make(mission_=None, n=4):
        port = free_tcp_port()
        rt = SimRuntime(ref3, mission_ or mission,
                        SimConfig(n_copters=n, base_port=free_udp_base(n), fleet=FLEET, speed=2.0,
                                  zenoh_listen=(f"tcp/127.0.0.1:{port}",)), world_factory=world_factory())
        made.append(rt)
        client = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        made.append(client)
        col = Collector(client, FLEET)
        time.sleep(0.3)  # let the peers meet before the world starts
        rt.start()
        return rt, client, col

    yield make
    for x in reversed(made):
        x.close()


def test_ranges_on_zenoh_match_the_sensing_for_the_same_poses(bus_sim, ref3, mission):
    exact = mission.with_changes(sensors={"noise_sd_m": 0.0, "noise_sd_fraction": 0.0, "dropout_probability": 0.0,
                                          "resolution_m": 0.0})
    n = 4
    rt, client, col = bus_sim(exact, n)
    wait_sim_time(rt, 2.0)
    msgs = col.take()
    ranges = [m for m in msgs if isinstance(m, RangesMessage)]
    poses = {(m.copter_id, round(m.time_s, 6)): m for m in msgs if isinstance(m, PoseMessage)}
    assert len(ranges) >= 4 * n
    rate = n / np.mean(np.diff(sorted({m.time_s for m in ranges})))
    assert rate == pytest.approx(n * mission.sensors.update_rate_hz, rel=0.05)
    genes = genome_arrays([ref3], exact)
    checked = detections = 0
    for r in ranges:
        key = [(c, round(r.time_s, 6)) for c in range(n)]
        if not all(k in poses for k in key):
            continue
        pos = np.array([poses[k].position_ned_m for k in key])
        yaw = np.array([poses[k].yaw_rad for k in key])
        true_m, det = cone_ranges(pos[None], world_bearing(yaw[None], genes.yaw_rad), genes.half_fov_rad[:, None],
                                  genes.range_m[:, None], genes.enabled[:, None], exact.vehicle.frame_radius_m,
                                  exact.sensors.min_reading_m)
        want = true_m[0, r.copter_id, list(r.sensor_index)]
        np.testing.assert_allclose(r.ranges_m, want, atol=1e-9)
        assert r.genome_sha256 == ref3.sha256() and r.source == rt.source
        checked += 1
        detections += int(det[0, r.copter_id].sum())
    assert checked >= 4 * n and detections > 0


def test_noisy_ranges_scatter_around_the_truth(bus_sim, mission):
    rt, client, col = bus_sim(None, 4)
    wait_sim_time(rt, 2.0)
    ranges = [m for m in col.take() if isinstance(m, RangesMessage)]
    leader = [m for m in ranges if m.copter_id == 0]
    assert len(leader) >= 5
    detected = np.array([m.detected() for m in leader])
    # the leader's view of the circle: some sensors see a copter in most samples, with small noise
    seen = detected.mean(axis=0) > 0.5
    assert seen.any()
    vals = np.array([m.ranges_m for m in leader])
    for k in np.flatnonzero(seen):
        hits = vals[detected[:, k], k]
        assert 0 < np.std(hits) < 0.2, hits  # sonar noise: cm, not metres; a miss reads the max range
    assert np.all(vals[~detected] == np.array([m.max_range_m for m in leader])[~detected])


def test_garbage_on_the_fleet_keys_is_dropped_and_counted(bus_sim, ref3):
    rt, client, col = bus_sim(None, 2)
    wait_sim_time(rt, 0.5)
    pub = client.declare_publisher(ranges_key(FLEET, 0))
    foreign = ranges_msg(copter_id=0, source="another-sim").to_bytes()
    for payload in (b"", b"\x00" * 1000, b"{", b'{"schema": "spoc.ranges/1"}', foreign, bytes(range(256)) * 100):
        pub.put(payload)
    client.put(pose_key(FLEET, 1), b"not a pose")
    client.put(f"spoc/{FLEET}/copter/99x/pose", b"{}")
    time.sleep(0.7)
    pub.undeclare()
    dropped = rt.bus.dropped
    assert dropped.get("malformed", 0) >= 5 and dropped.get("foreign", 0) >= 2, dropped
    assert "another-sim" in rt.bus.foreign_sources
    assert rt.error is None and rt._thread.is_alive()
    # the consumer's decoder dropped the same garbage and still receives the world's messages
    assert col.dec.dropped.get("malformed", 0) >= 5
    n_before = len(col.take())
    time.sleep(0.5)
    assert len(col.take()) > n_before


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from([ranges_key(FLEET, 0), pose_key(FLEET, 1), f"spoc/{FLEET}/copter/0/x", "a/b"]),
       payload=st.one_of(st.binary(max_size=400), st.text(max_size=200).map(str.encode),
                         st.dictionaries(st.text(max_size=12), st.one_of(st.floats(), st.integers(), st.text()),
                                         max_size=8).map(lambda d: json.dumps(d).encode())))
def test_decoder_never_raises(key, payload):
    dec = BusDecoder(FLEET, log_interval_s=1e9)
    m = dec.decode(key, payload)
    assert (m is None) == (dec.dropped_total == 1)


def test_ranges_are_deterministic_for_a_seed_in_process(ref3, mission):
    def run(seed):
        with SimRuntime(ref3, mission, SimConfig(n_copters=3, base_port=free_udp_base(3), speed=0.0, zenoh=False,
                                                 seed=seed), world_factory=world_factory()) as rt:
            rt.run(1.0)
            return rt.ranges.latest_m.copy(), rt.world.positions_ned()

    (r1, p1), (r2, p2), (r3, _) = run(5), run(5), run(6)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(r1, r3)  # another seed, other sonar noise
