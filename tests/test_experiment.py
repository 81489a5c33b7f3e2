"""`phased-amp experiment`: the paper grid's smoke budget end to end on a real local Ray, the applied
and scheduled weights of run3-observe and run4 (and the fixed-style control's, taken from run3's),
resuming without rerunning, and refused grid files."""
import csv
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from learner.app.config import ConfigError
from learner.app.experiments.grid import default_parallel, load_grid
from learner.app.stats import mean_ci, welch_difference
from learner.app.experiments.run_task import read_curves
from learner.app.experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"
OUTPUTS = ("experiment.json", "judge.json", "results.csv", "results.md", "figure1.png", "weights.png")
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def smoke(ray_local, tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment") / "smoke"
    lines = []
    status = run_experiment(PAPER, "smoke", out, progress_every=30, command="test", log=lines.append)
    return out, status, lines


def test_smoke_grid_writes_every_output_with_one_finite_row_per_configuration_and_motion(smoke):
    out, status, lines = smoke
    assert status == 0, lines
    for name in OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    grid = load_grid(PAPER, "smoke")
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["configuration"], r["motion"]) for r in rows] == [
        (c.name, m) for c in grid.configurations for m in grid.motions_of(c.name)]
    # the paper's six runs and the fixed-style control on three motions, run3-observe on walk only
    assert len(rows) == 6 * 3 + 1 and [r["motion"] for r in rows if r["configuration"] == "run3-observe"] == ["walk"]
    for r in rows:
        for key in ("disc_reward", "judge_reward", "pose_error", "pose_error_position", "pose_error_rotation",
                    "pose_error_joint", "targets_per_episode", "no_fall_share", "fall_rate", "forward_speed"):
            assert math.isfinite(float(r[key])), (r["configuration"], r["motion"], key)
    assert {r["paper_disc_reward"] for r in rows if r["configuration"] == "baseline"} == {"1.02", "1.01", "0.54"}
    md = (out / "results.md").read_text()
    assert "| run4 | walk | 1/1 |" in md and "LSGAN" in md and "judge" in md
    # the paper's phased run applied 0.5 / 0.5: run3-observe trains exactly like the baseline
    assert "`run3-observe` and `baseline` on walk" in md


def test_run3_observe_applies_half_half_while_its_schedule_moves_and_run4_applies_its_schedule(smoke):
    out, _, _ = smoke
    grid = load_grid(PAPER, "smoke")
    (observe,) = grid.runs_of("run3-observe", "walk")
    rows = read_curves(out / "runs" / observe.name / "curves.csv")
    assert {(r["w_task"], r["w_style"]) for r in rows} == {(0.5, 0.5)}
    scheduled = [r["w_task_scheduled"] for r in rows]
    assert max(abs(w - 0.5) for w in scheduled) > 0.05, scheduled  # computed weights moved
    for motion in grid.motions:
        (run4,) = grid.runs_of("run4", motion)
        assert run4.configuration == "run3"  # an alias: the same runs
        rows = read_curves(out / "runs" / run4.name / "curves.csv")
        late = [r for r in rows if r["progress"] >= 0.3]
        assert late and all((r["w_task"], r["w_style"]) == (r["w_task_scheduled"], r["w_style_scheduled"])
                            for r in late)
        assert max(abs(r["w_task"] - 0.5) for r in late) > 0.05
        # the control trains at run3's mean applied task weight after 30 % on this motion, from the start
        expected = round(sum(r["w_task"] for r in late) / len(late), 2)
        assert abs(expected - 0.5) >= 0.01, expected  # it differs from the preset's 0.5 it replaces
        (fixed,) = grid.runs_of("fixed-style", motion)
        saved = json.loads((out / "runs" / fixed.name / "config.json").read_text())
        assert saved["balancer"]["fixed_task_weight"] == expected
        rows = read_curves(out / "runs" / fixed.name / "curves.csv")
        assert {r["w_task"] for r in rows} == {expected}
        assert all(r["w_style"] == pytest.approx(1 - expected) for r in rows)


