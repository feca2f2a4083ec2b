"""`python -m sigma.eval`: evaluate planners on test sets in the paper's protocol and print the
paper's results table (EL / AR / SR per map size and agent count, plus the makespan lower bound).

    python -m sigma.eval --planner sigma [--checkpoint FILE] --testset PATH... [--limit N]
                         [--workers K] [--batch B] [--json OUT] [--markdown OUT]
    python -m sigma.eval --planner sigma pibt lacam --suite 40 --limit 20 --workers 2
    python -m sigma.eval --planner lacam --testset maps/random-32-32-10-random-*.scen --agents 16 32

Planners: sigma, dhc, es, wp, fi (learned: a checkpoint, by default the one shipped in
sigma/policy/weights/<name>.pt), pibt, lacam (classical: --time-limit per instance). Several
planners share one table; --checkpoint FILE... is given to the learned ones in order.
Test sets: project .npz files or a shipped set's short name (room-40-8), SIGMA/DHC pickles
(.pth/.pkl), MovingAI .scen files (with --agents N...: one setting per count), POGEMA's map
families pogema-random and pogema-mazes (with --agents N...; extra pogema; their step limit,
128, is the default there, and the table adds POGEMA's sum of costs); --suite SIZE... adds
every shipped set of those map sizes (only the --agents counts, if given).
--limit N keeps the first N instances of each setting. Learned planners roll out --batch B
episodes of a setting together (one network forward per step for all of them; 1: one episode at
a time); in float32 the episodes come out as one-episode rollouts, for any --batch and
--workers (how far that is guaranteed: sigma.eval.runner). --shield pibt runs the learned
planners inside the collision shield (sigma.planners.Shield; the rows are then named
"sigma + pibt shield"); the default, none, is the paper's protocol; --shield none pibt runs
each learned planner both ways, side by side. Progress goes to stderr.
Exit status: 0 done, 2 bad input (a one-line message on stderr).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from sigma.planners import SHIELD_MODES

from . import (
    DEFAULT_BATCH,
    LEARNED,
    PLANNER_NAMES,
    EvalError,
    ProgressPrinter,
    check_output,
    evaluate,
    format_table,
    load_suite,
    prepare_planner,
    to_json,
    to_markdown,
)
from .runner import shielded_label
from .suite import is_pogema_family

DEFAULT_SUITE = 40
"""The map size evaluated where neither --testset nor --suite is given: the paper's 40 x 40."""

