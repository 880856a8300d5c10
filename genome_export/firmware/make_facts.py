"""Generate a firmware facts file (`spoc.firmware-facts/1`) from ArduPilot's own metadata and source.

Only the parameters the project writes or serves (`spoc_fleet.core.fc_params.all_parameter_names`) go in.
Each firmware's metadata is ArduPilot's `apm.pdef.xml` (written by its Tools/autotest/param_metadata/
param_parse.py) from a release tag of that firmware:

    # Copter 4.5: git tag Copter-4.5.3, as shipped in the ardupilot-methodic-configurator 5.0.1 wheel
    # (`pip download --no-deps ardupilot-methodic-configurator==5.0.1`), defaults from the 00_default.param beside it
    python -m genome_export.firmware.make_facts --firmware copter-4.5 --pdef amc-5.0.1.whl \
        --defaults-from ARDUPILOT_SRC --define ROTATION_PITCH_270=25 -o copter-4.5.json
    # Copter 4.6 / 4.7: ArduPilot/ParameterRepository (param_parse.py run at each release line's tag by its
    # scripts/run_parsers.py) at a named commit; defaults from parameter files that boards running that release
    # reported (the wheel's templates, WHEEL.whl:MEMBER)
    python -m genome_export.firmware.make_facts --firmware copter-4.6 --pdef Copter-4.6.apm.pdef.xml \
        --pdef-ref "ArduPilot/ParameterRepository@SHA:Copter-4.6/apm.pdef.xml ..." \
        --defaults amc-5.0.1.whl:.../empty_4.6.x/00_default.param --defaults ... -o copter-4.6.json

(docs/export.md, "Firmware facts", gives the exact commands and commits.)
Defaults: `apm.pdef.xml` carries none. They come from `--defaults` files (or the `00_default.param` beside the
pdef in the wheel), a rangefinder instance's from RNGFND1's (one AP_RangeFinder_Params group declares every
instance), then from the AP_GROUPINFO / GSCALAR defaults of source files, or CM_DEFAULTS below; each
parameter records where its default came from.
Storage types (MAV_PARAM_TYPE) are not in the metadata either: TYPES below gives the AP_Param class of
each variable as declared in ArduPilot's headers (AP_Int8 -> INT8, AP_Int16 -> INT16, AP_Int32 -> INT32,
AP_Float -> REAL32).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import zipfile
from pathlib import Path

from spoc_fleet.core.fc_params import FIRMWARES, all_parameter_names
from spoc_fleet.core.pdef import parse_pdef_text

SCHEMA = "spoc.firmware-facts/1"
PDEF_GLOB = "vehicle_templates/ArduCopter/"

# AP_Param class of each variable (the header declarations), by name pattern; first match wins.
TYPES = [
    (r"^RNGFND[1-9A]_(MIN|MAX|SCALING)$", "REAL32"),  # AP_Float min_distance/max_distance (4.7), scaling
    (r"^RNGFND[1-9A]_(MIN_CM|MAX_CM)$", "INT16"),  # AP_Int16 min_distance_cm/max_distance_cm (<= 4.6)
    (r"^RNGFND[1-9A]_(TYPE|PIN|ADDR|ORIENT)$", "INT8"),  # AP_Int8 type, pin, address; AP_Enum<Rotation>
    (r"^PRX1_TYPE$", "INT8"),
    (r"^SERIAL\d_PROTOCOL$", "INT8"),
    (r"^SERIAL\d_BAUD$", "INT32"),
    (r"^(SR\d|MAV\d+)_[A-Z0-9_]+$", "INT16"),  # AP_Int16 streamRates[]
    (r"^(SYSID_THISMAV|SYSID_MYGCS|MAV_SYSID|MAV_GCS_SYSID)$", "INT16"),
    (r"^ANGLE_MAX$", "INT16"),  # aparm.angle_max AP_Int16 (cdeg)
    (r"^ATC_ANGLE_MAX$", "REAL32"),  # _angle_max_deg AP_Float
    (r"^(GUID_TIMEOUT|FENCE_RADIUS|FENCE_ALT_MAX|PILOT_TKOFF_ALT|PILOT_TKO_ALT_M)$", "REAL32"),
    (r"^(FS_GCS_ENABLE|WP_YAW_BEHAVIOR|FENCE_ENABLE|FENCE_TYPE|FENCE_ACTION|FRAME_CLASS|FRAME_TYPE)$", "INT8"),
]
# RNGFNDn_MIN_CM / _MAX_CM defaults: 20 / 700 cm. The 4.7 source converts MIN_CM -> MIN and MAX_CM -> MAX by a
# factor 0.01 (AP_RangeFinder_Params::convert_min_max_params) with metre defaults 0.20 / 7.00.
CM_DEFAULTS = {"MIN_CM": 20.0, "MAX_CM": 700.0}
# Which source file declares which group, and the prefixes its @Param names get.
INSTANCES = [str(i) for i in range(1, 10)] + ["A"]
SOURCE_GROUPS = {
    "libraries/AP_RangeFinder/AP_RangeFinder_Params.cpp": [f"RNGFND{s}_" for s in INSTANCES],
    "libraries/GCS_MAVLink/GCS.cpp": ["MAV"],
    "libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp": [f"MAV{i}" for i in range(1, 9)],
    "libraries/AC_AttitudeControl/AC_AttitudeControl.cpp": ["ATC_"],
    "ArduCopter/Parameters.cpp": [""],
}


def param_type(name: str) -> str:
    for pattern, t in TYPES:
        if re.match(pattern, name):
            return t
    raise SystemExit(f"make_facts: no storage type known for {name}; add it to TYPES")


def _number(text: str) -> float:
    return float(text.strip().rstrip("fF"))


def _values(text: str) -> dict[str, str]:
    out = {}
    for item in re.split(r",\s*(?=-?\d+(?:\.\d+)?\s*:)", text.strip()):
        if ":" in item:
            k, v = item.split(":", 1)
            out[str(int(float(k))) if float(k) == int(float(k)) else k.strip()] = v.strip()
    return out


# ---- apm.pdef.xml ------------------------------------------------------------------------------
def _open_spec(spec: str | Path) -> tuple[str, str, dict[str, str]]:
    """A file named as FILE, WHEEL.whl (its first ArduCopter template's apm.pdef.xml) or WHEEL.whl:MEMBER:
    (text, source name, neighbours: 00_default.param / vehicle_components.json beside it, as text)."""
    spec, wheel, member = str(spec), "", ""
    if ".whl:" in spec:
        wheel, member = spec.split(".whl:", 1)
        wheel += ".whl"
    elif spec.endswith(".whl"):
        wheel = spec
    if not wheel:
        path = Path(spec)
        near = {n: (path.parent / n).read_text(encoding="utf-8") for n in ("00_default.param", "vehicle_components.json")
                if (path.parent / n).exists()}
        return path.read_text(encoding="utf-8"), path.name, near
    whl = Path(wheel)
    with zipfile.ZipFile(whl) as z:
        names = z.namelist()
        if not member:
            pdefs = sorted(n for n in names if PDEF_GLOB in n and n.endswith("/apm.pdef.xml"))
            if not pdefs:
                raise SystemExit(f"make_facts: {whl} holds no {PDEF_GLOB}*/apm.pdef.xml")
            member = pdefs[0]
        if member not in names:
            raise SystemExit(f"make_facts: {whl} holds no {member}")
        folder = member.rsplit("/", 1)[0]
        near = {n: z.read(f"{folder}/{n}").decode("utf-8") for n in ("00_default.param", "vehicle_components.json")
                if f"{folder}/{n}" in names}
        return z.read(member).decode("utf-8"), f"{whl.name}:{member}", near


def reported_firmware(components_json: str | None) -> str:
    """The firmware a template's board ran (vehicle_components.json: Flight Controller / Firmware)."""
    if not components_json:
        return ""
    fw = json.loads(components_json).get("Components", {}).get("Flight Controller", {}).get("Firmware", {})
    return f"{fw.get('Type', '')} {fw.get('Version', '')}".strip()


def read_defaults(spec: str) -> tuple[dict[str, float], str]:
    """A parameter file a board reported (00_default.param): its values, and its source with the firmware named."""
    text, source, near = _open_spec(spec)
    fw = reported_firmware(near.get("vehicle_components.json"))
    return _param_lines(text), source + (f" (board firmware {fw}, vehicle_components.json)" if fw else "")


def read_pdef(path: str | Path) -> tuple[str, str, dict[str, dict], dict[str, float], str]:
    """(xml text's generator line, source name, params, defaults from 00_default.param, default source)."""
    text, source, near = _open_spec(path)
    defaults: dict[str, float] = {}
    default_src = ""
    if "00_default.param" in near:
        defaults = _param_lines(near["00_default.param"])
        default_src = source.rsplit("/", 1)[0] + "/00_default.param"
    m = re.search(r"<!--\s*(Generated from git tag [^>]*?)\s*-->", text)
    generated = m.group(1) if m else "(no generator line)"
    # the one pdef reader (also the export's --pdef and the loader's RebootRequired)
    params = {name: p.fact() for name, p in parse_pdef_text(text, source, vehicle=None).params.items()}
    return generated, source, params, defaults, default_src


def _param_lines(text: str) -> dict[str, float]:
    out = {}
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if "," in line:
            k, v = line.split(",", 1)
            try:
                out[k.strip()] = float(v)
            except ValueError:
                pass
    return out


# ---- ArduPilot source (@Param doc blocks, as param_parse.py reads them) --------------------------
_BLOCK = re.compile(r"//[ \t]*@Param(?:\{[^}\n]*\})?:[ \t]*(\S+)[ \t]*\n((?:[ \t]*//[^\n]*\n)*)[ \t]*(\w+)[ \t]*\(([^\n]*)\)[ \t]*,?[ \t]*\n")
_FIELD = re.compile(r"//\s*@(\w+)(?:\{[^}]*\})?:\s*(.*)")
_DEFINE = re.compile(r"^\s*#\s*define\s+(\w+)\s+([^\s/]+)", re.M)


def read_source(root: Path, rel: str, defines: dict[str, str]) -> dict[str, dict]:
    """@Param blocks of one source file: short name -> fact (units, range, values, bitmask, default)."""
    text = (root / rel).read_text(encoding="utf-8")
    macros = dict(defines)
    for k, v in _DEFINE.findall(text):
        macros.setdefault(k, v)
    out = {}
    for name, comments, macro, args in _BLOCK.findall(text):
        fact: dict = {"units": None, "range": None, "values": None, "bitmask": None, "increment": None}
        values: dict[str, str] = {}
        for key, val in _FIELD.findall(comments):
            val = val.strip()
            if key == "Units":
                fact["units"] = val
            elif key == "Range":
                lo, hi = val.split()[:2]
                fact["range"] = [_number(lo), _number(hi)]
            elif key == "Increment":
                fact["increment"] = _number(val)
            elif key == "Values":
                values.update(_values(val))
            elif key == "Bitmask":
                fact["bitmask"] = {k.strip(): v.strip() for k, v in (b.split(":", 1) for b in val.split(","))}
        fact["values"] = values or None
        parts = [a.strip() for a in re.split(r",(?![^()]*\))", args)]
        raw = parts[2] if macro in ("GSCALAR", "ASCALAR", "GGLOBAL") else parts[4] if len(parts) > 4 else None
        fact["default"], fact["default_source"] = _resolve(raw, macros, rel)
        out[name] = fact
    return out


def _resolve(raw: str | None, macros: dict[str, str], rel: str):
    seen = 0
    while raw is not None and seen < 5:
        key = re.sub(r"\(.*\)$", "(*)", raw.strip())
        try:
            return _number(raw), f"{rel} default {raw.strip()}" if seen == 0 else f"{rel} (macro)"
        except ValueError:
            raw = macros.get(raw.strip(), macros.get(key))
            seen += 1
    return None, None


# ---- assembly ----------------------------------------------------------------------------------
def build(args) -> dict:
    generated, pdef_source, pdef, defaults, default_src = read_pdef(args.pdef)
    tables = [read_defaults(spec) for spec in args.defaults] if args.defaults else \
        ([(defaults, default_src)] if defaults else [])
    defines = dict(d.split("=", 1) for d in args.define)
    overlay = _source_facts(args.source_dir, defines) if args.source_dir else {}
    default_overlay = _source_facts(args.defaults_from, defines) if args.defaults_from else overlay
    origin = args.pdef_ref or generated
    names = all_parameter_names(args.firmware)
    params = {}
    for name in names:
        if name in overlay:
            fact, rel = overlay[name]
            fact = dict(fact)
            fact["source"] = f"{rel} (source_files)"
            if fact.get("default") is None:
                fact["default"], fact["default_source"] = _pdef_default(name, tables, default_overlay)
        elif name in pdef:
            fact = dict(pdef[name])
            fact["source"] = f"apm.pdef.xml ({origin})"
            fact["default"], fact["default_source"] = _pdef_default(name, tables, default_overlay)
        else:
            raise SystemExit(f"make_facts: {args.firmware} parameter {name} is in neither the pdef nor the sources")
        if fact["default"] is None:
            raise SystemExit(f"make_facts: no default for {args.firmware} parameter {name}; give --defaults or "
                             "--defaults-from")
        fact["type"] = param_type(name)
        params[name] = {k: fact.get(k) for k in ("type", "units", "range", "values", "bitmask", "increment",
                                                 "default", "default_source", "source")}
    return {
        "schema": SCHEMA,
        "firmware": args.firmware,
        "vehicle": "ArduCopter",
        "generated_by": "python -m genome_export.firmware.make_facts " + " ".join(sys.argv[1:]) if args.record_argv
        else "python -m genome_export.firmware.make_facts",
        "source": {"pdef": f"{pdef_source} ({origin})",
                   "defaults": "; ".join(src for _d, src in tables) or None,
                   "defaults_from_source": args.source_ref if args.defaults_from else None,
                   "source_files": args.source_ref if args.source_dir else None, "defines": args.define or None,
                   "evidence": args.evidence or None,
                   "board_coverage": [coverage(values, src, pdef) for values, src in tables] or None},
        "params": params,
    }


def coverage(values: dict[str, float], source: str, pdef: dict[str, dict]) -> dict:
    """How much of what a board running the firmware reported the metadata declares: evidence that the pdef is
    that release's (a master or other-release pdef misses the renamed and the new names)."""
    missing = sorted(set(values) - set(pdef))
    return {"defaults": source, "names": len(values), "in_pdef": len(values) - len(missing), "missing": missing}


def _source_facts(folder: str, defines: dict[str, str]) -> dict[str, tuple[dict, str]]:
    out: dict[str, tuple[dict, str]] = {}
    for rel, prefixes in SOURCE_GROUPS.items():
        if (Path(folder) / rel).exists():
            for short, fact in read_source(Path(folder), rel, defines).items():
                for pre in prefixes:
                    out[pre + short] = (fact, rel)
    return out


def _pdef_default(name, tables, overlay):
    """The first of: a reported parameter file's value (a rangefinder instance's: RNGFND1's, one group declares
    them all), CM_DEFAULTS, the source's declaration."""
    first = re.sub(r"^RNGFND[1-9A]_", "RNGFND1_", name)
    for key in dict.fromkeys((name, first)):
        for values, src in tables:
            if key in values:
                return values[key], src + ("" if key == name else f" ({key}: the same declaration)")
    m = re.match(r"^(RNGFND[1-9A]_)(MIN_CM|MAX_CM)$", name)
    if m:
        return CM_DEFAULTS[m.group(2)], "AP_RangeFinder_Params.cpp (20 cm / 700 cm; 0.20 m / 7.00 m after 4.7's conversion)"
    if first in overlay and overlay[first][0].get("default") is not None:
        return overlay[first][0]["default"], overlay[first][0]["default_source"] + " (same declaration)"
    return None, None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--firmware", required=True, choices=FIRMWARES)
    ap.add_argument("--pdef", required=True, help="apm.pdef.xml, the wheel that ships one, or WHEEL.whl:MEMBER")
    ap.add_argument("--pdef-ref", default="", help="where the pdef comes from: repository, commit, path, tag (recorded)")
    ap.add_argument("--defaults", action="append", default=[], help="a parameter file a board running this firmware "
                    "reported (FILE or WHEEL.whl:MEMBER); repeatable, the first holding a name wins")
    ap.add_argument("--source-dir", help="folder laid out like the ArduPilot repository (files of SOURCE_GROUPS)")
    ap.add_argument("--source-ref", default="", help="which commits the source files are (recorded in the file)")
    ap.add_argument("--defaults-from", help="source folder read only for defaults the pdef and 00_default.param lack")
    ap.add_argument("--define", action="append", default=[], help="MACRO=VALUE for defaults defined in headers")
    ap.add_argument("--evidence", default="", help="why these facts hold for this firmware (recorded)")
    ap.add_argument("--record-argv", action="store_true", help="record the full command line")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    facts = build(args)
    Path(args.output).write_text(json.dumps(facts, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    print(f"wrote {args.output}: {len(facts['params'])} parameters of {args.firmware}")


if __name__ == "__main__":
    main()
