"""A firmware's own parameter metadata, `apm.pdef.xml[.gz]`: which names it has, their units, Range, Values,
Bitmask and whether a change needs a reboot.

ArduPilot writes the file with `Tools/autotest/param_metadata/param_parse.py --format xml` from the @Param
comments of the very source a binary is built from; `<paramfile><vehicles><parameters name="ArduCopter">`
holds the vehicle's own parameters as `ArduCopter:NAME`, `<libraries><parameters name="PREFIX">` the
libraries' (full names), each `<param name=...>` with `<field name="Units|Range|Increment|Bitmask|
RebootRequired|ReadOnly">` and `<values><value code=...>`. One reader for everyone: the export's `--pdef`,
the facts generator (`genome_export.firmware.make_facts`), the parameter loader's reboot check, preflight's
rename hints.
"""

from __future__ import annotations

import gzip
import hashlib
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SpocInputError


@dataclass(frozen=True)
class PdefParam:
    """One parameter's metadata as the firmware declares it."""

    name: str
    units: str | None = None
    range: tuple[float, float] | None = None
    values: dict[str, str] | None = None  # code -> meaning
    bitmask: dict[str, str] | None = None  # bit -> meaning
    increment: float | None = None
    reboot_required: bool = False
    read_only: bool = False
    human_name: str = ""

    def fact(self) -> dict:
        """The `spoc.firmware-facts/1` entry fields this metadata gives (no type, no default: not in a pdef)."""
        return {"units": self.units, "range": list(self.range) if self.range else None,
                "values": dict(self.values) if self.values else None,
                "bitmask": dict(self.bitmask) if self.bitmask else None, "increment": self.increment}


@dataclass(frozen=True)
class Pdef:
    """A whole metadata file: its vehicle, the version it names (when it does), its parameters."""

    path: str
    vehicle: str
    generated: str  # the file's own generator comment ("Generated from git tag Copter-4.5.3 ..." or param_parse.py's)
    sha256: str
    params: dict[str, PdefParam] = field(repr=False)

    @property
    def version_tag(self) -> str | None:
        """The git tag the file says it was generated from, when it says so (release metadata does, a local build's
        param_parse.py run does not)."""
        m = re.search(r"git tag (\S+)", self.generated)
        return m.group(1) if m else None

    def describe(self) -> str:
        """One line naming exactly this firmware's metadata, for a file header."""
        tag = self.version_tag
        what = f"git tag {tag}" if tag else f"no version tag in the file, only its generator line: {self.generated!r}"
        return (f"{self.vehicle} parameter metadata {Path(self.path).name} (sha256 {self.sha256[:16]}, "
                f"{len(self.params)} parameters; {what})")

    def reboot_required(self) -> frozenset[str]:
        return frozenset(n for n, p in self.params.items() if p.reboot_required)

    def __contains__(self, name: str) -> bool:
        return name in self.params


def _number(text: str) -> float:
    return float(text.strip().rstrip("fF"))


def parse_pdef_text(text: str, path: str = "apm.pdef.xml", vehicle: str | None = "ArduCopter",
                    option: str = "--pdef") -> Pdef:
    """Parse pdef XML text. `vehicle`: the vehicle it must describe (None: any); a foreign file is a SpocInputError."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise SpocInputError(option, f"{path} is not XML ({e}); give the firmware's apm.pdef.xml[.gz]") from None
    vehicles = root.find("vehicles")
    if root.tag != "paramfile" or vehicles is None:
        raise SpocInputError(option, f"{path} is not ArduPilot parameter metadata (no <paramfile><vehicles>; "
                                     "it is written by param_parse.py --format xml)")
    names = [p.get("name", "") for p in vehicles.findall("parameters")]
    if vehicle is not None and vehicle not in names:
        raise SpocInputError(option, f"{path} is metadata for {', '.join(names) or 'no vehicle'}, not {vehicle}")
    m = re.search(r"<!--\s*(.*?)\s*-->", text[:2000], re.S)
    generated = m.group(1) if m else "(no generator line)"
    params: dict[str, PdefParam] = {}
    for p in root.iter("param"):
        name = p.get("name", "").split(":")[-1]
        if not name or name in params:  # per-vehicle duplicates of a library group: the first is the same group
            continue
        fields = {f.get("name"): (f.text or "").strip() for f in p.findall("field")}
        rng = None
        if fields.get("Range"):
            try:
                lo, hi = fields["Range"].split()[:2]
                rng = (_number(lo), _number(hi))
            except ValueError:
                rng = None
        vals = {}
        for v in p.iter("value"):
            code = v.get("code", "")
            try:
                k = str(int(float(code))) if float(code) == int(float(code)) else code
            except ValueError:
                k = code
            vals[k] = (v.text or "").strip()
        bitmask = None
        if fields.get("Bitmask"):
            bitmask = {k.strip(): v.strip() for k, v in (b.split(":", 1) for b in fields["Bitmask"].split(",")
                                                          if ":" in b)}
        inc = None
        if fields.get("Increment"):
            try:
                inc = _number(fields["Increment"])
            except ValueError:
                inc = None
        params[name] = PdefParam(name, fields.get("Units") or None, rng, vals or None, bitmask, inc,
                                 fields.get("RebootRequired", "").lower() == "true",
                                 fields.get("ReadOnly", "").lower() == "true", p.get("humanName", ""))
    return Pdef(path, vehicle or (names[0] if names else ""), generated,
                hashlib.sha256(text.encode("utf-8")).hexdigest(), params)


def load_pdef(path: str | Path, vehicle: str | None = "ArduCopter", option: str = "--pdef") -> Pdef:
    """Read `apm.pdef.xml` or `apm.pdef.xml.gz`: unreadable, not XML, not a pdef or another vehicle's is a
    SpocInputError naming the file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise SpocInputError(option, f"cannot read {p}: {e.strerror or e}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as e:
            raise SpocInputError(option, f"{p} is a broken gzip file ({e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SpocInputError(option, f"{p} is not text (nor gzip); give the firmware's apm.pdef.xml[.gz]") from None
    return parse_pdef_text(text, str(p), vehicle, option)


__all__ = ["Pdef", "PdefParam", "load_pdef", "parse_pdef_text"]
