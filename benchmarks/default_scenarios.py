"""How often learned checkpoints solve, on the grid, instances drawn like the embedded default of
`python -m sigma.fleet_sim` (a generated 16 x 16 room, 6 robots; scenario seeds 0..N-1), paired
against the first checkpoint given (exact McNemar test on the instances only one of them solved).

    python benchmarks/default_scenarios.py --seeds 200 sigma=OLD.pt \
        sigma=sigma/policy/weights/sigma.pt

The fleet executes LaCAM's plan where the learned rollout does not solve the instance (the
`fallback` scenario key), so this is the share of default-like runs that the policy itself plans
(`--shield pibt`: in the collision shield, as the fleet plans by default; none: alone).
"""

from __future__ import annotations

import argparse

from sigma.eval import SettingKey, evaluate, prepare_planner
from sigma.eval.compare import mcnemar_exact
from sigma.eval.suite import Case
from sigma.fleet import Scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+", metavar="PLANNER=FILE",
                   help="a learned planner name and its checkpoint, e.g. sigma=policy.pt")
    p.add_argument("--seeds", type=int, default=200, help="scenario seeds 0..N-1 (default 200)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--map-size", type=int, default=Scenario.map_size,
                   help=f"room size (default {Scenario.map_size}, the embedded default's)")
    p.add_argument("--robots", type=int, default=Scenario.robots,
                   help=f"robots (default {Scenario.robots})")
    p.add_argument("--shield", choices=("none", "pibt"), default="none",
                   help="the learned planners' collision shield (default none: the policy "
                        "alone; the fleet's default is pibt)")
    args = p.parse_args()
    base = Scenario(map_size=args.map_size, robots=args.robots)
    cases = [Case(Scenario(map_size=args.map_size, robots=args.robots, seed=s).instance(),
                  "fleet_sim default", s) for s in range(args.seeds)]
    key = SettingKey(base.map_size, base.map_size, "room", base.robots)
    solved: dict[str, list[bool]] = {}
    for spec in args.checkpoints:
        name, sep, path = spec.partition("=")
        if not sep:
            p.error(f"{spec!r}: expected PLANNER=FILE")
        report = evaluate(prepare_planner(name, path, shield=args.shield), {key: cases},
                          workers=args.workers)
        by_seed = {e.index: e.success for e in report.episodes}
        solved[spec] = [by_seed[s] for s in range(args.seeds)]
        m = report.summary()[key]
        print(f"{spec}: SR {100 * m.success_rate:.1f} %  AR {100 * m.arrival_rate:.1f} %  "
              f"EL {m.episode_length:.1f}  (seed 0, the default itself: "
              f"{'solved' if by_seed[0] else 'not solved'})")
    first = args.checkpoints[0]
    for spec in args.checkpoints[1:]:
        only_first = sum(a and not b for a, b in zip(solved[first], solved[spec], strict=True))
        only_this = sum(b and not a for a, b in zip(solved[first], solved[spec], strict=True))
        print(f"{spec} against {first}: solved only by the first {only_first}, only by this "
              f"{only_this}, McNemar p = {mcnemar_exact(only_first, only_this):.2g}")


if __name__ == "__main__":
    main()
