"""`python -m sigma.fleet.review RUN.mcap [--plot OUT.png] [--video OUT.mp4] [--json OUT]`

Reviews a run from its log alone (protobuf logs, and the JSON logs written before December
2026): the summary recomputed from the recorded events; that no cell was ever held by two
robots at once (hand-off runs) and that every recorded footprint stayed inside the cells its
robot held; the spacing rule's checks (footprints apart, the plan's order at every cell,
followers' stopping distance); a per-robot table, a plot of the trajectories over the map, and
a video re-rendered from the recorded poses (no re-simulation). A truncated log (a killed run)
is read as far as it goes, and the review says what it recovered; a log past the reader's
limits (`sigma.fleet.runlog.reader`: a decompression bomb, or a log bigger than the review takes
by default, `--max-log-mb`) is read up to the limit. Exit 0 where the log is whole and every
check held, 1 where a check broke, 2 where the log could not be reviewed (or an output could
not be written), 3 where the log is incomplete or damaged and every check held on what it
holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from sigma.paths import check_output_file, write_output, writes_fail_not_kill

from ..runlog.reader import MAX_LOG_BYTES, RunLog, read_log
from .checks import (
    exclusivity_violations,
    footprint_margin,
    footprint_violations,
    spacing_checks,
    spacing_rule,
    summarize_log,
)
from .plot import plot, rerender

INCOMPLETE = 3
"""The exit status of a review of an incomplete or damaged log whose checks all held."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.fleet.review", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path)
    p.add_argument("--plot", type=Path, help="PNG of the trajectories over the map")
    p.add_argument("--video", type=Path, help="MP4 re-rendered from the log")
    p.add_argument("--json", type=Path, help="write the recomputed summary as JSON")
    p.add_argument("--max-log-mb", type=float, default=MAX_LOG_BYTES / 2**20,
                   help=f"read at most this many MB of the log, uncompressed (default "
                        f"{MAX_LOG_BYTES // 2**20}; a bigger log is reviewed up to there)")
    args = p.parse_args(argv)
    writes_fail_not_kill()
    try:
        for option, out in (("--plot", args.plot), ("--video", args.video), ("--json", args.json)):
            check_output_file(out, option)
        if not (math.isfinite(args.max_log_mb) and args.max_log_mb > 0):
            raise ValueError(f"--max-log-mb {args.max_log_mb}: must be a positive number")
        log = _open(args.log, int(args.max_log_mb * 2**20))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        summary, broken = _review(log, args.log)
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        # what the reader's checks of the content let through: said, never a traceback
        what = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
        print(f"error: {args.log}: the review cannot use this log ({what})", file=sys.stderr)
        return 2
    try:
        if args.plot:
            plot(log, args.plot)
            print(f"wrote {args.plot}")
        if args.video:
            frames = rerender(log, args.video)
            print(f"wrote {args.video} ({frames} frames)")
        if args.json:
            write_output(args.json, json.dumps(summary, indent=2), "--json")
    except (ValueError, RuntimeError) as exc:
        print(f"error: {args.log}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write {exc.filename or 'an output'} ({exc.strerror})",
              file=sys.stderr)
        return 2
    if not log.complete or log.warnings:
        covered = f"{log.states[-1][0]:.2f} s" if log.states else "no poses"
        print(f"error: {args.log}: the log is "
              + (f"incomplete ({log.problem})" if not log.complete else "damaged")
              + (f"; {len(log.warnings)} warning{'s' * (len(log.warnings) != 1)} above"
                 if log.warnings else "")
              + f": the checks cover only what it holds (poses up to {covered})",
              file=sys.stderr)
    if broken:
        return 1
    return INCOMPLETE if not log.complete or log.warnings else 0


