"""Write the fixture that proves the importer of the SIGMA authors' checkpoints (issue 42),
run by hand with their network definition at hand:

    python tests/policy/make_authors_fixture.py --authors ../shared/reference/sigma-authors

Their `model.Network` (their `model.py` and `configs.py`, from their repository) is built with
random weights, every bias drawn too (zero biases would hide a bias mapped to the wrong place),
rounded to float16 and loaded back, so that the comparison runs from exactly the weights the
fixture stores. Their network then plays greedily, with their own `step_test` (recurrent
state carried), on a generated 40 x 40 room with 32 agents, in this project's grid world; the
file keeps the instance, the actions and the Q-values of every step. `tests/policy/
test_authors.py` loads the weights with `SigmaPolicy.load` and must give the same action for
every agent at every step and Q-values within 1e-4. The advantage head's biases are centred on the episode's
mean Q-values until each of the five actions is at least 5 % of the decisions, so that a
swapped action or channel shows.

Their `model.py` imports `wandb` at the top without using it in the forward pass; an empty
module of that name is put on the path for it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from sigma.grid import GridEnv, room_map, sample_instance

HERE = Path(__file__).resolve().parent / "data"
STEPS = 64
SEED = 7


def authors_network(folder: Path):
    """Their `model` module, imported from `folder` (with an empty `wandb` beside it)."""
    stub = Path(tempfile.mkdtemp()) / "wandb.py"
    stub.write_text("")
    sys.path[:0] = [str(folder), str(stub.parent)]
    import model  # noqa: PLC0415 - their file, found on the path just set

    return model


def episode(net, inst) -> tuple[np.ndarray, np.ndarray]:
    """Their network's greedy play: (actions (T, n), Q-values (T, n, 5))."""
    env = GridEnv(inst, max_steps=STEPS)
    net.reset()
    obs, pos = env.observe()
    actions, qs = [], []
    for _ in range(STEPS):
        act, q, *_ = net.step_test(torch.tensor(obs, dtype=torch.float32),
                                   torch.tensor(pos, dtype=torch.float32))
        actions.append(np.asarray(act, dtype=np.uint8))
        qs.append(np.asarray(q, dtype=np.float32))
        (obs, pos), _, done, _ = env.step(np.asarray(act))
        if done:
            break
    return np.stack(actions), np.stack(qs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--authors", type=Path, required=True,
                   help="folder with the authors' model.py and configs.py")
    p.add_argument("--out", type=Path, default=HERE, help="where the fixture goes")
    args = p.parse_args()
    model = authors_network(args.authors.resolve())
    torch.manual_seed(SEED)
    net = model.Network()
    gen = torch.Generator().manual_seed(SEED)
    with torch.no_grad():
        for name, t in net.named_parameters():
            if name.endswith("bias"):
                t.copy_(0.05 * torch.randn(t.shape, generator=gen))
    inst = sample_instance(room_map(40, seed=SEED), 32, seed=SEED)
    for attempt in range(20):
        state = {k: v.to(torch.float16) for k, v in net.state_dict().items()}
        net.load_state_dict({k: v.to(torch.float32) for k, v in state.items()})
        actions, qs = episode(net, inst)
        used = np.bincount(actions.ravel(), minlength=5)
        print(f"attempt {attempt}: {len(actions)} steps, actions used {used.tolist()}")
        if (used >= 0.05 * used.sum()).all():  # every action a real share of the decisions
            break
        # Random weights give every agent much the same advantages: centre them (the mean
        # Q-value of each action over the episode's decisions taken off its bias), so that
        # each agent's own view decides.
        with torch.no_grad():
            net.adv.bias -= torch.as_tensor(qs.mean((0, 1)) - qs.mean(), dtype=torch.float32)
    else:
        raise SystemExit("no weights found whose greedy play uses all five actions")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(state, args.out / "authors-random.pth")
    np.savez_compressed(args.out / "authors-random-episode.npz", map=inst.map,
                        starts=inst.starts, goals=inst.goals, actions=actions, q=qs,
                        torch_version=np.array(torch.__version__))
    print(f"wrote {args.out / 'authors-random.pth'} and authors-random-episode.npz: "
          f"{len(actions)} steps of {inst.n_agents} agents")


if __name__ == "__main__":
    main()
