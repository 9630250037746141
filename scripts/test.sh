#!/usr/bin/env bash
# Every test, as README.md and CI (.ci/run) run them:
#   1. `cargo test`: the default build, which needs neither MuJoCo nor Python;
#   2. scripts/setup_mujoco.sh: MuJoCo 3.17.0 and Gymnasium's models into .mujoco/ (idempotent:
#      a no-op once done; needs python3 with pip the first time);
#   3. `cargo test --features mujoco`: the same tests plus the MuJoCo ones (golden trajectories
#      against Gymnasium, the body variants, vectorised stepping, `cascade env` on MuJoCo).
# Extra arguments go to both cargo test runs (e.g. `scripts/test.sh -- --nocapture`).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test "$@"
scripts/setup_mujoco.sh
cargo test --features mujoco "$@"
