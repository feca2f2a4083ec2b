"""What `--video` costs: the whole command (`python -m sigma.fleet_sim`, start to exit) with
no video, with the plan-view video (`--video`, the default view) and with MuJoCo's view beside
it (`--video --video-view both`), run one after the other in each round so that the ratios
compare runs made side by side.

    python benchmarks/bench_video.py [--robots 32] [--map-size 40] [--repeats 3]

Prints each run's wall time and the medians, and the ratio of each video run to the run
without, median over the rounds.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date

VARIANTS = {"no video": [], "--video (plan)": ["--video"],
            "--video --video-view both": ["--video", "--video-view", "both"]}


def run(robots: int, size: int, extra: list[str]) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", "--robots",
                        str(robots), "--map-size", str(size), "--planner", "lacam", "--out",
                        out, *extra], check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=32)
    p.add_argument("--map-size", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    walls: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for k in range(args.repeats):
        for name, extra in VARIANTS.items():
            walls[name].append(run(args.robots, args.map_size, extra))
            print(f"round {k + 1}/{args.repeats}  {name:28s} {walls[name][-1]:6.1f} s",
                  flush=True)
    base = walls["no video"]
    print(f"\n{date.today()}, {args.robots} robots on {args.map_size} x {args.map_size}, "
          f"LaCAM; medians of {args.repeats}")
    print("| run | wall s (median) | x the run without video (median of rounds) |")
    print("|---|---|---|")
    for name, w in walls.items():
        ratio = statistics.median(a / b for a, b in zip(w, base, strict=True))
        print(f"| {name} | {statistics.median(w):.1f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
