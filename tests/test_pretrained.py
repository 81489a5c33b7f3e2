"""The shipped walk policy (pretrained/walk): its files are there and small, and evaluating it again gives
the figures committed in its eval.json (same seed, same code)."""
import json
from pathlib import Path

import pytest

from learner.app.checkpoint import load_checkpoint
from learner.app.evaluate import evaluate_run

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained" / "walk"


def test_the_shipped_policy_is_a_small_policy_export():
    for name in ("config.json", "metrics.jsonl", "eval.json", "curves.png", "walk.gif", "README.md"):
        assert (PRETRAINED / name).is_file(), name
    (policy,) = (PRETRAINED / "checkpoints").iterdir()
    assert policy.stat().st_size < 3_000_000
    state = load_checkpoint(policy, policy_ok=True)
    assert state["kind"] == "policy" and "replay" not in state["amp"] and "actors" not in state


def test_evaluating_the_shipped_policy_reproduces_its_committed_figures(tmp_path):
    committed = json.loads((PRETRAINED / "eval.json").read_text())
    result = json.loads(json.dumps(evaluate_run(PRETRAINED, episodes=committed["episodes"], seed=committed["seed"],
                                                out=tmp_path / "eval.json")))
    assert result.keys() == committed.keys()
    # Bit-equal on the CPU that wrote eval.json; another CPU family's float kernels (AMD here against the
    # Intel machine the policy was trained on) move the chaotic rollouts by ~0.1 %, never the counts.
    for key, value in committed.items():
        if isinstance(value, float) and key not in ("fall_rate", "no_fall_share", "targets_per_episode",
                                                    "episode_length_mean"):
            assert result[key] == pytest.approx(value, rel=1e-2), key
        else:
            assert result[key] == value, key
