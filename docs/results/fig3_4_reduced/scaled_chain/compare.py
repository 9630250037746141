#!/usr/bin/env python3
"""Table of Fig 3.4 at scale 0.02: the controls and the Benna-Fusi agent of the committed run
(../summary.json) beside the Benna-Fusi agent with its chain scaled to the epochs
(./summary.json). Per agent and task, means over seeds: training reward in the task's first
epoch and over its last 5 epochs, the epochs (of 20 per task) in which every seed (re)learnt
the task (10-test mean above the threshold), and the median over seeds of the time to
(re)learn, averaged over the task's epochs after its first in which all seeds relearnt."""
import json
import math
import os

here = os.path.dirname(os.path.abspath(__file__))
rows = []
for path in [os.path.join(here, "..", "summary.json"), os.path.join(here, "summary.json")]:
    for a in json.load(open(path))["agents"]:
        cells = [a["label"]]
        for t in a["tasks"]:
            ret = t["mean_train_return"]["mean"]
            first, last5 = ret[0], sum(ret[-5:]) / 5
            ttl = t["time_to_learn"]["per_seed"]
            n_ep = len(t["epochs"])
            all_seeds = [all(s[e] is not None for s in ttl) for e in range(n_ep)]
            later = [
                sorted(s[e] for s in ttl)[len(ttl) // 2]
                for e in range(1, n_ep)
                if all_seeds[e]
            ]
            med = sum(later) / len(later) if later else math.inf
            cells += [
                f"{first:.1f}",
                f"{last5:.1f}",
                f"{sum(all_seeds)} / {n_ep}",
                "never" if math.isinf(med) else f"{med:.0f}",
            ]
        rows.append(cells)
head = ["agent"]
for task in ["Cart-Pole", "Catcher"]:
    head += [
        f"{task}: first epoch",
        f"{task}: last 5",
        f"{task}: epochs relearnt by every seed",
        f"{task}: mean median time to relearn (episodes)",
    ]
print("| " + " | ".join(head) + " |")
print("|" + " --- |" * len(head))
for r in rows:
    print("| " + " | ".join(r) + " |")
