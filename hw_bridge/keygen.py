"""`python -m hw_bridge.keygen FILE [--force]`: a new random key for the robot command link.

Writes 32 random bytes as 64 hexadecimal digits, readable by its owner only (mode 0600). Give
the file to the fleet (`command.key_file` in bridge.yaml, or a robot's own `key_file`) and to
each robot's receiver (`python -m hw_bridge.receiver --key-file FILE`). It refuses to replace an
existing key unless `--force`: the robots that hold it would stop obeying the fleet.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .command_link import write_key


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hw_bridge.keygen", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path)
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    args = p.parse_args(argv)
    try:
        write_key(args.file, force=args.force)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a new command-link key to {args.file} (mode 600)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