POGEMA_STEPS = 128
"""POGEMA's episode length on its map families (`sigma.interop.pogema_env.FAMILY_STEPS`)."""


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage plus message
        raise _UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m sigma.eval", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--planner", nargs="+", default=["sigma"], metavar="NAME",
                   help=f"one or more of {', '.join(PLANNER_NAMES)} (default sigma)")
    p.add_argument("--checkpoint", nargs="+", type=Path, default=[], metavar="FILE",
                   help="checkpoints of the learned planners, in order (default: shipped)")
    p.add_argument("--testset", nargs="+", action="extend", default=[], metavar="PATH",
                   help="test-set files (.npz, .pth/.pkl, .scen) or shipped names (room-40-8)")
    p.add_argument("--suite", nargs="+", type=int, default=[], metavar="SIZE",
                   help="every shipped room test set of these map sizes (20, 40, 60; default "
                        "40 where no --testset is given either)")
    p.add_argument("--agents", nargs="+", type=int, default=None, metavar="N",
                   help="agent counts: of each .scen and POGEMA family (required for them); "
                        "filters --suite; must include the count of any other set given")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="first N instances per setting")
    p.add_argument("--workers", type=int, default=1, metavar="K",
                   help="worker processes (default 1)")
    p.add_argument("--batch", type=int, default=DEFAULT_BATCH, metavar="B",
                   help=f"episodes a learned planner rolls out together (default "
                        f"{DEFAULT_BATCH}; 1: one at a time)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="episode step limit (default 512; 128 when every test set is a POGEMA "
                        "family, as POGEMA's protocol)")
    p.add_argument("--time-limit", type=float, default=10.0,
                   help="seconds per instance for classical planners (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the planners and of torch")
    p.add_argument("--precision", choices=("float32", "bfloat16", "auto"), default="float32",
                   help="learned policies' encoder precision (default float32, in which batched "
                        "episodes equal one-by-one ones; auto: bfloat16 where the CPU runs it "
                        "natively, as the fleet decides)")
    p.add_argument("--device", default="auto", metavar="DEVICE",
                   help="where learned policies' networks run: auto (default: a GPU where torch "
                        "sees one, else the CPU), cpu, cuda or cuda:N")
    p.add_argument("--shield", nargs="+", choices=SHIELD_MODES, default=["none"],
                   metavar="MODE",
                   help="learned planners' collision shield: none (default, the paper's "
                        "protocol) or pibt (PIBT with the policy's preferences; "
                        "sigma.planners.Shield); several (none pibt): each learned planner "
                        "once in each, side by side")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the full report as JSON")
    p.add_argument("--markdown", type=Path, metavar="OUT", help="write the table as markdown")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def _prepare(args: argparse.Namespace) -> list:
    unknown = [n for n in args.planner if n not in PLANNER_NAMES]
    if unknown:
        raise EvalError(f"unknown planner {unknown[0]!r} (choose from {', '.join(PLANNER_NAMES)})")
    learned = [n for n in args.planner if n in LEARNED]
    if args.checkpoint and len(args.checkpoint) != len(learned):
        raise EvalError(f"{len(args.checkpoint)} checkpoint(s) for {len(learned)} learned "
                        f"planner(s) ({', '.join(learned) or 'none'}): give one per learned "
                        f"planner, in order, or none for the shipped ones")
    checkpoints = iter(args.checkpoint)
    repeated = {n for n, c in Counter(args.planner).items() if c > 1}
    specs = []
    shields = list(dict.fromkeys(args.shield))
    for name in args.planner:
        ckpt = next(checkpoints, None) if name in LEARNED else None
        for shield in shields if name in LEARNED else ["none"]:
            label = shielded_label(name, shield) if name in LEARNED else name
            if name in repeated and ckpt is not None:
                label = f"{label} ({ckpt.stem})"
            specs.append(prepare_planner(name, ckpt, precision=args.precision,
                                         time_limit=args.time_limit, label=label,
                                         shield=shield if name in LEARNED else "none",
                                         device=args.device))
    return specs


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.workers < 1:
            raise EvalError(f"--workers must be >= 1, got {args.workers}")
        if args.batch < 1:
            raise EvalError(f"--batch must be >= 1, got {args.batch}")
        if args.max_steps is None:
            families = [t for t in args.testset if is_pogema_family(t)]
            if families and (args.suite or len(families) < len(args.testset)):
                raise EvalError(f"{families[0]} runs {POGEMA_STEPS} steps (POGEMA's protocol), "
                                f"the other test sets 512: give --max-steps for all of them, or "
                                f"evaluate them apart")
            args.max_steps = POGEMA_STEPS if families else 512
        if args.max_steps < 1:
            raise EvalError(f"--max-steps must be >= 1, got {args.max_steps}")
        if args.seed < 0:
            raise EvalError(f"--seed must be >= 0, got {args.seed}")
        if not args.time_limit > 0:
            raise EvalError(f"--time-limit must be positive, got {args.time_limit}")
        check_output(args.json, "--json")
        check_output(args.markdown, "--markdown")
        # Neither given: the paper's main setting, the shipped 40 x 40 room sets.
        suite = args.suite if args.suite or args.testset else [DEFAULT_SUITE]
        cases = load_suite(args.testset, suite, args.agents, args.limit)
        specs = _prepare(args)
    except (_UsageError, EvalError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    total = sum(len(c) for c in cases.values())
    reports = []
    for spec in specs:
        progress = None if args.quiet else ProgressPrinter(spec.label)
        report = evaluate(spec, cases, workers=args.workers, batch=args.batch,
                          max_steps=args.max_steps, seed=args.seed, progress=progress)
        reports.append(report)
        info = spec.checkpoint_info
        if info is not None:
            updates = f", {info.meta['updates']} updates" if "updates" in info.meta else ""
            what = f"checkpoint {info.path} (sha256 {info.sha256[:12]}, {info.variant}{updates})"
            changed = [e.shield_changed for e in report.episodes if e.shield_changed is not None]
            if changed:
                what += (f", {spec.shield} shield changed {100 * sum(changed) / len(changed):.1f} "
                         f"% of actions")
        else:
            what = f"time limit {spec.time_limit:g} s per instance"
        print(f"# {spec.label}: {what}; {total} episodes in {len(cases)} settings, "
              f"{report.wall_s:.1f} s, {report.episodes_per_s:.2f} episodes/s, "
              f"{report.workers} worker(s)"
              + (f", batch {report.batch}" if spec.learned else ""))
    print()
    print(format_table(reports), end="")
    config = {
        "argv": list(sys.argv[1:] if argv is None else argv),
        "planners": args.planner,
        "checkpoints": [str(c) for c in args.checkpoint],
        "testsets": list(dict.fromkeys(c.source for cs in cases.values() for c in cs)),
        "suite": args.suite,
        "agents": args.agents,
        "limit": args.limit,
        "workers": args.workers,
        "batch": args.batch,
        "max_steps": args.max_steps,
        "time_limit_s": args.time_limit,
        "seed": args.seed,
        "precision": args.precision,
        "device": sorted({s.device for s in specs if s.learned}) or None,
        "shield": args.shield[0] if len(args.shield) == 1 else args.shield,
    }
    try:
        if args.json:
            args.json.write_text(to_json(reports, config))
        if args.markdown:
            args.markdown.write_text(to_markdown(reports))
    except OSError as exc:  # checked before the run; the folder may have gone since
        print(f"error: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
