"""`--device` for every network (training, evaluation, the fleet's policy): specs resolved or
refused in one line, and, where torch sees a GPU, the same decisions there as on the CPU (the
GPU tests skip on machines without one)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from sigma.device import check_device_spec, resolve_device
from sigma.grid import GridEnv, Instance

GPU = torch.cuda.is_available()
needs_gpu = pytest.mark.skipif(not GPU, reason="torch sees no CUDA GPU here")
AUTHORS = Path(__file__).resolve().parent / "policy" / "data"


def test_specs_resolve_or_are_refused_in_one_line():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == (torch.device("cuda:0") if GPU else torch.device("cpu"))
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    for bad in ("gpu", "cuda:", "cuda:x", "", "tpu:0", 3):
        with pytest.raises(ValueError, match="must be one of auto, cpu, cuda, cuda:N") as exc:
            resolve_device(bad)
        assert "\n" not in str(exc.value)
    for spec in ("auto", "cpu", "cuda", "cuda:1"):
        assert check_device_spec(spec) == spec
    with pytest.raises(ValueError, match="device = 'gpu': must be one of"):
        check_device_spec("gpu")


@pytest.mark.skipif(GPU, reason="a GPU is here")
def test_asking_for_a_gpu_where_there_is_none_is_one_line_and_nothing_runs(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"device 'cuda': torch sees no GPU here") as exc:
        resolve_device("cuda")
    assert "\n" not in str(exc.value)
    from sigma.eval.__main__ import main as eval_main
    from sigma.fleet_sim import main as fleet_main
    from sigma.train.__main__ import main as train_main

    assert eval_main(["--suite", "40", "--agents", "4", "--limit", "1", "--device", "cuda:0",
                      "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "torch sees no GPU here" in err and "\n" not in err
    assert fleet_main(["--device", "cuda", "--out", str(tmp_path / "run"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert any("torch sees no GPU here" in line for line in err)
    assert not (tmp_path / "run" / "run.mcap").exists()
    assert train_main(["--device", "cuda", "--updates", "1", "--out", str(tmp_path / "t")]) == 2
    assert "torch sees no GPU here" in capsys.readouterr().err


@needs_gpu
def test_the_authors_network_on_a_gpu_decides_as_on_the_cpu():
    from sigma.policy import SigmaPolicy

    with np.load(AUTHORS / "authors-random-episode.npz", allow_pickle=False) as f:
        inst = Instance(f["map"], f["starts"], f["goals"])
        actions = f["actions"]
    cpu = SigmaPolicy.load(AUTHORS / "authors-random.pth", precision="float32")
    gpu = SigmaPolicy.load(AUTHORS / "authors-random.pth", precision="float32", device="cuda")
    assert gpu.device.type == "cuda" and next(gpu.network.parameters()).is_cuda
    env = GridEnv(inst, max_steps=len(actions))
    obs, pos = env.observe()
    for t in range(len(actions)):
        a_cpu, a_gpu = cpu.act(obs, pos), gpu.act(obs, pos)
        np.testing.assert_array_equal(a_gpu, a_cpu, err_msg=f"step {t}")
        assert np.abs(gpu.last_q - cpu.last_q).max() < 1e-4
        (obs, pos), _, _, _ = env.step(actions[t])


@needs_gpu
def test_a_training_update_on_a_gpu_matches_the_cpus():
    import dataclasses

    from sigma.train import TrainConfig
    from sigma.train.learner import Learner

    from .train.test_training import SMOKE, _batch

    cfg = TrainConfig(**SMOKE, device="cpu")
    batch = _batch(cfg, demo=True)
    torch.manual_seed(0)
    cpu = Learner(cfg)
    gpu = Learner(dataclasses.replace(cfg, device="cuda"))
    assert next(gpu.net.parameters()).is_cuda
    gpu.net.load_state_dict(cpu.net.state_dict())
    gpu.target.load_state_dict(cpu.target.state_dict())
    for _ in range(3):
        td_cpu, s_cpu = cpu.update(batch)
        td_gpu, s_gpu = gpu.update(batch)
        assert abs(s_cpu["loss"] - s_gpu["loss"]) < 1e-3 * max(1.0, abs(s_cpu["loss"]))
        np.testing.assert_allclose(td_gpu, td_cpu, rtol=1e-3, atol=1e-4)
    for a, b in zip(cpu.net.parameters(), gpu.net.parameters(), strict=True):
        assert torch.allclose(a, b.cpu(), atol=1e-4)
