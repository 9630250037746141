#!/usr/bin/env bash
# Copy the finished units of a run directory into a committed results folder, compactly: for
# each unit whose checkpoint says it finished (`cascade status --json`), the logs its figures
# read (LOGS, default "episodes.csv evals.csv"), each CSV over 64 KiB compressed with xz -9.
# Checkpoints, TensorBoard files and per-update diagnostics are left out (they are large and
# the figures do not read them); the run's config.toml is copied beside the units.
#
# Usage: scripts/archive_units.sh RUN_DIR DEST_DIR
# To redraw from an archive: copy it, `xz -dk <copy>/*/seed_*/*.xz`, then `cascade plot <copy>`.
set -euo pipefail
run=${1:?run directory}
dest=${2:?results folder}
logs=${LOGS:-episodes.csv evals.csv}
cascade=${CASCADE:-cascade}
mkdir -p "$dest"
cp "$run/config.toml" "$dest/config.toml"
"$cascade" status "$run" --json | python3 -c '
import json, sys
for u in json.load(sys.stdin)["units"]:
    if u.get("state") == "finished":
        print(u["unit"])
' | while read -r unit; do
    mkdir -p "$dest/$unit"
    for f in $logs; do
        src="$run/$unit/$f"
        [[ -f "$src" ]] || continue
        if [[ $(stat -c %s "$src") -gt 65536 ]]; then
            xz -9 -T1 -c "$src" > "$dest/$unit/$f.xz"
        else
            cp "$src" "$dest/$unit/$f"
        fi
    done
    echo "archived $unit"
done
