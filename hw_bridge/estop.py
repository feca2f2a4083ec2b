"""`python -m hw_bridge.estop --config bridge.yaml [--resume]`: E-STOP every robot of a bridge
config from any terminal, straight over the command link, whether the fleet process is alive or
not. The robots latch it (PROTOCOL.md) until `--resume`, which, like every command but an
E-STOP, needs the fleet's key (the config's `command.key_file`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .command_link import INSECURE, CommandSender
from .config import BridgeConfig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hw_bridge.estop", description=__doc__)
    p.add_argument("--config", type=Path, required=True, help="bridge.yaml")
    p.add_argument("--resume", action="store_true", help="clear a latched e-stop instead")
    p.add_argument("--repeat", type=int, default=5, help="packets per robot (UDP may drop)")
    args = p.parse_args(argv)
    try:
        config = BridgeConfig.from_yaml(args.config)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        keys = config.command_keys()
    except ValueError as exc:
        if args.resume:  # only the key may make robots move again
            print(f"error: {exc}", file=sys.stderr)
            return 2
        # Fail-safe: robots obey an unsigned E-STOP, so a missing key must not stop the stop.
        print(f"warning: {exc}; sending the E-STOP unsigned", file=sys.stderr)
        keys = INSECURE
    addresses = {i: tuple(r.address) for i, r in enumerate(config.robots)}
    with CommandSender(addresses, keys, config.ttl_s) as sender:
        sent = (sender.resume if args.resume else sender.estop)(repeat=args.repeat)
        failed = sender.send_errors
    what = "RESUME" if args.resume else "E-STOP"
    print(f"{what} sent to {len(addresses)} robots ({sent} packets, {failed} failed sends)")
    return 0 if failed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
