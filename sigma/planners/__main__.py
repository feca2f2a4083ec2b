"""`python -m sigma.planners`: plan one instance of any file `sigma.grid.load_instances` reads.

    python -m sigma.planners --planner lacam --instance FILE [--index K] [--time-limit S]
                             [--json] [--plan-out PLAN.npy]

Prints success, makespan, sum of costs, the makespan lower bound and the planning time; the
plan is validated before it is reported. `--plan-out` saves it as an int array (T+1, n, 2).
Exit status: 0 solved, 1 not solved (timeout, failure or proved unsolvable), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sigma.grid import load_instances
from sigma.grid.formats import FormatError
from sigma.grid.instance import InstanceError
from sigma.paths import check_output_file

from . import PLANNERS, make_planner, validate_plan


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.planners", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--planner", choices=sorted(PLANNERS), default="lacam")
    p.add_argument("--instance", type=Path, required=True, help=".npz, .pth/.pkl or .scen")
    p.add_argument("--index", type=int, default=0, help="instance of a multi-instance file")
    p.add_argument("--agents", type=int, default=None, help="first N agents of a .scen")
    p.add_argument("--time-limit", type=float, default=10.0, help="seconds (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plan-out", type=Path, help="save the plan as .npy, shape (T+1, n, 2)")
    args = p.parse_args(argv)
    try:
        instances = load_instances(args.instance, n_agents=args.agents)
        if not 0 <= args.index < len(instances):
            raise FormatError(f"{args.instance}: --index {args.index} out of range (the file "
                              f"holds {len(instances)} instances)")
        if args.time_limit <= 0:
            raise ValueError(f"--time-limit must be positive, got {args.time_limit}")
        if args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        check_output_file(args.plan_out, "--plan-out")
    except (FormatError, InstanceError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    inst = instances[args.index]
    result = make_planner(args.planner, seed=args.seed).plan(inst, time_limit=args.time_limit)
    report = {
        "instance": inst.name,
        "planner": result.planner,
        "status": result.status,
        "success": result.success,
        "makespan": None,
        "sum_of_costs": None,
        "makespan_lower_bound": inst.makespan_lower_bound,
        "sum_of_costs_lower_bound": inst.sum_of_costs_lower_bound,
        "time_s": round(result.time_s, 4),
        "message": result.message,
        **result.stats,
    }
    if result.success:
        validate_plan(inst, result.plan)
        report["makespan"] = result.plan.makespan
        report["sum_of_costs"] = result.plan.sum_of_costs
        if args.plan_out:
            np.save(args.plan_out, result.plan.paths)
    if args.json:
        print(json.dumps(report))
    else:
        h, w = inst.shape
        print(f"{inst.name}: {h} x {w}, {inst.n_agents} agents, planner {result.planner}")
        print(f"  success        {result.success} ({result.status})"
              + (f": {result.message}" if result.message else ""))
        print(f"  makespan       {report['makespan']}  (lower bound "
              f"{report['makespan_lower_bound']})")
        print(f"  sum of costs   {report['sum_of_costs']}  (lower bound "
              f"{report['sum_of_costs_lower_bound']})")
        print(f"  time           {result.time_s:.3f} s")
    return 0 if result.success else 1


if __name__ == "__main__":
    sys.exit(main())
