"""benchmarks/training/capacity.py: its data set round-trips, bad files are refused naming what
is wrong, and a fit measures agreement with the labels it trains on."""

import json

import numpy as np
import pytest

from sigma.policy import load_checkpoint
from tests.scripts import load_script


@pytest.fixture(scope="module")
def capacity():
    return load_script("benchmarks/training/capacity.py")


@pytest.fixture(scope="module")
def data(capacity, tmp_path_factory):
    path = tmp_path_factory.mktemp("capacity") / "data.npz"
    capacity.main(["collect", str(path), "--episodes", "5", "--settings", "3", "4",
                   "--size", "12", "--max-steps", "24"])
    return path


def test_collected_episodes_round_trip_with_labels_and_ties(capacity, data):
    episodes = capacity.load_episodes(data)
    assert [ep.n_agents for ep in episodes] == [3, 4, 3, 4, 3]
    for ep in episodes:
        assert ep.obs.dtype == bool and ep.obs.shape[0] == ep.steps + 1 <= 25
        assert ep.expert.shape == ep.actions.shape == ep.ties.shape
        assert ((ep.ties >> ep.expert) & 1 == 1).all()  # each label within its set


def test_bad_data_sets_are_refused_naming_file_and_episode(capacity, data, tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz: not a capacity data set"):
        capacity.load_episodes(junk)
    with np.load(data) as loaded:
        arrays = {key: loaded[key] for key in loaded.files}
    del arrays["2/ties"]
    np.savez(short := tmp_path / "short.npz", **arrays)
    with pytest.raises(ValueError, match="short.npz: episode 2 lacks 2/ties"):
        capacity.load_episodes(short)
    arrays = {key: value for key, value in arrays.items() if not key.startswith("2/")}
    arrays["1/ties"] = arrays["1/ties"][:-1]
    np.savez(bad := tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="bad.npz: episode 1: tie masks"):
        capacity.load_episodes(bad)


def test_fit_reports_agreement_on_train_and_held_out_episodes(capacity, data, tmp_path):
    out = tmp_path / "fit.json"
    capacity.main(["fit", str(data), "--preset", "small", "--updates", "2", "--eval-every", "1",
                   "--precision", "float32", "--json", str(out),
                   "--save", str(tmp_path / "fit.pt")])
    rows = json.loads(out.read_text())["rows"]
    assert [row["updates"] for row in rows] == [0, 1, 2]
    for row in rows:
        for split in ("train", "held_out"):
            assert 0 <= row[split]["all"]["agree"] <= 1
            assert row[split]["all"]["steps"] > 0
    assert rows[0]["held_out"]["all"]["steps"] == rows[-1]["held_out"]["all"]["steps"]
    network, meta = load_checkpoint(tmp_path / "fit.pt")  # the fitted policy, as eval loads it
    assert meta["updates"] == 2 and network.config.priority_channel
