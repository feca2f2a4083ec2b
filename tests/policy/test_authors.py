"""The SIGMA authors' checkpoint format (`sigma.policy.authors`): their network, built with
random weights by their own code (`make_authors_fixture.py`, run by hand against their
`model.py`), played greedily on a 40 x 40 room with 32 agents; the project's loader must make
the same decision for every agent at every step, with the same Q-values. And files that are
not their network, or not a checkpoint at all, are refused by name before anything runs."""

from pathlib import Path

import numpy as np
import pytest
import torch

from sigma.grid import GridEnv, Instance
from sigma.policy import CheckpointError, SigmaPolicy, load_checkpoint
from sigma.policy.authors import AUTHORS_FORMAT, PAPER_CONFIG, authors_state_dict

DATA = Path(__file__).resolve().parent / "data"
WEIGHTS = DATA / "authors-random.pth"
EPISODE = DATA / "authors-random-episode.npz"


def test_the_authors_network_decides_as_their_code_does_at_every_step():
    policy = SigmaPolicy.load(WEIGHTS, precision="float32")
    assert policy.config == PAPER_CONFIG and policy.meta["source"] == AUTHORS_FORMAT
    with np.load(EPISODE, allow_pickle=False) as f:
        inst = Instance(f["map"], f["starts"], f["goals"])
        actions, q = f["actions"], f["q"]
    assert actions.shape[1] == 32 and len(actions) >= 32 and inst.shape == (40, 40)
    assert (np.bincount(actions.ravel(), minlength=5) > 0).all()  # all five actions occur
    env = GridEnv(inst, max_steps=len(actions), **policy.env_options())
    policy.reset()
    obs, pos = env.observe()
    worst = 0.0
    for t in range(len(actions)):
        ours = policy.act(obs, pos)
        np.testing.assert_array_equal(ours, actions[t], err_msg=f"step {t}")
        worst = max(worst, float(np.abs(policy.last_q - q[t]).max()))
        (obs, pos), _, _, _ = env.step(actions[t])
    assert worst < 1e-4, worst


def test_a_network_of_their_configuration_maps_back_onto_their_keys(tmp_path):
    network, _ = load_checkpoint(WEIGHTS)
    state = authors_state_dict(network)
    stored = torch.load(WEIGHTS, weights_only=True)
    assert state.keys() == stored.keys()
    for k, v in stored.items():
        assert torch.equal(state[k], v.to(torch.float32)), k
    torch.save(state, tmp_path / "back.pth")
    again, meta = load_checkpoint(tmp_path / "back.pth")
    assert meta == {"source": AUTHORS_FORMAT}
    for a, b in zip(network.state_dict().values(), again.state_dict().values(), strict=True):
        assert torch.equal(a, b)


class _Payload:
    def __reduce__(self):
        import os
        return (os.system, ("touch pwned",))


def _stored():
    return torch.load(WEIGHTS, weights_only=True)


@pytest.mark.parametrize(("change", "message"), [
    (lambda s: s.pop("adv.bias"), r"missing: adv\.bias"),
    (lambda s: s.update({"comm.self_attn.W_O.bias": torch.zeros(64)}),
     r"unexpected: comm\.self_attn\.W_O\.bias"),
    # their Advantage_all = False: the advantage sees the hidden state only
    (lambda s: s.update({"adv.weight": torch.zeros(5, 256)}),
     r"misshapen: adv\.weight \(5, 256\) \(expected \(5, 257\)\)"),
    (lambda s: s.update({"obs_encoder.0.weight": torch.zeros(64, 6, 3, 3)}),
     r"misshapen: obs_encoder\.0\.weight \(64, 6, 3, 3\)"),
    (lambda s: s.update({"state.bias": torch.zeros(1, dtype=torch.int64)}),
     r"not floating point: state\.bias"),
])
def test_a_state_dict_in_their_naming_but_of_another_network_is_refused_by_key(
        tmp_path, change, message):
    state = _stored()
    change(state)
    torch.save(state, tmp_path / "other.pth")
    with pytest.raises(CheckpointError, match=rf"other\.pth: .*authors' naming.*{message}"):
        SigmaPolicy.load(tmp_path / "other.pth")


def test_damaged_foreign_and_code_carrying_files_are_refused(tmp_path, monkeypatch):
    data = WEIGHTS.read_bytes()
    (tmp_path / "cut.pth").write_bytes(data[: len(data) // 3])
    with pytest.raises(CheckpointError, match=r"cut\.pth: not a readable checkpoint"):
        SigmaPolicy.load(tmp_path / "cut.pth")
    flipped = bytearray(data)
    flipped[len(flipped) // 2: len(flipped) // 2 + 64] = bytes(64)
    (tmp_path / "flipped.pth").write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match=r"flipped\.pth: not a readable checkpoint"):
        SigmaPolicy.load(tmp_path / "flipped.pth")
    # another network's state_dict (a small convolutional net's naming)
    other = torch.nn.Sequential(torch.nn.Conv2d(6, 8, 3), torch.nn.Linear(8, 5)).state_dict()
    torch.save(other, tmp_path / "resnet.pth")
    with pytest.raises(CheckpointError, match=r"resnet\.pth: not a SIGMA policy checkpoint .*"
                                              r"nor a state_dict of the SIGMA authors' network"):
        SigmaPolicy.load(tmp_path / "resnet.pth")
    nan = _stored()
    nan["mlp.0.weight"][0, 0] = float("nan")
    torch.save(nan, tmp_path / "nan.pth")
    with pytest.raises(CheckpointError, match=r"nan\.pth: weights are not finite .*"
                                              r"restriction_map\.0\.weight"):
        SigmaPolicy.load(tmp_path / "nan.pth")
    monkeypatch.chdir(tmp_path)
    evil = _stored()
    evil["adv.weight"] = _Payload()
    torch.save(evil, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match=r"evil\.pth: not a readable checkpoint"):
        SigmaPolicy.load(tmp_path / "evil.pth")
    assert not (tmp_path / "pwned").exists()


def test_training_warm_starts_from_their_file_with_a_recipe_of_their_network(tmp_path):
    from sigma.train.__main__ import main as train_main

    recipe = tmp_path / "paper.yaml"
    recipe.write_text("preset: paper\nnetwork: {section_in_q: true}\nstart_agents: 2\n"
                      "max_agents: 2\nstart_size: 10\nmax_size: 10\nnum_actors: 1\n"
                      "batch_size: 2\nseq_len: 4\nmax_episode_steps: 16\nlearning_starts: 16\n"
                      "eval_every: 1000\nlog_every_s: 1000\ndevice: cpu\n")
    assert train_main(["--config", str(recipe), "--init", str(WEIGHTS), "--backend", "inline",
                       "--updates", "1", "--out", str(tmp_path / "run")]) == 0
    trained, meta = load_checkpoint(tmp_path / "run" / "policy.pt")
    assert trained.config == PAPER_CONFIG and meta.get("source") != AUTHORS_FORMAT
    # a recipe of another network: refused by the fields that differ
    assert train_main(["--init", str(WEIGHTS), "--backend", "inline", "--updates", "1",
                       "--out", str(tmp_path / "small")]) == 2
