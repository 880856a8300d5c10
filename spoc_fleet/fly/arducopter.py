"""A real ArduCopter SITL process: the binary checked, free ports chosen, started, stopped.

ArduPilot's SITL build (`./waf configure --board sitl && ./waf copter`, binary `build/sitl/bin/arducopter`)
is the real firmware on this machine. One instance is one process with its own working directory
(it writes `eeprom.bin`, the parameters, and its logs there). Ports are chosen free, never fixed, so
instances of several users and tests coexist: SERIAL0 (a GCS), SERIAL1, SERIAL2 (TELEM2, the companion
link) are TCP ports `base`, `base + 2`, `base + 3` (ArduPilot's `--base-port`, libraries/AP_HAL_SITL/
SITL_cmdline.cpp); RC input, IR-lock and, for `--model JSON`, the physics ports are UDP.

SERIAL0 is started without waiting for a client (`--serial0 tcp:0`), so the firmware boots at once.
Every instance gets SIGKILL when its parent dies (prctl PDEATHSIG, as every process the project starts).
"""

from __future__ import annotations

import mmap
import os
import random
import re
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.lifecycle import preexec_batch_die_with_parent, preexec_die_with_parent

ENV_VAR = "SPOC_ARDUCOPTER"
HOW_TO_BUILD = ("build ArduCopter SITL from ArduPilot's source (git clone --recurse-submodules of ArduPilot; "
                "./waf configure --board sitl; ./waf copter; the binary is build/sitl/bin/arducopter) and pass it "
                f"as --arducopter PATH (tests read ${ENV_VAR})")
_VERSION = re.compile(rb"ArduCopter V(\d+\.\d+\.\d+(?:-[A-Za-z0-9]+)?)(?: \(([0-9a-f]{8})\))?")
_SITL_MARK = b"Starting SITL input"  # libraries/AP_HAL_SITL/SITL_State.cpp: only SITL builds print it
STOP_GRACE_S = 3.0


@dataclass(frozen=True)
class ArduCopterBinary:
    """An ArduCopter SITL executable and the version its own banner names (`ArduCopter V4.7.0-dev`)."""

    path: Path
    version: str  # "4.7.0-dev"
    git_hash: str | None  # the 8-hex commit in the banner, when the build has one

    @property
    def release(self) -> str:
        """The release number without a pre-release tag ("4.7.0")."""
        return self.version.split("-")[0]

    @property
    def is_release(self) -> bool:
        return "-" not in self.version


def check_arducopter(path: str | os.PathLike, option: str = "--arducopter") -> ArduCopterBinary:
    """The binary at `path`, read (not run): an executable file whose banner says ArduCopter and SITL."""
    p = Path(path).expanduser()
    if not p.exists():
        raise SpocInputError(option, f"{p} does not exist; {HOW_TO_BUILD}")
    if not p.is_file() or not os.access(p, os.X_OK):
        raise SpocInputError(option, f"{p} is not an executable file; give the arducopter SITL binary")
    try:
        with p.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            banners = [(m.group(1).decode(), m.group(2).decode() if m.group(2) else None)
                       for m in _VERSION.finditer(data)]
            sitl = data.find(_SITL_MARK) >= 0
    except (OSError, ValueError) as e:  # unreadable, or empty (mmap of 0 bytes)
        raise SpocInputError(option, f"{p} cannot be read as an ArduCopter binary ({e})") from None
    if not banners:
        raise SpocInputError(option, f"{p} is not ArduCopter (no 'ArduCopter V…' banner in the binary); "
                                     "give the arducopter SITL binary")
    if not sitl:
        raise SpocInputError(option, f"{p} is ArduCopter but not a SITL build (board sitl); {HOW_TO_BUILD}")
    version, git_hash = max(banners, key=lambda b: b[1] is not None)  # the banner with the commit, if any
    return ArduCopterBinary(path=p.resolve(), version=version, git_hash=git_hash)


def _ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (where every bind to port 0 lands); 32768 if unknown."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _free_port(kind: int) -> int:
    """A free port below the kernel's ephemeral range: the firmware binds it only when it boots, and a socket the
    world, the relay or a test binds to port 0 in the meantime could otherwise be given the same port ("bind
    failed ... Address already in use"). Falls back to a port-0 port where that range is too small."""
    top = _ephemeral_low() - 4  # room for the TCP base's + 2 and + 3
    rng = random.SystemRandom()
    for _ in range(200 if top > 12_000 else 0):
        p = rng.randrange(10_000, top)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("0.0.0.0", p))
            except OSError:
                continue
            return p
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("0.0.0.0", 0))
        return s.getsockname()[1]


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _free_tcp_base() -> int:
    """A TCP port p with p, p + 2, p + 3 free (SERIAL0, SERIAL1, SERIAL2)."""
    for _ in range(200):
        p = _free_port(socket.SOCK_STREAM)
        if p + 3 <= 65535 and all(_tcp_free(p + k) for k in (0, 2, 3)):
            return p
    raise RuntimeError("no free TCP port triple for an ArduCopter SITL instance on this machine")


@dataclass(frozen=True)
class SitlPorts:
    """One instance's ports (chosen free when the instance starts)."""

    base: int  # SERIAL0 TCP; SERIAL1 = base + 2, SERIAL2 = base + 3
    rc_in: int  # UDP
    irlock: int  # UDP
    sim_in: int  # UDP: a JSON physics peer's replies arrive here (--sim-port-in)
    sim_out: int  # UDP: the servo packets go to the physics peer here (--sim-port-out)

    @property
    def serial0(self) -> int:
        return self.base

    @property
    def serial1(self) -> int:
        return self.base + 2

    @property
    def serial2(self) -> int:
        return self.base + 3

    @classmethod
    def free(cls) -> "SitlPorts":
        udp = [_free_port(socket.SOCK_DGRAM) for _ in range(4)]
        while len(set(udp)) < 4:
            udp = [_free_port(socket.SOCK_DGRAM) for _ in range(4)]
        return cls(_free_tcp_base(), *udp)


