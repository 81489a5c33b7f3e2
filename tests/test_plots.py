"""Training-curve plots (learner/app/plots.py) from a synthetic metrics.jsonl."""
import json
import math

import pytest

from learner.app.plots import PANELS, _series, plot_curves, read_metrics_records

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _synthetic_metrics(path, steps=60):
    with open(path, "w") as f:
        for s in range(steps):
            p = s / steps
            w_task = 1.0 if p < 0.2 else (0.5 if p >= 0.3 else 1.0 - 5 * (p - 0.2))
            record = {
                "step": s, "env_steps": 256 * (s + 1), "w_task": w_task, "w_style": 1.0 - w_task,
                "task_reward_mean": 0.2 + 0.5 * p, "style_reward_mean": 0.6 - 0.2 * p,
                "disc_loss": 0.5 * math.exp(-p), "disc_agent_acc": 0.5 + 0.3 * p, "disc_demo_acc": 0.6,
                "episode_length_mean": 20 + 100 * p, "fall_rate": 1.0 - 0.8 * p,
                "ma_task": 0.2 + 0.4 * p, "ma_style": 0.5, "policy_loss": -0.01 * p, "value_loss": 1.0 / (s + 1),
                "phase": "initial",
            }
            if s % 7 == 3:  # null values, as monitoring writes non-finite numbers
                record.update(episode_length_mean=None, fall_rate=None, ma_task=None, disc_loss=None)
            if s == 0:
                del record["ma_style"]  # a missing key is a gap too
            f.write(json.dumps(record) + "\n")
        f.write('{"step": 60, "w_ta')  # torn last line of a crashed run


def test_plot_writes_a_png(tmp_path):
    metrics = tmp_path / "metrics.jsonl"
    _synthetic_metrics(metrics)
    assert len(read_metrics_records(metrics)) == 60
    out = plot_curves(metrics, tmp_path / "plots" / "curves.png", total_steps=60)
    assert out == tmp_path / "plots" / "curves.png"
    data = out.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert 20_000 < len(data) < 5_000_000
    assert [p.name for p in out.parent.iterdir()] == ["curves.png"]  # no temporary file left
    drawn = {key for _, left, right in PANELS for key, _ in left + right}
    # The update diagnostics a user needs to see whether PPO and the discriminator are healthy.
    assert {"approx_kl", "clip_fraction", "explained_variance", "action_std", "action_mean_abs",
            "disc_agent_logit", "disc_demo_logit", "grad_penalty", "style_reward_zero_share",
            "sample_seconds", "learner_seconds", "disc_agent_acc", "episode_length_mean"} <= drawn


def test_plot_infers_total_steps_and_handles_empty_metrics(tmp_path):
    metrics = tmp_path / "metrics.jsonl"
    _synthetic_metrics(metrics, steps=10)
    (tmp_path / "config.json").write_text(json.dumps({"run": {"iterations": 100}}))
    out = plot_curves(metrics, tmp_path / "curves.png")  # phase lines at 20 and 30 of 100 steps
    assert out.read_bytes().startswith(PNG_SIGNATURE)
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert plot_curves(empty, tmp_path / "empty.png").read_bytes().startswith(PNG_SIGNATURE)


def test_missing_metrics_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError):
        plot_curves(tmp_path / "nope.jsonl", tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_null_values_are_left_out_not_zeroed(tmp_path):
    records = [{"step": 0, "fall_rate": 0.5}, {"step": 1, "fall_rate": None}, {"step": 2},
               {"step": 3, "fall_rate": 0.25}, {"step": 4, "fall_rate": True}]
    assert _series([0, 1, 2, 3, 4], records, "fall_rate") == ([0, 3], [0.5, 0.25])
    # a column that is null throughout (and a value loss with no positive values) still plots
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("".join(json.dumps({"step": s, "value_loss": None, "w_task": 1.0}) + "\n" for s in range(5)))
    assert plot_curves(metrics, tmp_path / "c.png", total_steps=5).read_bytes().startswith(PNG_SIGNATURE)
