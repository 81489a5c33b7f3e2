"""End-to-end training on a real local Ray with real MuJoCo actors: files, metrics, balancer weights
actually used by the learner, resume equivalence and checkpoint safety."""
import json
import math

import numpy as np
import pytest
import ray
import torch

from learner.app.checkpoint import CheckpointError, latest_checkpoint, list_checkpoints, load_checkpoint, save_checkpoint
from learner.app.cli import main
from learner.app.config import preset_config
from learner.app.monitoring import read_metrics
from learner.app.trainer import Trainer

REQUIRED = ("step", "env_steps", "w_task", "w_style", "weights_version", "phase", "ma_task", "ma_style",
            "task_reward_mean", "style_reward_mean", "disc_loss", "disc_agent_acc", "disc_demo_acc",
            "policy_loss", "value_loss", "episode_length_mean", "fall_rate", "env_steps_per_s", "policy_lag")


def test_cli_train_writes_run_folder_and_discriminator_learns(ray_local, tmp_path):
    out = tmp_path / "run"
    rc = main(["train", "--motion", "walk", "--schedule", "phased", "--iterations", "12", "--actors", "2",
               "--envs-per-actor", "8", "--horizon", "32", "--update-interval", "2", "--seed", "3",
               "--out", str(out)])
    assert rc == 0
    for name in ("config.json", "metrics.jsonl", "summary.json", "curves.png", "endpoints.json"):
        assert (out / name).is_file(), name
    assert list_checkpoints(out)
    records = read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(12))
    for r in records:
        for key in REQUIRED:
            assert key in r, key
        for key in ("disc_loss", "policy_loss", "value_loss", "task_reward_mean", "style_reward_mean"):
            assert math.isfinite(r[key]), (key, r)
    # The discriminator separates demonstrations from the (almost random) policy within the run.
    assert records[0]["disc_demo_acc"] < 0.8
    assert np.mean([r["disc_demo_acc"] for r in records[-3:]]) > 0.8
    assert np.mean([r["disc_agent_acc"] for r in records[-3:]]) > 0.8
    config = json.loads((out / "config.json").read_text())
    assert config["run"]["iterations"] == 12 and config["balancer"]["schedule"] == "phased"

    # A second `train` into the same folder without --resume is refused, nothing is overwritten.
    before = (out / "metrics.jsonl").read_bytes()
    assert main(["train", "--iterations", "12", "--out", str(out)]) == 2
    assert (out / "metrics.jsonl").read_bytes() == before


@pytest.mark.parametrize("overlap", [False, True])
def test_learner_multiplies_rewards_by_the_balancers_published_weights(ray_local, tmp_path, overlap):
    # Phased schedule over 10 steps: 0.5/0.5 before step 2, blend at 2, computed weights from step 3 on.
    cfg = preset_config("default", iterations=10, actors=2, envs_per_actor=4, horizon=16, update_interval=1,
                        out=str(tmp_path / "run"), checkpoint_every=100, overlap=overlap)
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    collected = []  # the raw batches as they came back from the actors
    collect = trainer._collect
    trainer._collect = lambda pending: collected.append(collect(pending)) or collected[-1]
    published_at = []
    step = trainer.balancer.step
    trainer.balancer.step = lambda s: published_at.append((s, step(s))) or published_at[-1][1]
    try:
        seen = []
        trainer.train()  # one call: with overlap on, batches really are sampled while the learner learns
        records = read_metrics(tmp_path / "run" / "metrics.jsonl")
        assert [s for s, _ in published_at] == list(range(10))
        for (s, weights), (batches, _), record in zip(published_at, collected, records):
            # Each batch was sampled under, and combined with, the weights the balancer published for
            # its step...
            assert {b["weights_version"] for b in batches} == {weights.version}
            assert (record["w_task"], record["w_style"], record["weights_version"]) == (
                weights.task, weights.style, weights.version)
            seen.append((weights.phase, weights.task, weights.style))
        # ...and the rewards PPO trained on are exactly that combination of the actors' raw rewards.
        c = trainer.algorithm.last_combination
        weights = published_at[-1][1]
        task = np.concatenate([b["task_rewards"] for b in collected[-1][0]], axis=1)
        style = np.concatenate([b["style_rewards"] for b in collected[-1][0]], axis=1)
        np.testing.assert_allclose(c["trained_rewards"], weights.task * task + weights.style * style, rtol=1e-6)
        assert not np.allclose(c["trained_rewards"], 0.5 * task + 0.5 * style)
        assert [p for p, _, _ in seen[:2]] == ["initial", "initial"]
        assert [(wt, ws) for _, wt, ws in seen[:2]] == [(0.5, 0.5), (0.5, 0.5)]
        adaptive = [s for s in seen if s[0] == "adaptive"]
        assert len(adaptive) == 7
        # Task and style magnitudes differ, so the adaptive weights have left 0.5 / 0.5.
        for _, wt, ws in adaptive:
            assert abs(wt - 0.5) > 0.05 and math.isclose(wt + ws, 1.0)
        stats = ray.get(trainer.balancer.handle.stats.remote())
        assert stats["reports_accepted"] == 2 * 10  # one report per actor batch, none lost, none extra
        expected_wt = stats["ma_style"] / (stats["ma_task"] + stats["ma_style"])
        assert stats["computed"]["task"] == pytest.approx(min(max(expected_wt, 0.2), 5.0) /
                                                          (min(max(expected_wt, 0.2), 5.0) +
                                                           min(max(1 - expected_wt, 0.2), 5.0)))
        assert [r["w_task"] for r in records] == [s[1] for s in seen]
        if overlap:
            assert [r["policy_lag"] for r in records[1:-1]] == [1.0] * 8
    finally:
        trainer.close()


