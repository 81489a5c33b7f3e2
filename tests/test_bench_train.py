"""The train and learn benchmark parts at tiny sizes: real Trainers side by side give positive finite rates;
learn trains and evaluates a run, and reads a run folder's metrics (--from-run); bad options are one line."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.__main__ import main as bench_main
from benchmarks.learn import WALK_EPISODE_LENGTH, figures_from_run, train_and_time

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TINY = {"envs_per_actor": 4, "horizon": 8}


def test_train_part_runs_both_presets_side_by_side():
    # A process of its own: the part starts a local Ray with the CPUs both runs' actors ask for.
    code = ("import json; from benchmarks.train import run_benchmark; "
            f"print(json.dumps(run_benchmark(0.2, rounds=2, measured_steps=2, **{TINY!r})))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in ("old", "new"):
        for key in ("env_steps_per_s", "sample_seconds", "learner_seconds", "clip_fraction", "ppo_epochs_run"):
            assert math.isfinite(figures[f"train_{name}_{key}"]), key
        assert figures[f"train_{name}_env_steps_per_s"] > 0
        assert figures[f"train_{name}_sample_seconds"] > 0 and figures[f"train_{name}_learner_seconds"] > 0
        assert figures[f"train_{name}_measured_steps"] == 2  # one measured step per round, 2 rounds
    assert figures["train_new_ppo_epochs_run"] == 1  # the new default plans one epoch
    assert 1 <= figures["train_old_ppo_epochs_run"] <= 5
    for key in ("train_speedup_new_over_old", "train_sampling_only_env_steps_per_s", "train_new_over_sampling_only"):
        assert math.isfinite(figures[key]) and figures[key] > 0, key
    assert figures["train_speedup_new_over_old_min"] <= figures["train_speedup_new_over_old"] \
        <= figures["train_speedup_new_over_old_max"]


def test_learn_trains_evaluates_and_reads_the_run_back(tmp_path, capsys):
    run_dir = tmp_path / "run"
    trained = train_and_time(5.0, iterations=3, episodes=2, run_dir=run_dir, **TINY)
    assert trained["learn_steps"] == 3 and trained["learn_env_steps"] == 3 * 4 * 8
    assert trained["learn_walk_reached"] == 0 and math.isnan(trained["learn_seconds_to_walk"])
    assert trained["learn_eval_episodes"] == 2 and math.isfinite(trained["learn_eval_pose_error"])
    assert 0 < trained["learn_wall_seconds"] < 300

    out = tmp_path / "learn.json"
    assert bench_main(["learn", "--from-run", str(run_dir), "--json", str(out)]) == 0
    line = [s for s in capsys.readouterr().out.splitlines() if "time to walk" in s]
    assert len(line) == 1 and "not reached in 3 steps" in line[0], line
    read = json.loads(out.read_text())
    assert read["learn_walk_reached"] == 0 and read["learn_steps"] == 3
    assert math.isnan(read["learn_env_steps_to_walk"])
    assert read["learn_eval_pose_error"] == trained["learn_eval_pose_error"]  # from the run's eval.json

    # The same records with the second step's episodes long enough: walking from that step on.
    records = [json.loads(s) for s in (run_dir / "metrics.jsonl").read_text().splitlines()]
    records[1]["episode_length_mean"] = WALK_EPISODE_LENGTH
    walked = tmp_path / "walked"
    walked.mkdir()
    (walked / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    figures = figures_from_run(walked)
    assert figures["learn_walk_reached"] == 1 and figures["learn_step_to_walk"] == 1
    assert figures["learn_env_steps_to_walk"] == records[1]["env_steps"]
    assert figures["learn_seconds_to_walk"] == pytest.approx(records[0]["iteration_seconds"]
                                                             + records[1]["iteration_seconds"])


@pytest.mark.parametrize("minutes", ["0", "-1", "nan"])
def test_learn_minutes_must_be_positive(minutes, capsys):
    assert bench_main(["learn", "--minutes", minutes]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--minutes" in err[0], err


def test_learn_from_run_needs_a_run_folder(tmp_path, capsys):
    assert bench_main(["learn", "--from-run", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--from-run" in err[0] and "metrics.jsonl" in err[0], err
    assert bench_main(["train", "--from-run", str(tmp_path)]) == 2
    assert "only the learn part" in capsys.readouterr().err


def test_phased_amp_bench_learn_refuses_bad_minutes_in_one_line():
    proc = subprocess.run([str(BIN / "phased-amp"), "bench", "learn", "--minutes", "inf"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "--minutes inf" in proc.stderr


def test_all_leaves_the_learn_part_out():
    from benchmarks.__main__ import LONG_PARTS, PARTS, build_parser

    assert "learn" in LONG_PARTS and "learn" not in PARTS and "train" in PARTS
    assert "every part but learn" in " ".join(build_parser().format_help().split())
