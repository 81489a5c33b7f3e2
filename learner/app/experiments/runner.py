"""``phased-amp experiment``: train a grid's runs as Ray tasks (finished ones skipped, interrupted ones
resumed), show progress, then judge every run and write the tables and figures."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import ray

from actors.ray_setup import ClusterUnreachable, start_ray
from learner.app.config import HOSTING_FIELDS, ConfigError, TrainConfig, differing_fields
from learner.app.experiments.code_version import code_change_note, source_commit
from learner.app.experiments.derived_weight import resolved, waiting_for
from learner.app.experiments.figures import figure1, weights_figure
from learner.app.experiments.frontier import frontier_figure, frontier_markdown
from learner.app.experiments.grid import Grid, RunSpec, default_parallel, load_grid, read_grid_file
from learner.app.experiments.judge import judge_motion
from learner.app.experiments.paper_claims import paper_claims_markdown
from learner.app.experiments.report import (format_duration, identical_configurations, results_csv,
                                            results_markdown, table_rows)
from learner.app.experiments.run_task import (POLICY_DIR, RunFailed, read_curves, read_result, CURVES_FILE,
                                              train_and_evaluate_task)
from learner.app.files import write_atomic, write_json_atomic
from learner.app.stop_signals import signals_as_interrupt

EXPERIMENT_FILE = "experiment.json"
JUDGE_FILE = "judge.json"


def run_dir_of(out: Path, spec: RunSpec) -> Path:
    return Path(out) / "runs" / spec.name


def spec_config(out: Path, spec: RunSpec) -> TrainConfig:
    """The run's config as its folder saves it (``run.out`` its folder)."""
    return dataclasses.replace(spec.config, run=dataclasses.replace(spec.config.run, out=str(run_dir_of(out, spec))))


def check_existing_runs(out: Path, grid: Grid) -> None:
    """ConfigError if a run folder of the grid holds a run of another config (the grid file was edited, or
    the runs a task weight was taken from changed)."""
    for spec in grid.runs:
        saved = run_dir_of(out, spec) / "config.json"
        if not saved.is_file():
            continue
        ready = resolved(grid, out, spec)
        if ready is None:
            raise ConfigError(f"{saved.parent} holds a run whose task weight comes from runs that have not "
                              f"finished ({', '.join(waiting_for(grid, out, spec))}): remove that folder or "
                              f"finish them first")
        diff = differing_fields(TrainConfig.load(saved), spec_config(out, ready), ignore_run=HOSTING_FIELDS)
        if diff:
            raise ConfigError(f"{saved.parent} holds a run with other settings than the grid gives it "
                              f"({', '.join(diff)}): remove that folder or choose another --out")


def check_only(grid: Grid, grid_path: Path, budget: str, only: Sequence[str] | None) -> None:
    """ConfigError unless every name of ``--only`` is a run of the grid (None: no --only)."""
    if only is not None:
        unknown = sorted(set(only) - {s.name for s in grid.runs})
        if unknown or not only:
            raise ConfigError(f"--only {','.join(only)}: no run {', '.join(unknown) or '(none given)'} in "
                              f"{grid_path} at budget {budget} (its runs: {', '.join(s.name for s in grid.runs)})")


def load_checked_grid(grid_path: Path, budget: str, out: Path, only: Sequence[str] | None) -> Grid:
    """The grid at ``budget``, once ``--only`` names its runs, ``out`` is a folder (or nothing yet) and
    the run folders in it hold runs of the grid's settings (ConfigError otherwise)."""
    grid = load_grid(grid_path, budget, read_grid_file(grid_path))
    check_only(grid, grid_path, budget, only)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    check_existing_runs(out, grid)
    return grid


