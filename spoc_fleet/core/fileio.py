"""File I/O at the edges: TOML input with the CLI's error for a missing or broken file; atomic output (a file
either appears whole or not at all)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Iterator

from .errors import SpocInputError


def read_toml(path: str | Path, what: str) -> dict:
    """A TOML file as a dict; a missing, binary or malformed file is one SpocInputError naming it.

    `what` names the file's role ("mission", "fleet", ...) in the missing-file message."""
    p = Path(path)
    if not p.exists():
        raise SpocInputError(what, f"file {p} does not exist")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, IsADirectoryError):
        raise SpocInputError("(file)", f"not a text file (a {what} file is TOML)", str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SpocInputError("(file)", f"not valid TOML: {exc}", str(p)) from None


def dumps_toml(data: dict) -> str:
    """TOML text through tomli-w: every string round-trips (newlines, tabs, quotes), None fields are dropped."""
    import tomli_w

    return tomli_w.dumps(_drop_none(data))


def _drop_none(v):
    if isinstance(v, dict):
        return {k: _drop_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_drop_none(x) for x in v]
    return v


def check_empty_folder(out_dir: str | Path, field: str = "--output") -> Path:
    """An output folder that may be created: absent or empty, in a writable parent (checked before any work)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise SpocInputError(field, f"{out_dir} exists and is not an empty folder; remove it or choose another")
    _check_parent(out_dir, field)
    return out_dir


def check_writable(path: Path, field: str = "output") -> Path:
    """Fail early, before any work, if `path` cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise SpocInputError(field, f"{path} is a directory; give a file name")
    _check_parent(path, field)
    return path


def _check_parent(path: Path, field: str) -> None:
    """The folder `path` goes into exists and may be written."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SpocInputError(field, f"folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise SpocInputError(field, f"folder {parent} is not writable")


@contextlib.contextmanager
def atomic_path(path: Path, field: str = "output") -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it over `path` only if the block succeeds."""
    path = check_writable(Path(path), field)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent or ".")
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; a finished file gets the usual permissions
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text_atomic(path: Path, text: str, field: str = "output") -> None:
    with atomic_path(path, field) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: Path, obj, field: str = "output") -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=False) + "\n", field)
