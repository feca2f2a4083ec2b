"""The fleet simulator's speed: for 32 / 128 / 256 / 512 robots (LaCAM's plan, planar robots,
safe-distance following), the wall time of the control loop, the time `mujoco.mj_step` takes
within it, the real-time factor, and the share of each stage of the tick (sense, guard,
advance, drive, record, and the backend's step outside mj_step), with the log written and
without; optionally side by side with another commit (a `git worktree` of it, run the same way
in the same session, one run after the other per size).

    python benchmarks/bench_sim_speed.py [--sizes 32:40 128:40 256:64 512:80] [--repeats 3]
                                         [--baseline HEAD~1] [--no-log-too]

Each run is a fresh process; planning is outside the timed loop (its time is reported apart).
The figures are medians over the repeats. Timers wrap the stages from outside (no change to the
code measured); their own cost is about a microsecond a call.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("_sense", "_guard", "_advance", "_drive", "_record")


def child(robots: int, size: int, record: bool, out: str, clock: str = "wall") -> None:
    """One run in this process, timed (`clock` wall: time.perf_counter; cpu: this thread's CPU
    time, steadier on a loaded machine); prints a JSON line."""
    now = time.perf_counter if clock == "wall" else time.thread_time
    import mujoco

    import sigma.fleet.backend as backend_mod
    import sigma.fleet.run as run_mod
    from sigma.fleet import Scenario

    spent = {name: 0.0 for name in (*STAGES, "step", "mj_step", "loop")}
    calls = {"mj_step": 0}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t0 = now()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += now() - t0
        return wrapper

    for name in STAGES:
        if hasattr(run_mod, name):
            setattr(run_mod, name, timed(name, getattr(run_mod, name)))
    raw_step = mujoco.mj_step

    def mj_step(m, d, *args):
        t0 = now()
        try:
            return raw_step(m, d, *args)
        finally:
            spent["mj_step"] += now() - t0
            calls["mj_step"] += 1

    # The backend's module calls mujoco.mj_step through its `mujoco` name: patch it there.
    backend_mod.mujoco = _Proxy(mujoco, mj_step=mj_step)
    advance = backend_mod.MujocoBackend.advance
    backend_mod.MujocoBackend.advance = timed("step", advance)
    if hasattr(run_mod, "_loop"):
        run_mod._loop = timed("loop", run_mod._loop)
    else:  # code before the tick had stages: its ticks are the loop
        run_mod._tick = timed("loop", run_mod._tick)
    t0 = now()
    scenario = Scenario(map_size=size, robots=robots, seed=0, planner="lacam")
    summary = run_mod.run_fleet(scenario, out, emit=lambda line: None, progress=False,
                                record=record)
    total = now() - t0
    print(json.dumps({
        "robots": robots, "size": size, "record": record, "sim_s": summary["sim_s"],
        "makespan_s": summary["makespan_s"], "contacts": summary["robot_robot_contacts"],
        "wall_s": total, "loop_s": spent["loop"], "setup_s": total - spent["loop"],
        "mj_step_s": spent["mj_step"], "mj_steps": calls["mj_step"],
        "stages": {**{name.lstrip("_"): spent[name] for name in STAGES},
                   "backend step (Python)": spent["step"] - spent["mj_step"]},
        "rtf": summary["sim_s"] / spent["loop"]}), flush=True)


class _Proxy:
    """A module seen through one replaced attribute."""

    def __init__(self, module, **replaced) -> None:
        self._module, self._replaced = module, replaced

    def __getattr__(self, name):
        return self._replaced.get(name) or getattr(self._module, name)


def run_one(code_root: Path, robots: int, size: int, record: bool, clock: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "PYTHONPATH": str(code_root)}
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child",
                               str(robots), str(size), str(int(record)), out, clock],
                              capture_output=True, text=True, env=env, cwd=code_root)
    if proc.returncode != 0:
        raise RuntimeError(f"{robots} robots at {code_root}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def median_of(runs: list[dict]) -> dict:
    out = dict(runs[0])
    for key in ("wall_s", "loop_s", "setup_s", "mj_step_s", "rtf"):
        out[key] = statistics.median(r[key] for r in runs)
    out["stages"] = {k: statistics.median(r["stages"][k] for r in runs) for k in runs[0]["stages"]}
    out["makespans"] = sorted({r["makespan_s"] for r in runs})
    return out


def row(label: str, m: dict) -> str:
    loop = m["loop_s"]
    shares = "  ".join(f"{k} {100 * v / loop:4.1f}%" for k, v in m["stages"].items())
    return (f"| {label} | {m['robots']} | {'on' if m['record'] else 'off'} | {m['sim_s']:.1f} | "
            f"{loop:.1f} | {m['mj_step_s']:.1f} | {loop / m['mj_step_s']:.2f} | {m['rtf']:.2f} | "
            f"{m['setup_s']:.1f} | {m['makespan_s']} | {m['contacts']} | {shares} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", default=["32:40", "128:40", "256:64", "512:80"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--baseline", help="a commit to run side by side (a worktree of it)")
    p.add_argument("--no-log-too", action="store_true", help="also every run without the log")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="cpu: the run's own CPU time (for comparing code on a loaded machine)")
    p.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        robots, size, record, out, clock = args.child
        child(int(robots), int(size), record == "1", out, clock)
        return
    roots = [("this", ROOT)]
    tmp = None
    if args.baseline:
        tmp = tempfile.mkdtemp(prefix="bench-baseline-")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", tmp,
                        args.baseline], check=True)
        roots.insert(0, (args.baseline, Path(tmp)))
    print(f"{time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores; medians of {args.repeats}; "
          f"{args.clock} clock")
    print("| code | robots | log | sim s | loop wall s | mj_step s | wall / mj_step | RTF | "
          "setup s | makespan s | contacts | stages (share of loop wall) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    try:
        for spec in args.sizes:
            robots, size = (int(v) for v in spec.split(":"))
            for record in (True, False) if args.no_log_too else (True,):
                results: dict[str, list[dict]] = {label: [] for label, _ in roots}
                for _ in range(args.repeats):  # interleaved: the two codes see the same load
                    for label, root in roots:
                        results[label].append(run_one(root, robots, size, record,
                                                      args.clock))
                for label, _ in roots:
                    print(row(label, median_of(results[label])), flush=True)
    finally:
        if tmp:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", tmp],
                           check=False)


if __name__ == "__main__":
    main()
