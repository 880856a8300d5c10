"""CPU the standalone world needs per copter at speed 1, with every MAVLink stream and Zenoh ranges running.

Starts `spoc-fleet sim --copters 7` as its own process, listens on all seven MAVLink ports and asks each
vehicle for what an agent asks for (the simulated ArduPilot streams nothing unasked; SET_MESSAGE_INTERVAL at
the agent's rates, `spoc_fleet.fly.firmware`, + DISTANCE_SENSOR), so the frames are delivered as to seven
agents, and subscribes to the fleet's Zenoh keys, then reads the
sim process's CPU time (/proc/<pid>/stat) over a wall window after a warm-up. Baseline in the same
run: the bare lockstep world (JSBSim + flight controller, no protocols) stepped in this process for
the same sim time, so the protocol layer's share is visible and machine load cancels out of the ratio.

Prints, last: vehicle_cpu_per_copter=<percent> %   (target: 7 copters < 50 % of one core)
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from spoc_fleet.core.bus import zenoh_config
from spoc_fleet.fly.launcher import free_tcp_port, free_udp_base
from spoc_fleet.core.genome import reference_genome
from spoc_fleet.core.messages import fleet_keys
from spoc_fleet.core.mission import load_mission


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copters", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured wall window")
    ap.add_argument("--warmup", type=float, default=4.0)
    args = ap.parse_args()
    n = args.copters
    mission = load_mission()
    genome = reference_genome("III")  # 16 sensors: the most DISTANCE_SENSOR traffic
    tmp = Path(tempfile.mkdtemp())
    (tmp / "g.json").write_text(genome.to_json())
    base, zport = free_udp_base(n), free_tcp_port()

    # the clients: one UDP listener per copter, one Zenoh subscriber for the fleet
    counts = {"zenoh_msgs": 0}
    stop = threading.Event()
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.settimeout(0.2)
        socks.append(s)

    from pymavlink.dialects.v20 import ardupilotmega as mav

    # what the agent's request_message_rates asks for (MAVSDK set_rate_* -> these message ids), Hz
    wanted = {mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20, mav.MAVLINK_MSG_ID_ATTITUDE: 20,
              mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5, mav.MAVLINK_MSG_ID_SYS_STATUS: 2,
              mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5,
              mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10}

    def drain(s, sysid):
        enc = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        asked = False
        while not stop.is_set():
            try:
                _data, addr = s.recvfrom(65535)
            except OSError:
                continue
            if not asked:
                for mid, hz in wanted.items():
                    s.sendto(enc.command_long_encode(sysid, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz,
                                                     0, 0, 0, 0, 0).pack(enc), addr)
                asked = True

    threads = [threading.Thread(target=drain, args=(s, i + 1), daemon=True) for i, s in enumerate(socks)]
    for t in threads:
        t.start()
    proc = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "sim", "--copters", str(n), "--genome",
                             str(tmp / "g.json"), "--base-port", str(base), "--fleet", "bench",
                             "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(n):
            proc.stdout.readline()
        sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{zport}"]))
        sub = sess.declare_subscriber(fleet_keys("bench"), lambda s: counts.__setitem__("zenoh_msgs",
                                                                                        counts["zenoh_msgs"] + 1))
        time.sleep(args.warmup)
        c0, w0, z0 = cpu_s(proc.pid), time.monotonic(), counts["zenoh_msgs"]
        time.sleep(args.seconds)
        c1, w1 = cpu_s(proc.pid), time.monotonic()
        zen_rate = (counts["zenoh_msgs"] - z0) / (w1 - w0)
        proc.terminate()
        _, err = proc.communicate(timeout=20)
        sub.undeclare()
        sess.close()
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        for s in socks:
            s.close()
    total = 100.0 * (c1 - c0) / (w1 - w0)

    # baseline: the bare world for the same sim time (speed 1 => sim seconds = wall seconds)
    from sim_bridge.world import World

    world = World(genome, mission, n_copters=n)
    world.step(10)  # load the compiled controller
    b_c0 = time.process_time()
    world.step(int(round(args.seconds / world.dt_s)))
    world_only = 100.0 * (time.process_time() - b_c0) / args.seconds

    print(f"# machine: {os.cpu_count()} cores, {n} copters, speed 1, {args.seconds:.0f} s window; "
          f"sim process {total:.1f} % of one core in all, bare world {world_only:.1f} % "
          f"(protocols {total - world_only:.1f} %); Zenoh {zen_rate:.0f} msg/s received; "
          f"sim stats: {err.strip().splitlines()[-1] if err.strip() else '-'}", file=sys.stderr)
    print(f"world_only_cpu_per_copter={world_only / n:.2f} %")
    print(f"vehicle_cpu_per_copter={total / n:.2f} %")


if __name__ == "__main__":
    main()
