#!/usr/bin/env python3
"""Time Stable-Baselines3's SAC update against cascade-rl's, on the same machine, in one run.

Both sides do one SAC gradient update with HalfCheetah-sized shapes: observations 17,
actions 6, every network 2x256 ReLU, batch 256, Adam lr 3e-4, automatic entropy tuning.

* SB3 side: ``SAC("MlpPolicy", env, policy_kwargs=dict(net_arch=[256, 256]))`` on a dummy
  gymnasium env (``Box(17,)`` observations, ``Box(6,)`` actions in [-1, 1]; no MuJoCo), its
  replay buffer filled with random transitions, then ``model.train(gradient_steps=N,
  batch_size=256)`` is timed after a warm-up. Run with ``torch.set_num_threads(1)``, with
  torch's default thread count (all cores), and with all cores plus ``OMP_WAIT_POLICY=PASSIVE``
  (each in a fresh interpreter): on a loaded machine torch's spinning OpenMP threads can make
  the multi-threaded run an order of magnitude slower than the 1-thread one.
* Our side: ``cargo bench --bench nn -- ... "sac_update|gemm_ceiling"`` from the repo root;
  criterion's middle estimate for ``sac_update/obs17_act6_2x256_b256`` and
  ``gemm_ceiling/sgemm_256`` is parsed from its output.

The two algorithms differ: SB3's SAC is the "v2" SAC (twin Q, target Q networks, no V
network, next actions sampled from the policy for the target), while cascade-rl follows the
thesis' stable-baselines (SB2) SAC with a V network and a target V network. So the script
also prints the FLOPs per update of each, and both can be compared per FLOP. SB3's timed loop
also includes its replay-buffer ``sample()`` (numpy gather + tensor conversion) in every
step, whereas our criterion bench reuses one fixed minibatch; the sampling cost is timed
separately and reported so it can be discounted.

Setup (PyPI only; the plain ``torch`` wheel pulls CUDA libraries, ~3 GB, and is needed even
on CPU because ``--no-deps`` torch fails to import without libcudart):

    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install torch
    /tmp/sb3venv/bin/pip install --no-deps stable-baselines3 gymnasium==1.4.0
    /tmp/sb3venv/bin/pip install cloudpickle farama-notifications numpy

Run (from anywhere; the repo root is this file's parent folder):

    /tmp/sb3venv/bin/python bench/sac_vs_sb3.py            # both sides
    /tmp/sb3venv/bin/python bench/sac_vs_sb3.py --skip-rust
    python3 bench/sac_vs_sb3.py --skip-sb3                  # no torch needed

Timings on a shared 2-core machine are noisy: run the script a few times (or use
``--rounds``, which interleaves SB3 1-thread, SB3 all-threads and cargo bench per round and
reports medians).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OBS, ACT, HIDDEN, BATCH = 17, 6, 256, 256
SAC_BENCH = "sac_update/obs17_act6_2x256_b256"
GEMM_BENCH = "gemm_ceiling/sgemm_256"
GEMM_FLOPS = 2.0 * 256**3


# --------------------------------------------------------------------------- FLOP counts
# Same convention as `sac_update_flops` in benches/nn.rs: with W a network's weight count,
# a forward pass costs 2BW, a backward with weight and input gradients 4BW, an input-only
# backward 2BW (biases, activations, losses and optimiser steps are ignored).


def weights(sizes: list[int]) -> int:
    return sum(a * b for a, b in zip(sizes, sizes[1:]))


def cascade_flops(od: int = OBS, ad: int = ACT, h: int = HIDDEN, b: int = BATCH) -> float:
    """SB2-style SAC (cascade-rl): Q1 10BW, Q2 8BW, V 6BW, V_target 2BW, pi 6BW."""
    wq = weights([od + ad, h, h, 1])
    wv = weights([od, h, h, 1])
    wp = weights([od, h, h, 2 * ad])
    return float(b) * (18 * wq + 8 * wv + 6 * wp)


def sb3_flops(od: int = OBS, ad: int = ACT, h: int = HIDDEN, b: int = BATCH,
              actor_loss_critic_weight_grads: bool = True) -> float:
    """SB3 SAC, per `SAC.train` in stable_baselines3/sac/sac.py.

    actor: forward on s (2) + forward on s' for the target (2) + backward (4) = 8 BW_pi.
    critic, per Q (x2): forward on (s, a) (2) + backward (4); target forward on (s', a') (2);
    forward on (s, a~) for the actor loss (2) + backward through Q into a~. SB3 does not
    freeze the critic's parameters there, so autograd also computes (and later discards)
    critic weight gradients: 4 ("as executed", default) instead of 2 (input grads only).
    """
    wq = weights([od + ad, h, h, 1])
    wp = weights([od, h, h, 2 * ad])  # latent MLP + mu and log_std heads
    pi_bwd = 4 if actor_loss_critic_weight_grads else 2
    per_q = 2 + 4 + 2 + 2 + pi_bwd
    return float(b) * (2 * per_q * wq + 8 * wp)


# --------------------------------------------------------------------------- SB3 side


def sb3_setup(buffer_size: int, seed: int):
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger

    class DummyEnv(gym.Env):
        """HalfCheetah-shaped env with random observations; never stepped by the bench."""

        observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.np_random.standard_normal(OBS).astype(np.float32), {}

        def step(self, action):
            obs = self.np_random.standard_normal(OBS).astype(np.float32)
            return obs, float(self.np_random.standard_normal()), False, False, {}

    model = SAC(
        "MlpPolicy",
        DummyEnv(),
        learning_rate=3e-4,
        buffer_size=buffer_size,
        batch_size=BATCH,
        policy_kwargs=dict(net_arch=[HIDDEN, HIDDEN]),
        device="cpu",
        seed=seed,
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # train() records to a logger
    rng = np.random.default_rng(seed)
    rb = model.replay_buffer
    for _ in range(buffer_size):
        rb.add(
            rng.standard_normal((1, OBS)).astype(np.float32),
            rng.standard_normal((1, OBS)).astype(np.float32),
            rng.uniform(-1, 1, (1, ACT)).astype(np.float32),
            rng.standard_normal(1).astype(np.float32),
            np.zeros(1, dtype=np.float32),
            [{}],
        )
    return model


def sb3_time(threads: int, steps: int, warmup: int, repeats: int, buffer_size: int,
             seed: int, max_seconds: float) -> dict:
    import torch

    torch.set_num_threads(threads)
    model = sb3_setup(buffer_size, seed)
    t0 = time.perf_counter()
    model.train(gradient_steps=warmup, batch_size=BATCH)
    warm = (time.perf_counter() - t0) / max(warmup, 1)
    # Keep a pathologically slow configuration (e.g. spinning OpenMP threads on a loaded
    # machine) from running for many minutes: cap the timed steps by --max-seconds.
    steps = max(10, min(steps, int(max_seconds / repeats / max(warm, 1e-9))))
    per_update = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.train(gradient_steps=steps, batch_size=BATCH)
        per_update.append((time.perf_counter() - t0) / steps)
    t0 = time.perf_counter()
    for _ in range(200):
        model.replay_buffer.sample(BATCH)
    sample = (time.perf_counter() - t0) / 200
    # torch's own 256^3 sgemm at this thread count: a second ceiling beside ours.
    a, b = torch.randn(256, 256), torch.randn(256, 256)
    for _ in range(50):
        a @ b
    reps = 2000
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    gemm = (time.perf_counter() - t0) / reps
    return {"threads": threads, "steps": steps, "update_s": statistics.median(per_update),
            "all_s": per_update, "sample_s": sample, "torch_gemm_s": gemm}


def sb3_variants(all_threads: int) -> list[tuple[str, int, str | None]]:
    """(label, torch threads, OMP_WAIT_POLICY or None for unset)."""
    out = [("SB3 torch 1 thread", 1, None)]
    if all_threads > 1:
        out += [(f"SB3 torch {all_threads} threads", all_threads, None),
                (f"SB3 torch {all_threads} thr, OMP passive", all_threads, "PASSIVE")]
    return out


def sb3_run_worker(threads: int, omp: str | None, args) -> dict:
    """Time one SB3 configuration in a fresh interpreter (OpenMP reads its env at load)."""
    env = dict(os.environ)
    env.pop("OMP_WAIT_POLICY", None)
    if omp:
        env["OMP_WAIT_POLICY"] = omp
    cmd = [sys.executable, str(Path(__file__).resolve()), "--sb3-worker", str(threads),
           "--steps", str(args.steps), "--warmup", str(args.warmup), "--repeats",
           str(args.repeats), "--buffer", str(args.buffer), "--seed", str(args.seed),
           "--max-seconds", str(args.max_seconds)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        print(p.stdout + p.stderr, file=sys.stderr)
        raise RuntimeError(f"SB3 worker exited {p.returncode}")
    return json.loads(p.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- our side

UNIT = {"ps": 1e-12, "ns": 1e-9, "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "ms": 1e-3, "s": 1.0}
TIME_RE = re.compile(r"time:\s+\[\s*([\d.]+)\s*(\S+)\s+([\d.]+)\s*(\S+)\s+([\d.]+)\s*(\S+)\s*\]")


def parse_criterion(out: str, name: str) -> float:
    """Middle value of `time: [a b c]` reported right after benchmark `name`, in seconds."""
    idx = out.find(name)
    if idx < 0:
        raise RuntimeError(f"benchmark {name!r} not found in cargo bench output")
    m = TIME_RE.search(out, idx)
    if not m:
        raise RuntimeError(f"no `time: [...]` line after {name!r}")
    return float(m.group(3)) * UNIT[m.group(4)]


def rust_time(repo: Path, threads: int, warm_up: float, measure: float, timeout: float,
              verbose: bool) -> dict:
    """`threads` > 0 sets RAYON_NUM_THREADS (the SAC update uses rayon::join); 0 leaves it."""
    cmd = ["cargo", "bench", "--bench", "nn", "--", "--warm-up-time", str(warm_up),
           "--measurement-time", str(measure), "sac_update|gemm_ceiling"]
    env = dict(os.environ)
    env.pop("RAYON_NUM_THREADS", None)
    if threads > 0:
        env["RAYON_NUM_THREADS"] = str(threads)
    tag = f"RAYON_NUM_THREADS={threads} " if threads > 0 else ""
    print(f"[rust] {tag}{' '.join(cmd)}  (cwd {repo})", flush=True)
    p = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)
    out = p.stdout + "\n" + p.stderr
    if verbose:
        print(out)
    if p.returncode != 0:
        print(out[-4000:], file=sys.stderr)
        raise RuntimeError(f"cargo bench exited {p.returncode}")
    res = {"update_s": parse_criterion(out, SAC_BENCH), "gemm_s": parse_criterion(out, GEMM_BENCH)}
    m = re.search(r"SAC update \(17/6, 2x256, b256\) = ([\d.e+-]+)", out)
    res["flops_reported"] = float(m.group(1)) if m else None
    res["rebuilt"] = "Compiling" in out
    return res


# --------------------------------------------------------------------------- report


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-rust", action="store_true", help="do not run cargo bench")
    ap.add_argument("--skip-sb3", action="store_true", help="do not time stable-baselines3")
    ap.add_argument("--steps", type=int, default=200, help="gradient steps per timed train() call")
    ap.add_argument("--warmup", type=int, default=20, help="untimed gradient steps first")
    ap.add_argument("--repeats", type=int, default=3, help="timed train() calls (median)")
    ap.add_argument("--buffer", type=int, default=10_000, help="random transitions in the buffer")
    ap.add_argument("--rounds", type=int, default=1,
                    help="interleaved rounds of (SB3 1 thread, SB3 all threads, cargo bench)")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch thread count for the 'all' run (0: torch's default)")
    ap.add_argument("--warm-up-time", type=float, default=1.0, help="criterion warm-up (s)")
    ap.add_argument("--measurement-time", type=float, default=5.0, help="criterion measurement (s)")
    ap.add_argument("--cargo-timeout", type=float, default=3600, help="cargo bench timeout (s)")
    ap.add_argument("--rust-threads", default="both",
                    help="RAYON_NUM_THREADS for cargo bench: 'both' (1 and unset), or a number "
                         "(0: unset)")
    ap.add_argument("--repo", type=Path, default=REPO, help="crate root to run cargo bench in")
    ap.add_argument("--max-seconds", type=float, default=60.0,
                    help="cap on one SB3 configuration's timed steps (s); fewer steps if slow")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sb3-worker", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("-v", "--verbose", action="store_true", help="echo cargo bench output")
    args = ap.parse_args()

    if args.sb3_worker:
        r = sb3_time(args.sb3_worker, args.steps, args.warmup, args.repeats, args.buffer,
                     args.seed, args.max_seconds)
        print(json.dumps(r))
        return 0

    print(f"host: {cpu_model()}, {os.cpu_count()} logical CPUs, loadavg {loadavg()}")
    variants = []
    if not args.skip_sb3:
        try:
            import gymnasium
            import stable_baselines3
            import torch
        except ImportError as e:
            sys.exit(f"{e}: run with the venv's python (see the setup in this file's docstring) "
                     "or pass --skip-sb3")

        all_threads = args.threads or torch.get_num_threads()
        print(f"torch {torch.__version__} (default threads {torch.get_num_threads()}), "
              f"stable-baselines3 {stable_baselines3.__version__}, gymnasium {gymnasium.__version__}")
        variants = sb3_variants(all_threads)

    rust_threads = [1, 0] if args.rust_threads == "both" else [int(args.rust_threads)]
    sb3 = {label: [] for label, _, _ in variants}
    rust = {th: [] for th in rust_threads}
    for rnd in range(args.rounds):
        for label, th, omp in variants:
            r = sb3_run_worker(th, omp, args)
            sb3[label].append(r)
            print(f"[sb3 round {rnd + 1}] {label}: {1 / r['update_s']:.1f} updates/s "
                  f"({args.repeats} train() calls x {r['steps']} steps: "
                  f"{', '.join(f'{1e3 * t:.2f}' for t in r['all_s'])} ms/update; "
                  f"buffer.sample {1e3 * r['sample_s']:.3f} ms)", flush=True)
        if not args.skip_rust:
            for th in rust:
                r = rust_time(args.repo, th, args.warm_up_time, args.measurement_time,
                              args.cargo_timeout, args.verbose)
                rust[th].append(r)
                print(f"[rust round {rnd + 1}] sac_update {1e3 * r['update_s']:.3f} ms, "
                      f"sgemm_256 {1e6 * r['gemm_s']:.1f} us"
                      + (" (cargo rebuilt the crate first)" if r["rebuilt"] else ""), flush=True)
    print(f"loadavg at end {loadavg()}")

    med = statistics.median
    f_ours, f_sb3 = cascade_flops(), sb3_flops()
    f_sb3_min = sb3_flops(actor_loss_critic_weight_grads=False)
    reported = next((r["flops_reported"] for lst in rust.values() for r in lst
                     if r["flops_reported"]), None)
    print()
    print(f"FLOPs per update: cascade-rl (SB2-style, V net) {f_ours:.4e}"
          + (f" [benches/nn.rs reports {reported:.4e}]" if reported else ""))
    print(f"                  SB3 (twin Q + target Q, no V) {f_sb3:.4e} as executed "
          f"({f_sb3_min:.4e} if the actor-loss backward skipped critic weight grads)")
    print(f"(medians over {args.rounds} round(s); SB3: median of {args.repeats} train() calls "
          f"x up to {args.steps} steps after {args.warmup} warm-up; rust: criterion middle estimate)")
    print()
    rows = []  # (label, updates/s, GFLOP/s)
    ours = {}
    for th, lst in rust.items():
        if lst:
            s = med(r["update_s"] for r in lst)
            ours[th] = 1 / s
            label = (f"cascade-rl rayon {th} thread{'s' if th > 1 else ''}" if th
                     else f"cascade-rl rayon default ({os.cpu_count()} CPUs)")
            rows.append((label, 1 / s, f_ours / s))
    sb3_ups = {}
    for label, lst in sb3.items():
        if lst:
            s = med(r["update_s"] for r in lst)
            smp = med(r["sample_s"] for r in lst)
            sb3_ups[label] = 1 / s
            rows.append((label, 1 / s, f_sb3 / s))
            rows.append((f"  ... minus buffer.sample ({1e3 * smp:.3f} ms)", 1 / (s - smp),
                         f_sb3 / (s - smp)))
    print(f"{'side':44s} {'updates/s':>10s} {'ms/update':>10s} {'GFLOP/s':>8s}")
    for label, ups, gf in rows:
        print(f"{label:44s} {ups:10.1f} {1e3 / ups:10.3f} {gf / 1e9:8.2f}")
    if ours and sb3_ups:
        print()
        print("ratio cascade-rl / SB3 (updates/s, and per FLOP = ratio of achieved GFLOP/s)")
        for th, ups in ours.items():
            for label, s_ups in sb3_ups.items():
                cl = f"rayon {th}" if th else "rayon default"
                print(f"  cascade ({cl:13s}) / {label:32s}: {ups / s_ups:6.2f}x updates/s, "
                      f"{ups * f_ours / (s_ups * f_sb3):6.2f}x GFLOP/s")
    torch_1 = [r["torch_gemm_s"] for r in sb3.get("SB3 torch 1 thread", []) if "torch_gemm_s" in r]
    if ours:
        print()
        print("sgemm_256 ceiling, single thread: the gemm crate (its kernels for this CPU, as nn/ uses it), "
              "measured in the same cargo bench runs"
              + (", and torch's a @ b (MKL/oneDNN) in the SB3 1-thread runs" if torch_1 else "")
              + "; the better of the two is the ceiling, times the threads used:")
        if torch_1:
            print(f"  torch sgemm_256 1 thread: {GEMM_FLOPS / med(torch_1) / 1e9:.2f} GFLOP/s")
        for th, ups in ours.items():
            single = GEMM_FLOPS / med(r["gemm_s"] for r in rust[th])
            if torch_1:
                single = max(single, GEMM_FLOPS / med(torch_1))
            n = th or os.cpu_count()
            gf = ups * f_ours
            cl = f"rayon {th}" if th else "rayon default"
            print(f"  {cl:13s}: gemm crate {GEMM_FLOPS / med(r['gemm_s'] for r in rust[th]) / 1e9:.2f}"
                  f" GFLOP/s; ceiling {n} x {single / 1e9:.2f}; our SAC update "
                  f"{gf / 1e9:.2f} GFLOP/s = {100 * gf / (n * single):.1f}% of it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
