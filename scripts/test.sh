#!/usr/bin/env bash
# Every test, as README.md and CI (.ci/run) run them:
#   1. `cargo test`: the default build, which needs neither MuJoCo nor Python;
#   2. scripts/setup_mujoco.sh: MuJoCo 3.17.0 and Gymnasium's models into .mujoco/ (idempotent:
#      a no-op once done; needs python3 with pip the first time);
#   3. scripts/setup_slurm.sh: a one-node Slurm cluster on this machine (Debian's slurm-wlm and
#      munge; idempotent), stopped again when this script ends;
#   4. `cargo test --features mujoco`: the same tests plus the MuJoCo ones (golden trajectories
#      against Gymnasium, the body variants, vectorised stepping, `cascade env` on MuJoCo) and
#      the Slurm ones (tests/slurm.rs, which CASCADE_SLURM_TEST=1 turns on) and the rendering
#      of report.html in headless Chromium (tests/report.rs, which CASCADE_CHROMIUM_TEST=1
#      turns on; scripts/setup_chromium.sh installs Debian's chromium, idempotent).
# Extra arguments go to both cargo test runs (e.g. `scripts/test.sh -- --nocapture`).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test "$@"
scripts/setup_mujoco.sh
eval "$(scripts/setup_slurm.sh | grep '^export SLURM_CONF=')"
trap 'scripts/setup_slurm.sh stop' EXIT
scripts/setup_chromium.sh
CASCADE_SLURM_TEST=1 CASCADE_CHROMIUM_TEST=1 cargo test --features mujoco "$@"
