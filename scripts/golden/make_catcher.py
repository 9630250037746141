"""Golden trajectories of the PyGame Learning Environment's (PLE) Catcher.

Writes tests/golden/catcher.json, which tests/golden_envs.rs replays against the Rust port in
src/env/catcher.rs.

PLE is not on PyPI: install it from its repository (ntasfi/PyGame-Learning-Environment on
GitHub; `pip install -e .` in a checkout) together with `pygame` (2.x: the data were made
with pygame 2.6.1, whose Rects round float coordinates half away from zero; pygame 1.x
reportedly truncated, which would change the game). Only `ple/ple.py` and `ple/games/catcher.py` (with the base
`PyGameWrapper` and `percent_round_int`) are exercised. Run headless from the repository root:

    SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy python scripts/golden/make_catcher.py

The committed tests/golden/catcher.json was made with PLE's master-branch `ple/ple.py`,
`ple/games/catcher.py`, `ple/games/base/pygamewrapper.py` and `ple/games/utils/__init__.py`
(the logic of what is used unchanged; docstrings, rendering helpers and the Doom branch
dropped; `ple/games/__init__.py` cut down to import Catcher only)
on PYTHONPATH, with pygame 2.6.1 and numpy 2.4.6 on Python 3.11.

Set-up per episode: `PLE(Catcher(64, 64), fps=30, force_fps=True, display_screen=False)`
(PLE's defaults: one game frame of 1000/30 ms per `act`), then a fixed initial state is forced
(paddle centre and velocity, fruit centre); the game has PLE's default of 3 lives, or 1 as in
the thesis author's script (`Catcher(init_lives=1)`), stored as "init_lives". Fruit spawns
come from PLE's numpy RandomState, which the Rust port does not reproduce: the file marks the
steps on which the fruit respawned ("spawn"), and the Rust test checks its own spawn is a legal
one and then moves its fruit to PLE's. Actions are index 0 (left) or 1 (right) of PLE's action set, drawn from a
seeded numpy generator (pure noise, or chasing the fruit with noise) and stored in the file.
Episodes end when the game is over ("terminated") or, as in the thesis, after 500 steps
("truncated", applied here since PLE has no time limit); some continue a few steps past game
over, where PLE pays 0 and nothing moves.

Positions are stored as JSON integers and the paddle velocity and rewards as strings (Python's
repr, parsed exactly by Rust's `str::parse`). Per-step flags are strings with one character
per step: "terminated", "truncated" and "spawn" ("0"/"1") and "lives" (a digit).
"""

import json
import pathlib

import numpy as np
import pygame
from ple import PLE
from ple.games.catcher import Catcher

OUT = pathlib.Path(__file__).resolve().parents[2] / "tests" / "golden"
MAX_STEPS = 500


def state_strs(game):
    s = game.getGameState()
    return [
        int(s["player_x"]),
        repr(float(s["player_vel"])),
        int(s["fruit_x"]),
        int(s["fruit_y"]),
    ]


def episode(name, loss, init, policy, rng, extra=0, lives=3):
    game = Catcher(width=64, height=64, init_lives=lives)
    p = PLE(
        game,
        fps=30,
        force_fps=True,
        display_screen=False,
        reward_values={"loss": loss},
        rng=int(rng.integers(1 << 31)),
    )
    p.reset_game()
    px, vel, fx, fy = init
    game.player.rect.center = (px, game.player.rect.center[1])
    game.player.vel = vel
    game.fruit.rect.center = (fx, fy)
    spawned = [False]
    reset = game.fruit.reset

    def reset_and_mark():
        spawned[0] = True
        reset()

    game.fruit.reset = reset_and_mark
    actions = p.getActionSet()  # [K_a (left), K_d (right), None (noop)]
    ep = {
        "name": name,
        "loss_reward": repr(float(loss)),
        "init_lives": lives,
        "init_state": state_strs(game),
        "actions": [],
        "obs": [],
        "reward": [],
        "lives": "",
        "spawn": "",
        "terminated": "",
        "truncated": "",
    }
    t, left = 0, None
    while left is None or left > 0:
        a = policy(game.getGameState(), rng)
        spawned[0] = False
        r = p.act(actions[a])
        term = p.game_over()
        trunc = t + 1 == MAX_STEPS and not term
        ep["actions"].append(a)
        ep["obs"].append(state_strs(game))
        ep["reward"].append(repr(float(r)))
        ep["lives"] += str(game.lives)
        ep["spawn"] += "01"[spawned[0]]
        ep["terminated"] += "01"[bool(term)]
        ep["truncated"] += "01"[bool(trunc)]
        t += 1
        if left is not None:
            left -= 1
        elif term or trunc:
            left = extra
    return ep


def random_policy(s, rng):
    return int(rng.integers(2))


def right_biased(s, rng):
    return int(rng.random() < 0.8)


def chaser(eps):
    def policy(s, rng):
        a = 0 if s["fruit_x"] < s["player_x"] else 1
        if rng.random() < eps:
            a = int(rng.integers(2))
        return a

    return policy


def main():
    rng = np.random.default_rng(5)
    episodes = [
        episode("random", 0.0, (26, 0.0, 32, -12), random_policy, rng, extra=2),
        episode("random, PLE's loss reward -5", -5.0, (26, 0.0, 8, -28), random_policy, rng),
        episode("right-biased from the right wall", 0.0, (50, 3.0, 52, -4), right_biased, rng),
        episode("chasing with 25% noise", 0.0, (10, -2.5, 44, -20), chaser(0.25), rng),
        episode("chasing", 0.0, (26, 0.0, 20, -8), chaser(0.0), rng),
        # The thesis author's Catcher(init_lives=1): the first miss ends the game.
        episode("random, one life", 0.0, (26, 0.0, 32, -12), random_policy, rng, extra=2, lives=1),
        episode("chasing with 50% noise, one life, PLE's loss reward -5", -5.0, (10, -2.5, 44, -20),
                chaser(0.5), rng, lives=1),
    ]
    data = {
        "generator": "scripts/golden/make_catcher.py",
        "env": "PLE Catcher 64x64",
        "pygame": pygame.version.ver,
        "numpy": np.__version__,
        "episodes": episodes,
    }
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "catcher.json"
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    for e in episodes:
        total = sum(float(r) for r in e["reward"])
        print(f"{e['name']}: {len(e['actions'])} steps, reward {total}, "
              f"terminated {e['terminated'][-1]}, truncated {e['truncated'][-1]}")
    print(f"{path}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
