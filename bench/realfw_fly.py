"""`fly --sim --arducopter PATH` against `fly --sim` (the simulated vehicle): sim seconds per wall second, --speed 0.

Prints
  realfw_sim_per_wall=<x> x     real ArduCopter SITL, N copters, from the first lockstep tick to the record
                                (since the relay the ticks start once the parameters are read, ~3 s of sim time:
                                EKF start, arming and take-off, at one stand a second, are in it; swarm, landing)
  realfw_swarm_sim_per_wall=<x> the swarm phase alone (coordinator's record clock: start tick to end tick)
  realfw_boot_wall_s=<s> s      the whole command's wall time minus that lockstep part (start-up, the bench's
                                parameter load, the firmwares and agents up)
  simvehicle_sim_per_wall=<x> x the same flight with the simulated vehicle (`fly --sim`), in the same run
  realfw_over_simvehicle=<r>    the ratio of the two
  realfw_cpu_per_wall=...       CPU seconds per wall second over the whole command: world, firmwares, agents and
                                their mavsdk_servers, the launcher (coordinator)
  machine_idle_per_wall=, machine_steal_per_wall=  over the real-firmware flight: the cores' idle time and the
                                time the hypervisor gave them to others (steal), CPU seconds per wall second
  load=<1 min load average> before and after
  ratio_to_yardstick=           realfw_sim_per_wall against the shared yardstick, run before and after
Usage: python bench/realfw_fly.py [--arducopter PATH] [--pdef F] [--copters 7] [--duration 20] [--profile]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ROOT, ratio_line, yardstick_evals_per_s  # noqa: E402

SHARED = ROOT.parent / "shared" / "ardupilot"


def kind(cmdline: str) -> str:
    if "arducopter" in cmdline and "--model" in cmdline:
        return "firmware"
    if "mavsdk_server" in cmdline:
        return "mavsdk_server"
    if " agent " in cmdline:  # before " sim ": an agent's argv names --fleet sim
        return "agent"
    if " sim " in cmdline:
        return "world"
    if " fly " in cmdline:
        return "launcher"
    return "other"


def schedstat_s(pid: int) -> tuple[float, float]:
    """(on-CPU, waiting-for-a-CPU) seconds of every thread of `pid` (/proc/PID/task/*/schedstat, nanoseconds)."""
    run = wait = 0
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0.0, 0.0
    for t in tasks:
        try:
            with open(f"/proc/{pid}/task/{t}/schedstat") as f:
                a, b, _n = f.read().split()
            run, wait = run + int(a), wait + int(b)
        except (OSError, ValueError):
            pass
    return run * 1e-9, wait * 1e-9


def fly(out: Path, extra: list[str], env: dict | None = None) -> tuple[float, dict, dict, dict]:
    """Run one `fly --sim`; CPU and run-queue wait per process kind sampled from /proc until it ends (children
    included; threads that ended between two samples are missed)."""
    import psutil

    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--speed", "0", "--seed", "5", "--out",
                          str(out), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, **(env or {})})
    cpu: dict[int, tuple[str, float]] = {}
    runq: dict[int, tuple[str, float]] = {}
    root = psutil.Process(p.pid)

    def sample():
        while p.poll() is None:
            try:
                procs = [root] + root.children(recursive=True)
            except psutil.Error:
                break
            for q in procs:
                try:
                    t = q.cpu_times()
                    k = kind(" ".join(q.cmdline()))
                    cpu[q.pid] = (k, t.user + t.system)
                    runq[q.pid] = (k, schedstat_s(q.pid)[1])
                except psutil.Error:
                    pass
            time.sleep(0.5)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    stdout, stderr = p.communicate(timeout=3600)
    th.join(2)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        raise SystemExit(f"fly failed ({p.returncode}):\n{stdout[-3000:]}\n{stderr[-3000:]}")
    by, wait = defaultdict(float), defaultdict(float)
    for k, c in cpu.values():
        by[k] += c
    for k, c in runq.values():
        wait[k] += c
    return (wall, json.loads((out / "summary.json").read_text()), {k: round(v / wall, 3) for k, v in by.items()},
            {k: round(v / wall, 3) for k, v in wait.items()})


def machine_cpu_s() -> tuple[float, float]:
    """(idle, steal) CPU seconds of the whole machine so far (/proc/stat's first line, proc(5))."""
    with open("/proc/stat") as stat:
        f = stat.readline().split()
    tick = os.sysconf("SC_CLK_TCK")
    return (int(f[4]) + int(f[5])) / tick, int(f[8]) / tick


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arducopter", default=os.environ.get("SPOC_ARDUCOPTER", str(SHARED / "arducopter")))
    ap.add_argument("--pdef", default=None)
    ap.add_argument("--copters", type=int, default=7)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--profile", action="store_true", help="the world writes where its wall time goes "
                    "(sim_bridge.json_world.FrameProfile); printed as realfw_profile_* lines")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-realfw-"))
    common = ["--copters", str(args.copters), "--duration", str(args.duration)]
    load0 = os.getloadavg()[0]
    y0 = yardstick_evals_per_s()
    real = common + ["--arducopter", args.arducopter] + (["--pdef", args.pdef] if args.pdef else [])
    prof_path = tmp / "world-profile.json"
    agent_prof = tmp / "agent-profiles"
    agent_prof.mkdir()
    m0, t0 = machine_cpu_s(), time.monotonic()
    wall_r, s_r, cpu_r, runq_r = fly(tmp / "realfw", real, {"SPOC_JSON_PROFILE": str(prof_path),
                                                           "SPOC_AGENT_PROFILE": str(agent_prof)} if args.profile
                                     else None)
    m1, t1 = machine_cpu_s(), time.monotonic()
    wall_s, s_s, _, _ = fly(tmp / "simvehicle", common)
    y1 = yardstick_evals_per_s()
    load1 = os.getloadavg()[0]
    r, v = s_r["clock"]["sim_per_wall"], s_s["clock"]["sim_per_wall"]
    print(f"realfw_sim_per_wall={r:.3g} x  ({args.copters} copters, {s_r['clock']['sim_s']:g} s of sim in "
          f"{s_r['clock']['wall_s']:g} s of wall, ArduCopter {s_r['firmware']['version']})")
    print(f"realfw_swarm_sim_per_wall={s_r['clock'].get('swarm_sim_per_wall')} x  (the swarm phase alone, "
          f"{s_r['clock'].get('swarm_wall_s')} s of wall; simulated vehicle {s_s['clock'].get('swarm_sim_per_wall')} x)")
    print(f"realfw_boot_wall_s={wall_r - s_r['clock']['wall_s']:.1f} s  (command {wall_r:.1f} s)")
    print(f"simvehicle_sim_per_wall={v:.3g} x  (command {wall_s:.1f} s)")
    print(f"realfw_over_simvehicle={r / v:.3g}")
    print("realfw_cpu_per_wall=" + ",".join(f"{k}:{c}" for k, c in sorted(cpu_r.items())))
    print("realfw_runq_wait_per_wall=" + ",".join(f"{k}:{c}" for k, c in sorted(runq_r.items()))
          + "  (seconds a process kind's threads waited for a CPU, per wall second)")
    if args.profile and prof_path.exists():
        prof = json.loads(prof_path.read_text())
        for ph, parts in prof["us_per_frame"].items():
            if prof["frames"][ph]:
                print(f"realfw_profile_{ph}_us_per_frame=" + ",".join(f"{k}:{v}" for k, v in parts.items() if v)
                      + f"  ({prof['frames'][ph]} frames)")
        for key in ("rtt_us", "last_share", "world_wake_us", "world_wake_pct_us", "world_wake_over_2ms_s",
                    "stalls"):
            print(f"realfw_profile_{key}=" + json.dumps(prof[key], separators=(",", ":")))
        print(f"realfw_profile_json={prof_path}")
        agents = [json.loads(f.read_text()) for f in sorted(agent_prof.glob("agent-*.json"))]
        if agents:  # spoc_fleet.fly.lockstep.TickProfile: the mean over the agents of each part, per swarm tick
            parts = {k: round(sum(a["us_per_tick"][k] for a in agents) / len(agents), 1) for k in agents[0]["us_per_tick"]}
            cpu = round(sum(a["cpu_us_per_tick"] for a in agents) / len(agents), 1)
            print("realfw_profile_agent_us_per_tick=" + ",".join(f"{k}:{v}" for k, v in parts.items())
                  + f",cpu:{cpu}  ({len(agents)} agents, {agents[0]['ticks']} swarm ticks)")
    print(f"machine_idle_per_wall={(m1[0] - m0[0]) / (t1 - t0):.2f}  machine_steal_per_wall="
          f"{(m1[1] - m0[1]) / (t1 - t0):.3f}  (CPU s per wall s over the real-firmware command, {os.cpu_count()} cores)")
    print(f"load={load0:.1f} before, {load1:.1f} after (2 cores: {os.cpu_count()})")
    print(ratio_line(y0, y1, r, "realfw_sim_per_wall"))


if __name__ == "__main__":
    main()
