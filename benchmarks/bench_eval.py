"""Wall time of `sigma.eval` over the full 40 x 40 suite (6 settings x 200 instances, 512-step
limit) for one checkpoint, at one or more worker counts and batch sizes: wall time, CPU time and
episodes per second, plus each setting's EL / AR / SR so runs can be checked against each other
(in float32 they must agree across workers and batches).

    python benchmarks/bench_eval.py [CHECKPOINT] [--planner sigma] [--workers 1 2]
                                    [--batch 1 16] [--agents N...] [--limit N] [--repeat R]
                                    [--precision float32|bfloat16] [--json OUT]

With no checkpoint, the shipped one of the planner (sigma/policy/weights/<planner>.pt).
`--limit N` takes the first N instances of each setting and `--agents` only those agent counts,
to try it small. `--repeat R` runs every (workers, batch) pair R times, round-robin, and prints
each run: on a loaded machine, compare the runs of one round, or the medians (the last lines).
CPU time counts this process and its finished worker processes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from sigma.eval import (
    DEFAULT_BATCH,
    EvalError,
    ProgressPrinter,
    evaluate,
    load_suite,
    prepare_planner,
    to_json,
)


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", type=Path, default=None)
    p.add_argument("--planner", default="sigma", help="a learned planner or pibt / lacam")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--batch", type=int, nargs="+", default=[DEFAULT_BATCH],
                   help=f"episodes rolled out together (default {DEFAULT_BATCH}; 1: one by one)")
    p.add_argument("--limit", type=int, default=None, help="instances per setting (all: 200)")
    p.add_argument("--size", type=int, default=40, help="map size of the suite (default 40)")
    p.add_argument("--agents", type=int, nargs="+", default=None,
                   help="only these agent counts of the suite")
    p.add_argument("--max-steps", type=int, default=512, help="episode step limit (default 512)")
    p.add_argument("--repeat", type=int, default=1, help="runs of every configuration")
    p.add_argument("--precision", choices=("float32", "bfloat16"), default="float32")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", type=Path, help="write the last run's full report here")
    args = p.parse_args()
    try:
        cases = load_suite(suite=[args.size], agents=args.agents, limit=args.limit)
        spec = prepare_planner(args.planner, args.checkpoint, precision=args.precision)
        for name in ("workers", "batch"):
            if any(v < 1 for v in getattr(args, name)):
                raise EvalError(f"--{name} must be >= 1, got {getattr(args, name)}")
        if args.repeat < 1 or args.max_steps < 1:
            raise EvalError("--repeat and --max-steps must be >= 1")
    except EvalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    total = sum(len(c) for c in cases.values())
    info = spec.checkpoint_info
    print(f"# bench_eval: {platform.machine()}, {os.cpu_count()} cores, "
          f"{time.strftime('%Y-%m-%d')}; planner {spec.label} ({args.precision})"
          + (f", checkpoint {info.path} (sha256 {info.sha256[:12]})" if info else "")
          + f"; {args.size} x {args.size} suite, {len(cases)} settings, {total} episodes, "
            f"{args.max_steps}-step limit")
    print("| run | workers | batch | wall (s) | CPU (s) | episodes/s | "
          "EL / AR / SR per agent count |")
    print("|---|---|---|---|---|---|---|")
    report = None
    rates: dict[tuple[int, int], list[float]] = {}
    for run in range(1, args.repeat + 1):
        for workers in args.workers:
            for batch in args.batch:
                progress = None if args.quiet else ProgressPrinter(
                    f"{workers} worker(s), batch {batch}", every_s=10.0)
                cpu0 = _cpu_s()
                report = evaluate(spec, cases, workers=workers, batch=batch,
                                  max_steps=args.max_steps, progress=progress)
                cpu = _cpu_s() - cpu0
                rates.setdefault((workers, batch), []).append(report.episodes_per_s)
                metrics = "; ".join(
                    f"{s.n_agents}: {m.episode_length:.1f} / {100 * m.arrival_rate:.1f}% / "
                    f"{100 * m.success_rate:.1f}%" for s, m in report.summary().items())
                print(f"| {run} | {workers} | {batch} | {report.wall_s:.1f} | {cpu:.1f} | "
                      f"{report.episodes_per_s:.3f} | {metrics} |", flush=True)
    if args.repeat > 1 or len(rates) > 1:
        base_key = next(iter(rates))
        base = statistics.median(rates[base_key])
        print(f"\nmedian episodes/s over {args.repeat} run(s), relative to workers "
              f"{base_key[0]}, batch {base_key[1]}:")
        for (workers, batch), values in rates.items():
            med = statistics.median(values)
            print(f"  workers {workers}, batch {batch}: {med:.3f} episodes/s, x{med / base:.2f}")
    if args.json and report is not None:
        args.json.write_text(to_json([report], {"benchmark": "bench_eval", **{
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
