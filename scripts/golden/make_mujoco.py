"""Golden trajectories of Gymnasium's MuJoCo v5 envs and of the thesis' body variants.

Writes tests/golden/mujoco_<id>.json for HalfCheetah-v5, Ant-v5, Walker2d-v5, Humanoid-v5 and
the gym-extensions variants HalfCheetahBigLeg, Walker2dBigLeg, HumanoidSmallLeg and
HumanoidBigLeg, which tests/golden_mujoco.rs replays against src/env/mujoco.rs.

Run from the repository root (Python >= 3.10), with the same wheels the project pins:

    python3 -m venv /tmp/gym
    /tmp/gym/bin/pip install mujoco==3.17.0 gymnasium==1.4.0 imageio packaging
    /tmp/gym/bin/python scripts/golden/make_mujoco.py

Each episode is made with `gymnasium.make(id)` (so Gymnasium's TimeLimit truncates it at 1000
steps) and reset with a seed; the qpos/qvel that Gymnasium's reset noise produced are stored
("init_qpos", "init_qvel"), because the Rust port draws its reset noise from its own random
stream (not numpy's) and so sets the same start state instead. Actions come from a seeded
numpy generator, uniform in the control range times a factor (1.2 sends some outside the
range, where MuJoCo clamps the control but the control cost sees the raw action), rounded to 4
decimals (to keep the files small), and are passed and stored as float64 values: Gymnasium computes the control cost in float32 when it is handed a
float32 array (NEP 50), which the f64 Rust port does not model.

"changes" set the gravity (`model.opt.gravity[2]`) before the action of the given step. An
episode runs until it terminates or is truncated, or for at most "max_steps" steps, and then
"extra" more steps (Gymnasium keeps simulating after termination). Rewards and flags are
stored for every step; observations for every step where "obs_every" is 1, else only after
steps t with (t + 1) % obs_every == 0 and after the last step. "final_qpos"/"final_qvel" are the
state after the last step, which the Rust test compares bit for bit.

The variants follow gym-extensions' ModifiedSizeEnvFactory: parse the model XML with
ElementTree, multiply every number in the `size` attribute of each named geom by the scale,
write the numbers back with Python's str(), save to a temporary file, and load that file
(here as the `xml_file` of the Gymnasium v5 env).

Every float is stored as a string (Python's repr, the shortest round trip); Rust parses them
with `str::parse`, which is correctly rounded, so no value moves on the way. The flags are
strings with one "0"/"1" character per step.
"""

import json
import os
import pathlib
import tempfile
import xml.etree.ElementTree as ET

import gymnasium as gym
import mujoco
import numpy as np

OUT = pathlib.Path(__file__).resolve().parents[2] / "tests" / "golden"
ASSETS = pathlib.Path(gym.__file__).parent / "envs" / "mujoco" / "assets"

# id -> (Gymnasium id, model file, geoms to scale, scale)
VARIANTS = {
    "HalfCheetahBigLeg": ("HalfCheetah-v5", "half_cheetah.xml", ["fshin", "bshin"], 1.25),
    "Walker2dBigLeg": ("Walker2d-v5", "walker2d_v5.xml", ["leg_geom", "leg_left_geom"], 1.25),
    "HumanoidSmallLeg": ("Humanoid-v5", "humanoid.xml", ["right_shin1", "left_shin1"], 0.75),
    "HumanoidBigLeg": ("Humanoid-v5", "humanoid.xml", ["right_shin1", "left_shin1"], 1.25),
}


def f64(x):
    return repr(float(x))


