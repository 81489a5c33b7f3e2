"""Benchmark of learning itself (``bench learn``, not part of ``all``: it trains for minutes): the time to walk
from a fresh start, or the same figures from an existing run's metrics (``--from-run``)."""
from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from learner.app.cli_checks import check_seed
from learner.app.config import ConfigError, preset_config
from learner.app.monitoring import finite_number

#: A run walks once the mean length of the training episodes that ended in a step reaches this many control
#: steps (of the 300 an episode lasts at most).
WALK_EPISODE_LENGTH = 270
ITERATIONS = 2400  # the budget runs' schedule: 2,400 steps of 4,096 transitions, 9.8 M env steps
EVAL_EPISODES = 20  # as `phased-amp eval`
METRICS_FILES = ("metrics.jsonl", "metrics.jsonl.gz")


def check_options(minutes: float, seed: int, from_run: str | None) -> None:
    """ConfigError (one line) for a bad ``--minutes``, ``--seed`` or ``--from-run``, before anything runs."""
    if isinstance(minutes, bool) or not (math.isfinite(minutes) and minutes > 0):
        raise ConfigError(f"--minutes {minutes}: expected a finite number of minutes > 0")
    check_seed(seed)
    if from_run is not None:
        _metrics_file(Path(from_run))


def _metrics_file(run_dir: Path) -> Path:
    if not run_dir.is_dir():
        raise ConfigError(f"--from-run {run_dir}: not a folder")
    for name in METRICS_FILES:
        if (run_dir / name).is_file():
            return run_dir / name
    raise ConfigError(f"--from-run {run_dir}: no metrics.jsonl there (is it a run folder of `phased-amp train`?)")


def walk_point(records: list[dict[str, Any]], offset: float = 0.0) -> dict[str, float] | None:
    """The first record whose ``episode_length_mean`` reaches WALK_EPISODE_LENGTH: its step, env steps and
    ``offset`` plus the ``iteration_seconds`` of the records up to it (None if none reaches it)."""
    wall = offset
    for r in records:
        wall += finite_number(r.get("iteration_seconds")) or 0.0
        length = finite_number(r.get("episode_length_mean"))
        if length is not None and length >= WALK_EPISODE_LENGTH:
            return {"step": float(r["step"]), "env_steps": float(r["env_steps"]), "seconds": wall}
    return None


def _figures(records: list[dict[str, Any]], walk: dict[str, float] | None, wall: float, minutes: float,
             evaluation: dict[str, Any] | None) -> dict[str, float]:
    lengths = [v for v in (finite_number(r.get("episode_length_mean")) for r in records) if v is not None]
    nan = math.nan
    ev = evaluation or {}
    number = lambda key: nan if finite_number(ev.get(key)) is None else float(ev[key])  # noqa: E731
    return {
        "learn_walk_reached": float(walk is not None),
        "learn_seconds_to_walk": walk["seconds"] if walk else nan,
        "learn_env_steps_to_walk": walk["env_steps"] if walk else nan,
        "learn_step_to_walk": walk["step"] if walk else nan,
        "learn_steps": float(len(records)),
        "learn_env_steps": float(records[-1]["env_steps"]) if records else 0.0,
        "learn_wall_seconds": wall,
        "learn_minutes": minutes,
        "learn_episode_length_best": max(lengths) if lengths else nan,
        "learn_episode_length_last10": float(statistics.median(lengths[-10:])) if lengths else nan,
        "learn_eval_pose_error": number("pose_error"),
        "learn_eval_fall_rate": number("fall_rate"),
        "learn_eval_episode_length_mean": number("episode_length_mean"),
        "learn_eval_episodes": 0.0 if finite_number(ev.get("episodes")) is None else float(ev["episodes"]),
    }


def result_line(figures: dict[str, float], timing: str) -> str:
    """The one-line result (``timing`` says what the seconds count)."""
    f = figures
    head = f"time to walk (training episode length >= {WALK_EPISODE_LENGTH})"
    if f["learn_walk_reached"]:
        line = (f"{head}: {f['learn_seconds_to_walk']:,.0f} s {timing}, {f['learn_env_steps_to_walk']:,.0f} env "
                f"steps (learner step {f['learn_step_to_walk'] + 1:,.0f})")
    else:
        line = (f"{head}: not reached in {f['learn_steps']:,.0f} steps, {f['learn_env_steps']:,.0f} env steps, "
                f"{f['learn_wall_seconds']:,.0f} s {timing}; best episode length "
                f"{f['learn_episode_length_best']:.0f}")
    if f["learn_eval_episodes"]:
        line += (f"; eval ({f['learn_eval_episodes']:.0f} episodes): pose error {f['learn_eval_pose_error']:.3f}, "
                 f"fall rate {f['learn_eval_fall_rate']:.2f}")
    return line