def _params(trainer):
    return {**{f"ac.{k}": v.clone() for k, v in trainer.algorithm.actor_critic.state_dict().items()},
            **{f"d.{k}": v.clone() for k, v in trainer.algorithm.discriminator.state_dict().items()}}


@pytest.mark.parametrize("overlap", [False, True])
def test_resume_equivalence_single_actor(ray_local, tmp_path, overlap):
    kw = dict(iterations=6, actors=1, envs_per_actor=4, horizon=16, update_interval=2, checkpoint_every=3, seed=5,
              overlap=overlap)
    straight = Trainer(preset_config("default", out=str(tmp_path / "a"), **kw), tmp_path / "a", quiet=True)
    try:
        straight.train()
        p_straight = _params(straight)
    finally:
        straight.close()

    first = Trainer(preset_config("default", out=str(tmp_path / "b"), **kw), tmp_path / "b", quiet=True)
    try:
        first.train(until=3)
    finally:
        first.close()
    resumed = Trainer(preset_config("default", out=str(tmp_path / "b"), **kw), tmp_path / "b", resume=True,
                      quiet=True)
    try:
        assert resumed.step == 3
        resumed.train()
        p_resumed = _params(resumed)
    finally:
        resumed.close()
    assert p_straight.keys() == p_resumed.keys()
    for k in p_straight:
        torch.testing.assert_close(p_resumed[k], p_straight[k], rtol=0, atol=0, msg=k)
    a = read_metrics(tmp_path / "a" / "metrics.jsonl")
    b = read_metrics(tmp_path / "b" / "metrics.jsonl")
    assert [r["w_task"] for r in a] == [r["w_task"] for r in b]
    assert [r["task_reward_mean"] for r in a] == [r["task_reward_mean"] for r in b]


