"""Training curves of a run: one PNG of panels drawn from its ``metrics.jsonl``, phase boundaries marked."""
from __future__ import annotations

import gzip
import json
import math
from pathlib import Path
from typing import Any, Sequence

from learner.app.figure_files import pyplot, save_png

#: Panels: (title, [(metric key, label)], right-axis series or None).
PANELS: tuple[tuple[str, tuple[tuple[str, str], ...], tuple[tuple[str, str], ...]], ...] = (
    ("rewards (per step)", (("task_reward_mean", "task"), ("style_reward_mean", "style")), ()),
    ("balancer weights (applied; scheduled)", (("w_task", "w_task"), ("w_style", "w_style"),
                                               ("w_task_scheduled", "w_task scheduled"),
                                               ("w_style_scheduled", "w_style scheduled")), ()),
    ("balancer moving averages", (("ma_task", "MA task"), ("ma_style", "MA style")), ()),
    ("discriminator", (("disc_loss", "loss"),), (("disc_agent_acc", "agent acc"), ("disc_demo_acc", "demo acc"))),
    ("episodes", (("episode_length_mean", "length (steps)"),), (("fall_rate", "fall rate"),)),
    ("PPO losses", (("policy_loss", "policy"),), (("value_loss", "value"),)),
    ("PPO update size", (("approx_kl", "approx KL"),), (("clip_fraction", "clip fraction"),
                                                         ("explained_variance", "explained variance"))),
    ("discriminator logits", (("disc_demo_logit", "demo"), ("disc_agent_logit", "agent")),
     (("style_reward_zero_share", "share of zero style reward"),)),
    ("policy", (("action_mean_abs", "mean |action mean|"), ("action_std", "action std")),
     (("grad_penalty", "disc gradient penalty"),)),
    ("seconds per step", (("sample_seconds", "sampling"), ("learner_seconds", "learner")), ()),
    ("resident memory (MB)", (("learner_rss_mb", "learner"), ("actor_rss_mb", "actors (largest)"),
                              ("balancer_rss_mb", "balancer")), ()),
)


def read_metrics_records(path: Path) -> list[dict[str, Any]]:
    """The JSON objects of a metrics.jsonl (or a gzipped ``.jsonl.gz``), one per line; blank lines and a
    torn (unparsable) line, e.g. the last one of a crashed run, are skipped."""
    records = []
    with (gzip.open if str(path).endswith(".gz") else open)(path, "rt") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(obj, dict):
                records.append(obj)
    return records


def _value(record: dict, key: str) -> float:
    v = record.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    return float(v) if math.isfinite(v) else math.nan


def _series(steps: Sequence[float], records: Sequence[dict], key: str) -> tuple[list[float], list[float]]:
    """(x, y) of the records where both the step and ``key`` are finite numbers."""
    pairs = [(x, _value(r, key)) for x, r in zip(steps, records)]
    pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
    return [x for x, _ in pairs], [y for _, y in pairs]


def _infer_total_steps(metrics_path: Path, steps: list[float]) -> int | None:
    """run.iterations of a config.json next to the metrics file, else the last step + 1."""
    config = metrics_path.parent / "config.json"
    try:
        total = json.loads(config.read_text())["run"]["iterations"]
        if isinstance(total, int) and total > 0:
            return total
    except (OSError, ValueError, KeyError, TypeError):
        pass
    finite = [s for s in steps if math.isfinite(s)]
    return int(max(finite)) + 1 if finite else None


def plot_curves(metrics_path: Path, out_png: Path, total_steps: int | None = None,
                warmup_end: float = 0.2, transition_end: float = 0.3) -> Path:
    """Draw the training curves of ``metrics_path`` (metrics.jsonl) into ``out_png``; returns its path.

    ``total_steps``: the run's learner steps, for the phase lines at ``warmup_end * total_steps`` and
    ``transition_end * total_steps`` (default: ``run.iterations`` of a config.json beside the metrics
    file, else the last logged step + 1). An empty metrics file gives empty panels.
    """
    plt = pyplot()

    metrics_path, out_png = Path(metrics_path), Path(out_png)
    records = read_metrics_records(metrics_path)
    steps = [(_value(r, "step") if "step" in r else float(i)) for i, r in enumerate(records)]
    total = total_steps if total_steps is not None else _infer_total_steps(metrics_path, steps)
    boundaries = []
    if total:
        boundaries = [(f * total, name) for f, name in ((warmup_end, "warm-up end"),
                                                         (transition_end, "transition end"))
                      if f is not None and math.isfinite(f) and 0.0 < f <= 1.0]

    ncols = 2
    nrows = math.ceil(len(PANELS) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(12, 3.2 * nrows), squeeze=False, sharex=True)
    try:
        for ax, (title, left, right) in zip(axes.flat, PANELS):
            handles = []
            for key, label in left:
                handles += ax.plot(*_series(steps, records, key), label=label, linewidth=1.2)
            if right:
                ax2 = ax.twinx()
                colours = ("tab:green", "tab:red", "tab:purple")
                for (key, label), colour in zip(right, colours):
                    xs, ys = _series(steps, records, key)
                    handles += ax2.plot(xs, ys, label=label, linewidth=1.0, color=colour, alpha=0.8)
                    if key == "value_loss" and ys and min(ys) > 0:
                        ax2.set_yscale("log")
                        ax2.set_ylabel("value loss (log)", fontsize=8)
                if any(k.endswith("acc") or k == "fall_rate" for k, _ in right):
                    ax2.set_ylim(-0.02, 1.02)
            for x, name in boundaries:
                ax.axvline(x, color="0.4", linestyle="--", linewidth=0.9)
            ax.set_title(title, fontsize=10)
            ax.grid(True, alpha=0.3)
            if handles:
                ax.legend(handles, [h.get_label() for h in handles], fontsize=8, loc="best")
        for ax in axes[-1]:
            ax.set_xlabel("learner step")
        for ax in list(axes.flat)[len(PANELS):]:
            ax.set_visible(False)
        subtitle = f"{metrics_path}"
        if boundaries:
            subtitle += "  |  dashed: " + ", ".join(f"{name} (step {x:g})" for x, name in boundaries)
        fig.suptitle(subtitle, fontsize=9)
        fig.tight_layout()
        out_png.parent.mkdir(parents=True, exist_ok=True)
        save_png(fig, out_png, dpi=100)
    finally:
        plt.close(fig)
    return out_png
