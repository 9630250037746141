"""Mean training return on the current task per unit of a Fig 4.2(a) results folder: whole run,
last 10 % of the steps, and per task block (`switch_every` steps).

Usage: python3 scripts/fig4_2a_blocks.py docs/results/fig4_2a_walker2d   (reads run/config.toml
and run/*/seed_*/episodes.csv.xz, or the packed episodes.packed.csv.xz of
scripts/episodes_pack.py; prints the README's Markdown rows)."""
import glob, os, sys, tomllib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from episodes_pack import read_text, unpack  # noqa: E402

base = os.path.join(sys.argv[1], "run")
sec = tomllib.load(open(os.path.join(base, "config.toml"), "rb"))["policy_consolidation"]
total, every = sec["total_steps"], sec["switch_every"]
n = total // every
for p in sorted(glob.glob(base + "/*/seed_*/episodes*.csv.xz")):
    text = read_text(p)
    t = (unpack(text) if p.endswith(".packed.csv.xz") else text).splitlines()[1:]
    rows = [(float(r.split(",")[1]), float(r.split(",")[3])) for r in t]
    blocks = [[] for _ in range(n)]
    for st, ret in rows:
        blocks[min(int((st - 1) // every), n - 1)].append(ret)
    m = [sum(b) / len(b) for b in blocks]
    allm = sum(r for _, r in rows) / len(rows)
    last = [r for st, r in rows if st > 0.9 * total]
    unit = os.path.relpath(os.path.dirname(p), base)
    print(f"| {unit} | {allm:,.0f} | {sum(last)/len(last):,.0f} | {' '.join(f'{x:.0f}' for x in m)} |")
