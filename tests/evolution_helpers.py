"""Shared by the evolution tests: small campaign files on a short mission."""

from pathlib import Path


def campaign_file(folder: Path, mission, evolution: str, grid: str, name: str = "tiny") -> Path:
    """Write the mission and a spoc.campaign/1 file using it; `evolution`/`grid` are TOML table bodies."""
    mfile = folder / f"{name}-mission.toml"
    mfile.write_text(mission.to_toml())
    camp = folder / f"{name}.toml"
    camp.write_text(f'schema = "spoc.campaign/1"\nname = "{name}"\nmission = "{mfile}"\n'
                    f"[evolution]\n{evolution}\n[grid]\n{grid}\n")
    return camp
