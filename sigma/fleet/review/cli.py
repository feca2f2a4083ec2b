"""`python -m sigma.fleet.review RUN [--plot OUT.png] [--video OUT.mp4] [--json OUT]
[--live [PORT]]`

RUN is a run's log (run.mcap) or its folder (`runs/latest` reviews `runs/latest/run.mcap`).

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
holds. `--live` then serves the log over the Foxglove WebSocket protocol, at its recorded pace
(`sigma.fleet.review.serve`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

from sigma.paths import check_output_file, write_output, writes_fail_not_kill

from ..runlog.live import DEFAULT_PORT, LiveView, linger_seconds
from ..runlog.reader import MAX_LOG_BYTES, RunLog, read_log
from ..scenario import VIDEO_VIEWS
from .checks import (
    exclusivity_violations,
    footprint_margin,
    footprint_violations,
    spacing_checks,
    spacing_rule,
    summarize_log,
)
from .plot import plot, rerender
from .serve import serve_log

INCOMPLETE = 3
"""The exit status of a review of an incomplete or damaged log whose checks all held."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.fleet.review", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path,
                   help="a run's log (run.mcap), or a run folder holding one (runs/latest)")
    p.add_argument("--plot", type=Path, metavar="OUT.png",
                   help="PNG of the trajectories over the map (default: none)")
    p.add_argument("--video", type=Path, metavar="OUT.mp4",
                   help="MP4 re-rendered from the log (default: none)")
    p.add_argument("--video-view", choices=VIDEO_VIEWS, default="plan",
                   help="--video: plan, the drawn plan view; both, with MuJoCo's perspective "
                        "view beside it, rendered offscreen, several times slower (default "
                        "plan)")
    p.add_argument("--json", type=Path, metavar="OUT",
                   help="write the recomputed summary as JSON (default: none)")
    p.add_argument("--max-log-mb", type=float, default=MAX_LOG_BYTES / 2**20,
                   help=f"read at most this many MB of the log, uncompressed (default "
                        f"{MAX_LOG_BYTES // 2**20}; a bigger log is reviewed up to there)")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                   help=f"after the review, serve the log over the Foxglove WebSocket protocol "
                        f"as if it were live (port {DEFAULT_PORT} when none is given; "
                        f"default: not served)")
    p.add_argument("--live-host", default="127.0.0.1",
                   help="address to serve --live on (default 127.0.0.1; 0.0.0.0 for other "
                        "machines of a trusted network)")
    p.add_argument("--pace", type=float, default=1.0,
                   help="--live: times real time the log is played at (default 1)")
    p.add_argument("--live-linger", type=float, metavar="SECONDS",
                   help="--live: keep serving the last state this long after the log's end "
                        "(default: until Ctrl-C from a terminal, 0 from a script)")
    args = p.parse_args(argv)
    writes_fail_not_kill()
    try:
        for option, out in (("--plot", args.plot), ("--video", args.video), ("--json", args.json)):
            check_output_file(out, option)
        if not (math.isfinite(args.max_log_mb) and args.max_log_mb > 0):
            raise ValueError(f"--max-log-mb {args.max_log_mb}: must be a positive number")
        if not (math.isfinite(args.pace) and args.pace > 0):
            raise ValueError(f"--pace {args.pace}: must be a positive number")
        args.live_linger = linger_seconds(args.live_linger)
        if args.live is not None and not 0 <= args.live <= 65535:
            raise ValueError(f"--live: port {args.live} is not in 0..65535")
        args.log = _log_path(args.log)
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
            _written(args.plot, "--plot", lambda: plot(log, args.plot))
            print(f"wrote {args.plot}")
        if args.video:
            frames = _written(args.video, "--video", lambda: rerender(log, args.video,
                                                                       args.video_view))
            print(f"wrote {args.video} ({frames} frames)")
        if args.json:
            write_output(args.json, json.dumps(summary, indent=2), "--json")
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not log.complete or log.warnings:
        covered = f"{log.states[-1][0]:.2f} s" if log.states else "no poses"
        print(f"error: {args.log}: the log is "
              + (f"incomplete ({log.problem})" if not log.complete else "damaged")
              + (f"; {len(log.warnings)} warning{'s' * (len(log.warnings) != 1)} above"
                 if log.warnings else "")
              + f": the checks cover only what it holds (poses up to {covered})",
              file=sys.stderr)
    code = 1 if broken else INCOMPLETE if not log.complete or log.warnings else 0
    if args.live is not None:
        if log.limited:
            print(f"error: --live: {args.log} is past the reader's limits ({log.problem}); "
                  f"it is not served", file=sys.stderr)
            return 2
        try:
            live = LiveView(args.live, args.live_host, name="sigma-fleet review")
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        try:
            serve_log(args.log, live, args.pace, args.live_linger)
        except ValueError as exc:
            print(f"error: --live: {exc}", file=sys.stderr)
            return 2
        finally:
            live.close()
    return code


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


def _log_path(path: Path) -> Path:
    """The log `path` names: itself, or the run.mcap of a run folder; ValueError where a
    folder holds none."""
    if path.is_dir():
        log = path / "run.mcap"
        if not log.is_file():
            raise ValueError(f"{path}: a folder with no run.mcap in it (give a run folder, "
                             f"e.g. runs/latest, or the log file)")
        return log
    return path


def _stat(path: Path) -> tuple | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def _probe(path: Path, option: str) -> None:
    """ValueError naming `option` where `path` cannot be opened for writing (before a writer
    that would say it less clearly: OpenCV not at all, ffmpeg in lines of its own); the file
    is left as it was (one the probe created is removed)."""
    existed = path.exists()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot write it ({exc.strerror})") from None
    os.close(fd)
    if not existed:
        path.unlink(missing_ok=True)


def _written(path: Path, option: str, write):
    """`write()`'s result, where it wrote `path`; ValueError in one line naming `option` and
    the file where it failed or wrote nothing (OpenCV's imwrite says so only in its result;
    the video encoder's ffmpeg ends, and the pipe to it breaks)."""
    before, start_ns = _stat(path), time.time_ns()
    _probe(path, option)
    try:
        result = write()
    except ValueError as exc:  # what the log lacks for this output
        raise ValueError(f"{option} {path}: {exc}") from None
    except OSError as exc:  # BrokenPipeError: ffmpeg could not open the file and ended
        reason = exc.strerror or str(exc).strip().splitlines()[-1:] or [type(exc).__name__]
        raise ValueError(f"{option} {path}: cannot write it ("
                         f"{reason if isinstance(reason, str) else reason[0]})") from None
    except RuntimeError as exc:
        raise ValueError(f"{option} {path}: cannot write it ({exc})") from None
    after = _stat(path)
    if after is not None and not path.is_file():  # a device, a pipe: nothing to compare
        return result
    # unchanged: a file that was there and was not rewritten (a file written in the last
    # seconds may keep its time stamp on a coarse file system: taken as rewritten)
    stale = after == before and after is not None and after[1] < start_ns - 2_000_000_000
    if after is None or stale or after[2] == 0:
        reason = "nothing was written" if os.access(path.parent, os.W_OK) or after \
            else "the folder is not writable"
        raise ValueError(f"{option} {path}: cannot write it ({reason})")
    return result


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
