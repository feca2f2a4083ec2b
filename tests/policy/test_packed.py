"""The pre-packed oneDNN encoder against the eager encoder it replaces at inference."""

import numpy as np
import pytest
import torch

from sigma.grid import GridEnv, room_map, sample_instance
from sigma.policy import NetworkConfig, SigmaNetwork, SigmaPolicy
from sigma.policy import packed as packed_module
from sigma.policy.packed import PackedEncoder, onednn_available

needs_onednn = pytest.mark.skipif(not onednn_available(torch.float32),
                                  reason="this PyTorch build has no oneDNN")


def observations(n_agents: int, seed: int) -> torch.Tensor:
    inst = sample_instance(room_map(20, seed=seed), n_agents, seed=seed)
    obs, _ = GridEnv(inst).observe()
    return torch.from_numpy(obs).float()


def eager(net: SigmaNetwork, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    with torch.inference_mode():
        if dtype == torch.float32:
            return net.encoder(x.contiguous(memory_format=torch.channels_last))
        copy = SigmaNetwork(net.config)
        copy.load_state_dict(net.state_dict())
        e16 = copy.encoder.to(torch.bfloat16).to(memory_format=torch.channels_last)
        return e16(x.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)).float()


@needs_onednn
@pytest.mark.parametrize("res_blocks", [0, 1, 3])
@pytest.mark.parametrize("n_images", [1, 7, 40, 130])
def test_float32_packed_encoder_gives_the_eager_stalks(res_blocks, n_images):
    torch.manual_seed(res_blocks)
    net = SigmaNetwork(NetworkConfig(cnn_channels=16, res_blocks=res_blocks)).eval()
    x = observations(n_images, seed=n_images)
    got = PackedEncoder(net.encoder, torch.float32, net.config.fov)(x)
    assert got.dtype == torch.float32 and got.shape == (n_images, net.config.stalk_dim)
    torch.testing.assert_close(got, eager(net, x, torch.float32), rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not onednn_available(torch.bfloat16),
                    reason="no oneDNN bfloat16 support on this CPU")
def test_bfloat16_packed_encoder_agrees_with_the_eager_bfloat16_encoder():
    torch.manual_seed(0)
    net = SigmaNetwork(NetworkConfig(cnn_channels=32, res_blocks=2)).eval()
    x = observations(50, seed=3)
    got = PackedEncoder(net.encoder, torch.bfloat16, net.config.fov)(x)
    want = eager(net, x, torch.bfloat16)
    scale = want.abs().max()
    assert scale > 0
    assert ((got - want).abs().max() / scale).item() < 0.03


@needs_onednn
def test_policy_acts_the_same_with_and_without_packing():
    inst = sample_instance(room_map(20, seed=5), 24, seed=5)
    env = GridEnv(inst, max_steps=12)
    fast = SigmaPolicy.from_preset("small", seed=1)
    slow = SigmaPolicy(fast.network, packed=False)
    obs, pos = env.observe()
    done = False
    while not done:
        a, b = fast.act(obs, pos), slow.act(obs, pos)
        np.testing.assert_allclose(fast.last_q, slow.last_q, rtol=1e-5, atol=1e-5)
        assert np.array_equal(a, b)
        (obs, pos), _, done, _ = env.step(a)
    assert isinstance(fast._inference_encoder(), PackedEncoder)
    assert not isinstance(slow._inference_encoder(), PackedEncoder)


def test_without_onednn_the_policy_runs_the_eager_encoder(monkeypatch):
    monkeypatch.setattr(packed_module, "onednn_available", lambda dtype: False)
    obs = observations(6, seed=2).numpy()
    _, pos = GridEnv(sample_instance(room_map(20, seed=2), 6, seed=2)).observe()
    for precision in ("float32", "bfloat16"):
        policy = SigmaPolicy.from_preset("small", seed=0, precision=precision)
        actions = policy.act(obs, pos)
        assert actions.shape == (6,)
        assert not isinstance(policy._inference_encoder(), PackedEncoder)


@needs_onednn
def test_new_weights_are_repacked_after_weights_changed():
    policy = SigmaPolicy.from_preset("small", seed=0)
    x = observations(5, seed=1)[None]
    before = policy.encode(x)
    with torch.no_grad():
        policy.network.encoder[0].bias += 1.0
        policy.network.encoder[-3].weight *= 2.0  # a 1 x 1 conv: no reorder needed
    assert torch.equal(policy.encode(x), before)  # a snapshot until told
    policy.weights_changed()
    assert not torch.equal(policy.encode(x), before)


def test_an_encoder_of_another_shape_is_refused():
    with pytest.raises(ValueError, match="expects conv, ReLU"):
        PackedEncoder(torch.nn.Sequential(torch.nn.Conv2d(6, 8, 3), torch.nn.Flatten()),
                      torch.float32, 9)


def test_act_encodes_only_changed_observations_and_decides_as_a_full_encode(monkeypatch):
    inst = sample_instance(room_map(20, seed=7), 20, seed=7)
    env = GridEnv(inst, max_steps=40)
    policy = SigmaPolicy.from_preset("small", seed=2)
    encoded = []
    rows = SigmaPolicy._encode_rows
    monkeypatch.setattr(SigmaPolicy, "_encode_rows",
                        lambda self, x: (encoded.append(x.shape[0]) if self is policy else None)
                        or rows(self, x))
    hidden = None
    obs, pos = env.observe()
    done, steps = False, 0
    with torch.inference_mode():
        while not done:
            actions = policy.act(obs, pos)
            o, p = torch.from_numpy(obs).float()[None], torch.from_numpy(pos)[None]
            full = SigmaPolicy(policy.network, packed=policy.packed).encode(o)
            q, hidden, _, _ = policy.network.step(o, p, hidden, stalk=full)
            assert torch.equal(torch.from_numpy(policy.last_q), q[0])
            assert np.array_equal(actions, q[0].argmax(-1).numpy())
            # half the agents wait, and every third step all do: unchanged observations
            moves = np.where(np.arange(20) < 10, 0, actions) if steps % 3 else 0 * actions
            (obs, pos), _, done, _ = env.step(moves)
            steps += 1
    assert encoded[0] == 20 and len(encoded) < steps and sum(encoded) < 15 * steps


def test_encode_with_previous_reencodes_changed_and_nan_rows_only():
    policy = SigmaPolicy.from_preset("small", seed=0)
    x = torch.stack([observations(4, seed=1), observations(4, seed=2)])  # (2, 4, 6, 9, 9)
    full = policy.encode(x)
    stale = torch.full_like(full, 7.0)
    prev = x.clone()
    prev[0, 1] = float("nan")  # no observation before: encode
    prev[1, 3, 0, 4, 4] += 1.0  # changed in one cell: encode
    got = policy.encode(x, (prev, stale))
    assert torch.equal(got[0, 1], full[0, 1]) and torch.equal(got[1, 3], full[1, 3])
    assert (got[0, 0] == 7.0).all() and (got[1, 2] == 7.0).all()  # unchanged: kept
    with pytest.raises(ValueError, match="do not match"):
        policy.encode(x, (prev[:1], stale[:1]))


@needs_onednn
def test_a_fused_op_that_fails_falls_back_to_the_eager_encoder(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("unknown schema")
    monkeypatch.setattr(PackedEncoder, "_conv_relu", staticmethod(broken))
    net = SigmaNetwork(NetworkConfig(cnn_channels=8, res_blocks=1))
    with pytest.warns(RuntimeWarning, match="eager encoder"):
        assert PackedEncoder.build(net.encoder, torch.float32, net.config.fov) is None
