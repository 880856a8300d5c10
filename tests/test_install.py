"""The distribution's dependency sets: extras named in one table, the README's commands, aarch64 wheels."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from spoc_fleet.core.extras import EXTRAS, extra_for, missing_extra_message

ROOT = Path(__file__).resolve().parent.parent


def _project() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]


def _dist(req: str) -> str:
    return re.split(r"[<>=!~ ;]", req, maxsplit=1)[0]


def test_extras_table_is_pyproject_optional_dependencies():
    opt = _project()["optional-dependencies"]
    for extra, dists in EXTRAS.items():
        assert sorted(_dist(r) for r in opt[extra]) == sorted(dists), extra
    assert opt["all"] == [f"spoc-fleet[{','.join(EXTRAS)}]"]
    base = {_dist(r) for r in _project()["dependencies"]}
    heavy = {d for dists in EXTRAS.values() for d in dists}
    assert not base & heavy


def test_missing_module_names_its_extra_and_nothing_else():
    assert extra_for(ModuleNotFoundError("No module named 'jsbsim'", name="jsbsim")) == "sim"
    assert extra_for(ModuleNotFoundError("x", name="distributed.client")) == "evolve"
    msg = missing_extra_message(ModuleNotFoundError("x", name="matplotlib.pyplot"))
    assert "[viz]" in msg and "pip install 'spoc-fleet[viz]'" in msg and "matplotlib" in msg
    assert missing_extra_message(ModuleNotFoundError("x", name="spoc_fleet.nonexistent")) is None
    assert missing_extra_message(ImportError("cannot import name 'x'")) is None


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    cmds = re.findall(r"```bash\n(python3\.11 -m venv .*?)\n```", readme)
    assert len(cmds) == 2, cmds
    test_cmd = next(c for c in cmds if c.endswith("pytest"))
    ci = (ROOT / ".ci" / "run").read_text().replace('"$PY"', "python3.11")
    assert test_cmd in ci
    assert all("[all" in c for c in cmds)  # the two commands install every extra


@pytest.mark.slow
def test_base_set_resolves_to_aarch64_wheels_and_jsbsim_would_not():
    ok = subprocess.run([sys.executable, ".ci/check_aarch64.py"], cwd=ROOT, capture_output=True, text=True,
                        timeout=600)
    if "SKIPPED" in ok.stdout:
        pytest.skip(ok.stdout.strip())
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert re.search(r"base_aarch64_wheels=\d+ files", ok.stdout)
    assert re.search(r"project_wheel_kb=\d+ kB", ok.stdout)
    bad = subprocess.run([sys.executable, ".ci/check_aarch64.py", "--extra", "sim"], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode == 1 and "jsbsim" in bad.stderr.splitlines()[0], bad.stdout + bad.stderr
