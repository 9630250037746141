# Mean training return on the current task per unit: whole run, last 10 % (steps > 18 M), and per 1 M-step block.
# Usage: python3 docs/results/fig4_2a_walker2d/blocks.py (reads run/*/seed_*/episodes.csv.xz).
import lzma,sys,glob,os
base=os.path.join(os.path.dirname(os.path.abspath(__file__)), 'run')
for p in sorted(glob.glob(base+'/*/seed_*/episodes.csv.xz')):
    t=lzma.open(p,'rt').read().splitlines()[1:]
    rows=[(float(r.split(',')[1]),float(r.split(',')[3])) for r in t]
    blocks=[[] for _ in range(20)]
    for st,ret in rows:
        b=min(int((st-1)//1_000_000),19); blocks[b].append(ret)
    m=[sum(b)/len(b) for b in blocks]
    allm=sum(r for _,r in rows)/len(rows)
    last=[r for st,r in rows if st>18_000_000]
    unit=os.path.relpath(os.path.dirname(p),base)
    print(f"| {unit} | {allm:,.0f} | {sum(last)/len(last):,.0f} | {' '.join(f'{x:.0f}' for x in m)} |")
