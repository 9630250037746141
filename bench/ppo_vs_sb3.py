#!/usr/bin/env python3
"""PPO on HalfCheetah-v5: cascade-rl against Stable-Baselines3, learning and speed, in one run.

Both sides run PPO-clip with the hyperparameters of the thesis' Table 4.1 (the PPO paper's
MuJoCo settings): n_steps 2048, minibatch 64 (32 minibatches per epoch), 10 epochs, Adam lr
3e-4 (eps 1e-5), gamma 0.99, GAE lambda 0.95, clip 0.2, no entropy bonus, value coefficient
0.5, gradient-norm clip 0.5; separate policy and value networks of 2x64 ReLUs, orthogonal
initialisation, state-independent log std starting at 0; observations and rewards normalised
(running mean/var, clip 10, epsilon 1e-8, reward scaled by the running std of the discounted
return with gamma 0.99); one environment, CPU.

* SB3 side: ``PPO("MlpPolicy", VecNormalize(DummyVecEnv([Monitor(gym.make("HalfCheetah-v5"))]),
  ...), ...)`` with the settings above (see ``sb3_model``), each run in a fresh interpreter with
  ``torch.set_num_threads(1)`` and OMP/MKL_NUM_THREADS=1. Training-episode returns are the
  Monitor's (raw, unnormalised rewards); the episode's end step is the cumulative sum of the
  Monitor's episode lengths.
* Our side: ``cascade run bench/ppo_halfcheetah.toml`` (PPO-clip, the same settings) and
  ``bench/pc_halfcheetah.toml`` (the policy-consolidation agent, 8 networks), with
  ``--threads 1`` and RAYON_NUM_THREADS=1 (also OMP/MKL_NUM_THREADS=1), both configs written
  for 1 M steps and shortened with ``--scale``; returns are read from
  ``<out>/<config>/<agent>/seed_<s>/episodes.csv`` (``episode,step,task,return,length``, the
  return raw). ``target/release/cascade`` is run if it exists (build it first with ``cargo
  build --release --features mujoco``; a stale binary runs stale code), else ``cargo run
  --release --features mujoco --`` (then an untimed ``cargo build`` runs first so the timed
  runs do not include compiling).

Two measurements:

(a) LEARNING. Each seed of ``--seeds`` trains for ``--steps`` env steps (default 1 M) on each
    side. A seed's final return is the mean return of the training episodes that end in the
    last 10 % of the steps (end step > 0.9 x steps; SB3 finishes its last 2048-step rollout,
    so it may run a little past --steps, and those episodes count too). The script prints the
    per-seed finals, their mean and min..max on each side, and whether our mean (and each of
    our seeds) lies within SB3's min..max. With two seeds that is a coarse check, not a test.
(b) SPEED. Whole training loop, env steps per second of wall clock, one thread each, on a
    shorter run (``--speed-steps``, default 100 k, seed = the first of --seeds): SB3's
    ``model.learn(total_timesteps=speed_steps)`` (model construction is timed separately and
    not included; SB3's steps are its ``num_timesteps``, a multiple of 2048), against our
    whole ``cascade run`` process (start-up, MuJoCo model load, CSV writing included; nothing
    is subtracted; our steps are max(requested steps, last episode's end step) per agent, so
    any overshoot past the request is not credited unless an episode ends there). Our PPO and
    our PC agent are each timed; both ratios are against SB3's plain PPO. ``--rounds N``
    alternates SB3, our PPO and our PC N times and reports medians.

Every subprocess runs alone (the project's machine has 2 cores and other work runs on it).

Setup (PyPI only; see bench/README.md):

    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install torch
    /tmp/sb3venv/bin/pip install --no-deps stable-baselines3 gymnasium==1.4.0
    /tmp/sb3venv/bin/pip install mujoco==3.17.0 imageio cloudpickle farama-notifications \\
        numpy pandas matplotlib
    scripts/setup_mujoco.sh && cargo build --release --features mujoco

Run (from anywhere; the repo root is this file's parent folder):

    /tmp/sb3venv/bin/python bench/ppo_vs_sb3.py --json ppo_vs_sb3.json     # everything
    /tmp/sb3venv/bin/python bench/ppo_vs_sb3.py --skip-ours --steps 20000 --speed-steps 4096
    python3 bench/ppo_vs_sb3.py --skip-sb3                                  # ours only
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ENV_ID = "HalfCheetah-v5"
PPO_CONFIG = "bench/ppo_halfcheetah.toml"
PC_CONFIG = "bench/pc_halfcheetah.toml"
FINAL_FRACTION = 0.1  # final return: episodes ending in the last 10 % of the steps

# Table 4.1 (PPO paper, MuJoCo); SB3 argument names.
HYPER = dict(
    n_steps=2048,
    batch_size=64,
    n_epochs=10,
    learning_rate=3e-4,
    gamma=0.99,
    gae_lambda=0.95,
    clip_range=0.2,
    ent_coef=0.0,
    vf_coef=0.5,
    max_grad_norm=0.5,
)
VECNORM = dict(norm_obs=True, norm_reward=True, clip_obs=10.0, clip_reward=10.0, gamma=0.99,
               epsilon=1e-8)
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "RAYON_NUM_THREADS": "1"}


# --------------------------------------------------------------------------- shared


def final_return(episodes: list[tuple[int, float]], steps: int) -> tuple[float | None, int]:
    """Mean return of the episodes (end step, return) ending after (1 - 10 %) x steps."""
    cut = (1.0 - FINAL_FRACTION) * steps
    tail = [r for s, r in episodes if s > cut]
    return (statistics.fmean(tail) if tail else None), len(tail)


def spread(xs: list[float]) -> dict:
    return {"mean": statistics.fmean(xs), "min": min(xs), "max": max(xs)} if xs else {}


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


def one_thread_env() -> dict:
    env = dict(os.environ)
    env.update(ONE_THREAD)
    env.pop("OMP_WAIT_POLICY", None)
    return env


# --------------------------------------------------------------------------- SB3 side


def sb3_model(seed: int):
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    monitor = Monitor(gym.make(ENV_ID))
    venv = VecNormalize(DummyVecEnv([lambda: monitor]), **VECNORM)
    model = PPO(
        "MlpPolicy",
        venv,
        **HYPER,
        policy_kwargs=dict(
            activation_fn=torch.nn.ReLU,
            net_arch=dict(pi=[64, 64], vf=[64, 64]),
            log_std_init=0.0,
            ortho_init=True,
            # Adam eps 1e-5 is ActorCriticPolicy's default for Adam; stated to be explicit.
            optimizer_class=torch.optim.Adam,
            optimizer_kwargs=dict(eps=1e-5),
        ),
        device="cpu",
        seed=seed,
        verbose=0,
    )
    return model, monitor


def sb3_worker(seed: int, steps: int, out: Path, progress_every: int) -> None:
    """One SB3 training run in this (fresh) interpreter; writes a JSON result to `out`."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    t0 = time.perf_counter()
    model, monitor = sb3_model(seed)
    setup_s = time.perf_counter() - t0

    class Progress(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next = progress_every
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            if progress_every and self.num_timesteps >= self.next:
                self.next += progress_every
                rets = monitor.get_episode_rewards()[-10:]
                last = f", last {len(rets)} episodes {statistics.fmean(rets):.1f}" if rets else ""
                el = time.perf_counter() - self.t0
                print(f"  [sb3 seed {seed}] {self.num_timesteps} steps, {el:.0f} s, "
                      f"{self.num_timesteps / el:.0f} steps/s{last}", file=sys.stderr, flush=True)
            return True

    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=Progress() if progress_every else None)
    learn_s = time.perf_counter() - t0
    lengths = monitor.get_episode_lengths()
    ends, s = [], 0
    for n in lengths:
        s += n
        ends.append(s)
    import gymnasium
    import stable_baselines3

    res = {"seed": seed, "steps_requested": steps, "num_timesteps": int(model.num_timesteps),
           "setup_s": setup_s, "learn_s": learn_s, "episode_end_steps": ends,
           "episode_returns": [float(r) for r in monitor.get_episode_rewards()],
           "episode_lengths": [int(n) for n in lengths],
           "versions": {"torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
                        "gymnasium": gymnasium.__version__},
           "torch_threads": torch.get_num_threads()}
    out.write_text(json.dumps(res))