def test_corrupt_checkpoint_is_a_clear_error_and_never_replaces_a_good_one(ray_local, tmp_path, monkeypatch):
    out = tmp_path / "run"
    assert main(["train", "--iterations", "2", "--actors", "1", "--envs-per-actor", "4", "--horizon", "16",
                 "--out", str(out)]) == 0
    good = latest_checkpoint(out)
    good_bytes = good.read_bytes()
    state = load_checkpoint(good)

    # A write that produces a truncated file is refused before it can take a checkpoint's name.
    real_save = torch.save

    def truncating_save(obj, f):
        real_save(obj, f)
        f.seek(0)
        f.truncate(100)

    monkeypatch.setattr(torch, "save", truncating_save)
    with pytest.raises(CheckpointError):
        save_checkpoint(out, {**state, "step": 5})
    monkeypatch.setattr(torch, "save", real_save)
    assert list_checkpoints(out) == [good] and good.read_bytes() == good_bytes
    assert not [p for p in (out / "checkpoints").iterdir() if p.name != good.name]

    # A corrupted latest checkpoint: --resume names the file and exits without touching anything.
    good.write_bytes(good_bytes[: len(good_bytes) // 2])
    metrics_before = (out / "metrics.jsonl").read_bytes()
    assert main(["train", "--resume", "--out", str(out)]) == 2
    with pytest.raises(CheckpointError, match=good.name):
        load_checkpoint(good)
    assert (out / "metrics.jsonl").read_bytes() == metrics_before


def test_bad_config_is_rejected_at_the_entry_point(tmp_path, capsys):
    assert main(["train", "--iterations", "0", "--out", str(tmp_path / "x")]) == 2
    assert "run.iterations" in capsys.readouterr().err
    assert main(["train", "--alpha", "1.5", "--out", str(tmp_path / "x")]) == 2
    assert "alpha=1.5" in capsys.readouterr().err
    assert main(["train", "--update-interval", "0", "--out", str(tmp_path / "x")]) == 2
    assert "update_interval" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_balancer_killed_mid_run_is_restarted_with_its_state(ray_local, tmp_path):
    # Synchronous: a train(until=...) call ends with a checkpoint and nothing in flight, so with overlap the
    # crashed run's batches after each call would be sampled one policy version later than the straight run's.
    kw = dict(iterations=8, actors=1, envs_per_actor=4, horizon=16, update_interval=1, checkpoint_every=100, seed=2,
              overlap=False)
    straight = Trainer(preset_config("default", out=str(tmp_path / "a"), **kw), tmp_path / "a", quiet=True)
    try:
        straight.train()
    finally:
        straight.close()
    crashed = Trainer(preset_config("default", out=str(tmp_path / "b"), **kw), tmp_path / "b", quiet=True)
    try:
        crashed.train(until=3)
        ray.kill(crashed.balancer.handle, no_restart=True)   # between steps
        crashed.train(until=5)
        # ...and while a batch is being sampled: its report goes to a dead balancer and is re-sent.
        submit = crashed._submit

        def submit_then_kill(ref):
            pending = submit(ref)
            crashed._submit = submit
            ray.kill(crashed.balancer.handle, no_restart=True)
            return pending

        crashed._submit = submit_then_kill
        crashed.train()
        assert crashed.balancer.restarts == 2
    finally:
        crashed.close()
    a = read_metrics(tmp_path / "a" / "metrics.jsonl")
    b = read_metrics(tmp_path / "b" / "metrics.jsonl")
    for key in ("w_task", "w_style", "weights_version", "ma_task", "ma_style"):
        assert [r[key] for r in a] == [r[key] for r in b], key


def test_ctrl_c_finishes_the_step_and_checkpoints(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "run"
    proc = subprocess.Popen([str(Path(sys.executable).parent / "phased-amp"), "train", "--iterations", "500",
                             "--overlap", "--envs-per-actor", "4", "--horizon", "16", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if (out / "metrics.jsonl").exists() and len((out / "metrics.jsonl").read_text().splitlines()) >= 5:
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, output[-3000:]
    assert "checkpoint written" in output
    steps = len(read_metrics(out / "metrics.jsonl"))
    assert 5 <= steps < 500
    assert latest_checkpoint(out).name == f"step-{steps:07d}.pt"   # saved at the last finished step
    assert load_checkpoint(latest_checkpoint(out))["step"] == steps


def test_a_second_ctrl_c_aborts_with_one_line_and_keeps_the_checkpoints(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from learner.app.checkpoint import list_checkpoints

    out = tmp_path / "run"
    # Steps of 4,096 transitions: the second Ctrl-C lands while the first one's step is still running.
    proc = subprocess.Popen([str(Path(sys.executable).parent / "phased-amp"), "train", "--iterations", "500",
                             "--set", "run.checkpoint_every=2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and len(list_checkpoints(out)) < 1:
            time.sleep(0.1)
        saved = {p.name: p.read_bytes() for p in list_checkpoints(out)}
        proc.send_signal(signal.SIGINT)
        for line in proc.stdout:  # the status lines, until the first Ctrl-C is taken
            if line.startswith("SIGINT: finishing this step"):
                break
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr + stdout and "KeyboardInterrupt" not in stderr + stdout, stderr[-3000:]
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "aborted by Ctrl-C" in lines[0] and "--resume" in lines[0], stderr
    assert len(saved) >= 1
    for name, data in saved.items():  # written before the abort: kept (or rotated out by a newer one)
        path = out / "checkpoints" / name
        assert not path.exists() or path.read_bytes() == data
    assert load_checkpoint(latest_checkpoint(out))["step"] >= 2
