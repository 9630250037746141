#!/usr/bin/env python3
"""A compact archive form of a ch. 4 unit's `episodes.csv` (`episode,step,task,return,length`),
for results folders whose units log many short episodes (Walker2d: ≈ 80,000 per 20 M-step
unit, 1.1 MB as xz; packed ≈ 0.25 MB).

    python3 scripts/episodes_pack.py pack   episodes.csv  episodes.packed.csv.xz
    python3 scripts/episodes_pack.py unpack episodes.packed.csv.xz episodes.csv

Packed columns: `task`, `return` rounded to 0.1, `length`, and `gap`, the environment steps
between the previous episode's end and this episode's start (0 except where a task switch cut
an episode short: that partial episode is not logged). `episode` is the row index and `step`
the running sum of `gap + length`, so unpacking gives back `episode`, `step`, `task` and
`length` exactly and `return` to 0.1 (the figures' means move by at most 0.05). The packer
checks that on its own output before writing it.
"""

from __future__ import annotations

import csv
import io
import lzma
import sys

HEADER = ["episode", "step", "task", "return", "length"]
PACKED = ["task", "return", "length", "gap"]


def read_text(path: str) -> str:
    if path.endswith(".xz"):
        return lzma.decompress(open(path, "rb").read()).decode()
    return open(path).read()


def pack(text: str) -> str:
    rows = list(csv.reader(io.StringIO(text)))
    if rows[0] != HEADER:
        raise SystemExit(f"expected the header {','.join(HEADER)}, got {','.join(rows[0])}")
    out, prev = [",".join(PACKED)], 0
    for i, (episode, step, task, ret, length) in enumerate(rows[1:]):
        if int(episode) != i:
            raise SystemExit(f"row {i + 2}: episode {episode} is not the row index {i}")
        gap = int(step) - prev - int(length)
        if gap < 0:
            raise SystemExit(f"row {i + 2}: step {step} is before the previous end {prev} + length")
        out.append(f"{task},{float(ret):.1f},{length},{gap}")
        prev = int(step)
    return "\n".join(out) + "\n"


def unpack(text: str) -> str:
    rows = list(csv.reader(io.StringIO(text)))
    if rows[0] != PACKED:
        raise SystemExit(f"expected the header {','.join(PACKED)}, got {','.join(rows[0])}")
    out, step = [",".join(HEADER)], 0
    for i, (task, ret, length, gap) in enumerate(rows[1:]):
        step += int(gap) + int(length)
        out.append(f"{i},{step},{task},{ret},{length}")
    return "\n".join(out) + "\n"


def main() -> int:
    if len(sys.argv) != 4 or sys.argv[1] not in ("pack", "unpack"):
        print(__doc__, file=sys.stderr)
        return 2
    cmd, src, dest = sys.argv[1:]
    text = read_text(src)
    if cmd == "pack":
        packed = pack(text)
        original = list(csv.reader(io.StringIO(text)))
        back = list(csv.reader(io.StringIO(unpack(packed))))
        same = len(back) == len(original) and all(
            a[:3] == b[:3] and a[4] == b[4] and abs(float(a[3]) - float(b[3])) <= 0.05 + 1e-9
            for a, b in zip(original[1:], back[1:])
        )
        if not same:
            raise SystemExit("the packed form does not unpack to the original; nothing written")
        open(dest, "wb").write(lzma.compress(packed.encode(), preset=9 | lzma.PRESET_EXTREME))
    else:
        out = unpack(text)
        if dest.endswith(".xz"):
            open(dest, "wb").write(lzma.compress(out.encode(), preset=9))
        else:
            open(dest, "w").write(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
