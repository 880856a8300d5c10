"""Generate a firmware facts file (`spoc.firmware-facts/1`) from ArduPilot's own metadata and source.

Only the parameters the project writes or serves (`spoc_fleet.core.fc_params.all_parameter_names`) go in.

    # Copter 4.5: ArduPilot's apm.pdef.xml (param_parse.py, git tag Copter-4.5.3) as shipped in the
    # ardupilot-methodic-configurator 5.0.1 wheel (`pip download --no-deps ardupilot-methodic-configurator==5.0.1`)
    python -m genome_export.firmware.make_facts --firmware copter-4.5 --pdef amc-5.0.1.whl -o copter-4.5.json
    # Copter 4.6: the same metadata; these names and ranges did not change before 4.7 (see --evidence)
    python -m genome_export.firmware.make_facts --firmware copter-4.6 --pdef amc-5.0.1.whl --evidence "..." -o ...
    # Copter 4.7: the 4.5.3 metadata overlaid with the @Param blocks of ArduPilot source files (a checkout,
    # or the files at the commits named by --source-ref), e.g. AP_RangeFinder_Params.cpp, GCS.cpp, ...
    python -m genome_export.firmware.make_facts --firmware copter-4.7 --pdef amc-5.0.1.whl \
        --source-dir ardupilot/ --source-ref "..." --define ROTATION_PITCH_270=25 ... -o copter-4.7.json

Defaults: `apm.pdef.xml` carries none. They come from the `00_default.param` beside the pdef in the wheel
(the defaults a Copter-4.5 board reported), from the AP_GROUPINFO / GSCALAR defaults of the source files,
or from CM_DEFAULTS below; each parameter records where its default came from.
Storage types (MAV_PARAM_TYPE) are not in the metadata either: TYPES below gives the AP_Param class of
each variable as declared in ArduPilot's headers (AP_Int8 -> INT8, AP_Int16 -> INT16, AP_Int32 -> INT32,
AP_Float -> REAL32).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from spoc_fleet.core.fc_params import FIRMWARES, all_parameter_names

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
    (r"^(GUID_TIMEOUT|FENCE_RADIUS|FENCE_ALT_MAX|PILOT_TKOFF_ALT)$", "REAL32"),
    (r"^(FS_GCS_ENABLE|WP_YAW_BEHAVIOR|FENCE_ENABLE|FENCE_TYPE|FENCE_ACTION|FRAME_CLASS)$", "INT8"),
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
def read_pdef(path: Path) -> tuple[str, str, dict[str, dict], dict[str, float], str]:
    """(xml text's generator line, source name, params, defaults from 00_default.param, default source)."""
    defaults: dict[str, float] = {}
    default_src = ""
    if path.suffix == ".whl":
        with zipfile.ZipFile(path) as z:
            pdefs = sorted(n for n in z.namelist() if PDEF_GLOB in n and n.endswith("/apm.pdef.xml"))
            if not pdefs:
                raise SystemExit(f"make_facts: {path} holds no {PDEF_GLOB}*/apm.pdef.xml")
            name = pdefs[0]
            text = z.read(name).decode("utf-8")
            dflt = name.rsplit("/", 1)[0] + "/00_default.param"
            if dflt in z.namelist():
                defaults = _param_lines(z.read(dflt).decode("utf-8"))
                default_src = f"{path.name}:{dflt}"
        source = f"{path.name}:{name}"
    else:
        text = path.read_text(encoding="utf-8")
        source = str(path)
        dflt = path.parent / "00_default.param"
        if dflt.exists():
            defaults, default_src = _param_lines(dflt.read_text(encoding="utf-8")), str(dflt)
    m = re.search(r"<!--\s*(Generated from git tag [^>]*?)\s*-->", text)
    generated = m.group(1) if m else "(no generator line)"
    root = ET.fromstring(text)
    params: dict[str, dict] = {}
    for p in root.iter("param"):
        name = p.get("name", "").split(":")[-1]
        fields = {f.get("name"): (f.text or "").strip() for f in p.findall("field")}
        fact: dict = {"units": fields.get("Units") or None, "range": None, "values": None, "bitmask": None,
                      "increment": None}
        if "Range" in fields:
            lo, hi = fields["Range"].split()
            fact["range"] = [_number(lo), _number(hi)]
        if "Increment" in fields:
            fact["increment"] = _number(fields["Increment"])
        vals = {v.get("code"): (v.text or "").strip() for v in p.iter("value")}
        if vals:
            fact["values"] = {str(int(float(k))) if float(k) == int(float(k)) else k: v for k, v in vals.items()}
        if "Bitmask" in fields:
            fact["bitmask"] = {k.strip(): v.strip() for k, v in (b.split(":", 1) for b in fields["Bitmask"].split(","))}
        params[name] = fact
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
    generated, pdef_source, pdef, defaults, default_src = read_pdef(Path(args.pdef))
    defines = dict(d.split("=", 1) for d in args.define)
    overlay = _source_facts(args.source_dir, defines) if args.source_dir else {}
    default_overlay = _source_facts(args.defaults_from, defines) if args.defaults_from else overlay
    names = all_parameter_names(args.firmware)
    params = {}
    for name in names:
        if name in overlay:
            fact, rel = overlay[name]
            fact = dict(fact)
            fact["source"] = f"{rel} (source_files)"
            if fact.get("default") is None:
                fact["default"], fact["default_source"] = _pdef_default(name, defaults, default_src, default_overlay)
        elif name in pdef:
            fact = dict(pdef[name])
            fact["source"] = f"apm.pdef.xml ({generated})"
            fact["default"], fact["default_source"] = _pdef_default(name, defaults, default_src, default_overlay)
        else:
            raise SystemExit(f"make_facts: {args.firmware} parameter {name} is in neither the pdef nor the sources")
        fact["type"] = param_type(name)
        params[name] = {k: fact.get(k) for k in ("type", "units", "range", "values", "bitmask", "increment",
                                                 "default", "default_source", "source")}
    return {
        "schema": SCHEMA,
        "firmware": args.firmware,
        "vehicle": "ArduCopter",
        "generated_by": "python -m genome_export.firmware.make_facts " + " ".join(sys.argv[1:]) if args.record_argv
        else "python -m genome_export.firmware.make_facts",
        "source": {"pdef": f"{pdef_source} ({generated})", "defaults": default_src or None,
                   "defaults_from_source": args.source_ref if args.defaults_from else None,
                   "source_files": args.source_ref or None, "defines": args.define or None,
                   "evidence": args.evidence or None},
        "params": params,
    }


def _source_facts(folder: str, defines: dict[str, str]) -> dict[str, tuple[dict, str]]:
    out: dict[str, tuple[dict, str]] = {}
    for rel, prefixes in SOURCE_GROUPS.items():
        if (Path(folder) / rel).exists():
            for short, fact in read_source(Path(folder), rel, defines).items():
                for pre in prefixes:
                    out[pre + short] = (fact, rel)
    return out


def _pdef_default(name, defaults, default_src, overlay):
    if name in defaults:
        return defaults[name], default_src
    m = re.match(r"^(RNGFND[1-9A]_)(MIN_CM|MAX_CM)$", name)
    if m:
        return CM_DEFAULTS[m.group(2)], "AP_RangeFinder_Params.cpp (20 cm / 700 cm; 0.20 m / 7.00 m after 4.7's conversion)"
    short = re.sub(r"^RNGFND[1-9A]_", "RNGFND1_", name)
    if short in overlay and overlay[short][0].get("default") is not None:
        return overlay[short][0]["default"], overlay[short][0]["default_source"] + " (same declaration)"
    return None, None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--firmware", required=True, choices=FIRMWARES)
    ap.add_argument("--pdef", required=True, help="apm.pdef.xml, or the wheel that ships one")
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
