"""The simulated vehicle flown by the real `mavsdk` 4 package (native binding), for both autopilot identities.

Every await that talks to the vehicle has an explicit timeout; the world runs on a background thread.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from sim_bridge.runtime import SimConfig, SimRuntime
from sim_helpers import free_udp_base, world_factory
from spoc_fleet.fly.firmware import request_message_rates

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync  # noqa: E402

SPEED = 2.0  # sim runs at 2x wall time to keep the flight short; MAVSDK's 20 Hz stream is still 10 Hz sim


async def until(probe, timeout_s: float, what: str, period_s: float = 0.05):
    """Poll `probe()` (sync or async) until it returns a truthy value; fail with `what` after `timeout_s`."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = probe()
        if asyncio.iscoroutine(last):
            last = await asyncio.wait_for(last, 2.0)
        if last:
            return last
        await asyncio.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last {last!r})")


def call(coro, timeout_s: float = 10.0):
    return asyncio.wait_for(coro, timeout_s)


async def connect(port: int):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await call(m.add_any_connection(f"udpin://0.0.0.0:{port}"), 5.0)
    system = await call(m.first_autopilot(timeout_s=10.0), 12.0)
    assert system is not None, "no autopilot discovered"
    # ArduPilot streams nothing to a companion until asked: what the agent asks for (MAVSDK SET_MESSAGE_INTERVAL)
    await request_message_rates(TelemetryAsync(system), distance_sensor=False)
    return m, system


@pytest.fixture
def runtime_factory(ref3, mission):
    made = []

    def make(autopilot: str, n: int = 1, speed: float = SPEED):
        base = free_udp_base(n)
        rt = SimRuntime(ref3, mission, SimConfig(n_copters=n, autopilot=autopilot, base_port=base, speed=speed,
                                                 zenoh=False), world_factory=world_factory())
        made.append(rt)
        return rt.start(), base

    yield make
    for rt in made:
        rt.close()


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_connects_healthy_and_arms(runtime_factory, autopilot):
    """Fast smoke: discovery, health all OK (armable, home, local position), arm, disarm on the ground."""
    rt, port = runtime_factory(autopilot)

    async def scenario():
        m, system = await connect(port)
        try:
            tel, act = TelemetryAsync(system), ActionAsync(system)
            await until(tel.health_all_ok, 10.0, "health_all_ok")
            health = await call(tel.health())
            assert health.is_armable and health.is_home_position_ok and health.is_local_position_ok
            await call(act.arm())
            await until(tel.armed, 5.0, "armed in HEARTBEAT")
            await call(act.disarm())
            await until(lambda: _not(tel.armed()), 5.0, "disarmed")
        finally:
            m.destroy()

    asyncio.run(scenario())
    assert rt.vehicles[0].stats["commands"] >= 2
    assert rt.vehicles[0].stats["handler_errors"] == 0


async def _not(coro):
    return not await coro


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_full_flight_with_acceleration_offboard(runtime_factory, mission, autopilot):
    """connect, health, arm, take off to the mission altitude, offboard acceleration north, stop -> hold,
    land, disarm; telemetry shows each phase."""
    rt, port = runtime_factory(autopilot)
    alt = mission.scenario.takeoff_altitude_m

    async def scenario():
        m, system = await connect(port)
        try:
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await until(tel.health_all_ok, 10.0, "health_all_ok")
            await call(act.set_takeoff_altitude(alt))
            assert abs(await call(act.get_takeoff_altitude()) - alt) < 1e-3
            await call(act.arm())
            await call(act.takeoff())

            async def at_altitude():
                pv = await call(tel.position_velocity_ned(), 2.0)
                return abs(-pv.position.down_m - alt) < 0.3 and abs(pv.velocity.down_m_s) < 0.3
            await until(at_altitude, 40.0, f"hover at {alt} m")
            assert await call(tel.in_air())

            await call(off.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0)))
            await call(off.start())
            before = await call(tel.position_velocity_ned(), 2.0)
            await call(off.set_acceleration_ned(AccelerationNed(1.0, 0.0, 0.0)))  # 1 m/s^2 north
            await asyncio.sleep(1.5 / SPEED)  # 1.5 s of sim time
            during = await call(tel.position_velocity_ned(), 2.0)
            dv_n = during.velocity.north_m_s - before.velocity.north_m_s
            assert dv_n > 0.6, f"north speed grew by {dv_n:.2f} m/s in 1.5 s at 1 m/s^2"
            assert abs(during.velocity.east_m_s) < 0.3 * abs(dv_n)
            assert during.position.north_m > before.position.north_m

            await call(off.stop())

            async def holding():
                pv = await call(tel.position_velocity_ned(), 2.0)
                v = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)
                return pv if v < 0.15 else None
            held = await until(holding, 20.0, "hold after offboard stop")
            await asyncio.sleep(1.0 / SPEED)
            later = await call(tel.position_velocity_ned(), 2.0)
            drift = math.hypot(later.position.north_m - held.position.north_m,
                               later.position.east_m - held.position.east_m)
            assert drift < 0.3, f"drifted {drift:.2f} m while holding"
            assert abs(-later.position.down_m - alt) < 0.6

            await call(act.land())
            await until(lambda: _eq(tel.landed_state(), LandedState.ON_GROUND), 60.0, "landed")
            await call(act.disarm())
            await until(lambda: _not(tel.armed()), 5.0, "disarmed")
        finally:
            m.destroy()

    asyncio.run(scenario())
    st = rt.vehicles[0].stats
    assert st["setpoints"] > 5 and st["handler_errors"] == 0 and st["setpoint_timeouts"] == 0


async def _eq(coro, value):
    return (await coro) == value
