"""The batched network against the one-agent-at-a-time statement, the loss terms on hand-made
tensors, the masks, the variants, and checkpoints."""

import numpy as np
import pytest
import torch

from sigma.grid import GridEnv, room_map, sample_instance
from sigma.policy import (
    CheckpointError,
    NetworkConfig,
    SigmaNetwork,
    SigmaPolicy,
    comm_mask,
    fov_mask,
    preset,
    section_loss,
)

from .reference_network import reference_step

TINY = dict(cnn_channels=8, res_blocks=1, hidden_dim=16, comm_head_dim=8, max_comm_agents=4)


@pytest.mark.parametrize("variant", ["sigma", "dhc", "wp", "fi"])
def test_batched_step_matches_the_unvectorized_network(variant):
    torch.manual_seed(0)
    net = SigmaNetwork(NetworkConfig(variant=variant, **TINY)).eval()
    inst = sample_instance(room_map(20, seed=1), 24, seed=1)
    env = GridEnv(inst)
    rng = np.random.default_rng(0)
    hidden = None
    ref_hidden = None
    with torch.no_grad():
        for _ in range(4):
            obs, pos = env.observe()
            o = torch.from_numpy(obs).float()
            p = torch.from_numpy(pos)
            q, hidden, _, _ = net.step(o[None], p[None], hidden)
            ref_q, ref_hidden = reference_step(net, o, p, ref_hidden)
            torch.testing.assert_close(q[0], ref_q, rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(hidden[0], ref_hidden, rtol=1e-4, atol=1e-5)
            assert torch.equal(q[0].argmax(-1), ref_q.argmax(-1))
            env.step(rng.integers(0, 5, inst.n_agents))


def test_section_loss_is_zero_exactly_when_neighbours_agree():
    neighbours = torch.tensor([[[False, True, False],
                                [True, False, False],
                                [False, False, False]]])
    agree = torch.tensor([[[0.3], [0.3], [0.9]]])  # agent 2 differs but has no neighbours
    assert section_loss(agree, neighbours).item() == 0.0
    disagree = torch.tensor([[[0.3], [0.5], [0.9]]])
    # Agents 0 and 1 each see the other: (0.2^2 + 0.2^2) / 3 agents.
    assert section_loss(disagree, neighbours).item() == pytest.approx(0.08 / 3)


def test_section_loss_sums_over_all_neighbours_and_averages_over_valid_agents():
    r = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [5.0, 5.0]]])
    everyone = ~torch.eye(4, dtype=torch.bool)[None]
    valid = torch.tensor([[True, True, True, False]])
    neighbours = everyone & valid[:, :, None] & valid[:, None, :]
    # Pairwise squared distances among the first three: 1, 4, 5; each pair counted twice.
    assert section_loss(r, neighbours, valid).item() == pytest.approx(2 * (1 + 4 + 5) / 3)


def test_masks_respect_the_field_of_view_and_the_nearest_k():
    pos = torch.tensor([[[0, 0], [0, 4], [0, 5], [4, 4], [1, 1]]])
    fov = fov_mask(pos, radius=4)[0]
    assert fov[0].tolist() == [False, True, False, True, True]
    assert fov.T.equal(fov)  # seeing is symmetric
    comm = comm_mask(pos, radius=4, max_agents=3)[0]
    # Agent 0 keeps itself, agent 4 (distance^2 2) and agent 1 (16) over agent 3 (32).
    assert comm[0].tolist() == [True, True, False, False, True]
    assert comm.sum(-1).max() <= 3
    valid = torch.tensor([[True, True, True, True, False]])
    padded = comm_mask(pos, radius=4, max_agents=10, valid=valid)[0]
    assert not padded[:4, 4].any() and padded[4].tolist() == [False, False, False, False, True]


def test_variants_wire_the_sheaf_parts_as_the_paper_defines():
    sigma, dhc, wp, fi = (preset("small", v) for v in ("sigma", "dhc", "wp", "fi"))
    assert sigma.restriction_in_advantage and sigma.uses_section_loss
    assert not dhc.restriction_in_advantage and not dhc.uses_section_loss
    assert wp.restriction_in_advantage and not wp.uses_section_loss
    assert not fi.restriction_in_advantage and fi.uses_section_loss
    assert SigmaNetwork(sigma).advantage.in_features == sigma.hidden_dim + 1
    assert SigmaNetwork(dhc).advantage.in_features == dhc.hidden_dim
    paper = preset("paper")
    assert (paper.cnn_channels, paper.res_blocks, paper.hidden_dim) == (128, 3, 256)
    with pytest.raises(ValueError, match="variant must be one of"):
        NetworkConfig(variant="xyz")


def test_section_in_q_is_the_authors_code_option():
    torch.manual_seed(0)
    base = NetworkConfig(**TINY)
    net = SigmaNetwork(base).eval()
    code = SigmaNetwork(NetworkConfig(section_in_q=True, section_weight=1.0, **TINY)).eval()
    code.load_state_dict(net.state_dict())
    obs = torch.rand(1, 3, 6, 9, 9).round()
    pos = torch.tensor([[[0, 0], [0, 1], [9, 9]]])
    q, _, _, _ = net.step(obs, pos)
    q_code, _, m, _ = code.step(obs, pos)
    gap = (q - q_code)[0, :, 0]
    assert gap[2].item() == pytest.approx(0.0)  # alone: no disagreement
    want = ((m[0, 0] - m[0, 1]) ** 2).sum().item() / 2
    assert gap[0].item() == pytest.approx(want, abs=1e-6) and want > 0


