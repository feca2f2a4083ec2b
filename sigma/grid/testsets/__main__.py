"""`python -m sigma.grid.testsets`: (re)generate the project's test sets."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tqdm import tqdm

from ..formats import write_testset
from . import (
    AGENT_COUNTS,
    GENERATOR,
    INSTANCES_PER_SETTING,
    SEED,
    SIZES,
    TESTSET_DIR,
    generate,
    settings,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.grid.testsets", description=__doc__)
    p.add_argument("--out", type=Path, default=TESTSET_DIR, help="output folder (default: the "
                   "package's own, where the shipped sets live)")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--agents", type=int, nargs="+", default=list(AGENT_COUNTS))
    p.add_argument("--count", type=int, default=INSTANCES_PER_SETTING)
    p.add_argument("--seed", type=int, default=SEED)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    todo = settings(args.sizes, args.agents)
    t0 = time.perf_counter()
    for setting in tqdm(todo, desc="settings", unit="set"):
        instances = list(generate(setting, count=args.count, seed=args.seed))
        meta = {"generator": GENERATOR, "seed": args.seed, "size": setting.size}
        write_testset(args.out / setting.filename, instances, meta)
    print(f"wrote {len(todo)} test sets of {args.count} instances to {args.out} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
