"""A Debian bookworm arm64 root, run under QEMU user-mode emulation: the companion (a FINken's Raspberry Pi,
Raspberry Pi OS = Debian 12, arm64, CPython 3.11) proven on an ARM CPU on this x86-64 machine.

- build: `debootstrap --arch=arm64 --variant=minbase --include=python3,python3-venv,ca-certificates bookworm`
  from the Debian mirror this machine's own apt sources name (read at run time), into a cache folder outside the
  clone (/var/cache/spoc-fleet/arm64, else ~/.cache/spoc-fleet/arm64; `SPOC_ARM64_CACHE` overrides), keyed by
  what the root contains (suite, architecture, variant, packages). Inside it, /opt/spoc-fleet/venv (the path
  a bundle's systemd unit names) holds the base set (pyproject's `dependencies`) installed from aarch64 wheels
  the host resolved exactly as `.ci/check_aarch64.py` does; the venv is keyed by that wheel set and rebuilt
  when it changes. The project's own wheel is (re)installed into it for each run from the checkout.
- run: one process in the root (`python .ci/arm64_root.py run [--cwd D] [--bind D]... -- ARGV`): a private
  mount namespace (so /proc, /dev, /sys and the bind mounts vanish with the process on every exit path, also
  SIGKILL; nothing to unmount), chroot, chdir, exec. The kernel's binfmt_misc hands every aarch64 ELF to
  qemu-aarch64-static, registered with the F flag (the interpreter is opened at registration, so nothing of
  QEMU needs to be inside the root). The process keeps its pid through the execs: signals, PR_SET_PDEATHSIG
  and /proc/<pid> figures reach the emulated program itself (its figures are QEMU's: the emulation caveat).
- needs: root, debootstrap, qemu-user-static, binfmt-support (`.ci/run` installs them); `missing()` says what
  is not there, the test skips on that outside CI and fails in CI.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_aarch64 import build_project_wheel, requirements, resolve_aarch64  # noqa: E402

SUITE, ARCH, VARIANT = "bookworm", "arm64", "minbase"
PACKAGES = ("python3", "python3-venv", "ca-certificates")
BUILDER = 1  # bump when the way the root is made changes (part of its key)
VENV = "/opt/spoc-fleet/venv"  # genome_export.bundle.DEFAULT_SPOC_FLEET_BIN's venv: a bundle's unit runs as is
WHEELS = "/var/cache/spoc-wheels"  # inside the root: the aarch64 wheelhouse pip installs from (no index)
BINFMT = Path("/proc/sys/fs/binfmt_misc")
TOOLS = {"debootstrap": "debootstrap", "qemu-aarch64-static": "qemu-user-static", "update-binfmts": "binfmt-support",
         "unshare": "util-linux"}
INSTALL_HINT = ("as root: apt-get update && apt-get install -y debootstrap qemu-user-static binfmt-support "
                "(.ci/run does this)")


def cache_dir() -> Path:
    if os.environ.get("SPOC_ARM64_CACHE"):
        return Path(os.environ["SPOC_ARM64_CACHE"])
    system = Path("/var/cache")
    if os.access(system, os.W_OK):
        return system / "spoc-fleet" / "arm64"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "spoc-fleet" / "arm64"


def root_key() -> str:
    spec = {"suite": SUITE, "arch": ARCH, "variant": VARIANT, "packages": sorted(PACKAGES), "builder": BUILDER}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


# ---- the Debian mirror of this machine's apt sources ------------------------------------------------------------
def _one_line_sources(text: str):
    for line in text.splitlines():
        words = line.split("#", 1)[0].split()
        if len(words) >= 4 and words[0] == "deb":
            words = [w for w in words[1:] if not (w.startswith("[") or w.endswith("]") or "=" in w)]
            if len(words) >= 3:
                yield words[0], [words[1]], words[2:]


def _deb822_sources(text: str):
    for stanza in re.split(r"\n\s*\n", text):
        fields: dict[str, str] = {}
        key = None
        for line in stanza.splitlines():
            if line.startswith("#") or not line.strip():
                continue
            if line[0].isspace() and key:
                fields[key] += " " + line.strip()
            elif ":" in line:
                key, value = line.split(":", 1)
                key = key.strip().lower()
                fields[key] = value.strip()
        if "deb" not in fields.get("types", "").split() or fields.get("enabled", "yes").lower() == "no":
            continue
        for uri in fields.get("uris", "").split():
            yield uri, fields.get("suites", "").split(), fields.get("components", "").split()


def debian_mirror(apt_dir: Path = Path("/etc/apt")) -> str:
    """The first http(s)/file mirror of this machine's apt sources that serves `SUITE main`."""
    entries = []
    files = [apt_dir / "sources.list", *sorted((apt_dir / "sources.list.d").glob("*.list"))]
    for f in files:
        if f.is_file():
            entries += _one_line_sources(f.read_text(errors="replace"))
    for f in sorted((apt_dir / "sources.list.d").glob("*.sources")):
        entries += _deb822_sources(f.read_text(errors="replace"))
    for uri, suites, components in entries:
        if SUITE in suites and "main" in components and re.match(r"(https?|file):", uri):
            return uri
    raise RuntimeError(f"no apt source for Debian {SUITE} main in {apt_dir}/sources.list(.d): the arm64 root "
                       "is made from the mirror this machine's apt uses")