def _review(log: RunLog, path: Path) -> tuple[dict, int]:
    """The summary recomputed and every check printed; the summary and the checks broken.
    ValueError (and what slipped past the reader's checks) where the log's content does not
    allow it."""
    summary = summarize_log(log)
    spacing = spacing_rule(log)
    print(f"{path}: {summary['robots']} robots, planner {summary['planner']}, "
          f"{summary['sim_s']:.1f} sim s, {summary['messages']} messages")
    print(f"success {summary['success']}, makespan {summary['makespan_steps']} steps / "
          + (f"{summary['makespan_s']:.2f} s" if summary["makespan_s"] is not None
             else "not finished")
          + f", contacts robot-robot {summary['robot_robot_contacts']} robot-wall "
            f"{summary['robot_wall_contacts']}")
    broken = _exclusivity(log, summary, spacing) + _footprints(log, summary)
    broken += _spacing(log, summary, spacing)
    print(" robot  arrival (s)  distance (m)")
    for i, (a, d) in enumerate(zip(summary["arrival_s"], summary["distance_m"], strict=True)):
        print(f" {i:5d}  {'-' if a is None else f'{a:10.2f}':>11}  {d:12.2f}")
    summary["log_problem"] = log.problem or None
    summary["log_warnings"] = log.warnings
    return summary, broken


def _open(path: Path, max_bytes: int = MAX_LOG_BYTES) -> RunLog:
    """The log, with a plan in it; says on stdout where it is incomplete, and what it
    skipped. ValueError and FileNotFoundError name what is wrong."""
    try:
        log = read_log(path, max_bytes=max_bytes)
    except OSError as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    if log.plan is None:
        raise ValueError(f"{path}: no usable plan in the log ({log.messages} messages read"
                         + (f"; {log.problem}" if log.problem else "") + ")")
    if not log.complete:
        print(f"warning: {path} is incomplete ({log.problem}); recovered {log.messages} "
              f"messages up to t = {log.states[-1][0] if log.states else 0:.2f} s")
    for warning in log.warnings:
        print(f"warning: {path}: {warning}")
    return log


def _exclusivity(log: RunLog, summary: dict, spacing) -> int:
    """Cell exclusivity, the rule of hand-off runs and older logs; the violations found."""
    # Following robots share cells by design.
    if spacing is not None and spacing[1] == "follow":
        summary["cell_exclusivity_violations"] = None
        print("cell exclusivity: not the rule of this run (robots follow at a safe distance)")
        return 0
    violations = exclusivity_violations(log)
    summary["cell_exclusivity_violations"] = len(violations)
    print("cell exclusivity: " + ("held over the whole run" if not violations else
                                  f"{len(violations)} violations"))
    for v in violations[:10]:
        print(f"  {v}")
    return len(violations)


def _footprints(log: RunLog, summary: dict) -> int:
    """Footprints inside the held cells; the poses outside."""
    from robots.mecanum.params import RobotParams

    chassis = RobotParams.load().chassis
    outside, where = footprint_violations(log, chassis.length / 2, chassis.width / 2)
    summary["footprint_outside_held_cells"] = outside
    margin = footprint_margin(log, chassis.length / 2, chassis.width / 2)
    summary["footprint_margin_m"] = margin
    print("footprints: " + (f"inside the held cells at all {len(log.states)} recorded poses"
                            if not outside else f"{outside} poses outside the held cells")
          + ("" if margin is None else
             f" (closest: {margin * 1000:.1f} mm from a cell not held)" if margin >= 0 else
             f" (deepest: {-margin * 1000:.1f} mm into a cell not held)"))
    for v in where[:10]:
        print(f"  {v}")
    return outside


def _spacing(log: RunLog, summary: dict, spacing) -> int:
    """The spacing rule's checks, where the log records the rule; the checks broken."""
    if spacing is None:
        return 0
    rule, handoff = spacing
    checks = spacing_checks(log, rule, handoff)
    summary["spacing_checks"] = [dataclasses.asdict(c) for c in checks]
    print(f"spacing rule ({handoff} hand-offs, margin {1000 * rule.margin:.0f} mm, "
          f"reaction {1000 * rule.reaction_s:.0f} ms, braking "
          f"{rule.brake:g} / {rule.hardest_brake:g} m/s^2):")
    for c in checks:
        print(f"  {c.name}: " + ("held" if c.held else f"BROKEN ({c.count} cases)")
              + f"; {c.worst}")
    return sum(not c.held for c in checks)
