"""``phased-amp experiment --dry-run``: each run's state in the experiment folder, the training rate
measured on this machine, and the wall time that rate projects for the unfinished runs on 1 and N nodes."""
from __future__ import annotations

import dataclasses
import heapq
import json
import math
import os
import statistics
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from learner.app.checkpoint import checkpoint_step, list_checkpoints
from learner.app.config import ConfigError
from learner.app.experiments.grid import Grid, RunSpec, default_parallel
from learner.app.experiments.derived_weight import waiting_for
from learner.app.experiments.report import format_duration
from learner.app.experiments.run_task import read_result

#: Learner steps timed by a measurement, after one untimed step (its first batch, the actors' warm-up).
MEASURED_STEPS = 3


@dataclass(frozen=True)
class RunPlan:
    """One run of the grid as its folder holds it: ``finished``, ``started`` (a checkpoint, no result) or
    ``new``."""
    name: str
    state: str
    steps_done: int
    iterations: int
    env_steps_per_step: int
    #: The configuration whose runs must finish first (task_weight_from), while one of them has not.
    after: str | None = None

    @property
    def env_steps(self) -> int:
        return self.iterations * self.env_steps_per_step

    @property
    def env_steps_left(self) -> int:
        return 0 if self.state == "finished" else (self.iterations - self.steps_done) * self.env_steps_per_step


@dataclass(frozen=True)
class Rate:
    """Env steps per second of one run's training, and where the figure comes from."""
    env_steps_per_s: float
    source: str
    #: Seconds a run spends after training (curves, evaluation, export), where runs recorded them.
    after_training_s: float | None = None
    #: A learner step's update and sampling seconds, where measured now (None from finished runs).
    learner_s: float | None = None
    sample_s: float | None = None
    overlapped: bool = False
    #: How many runs trained at once on a node where the rate was measured (the projection's slots per node).
    runs_at_once: int = 1


def plan_runs(grid: Grid, out: Path) -> list[RunPlan]:
    """Every run of the grid with its state in ``out``; a started run goes on from its latest checkpoint."""
    plans = []
    for spec in grid.runs:
        run_dir = Path(out) / "runs" / spec.name
        per_step = spec.config.run.transitions_per_iteration
        if read_result(run_dir) is not None:
            plans.append(RunPlan(spec.name, "finished", grid.iterations, grid.iterations, per_step))
            continue
        saved = list_checkpoints(run_dir)
        done = min(checkpoint_step(saved[-1]), grid.iterations) if saved else 0
        after = grid.configuration(spec.configuration).task_weight_from if waiting_for(grid, out, spec) else None
        plans.append(RunPlan(spec.name, "started" if done else "new", done, grid.iterations, per_step, after))
    return plans


def rate_of_finished_runs(grid: Grid, out: Path, runs_at_once: int = 1) -> Rate | None:
    """The mean training rate of the grid's finished runs in ``out`` that trained ``runs_at_once`` at a
    time (their ``result.json`` says); if none did, of every finished run, as trained one at a time (None
    if none has finished)."""
    found: list[tuple[float, float | None, int | None]] = []
    for spec in grid.runs:
        result = read_result(Path(out) / "runs" / spec.name) or {}
        rate = (result.get("training") or {}).get("env_steps_per_s")
        if isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0:
            after = result.get("after_training_seconds")
            found.append((float(rate), float(after) if isinstance(after, (int, float)) else None,
                          result.get("runs_at_once")))
    chosen = [f for f in found if f[2] == runs_at_once] or found
    if not chosen:
        return None
    at_once = runs_at_once if chosen[0][2] == runs_at_once else 1
    rates = [f[0] for f in chosen]
    after = [f[1] for f in chosen if f[1] is not None]
    spread = f"{min(rates):,.0f}-{max(rates):,.0f}" if len(rates) > 1 else f"{rates[0]:,.0f}"
    how = f"{at_once} at a time" if at_once > 1 else "as they trained"
    source = (f"the mean of the {len(rates)} finished run{'s' if len(rates) > 1 else ''} in {out} "
              f"({spread} env steps/s, {how})")
    return Rate(statistics.fmean(rates), source, statistics.fmean(after) if after else None, runs_at_once=at_once)


def measure_rate(spec: RunSpec, log: Callable[[str], None], steps: int = MEASURED_STEPS) -> Rate:
    """Train ``spec``'s config for 1 + ``steps`` learner steps in a temporary folder (removed after) on
    the Ray this process is connected to and time the last ``steps``."""
    from learner.app.trainer import Trainer

    load = os.getloadavg()[0]
    if load > 0.5 * (os.cpu_count() or 1):
        log(f"note: the machine is busy (load {load:.1f} on {os.cpu_count()} CPUs): the measured rate is "
            f"lower than this machine's alone")
    log(f"measuring: {1 + steps} learner steps of {spec.name} in a temporary folder")
    with tempfile.TemporaryDirectory(prefix="phased-amp-measure-") as tmp:
        run = dataclasses.replace(spec.config.run, iterations=1 + steps, out=tmp, checkpoint_every=1 + steps,
                                  tensorboard=False)
        config = dataclasses.replace(spec.config, run=run,
                                     balancer=dataclasses.replace(spec.config.balancer, total_steps=1 + steps))
        trainer = Trainer(config.validate(), Path(tmp), quiet=True)
        try:
            trainer.train()
        finally:
            trainer.close()
        with open(Path(tmp) / "metrics.jsonl") as f:
            records = [json.loads(line) for line in f if line.strip()][1:]
    seconds = [r["iteration_seconds"] for r in records]
    if not seconds or sum(seconds) <= 0:
        raise RuntimeError(f"measuring {spec.name}: no timed learner step")
    rate = spec.config.run.transitions_per_iteration * len(seconds) / sum(seconds)
    return Rate(rate, f"measured now: {len(seconds)} learner steps of {spec.name} "
                      f"({sum(seconds) / len(seconds):.2f} s each)",
                learner_s=statistics.median(r["learner_seconds"] for r in records),
                sample_s=statistics.median(r["sample_seconds"] for r in records), overlapped=spec.config.run.overlap)


