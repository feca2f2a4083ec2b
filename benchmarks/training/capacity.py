"""Is the small preset too small to learn PIBT's yields? An offline capacity test (#19).

Every training stage so far plateaus at 77-80 % agreement with PIBT on the outranked agent-steps
(blocked, every blocker ahead in PIBT's order: the priority rule at work with all it needs in
view), whatever was added to the inputs. Three causes would look alike in a training log: too
little capacity (the network cannot represent the rule), too little data (it cannot generalize
it from what it saw), or labels the inputs do not determine (PIBT decides on things out of view;
no network gets past that ceiling). This script separates them on one fixed data set:

    collect  DAgger episodes (the given policy plays, greedy but for `--epsilon`; PIBT labels
             every agent in every visited state, with its tied moves) on crowded 40 x 40 room
             instances, saved to one .npz (no pickles);
    fit      one network fitted to those labels by the recipe's imitation loss
             (`sigma.train.learner.Learner.imitate`: the same weights on blocked and outranked
             steps), sequences sampled uniformly from the training episodes; every `--eval-every`
             updates the greedy action's agreement with the label set (label or tied move) is
             measured, teacher-forced over whole episodes (the GRU from each episode's start),
             on the held-out episodes (every fifth) and on as many training episodes, split by
             kind: all labelled agent-steps, blocked ones, outranked ones, and the yields (blocked
             and PIBT does not step closer).

Reading it: a network that fits its training episodes' outranked steps far better than the
held-out ones is short of data, not capacity; one whose training-set fit itself stalls where a
larger network's does not is short of capacity; where every size stalls at one ceiling on the
training set too, the labels are not a function of what the network sees.

    python benchmarks/training/capacity.py collect OUT.npz [--policy sigma.pt] [--episodes 60]
        [--settings 32 48 64] [--epsilon 0.02] [--max-steps 128]
    python benchmarks/training/capacity.py fit DATA.npz [--more DATA2.npz ...] --preset small
        [--init CKPT]
        [--updates 1500] [--eval-every 250] [--json OUT.json] [--save POLICY.pt]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from sigma.grid import blocked, outranked
from sigma.grid.env import OBS_CHANNELS
from sigma.policy import load_checkpoint, save_checkpoint
from sigma.train import TrainConfig, policy_for_recipe
from sigma.train.actor import Actor
from sigma.train.learner import Learner
from sigma.train.replay import Episode, SequenceReplay

RECIPE = Path(__file__).resolve().parents[2] / "sigma/train/recipes/sigma-small-prio-outranked.yaml"
FIELDS = ("obs", "pos", "actions", "rewards", "expert", "ties")
KINDS = ("all", "blocked", "outranked", "yield")
HELD_OUT_EVERY = 5


def collect(args: argparse.Namespace) -> None:
    cfg = replace(TrainConfig.from_yaml(args.recipe), dagger_epsilon=args.epsilon,
                  max_episode_steps=args.max_steps)
    try:
        network = policy_for_recipe(cfg, args.policy)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    torch.set_num_threads(args.threads)
    actor = Actor(cfg, index=0, network=network, role="dagger", seed=args.seed)
    arrays: dict[str, np.ndarray] = {}
    start = time.perf_counter()
    steps = 0
    for i in range(args.episodes):
        setting = (args.settings[i % len(args.settings)], args.size)
        ep = actor.play(setting)
        for name in FIELDS:
            value = getattr(ep, name)
            arrays[f"{i}/{name}"] = np.packbits(value, axis=-1) if name == "obs" else value
        arrays[f"{i}/meta"] = np.array([setting[0], setting[1], int(ep.success),
                                        ep.obs.shape[-1]], dtype=np.int64)
        steps += ep.steps
        took = time.perf_counter() - start
        print(f"episode {i + 1}/{args.episodes}: {setting[0]} agents, {ep.steps} steps, "
              f"{'solved' if ep.success else 'cut'}; {steps / took:.1f} steps/s, "
              f"ETA {took / (i + 1) * (args.episodes - i - 1) / 60:.1f} min", flush=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out}: {args.episodes} episodes, {steps} steps")


def load_episodes(path: str | Path) -> list[Episode]:
    """The episodes `collect` wrote, checked; ValueError naming the file and entry otherwise."""
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a capacity data set ({exc})") from None
    episodes = []
    with data:
        count = len({key.split("/")[0] for key in data.files})
        for i in range(count):
            missing = [key for key in (f"{i}/{name}" for name in ("meta", *FIELDS))
                       if key not in data.files]
            if missing:
                raise ValueError(f"{path}: episode {i} lacks {', '.join(missing)}")
            agents, size, success, k = (int(v) for v in data[f"{i}/meta"])
            fields = {name: data[f"{i}/{name}"] for name in FIELDS}
            fields["obs"] = np.unpackbits(fields["obs"], axis=-1, count=k).astype(bool)
            try:
                episodes.append(Episode(**fields, success=bool(success), setting=(agents, size)))
            except ValueError as exc:
                raise ValueError(f"{path}: episode {i}: {exc}") from None
    return episodes


@torch.inference_mode()
def agreement(net, episodes: list[Episode], bf16: bool, chunk: int = 4096) -> dict:
    """Share of each kind of labelled agent-step where the greedy action is in the label set,
    the network run over each whole episode from a zero GRU state; and the counts."""
    hits = dict.fromkeys(KINDS, 0)
    counts = dict.fromkeys(KINDS, 0)
    net.eval()
    for ep in episodes:
        obs = torch.from_numpy(ep.obs[:-1])  # (T, n, C, k, k): the states with labels
        pos = torch.from_numpy(ep.pos[:-1].astype(np.int64))
        flat = obs.reshape(-1, *obs.shape[2:])
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            stalks = torch.cat([net.encode_images(flat[i:i + chunk].float()).float()
                                for i in range(0, len(flat), chunk)])
        stalks = stalks.view(*obs.shape[:2], -1)
        hidden, best = None, []
        for t in range(ep.steps):
            q, hidden, _, _ = net.step(obs[t:t + 1].float(), pos[t:t + 1], hidden,
                                       stalk=stalks[t:t + 1])
            best.append(q[0].argmax(-1))
        best = torch.stack(best).numpy()  # (T, n)
        accepted = (ep.ties >> best) & 1 == 1
        stuck = blocked(ep.obs[:-1])
        closer = ep.obs[:-1, :, 2:OBS_CHANNELS, ep.obs.shape[-1] // 2, ep.obs.shape[-1] // 2]
        label_closer = np.take_along_axis(
            np.concatenate([np.zeros((*closer.shape[:2], 1), bool), closer], -1),
            ep.expert[..., None].astype(np.int64), -1)[..., 0]
        masks = {"all": np.ones_like(stuck), "blocked": stuck,
                 "outranked": outranked(ep.obs[:-1]), "yield": stuck & ~label_closer}
        for kind, mask in masks.items():
            hits[kind] += int(accepted[mask].sum())
            counts[kind] += int(mask.sum())
    return {kind: {"agree": hits[kind] / counts[kind] if counts[kind] else float("nan"),
                   "steps": counts[kind]} for kind in KINDS}


def fit(args: argparse.Namespace) -> None:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    episodes = load_episodes(args.data)
    held = [ep for i, ep in enumerate(episodes) if i % HELD_OUT_EVERY == 0]
    train = [ep for i, ep in enumerate(episodes) if i % HELD_OUT_EVERY != 0]
    probe = train[:len(held)]  # as many training episodes as held-out ones, for the fit
    for path in args.more:  # more training episodes; the held-out ones stay the same
        episodes += (more := load_episodes(path))
        train += more
    base = TrainConfig.from_yaml(args.recipe)
    cfg = replace(base, preset=args.preset, init_policy=None, train_precision=args.precision,
                  lr=args.lr)
    learner = Learner(cfg)
    if args.init:
        network, _ = load_checkpoint(args.init)
        if network.config != cfg.network_config:
            raise SystemExit(f"{args.init}: its network differs from preset {args.preset!r}'s")
        learner.net.load_state_dict(network.state_dict())
    bf16 = learner.bf16  # the precision the learner resolved
    replay = SequenceReplay(sum(ep.steps * ep.n_agents for ep in train), cfg.seq_len,
                            cfg.n_step, cfg.gamma, seed=args.seed)
    for ep in train:
        replay.add(ep)  # every transition keeps priority 1: uniform sampling
    max_agents = max(ep.n_agents for ep in episodes)
    params = sum(p.numel() for p in learner.net.parameters())
    print(f"{args.preset}: {params} parameters; {len(train)} training episodes "
          f"({len(replay)} agent-steps), {len(held)} held out; precision "
          f"{'bfloat16' if bf16 else 'float32'}", flush=True)
    rows = []

    def measure(updates: int, took: float) -> None:
        row = {"updates": updates, "seconds": round(took, 1),
               "train": agreement(learner.net, probe, bf16),
               "held_out": agreement(learner.net, held, bf16)}
        learner.net.train()
        rows.append(row)
        parts = [f"{split} " + " ".join(f"{kind} {row[split][kind]['agree']:.3f}"
                                        for kind in KINDS) for split in ("train", "held_out")]
        print(f"[{took:7.0f}s] updates {updates}: " + " | ".join(parts), flush=True)
        if args.save:  # the fitted network as a policy checkpoint, for the test sets
            save_checkpoint(args.save, learner.net, {"updates": updates, "data": str(args.data),
                                                     "more": args.more, "init": args.init})
        if args.json:
            Path(args.json).write_text(json.dumps(
                {"preset": args.preset, "parameters": params, "init": args.init,
                 "data": str(args.data), "more": args.more,
                 "train_episodes": len(train), "rows": rows}, indent=1))

    start = time.perf_counter()
    measure(0, 0.0)
    learner.net.train()
    for u in range(1, args.updates + 1):
        learner.imitate(replay.sample(cfg.batch_size, max_agents))
        if u % args.eval_every == 0 or u == args.updates:
            took = time.perf_counter() - start
            print(f"  {u}/{args.updates} updates ({u / took:.2f}/s, ETA "
                  f"{(args.updates - u) * took / u / 60:.0f} min)", flush=True)
            measure(u, took)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="DAgger episodes with PIBT's labels, to one .npz")
    c.add_argument("out")
    c.add_argument("--policy", help="checkpoint that plays (default: the shipped SIGMA)")
    c.add_argument("--episodes", type=int, default=60)
    c.add_argument("--settings", type=int, nargs="+", default=[32, 48, 64],
                   help="agent counts, cycled")
    c.add_argument("--size", type=int, default=40)
    c.add_argument("--epsilon", type=float, default=0.02)
    c.add_argument("--max-steps", type=int, default=128,
                   help="episode cut (a gridlocked episode repeats one state to the end)")
    f = sub.add_parser("fit", help="fit one network to a collected set; agreement as it goes")
    f.add_argument("data")
    f.add_argument("--more", nargs="+", default=[], metavar="DATA",
                   help="more data sets, all for training (the held-out episodes stay DATA's)")
    f.add_argument("--preset", default="small")
    f.add_argument("--init", help="start from this checkpoint's weights (same network)")
    f.add_argument("--updates", type=int, default=1500)
    f.add_argument("--eval-every", type=int, default=250)
    f.add_argument("--lr", type=float, default=5e-4)
    f.add_argument("--precision", default="auto", choices=["auto", "float32", "bfloat16"])
    f.add_argument("--json")
    f.add_argument("--save", help="write the fitted network here at every measurement")
    for p in (c, f):
        p.add_argument("--recipe", default=str(RECIPE),
                       help="the training recipe whose observations and loss to use")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        collect(args) if args.command == "collect" else fit(args)
    except ValueError as exc:
        sys.exit(f"capacity: {exc}")


if __name__ == "__main__":
    main()
