"""Fleet runs at scale: 32 robots on 40 x 40 room maps at the planar fidelity, over several
seeds, with and without injected delays. Physical success whenever the grid plan succeeds,
robot-robot contacts, makespan, real-time factor, what logging costs (the recorder's own
account of its time, and the wall time of the same run with and without the MCAP recorder,
side by side) and the log's size per robot-minute.

    python benchmarks/bench_fleet.py [--seeds 5] [--robots 32] [--size 40]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from sigma.fleet import Scenario, run_fleet


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--robots", type=int, default=32)
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--planner", default="lacam")
    p.add_argument("--log-hz", type=float, default=Scenario.log_hz, help="poses in the log")
    p.add_argument("--state-hz", type=float, default=Scenario.state_hz, help="robot states")
    args = p.parse_args()
    print(f"# bench_fleet: {args.robots} robots, {args.size} x {args.size} rooms, planner "
          f"{args.planner}, planar, poses {args.log_hz:g} Hz, states {args.state_hz:g} Hz, "
          f"{time.strftime('%Y-%m-%d')}")
    print("| seed | faults | grid plan | physical success | robot-robot contacts | makespan "
          "(steps / s) | real-time factor | logging time / wall time | "
          "1 - wall without log / with | log KiB / robot-minute |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    shares, pairs, sizes = [], [], []
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        delays = tuple({"kind": "stop", "robot": int(r), "start_s": float(rng.uniform(0, 20)),
                        "duration_s": float(rng.uniform(2, 8))}
                       for r in rng.choice(args.robots, size=args.robots // 4, replace=False))
        for label, faults in (("none", ()), (f"{len(delays)} robots stopped 2-8 s", delays)):
            scenario = Scenario(map_size=args.size, robots=args.robots, seed=seed,
                                planner=args.planner, faults=faults, time_limit_s=600,
                                log_hz=args.log_hz, state_hz=args.state_hz)
            with tempfile.TemporaryDirectory() as out:
                s = run_fleet(scenario, out, emit=lambda line: None, progress=False)
                size = Path(s["log"]).stat().st_size
                bare = run_fleet(scenario, out, emit=lambda line: None, progress=False,
                                 record=False)
            # The recorder's own account of its time (serializing, compressing, writing), and
            # the same run without a recorder as a cross-check (noisier: one pair per row).
            share = s["logging_s"] / s["wall_s"]
            shares.append(share)
            paired = 1.0 - bare["wall_s"] / s["wall_s"]
            pairs.append(paired)
            per_robot_minute = size / 1024 / (args.robots * s["sim_s"] / 60)
            sizes.append(per_robot_minute)
            mk = f"{s['makespan_steps']} / " + (f"{s['makespan_s']:.1f}" if s["makespan_s"]
                                                 else "-")
            print(f"| {seed} | {label} | {'solved' if s['grid_success'] else 'failed'} | "
                  f"{s['success']} | {s['robot_robot_contacts']} | {mk} | "
                  f"{s['realtime_factor']:.1f} | {100 * share:.1f} % | {100 * paired:.1f} % | "
                  f"{per_robot_minute:.1f} |", flush=True)
    print(f"logging time / wall time: median {100 * np.median(shares):.1f} %, max "
          f"{100 * np.max(shares):.1f} %; paired runs: median {100 * np.median(pairs):.1f} %; "
          f"log size: median {np.median(sizes):.1f} KiB per robot-minute (simulated)")


if __name__ == "__main__":
    main()