def sb3_run(seed: int, steps: int, out_dir: Path, progress_every: int) -> dict:
    """Run one SB3 training in a fresh interpreter (1 thread); also writes episodes.csv."""
    run_dir = out_dir / "sb3" / f"steps_{steps}" / f"seed_{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    res_path = run_dir / "result.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--sb3-worker", str(seed),
           "--worker-steps", str(steps), "--worker-out", str(res_path),
           "--progress-every", str(progress_every)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=one_thread_env(), stdout=subprocess.PIPE, stderr=None, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        print(p.stdout, file=sys.stderr)
        raise RuntimeError(f"SB3 worker exited {p.returncode}")
    res = json.loads(res_path.read_text())
    res["process_wall_s"] = wall
    with open(run_dir / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "step", "task", "return", "length"])
        for i, (s, r, n) in enumerate(zip(res["episode_end_steps"], res["episode_returns"],
                                          res["episode_lengths"])):
            w.writerow([i, s, 0, f"{r:.6g}", n])
    return res


# --------------------------------------------------------------------------- our side


def cascade_cmd(args) -> list[str]:
    if args.cascade:
        return [str(args.cascade)]
    exe = args.repo / "target" / "release" / "cascade"
    if exe.exists() and not args.cargo:
        return [str(exe)]
    return ["cargo", "run", "--release", "--features", "mujoco", "--"]


