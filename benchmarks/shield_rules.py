"""How the collision shield's rules were chosen: shielded rollouts of a checkpoint (the shipped
SIGMA by default) under several settings of `sigma.planners.Shield`, on the first instances of
the project's room test sets, with PIBT's episode length on the same instances beside them.

    python benchmarks/shield_rules.py [--size 40] [--agents 16 32 64 128] [--instances 30]
        [--config "stuck_rule='still'" "swap_drop_p=0" ...] [--checkpoint FILE]

Each --config is a comma-separated list of Shield keyword arguments (Python literals) on top of
the defaults; "" is the defaults. Float32 decisions, one thread, seed 0, 512-step limit.
Prints per setting: SR, EL (512 for an unsolved episode), EL over PIBT's, the share of actions
the shield changed, and which instances failed.
"""

from __future__ import annotations

import argparse
import ast
import time

import numpy as np
import torch

from sigma.grid import GridEnv
from sigma.grid.testsets import load_testset
from sigma.planners import Shield, make_planner
from sigma.policy import SigmaPolicy


def parse_config(text: str) -> dict:
    """"stuck_rule='still', stuck_after=2" -> {'stuck_rule': 'still', 'stuck_after': 2}."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, _, value = part.partition("=")
        if not value:
            raise SystemExit(f"--config {text!r}: {part!r} is not key=value")
        out[key.strip()] = ast.literal_eval(value.strip())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--agents", type=int, nargs="+", default=[16, 32, 64, 128])
    p.add_argument("--instances", type=int, default=30)
    p.add_argument("--config", nargs="+", default=[""])
    p.add_argument("--checkpoint", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = SigmaPolicy.load(args.checkpoint, precision="float32")
    sets = {n: load_testset(args.size, n)[: args.instances] for n in args.agents}
    pibt = make_planner("pibt", max_steps=512)
    pibt_el = {}
    for n, insts in sets.items():
        lengths = []
        for inst in insts:
            r = pibt.plan(inst)
            lengths.append(min(r.plan.makespan, 512) if r.success else 512)
        pibt_el[n] = float(np.mean(lengths))
    print(f"# shield_rules: {args.size} x {args.size} rooms, first {args.instances} instances, "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print("PIBT: " + " | ".join(f"{n}: EL {pibt_el[n]:.1f}" for n in args.agents))
    for text in args.config:
        kwargs = parse_config(text)
        cells, fails = [], []
        for n, insts in sets.items():
            sr, el, changed = [], [], []
            for k, inst in enumerate(insts):
                env = GridEnv(inst, max_steps=512, **policy.env_options())
                shield = Shield(policy, inst, **kwargs)
                obs, pos = env.observe()
                done = bool(env.on_goal.all())
                while not done:
                    (obs, pos), _, done, info = env.step(shield.act(obs, pos))
                sr.append(env.on_goal.all())
                el.append(env.steps)
                changed.append(shield.changed)
                if not env.on_goal.all():
                    fails.append(f"{n}:{k}")
            cells.append(f"{n}: SR {100 * np.mean(sr):.1f} % EL {np.mean(el):.1f} "
                         f"({np.mean(el) / pibt_el[n]:.2f}x PIBT) changed "
                         f"{100 * np.mean(changed):.1f} %")
        print(f"[{text or 'defaults'}] " + " | ".join(cells)
              + (f" | failed {' '.join(fails)}" if fails else ""), flush=True)


if __name__ == "__main__":
    main()
