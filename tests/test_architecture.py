"""The import layers of docs/architecture.md hold: import-linter's contracts pass, and they name every module."""

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _contracts():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def test_import_contracts_are_kept():
    lint = Path(sys.executable).parent / "lint-imports"
    r = subprocess.run([str(lint), "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "BROKEN" not in r.stdout


def test_contracts_list_every_application_module():
    """A module added to spoc_fleet outside core must be named in the contracts, or the core could import it."""
    apps = {f"spoc_fleet.{p.stem}" for p in (ROOT / "spoc_fleet").iterdir()
            if p.name not in ("__init__.py", "core", "__pycache__") and (p.suffix == ".py" or p.is_dir())}
    core_rule, lower_rule = _contracts()[0], _contracts()[1]
    assert apps <= set(core_rule["forbidden_modules"]), apps - set(core_rule["forbidden_modules"])
    assert apps <= set(lower_rule["forbidden_modules"]), apps - set(lower_rule["forbidden_modules"])


def test_core_imports_only_itself(tmp_path):
    """Importing the whole core loads no module of sim_bridge, genome_export or the applications."""
    code = ("import sys, pkgutil, importlib, spoc_fleet.core as c\n"
            "for m in pkgutil.iter_modules(c.__path__): importlib.import_module('spoc_fleet.core.' + m.name)\n"
            "bad = [m for m in sys.modules if m.startswith(('sim_bridge', 'genome_export')) or "
            "(m.startswith('spoc_fleet.') and not m.startswith('spoc_fleet.core'))]\n"
            "print(bad); assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
