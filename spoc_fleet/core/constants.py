"""Physical constants every model shares, and the swarm caps (one value, one name, one reason)."""

GRAVITY_MPS2 = 9.80665  # standard gravity, m/s^2 (CGPM 1901; ISO 80000-3); also JSBSim's and ArduPilot's GRAVITY_MSS

# Swarm caps: three different limits, each for its own reason.
# chosen: the batch simulator's time per evaluation grows as copters^1.2-1.9 (README: 0.5-2.6 s at 200); at 1000 one
# evaluation takes minutes, past any evolution's budget, and the studies use 3-50 (mission scenario.swarm_size,
# experiment evolution.swarm_size)
MAX_BATCH_SWARM = 1000
# chosen: the lockstep JSBSim world steps every FINken's flight dynamics in one process; 50 run at about real time on
# one core here, which a flight with live agents needs (jsbsim backend, fly --sim, rehearse)
MAX_JSBSIM_SWARM = 50
# a copter's id is its MAVLink system id (1-255 on the wire, MAVLink common.xml); 251-255 stay free for the
# ground side (QGroundControl 255, the agents' and tools' own ids) (spoc-fleet sim, fleet files, agent configs)
MAX_MAVLINK_COPTERS = 250


def check_swarm(field: str, n: int, cap: int, what: str = "") -> int:
    """The one check of a copter count against its cap: one line naming the field and the allowed range."""
    if not 1 <= n <= cap:
        from .errors import SpocInputError

        raise SpocInputError(field, f"must lie in [1, {cap}]{' ' + what if what else ''} (got {n})")
    return n
