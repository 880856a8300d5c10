"""What one companion agent costs: start-up time, resident memory and CPU per control tick, flying one copter.

Flies `fly --sim` with one copter (the JSBSim world, the coordinator and one `spoc-fleet agent` process, as
the launcher starts them) and watches the agent from outside through /proc:
- start-up: from the agent process's start (/proc/<pid>/stat) to its first status message on Zenoh (imports,
  config and genome checks, the Zenoh session; the MAVLink connection comes after);
- RSS: the agent's peak resident set (VmHWM) over the flight: the Python agent process only (MAVSDK 4 runs
  inside it, so there is no mavsdk_server; were there one, its peak is printed beside, not added); and which
  libraries of note are mapped into the process at the end of the flight (numpy must not be: the agent's
  control law is plain Python);
- CPU per control tick: the agent's CPU time (utime + stime) over the swarm phase divided by the nominal
  control ticks (control_rate_hz x swarm-phase wall seconds), and the same for mavsdk_server.
Baseline in the same run: a bare `python -c 'import mavsdk, zenoh'` (best of 5): its wall time, peak RSS and
CPU time. Each figure is printed as a ratio to it, which is what carries over to another machine: the agent
is interpreter + its libraries, so on a Raspberry Pi it scales with that bare process. The shared yardstick
runs before and after (`ratio_to_yardstick=`, the bare process's start-up rate against it).

--arm64: the same flight flown a second time in the same run, the agent (and the bare baseline) in the
Debian bookworm arm64 root of `.ci/arm64_root.py` under QEMU user-mode emulation (built or reused from its cache,
the checkout's wheel installed with the base set), and both sets of figures printed side by side with their
ratio. Emulation caveat: the arm64 figures are QEMU's (a JIT translating every aarch64 instruction on this
x86-64 CPU, its translation cache inside the process's RSS): they prove the agent runs and keeps up on an ARM
CPU, and are an upper bound, not a prediction of a Raspberry Pi's figures.

Usage: python bench/agent_footprint.py [--duration 30] [--agent-python PATH] [--arm64]
(--agent-python: run the agent from another venv, e.g. one with only the base install)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ratio_line, yardstick_evals_per_s  # noqa: E402

TCK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def cpu_s(pid: int) -> float:
    f = _stat(pid)
    return (int(f[11]) + int(f[12])) / TCK  # utime + stime


def started_boot_s(pid: int) -> float:
    return int(_stat(pid)[19]) / TCK  # starttime, seconds since boot (CLOCK_BOOTTIME)


def mem_mb(pid: int) -> dict[str, float]:
    """VmHWM (peak resident), VmRSS and its parts: RssAnon (the process's own memory) and RssFile (pages of
    mapped files, mostly shared libraries: clean, shared with other processes, dropped under pressure)."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key = line.split(":", 1)[0]
        if key in ("VmHWM", "VmRSS", "RssAnon", "RssFile", "RssShmem"):
            out[key] = int(line.split()[1]) / 1024
    return out


def hwm_mb(pid: int) -> float:
    return mem_mb(pid).get("VmHWM", 0.0)


NOTABLE = ("numpy", "pydantic_core", "zenoh", "mavsdk", "cryptography", "libcrypto", "numba", "llvmlite", "jsbsim")


def mapped(pid: int) -> list[str]:
    """Which NOTABLE libraries (shared objects) are mapped into the process now."""
    try:
        paths = {line.split()[-1] for line in Path(f"/proc/{pid}/maps").read_text().splitlines()
                 if len(line.split()) >= 6}
    except OSError:
        return []
    return [n for n in NOTABLE if any(f"/{n}" in p for p in paths)]


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def bare_baseline(runs: int = 5, python: list[str] | None = None) -> dict:
    """Best of `runs` bare `python -c 'import mavsdk, zenoh'`: wall s, peak RSS MB, CPU s (from wait4).
    `python`: the interpreter's argv (default this one; the arm64 root's, through its runner)."""
    best = None
    for _ in range(runs):
        t0 = time.perf_counter()
        p = subprocess.Popen([*(python or [sys.executable]), "-c", "import mavsdk, zenoh"])
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode != 0:
            raise SystemExit("the baseline `python -c 'import mavsdk, zenoh'` failed")
        r = {"wall_s": wall, "rss_mb": ru.ru_maxrss / 1024, "cpu_s": ru.ru_utime + ru.ru_stime}
        best = r if best is None else {k: min(best[k], r[k]) for k in r}
    return best


