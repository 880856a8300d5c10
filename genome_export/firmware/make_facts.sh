#!/usr/bin/env bash
# Regenerate genome_export/firmware/copter-4.{5,6,7}.json from the named sources (docs/export.md, "Firmware facts").
set -euo pipefail
W=$1          # ardupilot_methodic_configurator-5.0.1-py3-none-any.whl
PR=$2         # a clone of ArduPilot/ParameterRepository
SRC=$3        # folder with libraries/AP_RangeFinder/AP_RangeFinder_Params.cpp at 0259ea51
OUT=${4:-genome_export/firmware}
T=ardupilot_methodic_configurator/vehicle_templates/ArduCopter
TMP=$(mktemp -d)
git -C "$PR" show 7f1915caa09a015c1f7838c68d3e434131c596b4:Copter-4.6/apm.pdef.xml > "$TMP/Copter-4.6.apm.pdef.xml"
git -C "$PR" show 194a9e6548b35dd3cecd8745b4a4f2755109cad6:Copter-4.7/apm.pdef.xml > "$TMP/Copter-4.7.apm.pdef.xml"
RF="libraries/AP_RangeFinder/AP_RangeFinder_Params.cpp@0259ea51b30eaf80d5a2ed09745d6fc909c84275"
"${PYTHON:-python}" -m genome_export.firmware.make_facts --firmware copter-4.5 --pdef "$W" \
    --defaults-from "$SRC" --source-ref "$RF (defaults of RNGFNDn_ORIENT/ADDR/PIN/SCALING; same declarations)" \
    --define ROTATION_PITCH_270=25 -o "$OUT/copter-4.5.json"
"${PYTHON:-python}" -m genome_export.firmware.make_facts --firmware copter-4.6 --pdef "$TMP/Copter-4.6.apm.pdef.xml" \
    --pdef-ref "ArduPilot/ParameterRepository@7f1915caa09a015c1f7838c68d3e434131c596b4:Copter-4.6/apm.pdef.xml: ArduPilot's param_parse.py at the Copter 4.6 release tag (the repository's scripts/run_parsers.py; commit 'Back-fill missing ... Copter/Plane/Rover-4.6 release updates')" \
    --defaults "$W:$T/empty_4.6.x/00_default.param" --defaults "$W:$T/TarotFY680Hexacopter/00_default.param" \
    -o "$OUT/copter-4.6.json"
"${PYTHON:-python}" -m genome_export.firmware.make_facts --firmware copter-4.7 --pdef "$TMP/Copter-4.7.apm.pdef.xml" \
    --pdef-ref "ArduPilot/ParameterRepository@194a9e6548b35dd3cecd8745b4a4f2755109cad6:Copter-4.7/apm.pdef.xml: ArduPilot's param_parse.py at a Copter 4.7 release-line tag (the repository's scripts/run_parsers.py), the newest whose names hold every parameter of the 4.7 board file (its 94 parameters here are the same in the next commit, 48513ed)" \
    --defaults "$W:$T/empty_4.7.x/00_default.param" \
    --defaults-from "$SRC" --source-ref "$RF (defaults of RNGFNDn_ORIENT/ADDR/PIN/SCALING/MIN/MAX, which a board's file lacks while RNGFNDn_TYPE = 0; same declarations)" \
    --define ROTATION_PITCH_270=25 -o "$OUT/copter-4.7.json"
rm -rf "$TMP"