# ---- what this machine needs --------------------------------------------------------------------------------------
def binfmt_ready() -> str:
    """Register qemu-aarch64 with binfmt_misc if it is not (root); '' when aarch64 ELFs run, else why not."""
    entry = BINFMT / "qemu-aarch64"
    if not (BINFMT / "status").exists():
        r = subprocess.run(["mount", "-t", "binfmt_misc", "binfmt_misc", str(BINFMT)], capture_output=True, text=True)
        if r.returncode != 0:
            return f"binfmt_misc cannot be mounted at {BINFMT}: {r.stderr.strip()}"
    if not entry.exists() or "enabled" not in entry.read_text():
        r = subprocess.run(["update-binfmts", "--enable", "qemu-aarch64"], capture_output=True, text=True)
        if r.returncode != 0 or not entry.exists():
            return f"update-binfmts --enable qemu-aarch64 failed: {(r.stderr or r.stdout).strip()}"
    if "flags: " not in (text := entry.read_text()) or "F" not in text.split("flags: ", 1)[1].split()[0]:
        return "the qemu-aarch64 binfmt entry lacks the F flag (the chroot would need QEMU inside it)"
    return ""


def missing() -> str:
    """'' when this machine can build and run the arm64 root, else one sentence saying what is missing."""
    if os.geteuid() != 0:
        return "the arm64 root needs root (debootstrap, chroot, mount namespaces)"
    absent = sorted({pkg for tool, pkg in TOOLS.items() if shutil.which(tool) is None})
    if absent:
        return f"not installed: {', '.join(absent)}; {INSTALL_HINT}"
    return binfmt_ready()


# ---- running one process in the root ----------------------------------------------------------------------------
CLONE_NEWNS, MS_BIND, MS_REC, MS_PRIVATE = 0x00020000, 4096, 16384, 1 << 18


def _mount(libc, src: str | None, target: str, fstype: str | None, flags: int) -> None:
    if libc.mount(src and src.encode(), target.encode(), fstype and fstype.encode(), flags, None) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"mount {src} on {target}: {os.strerror(err)}")


