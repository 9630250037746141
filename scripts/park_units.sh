#!/usr/bin/env bash
# Park the unfinished units of a run directory for a later session, or bring them back.
#
#   scripts/park_units.sh park RUN_DIR DEST_DIR      # each started, unfinished unit -> DEST_DIR/<agent>+<seed>.tar.xz
#   scripts/park_units.sh restore DEST_DIR RUN_DIR   # unpack every parked unit into RUN_DIR
#
# A parked unit is its directory as the last checkpoint left it (checkpoint.safetensors, the
# logs and the TensorBoard event file, which resuming appends to; the lock is left out), plus the
# run's config.toml, in one xz'd tar. `cascade run CONFIG --out <parent of RUN_DIR> --shard K/N` then resumes it from the
# checkpoint as if the session had never stopped (the run loop cuts the logs back to the
# checkpoint's rows). Park a unit only while no process holds it: stop its runner first, or
# `cascade status` shows it `running` and this script refuses it. Units run on the binary that
# started them: DEST_DIR's README names it.
set -euo pipefail
mode=${1:?park or restore}
cascade=${CASCADE:-cascade}
case "$mode" in
park)
    run=${2:?run directory}
    dest=${3:?folder for the parked units}
    mkdir -p "$dest"
    "$cascade" status "$run" --json | python3 -c '
import json, sys
for u in json.load(sys.stdin)["units"]:
    if u["state"] not in ("not_started", "finished"):
        print(u["unit"], u["state"])
' | while read -r unit state; do
        if [[ "$state" == "running" ]]; then
            echo "park_units: $unit is running (held by a process): stop it first" >&2
            exit 1
        fi
        name=${unit//\//+}
        tar -C "$run" --exclude=.lock -cf - config.toml "$unit" | xz -9 -T1 > "$dest/$name.tar.xz"
        echo "parked $unit ($state) -> $dest/$name.tar.xz"
    done
    ;;
restore)
    src=${2:?folder of parked units}
    run=${3:?run directory}
    mkdir -p "$run"
    shopt -s nullglob
    for a in "$src"/*.tar.xz; do
        tar -C "$run" -xJf "$a"
        echo "restored $a into $run (git rm it once the unit has finished)"
    done
    ;;
*)
    echo "park_units: the first argument is park or restore, not '$mode'" >&2
    exit 2
    ;;
esac
