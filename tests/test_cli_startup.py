"""The command lines import only what the command uses (`python -X importtime`), and a missing extra is one line.

Speed itself is measured by bench/cli_startup.py and bench/agent_footprint.py, not asserted here.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from spoc_fleet.cli import COMMANDS, load_command

ROOT = Path(__file__).resolve().parent.parent
# what a companion never needs: the simulators, evolution, statistics, plots, recordings
HEAVY = {"numba", "llvmlite", "scipy", "matplotlib", "jsbsim", "rerun", "dask", "distributed", "deap"}


def imported(argv: list[str], tmp_path: Path, ok=(0,)) -> set[str]:
    """Top-level and project modules a fresh `python -X importtime ARGV` imports."""
    r = subprocess.run([sys.executable, "-X", "importtime", *argv], capture_output=True, text=True, cwd=tmp_path,
                       timeout=120)
    assert r.returncode in ok, r.stdout + r.stderr[-3000:]
    names = re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", r.stderr, re.M)
    assert names, r.stderr[-2000:]
    return {n.split(".")[0] for n in names} | {n for n in names if n.startswith(("spoc_fleet", "sim_bridge"))}


def test_help_imports_typer_and_nothing_of_the_domain(tmp_path):
    mods = imported(["-m", "spoc_fleet", "--help"], tmp_path)
    assert "typer" in mods
    assert not mods & (HEAVY | {"numpy", "pydantic", "rich", "zenoh", "mavsdk", "pymavlink", "sim_bridge"})


@pytest.mark.parametrize("argv,also_absent", [
    (["-m", "spoc_fleet", "genome", "new", "--reference", "-o", "g.json"], {"zenoh", "mavsdk", "sim_bridge"}),
    (["-m", "spoc_fleet", "genome", "--help"], {"zenoh", "mavsdk", "sim_bridge"}),
    (["-m", "spoc_fleet", "fleet", "check", str(ROOT / "missions/fleets/finken.toml")], {"mavsdk", "sim_bridge"}),
    (["-m", "spoc_fleet", "agent", "--help"], {"zenoh", "mavsdk", "sim_bridge", "numpy", "typer", "click", "rich"}),
    (["-c", "from genome_export.cli import main; main(['params', '--help'])"], {"zenoh", "mavsdk", "sim_bridge"}),
])
def test_commands_import_only_what_they_use(tmp_path, argv, also_absent):
    mods = imported(argv, tmp_path)
    assert not mods & (HEAVY | also_absent), sorted(mods & (HEAVY | also_absent))


# what the agent's process must not hold either, though the base install has it: numpy (~13 MB of a companion's
# memory; the agent's control law is plain Python on behaviour's scalar kernels, spoc_fleet.core.control), and
# typer/click (~3 MB; `agent` is an argparse command, spoc_fleet.cli.agent_cmd); rich only to print an error
AGENT_ABSENT = HEAVY | {"numpy", "typer", "click"}


def test_agent_start_up_imports_only_the_base_set(tmp_path):
    """The agent as it starts (imports, genome, mission, then its Zenoh session, which here has no router to reach,
    so it stops with exit 2 there): nothing of the simulators, evolution or plots, and no numpy."""
    g = tmp_path / "g.json"
    subprocess.run([sys.executable, "-m", "spoc_fleet", "genome", "new", "--reference", "-o", str(g)], check=True,
                   capture_output=True)
    mods = imported(["-m", "spoc_fleet", "agent", "--connection", "udpin://127.0.0.1:45991", "--copter-id", "0",
                     "--genome", str(g), "--zenoh-connect", "tcp/127.0.0.1:1"], tmp_path, ok=(2,))
    assert {"spoc_fleet.fly.agent", "spoc_fleet.core.control", "mavsdk", "zenoh", "pydantic"} <= mods
    assert not mods & AGENT_ABSENT, sorted(mods & AGENT_ABSENT)


def test_the_table_names_every_command_each_module_registers():
    import importlib

    import typer

    for module in {m for m, how, _ in COMMANDS.values() if how == "register"}:
        holder = typer.Typer()
        importlib.import_module(f"spoc_fleet.cli.{module}").register(holder)
        group = typer.main.get_command(holder)
        registered = set(group.commands) if hasattr(group, "commands") else {group.name}
        assert registered == {n for n, (m, how, _) in COMMANDS.items() if m == module and how == "register"}, module


def test_top_level_help_lines_are_the_commands_own():
    for name, (_, _, text) in COMMANDS.items():
        cmd = load_command(name)
        own = " ".join((cmd.help or "").split("\n\n")[0].split())
        assert own == text, f"spoc_fleet/cli/__init__.py COMMANDS[{name!r}] must say the command's own help: {own!r}"


BLOCK = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == {mod!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Block())
from {entry} import main
main({argv!r})
"""


@pytest.mark.parametrize("mod,extra,entry,argv", [
    ("deap", "evolve", "spoc_fleet.cli", ["evolve", "--ar", "II", "--out", "run"]),
    ("numba", "sim", "spoc_fleet.cli", ["evaluate", str(ROOT / "missions/genomes/reference-ARIII.json"), "-n", "1"]),
    ("matplotlib", "viz", "genome_export.cli", ["sheet", str(ROOT / "missions/genomes/reference-ARIII.json"),
                                                "-o", "s.pdf"]),
])
def test_missing_extra_is_one_line_and_exit_2(tmp_path, mod, extra, entry, argv):
    r = subprocess.run([sys.executable, "-c", BLOCK.format(mod=mod, entry=entry, argv=argv)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert f"[{extra}] extra ({mod} is not installed)" in r.stderr and f"spoc-fleet[{extra}]" in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_agent_help_and_usage_errors_without_typer(tmp_path):
    """`spoc-fleet agent` runs on argparse: --help lists every option and the exit codes; a bad option or value is
    exit 2 naming it, as everywhere in the CLI; the console entry point and `python -m spoc_fleet` both get it."""
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "agent", "--help"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    for opt in ("--config", "--connection", "--copter-id", "--sysid", "--genome", "--mission", "--fleet",
                "--zenoh-connect", "--zenoh-listen", "--ranges", "--speed", "--publish-pose", "--firmware", "--watchdog",
                "--lockstep", "--verbose", "--insecure", "copter-4.7", "Exit status: 0 done", "130 interrupted"):
        assert opt in " ".join(r.stdout.split()), opt
    assert "--test-faults" not in r.stdout  # the simulation's hidden hook
    for argv, says in ((["--firmware", "copter-9"], "argument --firmware: invalid choice"),
                       (["--copter-id", "x"], "argument --copter-id: invalid int value"),
                       (["--bogus"], "unrecognized arguments: --bogus"),
                       (["--watchdog", "100"], "--watchdog: must lie in [0.1, 60] s"),
                       ([], "--connection/--copter-id/--genome: give all three (or --config)")):
        r = subprocess.run([sys.executable, "-c", "from spoc_fleet.cli import main; main()", "agent", *argv],
                           capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, (argv, r.stderr)
