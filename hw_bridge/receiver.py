"""Reference robot side of the command link, as a command line tool.

    python -m hw_bridge.receiver --robot-id 3 --port 9003 --key-file fleet.key [--rate 50]
        [--window-s 2.0] [--start-margin-s 0.25] [--source-rate 500] [--json]
    python -m hw_bridge.receiver --robot-id 3 --port 9003 --insecure    # unsigned: a choice

Listens for the fleet's commands to one robot, polls at ``--rate`` Hz and prints a line whenever
the state or the twist to apply changes (what a firmware would send to its wheels), with the
counts of rejected datagrams by reason. Between polls it waits on the socket and drains it as
datagrams come, and each source has a budget of datagrams a second (``--source-rate``) beyond
which its datagrams are dropped unread: a flood of forged packets does not crowd the fleet's
commands out of the kernel's buffer. Ctrl-C or SIGTERM ends it with status 0; with ``--json``
its last line is one JSON object: packets accepted, rejected by reason, E-STOPs obeyed unsigned,
and the last twist applied while a command was active. The logic lives in
:class:`hw_bridge.command_link.RobotReceiver`; this file only drives and prints it.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from hw_bridge.command_link import (
    DEFAULT_SOURCE_RATE,
    DEFAULT_START_MARGIN_S,
    DEFAULT_WINDOW_S,
    INSECURE,
    Command,
    RobotReceiver,
    load_key,
)


def format_command(t: float, cmd: Command, rejected: dict[str, int]) -> str:
    vx, vy, wz = cmd.twist.tolist()
    stamp = "-" if cmd.stamp is None else str(cmd.stamp)
    age = "-" if cmd.stamp is None else f"{cmd.age_s:.3f}s"
    counts = " ".join(f"{k}={v}" for k, v in sorted(rejected.items())) or "none"
    return (
        f"[{t:9.3f}] {cmd.state:<7} vx={vx:+.3f} vy={vy:+.3f} wz={wz:+.3f} "
        f"stamp={stamp} age={age} rejected: {counts}"
    )


def say(line: str) -> None:
    print(line, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hw_bridge.receiver", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--robot-id", type=int, required=True, help="this robot's id (0..65535)")
    parser.add_argument("--port", type=int, required=True, help="UDP port to listen on")
    parser.add_argument("--host", default="0.0.0.0", help="address to bind (default: all)")
    parser.add_argument("--rate", type=float, default=50.0, help="poll rate in Hz (default 50)")
    parser.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (0: run forever)"
    )
    keys = parser.add_mutually_exclusive_group(required=True)
    keys.add_argument("--key-file", type=Path, help="the fleet's key (python -m hw_bridge.keygen)")
    keys.add_argument("--insecure", action="store_true",
                      help="accept unsigned packets: anyone on the network can drive the robot")
    parser.add_argument("--window-s", type=float, default=DEFAULT_WINDOW_S,
                        help="accept packets stamped within this many seconds of this "
                             f"computer's clock (default {DEFAULT_WINDOW_S:g})")
    parser.add_argument("--start-margin-s", type=float, default=DEFAULT_START_MARGIN_S,
                        help="refuse packets stamped before this receiver's start plus this "
                             "margin, so that nothing captured before a restart replays after "
                             f"it (default {DEFAULT_START_MARGIN_S:g}; at least the fleet "
                             "clock's lead over this computer's)")
    parser.add_argument("--source-rate", type=float, default=DEFAULT_SOURCE_RATE,
                        help="datagrams a second taken from one source before its datagrams "
                             f"are dropped unread (default {DEFAULT_SOURCE_RATE:g})")
    parser.add_argument("--json", action="store_true",
                        help="end with one JSON line of the counts and the last twist")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every dropped datagram")
    args = parser.parse_args(argv)
    if args.rate <= 0:
        parser.error("--rate must be positive")
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )

    if not 0 <= args.port <= 65535:
        parser.error(f"--port {args.port}: out of range 0..65535")
    try:
        key = INSECURE if args.insecure else load_key(args.key_file)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop)
    try:
        receiver = RobotReceiver(args.robot_id, key, (args.host, args.port),
                                 window_s=args.window_s, start_margin_s=args.start_margin_s,
                                 source_rate=args.source_rate)
    except ValueError as exc:  # the robot id, the window, the margin, the rate
        parser.error(str(exc))
    except OSError as exc:  # port in use, address not on this machine
        print(f"error: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    host, port = receiver.address[:2]
    say(f"robot {args.robot_id} listening on {host}:{port}, polling at {args.rate:g} Hz")
    period = 1.0 / args.rate
    start = time.monotonic()
    last: tuple[str, list[float]] | None = None
    last_rejected: dict[str, int] = {}
    applied = [0.0, 0.0, 0.0]  # the last twist applied while a command was active
    try:
        tick = start
        while True:
            cmd = receiver.poll()
            now = time.monotonic()
            rejected = dict(receiver.rejected)
            if cmd.state == "active":
                applied = cmd.twist.tolist()
            key = (cmd.state, cmd.twist.tolist())
            if key != last or rejected != last_rejected:
                say(format_command(now - start, cmd, rejected))
                last, last_rejected = key, rejected
            if args.duration and now - start >= args.duration:
                break
            tick += period
            delay = tick - time.monotonic()
            if delay > 0:
                receiver.wait(delay)  # drains the socket while it waits
            else:
                tick = time.monotonic()  # fell behind: do not try to catch up in a burst
    except KeyboardInterrupt:
        pass
    finally:
        receiver.close()
    total = sum(receiver.rejected.values())
    say(f"accepted {receiver.accepted} packets, rejected {total}")
    if args.json:
        final = receiver.current()
        say(json.dumps({"robot_id": args.robot_id, "accepted": receiver.accepted,
                        "rejected": dict(sorted(receiver.rejected.items())),
                        "unsigned_estops": receiver.unsigned_estops, "state": final.state,
                        "last_twist": applied,
                        "signed": not args.insecure}))
    return 0


def _stop(signum, frame) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
