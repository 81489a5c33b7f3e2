"""The shipped policies: walk (pretrained/walk), whose evaluation reproduces the figures committed in its
eval.json (same seed, same code), and the steering policy (pretrained/locomotion): files there, small, and
steering in a short probe."""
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


STEERING = PRETRAINED.parent / "locomotion"


def test_the_shipped_steering_policy_is_a_small_export_of_a_locomotion_run():
    for name in ("config.json", "metrics.jsonl.gz", "eval.json", "eval_paths.png", "eval_probe_paths.png",
                 "curves.png", "motions.json", "locomotion.gif", "README.md"):
        assert (STEERING / name).is_file(), name
    (policy,) = (STEERING / "checkpoints").iterdir()
    assert policy.stat().st_size < 3_000_000
    assert load_checkpoint(policy, policy_ok=True)["kind"] == "policy"
    config = json.loads((STEERING / "config.json").read_text())
    assert config["env"]["motions"] == ["locomotion"] and config["env"]["task_form"] == "location"
    committed = json.loads((STEERING / "eval.json").read_text())
    assert committed["episodes"] == 20 and set(committed["direction_probe"]) == {"ahead", "side", "behind"}


def test_the_shipped_steering_policy_reaches_targets_to_its_side():
    """Two side-probe episodes (every target 75-105 degrees off the heading at 2-3 m): the walk policy
    reaches 0.5 a episode there; a policy that steers reaches more."""
    from learner.app.evaluate import direction_probe, load_run

    probe = direction_probe(load_run(STEERING), episodes=2, seed=0, directions=("side",))
    assert set(probe) == {"side"}
    assert probe["side"]["fall_rate"] == 0.0 and probe["side"]["targets_per_episode"] >= 1.5, probe
