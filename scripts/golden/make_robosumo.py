"""Golden trajectories of the RoboSumo Ant-vs-Ant scene on the Python MuJoCo 3.17.0 bindings.

Writes tests/golden/robosumo_ant_vs_ant.json, which tests/golden_robosumo.rs replays against
src/env/robosumo.rs. The scene is the project's own file (src/env/assets/robosumo_ant_vs_ant.xml),
loaded here by the reference bindings, so this checks our loading and stepping (as the golden
files of the single-agent bodies do) and our reading of RoboSumo's rules: the observation and the
dense terms are computed here with numpy the way RoboSumo's `agents.py` / `sumo.py` compute
them (own qpos, qvel, |clip(cfrc_ext, +-100)| of the own bodies, the opponent's torso qpos[:7]
and |clip(cfrc_ext)| of its torso; control cost -0.1 sum(a^2), move-to-opponent
0.1 max(v . d, 0), push-out -10 exp(-|opp xy|)).

Run from the repository root (Python >= 3.10):

    python3 -m venv /tmp/gym && /tmp/gym/bin/pip install mujoco==3.17.0 numpy
    /tmp/gym/bin/python scripts/golden/make_robosumo.py

Each episode starts from a state drawn here with numpy in RoboSumo's way (torsos at radius 1.15,
opposite, z 1.25, U(-0.1, 0.1) on every qpos, 0.1 N(0,1) on every qvel), stored as
"init_qpos"/"init_qvel" (the Rust env draws its own noise, so the test starts from this state
with `reset_to`). Actions are uniform in [-1.2, 1.2] (some outside the control range, which
MuJoCo clamps while the control cost sees the raw action), rounded to 4 decimals. Dense terms and
torso positions are stored for every step, observations after every 10th. A step is
ctrl <- (a0, a1), 5 x mj_step, mj_rnePostConstraint. Every float is stored as its repr string.
"""

import json
import pathlib

import mujoco
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENE = ROOT / "src" / "env" / "assets" / "robosumo_ant_vs_ant.xml"
OUT = ROOT / "tests" / "golden" / "robosumo_ant_vs_ant.json"
NQ, NV, NBODY, NU = 15, 14, 13, 8
FRAME_SKIP = 5
OBS_EVERY = 10  # observations are stored after steps t with (t + 1) % 10 == 0


def s(xs):
    return [repr(float(x)) for x in np.ravel(xs)]


def obs(d, p):
    o = 1 - p
    forces = lambda rows: np.abs(np.clip(rows, -100.0, 100.0))
    own = slice(1 + p * NBODY, 1 + (p + 1) * NBODY)
    return np.concatenate([
        d.qpos[p * NQ:(p + 1) * NQ],
        d.qvel[p * NV:(p + 1) * NV],
        forces(d.cfrc_ext[own]).ravel(),
        d.qpos[o * NQ:o * NQ + 7],
        forces(d.cfrc_ext[1 + o * NBODY]).ravel(),
    ])


def shaping(action, before, after, opp_after, dt):
    ctrl = -0.1 * np.square(action).sum()
    move_vec = (after - before) / dt
    direction = opp_after - before
    direction = direction / np.linalg.norm(direction)
    move = max(np.sum(move_vec * direction), 0.0) * 0.1
    push = -10.0 * np.exp(-np.linalg.norm(opp_after))
    return [ctrl, move, push]


def episode(m, seed, steps):
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    qpos = d.qpos.copy()
    phi = rng.uniform(0.0, 2.0 * np.pi)
    for p in range(2):
        angle = phi + p * np.pi
        qpos[p * NQ:p * NQ + 3] = [1.15 * np.cos(angle), 1.15 * np.sin(angle), 1.25]
    qpos = qpos + rng.uniform(-0.1, 0.1, size=m.nq)
    qvel = 0.1 * rng.standard_normal(m.nv)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    mujoco.mj_rnePostConstraint(m, d)
    dt = m.opt.timestep * FRAME_SKIP
    rec = {"seed": seed, "init_qpos": s(qpos), "init_qvel": s(qvel),
           "obs0": [s(obs(d, 0)), s(obs(d, 1))], "actions": [], "obs": [], "shaping": [],
           "torso": []}
    for t in range(steps):
        a = np.round(rng.uniform(-1.2, 1.2, size=(2, NU)), 4)
        before = [d.qpos[p * NQ:p * NQ + 2].copy() for p in range(2)]
        d.ctrl[:NU] = a[0]
        d.ctrl[NU:] = a[1]
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(m, d)
        mujoco.mj_rnePostConstraint(m, d)
        after = [d.qpos[p * NQ:p * NQ + 2].copy() for p in range(2)]
        rec["actions"].append(s(a))
        if (t + 1) % OBS_EVERY == 0:
            rec["obs"].append([s(obs(d, 0)), s(obs(d, 1))])
        rec["shaping"].append([s(shaping(a[p], before[p], after[p], after[1 - p], dt))
                               for p in range(2)])
        rec["torso"].append(s(np.concatenate([d.qpos[0:3], d.qpos[NQ:NQ + 3]])))
    rec["final_qpos"] = s(d.qpos)
    rec["final_qvel"] = s(d.qvel)
    return rec


def main():
    m = mujoco.MjModel.from_xml_path(str(SCENE))
    assert (m.nq, m.nv, m.nu, m.nbody) == (2 * NQ, 2 * NV, 2 * NU, 1 + 2 * NBODY)
    data = {"mujoco": mujoco.__version__, "scene": SCENE.name,
            "episodes": [episode(m, seed, 150) for seed in (0, 1, 2)]}
    OUT.write_text(json.dumps(data))
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
