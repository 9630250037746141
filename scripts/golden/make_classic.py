"""Golden trajectories of Gymnasium's CartPole-v1, CartPoleLong and Pendulum-v1.

Writes tests/golden/cartpole_v1.json, tests/golden/cartpole_long.json and
tests/golden/pendulum_v1.json, which tests/golden_envs.rs replays against the Rust ports in
src/env/cart_pole.rs and src/env/pendulum.rs.

Run from the repository root (needs Python >= 3.10):

    python3 -m venv /tmp/gym && /tmp/gym/bin/pip install gymnasium==1.4.0
    /tmp/gym/bin/python scripts/golden/make_classic.py

Each episode is made with `gymnasium.make(...)` (so Gymnasium's own TimeLimit truncates it),
reset, then forced into a fixed initial state through `env.unwrapped` (we cannot reproduce
numpy's random stream, so the Rust test sets the same state instead). Actions come from a
seeded numpy generator (pure noise, or a simple controller with noise) and are stored in the
file, so the Rust side replays exactly the same sequence.
Some episodes change a dynamics parameter mid-episode ("changes": applied before the action of
that step), to check the setters. "final_state" is the reference's f64 state after the last
step, which the Rust test compares bit for bit.

Every float is stored as a string: f64 values as Python's repr (shortest round trip), float32
observations as numpy's shortest float32 repr. Rust parses them with `str::parse`, which is
correctly rounded, so no value moves on the way. The per-step flags "terminated" and
"truncated" are strings with one "0"/"1" character per step.

Pendulum actions are passed as float64 arrays: with float32 actions numpy 2 computes u**2 and
3/(m l^2) * u in float32 (NEP 50), which the f64 Rust port does not model.
"""

import json
import math
import pathlib
import warnings

import gymnasium as gym
import numpy as np

OUT = pathlib.Path(__file__).resolve().parents[2] / "tests" / "golden"


def f64(x):
    """Exact f64 as text."""
    return repr(float(x))


def f32s(a):
    """A float32 array as exact text values."""
    return [str(np.float32(v)) for v in np.asarray(a, dtype=np.float32)]


def header(env_id):
    return {
        "generator": "scripts/golden/make_classic.py",
        "env": env_id,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
    }


# ---------------------------------------------------------------- CartPole


def cartpole_set(env, name, value):
    """Change a CartPole knob, keeping the derived quantities consistent (as the Rust port
    recomputes them every step; Gymnasium computes them once in __init__)."""
    u = env.unwrapped
    setattr(u, name, value)
    u.total_mass = u.masspole + u.masscart
    u.polemass_length = u.masspole * u.length


