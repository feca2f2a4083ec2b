"""Wall time of `sigma.eval` over the full 40 x 40 suite (6 settings x 200 instances, 512-step
limit) for one checkpoint, at one or more worker counts: wall time and episodes per second,
plus each setting's EL / AR / SR so runs can be checked against each other.

    python benchmarks/bench_eval.py [CHECKPOINT] [--planner sigma] [--workers 1 2]
                                    [--limit N] [--precision float32|bfloat16] [--json OUT]

With no checkpoint, the shipped one of the planner (sigma/policy/weights/<planner>.pt).
`--limit N` takes the first N instances of each setting, to try it small.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from sigma.eval import (
    EvalError,
    ProgressPrinter,
    evaluate,
    load_suite,
    prepare_planner,
    to_json,
)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", type=Path, default=None)
    p.add_argument("--planner", default="sigma", help="a learned planner or pibt / lacam")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--limit", type=int, default=None, help="instances per setting (all: 200)")
    p.add_argument("--size", type=int, default=40, help="map size of the suite (default 40)")
    p.add_argument("--precision", choices=("float32", "bfloat16"), default="float32")
    p.add_argument("--json", type=Path, help="write the last run's full report here")
    args = p.parse_args()
    try:
        cases = load_suite(suite=[args.size], limit=args.limit)
        spec = prepare_planner(args.planner, args.checkpoint, precision=args.precision)
        if any(w < 1 for w in args.workers):
            raise EvalError(f"--workers must be >= 1, got {args.workers}")
    except EvalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    total = sum(len(c) for c in cases.values())
    info = spec.checkpoint_info
    print(f"# bench_eval: {platform.machine()}, {os.cpu_count()} cores, "
          f"{time.strftime('%Y-%m-%d')}; planner {spec.label}"
          + (f", checkpoint {info.path} (sha256 {info.sha256[:12]})" if info else "")
          + f"; {args.size} x {args.size} suite, {len(cases)} settings, {total} episodes")
    print("| workers | wall (s) | episodes/s | EL / AR / SR per agent count |")
    print("|---|---|---|---|")
    report = None
    for workers in args.workers:
        report = evaluate(spec, cases, workers=workers, max_steps=512,
                          progress=ProgressPrinter(f"{workers} worker(s)", every_s=10.0))
        metrics = "; ".join(
            f"{s.n_agents}: {m.episode_length:.1f} / {100 * m.arrival_rate:.1f}% / "
            f"{100 * m.success_rate:.1f}%" for s, m in report.summary().items())
        print(f"| {workers} | {report.wall_s:.1f} | {report.episodes_per_s:.2f} | {metrics} |",
              flush=True)
    if args.json and report is not None:
        args.json.write_text(to_json([report], {"benchmark": "bench_eval", **{
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