def figures_from_run(run_dir: Path) -> dict[str, float]:
    """The time-to-walk figures of a finished (or running) run from its metrics: the seconds are the sum of
    its steps' ``iteration_seconds`` (start-up, checkpoints and evaluation not counted); the eval figures
    are its ``eval.json``'s where there is one."""
    from learner.app.plots import read_metrics_records

    records = read_metrics_records(_metrics_file(run_dir))
    if not records:
        raise ConfigError(f"--from-run {run_dir}: its metrics hold no step yet")
    evaluation = None
    if (run_dir / "eval.json").is_file():
        try:
            evaluation = json.loads((run_dir / "eval.json").read_text())
        except (OSError, json.JSONDecodeError):
            evaluation = None
    wall = sum(finite_number(r.get("iteration_seconds")) or 0.0 for r in records)
    return _figures(records, walk_point(records), wall, math.nan, evaluation)


def train_and_time(minutes: float, seed: int = 0, started: float | None = None, *, iterations: int = ITERATIONS,
                   envs_per_actor: int | None = None, horizon: int | None = None,
                   episodes: int = EVAL_EPISODES, run_dir: Path | None = None) -> dict[str, float]:
    """Train a fresh default-preset walk run (``iterations`` steps scheduled) for ``minutes`` of wall time
    from ``started`` (``time.monotonic()``; default now), then evaluate it over ``episodes`` episodes. The
    run folder is ``run_dir`` where given (kept), else a temporary one.

    The run trains in ``train(until=...)`` calls ending at its checkpoint steps (every
    ``run.checkpoint_every``), as one uninterrupted run would save; once a step's time is known, the last
    call ends at the step that fits in the time left, so the run stops at most one step after ``minutes``.
    A step's wall time is its call's start plus the ``iteration_seconds`` of the call's steps up to it.
    """
    from learner.app.evaluate import evaluate_run
    from learner.app.monitoring import read_metrics
    from learner.app.trainer import Trainer

    started = time.monotonic() if started is None else started
    deadline = started + 60.0 * minutes
    sizes = {k: v for k, v in (("envs_per_actor", envs_per_actor), ("horizon", horizon)) if v is not None}
    with tempfile.TemporaryDirectory(prefix="phased-amp-bench-learn-") as tmp:
        run_dir = Path(tmp) / "run" if run_dir is None else Path(run_dir)
        cfg = preset_config("default", iterations=iterations, seed=seed, out=str(run_dir), **sizes)
        trainer = Trainer(cfg, run_dir, quiet=True)
        records: list[dict[str, Any]] = []
        walk = None
        try:
            every = cfg.run.checkpoint_every
            while trainer.step < iterations and (trainer.step == 0 or time.monotonic() < deadline):
                call_start = time.monotonic()
                until = (trainer.step // every + 1) * every
                if records:
                    per_step = statistics.median(r["iteration_seconds"] for r in records[-every:])
                    until = min(until, trainer.step + max(1, int((deadline - call_start) / per_step)))
                elif call_start >= deadline:
                    until = trainer.step + 1
                summary = trainer.train(until=until)
                problem = summary["gave_up"] or summary["non_finite"] or (summary["interrupted"] and "interrupted")
                new = read_metrics(run_dir / "metrics.jsonl")[len(records):]
                records += new
                if walk is None:
                    walk = walk_point(new, offset=call_start - started)
                if problem:
                    print(f"bench learn: the run stopped at step {trainer.step}: {problem}", flush=True)
                    break
            wall = time.monotonic() - started
        finally:
            trainer.close()
        evaluation = evaluate_run(run_dir, episodes=episodes, seed=seed) if records else None
    return _figures(records, walk, wall, minutes, evaluation)


def run_benchmark(seconds: float = 2.0, minutes: float = 15.0, seed: int = 0, from_run: str | None = None,
                  started: float | None = None, **sizes: Any) -> dict[str, float]:
    """Flat dict of floats (``seconds`` is not used: the part runs for ``minutes``).

    Without ``from_run``: a fresh default-preset walk run on the budget's schedule (ITERATIONS steps,
    seed ``seed``, in a temporary folder) trained until ``minutes`` of wall time from ``started`` (the
    start of the bench command; :func:`train_and_time`), saved and evaluated over 20 episodes. With
    ``from_run``: the same figures from that run folder's metrics, without training (:func:`figures_from_run`).
    Figures: ``learn_walk_reached`` (1 or 0), ``learn_seconds_to_walk`` / ``learn_env_steps_to_walk`` /
    ``learn_step_to_walk`` at the first step whose training ``episode_length_mean`` reaches
    WALK_EPISODE_LENGTH (NaN if none does), ``learn_steps``, ``learn_env_steps``, ``learn_wall_seconds``,
    ``learn_episode_length_best`` / ``_last10`` (median of the last 10 steps), and the evaluation's
    ``learn_eval_pose_error``, ``learn_eval_fall_rate``, ``learn_eval_episode_length_mean``. Prints a
    one-line result (:func:`result_line`).
    """
    check_options(minutes, seed, from_run)
    if from_run is not None:
        figures = figures_from_run(Path(from_run))
        timing = "of training (sum of iteration_seconds; start-up not counted)"
        print(f"{from_run}: {result_line(figures, timing)}", flush=True)
        return figures
    figures = train_and_time(minutes, seed, started, **sizes)
    print(result_line(figures, "from the command's start"), flush=True)
    return figures