def test_policy_acts_for_every_agent_and_keeps_memory():
    inst = sample_instance(room_map(20, seed=0), 10, seed=0)
    env = GridEnv(inst)
    policy = SigmaPolicy.from_preset("small", seed=0)
    obs, pos = env.observe()
    a1 = policy.act(obs, pos)
    assert a1.shape == (10,) and a1.dtype.kind == "i" and ((0 <= a1) & (a1 < 5)).all()
    h1 = policy.hidden.clone()
    policy.act(obs, pos)
    assert not torch.equal(policy.hidden, h1)  # the GRU moved on
    policy.reset()
    assert np.array_equal(policy.act(obs, pos), a1)
    with pytest.raises(ValueError, match="obs"):
        policy.act(obs[:, :, :5, :5], pos)
    with pytest.raises(ValueError, match="memory for 10 agents"):
        policy.act(obs[:4], pos[:4])


def test_bfloat16_encoder_mostly_agrees_with_float32():
    inst = sample_instance(room_map(20, seed=2), 30, seed=2)
    obs, pos = GridEnv(inst).observe()
    f32 = SigmaPolicy.from_preset("small", seed=3)
    bf16 = SigmaPolicy(f32.network, precision="bfloat16")
    assert (f32.act(obs, pos) == bf16.act(obs, pos)).mean() >= 0.9


def test_checkpoint_round_trip_keeps_weights_and_config(tmp_path):
    policy = SigmaPolicy.from_preset("small", variant="fi", seed=4)
    policy.meta = {"recipe": "test"}
    policy.save(tmp_path / "p.pt")
    back = SigmaPolicy.load(tmp_path / "p.pt")
    assert back.config == policy.config and back.meta == {"recipe": "test"}
    for (k, a), (_, b) in zip(policy.network.state_dict().items(),
                              back.network.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_bad_checkpoints_are_refused_with_the_reason(tmp_path):
    policy = SigmaPolicy.from_preset("small", seed=0)
    policy.save(tmp_path / "good.pt")
    data = (tmp_path / "good.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cut.pt: not a readable checkpoint"):
        SigmaPolicy.load(tmp_path / "cut.pt")
    # damaged inside a tensor's bytes: torch.load alone would read other weights
    flipped = bytearray(data)
    flipped[len(data) // 2: len(data) // 2 + 16] = bytes(16)
    (tmp_path / "flipped.pt").write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match=r"flipped.pt: not a readable checkpoint \(damaged"):
        SigmaPolicy.load(tmp_path / "flipped.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a SIGMA policy checkpoint"):
        SigmaPolicy.load(tmp_path / "foreign.pt")
    blob = torch.load(tmp_path / "good.pt", weights_only=True)
    blob["network"]["hidden_dim"] = 32
    torch.save(blob, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="weights do not match"):
        SigmaPolicy.load(tmp_path / "mismatch.pt")
    blob["network"]["colour"] = "red"
    torch.save(blob, tmp_path / "unknown.pt")
    with pytest.raises(CheckpointError, match=r"unknown.pt: network config: unknown keys \['colour'\]"):
        SigmaPolicy.load(tmp_path / "unknown.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        SigmaPolicy.load(tmp_path / "missing.pt")


def test_a_checkpoint_asking_for_a_huge_network_or_holding_nan_is_refused_before_use(tmp_path):
    import time

    policy = SigmaPolicy.from_preset("tiny", seed=0)
    policy.save(tmp_path / "good.pt")
    blob = torch.load(tmp_path / "good.pt", weights_only=True)
    blob["network"]["cnn_channels"] = 10**7  # would allocate terabytes if built
    torch.save(blob, tmp_path / "huge.pt")
    t0 = time.perf_counter()
    with pytest.raises(CheckpointError, match=r"huge.pt: .*cnn_channels must be an integer "
                                              r"<= 1024, got 10000000"):
        SigmaPolicy.load(tmp_path / "huge.pt")
    assert time.perf_counter() - t0 < 5.0
    blob = torch.load(tmp_path / "good.pt", weights_only=True)
    blob["network"]["section_weight"] = float("nan")
    torch.save(blob, tmp_path / "nan-weight.pt")
    with pytest.raises(CheckpointError, match="section_weight must be a finite number"):
        SigmaPolicy.load(tmp_path / "nan-weight.pt")
    blob = torch.load(tmp_path / "good.pt", weights_only=True)
    name = next(iter(blob["state_dict"]))
    blob["state_dict"][name][..., 0] = float("nan")
    torch.save(blob, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match=f"nan.pt: weights are not finite .*{name}"):
        SigmaPolicy.load(tmp_path / "nan.pt")


class _Payload:
    def __reduce__(self):
        import os
        return (os.system, ("touch pwned",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    torch.save({"format": "sigma-policy/1", "x": _Payload()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        SigmaPolicy.load(tmp_path / "evil.pt")
    assert not (tmp_path / "pwned").exists()