class Watch:
    """Finds the agent among the launcher's children and samples it until the flight ends."""

    def __init__(self):
        self.agent = self.server = None
        self.agent_start_boot_s = None
        self.first_status_boot_s = None
        self.agent_hwm = self.server_hwm = 0.0
        self.agent_at_peak: dict[str, float] = {}  # the RSS parts when VmRSS was highest
        self.marks: dict[str, tuple[float, float, float]] = {}  # phase -> (wall, agent cpu, server cpu)
        self.libraries: list[str] = []  # NOTABLE libraries mapped into the agent when the land command went out
        self._session = None

    def progress(self, text: str) -> None:
        print(f"  {text}", flush=True)
        for phase in ("start", "land"):
            if f"command {phase}" in text and phase not in self.marks and self.agent:
                self.marks[phase] = (time.monotonic(), cpu_s(self.agent), cpu_s(self.server) if self.server else 0.0)
                if phase == "land":
                    self.libraries = mapped(self.agent)

    def _find(self) -> None:
        for pid in children(os.getpid()):
            argv = cmdline(pid)
            if "agent" in argv and "--copter-id" in argv:
                self.agent, self.agent_start_boot_s = pid, started_boot_s(pid)
                hub = argv[argv.index("--zenoh-connect") + 1]
                self._subscribe(hub, argv[argv.index("--fleet") + 1])
                return

    def _subscribe(self, hub: str, fleet: str) -> None:
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["{hub}"]')
        self._session = zenoh.open(conf)

        def on_status(_sample):
            if self.first_status_boot_s is None:
                self.first_status_boot_s = time.clock_gettime(time.CLOCK_BOOTTIME)

        self._sub = self._session.declare_subscriber(f"spoc/{fleet}/copter/0/status", on_status)

    async def run(self) -> None:
        while True:
            try:
                if self.agent is None:
                    self._find()
                else:
                    mem = mem_mb(self.agent)
                    self.agent_hwm = max(self.agent_hwm, mem.get("VmHWM", 0.0))
                    if mem.get("VmRSS", 0.0) >= self.agent_at_peak.get("VmRSS", 0.0):
                        self.agent_at_peak = mem
                    if self.server is None:
                        kids = [c for c in children(self.agent) if "mavsdk_server" in " ".join(cmdline(c))]
                        self.server = kids[0] if kids else None
                    if self.server:
                        self.server_hwm = max(self.server_hwm, hwm_mb(self.server))
            except (OSError, IndexError, ValueError):
                pass  # a process that just ended
            await asyncio.sleep(0.05 if self.first_status_boot_s is None else 0.25)

    def close(self) -> None:
        if self._session is not None:
            self._session.close()


async def fly(args, watch: Watch, agent_command: tuple[str, ...] = ()) -> float:
    from spoc_fleet.fly.launcher import SimFlight, fly_sim
    from spoc_fleet.core.genome import reference_genome
    from spoc_fleet.core.mission import load_mission

    m = load_mission().with_changes(scenario={"swarm_size": 1})
    g = reference_genome("III")
    tmp = Path(tempfile.mkdtemp(prefix="bench-agent-"))
    (tmp / "g.json").write_text(g.to_json())
    (tmp / "m.toml").write_text(m.to_toml())
    cfg = SimFlight(genome=g, genome_path=tmp / "g.json", mission=m, mission_path=tmp / "m.toml", copters=1,
                    duration_s=args.duration)
    if agent_command:
        cfg.agent_command = agent_command
    sampler = asyncio.create_task(watch.run())
    try:
        await fly_sim(cfg, progress=watch.progress)
    finally:
        sampler.cancel()
        await asyncio.gather(sampler, return_exceptions=True)
    return m.simulator.control_rate_hz


def measure(args, agent_command: tuple[str, ...] = (), bare_python: list[str] | None = None) -> dict:
    """One flight with one agent, watched from outside; its figures and the bare baseline's."""
    bare = bare_baseline(python=bare_python)
    watch = Watch()
    try:
        rate_hz = asyncio.run(fly(args, watch, agent_command))
    finally:
        watch.close()
    if watch.agent is None or watch.first_status_boot_s is None or not {"start", "land"} <= watch.marks.keys():
        raise SystemExit(f"the agent was not observed through the flight (marks {sorted(watch.marks)})")
    (w0, a0, s0), (w1, a1, s1) = watch.marks["start"], watch.marks["land"]
    ticks = (w1 - w0) * rate_hz
    return {"bare": bare, "watch": watch, "rate_hz": rate_hz, "ticks": ticks, "swarm_wall_s": w1 - w0,
            "startup_s": watch.first_status_boot_s - watch.agent_start_boot_s,
            "cpu_ms": (a1 - a0) / ticks * 1e3, "cpu_share": (a1 - a0) / (w1 - w0),
            "server_ms": (s1 - s0) / ticks * 1e3, "server_share": (s1 - s0) / (w1 - w0)}


