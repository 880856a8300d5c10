"""Which optional extra of the distribution installs which module: the one table every command line uses.

The base install is what a companion computer needs (agent, bus, control law, files, parameter files,
bundle verification). A command that reaches a module of a missing extra gets one line naming the
extra and the pip command, exit status 2, never an ImportError traceback (`spoc_fleet.core.cli`).
A test keeps this table equal to pyproject.toml's `[project.optional-dependencies]`.
"""

from __future__ import annotations

# extra -> {distribution as pyproject names it: top-level modules it provides}
EXTRAS: dict[str, dict[str, tuple[str, ...]]] = {
    "sim": {"jsbsim": ("jsbsim",), "numba": ("numba", "llvmlite")},
    "evolve": {"deap": ("deap",), "dask[distributed]": ("dask", "distributed"), "scipy": ("scipy",)},
    "viz": {"matplotlib": ("matplotlib",), "rerun-sdk": ("rerun",)},
}
MODULE_EXTRA: dict[str, str] = {mod: extra for extra, dists in EXTRAS.items()
                                for mods in dists.values() for mod in mods}


def extra_for(exc: ImportError) -> str | None:
    """The extra that would install the module `exc` says is missing, or None (then it is a real bug)."""
    name = getattr(exc, "name", None) or ""
    return MODULE_EXTRA.get(name.split(".")[0])


def missing_extra_message(exc: ImportError) -> str | None:
    """One line for a missing extra's module, or None when `exc` is not about an extra."""
    extra = extra_for(exc)
    if extra is None:
        return None
    module = exc.name.split(".")[0]
    return (f"this command needs the [{extra}] extra ({module} is not installed): "
            f"pip install 'spoc-fleet[{extra}]' (from a checkout: pip install -e '.[{extra}]'; "
            f"[all] installs every extra)")


def require(*modules: str) -> None:
    """Fail up front, before a command starts anything, when a module of an extra it needs is missing
    (raises the ModuleNotFoundError the command lines turn into the one-line message, exit 2)."""
    from importlib.util import find_spec

    for mod in modules:
        if find_spec(mod) is None:
            raise ModuleNotFoundError(f"No module named {mod!r}", name=mod)
