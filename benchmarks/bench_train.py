"""Training throughput: env steps/s collected and learner updates/s, per backend, for a fixed
wall time on the default curriculum start (3 agents on 10 x 10 room maps).

    python benchmarks/bench_train.py [--seconds 90] [--preset small] [--backends inline local ray]

Each backend starts cold (empty replay, learning_starts transitions first); the rates are
measured from the first update to the end, from the run's own train.log lines.
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

from sigma.train import TrainConfig
from sigma.train.runner import train_inline, train_local


def run(backend: str, cfg: TrainConfig, seconds: float) -> tuple[float, float]:
    lines: list[tuple[float, int, int]] = []
    t0 = time.perf_counter()
    pattern = re.compile(r"updates (\d+)/\d+ .*env steps (\d+)")

    def emit(line: str) -> None:
        m = pattern.search(line)
        if m:
            lines.append((time.perf_counter() - t0, int(m.group(1)), int(m.group(2))))
        if time.perf_counter() - t0 > seconds:
            raise KeyboardInterrupt

    with tempfile.TemporaryDirectory() as out:
        try:
            if backend == "inline":
                train_inline(cfg, Path(out), emit=emit)
            elif backend == "local":
                train_local(cfg, Path(out), emit=emit)
            else:
                from sigma.train.runner import train_ray
                train_ray(cfg, Path(out), emit=emit)
        except KeyboardInterrupt:
            pass
    started = [r for r in lines if r[1] > 0]
    if len(started) < 2:
        return float("nan"), float("nan")
    (ta, ua, sa), (tb, ub, sb) = started[0], started[-1]
    return (sb - sa) / (tb - ta), (ub - ua) / (tb - ta)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=90)
    p.add_argument("--preset", default="small")
    p.add_argument("--backends", nargs="+", default=["inline", "local", "ray"])
    args = p.parse_args()
    cfg = TrainConfig(preset=args.preset, num_actors=2, demo_actors=0, learning_starts=2000,
                      total_updates=10**9, log_every_s=5, eval_every=10**9,
                      checkpoint_every=10**9)
    print(f"# bench_train: preset {args.preset}, batch {cfg.batch_size} x seq "
          f"{cfg.seq_len}+{cfg.n_step}, {cfg.num_actors} actors, {time.strftime('%Y-%m-%d')}")
    print("| backend | env steps/s | learner updates/s |")
    print("|---|---|---|")
    for backend in args.backends:
        sps, ups = run(backend, cfg, args.seconds)
        print(f"| {backend} | {sps:.0f} | {ups:.2f} |", flush=True)


if __name__ == "__main__":
    main()
