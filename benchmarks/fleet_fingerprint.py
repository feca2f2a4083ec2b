"""What a fleet run does, without its timing: for a refactor that must not change behaviour.

Runs the embedded default (`python -m sigma.fleet_sim`'s scenario), 32 robots on a 40 x 40
room (LaCAM, following), the same with whole-cell hand-offs and with seeded faults, and 128
robots on a 40 x 40 room (LaCAM, and the shipped SIGMA in its shield, following; `--large`),
then the review of each log; writes
one JSON of every summary (wall-clock entries left out) and every review verdict line.

    python benchmarks/fleet_fingerprint.py OUT.json [--large]
    python benchmarks/fleet_fingerprint.py --compare BEFORE.json AFTER.json

Run it on the code before and after a change (a `git worktree` of the old commit, with
PYTHONPATH pointing at it) and compare: exit 0 where everything is the same.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

TIMING = {"wall_s", "realtime_factor", "logging_s", "log", "video", "layout"}
"""Summary entries that depend on the machine's speed or the output folder."""


def scenarios(large: bool) -> dict[str, dict]:
    faults = ({"kind": "delay", "robot": 3, "duration_s": 4.0},
              {"kind": "stop", "robot": 5, "start_s": 6.0, "duration_s": 2.0},
              {"kind": "slip", "robot": 7, "start_s": 3.0, "duration_s": 5.0, "factor": 0.5},
              {"kind": "brake", "robot": 9, "start_s": 8.0},
              {"kind": "stall", "robot": 11, "start_s": 10.0, "duration_s": 3.0})
    found = {"default": {},
             "32-follow": {"map_size": 40, "robots": 32, "seed": 0, "planner": "lacam"},
             "32-cell": {"map_size": 40, "robots": 32, "seed": 0, "planner": "lacam",
                         "handoff": "cell"},
             "32-faults": {"map_size": 40, "robots": 32, "seed": 0, "planner": "lacam",
                           "faults": faults}}
    if large:
        found["128-follow"] = {"map_size": 40, "robots": 128, "seed": 0, "planner": "lacam"}
        found["128-sigma"] = {"map_size": 40, "robots": 128, "seed": 0, "planner": "sigma"}
    return found


def fingerprint(large: bool) -> dict:
    from sigma.fleet import Scenario, run_fleet
    from sigma.fleet.review import main as review

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, keys in scenarios(large).items():
            print(f"{name} ...", file=sys.stderr, flush=True)
            lines: list[str] = []
            s = run_fleet(Scenario(**keys), Path(tmp) / name, emit=lines.append,
                          progress=False)
            text = io.StringIO()
            with contextlib.redirect_stdout(text):
                code = review([s["log"]])
            verdict = [line for line in text.getvalue().splitlines()
                       if not line.startswith(s["log"])]
            out[name] = {"summary": {k: v for k, v in s.items() if k not in TIMING},
                         "emitted": lines, "review_exit": code, "review": verdict}
    return out


def compare(a: dict, b: dict) -> int:
    differ = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {'the first' if name in a else 'the second'}")
            differ += 1
            continue
        for part in ("summary", "emitted", "review_exit", "review"):
            x, y = a[name][part], b[name][part]
            if part == "summary":
                keys = sorted(set(x) | set(y))
                diff = [k for k in keys if x.get(k, "<absent>") != y.get(k, "<absent>")]
                for k in diff:
                    print(f"{name}: summary[{k!r}]: {x.get(k, '<absent>')!r} -> "
                          f"{y.get(k, '<absent>')!r}")
                differ += len(diff)
            elif x != y:
                print(f"{name}: {part} differs:\n  {x!r}\n  {y!r}")
                differ += 1
        if a[name] == b[name]:
            print(f"{name}: the same ({len(a[name]['review'])} review lines, summary of "
                  f"{len(a[name]['summary'])} entries)")
    return 1 if differ else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", nargs="?", type=Path)
    p.add_argument("--large", action="store_true", help="also 128 robots (minutes)")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    args = p.parse_args()
    if args.compare:
        a, b = (json.loads(f.read_text()) for f in args.compare)
        return compare(a, b)
    if args.out is None:
        p.error("OUT.json or --compare BEFORE AFTER")
    args.out.write_text(json.dumps(fingerprint(args.large), indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
