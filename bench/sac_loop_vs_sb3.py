#!/usr/bin/env python3
"""Time the whole SAC training loop on HalfCheetah-v5, cascade-rl vs Stable-Baselines3, in one run.

Both sides train SAC from scratch on HalfCheetah-v5 (MuJoCo) for the same number of environment
steps with Table 5.1's settings: every network two hidden layers of 256 ReLUs, Adam 3e-4, batch
256, one gradient update per environment step, 100 uniformly random steps before the first
update, a replay buffer of 1 M, automatic entropy tuning. One thread each, every process alone
on the machine. The loop is everything: stepping MuJoCo, acting, storing, sampling, updating.

* SB3 side: ``SAC("MlpPolicy", gym.make("HalfCheetah-v5"), net_arch=[256, 256],
  batch_size=256, learning_starts=100, buffer_size=1_000_000, train_freq=1, gradient_steps=1)``
  in a fresh interpreter with ``torch.set_num_threads(1)``; ``learn(steps)`` is timed.
* Our side: ``cascade run bench/sac_halfcheetah.toml --scale steps/100000 --threads 1`` with
  ``RAYON_NUM_THREADS=1``; the process' wall clock is timed (setup and the final checkpoint
  included, which favours SB3).

The algorithms differ as in ``bench/sac_vs_sb3.py``: SB3's SAC is the twin-Q "v2" SAC with
target Q networks, ours the thesis' stable-baselines (SB2) SAC with a V network and its target
(``bench/sac_vs_sb3.py`` counts 586 MFLOP per update for ours, 590–663 for SB3's, depending on
whether torch computes the critics' weight gradients of the actor loss).
``--rounds N`` alternates the two sides N times and reports the medians.

Setup (PyPI only; see bench/README.md):

    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install torch
    /tmp/sb3venv/bin/pip install --no-deps stable-baselines3 gymnasium==1.4.0
    /tmp/sb3venv/bin/pip install mujoco==3.17.0 cloudpickle farama-notifications numpy pandas
    scripts/setup_mujoco.sh && cargo build --release --features mujoco

Run: ``/tmp/sb3venv/bin/python bench/sac_loop_vs_sb3.py --rounds 3 [--cascade BINARY]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CONFIG = "bench/sac_halfcheetah.toml"
CONFIG_STEPS = 100_000  # total_steps of CONFIG, the base of --scale

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ppo_vs_sb3 import cpu_model, one_thread_env  # noqa: E402  (the same helpers as there)


def sb3_worker(steps: int, seed: int, out: Path) -> None:
    """One SB3 SAC run in this (fresh) interpreter; writes its timing as JSON to `out`."""
    import gymnasium as gym
    import stable_baselines3
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    model = SAC("MlpPolicy", gym.make("HalfCheetah-v5"), policy_kwargs=dict(net_arch=[256, 256]),
                learning_rate=3e-4, buffer_size=1_000_000, learning_starts=100, batch_size=256,
                tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, device="cpu", seed=seed,
                verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    learn_s = time.perf_counter() - t0
    out.write_text(json.dumps({"steps": int(model.num_timesteps), "learn_s": learn_s,
                               "torch": torch.__version__,
                               "stable_baselines3": stable_baselines3.__version__}))


def sb3_run(steps: int, seed: int, tmp: Path) -> float:
    out = tmp / "sb3.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--sb3-worker", "--steps", str(steps),
           "--seed", str(seed), "--worker-out", str(out)]
    subprocess.run(cmd, env=one_thread_env(), check=True)
    r = json.loads(out.read_text())
    print(f"  SB3 {r['stable_baselines3']} (torch {r['torch']}): {r['steps']} steps in "
          f"{r['learn_s']:.1f} s = {r['steps'] / r['learn_s']:.1f} steps/s", flush=True)
    return r["steps"] / r["learn_s"]


def ours_run(args, steps: int, seed: int, tmp: Path) -> float:
    cmd = [str(args.cascade), "run", str(REPO / CONFIG), "--scale", repr(steps / CONFIG_STEPS),
           "--seeds", str(seed), "--threads", "1", "--quiet", "--overwrite", "--out", str(tmp)]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=one_thread_env(), check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    print(f"  ours: {steps} steps in {wall:.1f} s = {steps / wall:.1f} steps/s", flush=True)
    return steps / wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=3000, help="environment steps per timed run")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two sides")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cascade", type=Path, default=REPO / "target" / "release" / "cascade",
                    help="our binary, built with --features mujoco")
    ap.add_argument("--skip-sb3", action="store_true")
    ap.add_argument("--skip-ours", action="store_true")
    ap.add_argument("--sb3-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sb3_worker:
        sb3_worker(args.steps, args.seed, args.worker_out)
        return 0
    print(f"CPU: {cpu_model()}; {args.steps} steps per run, {args.rounds} rounds, 1 thread each")
    sb3, ours = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            print(f"round {r + 1}", flush=True)
            if not args.skip_sb3:
                sb3.append(sb3_run(args.steps, args.seed, Path(tmp)))
            if not args.skip_ours:
                ours.append(ours_run(args, args.steps, args.seed, Path(tmp)))
    if sb3 and ours:
        ratios = [o / s for o, s in zip(ours, sb3)]
        print(f"median steps/s: ours {statistics.median(ours):.1f}, SB3 "
              f"{statistics.median(sb3):.1f}; per-round ratio "
              f"{', '.join(f'{x:.2f}' for x in ratios)} (median {statistics.median(ratios):.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