def f64s(a):
    return [f64(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def scaled_model(xml, geoms, scale):
    """gym-extensions' edit, written to a temporary file; returns its path."""
    tree = ET.parse(ASSETS / xml)
    for name in geoms:
        geom = tree.find(".//geom[@name='%s']" % name)
        sizes = [float(x) for x in geom.attrib["size"].split(" ")]
        geom.attrib["size"] = " ".join([str(x * scale) for x in sizes])
    fd, path = tempfile.mkstemp(suffix=".xml", text=True)
    os.close(fd)
    tree.write(path)
    return path


def episode(make, name, seed, action_seed, factor, max_steps, obs_every=1, changes=(), extra=0):
    env = make()
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    lo, hi = u.model.actuator_ctrlrange.T.copy()
    rng = np.random.default_rng(action_seed)
    ep = {
        "name": name,
        "seed": seed,
        "init_qpos": f64s(u.data.qpos),
        "init_qvel": f64s(u.data.qvel),
        "obs0": f64s(obs),
        "changes": [{"step": s, "param": p, "value": f64(v)} for s, p, v in changes],
        "obs_every": obs_every,
        "actions": [],
        "obs": [],
        "obs_steps": [],
        "reward": [],
        "terminated": "",
        "truncated": "",
    }
    by_step = {s: (p, v) for s, p, v in changes}
    t, left = 0, None
    while left is None or left > 0:
        if t in by_step:
            p, v = by_step[t]
            assert p == "gravity"
            u.model.opt.gravity[2] = v
        a = np.round(rng.uniform(lo, hi) * factor, 4)
        obs, r, term, trunc, _ = env.step(np.asarray(a, dtype=np.float64))
        done = term or trunc or t + 1 >= max_steps
        last = left is not None and left == 1 or (done and extra == 0 and left is None)
        ep["actions"].append(f64s(a))
        if obs_every == 1 or (t + 1) % obs_every == 0 or last:
            ep["obs"].append(f64s(obs))
            ep["obs_steps"].append(t)
        ep["reward"].append(f64(r))
        ep["terminated"] += "01"[bool(term)]
        ep["truncated"] += "01"[bool(trunc)]
        t += 1
        if left is not None:
            left -= 1
        elif done:
            left = extra
    ep["final_qpos"] = f64s(u.data.qpos)
    ep["final_qvel"] = f64s(u.data.qvel)
    env.close()
    return ep


def make_file(name, make, episodes, extra_header):
    data = {
        "generator": "scripts/golden/make_mujoco.py",
        "env": name,
        "gymnasium": gym.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    } | extra_header
    data["episodes"] = [episode(make, *args, **kw) for args, kw in episodes]
    path = OUT / f"mujoco_{name}.json"
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    lens = [len(e["actions"]) for e in data["episodes"]]
    print(f"{path.name}: {len(lens)} episodes, lengths {lens}, {path.stat().st_size} bytes")


def gravity_ramp(start):
    return [(start, "gravity", -7.0), (start + 30, "gravity", -17.0), (start + 60, "gravity", -9.81)]


def main():
    assert gym.__version__ == "1.4.0", f"need gymnasium 1.4.0, have {gym.__version__}"
    assert mujoco.__version__ == "3.17.0", f"need mujoco 3.17.0, have {mujoco.__version__}"
    OUT.mkdir(parents=True, exist_ok=True)

    # The bodies: one random episode with every observation, one with actions beyond the
    # control range and gravity changes, and one that runs into the 1000-step limit
    # (Walker2d and Humanoid only stay healthy that long without gravity).
    E = lambda *a, **k: (a, k)  # noqa: E731
    bodies = {
        "HalfCheetah-v5": [
            E("uniform actions", 0, 10, 1.0, 150),
            E("actions x1.2, gravity -7 -> -17 -> -9.81", 1, 11, 1.2, 120, changes=gravity_ramp(10)),
            E("uniform actions to the time limit", 2, 12, 1.0, 2000, obs_every=100),
        ],
        "Ant-v5": [
            E("uniform actions", 0, 10, 1.0, 150, extra=3),
            E("actions x1.2, gravity -7 -> -17 -> -9.81", 1, 11, 1.2, 120, changes=gravity_ramp(10), extra=3),
            E("small actions (x0.1) to the time limit", 2, 12, 0.1, 2000, obs_every=100),
        ],
        "Walker2d-v5": [
            E("uniform actions, 3 steps past termination", 0, 10, 1.0, 150, extra=3),
            E("actions x1.2, gravity -7 -> -17 -> -9.81", 1, 11, 1.2, 120, changes=gravity_ramp(5), extra=3),
            E("no gravity, no action, to the time limit", 2, 12, 0.0, 2000, obs_every=100, changes=[(0, "gravity", 0.0)]),
        ],
        "Humanoid-v5": [
            E("uniform actions, 3 steps past termination", 0, 10, 1.0, 150, extra=3),
            E("actions x1.2, gravity -7 -> -17 -> -9.81", 1, 11, 1.2, 120, changes=gravity_ramp(3), extra=3),
            E("no gravity, uniform actions, to the time limit", 2, 12, 1.0, 2000, obs_every=100, changes=[(0, "gravity", 0.0)]),
        ],
    }
    for env_id, episodes in bodies.items():
        make_file(env_id, lambda env_id=env_id: gym.make(env_id), episodes, {})

    for name, (env_id, xml, geoms, scale) in VARIANTS.items():
        path = scaled_model(xml, geoms, scale)
        try:
            make = lambda env_id=env_id, path=path: gym.make(env_id, xml_file=path)  # noqa: E731
            episodes = [
                E("uniform actions, 3 steps past termination", 0, 20, 1.0, 150, extra=3),
                E("actions x1.2, gravity -7 -> -17 -> -9.81", 1, 21, 1.2, 100, changes=gravity_ramp(3), extra=3),
            ]
            header = {"base": env_id, "model": xml, "geoms": geoms, "size_scale": f64(scale)}
            make_file(name, make, episodes, header)
        finally:
            os.remove(path)


if __name__ == "__main__":
    main()
