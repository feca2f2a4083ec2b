"""benchmarks/training/lacam_labels.py: its label-set test, its kinds of agent-steps, a small
run's report, and a policy without the priority channel refused by name."""

import json
from pathlib import Path

import numpy as np
import pytest

from tests.scripts import load_script

WEIGHTS = Path(__file__).resolve().parents[2] / "sigma/policy/weights"


@pytest.fixture(scope="module")
def lacam_labels():
    return load_script("benchmarks/training/lacam_labels.py")


def test_in_set_reads_bit_a_for_action_a(lacam_labels):
    masks = np.array([0b00001, 0b10010, 0b10010, 0b11111], dtype=np.uint8)
    actions = np.array([0, 1, 2, 4])
    assert lacam_labels.in_set(masks, actions).tolist() == [True, True, False, True]


def test_a_small_run_reports_shares_per_kind(lacam_labels, tmp_path):
    out = tmp_path / "labels.json"
    lacam_labels.main(["--agents", "6", "--size", "14", "--episodes", "2", "--max-steps", "20",
                       "--every", "4", "--json", str(out)])
    row = json.loads(out.read_text())["results"]["6"]
    counts = row["agent_steps"]
    assert row["lacam_queries"] >= 2 and row["lacam_unsolved"] == 0
    assert counts["all"] == 6 * row["lacam_queries"]  # every agent at every query
    assert counts["all"] >= counts["blocked"] >= counts["yield"]
    for name in lacam_labels.MEASURES:
        assert 0.0 <= row[name]["all"] <= 1.0
    # LaCAM's own plan from an uncrowded state mostly moves agents as PIBT would.
    assert row["lacam_in_pibt"]["all"] > 0.5
    # Two searches from the same uncrowded state mostly agree on the first move.
    assert row["lacam_reseeded"]["all"] > 0.5


def test_a_policy_without_the_priority_channel_is_refused(lacam_labels):
    with pytest.raises(SystemExit, match="channels"):
        lacam_labels.main(["--policy", str(WEIGHTS / "dhc.pt"), "--agents", "4", "--size", "12",
                           "--episodes", "1", "--max-steps", "4"])