def makespan(durations: Sequence[float], slots: int) -> float:
    """The wall time of ``durations`` on ``slots`` workers, longest first, each to the earliest free one."""
    free = [0.0] * max(1, slots)
    for d in sorted(durations, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def projection_lines(grid: Grid, plans: Sequence[RunPlan], rate: Rate, nodes: int, slots: int = 1) -> list[str]:
    """The dry run's report: the runs with their states, the rate, and the projected wall times (``slots``:
    the runs the experiment trains at once on a node like this one)."""
    lines = [f"experiment {grid.name}/{grid.budget}: {len(plans)} runs of {grid.iterations:,} learner steps "
             f"from the {grid.preset} preset; nothing is trained (--dry-run)"]
    width = max(len(p.name) for p in plans)
    after = rate.after_training_s or 0.0
    for p in plans:
        state = {"finished": "finished", "new": "to train"}.get(p.state, f"at step {p.steps_done:,}")
        left = "" if p.state == "finished" else f"  {format_duration(p.env_steps_left / rate.env_steps_per_s + after)}"
        waits = f"  (after {p.after}'s runs on its motion: its task weight is theirs)" if p.after else ""
        lines.append(f"  {p.name:<{width}}  {state:<16} {p.env_steps / 1e6:7.1f} M env steps{left}{waits}")
    todo = [p for p in plans if p.state != "finished"]
    lines.append(f"rate: {rate.env_steps_per_s:,.0f} env steps/s per run, {rate.source}")
    if rate.learner_s is not None and rate.sample_s is not None:
        mode = "overlapped" if rate.overlapped else "one after the other"
        lines.append(f"  a step: the learner's update {rate.learner_s:.2f} s and sampling {rate.sample_s:.2f} s "
                     f"({mode})")
        if rate.learner_s >= rate.sample_s:
            lines.append("  the learner bounds a step, so more actors do not shorten a run; a learner on a GPU "
                         "(--device cuda) or a larger minibatch (a departure from the preset) would: "
                         "`phased-amp bench projection` measures what it can here")
    if not todo:
        lines.append("every run has finished: nothing to project")
        return lines
    times = [p.env_steps_left / rate.env_steps_per_s + after for p in todo]
    env_left = sum(p.env_steps_left for p in todo)
    extra = (f" and {format_duration(after)} of evaluation each" if rate.after_training_s
             else " (training only: evaluation adds minutes per run)")
    lines.append(f"left: {len(todo)} runs, {env_left / 1e6:,.1f} M env steps{extra}")
    k = rate.runs_at_once
    for n in sorted({1, nodes}):
        lines.append(f"  {n} node{'s' if n > 1 else ' '} like this one, {'one run' if k == 1 else f'{k} runs'} "
                     f"at a time each: {format_duration(makespan(times, n * k))}")
    if slots > k:
        lines.append(f"  (the experiment trains {slots} runs at a time on a node like this one, each slower than "
                     f"alone; no finished run here recorded training so, so this projects one at a time: an "
                     f"upper bound)")
    lines.append(f"  no number of nodes makes it shorter than its longest run, {format_duration(max(times))}: a run's "
                 f"learner is one process, so more nodes train more runs at once, not one run faster")
    if any(p.after for p in todo):
        lines.append("  (on N nodes the runs marked 'after' start once those runs finish: this projection, which "
                     "ignores that order, is a lower bound)")
    return lines


def dry_run(grid_path: Path, budget: str, out: Path, *, nodes: int, address: str | None = None,
            only: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    """Print the runs ``phased-amp experiment`` would train (``only``: those of them) and the wall time
    they project to; trains nothing and writes nothing in ``out``. The rate is the finished runs' in
    ``out``, or else measured now on a few learner steps of the first run left."""
    import ray

    from actors.ray_setup import ClusterUnreachable, start_ray
    from learner.app.experiments.runner import load_checked_grid

    grid_path, out = Path(grid_path), Path(out)
    grid = load_checked_grid(grid_path, budget, out, only)
    chosen = [(spec, plan) for spec, plan in zip(grid.runs, plan_runs(grid, out))
              if only is None or spec.name in only]
    plans = [plan for _, plan in chosen]
    left = [spec for spec, plan in chosen if plan.state != "finished"]
    slots = default_parallel(os.cpu_count() or 1, left or grid.runs)  # as the runner would, started here
    rate = rate_of_finished_runs(grid, out, slots)
    if rate is None and left:
        try:
            owns_ray = start_ray(address, num_cpus=os.cpu_count() or 2, log_to_driver=False)
        except ClusterUnreachable as exc:
            raise ConfigError(str(exc)) from None
        try:
            rate = measure_rate(left[0], log)
        finally:
            if owns_ray:
                ray.shutdown()
    if rate is None:
        log(f"experiment {grid.name}/{grid.budget}: every run has finished in {out}")
        return 0
    for line in projection_lines(grid, plans, rate, nodes, slots):
        log(line)
    return 0
