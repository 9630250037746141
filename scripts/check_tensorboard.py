#!/usr/bin/env python3
"""Read a TensorBoard event file written by cascade-rl with the official `tensorboard`
package and print, per scalar tag, the number of points and the first and last values.

Confirms that TensorBoard itself can read the files of `src/run/tensorboard.rs`.

Usage:
    pip install tensorboard
    python3 scripts/check_tensorboard.py PATH [--expect-tag TAG ...]

PATH is an event file (`events.out.tfevents.*`) or a directory holding one. Exits with
status 1 if the file holds no scalars or an `--expect-tag` is missing.
"""

import argparse
import os
import sys


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="event file, or a directory holding event files")
    parser.add_argument(
        "--expect-tag",
        action="append",
        default=[],
        help="fail unless this scalar tag is present (repeatable)",
    )
    args = parser.parse_args()

    try:
        from tensorboard.backend.event_processing.event_accumulator import (
            EventAccumulator,
        )
    except ImportError:
        print("error: the `tensorboard` package is needed: pip install tensorboard", file=sys.stderr)
        return 2

    if not os.path.exists(args.path):
        print(f"error: {args.path}: no such file or directory", file=sys.stderr)
        return 2

    # size_guidance 0 keeps every point rather than TensorBoard's default reservoir sample.
    acc = EventAccumulator(args.path, size_guidance={"scalars": 0})
    acc.Reload()
    tags = acc.Tags().get("scalars", [])
    if not tags:
        print(f"error: {args.path}: no scalars found", file=sys.stderr)
        return 1

    width = max(len(t) for t in tags)
    print(f"{'tag':<{width}}  {'count':>7}  {'first step':>12}  {'first value':>14}  "
          f"{'last step':>12}  {'last value':>14}")
    for tag in sorted(tags):
        events = acc.Scalars(tag)
        first, last = events[0], events[-1]
        print(f"{tag:<{width}}  {len(events):>7}  {first.step:>12}  {first.value:>14.6g}  "
              f"{last.step:>12}  {last.value:>14.6g}")

    missing = [t for t in args.expect_tag if t not in tags]
    if missing:
        print(f"error: missing tags: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
