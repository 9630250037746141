#!/usr/bin/env bash
# Sets up MuJoCo for the `mujoco` feature: fetches the two wheels pinned in
# scripts/mujoco/wheels.txt from PyPI with `pip download` (nothing is installed into any Python),
# checks their sha256, and unpacks into the git-ignored folder .mujoco/:
#
#   .mujoco/lib/libmujoco.so.3.17.0   the MuJoCo shared library (from the mujoco wheel)
#   .mujoco/lib/libmujoco.so          a symlink to it
#   .mujoco/include/mujoco/*.h        MuJoCo's headers (from the same wheel)
#   .mujoco/assets/*.xml              Gymnasium's MJCF models (gymnasium/envs/mujoco/assets/)
#   .mujoco/STAMP                     a copy of wheels.txt, written last: the setup is complete
#
# Idempotent: with a STAMP equal to wheels.txt and the files in place it does nothing. Needs
# python3 with pip (only here: the default build and tests need no Python) and Linux x86_64.
# Usage: scripts/setup_mujoco.sh        (from anywhere; works on the repository it lives in)
set -euo pipefail
cd "$(dirname "$0")/.."
PINS=scripts/mujoco/wheels.txt
DEST=.mujoco

die() {
    echo "setup_mujoco: $*" >&2
    exit 1
}

# The pins: "package version wheel sha256" lines.
read -r _ MJ_VERSION MJ_WHEEL MJ_SHA < <(grep '^mujoco ' "$PINS")
read -r _ GYM_VERSION GYM_WHEEL GYM_SHA < <(grep '^gymnasium ' "$PINS")
LIB="$DEST/lib/libmujoco.so.$MJ_VERSION"

if [[ -f "$DEST/STAMP" ]] && cmp -s "$DEST/STAMP" "$PINS" && [[ -f "$LIB" ]] \
    && [[ -f "$DEST/include/mujoco/mujoco.h" ]] && [[ -f "$DEST/assets/walker2d_v5.xml" ]]; then
    echo "setup_mujoco: MuJoCo $MJ_VERSION and Gymnasium $GYM_VERSION assets already in $DEST/"
    exit 0
fi

[[ "$(uname -s)-$(uname -m)" == "Linux-x86_64" ]] \
    || die "the pinned MuJoCo wheel is for Linux x86_64; this is $(uname -s)-$(uname -m)"
command -v python3 >/dev/null || die "python3 (with pip) is needed to fetch the wheels"
python3 -m pip --version >/dev/null 2>&1 || die "pip is needed: python3 -m pip is missing"

start=$(date +%s)
rm -f "$DEST/STAMP"
mkdir -p "$DEST/wheels"

fetch() { # package version wheel sha256 [pip platform options...]
    local pkg=$1 version=$2 wheel=$3 sha=$4
    shift 4
    if [[ -f "$DEST/wheels/$wheel" ]] && echo "$sha  $DEST/wheels/$wheel" | sha256sum -c --status; then
        return
    fi
    rm -f "$DEST/wheels/$wheel"
    echo "setup_mujoco: pip download $pkg==$version"
    python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
        "$@" --dest "$DEST/wheels" "$pkg==$version" \
        || die "pip download $pkg==$version failed"
    [[ -f "$DEST/wheels/$wheel" ]] || die "pip download $pkg==$version did not give $wheel"
    if ! echo "$sha  $DEST/wheels/$wheel" | sha256sum -c --status; then
        rm -f "$DEST/wheels/$wheel"
        die "sha256 of $wheel is not the pinned $sha (removed; run again)"
    fi
}

# Name the platform so the same wheel is chosen whatever the local Python version.
fetch mujoco "$MJ_VERSION" "$MJ_WHEEL" "$MJ_SHA" \
    --platform manylinux_2_28_x86_64 --python-version 3.11 --implementation cp --abi cp311
fetch gymnasium "$GYM_VERSION" "$GYM_WHEEL" "$GYM_SHA"

tmp=$(mktemp -d "$DEST/unpack.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
python3 - "$DEST/wheels/$MJ_WHEEL" "$DEST/wheels/$GYM_WHEEL" "$tmp" "$MJ_VERSION" <<'PY'
import os, shutil, sys, zipfile

mj_wheel, gym_wheel, out, version = sys.argv[1:]


def extract(wheel, prefix, dest, only=None):
    n = 0
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            if not name.startswith(prefix) or name.endswith("/"):
                continue
            rel = name[len(prefix):]
            if only is not None and rel not in only:
                continue
            path = os.path.join(dest, rel)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with z.open(name) as src, open(path, "wb") as dst:
                shutil.copyfileobj(src, dst)
            n += 1
    return n


lib = f"libmujoco.so.{version}"
assert extract(mj_wheel, "mujoco/", os.path.join(out, "lib"), {lib}) == 1, f"no {lib} in wheel"
assert extract(mj_wheel, "mujoco/include/", os.path.join(out, "include")) > 0, "no headers"
n = extract(gym_wheel, "gymnasium/envs/mujoco/assets/", os.path.join(out, "assets"))
assert n > 0, "no MJCF assets in the gymnasium wheel"
PY
ln -s "libmujoco.so.$MJ_VERSION" "$tmp/lib/libmujoco.so"
rm -rf "$DEST/lib" "$DEST/include" "$DEST/assets"
mv "$tmp/lib" "$tmp/include" "$tmp/assets" "$DEST/"
cp "$PINS" "$DEST/STAMP.tmp" && mv "$DEST/STAMP.tmp" "$DEST/STAMP"
echo "setup_mujoco: MuJoCo $MJ_VERSION and Gymnasium $GYM_VERSION assets in $DEST/ ($(($(date +%s) - start)) s)"