def test_resuming_skips_finished_runs_and_finishes_an_interrupted_one(smoke, tmp_path):
    out, _, _ = smoke
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    stamps = {p: p.stat().st_mtime_ns for p in copy.glob("runs/*/result.json")}
    # one run interrupted after its step-3 checkpoint: no result, metrics and checkpoints up to step 3
    victim = copy / "runs" / "run2-jog-s0"
    (victim / "result.json").unlink()
    for p in (victim / "checkpoints").glob("step-*.pt"):
        if p.name != "step-0000003.pt":
            p.unlink()
    # another run's result hidden: --only trains the named run alone and says runs are left
    other = copy / "runs" / "run1-walk-s0" / "result.json"
    other.rename(other.with_suffix(".hidden"))
    lines = []
    status = run_experiment(PAPER, "smoke", copy, command="test", log=lines.append, only=["run2-jog-s0"])
    assert status == 3, lines
    assert lines[0].startswith("experiment paper/smoke: 16 runs, 14 finished before, 1 to train"), lines[0]
    finished = [line for line in lines if line.startswith("finished ")]
    assert len(finished) == 1 and finished[0].startswith("finished run2-jog-s0"), finished
    other.with_suffix(".hidden").rename(other)
    for p, stamp in stamps.items():
        if p.parent != victim:
            assert p.stat().st_mtime_ns == stamp, p
    result = json.loads((victim / "result.json").read_text())
    assert result["resumed"] is True and result["training"]["steps"] == 6
    steps = [json.loads(line)["step"] for line in (victim / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(6))
    # everything finished: a third call trains nothing and rewrites the report
    lines = []
    assert run_experiment(PAPER, "smoke", copy, command="test", log=lines.append) == 0
    assert not any(line.startswith("finished ") for line in lines)
    # --report-only trains nothing, even with a run left
    (victim / "result.json").unlink()
    lines = []
    assert run_experiment(PAPER, "smoke", copy, command="test", log=lines.append, report_only=True) == 3
    assert not any(line.startswith(("finished ", "experiment paper/smoke")) for line in lines)
    assert "- runs: 15 of 16 finished" in (copy / "results.md").read_text()
    # the judge already trained on jog is kept (not thrown away) while a jog run is left
    judge = json.loads((copy / "judge.json").read_text())
    assert set(judge) == set(load_grid(PAPER, "smoke").motions) and "run2-jog-s0" in judge["jog"]["runs"]


def test_a_control_whose_source_runs_have_not_finished_waits_and_trains_nothing(smoke, tmp_path):
    out, _, _ = smoke
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "runs" / "fixed-style-walk-s0")
    (copy / "runs" / "run3-walk-s0" / "result.json").unlink()  # its source, as if interrupted
    lines = []
    status = run_experiment(PAPER, "smoke", copy, command="test", log=lines.append, only=["fixed-style-walk-s0"])
    assert status == 3, lines
    assert any(line.startswith("fixed-style-walk-s0 waits for run3-walk-s0") for line in lines), lines
    assert not (copy / "runs" / "fixed-style-walk-s0").exists()
    assert not any(line.startswith("finished ") for line in lines)


def test_only_names_runs_of_the_grid(tmp_path):
    with pytest.raises(ConfigError, match=r"--only run9-walk-s0: no run run9-walk-s0 in .*paper.toml.*baseline-walk-s0"):
        run_experiment(PAPER, "smoke", tmp_path / "out", command="test", log=lambda line: None,
                       only=["run9-walk-s0"])
    assert not (tmp_path / "out").exists()


def test_a_run_folder_of_other_settings_is_refused(smoke, tmp_path):
    out, _, _ = smoke
    edited = tmp_path / "paper.toml"
    edited.write_text(PAPER.read_text().replace('"balancer.alpha" = 0.95', '"balancer.alpha" = 0.96'))
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    with pytest.raises(ConfigError, match=r"run1-walk-s0 holds a run with other settings.*balancer.alpha"):
        run_experiment(edited, "smoke", copy, command="test", log=lambda line: None)


@pytest.mark.parametrize("change, words", [
    (lambda t: t + "\nbogus = 1\n", "unknown key"),
    (lambda t: t.replace('same_as = "run3"', 'same_as = "run9"'), "same_as"),
    (lambda t: t.replace('iterations = 2400', 'iterations = 2400\nconfigurations = ["baseline", "run4"]'),
     "alias needs its target"),
    (lambda t: t.replace('iterations = 2400', 'iterations = 2400\nconfigurations = ["baseline", "run3-observe"]\n'
                                              'motions = ["jog"]'), r"\['run3-observe'\] run on none of its motions"),
    (lambda t: t.replace('motions = ["walk"]  #', 'motions = []  #'), "run3-observe\\] motions = \\[\\]"),
    (lambda t: t.replace('same_as = "run3"', 'same_as = "run3"\nmotions = ["walk"]'),
     "run4\\]: an alias \\(same_as\\) has no settings of its own"),
    (lambda t: t.replace('"balancer.alpha" = 0.9,', '"balancer.alpha" = 1.5,', 1), "run run3-walk-s0.*alpha"),
    (lambda t: t.replace('"balancer.alpha" = 0.9,', '"balancer.nosuch" = 1,', 1), "has no field 'nosuch'"),
    (lambda t: t.replace("iterations = 2400", "iterations = 0"), "iterations"),
    (lambda t: t.replace("seeds = [0, 1, 2]", "seeds = [0, 0]"), "seeds repeat"),
    (lambda t: t.replace("[configurations.run2]", "[configurations.run2"), "not valid TOML"),
])
def test_bad_grid_files_are_refused_naming_the_problem(tmp_path, change, words):
    path = tmp_path / "grid.toml"
    path.write_text(change(PAPER.read_text()))
    with pytest.raises(ConfigError, match=words):
        load_grid(path, "cpu")  # the cpu budget lists its configurations
    if change(PAPER.read_text()).split("[budgets.cpu]")[1] == PAPER.read_text().split("[budgets.cpu]")[1]:
        with pytest.raises(ConfigError, match=words):  # a change outside the cpu budget's table
            load_grid(path, "paper")


