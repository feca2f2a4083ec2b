"""Classical planners on the project's room test sets: success, makespan against its lower
bound, and planning time per instance, single process, every plan validated.

    python benchmarks/bench_planners.py [--time-limit 1.0] [--limit 200] [--json OUT]

Settings: 40 x 40 and 60 x 60 with 4..128 agents, and 20 x 20 with 128 agents.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sigma.grid.testsets import AGENT_COUNTS, load_testset  # noqa: E402
from sigma.planners import make_planner, validate_plan  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--time-limit", type=float, default=1.0)
    p.add_argument("--limit", type=int, default=200, help="instances per setting")
    p.add_argument("--planners", nargs="+", default=["lacam", "pibt"])
    p.add_argument("--json", help="write per-instance results here")
    args = p.parse_args()
    settings = [(40, n) for n in AGENT_COUNTS] + [(60, n) for n in AGENT_COUNTS] + [(20, 128)]
    # Compile the PIBT core before timing anything.
    make_planner("lacam").plan(load_testset(20, 4)[0], time_limit=10)
    print(f"# bench_planners: {platform.machine()}, {os.cpu_count()} cores, time limit "
          f"{args.time_limit} s, {time.strftime('%Y-%m-%d')}")
    print("| planner | map | agents | success | makespan (solved) | makespan LB (all) | "
          "time mean / median / max (s) |")
    print("|---|---|---|---|---|---|---|")
    records = []
    for name in args.planners:
        for size, n in settings:
            instances = load_testset(size, n)[: args.limit]
            planner = make_planner(name)
            times, makespans, solved = [], [], 0
            for k, inst in enumerate(instances):
                result = planner.plan(inst, time_limit=args.time_limit)
                times.append(result.time_s)
                if result.success:
                    validate_plan(inst, result.plan)
                    solved += 1
                    makespans.append(result.plan.makespan)
                records.append({"planner": name, "size": size, "agents": n, "index": k,
                                "status": result.status, "time_s": result.time_s,
                                "makespan": result.plan.makespan if result.plan else None,
                                "sum_of_costs": result.plan.sum_of_costs if result.plan else None,
                                "makespan_lower_bound": inst.makespan_lower_bound})
            lb = np.mean([i.makespan_lower_bound for i in instances])
            mk = f"{np.mean(makespans):.1f}" if makespans else "-"
            print(f"| {name} | {size} x {size} | {n} | {100 * solved / len(instances):.1f} % "
                  f"({solved}/{len(instances)}) | {mk} | {lb:.1f} | {np.mean(times):.3f} / "
                  f"{np.median(times):.3f} / {np.max(times):.3f} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f)


if __name__ == "__main__":
    main()
