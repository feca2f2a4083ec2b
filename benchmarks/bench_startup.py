"""How long the default run leaves a blank terminal: from the command (`python -m
sigma.fleet_sim`, the process launched) to its first simulated step (the first
`mujoco.mj_step`), and to the process's end.

    python benchmarks/bench_startup.py [--repeats 5] [-- EXTRA FLAGS]

Each run is a fresh interpreter; the first step is timed by a wrapper around `mujoco.mj_step`
installed before the package is imported, which prints the wall-clock time of the first call
(to stderr). The first run of a series also pays for a cold file cache; the median is over all.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = """
import sys, time, runpy
import mujoco
_step = mujoco.mj_step
def _first(*args, **kwargs):
    mujoco.mj_step = _step
    print(f"FIRST_STEP {time.time():.6f}", file=sys.stderr, flush=True)
    return _step(*args, **kwargs)
mujoco.mj_step = _first
sys.argv = ["sigma.fleet_sim"] + sys.argv[1:]
runpy.run_module("sigma.fleet_sim", run_name="__main__")
"""


def one(extra: list[str]) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.time()
        proc = subprocess.run([sys.executable, "-c", CHILD, "--quiet", "--out", out, *extra],
                              capture_output=True, text=True)
        t_end = time.time()
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    first = next(float(line.split()[1]) for line in proc.stderr.splitlines()
                 if line.startswith("FIRST_STEP"))
    return first - t0, t_end - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("extra", nargs="*", help="flags for fleet_sim (after --)")
    args = p.parse_args()
    firsts, totals = [], []
    for k in range(args.repeats):
        first, total = one(args.extra)
        firsts.append(first)
        totals.append(total)
        print(f"run {k + 1}: first step after {first:.2f} s, whole run {total:.2f} s", flush=True)
    print(f"median: first step after {statistics.median(firsts):.2f} s, whole run "
          f"{statistics.median(totals):.2f} s ({args.repeats} runs)")


if __name__ == "__main__":
    main()
