"""`phased-amp experiment --dry-run`: the runs' states, the rate it projects from (finished runs', or a few
learner steps measured on a real local Ray), the wall times for 1 and N nodes, and that it trains nothing."""
import json
from pathlib import Path

import pytest

from learner.app.cli import main
from learner.app.experiments.grid import load_grid
from learner.app.experiments import projection
from learner.app.experiments.projection import dry_run, makespan
from learner.app.experiments.report import format_duration

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"


def _files(folder: Path) -> set[Path]:
    return {p.relative_to(folder) for p in folder.rglob("*")}


def test_makespan_puts_the_longest_runs_first_on_the_earliest_free_node():
    assert makespan([3, 3, 2, 2, 2], 1) == 12
    assert makespan([3, 3, 2, 2, 2], 2) == 7  # 3+2+2 | 3+2
    assert makespan([3, 3, 2, 2, 2], 10) == 3
    assert makespan([1, 1, 1, 1, 4], 2) == 4


def test_durations_read_in_seconds_then_minutes_then_hours():
    assert [format_duration(x) for x in (0, 12.4, 59.6, 185, 599.6, 2820, 7500)] == [
        "0 s", "12 s", "1 min 00 s", "3 min 05 s", "10 min", "47 min", "2 h 05 min"]


def test_the_projection_reads_finished_runs_rates_and_resumes_from_the_latest_checkpoint(tmp_path):
    grid = load_grid(PAPER, "smoke")
    per_step = grid.runs[0].config.run.transitions_per_iteration
    finished, started = grid.runs[0].name, grid.runs[1].name
    for name, rate in ((finished, 200.0), (grid.runs[2].name, 600.0)):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "result.json").write_text(json.dumps(
            {"training": {"env_steps_per_s": rate}, "after_training_seconds": 30.0}))
    (tmp_path / "runs" / started / "checkpoints").mkdir(parents=True)
    for step in (3, 5):
        (tmp_path / "runs" / started / "checkpoints" / f"step-{step:07d}.pt").write_bytes(b"")
    before = _files(tmp_path)
    lines: list[str] = []

    assert dry_run(PAPER, "smoke", tmp_path, nodes=3, log=lines.append) == 0

    assert _files(tmp_path) == before  # nothing written, nothing trained
    text = "\n".join(lines)
    assert "measuring" not in text
    assert "rate: 400 env steps/s per run, the mean of the 2 finished runs" in text
    rows = {line.split()[0]: line for line in lines if line.startswith("  ") and "env steps" in line}
    assert set(rows) == {r.name for r in grid.runs}
    assert "finished" in rows[finished] and "at step 5 " in rows[started]
    # each run left: its env steps left at 400 per second, plus the finished runs' 30 s after training
    left = [(grid.iterations - (5 if r.name == started else 0)) * per_step / 400.0 + 30.0
            for r in grid.runs if r.name not in (finished, grid.runs[2].name)]
    assert f"left: {len(left)} runs" in text
    assert f"1 node  like this one, one run at a time each: {format_duration(sum(left))}" in text
    assert f"3 nodes like this one, one run at a time each: {format_duration(makespan(left, 3))}" in text
    assert f"shorter than its longest run, {format_duration(max(left))}" in text


def test_runs_recorded_training_as_many_at_once_as_the_experiment_would_set_the_rate_and_the_slots(
        tmp_path, monkeypatch):
    monkeypatch.setattr(projection.os, "cpu_count", lambda: 2)  # a node like this one: 2 runs at a time
    grid = load_grid(PAPER, "smoke")
    per_step = grid.runs[0].config.run.transitions_per_iteration
    for spec, rate, at_once in zip(grid.runs, (300.0, 500.0, 900.0), (2, 2, 1)):
        (tmp_path / "runs" / spec.name).mkdir(parents=True)
        (tmp_path / "runs" / spec.name / "result.json").write_text(json.dumps(
            {"training": {"env_steps_per_s": rate}, "after_training_seconds": 10.0, "runs_at_once": at_once}))
    lines: list[str] = []

    assert dry_run(PAPER, "smoke", tmp_path, nodes=3, log=lines.append) == 0

    text = "\n".join(lines)
    assert "rate: 400 env steps/s per run, the mean of the 2 finished runs" in text and "2 at a time)" in text
    left = [grid.iterations * per_step / 400.0 + 10.0 for r in grid.runs[3:]]
    assert f"1 node  like this one, 2 runs at a time each: {format_duration(makespan(left, 2))}" in text
    assert f"3 nodes like this one, 2 runs at a time each: {format_duration(makespan(left, 6))}" in text
    assert "upper bound" not in text
    # without a run recorded so, every finished run's rate, one run at a time, and the note that says so
    for spec in grid.runs[:2]:
        (tmp_path / "runs" / spec.name / "result.json").unlink()
    lines.clear()
    assert dry_run(PAPER, "smoke", tmp_path, nodes=3, log=lines.append) == 0
    text = "\n".join(lines)
    assert "rate: 900 env steps/s per run" in text and "one run at a time each" in text
    assert "the experiment trains 2 runs at a time on a node like this one" in text and "upper bound" in text


def test_without_finished_runs_it_measures_a_few_learner_steps_and_leaves_no_folder(ray_local, tmp_path):
    out = tmp_path / "experiment"
    lines: list[str] = []
    only = load_grid(PAPER, "smoke").runs[0].name

    assert dry_run(PAPER, "smoke", out, nodes=2, only=[only], log=lines.append) == 0

    text = "\n".join(lines)
    assert f"measuring: 4 learner steps of {only} in a temporary folder" in text, text
    assert f"measured now: 3 learner steps of {only}" in text
    overlapped = load_grid(PAPER, "smoke").runs[0].config.run.overlap
    assert "  a step: the learner's update " in text
    assert ("(overlapped)" if overlapped else "(one after the other)") in text
    assert [line.split()[0] for line in lines if line.startswith("  ") and "env steps" in line] == [only]
    assert not out.exists()


@pytest.mark.parametrize("argv, error", [
    (["--dry-run", "--nodes", "0"], "--nodes 0: expected an integer >= 1, with --dry-run"),
    (["--nodes", "2"], "--nodes 2: expected an integer >= 1, with --dry-run"),
    (["--dry-run", "--only", "nosuch-walk-s0"], "--only nosuch-walk-s0: no run nosuch-walk-s0"),
    (["--dry-run", "--report-only"], "--dry-run trains and writes nothing: drop --report-only and --max-runs"),
])
def test_bad_dry_run_arguments_are_one_line_and_exit_2(argv, error, tmp_path, capsys):
    assert main(["experiment", str(PAPER), "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert error in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


def test_a_dry_run_on_an_out_that_is_a_file_is_refused_as_the_real_call_refuses_it(tmp_path, capsys):
    out = tmp_path / "results"
    out.write_text("not a folder")
    assert main(["experiment", str(PAPER), "--out", str(out), "--dry-run"]) == 2
    assert f"--out {out}: exists and is not a folder" in capsys.readouterr().err