def _last_step(run_dir: Path) -> int:
    """The number of steps a running run has logged (0 if none yet)."""
    try:
        with open(run_dir / "metrics.jsonl", "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 8192))
            lines = f.read().decode(errors="replace").strip().splitlines()
        for line in reversed(lines):
            try:
                return int(json.loads(line)["step"]) + 1
            except (ValueError, KeyError, TypeError):
                continue
    except OSError:
        pass
    return 0


def result_was_resumed(run_dir: Path) -> bool:
    return bool((read_result(run_dir) or {}).get("resumed"))


def progress_line(grid: Grid, out: Path, done: int, running: dict[str, tuple[float, float]], left: int,
                  started: float, per_run_seconds: list[float], parallel: int) -> str:
    """``N/M done, R running (name share ...), L left; elapsed, estimate``. ``running``: name -> (start
    time, share of its steps done when it started: a resumed run's head start)."""
    now = time.time()
    fractions = {name: _last_step(Path(out) / "runs" / name) / grid.iterations for name in running}
    estimate = None
    if per_run_seconds:
        estimate = sum(per_run_seconds) / len(per_run_seconds)
    else:  # from the running runs' pace in this call (a whole run's seconds)
        rates = [(now - t0) / (fractions[name] - f0) for name, (t0, f0) in running.items()
                 if fractions[name] - f0 > 0.02]
        estimate = sum(rates) / len(rates) if rates else None
    text = f"experiment {grid.name}/{grid.budget}: {done}/{len(grid.runs)} done, {len(running)} running"
    if running:
        text += " (" + ", ".join(f"{n} {fractions[n]:.0%}" for n in running) + ")"
    text += f", {left} left; {format_duration(now - started)} elapsed"
    if estimate is not None and (left or running):
        work = left + sum(1.0 - f for f in fractions.values())
        text += f", about {format_duration(estimate * work / max(1, min(parallel, left + len(running))))} to go"
    return text


def _judged(out: Path, grid: Grid, results: dict[str, dict], log: Callable[[str], None]) -> dict[str, Any]:
    """The judge's scores per motion whose runs have all finished (reused from judge.json while the set of
    runs is the same); run results get a ``judge`` entry. A motion with runs left keeps the judge it had
    (of an earlier set of runs, e.g. before a configuration was added) until they finish."""
    path = Path(out) / JUDGE_FILE
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        saved = {}
    judged = {}
    for motion in grid.motions:
        names = sorted(s.name for s in grid.runs if s.motion == motion)
        previous = saved.get(motion)
        if not names or not all(n in results for n in names):
            if previous:
                judged[motion] = previous
            continue
        if previous and sorted(previous["runs"]) == names and previous.get("settings") == grid.judge:
            judged[motion] = previous
            continue
        log(f"judging {motion}: one discriminator on the clip against the pooled rollouts of {len(names)} runs")
        result = judge_motion({n: Path(out) / "runs" / n / POLICY_DIR for n in names}, grid.judge)
        judged[motion] = {**result, "settings": grid.judge}
    write_json_atomic(path, judged)
    for motion, j in judged.items():
        for name, scores in j["runs"].items():
            if name in results:
                results[name] = {**results[name], "judge": scores}
    return judged


def write_report(out: Path, grid: Grid, meta: dict[str, Any], log: Callable[[str], None] = print) -> dict[str, Path]:
    """Judge the finished runs and write results.csv, results.md, figure1.png, weights.png and the grid's
    extra figures (frontier.png)."""
    out = Path(out)
    results = {s.name: r for s in grid.runs if (r := read_result(run_dir_of(out, s))) is not None}
    judge = _judged(out, grid, results, log)
    curves = {name: read_curves(run_dir_of(out, s) / CURVES_FILE) for s in grid.runs
              if (name := s.name) in results and (run_dir_of(out, s) / CURVES_FILE).is_file()}
    rows = table_rows(grid, results)
    paths = {"results.csv": out / "results.csv", "results.md": out / "results.md",
             "figure1.png": out / "figure1.png", "weights.png": out / "weights.png"}
    sections = paper_claims_markdown(grid, results)
    sections += frontier_markdown(grid, results, curves) if "frontier" in grid.figures else []
    write_atomic(paths["results.csv"], results_csv(rows))
    write_atomic(paths["results.md"], results_markdown(grid, rows, results, meta, judge,
                                                       identical_configurations(grid, curves), sections))
    figure1(grid, results, curves, paths["figure1.png"])
    weights_figure(grid, curves, paths["weights.png"])
    if "frontier" in grid.figures:
        paths["frontier.png"] = frontier_figure(grid, results, out / "frontier.png")
    return paths


def _write_experiment_file(out: Path, grid_path: Path, grid: Grid, command: str,
                           record_session: bool = True) -> dict[str, Any]:
    path = out / EXPERIMENT_FILE
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        previous = {}
    if previous and (previous.get("grid_name"), previous.get("budget")) != (grid.name, grid.budget):
        raise ConfigError(f"{out} holds experiment {previous.get('grid_name')!r} at budget "
                          f"{previous.get('budget')!r}: choose another --out for {grid.name!r} at {grid.budget!r}")
    if not record_session and previous:  # a report of runs trained by the recorded sessions
        return previous
    code = source_commit(out)
    sessions = previous.get("sessions", [])
    if record_session:
        sessions = sessions + [{"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command, **code}]
    meta = {"grid_name": grid.name, "grid_file": str(grid_path), "budget": grid.budget, "command": command,
            **code, "grid": grid.source, "sessions": sessions}
    write_json_atomic(path, meta)
    return meta


def run_experiment(grid_path: Path, budget: str, out: Path, *, parallel: int | None = None,
                   address: str | None = None, max_runs: int | None = None, progress_every: float = 60.0,
                   command: str = "", log: Callable[[str], None] = print, report_only: bool = False,
                   only: Sequence[str] | None = None) -> int:
    """Train every unfinished run of the grid (only those named in ``only`` if given; at most ``parallel``
    at once, at most ``max_runs`` in this call; none with ``report_only``), then write the report. Returns
    0 when every run has finished, 1 if a run failed, 3 if runs are left."""
    grid_path, out = Path(grid_path), Path(out)
    grid = load_checked_grid(grid_path, budget, out, only)
    out.mkdir(parents=True, exist_ok=True)
    meta = _write_experiment_file(out, grid_path, grid, command, record_session=not report_only)
    todo = [s for s in grid.runs if read_result(run_dir_of(out, s)) is None]
    done = len(grid.runs) - len(todo)
    todo = [s for s in todo if only is None or s.name in only]
    if max_runs is not None or report_only:
        todo = [] if report_only else todo[:max_runs]
    if todo and (note := code_change_note(meta)):
        log(note)
    failures: list[str] = []
    if todo:
        try:
            owns_ray = start_ray(address, num_cpus=os.cpu_count() or 2, log_to_driver=False)
        except ClusterUnreachable as exc:
            raise ConfigError(str(exc)) from None
        try:
            if parallel is None:
                parallel = default_parallel(ray.cluster_resources().get("CPU", 1), todo)
            log(f"experiment {grid.name}/{grid.budget}: {len(grid.runs)} runs, {done} finished before, "
                f"{len(todo)} to train, {parallel} at a time; folder {out}")
            with signals_as_interrupt((signal.SIGTERM,)):  # Ctrl-C is KeyboardInterrupt already
                failures = _train(grid, out, todo, parallel, done, progress_every, log)
        finally:
            if owns_ray:
                ray.shutdown()
    paths = write_report(out, grid, meta, log)
    finished = sum(read_result(run_dir_of(out, s)) is not None for s in grid.runs)
    log(f"{finished}/{len(grid.runs)} runs finished; " + ", ".join(str(p) for p in paths.values()))
    if failures:
        for f in failures:
            log(f"failed: {f}")
        return 1
    return 0 if finished == len(grid.runs) else 3


def _train(grid: Grid, out: Path, todo: list[RunSpec], parallel: int, done: int, progress_every: float,
           log: Callable[[str], None]) -> list[str]:
    queue, running, failures, durations = list(todo), {}, [], []
    at_once = min(parallel, len(todo))  # recorded with each result: the dry run projects from like runs
    started, last_line, changed = time.time(), 0.0, True
    try:
        while queue or running:
            while queue and len(running) < parallel:
                ready = next(((i, r) for i, s in enumerate(queue) if (r := resolved(grid, out, s)) is not None),
                             None)
                if ready is None:  # every run left takes its task weight from runs not finished yet
                    break
                spec = ready[1]
                del queue[ready[0]]
                identity = {"name": spec.name, "configuration": spec.configuration, "motion": spec.motion,
                            "seed": spec.seed, "runs_at_once": at_once}
                ref = train_and_evaluate_task.remote(spec_config(out, spec).to_dict(),
                                                     str(run_dir_of(out, spec).resolve()), identity,
                                                     grid.eval_episodes, grid.probe_episodes)
                running[ref] = (spec, time.time(), _last_step(run_dir_of(out, spec)) / grid.iterations)
            if not running:
                for spec in queue:
                    log(f"{spec.name} waits for {', '.join(waiting_for(grid, out, spec))} (its task weight is "
                        f"theirs): they have not finished")
                break
            if changed or time.time() - last_line >= progress_every:
                last_line, changed = time.time(), False
                log(progress_line(grid, out, done, {s.name: (t0, f0) for s, t0, f0 in running.values()},
                                  len(queue), started, durations, parallel))
            ready, _ = ray.wait(list(running), num_returns=1, timeout=min(progress_every, 10.0))
            for ref in ready:
                changed = True
                spec, t0, _ = running.pop(ref)
                try:
                    ray.get(ref)
                    done += 1
                    if not result_was_resumed(run_dir_of(out, spec)):  # a resumed run's time is part of one
                        durations.append(time.time() - t0)
                    log(f"finished {spec.name} in {format_duration(time.time() - t0)}")
                except (ray.exceptions.RayError, RunFailed) as exc:
                    cause = getattr(exc, "cause", None) or exc
                    failures.append(f"{spec.name}: {type(cause).__name__}: {str(cause).strip().splitlines()[-1]}")
                    log(f"run {spec.name} failed: {failures[-1]} (its checkpoints stay; the next call resumes it)")
        log(progress_line(grid, out, done, {}, 0, started, durations, parallel))
    except KeyboardInterrupt:
        log(f"interrupted: asking {len(running)} running run(s) to checkpoint and stop; "
            f"the next call resumes them")
        for ref in running:  # not recursive: cancelling a run's actor calls would fail its step unsaved
            ray.cancel(ref, recursive=False)
        ray.wait(list(running), num_returns=len(running), timeout=120)
        raise
    return failures

