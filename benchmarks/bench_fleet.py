"""Fleet runs at scale: 32 robots on 40 x 40 room maps at the planar fidelity, over several
seeds, with and without injected delays. Physical success whenever the grid plan succeeds,
robot-robot contacts, makespan, real-time factor, what logging costs (the recorder's own
account of its time, and the wall time of the same run with and without the MCAP recorder,
side by side) and the log's size per robot-minute.

    python benchmarks/bench_fleet.py [--seeds 5] [--robots 32] [--size 40]

`--scaling`: fleet throughput at scale. LaCAM's plans on planar robots, 32 / 128 robots on
40 x 40 rooms, 256 on 64 x 64, 512 on 80 x 80, and 128 on the shipped SIGMA's plan in its
shield (a LaCAM fallback shows in the planner column), executed by the stop-and-go tracker
(`centre`, before) and the braking-envelope tracker (`envelope`, after), side by side on the
same plan.
Per run: physical makespan, seconds per plan step, the plan's execution bound (the least time
any execution keeping cells exclusive needs, `ActionDependencyGraph.makespan_bound`, per plan
step), robot-robot contacts, the review's checks over the whole log (cells held by two robots;
recorded footprints outside the held cells), wall time, real-time factor and peak memory. Each
run is a fresh process (peak memory is its own).

    python benchmarks/bench_fleet.py --scaling [--sizes 32:40 128:40:sigma 512:80 ...]
        [--trackers centre envelope] [--scaling-time-limit 1200]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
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
    p.add_argument("--scaling", action="store_true", help="the scaling table instead")
    p.add_argument("--sizes", nargs="+",
                   default=["32:40", "128:40", "128:40:sigma", "256:64", "512:80"],
                   help="--scaling: ROBOTS:MAP_SIZE[:PLANNER] (default planner lacam; sigma: "
                        "the shipped SIGMA in its shield)")
    p.add_argument("--trackers", nargs="+", default=["centre", "envelope"])
    p.add_argument("--scaling-time-limit", type=float, default=1200.0, dest="time_limit",
                   help="--scaling: simulated seconds")
    p.add_argument("--one", nargs=5, metavar=("ROBOTS", "SIZE", "TRACKING", "OUT", "PLANNER"),
                   help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        one(int(args.one[0]), int(args.one[1]), args.one[2], args.time_limit, args.one[3],
            args.one[4])
        return
    if args.scaling:
        scaling(args)
        return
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


def one(robots: int, size: int, tracking: str, time_limit: float, out: str,
        planner: str = "lacam") -> None:
    """Child: one run; prints its summary with the review's checks and peak memory."""
    from robots.mecanum.params import RobotParams
    from sigma.fleet import Scenario, run_fleet
    from sigma.fleet.review import exclusivity_violations, footprint_violations, read_log

    scenario = Scenario(map_size=size, robots=robots, seed=0, planner=planner,
                        tracking=tracking, time_limit_s=time_limit)
    s = run_fleet(scenario, out, emit=lambda line: None, progress=False)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    log = read_log(s["log"])
    chassis = RobotParams.load().chassis
    s["exclusivity_violations"] = len(exclusivity_violations(log))
    s["footprint_outside"] = footprint_violations(log, chassis.length / 2,
                                                  chassis.width / 2)[0]
    s["peak_rss_mb"] = rss_mb
    s["arrived"] = sum(a is not None for a in s["arrival_s"])
    print(json.dumps({k: v for k, v in s.items() if k != "arrival_s"}))


def scaling(args: argparse.Namespace) -> None:
    print(f"# bench_fleet --scaling: seed 0, planar robots, time limit "
          f"{args.time_limit:g} sim s, {time.strftime('%Y-%m-%d')}")
    print("| robots, room, planner | tracking | plan makespan | physical makespan | "
          "s per plan step | bound, s per step | robot-robot contacts | "
          "exclusivity / footprints | wall | RTF | peak memory |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.sizes:
        robots, size, *rest = spec.split(":")
        robots, size, planner = int(robots), int(size), rest[0] if rest else "lacam"
        for tracking in args.trackers:
            with tempfile.TemporaryDirectory() as out:
                proc = subprocess.run(
                    [sys.executable, __file__, "--scaling-time-limit", str(args.time_limit),
                     "--one", str(robots), str(size), tracking, str(Path(out) / "run"),
                     planner],
                    capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"| {robots}, {size} x {size}, {planner} | {tracking} | failed: "
                      f"{proc.stderr.strip().splitlines()[-1:]} |")
                continue
            s = json.loads(proc.stdout.strip().splitlines()[-1])
            steps = s["makespan_steps"]
            if s["makespan_s"] is not None:
                made = f"{s['makespan_s']:.1f} s"
                per = f"{s['makespan_s'] / steps:.2f}"
            else:
                made = f"not finished in {s['sim_s']:.0f} s: {s['arrived']}/{robots} arrived"
                per = f"> {s['sim_s'] / steps:.2f}"
            checks = f"{s['exclusivity_violations']} / {s['footprint_outside']}"
            used = s["planner"] + (f" ({s['shield']} shield)" if s.get("shield") else "")
            print(f"| {robots}, {size} x {size}, {used} | {tracking} | {steps} | {made} | {per} | "
                  f"{s['execution_bound_s'] / steps:.2f} | {s['robot_robot_contacts']} | "
                  f"{checks} | {s['wall_s']:.0f} s | {s['realtime_factor']:.1f} | "
                  f"{s['peak_rss_mb']:.0f} MB |", flush=True)


if __name__ == "__main__":
    main()
