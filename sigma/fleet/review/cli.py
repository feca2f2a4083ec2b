"""`python -m sigma.fleet.review RUN.mcap [--plot OUT.png] [--video OUT.mp4] [--json OUT]`

Reviews a run from its log alone (protobuf logs, and the JSON logs written before December
2026): the summary recomputed from the recorded events; that no cell was ever held by two
robots at once (hand-off runs) and that every recorded footprint stayed inside the cells its
robot held; the spacing rule's checks (footprints apart, the plan's order at every cell,
followers' stopping distance); a per-robot table, a plot of the trajectories over the map, and
a video re-rendered from the recorded poses (no re-simulation). A truncated log (a killed run)
is read as far as it goes, and the review says what it recovered. Exit 0 where every check
held, 1 where one broke, 2 where the log could not be reviewed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from sigma.paths import check_output_file

from ..runlog.reader import RunLog, read_log
from .checks import (
    exclusivity_violations,
    footprint_margin,
    footprint_violations,
    spacing_checks,
    spacing_rule,
    summarize_log,
)
from .plot import plot, rerender


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.fleet.review", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path)
    p.add_argument("--plot", type=Path, help="PNG of the trajectories over the map")
    p.add_argument("--video", type=Path, help="MP4 re-rendered from the log")
    p.add_argument("--json", type=Path, help="write the recomputed summary as JSON")
    args = p.parse_args(argv)
    try:
        for option, out in (("--plot", args.plot), ("--video", args.video), ("--json", args.json)):
            check_output_file(out, option)
        log = _open(args.log)
        summary = summarize_log(log)
        spacing = _rule(log, args.log)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.log}: {summary['robots']} robots, planner {summary['planner']}, "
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
    try:
        if args.plot:
            plot(log, args.plot)
            print(f"wrote {args.plot}")
        if args.video:
            frames = rerender(log, args.video)
            print(f"wrote {args.video} ({frames} frames)")
    except ValueError as exc:
        print(f"error: {args.log}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0 if not broken else 1


def _open(path: Path) -> RunLog:
    """The log, with a plan in it; says on stdout where it is incomplete. ValueError and
    FileNotFoundError name what is wrong."""
    try:
        log = read_log(path)
    except OSError as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    if log.plan is None:
        raise ValueError(f"{path}: no plan in the log ({log.messages} messages read"
                         + (f"; {log.problem}" if log.problem else "") + ")")
    if not log.complete:
        print(f"warning: {path} is incomplete ({log.problem}); recovered {log.messages} "
              f"messages up to t = {log.states[-1][0] if log.states else 0:.2f} s")
    return log


def _rule(log: RunLog, path: Path):
    try:
        return spacing_rule(log)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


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
