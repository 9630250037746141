#!/usr/bin/env python3
"""Time the soft Q-learning agent of thesis §3.3.2-3.3.3 in Rust (cascade-rl) and in
PyTorch, on this machine, in one run, and print the ratios.

The PyTorch side implements the same loops as `benches/soft_q.rs`:

- act:         CartPole-v1 step + batch-1 forward of the 4-400-200-2 Q network with task
               gains and biases (eq. 3.13) + a draw from the soft policy softmax(Q/alpha);
- update:      one single-sample soft Q-learning update: target-network forwards of s' and s,
               soft value alpha*logsumexp(Q'/alpha), y = r + gamma(1-d)V, targets = Q_target(s)
               with entry a replaced by y, loss 1/2 sum (Q(s,.)-targets)^2, backward, Adam
               (PyTorch's fused CPU Adam over weights + gains/biases), soft target update
               (torch._foreach_lerp_);
- chain_step:  one Euler step of a 30-variable Benna-Fusi chain over the 82,000 shared
               weights, vectorised over the chain (a handful of large tensor ops);
- online_step: the online agent of §3.3.3 (4-100-50-2): act + env step + one update
               (+ a chain step over 5,500 weights for Benna-Fusi).

Usage:  python3 bench/compare_pytorch.py [--threads N] [--json out.json] [--skip-rust]
(PyTorch: `pip install torch`; the Rust side runs `cargo bench --bench soft_q`.)
"""

import argparse
import json
import math
import os
import random
import re
import subprocess
import sys
import time

import torch
import torch.nn as nn


# --- CartPole-v1, Gymnasium's equations (explicit Euler) ------------------------------------
class CartPole:
    def __init__(self, seed=0):
        self.rng = random.Random(seed)
        self.state = None
        self.t = 0

    def reset(self):
        self.state = [self.rng.uniform(-0.05, 0.05) for _ in range(4)]
        self.t = 0
        return list(self.state)

    def step(self, action):
        x, x_dot, th, th_dot = self.state
        force = 10.0 if action == 1 else -10.0
        cos, sin = math.cos(th), math.sin(th)
        total_mass, pml = 1.1, 0.05
        temp = (force + pml * th_dot * th_dot * sin) / total_mass
        th_acc = (9.8 * sin - cos * temp) / (0.5 * (4.0 / 3.0 - 0.1 * cos * cos / total_mass))
        x_acc = temp - pml * th_acc * cos / total_mass
        x, x_dot = x + 0.02 * x_dot, x_dot + 0.02 * x_acc
        th, th_dot = th + 0.02 * th_dot, th_dot + 0.02 * th_acc
        self.state = [x, x_dot, th, th_dot]
        self.t += 1
        terminated = x < -2.4 or x > 2.4 or th < -12 * 2 * math.pi / 360 or th > 12 * 2 * math.pi / 360
        truncated = self.t >= 500 and not terminated
        return list(self.state), 1.0, terminated, truncated


# --- Q network with task gains and biases (eq. 3.13) ----------------------------------------
class QNet(nn.Module):
    def __init__(self, sizes, n_tasks):
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b, bias=False) for a, b in zip(sizes, sizes[1:]))
        self.gains = nn.ParameterList(
            nn.Parameter(torch.ones(n_tasks, b)) for b in sizes[1:])
        self.biases = nn.ParameterList(
            nn.Parameter(torch.zeros(n_tasks, b).uniform_(-1 / math.sqrt(a), 1 / math.sqrt(a)))
            for a, b in zip(sizes, sizes[1:]))

    def forward(self, x, task):
        # Batch 1: y = g * (b + W x) as one addmv and one mul per layer.
        last = len(self.layers) - 1
        for i, lin in enumerate(self.layers):
            x = self.gains[i][task] * torch.addmv(self.biases[i][task], lin.weight, x)
            if i < last:
                x = torch.relu(x)
        return x


