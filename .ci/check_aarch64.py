"""aarch64 proven: the base install (pyproject's `dependencies`, what a FINken's Raspberry Pi runs) resolves to
binary wheels for 64-bit Raspberry Pi OS (manylinux_2_28_aarch64, CPython 3.11), and nothing would have to be
built from source there. Also builds the project's own wheel and reports its size.

Prints one line per figure (`name=value unit`). Exit 0 when it holds (or when the package registry cannot be
reached: then it says so and skips), 1 when a base package has no aarch64 wheel.
Run: python .ci/check_aarch64.py [--extra NAME ...]   (from .ci/run; 10-60 s with a warm pip cache)
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Raspberry Pi OS bookworm (glibc 2.36): pip expands manylinux_2_28 to every older manylinux_2_x tag;
# manylinux2014 is the legacy name some wheels still carry alone.
PLATFORMS = ("manylinux_2_28_aarch64", "manylinux2014_aarch64")
PYTHON = "3.11"
NO_WHEEL = re.compile(r"(No matching distribution found for|Could not find a version that satisfies the "
                      r"requirement) (\S+)")


def requirements(extras: list[str]) -> list[str]:
    """The base set, plus the named extras' own requirements (`--extra sim` shows what a Pi cannot install)."""
    with open(ROOT / "pyproject.toml", "rb") as f:
        project = tomllib.load(f)["project"]
    reqs = list(project["dependencies"])
    for e in extras:
        reqs += [r for r in project["optional-dependencies"][e] if not r.startswith("spoc-fleet")]
    return reqs


def pip(*args: str, timeout_s: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
                          capture_output=True, text=True, timeout=timeout_s)


def registry_reachable(tmp: Path) -> bool:
    """One small pure-Python base package for this machine: if even that fails, the registry is not there."""
    probe = pip("download", "--no-deps", "-q", "-d", str(tmp / "probe"), "tomli-w", timeout_s=120)
    return probe.returncode == 0


def resolve_aarch64(reqs: list[str], dest: Path) -> subprocess.CompletedProcess:
    plat = [a for p in PLATFORMS for a in ("--platform", p)]
    return pip("download", "--only-binary=:all:", *plat, "--python-version", PYTHON, "--implementation", "cp",
               "-d", str(dest), *reqs)


def build_project_wheel(dest: Path) -> Path:
    """The project's wheel, built from a copy of the source tree (so no build/ or egg-info lands in it)."""
    src = dest / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "runs", "build", "dist", "*.egg-info",
                                                             "__pycache__", ".pytest_cache", ".hypothesis"))
    out = pip("wheel", "--no-deps", "-q", "-w", str(dest / "wheel"), str(src), timeout_s=300)
    if out.returncode != 0:
        raise SystemExit(f"building the project's wheel failed:\n{out.stderr[-3000:]}")
    return next((dest / "wheel").glob("spoc_fleet-*.whl"))


def main(argv: list[str]) -> int:
    t0 = time.monotonic()
    extras = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--extra"]
    reqs = requirements(extras)
    with tempfile.TemporaryDirectory(prefix="spoc-aarch64-") as td:
        tmp = Path(td)
        if not registry_reachable(tmp):
            print("check_aarch64: SKIPPED - the package registry cannot be reached from here "
                  "(pip download of tomli-w failed); aarch64 wheels not checked")
            return 0
        res = resolve_aarch64(reqs, tmp / "aarch64")
        if res.returncode != 0:
            missing = sorted({m.group(2) for m in NO_WHEEL.finditer(res.stderr)})
            print(f"check_aarch64: FAILED - no binary wheel for {', '.join(missing) or '?'} on "
                  f"{PLATFORMS[0]}, CPython {PYTHON}: a Raspberry Pi would build it from source", file=sys.stderr)
            detail = [ln for ln in res.stderr.splitlines() if not ln.startswith("WARNING: Location")]
            print("\n".join(detail[-20:]), file=sys.stderr)
            return 1
        wheels = sorted((tmp / "aarch64").glob("*.whl"))
        sdists = [p for p in (tmp / "aarch64").iterdir() if not p.name.endswith(".whl")]
        if sdists:  # --only-binary should make this impossible; keep the promise explicit
            print(f"check_aarch64: FAILED - source distributions: {[p.name for p in sdists]}", file=sys.stderr)
            return 1
        native = [w.name for w in wheels if "aarch64" in w.name]
        size_mb = sum(w.stat().st_size for w in wheels) / 1e6
        print(f"base_aarch64_wheels={len(wheels)} files ({len(native)} native aarch64, the rest pure Python), "
              f"{size_mb:.1f} MB to download; platform {PLATFORMS[0]}, CPython {PYTHON}, binary only")
        for name in native:
            print(f"  {name}")
        whl = build_project_wheel(tmp)
        print(f"project_wheel_kb={whl.stat().st_size / 1e3:.0f} kB ({whl.name}, pure Python)")
    print(f"check_aarch64_wall_s={time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