def report(r: dict, suffix: str = "") -> None:
    """The `name=value unit` lines of one measurement (`suffix`: `_arm64` for the emulated agent's)."""
    bare, watch = r["bare"], r["watch"]
    bare_ms = bare["cpu_s"] * 1e3
    print(f"baseline{suffix}: python -c 'import mavsdk, zenoh': {bare['wall_s']:.3f} s, {bare['rss_mb']:.1f} MB RSS, "
          f"{bare_ms:.0f} ms CPU (best of 5)")
    print(f"agent_startup_s{suffix}={r['startup_s']:.3f} s  ratio_to_bare={r['startup_s'] / bare['wall_s']:.2f}  "
          "(process start -> first status on Zenoh)")
    print(f"agent_rss_mb{suffix}={watch.agent_hwm:.1f} MB  ratio_to_bare={watch.agent_hwm / bare['rss_mb']:.2f}  "
          f"(peak VmHWM of the agent process; target <= 70 MB natively; at the highest VmRSS sample "
          f"{watch.agent_at_peak.get('VmRSS', 0):.1f} MB = {watch.agent_at_peak.get('RssAnon', 0):.1f} MB own "
          f"(RssAnon) + {watch.agent_at_peak.get('RssFile', 0):.1f} MB mapped files, shared libraries (RssFile))"
          + (f"  mavsdk_server child {watch.server_hwm:.1f} MB" if watch.server else
             "  (MAVSDK runs in the agent's process: no mavsdk_server child)"))
    print(f"agent libraries mapped{suffix}: {', '.join(watch.libraries) or '(none read)'}; numpy "
          f"{'LOADED' if 'numpy' in watch.libraries else 'not loaded'}")
    print(f"agent_cpu_per_tick_ms{suffix}={r['cpu_ms']:.3f} ms  ratio_to_bare={r['cpu_ms'] / bare_ms:.4f}  "
          f"({r['cpu_share'] * 100:.1f} % of one core over {r['swarm_wall_s']:.1f} s, {r['ticks']:.0f} ticks at "
          f"{r['rate_hz']:g} Hz)" + (f"  mavsdk_server {r['server_ms']:.3f} ms/tick ({r['server_share'] * 100:.1f} %)"
                                     if watch.server else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="swarm phase, s (speed 1)")
    ap.add_argument("--agent-python", default=None, help="interpreter the agent runs with (default: this one)")
    ap.add_argument("--arm64", action="store_true", help="fly it again with the agent in the emulated arm64 root")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    y0 = yardstick_evals_per_s()
    with contextlib.ExitStack() as stack:
        native = measure(args, (args.agent_python, "-m", "spoc_fleet") if args.agent_python else (),
                         [args.agent_python] if args.agent_python else None)
        arm = None
        if args.arm64:
            sys.path.insert(0, str(Path(__file__).resolve().parent.parent / ".ci"))
            import arm64_root

            if why := arm64_root.missing():
                raise SystemExit(f"--arm64: {why}")
            root = stack.enter_context(arm64_root.prepared(progress=lambda t: print(f"  {t}", flush=True)))
            arm = measure(args, tuple(arm64_root.run_argv(root, [f"{arm64_root.VENV}/bin/spoc-fleet"])),
                          arm64_root.run_argv(root, [f"{arm64_root.VENV}/bin/python"]))
    y1 = yardstick_evals_per_s()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; agent interpreter "
          f"{args.agent_python or sys.executable}" + ("; then the arm64 root's under QEMU user-mode emulation"
                                                      if arm else ""))
    report(native)
    if arm:
        report(arm, "_arm64")
        print(f"arm64_over_native: start-up x{arm['startup_s'] / native['startup_s']:.1f}, peak RSS "
              f"x{arm['watch'].agent_hwm / native['watch'].agent_hwm:.1f}, CPU per tick "
              f"x{arm['cpu_ms'] / native['cpu_ms']:.1f}  (QEMU user-mode emulation on this CPU, not a Raspberry Pi)")
    print(ratio_line(y0, y1, 1.0 / native["bare"]["wall_s"], "bare mavsdk+zenoh start-ups per s"))


if __name__ == "__main__":
    main()