class Agent:
    def __init__(self, sizes, n_tasks=2, lr=1e-3, alpha=0.01, gamma=0.95, tau=0.01,
                 chain=None, replay=2000, target_per_episode=False):
        self.q = QNet(sizes, n_tasks)
        self.target = QNet(sizes, n_tasks)
        self.target.load_state_dict(self.q.state_dict())
        for p in self.target.parameters():
            p.requires_grad_(False)
        # The fastest of PyTorch's CPU Adam implementations here (fused > foreach > for-loop).
        self.opt = torch.optim.Adam(self.q.parameters(), lr=lr, betas=(0.9, 0.999), fused=True)
        self.alpha, self.gamma, self.tau, self.task = alpha, gamma, tau, 0
        # The thesis author's schedule: the target moves once per episode, not per update.
        self.target_per_episode = target_per_episode
        self.replay, self.capacity = [], replay
        self.q_params = list(self.q.parameters())
        self.t_params = list(self.target.parameters())
        # Benna-Fusi: every parameter (weights, gains, biases) is a chain.
        self.weights = self.q_params
        self.chain = None
        if chain is not None:
            n, g12, dt = chain
            self.chain = BennaFusiChain(sum(w.numel() for w in self.weights), n, g12, dt)

    def act(self, obs):
        with torch.no_grad():
            q = self.q(torch.tensor(obs, dtype=torch.float32), self.task).tolist()
        # The soft policy's draw in Python (cheaper than softmax + multinomial for 2 actions).
        m = max(q)
        w = [math.exp((v - m) / self.alpha) for v in q]
        u = random.random() * sum(w)
        for a, wa in enumerate(w):
            if u < wa:
                return a
            u -= wa
        return len(w) - 1

    def observe(self, s, a, r, s2, done):
        if len(self.replay) >= self.capacity:
            self.replay.pop(0)
        self.replay.append((s, a, r, s2, done))

    def update(self, sample):
        s, a, r, s2, d = sample
        st = torch.tensor(s, dtype=torch.float32)
        with torch.no_grad():
            qn = self.target(torch.tensor(s2, dtype=torch.float32), self.task)
            v = self.alpha * torch.logsumexp(qn / self.alpha, dim=0)
            targets = self.target(st, self.task)
            targets[a] = r + self.gamma * (1.0 - d) * v
        q = self.q(st, self.task)
        loss = 0.5 * ((q - targets) ** 2).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        if not self.target_per_episode:
            self.move_target()
        return loss.item()

    def move_target(self):
        with torch.no_grad():
            torch._foreach_lerp_(self.t_params, self.q_params, self.tau)

    def train_batch(self, k=64):
        for sample in random.sample(self.replay, k):
            self.update(sample)
        if self.target_per_episode:
            self.move_target()


class BennaFusiChain:
    """u_1 (the weights, flattened) .. u_N; C_k = 2^(k-1), g_k = g12 2^-(k-1), leak."""

    def __init__(self, length, n, g12, dt):
        # u[0] = u_1 (copied in and out), u[1:n] = hidden u_2..u_N, u[n] = 0 (the leak).
        self.u = torch.zeros(n + 1, length)
        self.u[1:n] = torch.randn(n - 1, length) * 0.01
        k = torch.arange(n, dtype=torch.float32)
        self.dt_c = (dt / 2.0 ** k)[:, None]
        self.g = (g12 * 0.5 ** k)[:, None]
        self.flow = torch.zeros(n + 1, length)   # flow[k+1] = g_k (u_k - u_(k+1)); flow[0] = 0
        self.n = n

    def step(self, u1):
        n, u, f = self.n, self.u, self.flow
        with torch.no_grad():
            u[0].copy_(u1)
            torch.sub(u[:n], u[1:], out=f[1:])
            f[1:].mul_(self.g)
            # u_k += dt/C_k (inflow - outflow), all k at once, in place.
            u[:n].addcmul_(self.dt_c, f[:n] - f[1:])
            u1.copy_(u[0])

    def step_weights(self, weights):
        flat = torch.cat([w.detach().reshape(-1) for w in weights])
        self.step(flat)
        with torch.no_grad():
            i = 0
            for w in weights:
                w.copy_(flat[i:i + w.numel()].view_as(w))
                i += w.numel()


def timeit(fn, min_seconds=3.0, warmup=0.5):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < warmup:
        fn()
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        el = time.perf_counter() - t0
        if el >= min_seconds:
            return el / n


def filled(agent, n=2000, seed=1):
    env = CartPole(seed)
    obs = env.reset()
    for i in range(n):
        a = i % 2
        s2, r, term, trunc = env.step(a)
        agent.observe(obs, a, r, s2, float(term))
        obs = env.reset() if term or trunc else s2
    return agent


def torch_results(seconds):
    res = {}
    agent = filled(Agent([4, 400, 200, 2]))
    env = CartPole(2)
    state = {"obs": env.reset()}

    def act_step():
        a = agent.act(state["obs"])
        s2, r, term, trunc = env.step(a)
        state["obs"] = env.reset() if term or trunc else s2

    res["act"] = timeit(act_step, seconds)
    res["update"] = timeit(lambda: agent.train_batch(64), seconds) / 64
    per_episode = filled(Agent([4, 400, 200, 2], target_per_episode=True))
    res["update_target_per_episode"] = timeit(lambda: per_episode.train_batch(64), seconds) / 64
    chain = BennaFusiChain(82000, 30, 0.001625, 64.0)
    u1 = torch.zeros(82000)
    res["chain_step_400_200"] = timeit(lambda: chain.step(u1), seconds)
    chain_small = BennaFusiChain(5500, 30, 0.01, 1.0)
    u1s = torch.zeros(5500)
    res["chain_step_100_50"] = timeit(lambda: chain_small.step(u1s), seconds)
    for name, ch in [("online_control", None), ("online_bf", (30, 0.01, 1.0))]:
        ag = Agent([4, 100, 50, 2], n_tasks=1, chain=ch, replay=1)
        env2 = CartPole(3)
        st = {"obs": env2.reset()}

        def online():
            a = ag.act(st["obs"])
            s2, r, term, trunc = env2.step(a)
            ag.observe(st["obs"], a, r, s2, float(term))
            ag.update(ag.replay[-1])
            if ag.chain is not None:
                ag.chain.step_weights(ag.weights)
            st["obs"] = env2.reset() if term or trunc else s2

        res[name] = timeit(online, seconds)
    return res