def cartpole_episode(name, init_state, policy, rng, half_length, changes=(), extra=0):
    """One episode from `init_state` until done, then `extra` more steps (after termination
    Gymnasium only warns and pays 0)."""
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    cartpole_set(env, "length", half_length)
    env.unwrapped.state = np.array(init_state, dtype=np.float64)
    obs = np.array(env.unwrapped.state, dtype=np.float32)
    ep = {
        "name": name,
        "half_length": f64(half_length),
        "init_state": [f64(v) for v in init_state],
        "obs0": f32s(obs),
        "changes": [{"step": s, "param": p, "value": f64(v)} for s, p, v in changes],
        "actions": [],
        "obs": [],
        "reward": [],
        "terminated": "",
        "truncated": "",
    }
    by_step = {s: (p, v) for s, p, v in changes}
    t, left = 0, None
    while left is None or left > 0:
        if t in by_step:
            cartpole_set(env, *by_step[t])
        a = policy(obs, rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, r, term, trunc, _ = env.step(a)
        ep["actions"].append(int(a))
        ep["obs"].append(f32s(obs))
        ep["reward"].append(f64(r))
        ep["terminated"] += "01"[bool(term)]
        ep["truncated"] += "01"[bool(trunc)]
        t += 1
        if left is not None:
            left -= 1
        elif term or trunc:
            left = extra
    ep["final_state"] = [f64(v) for v in env.unwrapped.state]
    env.close()
    return ep


def random_policy(obs, rng):
    return int(rng.integers(2))


def balancing_policy(obs, rng, eps=0.1):
    """A linear controller that keeps the pole up, with eps random actions."""
    x, x_dot, theta, theta_dot = (float(v) for v in obs)
    a = int(0.05 * x + 0.1 * x_dot + theta + 0.5 * theta_dot > 0)
    if rng.random() < eps:
        a = int(rng.integers(2))
    return a


def make_cartpole(path, env_id, half_length, seed):
    rng = np.random.default_rng(seed)
    starts = [list(rng.uniform(-0.05, 0.05, 4)) for _ in range(4)]
    episodes = [
        cartpole_episode("random", starts[0], random_policy, rng, half_length),
        cartpole_episode("random", starts[1], random_policy, rng, half_length),
        cartpole_episode(
            "random, then 3 steps past termination",
            starts[2],
            random_policy,
            rng,
            half_length,
            extra=3,
        ),
        cartpole_episode(
            "wide start", [0.3, -0.4, 0.15, 0.2], random_policy, rng, half_length
        ),
        cartpole_episode(
            "balanced until truncation, knobs changed mid-episode",
            starts[3],
            balancing_policy,
            rng,
            half_length,
            changes=[
                (100, "gravity", 11.0),
                (200, "masspole", 0.15),
                (300, "force_mag", 8.0),
                (400, "length", half_length * 0.75),
            ],
        ),
    ]
    data = header(env_id) | {"episodes": episodes}
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    return data


# ---------------------------------------------------------------- Pendulum


def pendulum_episode(name, g, init_state, policy, rng, changes=()):
    env = gym.make("Pendulum-v1", g=g)
    env.reset(seed=0)
    env.unwrapped.state = np.array(init_state, dtype=np.float64)
    obs = env.unwrapped._get_obs()
    ep = {
        "name": name,
        "g": f64(g),
        "init_state": [f64(v) for v in init_state],
        "obs0": f32s(obs),
        "changes": [{"step": s, "param": p, "value": f64(v)} for s, p, v in changes],
        "actions": [],
        "obs": [],
        "reward": [],
        "terminated": "",
        "truncated": "",
    }
    by_step = {s: (p, v) for s, p, v in changes}
    t = 0
    while True:
        if t in by_step:
            p, v = by_step[t]
            setattr(env.unwrapped, p, v)
        th, thdot = env.unwrapped.state
        u = float(policy(th, thdot, rng))
        obs, r, term, trunc, _ = env.step(np.array([u], dtype=np.float64))
        ep["actions"].append(f64(u))
        ep["obs"].append(f32s(obs))
        ep["reward"].append(f64(r))
        ep["terminated"] += "01"[bool(term)]
        ep["truncated"] += "01"[bool(trunc)]
        t += 1
        if term or trunc:
            break
    ep["final_state"] = [f64(v) for v in env.unwrapped.state]
    env.close()
    return ep


def random_torque(th, thdot, rng):
    """Uniform in [-3, 3]: a third of the time outside the torque limits (clipping)."""
    return rng.uniform(-3.0, 3.0)


def pump(th, thdot, rng):
    """Bang-bang energy pumping: swings up and then spins, so the speed limit is hit and the
    angle grows without bound (exercising the angle normalisation)."""
    return 2.5 if thdot >= 0 else -2.5


def make_pendulum(path, seed):
    rng = np.random.default_rng(seed)
    starts = [
        [rng.uniform(-math.pi, math.pi), rng.uniform(-1.0, 1.0)] for _ in range(3)
    ]
    episodes = [
        pendulum_episode("random torque, g = 10", 10.0, starts[0], random_torque, rng),
        pendulum_episode("pumping from hanging, g = 10", 10.0, [math.pi, 0.0], pump, rng),
        pendulum_episode("random torque, g = 7", 7.0, starts[1], random_torque, rng),
        pendulum_episode("pumping, g = 12.5", 12.5, starts[2], pump, rng),
        pendulum_episode(
            "random torque, g = 10 -> 7 -> 12.5 mid-episode",
            10.0,
            [0.5, -0.3],
            random_torque,
            rng,
            changes=[(70, "g", 7.0), (140, "g", 12.5)],
        ),
    ]
    data = header("Pendulum-v1") | {"episodes": episodes}
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    return data


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    assert gym.__version__ == "1.4.0", f"need gymnasium 1.4.0, have {gym.__version__}"
    for name, data in [
        ("cartpole_v1.json", make_cartpole(OUT / "cartpole_v1.json", "CartPole-v1", 0.5, 1)),
        (
            "cartpole_long.json",
            make_cartpole(OUT / "cartpole_long.json", "CartPoleLong", 1.0, 2),
        ),
        ("pendulum_v1.json", make_pendulum(OUT / "pendulum_v1.json", 3)),
    ]:
        lens = [len(e["actions"]) for e in data["episodes"]]
        print(f"{name}: {len(lens)} episodes, lengths {lens}, "
              f"{(OUT / name).stat().st_size} bytes")


if __name__ == "__main__":
    main()
