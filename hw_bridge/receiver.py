"""Reference robot side of the command link, as a command line tool.

    python -m hw_bridge.receiver --robot-id 3 --port 9003 [--rate 50]

Listens for the fleet's commands to one robot, polls at ``--rate`` Hz and prints a line whenever
the state or the twist to apply changes (what a firmware would send to its wheels), with the
counts of rejected datagrams by reason. Ctrl-C exits with status 0. The logic lives in
:class:`hw_bridge.command_link.RobotReceiver`; this file only drives and prints it.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence

from hw_bridge.command_link import Command, RobotReceiver


def format_command(t: float, cmd: Command, rejected: dict[str, int]) -> str:
    vx, vy, wz = cmd.twist.tolist()
    seq = "-" if cmd.seq is None else str(cmd.seq)
    age = "-" if cmd.seq is None else f"{cmd.age_s:.3f}s"
    counts = " ".join(f"{k}={v}" for k, v in sorted(rejected.items())) or "none"
    return (
        f"[{t:9.3f}] {cmd.state:<7} vx={vx:+.3f} vy={vy:+.3f} wz={wz:+.3f} "
        f"seq={seq} age={age} rejected: {counts}"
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
        receiver = RobotReceiver(args.robot_id, (args.host, args.port))
    except ValueError as exc:  # the robot id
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
    try:
        tick = start
        while True:
            cmd = receiver.poll()
            now = time.monotonic()
            rejected = dict(receiver.rejected)
            key = (cmd.state, cmd.twist.tolist())
            if key != last or rejected != last_rejected:
                say(format_command(now - start, cmd, rejected))
                last, last_rejected = key, rejected
            if args.duration and now - start >= args.duration:
                break
            tick += period
            delay = tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                tick = time.monotonic()  # fell behind: do not try to catch up in a burst
    except KeyboardInterrupt:
        pass
    finally:
        receiver.close()
    total = sum(receiver.rejected.values())
    say(f"accepted {receiver.accepted} packets, rejected {total}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