RUST_NAMES = {
    "soft_q_act/cartpole_400-200": ("act", 1),
    "soft_q_update/control_400-200": ("update", 64),
    "soft_q_update/benna_fusi_400-200": ("update_bf", 64),
    "soft_q_update/control_400-200_target_per_episode": ("update_target_per_episode", 64),
    "soft_q_update/benna_fusi_400-200_target_per_episode": ("update_bf_target_per_episode", 64),
    "bf_chain_step/30var_400-200_82000params": ("chain_step_400_200", 1),
    "bf_chain_step/30var_100-50_5500params": ("chain_step_100_50", 1),
    "soft_q_online_step/control_100-50": ("online_control", 1),
    "soft_q_online_step/benna_fusi_100-50": ("online_bf", 1),
}


def rust_results(seconds):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cmd = ["cargo", "bench", "--bench", "soft_q", "--", "--warm-up-time", "1",
           "--measurement-time", str(int(seconds)), "--output-format", "bencher"]
    out = subprocess.run(cmd, cwd=root, capture_output=True, text=True, check=True).stdout
    res = {}
    for line in out.splitlines():
        m = re.match(r"test (\S+) \.\.\. bench:\s+([\d,]+) ns/iter", line)
        if m and m.group(1) in RUST_NAMES:
            key, per = RUST_NAMES[m.group(1)]
            res[key] = int(m.group(2).replace(",", "")) * 1e-9 / per
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one run per core)")
    ap.add_argument("--seconds", type=float, default=5.0, help="measurement time per loop")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--skip-rust", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    random.seed(0)
    torch.manual_seed(0)
    rust = {} if args.skip_rust else rust_results(args.seconds)
    pt = torch_results(args.seconds)
    # The Fig 3.4 loop, derived from the measured times above (not timed on its own): one
    # 500-step Cart-Pole episode of acting, then the 64 single-sample updates that end it,
    # for Benna-Fusi with the chain's one Euler step (Rust's update_bf includes it per 64).
    # `suffix` "_target_per_episode": the thesis author's target schedule (the multi-task
    # figure configs), one soft target update per episode instead of per update.
    def episode(res, bf, suffix=""):
        if not all(k in res for k in ("act", "update" + suffix, "chain_step_400_200")):
            return None
        if bf:
            own = "update_bf" + suffix
            upd = 64 * res[own] if own in res else 64 * res["update" + suffix] + res["chain_step_400_200"]
        else:
            upd = 64 * res["update" + suffix]
        return 500 * res["act"] + upd
    for res in (rust, pt):
        for key, bf, suffix in (("episode_control", False, ""), ("episode_bf", True, ""),
                                ("episode_control_tpe", False, "_target_per_episode"),
                                ("episode_bf_tpe", True, "_target_per_episode")):
            t = episode(res, bf, suffix)
            if t is not None:
                res[key] = t
    rows = [
        ("act", "acting loop, CartPole, 400-200, batch-1 forward", "env steps/s"),
        ("update", "single-sample update, 400-200", "updates/s"),
        ("chain_step_400_200", "BF chain step, 30 vars x 82,000 weights", "steps/s"),
        ("chain_step_100_50", "BF chain step, 30 vars x 5,500 weights", "steps/s"),
        ("online_control", "online agent step (act+env+update), 100-50", "steps/s"),
        ("online_bf", "online BF agent step (+ chain step), 100-50", "steps/s"),
        ("episode_control", "Fig 3.4 episode, 500 steps + 64 updates (derived)", "episodes/s"),
        ("episode_bf", "  the same, Benna-Fusi (+ 1 chain step) (derived)", "episodes/s"),
        ("update_target_per_episode", "single-sample update, target moved per episode", "updates/s"),
        ("episode_control_tpe", "Fig 3.4 episode, target per episode (derived)", "episodes/s"),
        ("episode_bf_tpe", "  the same, Benna-Fusi (derived)", "episodes/s"),
    ]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); "
          f"python {sys.version.split()[0]}")
    print(f"{'loop':<48} {'Rust /s':>12} {'PyTorch /s':>12} {'ratio':>8}")
    table = []
    rate = lambda t: f"{1 / t:>12.0f}" if t and 1 / t >= 100 else f"{1 / t if t else float('nan'):>12.2f}"
    for key, what, unit in rows:
        r, p = rust.get(key), pt.get(key)
        ratio = (p / r) if r and p else None
        table.append({"loop": key, "what": what, "unit": unit,
                      "rust_per_s": 1 / r if r else None, "pytorch_per_s": 1 / p if p else None,
                      "ratio": ratio})
        print(f"{what:<48} {rate(r)} {rate(p)} {ratio if ratio else float('nan'):>7.1f}x")
    if "update_bf" in rust:
        print(f"(Rust BF update incl. one chain step per 64 updates: {1 / rust['update_bf']:.0f} updates/s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"torch": torch.__version__, "threads": torch.get_num_threads(),
                       "rows": table, "rust_seconds": rust, "pytorch_seconds": pt}, f, indent=2)


if __name__ == "__main__":
    main()