@dataclass
class ArduCopterSitl:
    """One ArduCopter SITL process. `start()` returns when its MAVLink ports accept connections.

    `model`: "+" / "quad" / "x" (ArduPilot's own physics) or "JSON:127.0.0.1" (a physics peer on `ports.sim_out`).
    `defaults`: parameter files the firmware loads as defaults at boot (`--defaults a,b`), not the user's load.
    """

    binary: ArduCopterBinary
    workdir: Path
    model: str = "quad"
    defaults: Sequence[Path] = ()
    speedup: float = 1.0
    sysid: int | None = None
    home: tuple[float, float, float, float] | None = None  # lat_deg, lon_deg, alt_m (AMSL), heading_deg
    wipe: bool = False
    extra_args: Sequence[str] = ()
    ports: SitlPorts = field(default_factory=SitlPorts.free)
    batch: bool = False  # SCHED_BATCH, as a lockstep world's peer (lifecycle.preexec_batch_die_with_parent)
    proc: subprocess.Popen | None = field(default=None, init=False, repr=False)

    @property
    def log_path(self) -> Path:
        return self.workdir / "arducopter.log"

    def argv(self) -> list[str]:
        a = [str(self.binary.path), "--model", self.model, "--speedup", f"{self.speedup:g}",
             "--base-port", str(self.ports.base), "--rc-in-port", str(self.ports.rc_in),
             "--irlock-port", str(self.ports.irlock), "--sim-port-in", str(self.ports.sim_in),
             "--sim-port-out", str(self.ports.sim_out), "--serial0", "tcp:0"]
        if self.defaults:
            a += ["--defaults", ",".join(str(Path(d).resolve()) for d in self.defaults)]
        if self.sysid is not None:
            a += ["--sysid", str(self.sysid)]
        if self.home is not None:
            lat, lon, alt, hdg = self.home  # degrees to 1e-7, the firmware's own resolution (Location's int32)
            a += ["--home", f"{lat:.7f},{lon:.7f},{alt:.9g},{hdg:.9g}"]
        return a + list(self.extra_args)  # `wipe` is done by start(), not by -w (see there)

    def launch(self) -> "ArduCopterSitl":
        """Start the process without waiting. With `--model JSON` the firmware opens its MAVLink ports only once
        its physics peer answers (it blocks on the first servo packet's reply), so the peer must run first."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self.wipe:  # not SITL's -w: a reboot re-executes the process with its own argv, and -w would wipe again
            (self.workdir / "eeprom.bin").unlink(missing_ok=True)  # (the parameters a loader just wrote and rebooted for)
        with self.log_path.open("ab") as log:
            self.proc = subprocess.Popen(self.argv(), cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True,
                                         preexec_fn=preexec_batch_die_with_parent if self.batch
                                         else preexec_die_with_parent)
        return self

    def start(self, ready_timeout_s: float = 60.0) -> "ArduCopterSitl":
        """Start the process and wait until SERIAL0..2 accept TCP connections (boot, not flight readiness)."""
        self.launch()
        return self.wait_ports(ready_timeout_s)

    def wait_ports(self, ready_timeout_s: float = 60.0) -> "ArduCopterSitl":
        """Wait until SERIAL0..2 accept TCP connections; a process that exits or hangs is an error (and stopped)."""
        deadline = time.monotonic() + ready_timeout_s
        for port in (self.ports.serial0, self.ports.serial1, self.ports.serial2):
            while not self._accepts(port):
                if self.proc.poll() is not None:
                    raise RuntimeError(f"arducopter exited with status {self.proc.returncode} while starting: "
                                       f"{self.tail()}")
                if time.monotonic() > deadline:
                    self.stop()
                    raise TimeoutError(f"arducopter did not open TCP {port} within {ready_timeout_s:g} s: {self.tail()}")
                time.sleep(0.05)
        return self

    @staticmethod
    def _accepts(port: int) -> bool:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            return False

    def url(self, serial: int = 2) -> str:
        """MAVSDK >= 4 connection URL of SERIALn (2 = TELEM2, the companion's port)."""
        return f"tcpout://127.0.0.1:{(self.ports.serial0, self.ports.serial1, self.ports.serial2)[serial]}"

    def pymavlink_url(self, serial: int = 0) -> str:
        return f"tcp:127.0.0.1:{(self.ports.serial0, self.ports.serial1, self.ports.serial2)[serial]}"

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def tail(self, n_lines: int = 8) -> str:
        try:
            return " | ".join(self.log_path.read_text(errors="replace").splitlines()[-n_lines:])
        except OSError:
            return ""

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after a grace period; the process group goes (ArduPilot forks nothing, but be sure)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                os.killpg(self.proc.pid, signal.SIGCONT)  # a stopped one (fault freeze-firmware) takes it now
                self.proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            except ProcessLookupError:
                pass
        return self.proc.returncode

    def __enter__(self) -> "ArduCopterSitl":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()


def default_binary() -> Path | None:
    """The binary named by $SPOC_ARDUCOPTER, if any."""
    v = os.environ.get(ENV_VAR)
    return Path(v) if v else None
