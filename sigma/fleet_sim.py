"""`python -m sigma.fleet_sim`: SIGMA plans on the grid, mecanum robots in MuJoCo drive the
plan, the run is logged to MCAP (open it in Foxglove).

With no arguments it runs the embedded default: a generated 16 x 16 room, 6 robots, the shipped
SIGMA policy in its collision shield (`--shield pibt`: PIBT with the policy's preferences),
planar robots, and writes runs/<timestamp>/run.mcap (and points runs/latest at that folder).
Flags override the scenario; `--scenario FILE` reads a YAML of `sigma.fleet.Scenario` keys
(unknown keys are rejected). Where the learned policy does not solve the instance on the grid,
the robots execute LaCAM's plan (`--fallback lacam`, the default) and the summary says so.

`--backend hardware --config bridge.yaml` drives real robots through the hardware bridge
(OptiTrack poses over NatNet, twists over the robot command link; see hw_bridge); the same
fleet code, watchdog and log as in simulation. Press Enter to e-stop every robot at once.

`--live [PORT]` serves the run to Foxglove while it runs (the log's channels over the Foxglove
WebSocket protocol; a simulated run then keeps real time, `--pace` to change that).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

from sigma.fleet import describe, run_fleet
from sigma.fleet.backend import BackendFactory, MujocoBackend
from sigma.fleet.runlog.live import DEFAULT_PORT, linger_seconds
from sigma.fleet.scenario import (
    FIDELITIES,
    HANDOFFS,
    PLANNERS,
    SHIELDS,
    TRACKINGS,
    VIDEO_VIEWS,
    Scenario,
)
from sigma.paths import check_output_file, write_output, writes_fail_not_kill


def _stop_like_ctrl_c() -> None:
    """SIGTERM and SIGHUP end a run as Ctrl-C does: zero twist to every robot, the summary and
    the log finished. (By default they kill the process at once: a hardware run would send no
    stop, a log would have no summary or index.)"""
    def interrupt(signum, frame) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    if threading.current_thread() is threading.main_thread():
        for name in ("SIGTERM", "SIGHUP"):
            num = getattr(signal, name, None)
            # ignored stays ignored: `nohup python -m sigma.fleet_sim` outlives its terminal
            if num is not None and signal.getsignal(num) is not signal.SIG_IGN:
                signal.signal(num, interrupt)


def build_parser() -> argparse.ArgumentParser:
    """The command line: every flag with its help and its default (the scenario's defaults,
    `Scenario()`; a flag not given leaves the `--scenario` file's value)."""
    d = Scenario()
    p = argparse.ArgumentParser(prog="python -m sigma.fleet_sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path,
                   help="YAML of sigma.fleet.Scenario keys; the flags below override it "
                        "(default: the embedded scenario)")
    p.add_argument("--map", help=f"room | random | a MovingAI .map | a test-set or .scen file "
                                 f"(default {d.map})")
    p.add_argument("--map-size", type=int, metavar="CELLS",
                   help=f"side of a generated room or random map, in cells (default "
                        f"{d.map_size})")
    p.add_argument("--index", type=int, dest="instance_index", metavar="I",
                   help=f"instance of a test set or .scen file (default {d.instance_index})")
    p.add_argument("--seed", type=int,
                   help=f"seed of the generated map, starts and goals (default {d.seed})")
    p.add_argument("--robots", type=int, metavar="N",
                   help=f"number of robots (default {d.robots})")
    p.add_argument("--planner", choices=PLANNERS, help=f"grid planner (default {d.planner})")
    p.add_argument("--checkpoint",
                   help="policy checkpoint for --planner sigma/dhc (default: the shipped one); "
                        "the project's format or the SIGMA authors' published .pth files")
    p.add_argument("--device", default=None, metavar="DEVICE",
                   help="where the policy's network runs: cpu (default), auto, cuda or cuda:N")
    p.add_argument("--shield", choices=SHIELDS,
                   help="sigma/dhc's collision shield: pibt (PIBT with the policy's "
                        "preferences, never a conflict) or none (the greedy policy alone) "
                        f"(default {d.shield})")
    p.add_argument("--fallback", choices=("lacam", "none"),
                   help="when SIGMA/DHC do not solve the instance on the grid: execute LaCAM's "
                        f"plan or the learned rollout as it is (default {d.fallback})")
    p.add_argument("--fidelity", choices=FIDELITIES,
                   help=f"robot model in MuJoCo (default {d.fidelity})")
    p.add_argument("--tracking", choices=TRACKINGS,
                   help="envelope (robots drive as fast as they can while able to stop inside "
                        "their granted cells) or centre (the stop-and-go tracker before it, "
                        f"for comparisons) (default {d.tracking})")
    p.add_argument("--handoff", choices=HANDOFFS,
                   help="follow (a robot follows the one ahead on its line at its stopping "
                        "distance) or cell (whole-cell hand-offs only, the rule before it, for "
                        f"comparisons) (default {d.handoff})")
    p.add_argument("--time-limit", type=float, dest="time_limit_s", metavar="S",
                   help="simulated seconds (default: follows the plan, a margin over the "
                        "least time any execution that keeps cells exclusive needs)")
    p.add_argument("--out", type=Path, help="output folder (default runs/<timestamp>)")
    p.add_argument("--video", action="store_true", default=None,
                   help=f"also write video.mp4 (default {'on' if d.video else 'off'})")
    p.add_argument("--video-view", choices=VIDEO_VIEWS,
                   help=f"plan: the drawn plan view (numbered robots, paths, goals), cheap; "
                        f"both: with MuJoCo's perspective view beside it, rendered offscreen, "
                        f"several times slower (default {d.video_view})")
    p.add_argument("--summary-json", type=Path, metavar="FILE",
                   help="write the summary as one JSON object (default: none)")
    p.add_argument("--backend", choices=BACKENDS, default="mujoco",
                   help="simulated robots or real ones through the hardware bridge "
                        "(default %(default)s)")
    p.add_argument("--config", type=Path,
                   help="bridge.yaml for --backend hardware (default: none)")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                   help=f"serve the run to Foxglove while it runs (WebSocket, port "
                        f"{DEFAULT_PORT} if none given; 0 picks a free one) (default: off)")
    p.add_argument("--live-host", default="127.0.0.1",
                   help="address --live binds to (default %(default)s; the protocol has no "
                        "authentication, so open it only on a trusted network)")
    p.add_argument("--live-linger", type=float, default=None, metavar="SECONDS",
                   help="with --live: keep serving the run's last state this long after it "
                        "ends (default: until Ctrl-C from a terminal, 0 from a script; 0: stop "
                        "with the run; inf: until Ctrl-C)")
    p.add_argument("--pace", type=float,
                   help="simulated seconds per wall second (default: 1 with --live, as fast "
                        "as it goes otherwise)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress display (default: a bar on a terminal, a line every "
                        "10 s otherwise)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    _stop_like_ctrl_c()
    writes_fail_not_kill()  # past `ulimit -f`: a write error, said; not a silent SIGXFSZ
    try:
        check_output_file(args.summary_json, "--summary-json")
        scenario = Scenario.from_yaml(args.scenario) if args.scenario else Scenario()
        overrides = {k: getattr(args, k) for k in (
            "map", "map_size", "instance_index", "seed", "robots", "planner", "checkpoint",
            "device", "shield", "fallback", "fidelity", "tracking", "handoff", "time_limit_s",
            "video", "video_view")}
        scenario = Scenario.from_dict({**scenario.to_dict(),
                                       **{k: v for k, v in overrides.items() if v is not None}},
                                      where="command line")
        out = args.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
        for name in ("run.mcap", "video.mp4") if scenario.video else ("run.mcap",):
            check_output_file(out / name, "--out", folder_made_later=True)
        factory = make_backend(args.backend, args.config)
        args.live_linger = linger_seconds(args.live_linger)
        if args.pace is not None and not (args.pace > 0 and math.isfinite(args.pace)):
            raise ValueError(f"--pace {args.pace}: must be a positive number")
        if args.pace is not None and args.backend == "hardware":
            raise ValueError("--pace: real robots keep real time (it is for --backend mujoco)")
        pace = args.pace if args.pace is not None else \
            1.0 if args.live is not None and args.backend == "mujoco" else None
        estop = _estop_on_enter() if args.backend == "hardware" else None
        live = None
        if args.live is not None:
            from sigma.fleet.runlog.live import LiveView

            live = LiveView(args.live, args.live_host)
            print(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)",
                  flush=True)
        try:
            summary = run_fleet(scenario, out, progress=not args.quiet, backend=factory,
                                estop=estop, live=live, pace=pace)
        except BaseException:
            if live is not None:
                live.close()
            raise
        if args.out is None:
            _point_latest(out)
    except (ValueError, RuntimeError, FileNotFoundError, TimeoutError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemError) as exc:  # before the loop (planning, connecting)
        # Ctrl-C while numba compiles or loads a kernel comes out of it as a SystemError
        # caused by the KeyboardInterrupt; any other SystemError is a bug, shown as one.
        if isinstance(exc, SystemError) and not isinstance(exc.__cause__, KeyboardInterrupt):
            raise
        print("interrupted before the robots started", file=sys.stderr)
        return 130
    code = _report(summary, args.summary_json)
    if live is not None:
        try:
            if not summary.get("interrupted"):  # Ctrl-C during the run: the user wants out
                live.linger(args.live_linger)
        finally:
            live.close()
    return code


