"""`python -m sigma.train --config FILE [--out DIR] [--backend inline|local|ray] [--resume]
[--updates N] [--variant V] [--init POLICY] [--data DIR]`

Trains SIGMA (or an ablation variant) with the sheaf-informed DQN pipeline. The YAML config
holds `sigma.train.TrainConfig` keys (unknown keys are rejected). Progress lines go to the
terminal and to DIR/train.log; DIR/checkpoint.pt and DIR/policy.pt are rewritten as training
goes. Ctrl-C stops cleanly after writing a final checkpoint. `--variant` trains an ablation
(es, wp, fi) or DHC with any recipe, in place of the recipe's `variant`. A recipe with
`expert_data` (or `--data DIR`) trains offline on that folder of expert shards in this process
(`sigma.train.offline`; `--backend` is not used).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from sigma.policy.config import VARIANTS

from .config import TrainConfig
from .offline import train_offline
from .runner import train_inline, train_local, train_ray


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sigma.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, help="YAML file of TrainConfig keys (default: all "
                   "defaults)")
    p.add_argument("--out", type=Path, default=Path("runs/train"), help="output folder")
    p.add_argument("--backend", choices=("inline", "local", "ray"), default="local")
    p.add_argument("--ray-address", default=None, help="ray.init address (default: start a "
                   "local Ray instance)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--updates", type=int, help="override total_updates")
    p.add_argument("--variant", choices=tuple(VARIANTS), help="override variant (the ablations: "
                   "es, wp, fi)")
    p.add_argument("--init", type=Path, help="override init_policy: warm start from this "
                   "policy checkpoint (say, the policy.pt an earlier run of the recipe left)")
    p.add_argument("--data", type=Path, help="override expert_data: the folder of expert "
                   "shards an offline recipe trains on (python -m sigma.train.solutions)")
    p.add_argument("--device", help="override device: where the learner trains (auto, cpu, cuda, "
                   "cuda:N; default auto: a GPU where torch sees one)")
    args = p.parse_args(argv)
    # A scheduler's SIGTERM (or a background job, where SIGINT is ignored) stops training as
    # Ctrl-C does: cleanly, with a final checkpoint.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        cfg = TrainConfig.from_yaml(args.config) if args.config else TrainConfig()
        overrides = {"total_updates": args.updates, "variant": args.variant,
                     "init_policy": None if args.init is None else str(args.init),
                     "expert_data": None if args.data is None else str(args.data),
                     "device": args.device}
        overrides = {k: v for k, v in overrides.items() if v is not None}
        if overrides:
            cfg = TrainConfig.from_dict({**cfg.to_dict(), **overrides})
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out.exists() and not args.out.is_dir():
        print(f"error: --out {args.out}: is a file, expected a run folder", file=sys.stderr)
        return 2
    try:
        if cfg.expert_data:
            result = train_offline(cfg, args.out, resume=args.resume)
        elif args.backend == "inline":
            result = train_inline(cfg, args.out, resume=args.resume)
        elif args.backend == "local":
            result = train_local(cfg, args.out, resume=args.resume)
        else:
            result = train_ray(cfg, args.out, resume=args.resume, address=args.ray_address)
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a run folder that cannot be written, a full disk
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"stopped; last checkpoint in {args.out}", file=sys.stderr)
        return 130
    print(f"done: {result['updates']} updates, {result['env_steps']} env steps, "
          f"{result['episodes']} episodes; checkpoint {args.out / 'checkpoint.pt'}, policy "
          f"{args.out / 'policy.pt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