def ensure_built(args) -> None:
    """With `cargo run`, build first (untimed) so no timed run includes compiling."""
    cmd = cascade_cmd(args)
    if cmd[0] != "cargo":
        return
    print("[ours] cargo build --release --features mujoco (untimed)", flush=True)
    p = subprocess.run(["cargo", "build", "--release", "--features", "mujoco"], cwd=args.repo)
    if p.returncode != 0:
        raise RuntimeError(f"cargo build exited {p.returncode}")


def ours_run(args, config: str, seeds: list[int], steps: int, out_dir: Path) -> dict:
    """`cascade run <config> --scale steps/config_steps`, timed by wall clock, 1 thread."""
    scale = steps / args.config_steps
    cmd = cascade_cmd(args) + ["run", str(args.repo / config), "--out", str(out_dir),
                               "--seeds", ",".join(map(str, seeds)), "--threads", "1",
                               "--overwrite", "--scale", repr(scale), "--quiet"]
    print(f"[ours] RAYON_NUM_THREADS=1 {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=args.repo, env=one_thread_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        print(p.stdout[-4000:] + "\n" + p.stderr[-4000:], file=sys.stderr)
        raise RuntimeError(f"cascade run {config} exited {p.returncode}")
    units = {}  # (config name, agent) -> {seed: [(end step, return)]}
    for path in sorted(glob.glob(str(out_dir / "*" / "*" / "seed_*" / "episodes.csv"))):
        pp = Path(path)
        seed = int(pp.parent.name.removeprefix("seed_"))
        if seed not in seeds:
            continue
        with open(pp, newline="") as f:
            eps = [(int(float(row["step"])), float(row["return"])) for row in csv.DictReader(f)]
        units.setdefault((pp.parent.parent.parent.name, pp.parent.parent.name), {})[seed] = eps
    if not units:
        raise RuntimeError(f"no {out_dir}/*/*/seed_*/episodes.csv after cascade run {config}")
    done = sum(max(steps, max((s for s, _ in eps), default=0))
               for per_seed in units.values() for eps in per_seed.values())
    return {"config": config, "scale": scale, "wall_s": wall, "env_steps": done,
            "units": {f"{c}/{a}": {str(s): eps for s, eps in per.items()}
                      for (c, a), per in units.items()}}


# --------------------------------------------------------------------------- report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="learning run length (env steps)")
    ap.add_argument("--seeds", default="0,1", help="learning seeds, comma-separated (>= 2)")
    ap.add_argument("--speed-steps", type=int, default=100_000,
                    help="speed run length (env steps; 0 skips the speed comparison)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="speed rounds, each SB3 then our PPO then our PC (medians reported)")
    ap.add_argument("--skip-learning", action="store_true", help="speed comparison only")
    ap.add_argument("--skip-ours", action="store_true", help="SB3 side only")
    ap.add_argument("--skip-sb3", action="store_true", help="our side only (no torch needed)")
    ap.add_argument("--skip-pc", action="store_true", help="do not time our PC agent")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for both sides' run outputs (default: a new temp folder)")
    ap.add_argument("--json", type=Path, default=None, help="write every printed number here")
    ap.add_argument("--repo", type=Path, default=REPO, help="crate root (configs, target/)")
    ap.add_argument("--cascade", type=Path, default=None, help="our binary (default: "
                    "target/release/cascade if it exists, else cargo run --release --features mujoco)")
    ap.add_argument("--cargo", action="store_true", help="use cargo run even if the binary exists")
    ap.add_argument("--config-steps", type=int, default=1_000_000,
                    help="steps the bench/*.toml configs are written for (--scale = steps / this)")
    ap.add_argument("--progress-every", type=int, default=100_000,
                    help="SB3 progress line every N steps on stderr (0: none)")
    ap.add_argument("--sb3-worker", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--worker-steps", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.sb3_worker is not None:
        sb3_worker(args.sb3_worker, args.worker_steps, args.worker_out, args.progress_every)
        return 0

    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="ppo_vs_sb3_"))
    out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict = {"host": cpu_model(), "cpus": os.cpu_count(), "loadavg_start": loadavg(),
                     "env": ENV_ID, "hyperparameters": HYPER, "vecnormalize": VECNORM,
                     "steps": args.steps, "seeds": seeds, "speed_steps": args.speed_steps,
                     "rounds": args.rounds, "out": str(out_dir)}
    print(f"host: {summary['host']}, {summary['cpus']} logical CPUs, loadavg {loadavg()}")
    print(f"outputs under {out_dir}")
    if not args.skip_sb3:
        try:
            import gymnasium
            import stable_baselines3
            import torch
        except ImportError as e:
            sys.exit(f"{e}: run with the venv's python (see this file's docstring) or pass "
                     "--skip-sb3")
        summary["versions"] = {"torch": torch.__version__,
                               "stable_baselines3": stable_baselines3.__version__,
                               "gymnasium": gymnasium.__version__}
        print("torch {torch}, stable-baselines3 {stable_baselines3}, gymnasium {gymnasium}"
              .format(**summary["versions"]))
    if not args.skip_ours:
        summary["cascade_cmd"] = cascade_cmd(args)
        print(f"ours: {' '.join(cascade_cmd(args))}")
        ensure_built(args)
    if len(seeds) < 2 and not args.skip_learning:
        print("warning: fewer than 2 learning seeds; the spread check means little")

    # ------------------------------------------------------------------- (b) speed
    if args.speed_steps > 0:
        speed = {"sb3": [], "ours_ppo": [], "ours_pc": []}
        s0 = seeds[0]
        for rnd in range(args.rounds):
            if not args.skip_sb3:
                r = sb3_run(s0, args.speed_steps, out_dir / f"speed_round{rnd + 1}", 0)
                sps = r["num_timesteps"] / r["learn_s"]
                speed["sb3"].append({"steps": r["num_timesteps"], "learn_s": r["learn_s"],
                                     "setup_s": r["setup_s"], "process_wall_s": r["process_wall_s"],
                                     "steps_per_s": sps})
                print(f"[speed round {rnd + 1}] SB3 PPO: {r['num_timesteps']} steps in "
                      f"{r['learn_s']:.1f} s learn() = {sps:.0f} steps/s (model setup "
                      f"{r['setup_s']:.2f} s, whole process {r['process_wall_s']:.1f} s)",
                      flush=True)
            if not args.skip_ours:
                todo = [("ours_ppo", PPO_CONFIG, "our PPO")]
                if not args.skip_pc:
                    todo.append(("ours_pc", PC_CONFIG, "our PC agent"))
                for key, config, label in todo:
                    r = ours_run(args, config, [s0], args.speed_steps,
                                 out_dir / f"speed_round{rnd + 1}" / key)
                    sps = r["env_steps"] / r["wall_s"]
                    speed[key].append({"steps": r["env_steps"], "wall_s": r["wall_s"],
                                       "steps_per_s": sps, "units": sorted(r["units"])})
                    print(f"[speed round {rnd + 1}] {label} ({', '.join(sorted(r['units']))}): "
                          f"{r['env_steps']} steps in {r['wall_s']:.1f} s (whole process) = "
                          f"{sps:.0f} steps/s", flush=True)
        med = {k: statistics.median(x["steps_per_s"] for x in v) for k, v in speed.items() if v}
        summary["speed"] = {"runs": speed, "median_steps_per_s": med}
        print()
        print(f"SPEED ({args.speed_steps} steps, 1 thread each, median of {args.rounds} "
              f"round(s); SB3: learn() wall time; ours: whole process wall time)")
        names = {"sb3": "SB3 PPO", "ours_ppo": "cascade-rl PPO", "ours_pc": "cascade-rl PC (8 nets)"}
        for k, v in med.items():
            print(f"  {names[k]:24s} {v:10.0f} steps/s")
        ratios = {}
        if "sb3" in med:
            for k in ("ours_ppo", "ours_pc"):
                if k in med:
                    ratios[f"{k}/sb3"] = med[k] / med["sb3"]
                    print(f"  ratio {names[k]} / SB3 PPO: {med[k] / med['sb3']:.2f}x")
        summary["speed"]["ratios"] = ratios

    # ------------------------------------------------------------------- (a) learning
    if not args.skip_learning:
        print()
        learning: dict = {"final_window": f"episodes ending after {1 - FINAL_FRACTION:.0%} of "
                                          f"{args.steps} steps"}
        sb3_finals: list[float] = []
        if not args.skip_sb3:
            learning["sb3"] = {}
            for s in seeds:
                print(f"[learning] SB3 PPO seed {s}, {args.steps} steps", flush=True)
                r = sb3_run(s, args.steps, out_dir / "learning", args.progress_every)
                eps = list(zip(r["episode_end_steps"], r["episode_returns"]))
                f, n = final_return(eps, args.steps)
                learning["sb3"][str(s)] = {"final": f, "episodes_in_window": n,
                                           "episodes": len(eps), "num_timesteps": r["num_timesteps"],
                                           "learn_s": r["learn_s"]}
                if f is not None:
                    sb3_finals.append(f)
                print(f"[learning] SB3 seed {s}: final {f if f is None else round(f, 1)} over "
                      f"{n} episodes ({r['num_timesteps']} steps, {r['learn_s']:.0f} s)",
                      flush=True)
            learning["sb3_spread"] = spread(sb3_finals)
        ours_finals: dict[str, list[float]] = {}
        if not args.skip_ours:
            r = ours_run(args, PPO_CONFIG, seeds, args.steps, out_dir / "learning" / "ours")
            learning["ours"] = {"wall_s": r["wall_s"], "units": {}}
            for unit, per in r["units"].items():
                learning["ours"]["units"][unit] = {}
                for s, eps in sorted(per.items(), key=lambda kv: int(kv[0])):
                    f, n = final_return(eps, args.steps)
                    learning["ours"]["units"][unit][s] = {"final": f, "episodes_in_window": n,
                                                          "episodes": len(eps)}
                    if f is not None:
                        ours_finals.setdefault(unit, []).append(f)
            learning["ours_spread"] = {u: spread(v) for u, v in ours_finals.items()}

        print(f"LEARNING ({ENV_ID}, {args.steps} steps, seeds {args.seeds}; final = mean "
              f"training-episode return, episodes ending in the last {FINAL_FRACTION:.0%})")

        def show(label: str, per: dict, finals: list[float]) -> None:
            parts = []
            for s, v in per.items():
                f = "n/a" if v["final"] is None else f"{v['final']:.1f}"
                parts.append(f"seed {s}: {f} ({v['episodes_in_window']} ep)")
            sp = spread(finals)
            tail = (f"; mean {sp['mean']:.1f}, min..max {sp['min']:.1f}..{sp['max']:.1f}"
                    if sp else "; no finals")
            print(f"  {label:28s} {', '.join(parts)}{tail}")

        if "sb3" in learning:
            show("SB3 PPO", learning["sb3"], sb3_finals)
        for unit, per in learning.get("ours", {}).get("units", {}).items():
            show(f"cascade-rl {unit}", per, ours_finals.get(unit, []))
        verdicts = {}
        if sb3_finals and ours_finals:
            lo, hi = min(sb3_finals), max(sb3_finals)
            for unit, finals in ours_finals.items():
                m = statistics.fmean(finals)
                inside = [lo <= f <= hi for f in finals]
                sm = statistics.fmean(sb3_finals)
                v = {"mean_within_sb3_range": lo <= m <= hi, "seeds_within_sb3_range": sum(inside),
                     "seeds": len(finals), "mean_minus_sb3_mean": m - sm,
                     # a ratio of returns means something only when both are positive
                     "mean_ratio_to_sb3": m / sm if m > 0 and sm > 0 else None}
                verdicts[unit] = v
                where = ("within" if v["mean_within_sb3_range"]
                         else ("below" if m < lo else "above"))
                print(f"  {unit}: our mean {m:.1f} is {where} SB3's min..max {lo:.1f}..{hi:.1f}; "
                      f"{sum(inside)} of {len(finals)} of our seeds are within it; our mean "
                      f"- SB3's {m - sm:+.1f}"
                      + (f", ratio {v['mean_ratio_to_sb3']:.2f}" if v["mean_ratio_to_sb3"] else ""))
        learning["verdicts"] = verdicts
        summary["learning"] = learning

    summary["loadavg_end"] = loadavg()
    print(f"loadavg at end {loadavg()}")
    if args.json:  # per-episode returns stay in the run folders' episodes.csv
        args.json.write_text(json.dumps(summary, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
