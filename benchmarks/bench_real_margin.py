"""How close real robots come to the cells they do not hold: the hardware bridge's demo (both
sides as processes, the emulator's robots, a lost rigid body) run several times on a loaded
machine, each log reviewed for its footprint margin (`sigma.fleet.review.footprint_margin`:
how far every recorded footprint could grow before one reached a cell its robot did not hold;
negative where one did) and its makespan, optionally side by side with another git revision
(its demo in a worktree of its own, runs interleaved; both logs reviewed by this tree's code).

    python benchmarks/bench_real_margin.py [--runs 6] [--load 3] [--against REV]

`--load K` keeps K busy processes spinning beside the demo, as a test suite or a training run
does: the fleet's 50 Hz loop then runs late, and a robot late to slow for a turn overshoots.
Prints each run and the medians; paste them into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEMO = ["--demo", "--robots", "3", "--map-size", "10", "--natnet", "3.1", "--drop", "0.05",
        "--lose", "1:2:0.6"]


def _spin(stop) -> None:  # a busy process: the load
    while not stop.is_set():
        sum(range(10_000))


def run_demo(tree: Path, out: Path) -> dict:
    """One demo from `tree`, reviewed by this tree: margin (m), makespan (s), success."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    demo = subprocess.run([sys.executable, "-m", "hw_bridge.emulator", *DEMO, "--out", str(out)],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=600)
    if demo.returncode != 0:
        raise RuntimeError(f"demo in {tree} exited {demo.returncode}: {demo.stderr[-2000:]}")
    from robots.mecanum.params import RobotParams
    from sigma.fleet.review import footprint_margin, footprint_violations, read_log

    log = read_log(out / "run.mcap")
    chassis = RobotParams.load().chassis
    summary = json.loads((out / "summary.json").read_text())
    return {"margin_m": footprint_margin(log, chassis.length / 2, chassis.width / 2),
            "outside": footprint_violations(log, chassis.length / 2, chassis.width / 2)[0],
            "makespan_s": summary.get("makespan_s"), "success": summary.get("success")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=6, help="demo runs per tree")
    p.add_argument("--load", type=int, default=3, help="busy processes beside the demo")
    p.add_argument("--against", help="git revision to run side by side")
    args = p.parse_args()
    trees = {"this tree": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        if args.against:
            other = Path(tmp) / "other"
            subprocess.run(["git", "worktree", "add", "--detach", str(other), args.against],
                           cwd=ROOT, check=True, capture_output=True)
            trees[args.against] = other
        stop = mp.Event()
        spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(args.load)]
        for s in spinners:
            s.start()
        results: dict[str, list[dict]] = {name: [] for name in trees}
        try:
            for i in range(args.runs):
                for name, tree in trees.items():  # interleaved: both see the same load
                    r = run_demo(tree, Path(tmp) / f"run-{len(results[name])}-{i}-{name[:8]}")
                    results[name].append(r)
                    print(f"run {i + 1}/{args.runs} {name:>10}: margin {r['margin_m'] * 1000:6.1f}"
                          f" mm, {r['outside']} poses outside, makespan {r['makespan_s']:.2f} s,"
                          f" success {r['success']}", flush=True)
        finally:
            stop.set()
            for s in spinners:
                s.join()
            if args.against:
                subprocess.run(["git", "worktree", "remove", "--force", str(trees[args.against])],
                               cwd=ROOT, capture_output=True)
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
          f"{args.load} busy processes, {args.runs} runs per tree")
    print("| tree | margin median (mm) | margin min (mm) | runs with a pose outside | makespan "
          "median (s) |\n|---|---|---|---|---|")
    for name, rs in results.items():
        m = np.array([r["margin_m"] for r in rs]) * 1000
        print(f"| {name} | {np.median(m):.1f} | {m.min():.1f} | "
              f"{sum(r['outside'] > 0 for r in rs)} of {len(rs)} | "
              f"{np.median([r['makespan_s'] for r in rs]):.2f} |")


if __name__ == "__main__":
    main()
