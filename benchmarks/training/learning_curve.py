"""A training run's learning curve: greedy SR of its snapshots on the 40 x 40 room test sets,
against updates and the CPU-hours the run had spent by then.

    python benchmarks/training/learning_curve.py RUN [--agents 16 32 64] [--limit 50]
        [--init POLICY] [--out benchmarks/training/NAME]

RUN is a training directory (`python -m sigma.train --out RUN`): its `snapshots/policy-U.pt`
are evaluated (greedy, no shield, the paper's 512-step limit, float32) on the first `limit`
instances of each `room-40-N` set; `--init` adds the policy the run started from at 0 updates.
Wall time per update comes from RUN/train.log (its clock restarts at every resume; the parts
are added up), CPU-hours are that times the run's `threads_per_process`.

Writes OUT.json (every point) and OUT.md (the table); OUT.png as well where matplotlib is
installed (`pip install matplotlib`; not a project dependency). `--replot OUT.json` draws
OUT.png from a saved curve without evaluating again (it needs matplotlib, not the project).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

LOG_LINE = re.compile(r"^\[\s*(\d+)s\] updates (\d+)/")


def wall_hours_by_update(log: Path) -> list[tuple[int, float]]:
    """(updates, wall hours since the run began) for every progress line of a train.log,
    across resumes (each restarts the seconds counter)."""
    points, offset, last_s = [], 0.0, 0.0
    for line in log.read_text().splitlines():
        m = LOG_LINE.match(line)
        if not m:
            continue
        s, updates = float(m.group(1)), int(m.group(2))
        if s < last_s:  # a resumed session: its clock starts again
            offset += last_s
        last_s = s
        points.append((updates, (offset + s) / 3600))
    return points


def hours_at(points: list[tuple[int, float]], updates: int) -> float | None:
    """Wall hours when the run first logged at least `updates` updates."""
    for u, h in points:
        if u >= updates:
            return h
    return None


def snapshots(run: Path) -> list[tuple[int, Path]]:
    found = []
    for path in (run / "snapshots").glob("policy-*.pt"):
        m = re.fullmatch(r"policy-(\d+)\.pt", path.name)
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


def plot(rows: list[dict], agents: list[int], limit: int, title: str, png: Path) -> None:
    """SR against updates and against CPU-hours, one line per agent count, into `png`."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"(matplotlib not installed: no {png})")
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for n in agents:
        ys = [r["sr"][str(n)] for r in rows]
        axes[0].plot([r["updates"] for r in rows], ys, marker="o", label=f"{n} agents")
        timed = [(r["cpu_hours"], r["sr"][str(n)]) for r in rows if r["cpu_hours"] is not None]
        axes[1].plot([t for t, _ in timed], [y for _, y in timed], marker="o",
                     label=f"{n} agents")
    axes[0].set_xlabel("updates")
    axes[1].set_xlabel("CPU-hours")
    axes[0].set_ylabel(f"greedy SR (%), first {limit} room-40-N instances")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 100)
    axes[0].legend()
    fig.suptitle(f"Learning curve: {title}")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    print(f"wrote {png}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--agents", type=int, nargs="+", default=[16, 32, 64])
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--init", type=Path, help="the policy the run started from (0 updates)")
    p.add_argument("--every", type=int, default=1, help="evaluate every k-th snapshot")
    p.add_argument("--out", type=Path, help="output stem (default RUN/learning_curve)")
    p.add_argument("--replot", action="store_true",
                   help="RUN is a saved OUT.json: draw its OUT.png, evaluate nothing")
    args = p.parse_args()
    if args.replot:
        saved = json.loads(args.run.read_text())
        plot(saved["points"], saved["agents"], saved["limit"], saved["run"],
             args.run.with_suffix(".png"))
        return
    from sigma.eval import evaluate, load_suite, prepare_planner

    run = args.run
    config = json.loads((run / "config.json").read_text())
    threads = int(config.get("threads_per_process", 1))
    log_points = wall_hours_by_update(run / "train.log")
    points = snapshots(run)[args.every - 1 :: args.every]
    if args.init is not None:
        points.insert(0, (0, args.init))
    if not points:
        sys.exit(f"{run}: no snapshots (train with snapshot_every > 0)")
    cases = load_suite([f"room-40-{n}" for n in args.agents], limit=args.limit)
    rows = []
    for updates, path in points:
        t0 = time.perf_counter()
        spec = prepare_planner(config.get("variant", "sigma"), path, precision="float32")
        report = evaluate(spec, cases, batch=16)
        sr = {key.n_agents: 100 * m.success_rate for key, m in report.summary().items()}
        hours = 0.0 if updates == 0 else hours_at(log_points, updates)
        shown = path.relative_to(run) if path.is_relative_to(run) else path
        rows.append({"updates": updates, "policy": str(shown),
                     "cpu_hours": None if hours is None else hours * threads,
                     "sr": {str(n): sr[n] for n in args.agents}})
        print(f"{updates:6d} updates  " + "  ".join(f"SR {n}: {sr[n]:5.1f} %"
                                                   for n in args.agents)
              + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    out = args.out or run / "learning_curve"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"run": run.name, "limit": args.limit, "agents": args.agents,
            "threads": threads, "date": time.strftime("%Y-%m-%d")}
    out.with_suffix(".json").write_text(json.dumps({**meta, "points": rows}, indent=2) + "\n")
    lines = [f"Greedy SR on the first {args.limit} instances of room-40-N, run {run.name}, "
             f"{meta['date']}", "",
             "| updates | CPU-hours | " + " | ".join(f"SR {n}" for n in args.agents) + " |",
             "|---|---|" + "---|" * len(args.agents)]
    for r in rows:
        hours = "" if r["cpu_hours"] is None else f"{r['cpu_hours']:.2f}"
        lines.append(f"| {r['updates']} | {hours} | "
                     + " | ".join(f"{r['sr'][str(n)]:.0f} %" for n in args.agents) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(rows, args.agents, args.limit, run.name, out.with_suffix(".png"))


if __name__ == "__main__":
    main()