def enter(root: Path, cwd: str = "/", binds: list[str] = ()) -> None:
    """Into `root` for good: a private mount namespace, /proc, /dev, /sys and `binds` (host folders at the same
    path), chroot, chdir. Called in the process that then execs the program."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNS) != 0:
        raise OSError(ctypes.get_errno(), "unshare(CLONE_NEWNS)")
    _mount(libc, None, "/", None, MS_REC | MS_PRIVATE)  # nothing below propagates back to the host
    _mount(libc, "proc", str(root / "proc"), "proc", 0)
    for d in ("/dev", "/sys", *binds):
        target = root / d.lstrip("/")
        target.mkdir(parents=True, exist_ok=True)
        _mount(libc, d, str(target), None, MS_BIND | MS_REC)
    os.chroot(root)
    os.chdir(cwd)


def default_binds() -> list[str]:
    """Host folders the root sees at their own path: the temporary folder(s) test and bench files live in."""
    dirs = {"/tmp", tempfile.gettempdir()}
    return sorted(d for d in dirs if Path(d).is_dir())


ROOT_ENV = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin", "LANG": "C.UTF-8"}


def run_argv(root: Path, argv: list[str], cwd: str | None = None, binds: list[str] | None = None) -> list[str]:
    """The host argv that runs `argv` inside `root` (this interpreter, this file's `run`): what a launcher's
    agent command or a subprocess call takes."""
    out = [sys.executable, str(Path(__file__).resolve()), "run", "--root", str(root)]
    if cwd:
        out += ["--cwd", cwd]
    for b in default_binds() if binds is None else binds:
        out += ["--bind", b]
    return [*out, "--", *argv]


def _run_main(args: list[str]) -> None:
    root, cwd, binds = None, None, []
    while args and args[0] != "--":
        opt, val, args = args[0], args[1], args[2:]
        if opt == "--root":
            root = Path(val)
        elif opt == "--cwd":
            cwd = val
        elif opt == "--bind":
            binds.append(val)
        else:
            raise SystemExit(f"arm64_root run: unknown option {opt}")
    argv = args[1:]
    if root is None or not argv:
        raise SystemExit("usage: arm64_root.py run --root R [--cwd D] [--bind D]... -- ARGV")
    cwd = cwd or os.getcwd()
    enter(root, "/", binds)
    os.chdir(cwd if Path(cwd).is_dir() else "/")
    # the host's interpreter, loader and pip settings (find-links, certificates: host paths) stay outside
    keep = {k: v for k, v in os.environ.items() if k not in ("PATH", "VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME",
                                                             "LD_LIBRARY_PATH", "LD_PRELOAD")
            and not k.startswith("PIP_")}
    os.execve(argv[0], argv, {**keep, **ROOT_ENV})


def in_root(root: Path, *argv, timeout_s: float = 1800, check: bool = True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(run_argv(root, [str(a) for a in argv]), capture_output=True, text=True, timeout=timeout_s,
                       **kw)
    if check and r.returncode != 0:
        raise RuntimeError(f"in the arm64 root, {' '.join(map(str, argv))} exited {r.returncode}:\n"
                           f"{r.stdout[-2000:]}{r.stderr[-3000:]}")
    return r


# ---- building (cached) ------------------------------------------------------------------------------------------
@contextlib.contextmanager
def locked(cache: Path):
    """One user of the cache at a time (a build, or a test/bench run that reinstalls the project wheel)."""
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / "lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def build_root(cache: Path, progress=print) -> Path:
    """The cached root for root_key(), debootstrapped first if it is not there (then 5-15 min on 2 cores)."""
    root = cache / f"{SUITE}-{ARCH}-{root_key()}"
    if (root / ".complete").exists():
        return root
    mirror = debian_mirror()
    tmp = cache / f"{root.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    progress(f"arm64 root: debootstrap {SUITE} {ARCH} ({VARIANT} + {', '.join(PACKAGES)}) into {root} "
             "(once; cached)")
    t0 = time.monotonic()
    # in a private mount namespace: what debootstrap mounts in the target goes away with it, also when killed
    r = subprocess.run(["unshare", "--mount", "--propagation", "private", "debootstrap", f"--arch={ARCH}",
                        f"--variant={VARIANT}", f"--include={','.join(PACKAGES)}", SUITE, str(tmp), mirror],
                       capture_output=True, text=True, timeout=3600)
    if r.returncode != 0:
        log = tmp / "debootstrap" / "debootstrap.log"
        detail = log.read_text(errors="replace")[-3000:] if log.exists() else ""
        raise RuntimeError(f"debootstrap failed ({r.returncode}): {r.stderr[-2000:]}{detail}")
    pkgs = in_root(tmp, "/usr/bin/dpkg-query", "-W", "-f", "${Package} ${Version}\n").stdout
    (tmp / ".contents").write_text(pkgs)
    (tmp / ".complete").write_text(f"{root_key()} built in {time.monotonic() - t0:.0f} s\n")
    tmp.rename(root)
    return root


def ensure_venv(root: Path, wheels: Path, progress=print) -> None:
    """/opt/spoc-fleet/venv in the root with the base set from `wheels` (the host-resolved aarch64 wheels);
    kept while the wheel set is the same."""
    names = sorted(p.name for p in wheels.glob("*.whl"))
    key = hashlib.sha256("\n".join(names).encode()).hexdigest()[:16]
    stamp = root / VENV.lstrip("/") / ".spoc-wheel-set"
    if stamp.exists() and stamp.read_text().split()[0] == key:
        return
    progress(f"arm64 root: venv {VENV} with the base set ({len(names)} wheels)")
    shutil.rmtree(root / VENV.lstrip("/"), ignore_errors=True)
    house = root / WHEELS.lstrip("/")
    shutil.rmtree(house, ignore_errors=True)
    house.mkdir(parents=True)
    for p in wheels.glob("*.whl"):
        shutil.copy2(p, house / p.name)
    in_root(root, "/usr/bin/python3", "-m", "venv", VENV)
    # --no-compile: byte-compiling every module of the base set under emulation (pymavlink alone is 93 MB of
    # generated dialects) takes minutes; the modules the agent imports are compiled once by install_project's
    # warm-up and stay cached in the venv
    in_root(root, f"{VENV}/bin/pip", "install", "-q", "--disable-pip-version-check", "--no-compile", "--no-index",
            "--find-links", WHEELS, *requirements([]))
    stamp.write_text(f"{key}\n" + "\n".join(names) + "\n")


def install_project(root: Path, wheel: Path) -> None:
    """The project's wheel into the root's venv, its dependencies from the wheelhouse only (the base set)."""
    house = root / WHEELS.lstrip("/")
    for old in house.glob("spoc_fleet-*.whl"):
        old.unlink()
    shutil.copy2(wheel, house / wheel.name)
    # the same version as last run's: reinstalled (only it); then every requirement of it must be met by what
    # the venv holds, the base set from the wheelhouse
    in_root(root, f"{VENV}/bin/pip", "install", "-q", "--disable-pip-version-check", "--no-index", "--find-links",
            WHEELS, "--force-reinstall", "--no-deps", f"{WHEELS}/{wheel.name}")
    in_root(root, f"{VENV}/bin/pip", "check", "--disable-pip-version-check")
    # warm-up: what the agent and the bundle check import, byte-compiled now (kept in the venv), so that no
    # measured start-up includes a first run's compilation
    in_root(root, f"{VENV}/bin/python", "-c", "import spoc_fleet.fly.agent, spoc_fleet.cli, genome_export.cli, "
            "genome_export.bundle, mavsdk.asyncio, zenoh, cryptography.x509")


@contextlib.contextmanager
def prepared(progress=print):
    """The root with the checkout's wheel installed, held (locked) for the caller; yields the root's path.
    Raises RuntimeError when something cannot be made (the registry, the mirror, debootstrap)."""
    cache = cache_dir()
    with locked(cache), tempfile.TemporaryDirectory(prefix="spoc-arm64-") as td:
        tmp = Path(td)
        root = build_root(cache, progress)
        res = resolve_aarch64(requirements([]), tmp / "aarch64")
        if res.returncode != 0:
            raise RuntimeError(f"resolving the base set's aarch64 wheels failed:\n{res.stderr[-3000:]}")
        ensure_venv(root, tmp / "aarch64", progress)
        install_project(root, build_project_wheel(tmp))
        yield root


if __name__ == "__main__":
    if sys.argv[1:2] == ["run"]:
        _run_main(sys.argv[2:])
    elif sys.argv[1:2] == ["prepare"]:
        if why := missing():
            raise SystemExit(f"arm64 root: {why}")
        with prepared() as r:
            print(r)
    else:
        raise SystemExit("usage: arm64_root.py prepare | run --root R [--cwd D] [--bind D]... -- ARGV")
