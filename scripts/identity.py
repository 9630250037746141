#!/usr/bin/env python3
"""The refactor's test: smoke-run every committed config with one binary, record a hash of every
file the run writes that a refactor must not change, and compare two such records.

    python3 scripts/identity.py record --cascade OLD_BINARY --out /tmp/id_old
    python3 scripts/identity.py record --cascade NEW_BINARY --out /tmp/id_new
    python3 scripts/identity.py compare /tmp/id_old/manifest.json /tmp/id_new/manifest.json

Configs: every `experiments/*.toml` and every `config.toml` under `docs/results/` (resolved
configs of committed runs). Each is copied with its kind's `checkpoint_every` rewritten so that
the smoke run writes at least two checkpoints besides its last, then run with `--scale` from `smoke()` (the kind's
smoke length), `--seeds 0`, `--threads 1`. Hashed: every metrics CSV, `summary.json`,
`report.*`, the figures (PNG and SVG) and `config.toml`; not hashed: `timing.json` (wall
clock), TensorBoard event files (named by the clock) and checkpoints (their stamp names the
event file). The binary needs `--features mujoco` for the MuJoCo configs; `--only SUBSTR`
(repeatable) runs the configs whose path contains one of the SUBSTRs, `--kind KIND` (repeatable) those of one kind; `--jobs N` runs N at a time (one thread each). A run that fails is recorded with its exit
status and the end of its stderr, and compares equal only to the same failure.

The checkpoint test (a unit checkpointed by the old binary and resumed by the new one must
end in the same files as the new binary's own run):

    python3 scripts/identity.py record --cascade OLD --resume-with NEW --out /tmp/id_resumed
    python3 scripts/identity.py compare /tmp/id_new/manifest.json /tmp/id_resumed/manifest.json

(kinds without checkpoints, effective LR and replay ages, are run straight by OLD there).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# Per kind: how to size a smoke run from the config section `sec`: (scale, checkpoint_every,
# stop_after). checkpoint_every None: the kind has no checkpoint cadence to set; stop_after is
# where `--resume-with` stops the first binary (the hidden `--stop-after`, which counts
# episodes, or updates for self-play), after its first checkpoint, None: not resumable.


def smoke(kind: str, sec: dict) -> tuple[float, int | None, int | None]:
    if kind == "policy_consolidation":
        # 4 PPO iterations of Table 4.1's horizon 2048, a checkpoint after each.
        return 8192 / sec.get("total_steps", 20_000_000), 2048, 5
    if kind == "continual_sac":
        # Checkpoints come at episode ends: Pendulum's are 200 steps, MuJoCo's 1,000.
        steps = 600 if sec.get("env") == "Pendulum-v1" else 2100
        return steps / sec.get("total_steps", 5_000_000), steps // 3, 2
    if kind == "self_play":
        return 2 * 16 * 256 / sec.get("total_steps", 600_000_000), 4096, 1
    if kind == "deep_q":
        return 0.0005, 5, 7
    if kind == "gridworld":
        return 0.002, 5, 7
    return 0.001, None, None


def kind_of(cfg: dict) -> str:
    kinds = [k for k, v in cfg.items() if isinstance(v, dict)]
    if not kinds:
        raise SystemExit(f"no experiment section in {cfg}")
    return kinds[0]


def with_checkpoint_every(text: str, kind: str, every: int) -> str:
    """The config text with `checkpoint_every = every` in its `[kind]` section."""
    out, in_sec, done = [], False, False
    for line in text.splitlines():
        header = re.match(r"\s*\[([^\[\]]+)\]\s*(#.*)?$", line)
        if header or line.lstrip().startswith("[["):
            in_sec = bool(header) and header.group(1).strip() == kind
            out.append(line)
            if in_sec and not done:
                out.append(f"checkpoint_every = {every}")
                done = True
            continue
        if in_sec and re.match(r"\s*checkpoint_every\s*=", line):
            continue
        out.append(line)
    return "\n".join(out) + "\n"


HASHED = re.compile(r"(\.csv|\.csv\.xz|summary\.json|report\.(md|json|csv|html)|\.png|\.svg|config\.toml)$")


def digest(run: Path) -> dict[str, str]:
    files = {}
    for p in sorted(run.rglob("*")):
        rel = p.relative_to(run).as_posix()
        if p.is_file() and HASHED.search(rel) and "/tb/" not in f"/{rel}":
            files[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return files


def configs(only: list[str] | None, kinds: list[str] | None = None) -> list[Path]:
    found = sorted((REPO / "experiments").glob("*.toml")) + sorted((REPO / "docs/results").rglob("config.toml"))
    found = [p for p in found if not only or any(o in str(p.relative_to(REPO)) for o in only)]
    # Not every TOML there is an experiment (experiments/claims.toml is `cascade claims`' data).
    found = [p for p in found if any(isinstance(v, dict) for v in tomllib.loads(p.read_text()).values())]
    return [p for p in found if not kinds or kind_of(tomllib.loads(p.read_text())) in kinds]


def record_one(args, out: Path, cfg_path: Path) -> tuple[str, dict, float]:
    rel = cfg_path.relative_to(REPO).as_posix()
    key = re.sub(r"[^A-Za-z0-9_.-]", "+", rel)
    text = cfg_path.read_text()
    cfg = tomllib.loads(text)
    kind = kind_of(cfg)
    scale, every, stop = smoke(kind, cfg[kind])
    if every is not None:
        text = with_checkpoint_every(text, kind, every)
    work = out / "runs" / key
    work.mkdir(parents=True, exist_ok=True)
    smoke_cfg = work / cfg_path.name
    smoke_cfg.write_text(text)
    cmd = [str(args.cascade), "run", str(smoke_cfg), "--scale", repr(scale), "--seeds", "0",
           "--threads", "1", "--quiet", "--overwrite", "--out", str(work / "out")]
    env = {**os.environ, "RAYON_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    if args.resume_with and stop is not None:
        # Stopped as if killed after its first checkpoint, then resumed by the other binary.
        subprocess.run(cmd + ["--stop-after", str(stop)], capture_output=True, env=env)
        cmd = [str(args.resume_with), "resume", str(work / "out" / cfg["name"]), "--threads", "1",
               "--quiet"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    entry = {"kind": kind, "scale": scale, "rc": p.returncode}
    if p.returncode == 0:
        runs = [d for d in (work / "out").iterdir() if d.is_dir()]
        entry["files"] = digest(runs[0]) if len(runs) == 1 else {}
    else:
        # The working folder differs between records: named as <out> so failures compare.
        text = p.stderr
        for name in {str(Path(out).resolve()), str(out)}:
            text = text.replace(name, "<out>")
        entry["stderr"] = text.strip().splitlines()[-3:]
    if not args.keep:
        # A smoke run's folder can hold hundreds of MB (checkpoints, replay): 60 of them fill
        # a disk. The manifest has what the comparison needs.
        shutil.rmtree(work, ignore_errors=True)
    return rel, entry, wall


def record(args) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    manifest = {}
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        todo = [pool.submit(record_one, args, out, c) for c in configs(args.only, args.kind)]
        for done in as_completed(todo):
            rel, entry, wall = done.result()
            manifest[rel] = entry
            files = entry.get("files", {})
            status = f"{len(files)} files" if entry["rc"] == 0 else f"exit {entry['rc']}"
            print(f"{wall:7.1f} s  {rel}: {status}", flush=True)
            (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))
    return 0


def compare(args) -> int:
    a = json.loads(Path(args.a).read_text())
    b = json.loads(Path(args.b).read_text())
    bad = 0
    for rel in sorted(set(a) | set(b)):
        ea, eb = a.get(rel), b.get(rel)
        if ea is None or eb is None:
            print(f"only in {'first' if eb is None else 'second'}: {rel}")
            bad += 1
            continue
        if ea["rc"] != eb["rc"] or (ea["rc"] != 0 and ea.get("stderr") != eb.get("stderr")):
            print(f"DIFFERENT outcome {rel}: {ea['rc']} {ea.get('stderr')} vs {eb['rc']} {eb.get('stderr')}")
            bad += 1
            continue
        fa, fb = ea.get("files", {}), eb.get("files", {})
        diff = sorted(f for f in set(fa) | set(fb) if fa.get(f) != fb.get(f))
        if diff:
            bad += 1
            print(f"DIFFERENT {rel}: {', '.join(diff[:8])}{' …' if len(diff) > 8 else ''}")
    print(f"{len(set(a) | set(b)) - bad} of {len(set(a) | set(b))} configs identical")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="smoke-run every config and hash what it writes")
    r.add_argument("--cascade", type=Path, required=True, help="the binary (with --features mujoco)")
    r.add_argument("--out", required=True, help="working folder; manifest.json is written there")
    r.add_argument("--only", action="append",
                   help="only configs whose path contains this (repeatable: any of them)")
    r.add_argument("--kind", action="append", help="only configs of this kind (repeatable)")
    r.add_argument("--jobs", type=int, default=1, help="runs at a time (one thread each)")
    r.add_argument("--keep", action="store_true",
                   help="keep each run's folder under OUT/runs (default: removed once hashed)")
    r.add_argument("--resume-with", type=Path, help="stop each run of --cascade after its "
                   "first checkpoint and let this binary resume it (compare with a plain record "
                   "of this binary)")
    c = sub.add_parser("compare", help="compare two manifests")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args()
    return record(args) if args.cmd == "record" else compare(args)


if __name__ == "__main__":
    sys.exit(main())
