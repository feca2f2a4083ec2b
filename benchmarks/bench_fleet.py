"""Fleet runs at scale: 32 robots on 40 x 40 room maps at the planar fidelity, over several
seeds, with and without injected delays. Physical success whenever the grid plan succeeds,
robot-robot contacts, makespan, real-time factor, what logging costs (the recorder's own
account of its time, and the wall time of the same run with and without the MCAP recorder,
side by side) and the log's size per robot-minute.

    python benchmarks/bench_fleet.py [--seeds 5] [--robots 32] [--size 40]

`--scaling`: fleet throughput at scale. LaCAM's plans on planar robots, 32 / 128 robots on
40 x 40 rooms, 256 on 64 x 64, 512 on 80 x 80, and 128 on the shipped SIGMA's plan in its
shield (a LaCAM fallback shows in the planner column), executed by the braking-envelope
tracker with whole-cell hand-offs (`cell`, before) and with safe-distance following
(`follow`, `sigma.fleet.spacing`), side by side on the same plan, and once more following
with random faults. Per run: the plan's pace (plan steps x cell / top speed), the lone-drive
time (the slowest robot's own path with nobody else about), the physical makespan and its
ratio to the plan's pace, the plan's execution bound under the rule
(`ActionDependencyGraph.makespan_bound`), robot-robot contacts, followers' hard stops, the
review's checks over the whole log (smallest footprint gap, smallest follower margin over its
stopping distance, order at every cell, footprints inside held cells, exclusivity for
hand-offs), wall time, real-time factor and peak memory. Each run is a fresh process (peak
memory is its own).

    python benchmarks/bench_fleet.py --scaling [--sizes 32:40 128:40:sigma 512:80 ...]
        [--handoffs cell follow] [--fault-seeds 1] [--scaling-time-limit 1200]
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
    p.add_argument("--handoffs", nargs="+", default=["cell", "follow"],
                   help="--scaling: whole-cell hand-offs and safe-distance following, side by "
                        "side on the same plan")
    p.add_argument("--fault-seeds", type=int, default=1,
                   help="--scaling: this many more following runs per size, each with a "
                        "quarter of the robots given a random emergency stop, stall or late "
                        "start (seeded)")
    p.add_argument("--one-handoff", default="follow", help=argparse.SUPPRESS)
    p.add_argument("--one-faults", type=int, default=-1, help=argparse.SUPPRESS)
    p.add_argument("--scaling-time-limit", type=float, default=1200.0, dest="time_limit",
                   help="--scaling: simulated seconds")
    p.add_argument("--one", nargs=5, metavar=("ROBOTS", "SIZE", "TRACKING", "OUT", "PLANNER"),
                   help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        one(int(args.one[0]), int(args.one[1]), args.one[2], args.time_limit, args.one[3],
            args.one[4], args.one_handoff, args.one_faults)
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
        planner: str = "lacam", handoff: str = "follow", faults_seed: int = -1) -> None:
    """Child: one run; prints its summary with the review's checks, the plan's pace, the
    lone-drive time and peak memory."""
    from robots.mecanum.params import RobotParams
    from sigma.fleet import Scenario, run_fleet
    from sigma.fleet.review import (
        exclusivity_violations,
        footprint_violations,
        read_log,
        spacing_checks,
        spacing_rule,
    )

    faults = () if faults_seed < 0 else random_faults(robots, faults_seed)
    scenario = Scenario(map_size=size, robots=robots, seed=0, planner=planner,
                        tracking=tracking, handoff=handoff, time_limit_s=time_limit,
                        faults=faults)
    s = run_fleet(scenario, out, emit=lambda line: None, progress=False)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    log = read_log(s["log"])
    params = RobotParams.load()
    chassis = params.chassis
    rule, logged = spacing_rule(log)
    s["exclusivity_violations"] = None if logged == "follow" else \
        len(exclusivity_violations(log))
    s["footprint_outside"] = footprint_violations(log, chassis.length / 2,
                                                  chassis.width / 2)[0]
    s["checks"] = {c.name: (c.held, c.value) for c in spacing_checks(log, rule, logged)}
    s["peak_rss_mb"] = rss_mb
    s["arrived"] = sum(a is not None for a in s["arrival_s"])
    paths = np.asarray(log.plan["paths"]).transpose(1, 0, 2)
    s["plan_pace_s"] = s["makespan_steps"] * scenario.cell_size / \
        params.controller.max_linear_speed
    s["lone_drive_s"] = lone_drive_s(paths, np.asarray(log.grid).shape[0], scenario.cell_size,
                                     params)
    s["faults"] = len(faults)
    print(json.dumps({k: v for k, v in s.items() if k != "arrival_s"}))


def random_faults(robots: int, seed: int) -> tuple[dict, ...]:
    """A quarter of the robots, each with one fault (an emergency stop, a 5 s stall or a late
    start) at a random time in the first minute: seeded."""
    rng = np.random.default_rng(seed)
    kinds = ("brake", "stall", "delay")
    faults = []
    for r in rng.choice(robots, size=max(1, robots // 4), replace=False):
        kind = kinds[int(rng.integers(3))]
        fault = {"kind": kind, "robot": int(r), "start_s": float(rng.uniform(1, 60))}
        if kind == "delay":
            fault = {"kind": kind, "robot": int(r), "start_s": 0.0,
                     "duration_s": float(rng.uniform(2, 10))}
        faults.append(fault)
    return tuple(faults)


def lone_drive_s(paths: np.ndarray, height: int, cell: float, params) -> float:
    """The longest any robot takes to drive its own path with nobody else in the world (every
    cell granted, the braking-envelope tracker, turns and starts included), kinematically:
    what no execution of the plan can beat."""
    from robots.mecanum.controller import PoseController
    from sigma.fleet import ActionDependencyGraph, Executor
    from sigma.fleet.tracker import EnvelopeLimits, EnvelopeTracker
    from sigma.grid.frames import cell_to_world

    adg = ActionDependencyGraph.from_paths(paths)
    alone = ActionDependencyGraph(adg.cells, adg.lengths, adg.plan_step,
                                  np.full_like(adg.prev_robot, -1),
                                  np.full_like(adg.prev_visit, -1),
                                  np.zeros_like(adg.follows))
    ex = Executor(alone, height, cell, follow=False)
    tracker = EnvelopeTracker(ex, EnvelopeLimits.for_robot(params.controller))
    ctl = PoseController(params.controller, alone.n_robots)
    dt = 0.02
    xy = cell_to_world(paths[0], height, cell).astype(float)
    done = np.full(alone.n_robots, np.nan)
    for tick in range(200000):
        ex.update(xy)
        done[ex.arrived & np.isnan(done)] = tick * dt
        if ex.arrived.all():
            break
        v = tracker(xy)
        twist = ctl.track(np.column_stack((xy, np.zeros(len(xy)))), v, 0.0, dt)
        xy = xy + twist[:, :2] * dt
    return float(np.nanmax(done))


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.1f} mm"


def scaling(args: argparse.Namespace) -> None:
    print(f"# bench_fleet --scaling: seed 0, planar robots, envelope tracking, time limit "
          f"{args.time_limit:g} sim s, {time.strftime('%Y-%m-%d')}")
    print("| robots, room, planner | hand-off | faults | plan steps | plan's pace | lone drive "
          "| physical makespan | x plan's pace | bound | robot-robot contacts | hard stops | "
          "smallest footprint gap | smallest follower margin | review | wall | RTF | "
          "peak memory |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.sizes:
        robots, size, *rest = spec.split(":")
        robots, size, planner = int(robots), int(size), rest[0] if rest else "lacam"
        runs = [(h, -1) for h in args.handoffs]
        runs += [("follow", seed) for seed in range(args.fault_seeds)]
        for handoff, faults_seed in runs:
            with tempfile.TemporaryDirectory() as out:
                proc = subprocess.run(
                    [sys.executable, __file__, "--scaling-time-limit", str(args.time_limit),
                     "--one", str(robots), str(size), "envelope", str(Path(out) / "run"),
                     planner, "--one-handoff", handoff, "--one-faults", str(faults_seed)],
                    capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"| {robots}, {size} x {size}, {planner} | {handoff} | failed: "
                      f"{proc.stderr.strip().splitlines()[-1:]} |")
                continue
            s = json.loads(proc.stdout.strip().splitlines()[-1])
            steps, pace = s["makespan_steps"], s["plan_pace_s"]
            if s["makespan_s"] is not None:
                made = f"{s['makespan_s']:.1f} s"
                ratio = f"{s['makespan_s'] / pace:.2f}"
            else:
                made = f"not finished in {s['sim_s']:.0f} s: {s['arrived']}/{robots} arrived"
                ratio = f"> {s['sim_s'] / pace:.2f}"
            checks = s["checks"]
            gap = checks["footprints apart"][1]
            margin = checks.get("followers keep their stopping distance", (True, None))[1]
            held = all(h for h, _ in checks.values()) and not s["footprint_outside"] and \
                not s["exclusivity_violations"]
            review = "held" if held else "BROKEN: " + ", ".join(
                n for n, (h, _) in checks.items() if not h)
            used = s["planner"] + (f" ({s['shield']} shield)" if s.get("shield") else "")
            fault = f"{s['faults']} (seed {faults_seed})" if faults_seed >= 0 else "none"
            print(f"| {robots}, {size} x {size}, {used} | {handoff} | {fault} | {steps} | "
                  f"{pace:.1f} s | {s['lone_drive_s']:.1f} s | {made} | {ratio} | "
                  f"{s['execution_bound_s']:.1f} s | {s['robot_robot_contacts']} | "
                  f"{s['emergency_stops']} | {_mm(gap)} | {_mm(margin)} | {review} | "
                  f"{s['wall_s']:.0f} s | {s['realtime_factor']:.1f} | "
                  f"{s['peak_rss_mb']:.0f} MB |", flush=True)


if __name__ == "__main__":
    main()