def test_a_budget_may_start_its_runs_from_another_preset(tmp_path):
    paper = load_grid(PAPER, "paper")
    assert paper.preset == "paper" and {r.config.preset for r in paper.runs} == {"paper"}
    first = paper.runs[0].config
    assert (first.network.policy_hidden, first.run.transitions_per_iteration, first.ppo.minibatch_size) == (
        (1024, 1024), 1024, 32)
    assert {r.config.preset for r in load_grid(PAPER, "cpu").runs} == {"default"}  # the grid's preset
    path = tmp_path / "grid.toml"
    path.write_text(PAPER.read_text().replace('preset = "paper"', 'preset = "papr"'))
    with pytest.raises(ConfigError, match=r"\[budgets.paper\] preset = 'papr': expected one of"):
        load_grid(path, "paper")
    load_grid(path, "cpu")  # another budget's table is only checked for its keys


def test_runs_at_once_by_default_are_the_cpus_over_the_most_actors_a_run_has():
    runs = load_grid(PAPER, "cpu").runs
    one_actor = [r for r in runs if r.config.run.actors == 1]
    two_actors = [dataclasses.replace(r, config=dataclasses.replace(
        r.config, run=dataclasses.replace(r.config.run, actors=2))) for r in one_actor[:1]]
    assert one_actor and default_parallel(2, one_actor) == 2 and default_parallel(16.0, one_actor) == 16
    assert default_parallel(4, one_actor + two_actors) == 2
    assert default_parallel(1, two_actors) == 1  # never none at all


def test_cli_refuses_a_bad_grid_with_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([str(BIN / "phased-amp"), "experiment", str(tmp_path / "missing.toml"), "--out", str(out)],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 2 and "missing.toml" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_intervals():
    m, ci, n = mean_ci([1.0, 2.0])
    assert (m, n) == (1.5, 2) and ci == pytest.approx(12.706 * 0.5)  # t(0.975, 1) * s / sqrt(2), s = 0.7071
    m, ci, n = mean_ci([3.0])
    assert m == 3.0 and math.isnan(ci) and n == 1
    diff, half = welch_difference([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert diff == 0.0 and half == pytest.approx(2.776 * math.sqrt(2 / 3), rel=1e-3)  # df = 4


def test_the_recorded_command_names_paths_inside_the_checkout_relative_to_it(monkeypatch, tmp_path):
    from learner.app.cli import _relative_to_cwd

    monkeypatch.chdir(tmp_path)
    assert _relative_to_cwd(str(tmp_path / "experiments" / "results" / "x")) == "experiments/results/x"
    assert _relative_to_cwd(f"--out={tmp_path / 'runs'}") == "--out=runs"
    assert _relative_to_cwd("/elsewhere/grid.toml") == "/elsewhere/grid.toml" and _relative_to_cwd("cpu") == "cpu"


def test_the_steering_grid_defines_its_own_budgets_and_probes_steering(tmp_path):
    steering = ROOT / "experiments" / "steering.toml"
    grid = load_grid(steering, "screen")  # a budget name of its own
    assert grid.iterations == 1500 and grid.probe_episodes == 24 and grid.motions == ("locomotion",)
    forms = {r.configuration: (r.config.env.task_form, r.config.env.target_timeout_seconds) for r in grid.runs}
    assert forms == {"amp-form": ("amp", 0.0), "location": ("location", 0.0), "location-timeout": ("location", 5.0)}
    assert all(r.config.env.motions == ("locomotion",) for r in grid.runs)
    with pytest.raises(ConfigError, match=r"has no \[budgets.paper\] table \(it has: smoke, screen, cpu\)"):
        load_grid(steering, "paper")
    bad = tmp_path / "grid.toml"
    bad.write_text(steering.read_text().replace("probe_episodes = 24", "probe_episodes = -1"))
    with pytest.raises(ConfigError, match="probe_episodes"):
        load_grid(bad, "screen")