def _report(summary: dict, summary_json: Path | None) -> int:
    """Print the summary and write it to `summary_json`, whatever became of the log; a log
    that could not be written, or is gone, is said (the summary then names none) and the exit
    is 2, as for an output that cannot be written."""
    log = summary.get("log")
    if log and not Path(log).is_file():  # removed since the log was closed
        summary["log"], summary["log_error"] = None, f"{log}: the file no longer exists"
    shown = summary if summary.get("log") or not summary.get("log_error") else \
        {**summary, "log": f"not written ({summary['log_error']})"}
    print(describe(shown), flush=True)
    code = 0 if summary["success"] else 1
    if summary_json:
        try:  # checked before the run; the folder may have gone since, the disk filled up
            write_output(summary_json, json.dumps(summary, indent=2), "--summary-json")
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            code = 2
    if summary.get("log_error"):
        print(f"error: the run log could not be written: {summary['log_error']}",
              file=sys.stderr)
        code = 2
    return code


BACKENDS = ("mujoco", "hardware")


def make_backend(name: str, config: Path | None) -> BackendFactory:
    """The backend `run_fleet` drives, by name: 'mujoco' (simulated robots in the scenario's
    room) or 'hardware' (real robots, through the hardware bridge as `config` describes)."""
    if name == "mujoco":
        if config is not None:
            raise ValueError("--config is the hardware bridge's; add --backend hardware")
        return MujocoBackend.for_scenario
    if name == "hardware":
        if config is None:
            raise ValueError("--backend hardware needs --config bridge.yaml")
        from hw_bridge.backend import HardwareBackend
        from hw_bridge.config import BridgeConfig

        return HardwareBackend.factory(BridgeConfig.from_yaml(config))
    raise ValueError(f"unknown backend {name!r} (choose from {', '.join(BACKENDS)})")


def _point_latest(out: Path) -> None:
    """runs/latest -> the run just made (a link it may replace; never a real folder)."""
    latest = out.parent / "latest"
    if latest.exists() and not latest.is_symlink():
        return
    try:
        tmp = out.parent / f".latest-{out.name}"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(out.name, target_is_directory=True)
        tmp.replace(latest)
    except OSError:  # a file system without links: the printed path still says where
        pass


def _estop_on_enter() -> threading.Event:
    """An event set when Enter is pressed on an interactive terminal (the e-stop key)."""
    event = threading.Event()
    if sys.stdin is not None and sys.stdin.isatty():
        def wait() -> None:
            if sys.stdin.readline() != "":
                event.set()

        threading.Thread(target=wait, name="estop-key", daemon=True).start()
        print("press Enter to e-stop every robot", file=sys.stderr)
    return event


if __name__ == "__main__":
    sys.exit(main())
