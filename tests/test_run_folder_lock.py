"""One training run per run folder: a second `train` (fresh or --resume) into a folder being trained exits 2
naming the first's pid and writes nothing there; the cluster-placed learner task and an experiment's run
task meet the same lock. Real processes, a real local Ray."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from learner.app.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint
from learner.app.cli import main
from learner.app.config import preset_config
from learner.app.monitoring import read_metrics
from learner.app.run_lock import LOCK_FILE, RunFolderBusy, check_run_folder_free, lock_run_folder
from grids import one_run_grid
from processes import wait_for_logged_steps

BIN = Path(sys.executable).parent / "phased-amp"
ENV = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
FIRST = ["--iterations", "200", "--envs-per-actor", "8", "--horizon", "8", "--set", "run.checkpoint_every=5"]


def _files(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_second_train_into_a_folder_being_trained_exits_2_naming_the_first(tmp_path):
    out = tmp_path / "run"
    log = open(tmp_path / "first.log", "w+")
    first = subprocess.Popen([str(BIN), "train", *FIRST, "--out", str(out)], stdout=log, stderr=subprocess.STDOUT,
                             env=ENV)
    refused = {}
    try:
        wait_for_logged_steps(first, out / "metrics.jsonl", 2)
        assert first.poll() is None, "the first run ended before the second started"
        config = (out / "config.json").read_bytes()
        started = time.monotonic()  # a fresh run and a --resume, at once
        others = {name: subprocess.Popen([str(BIN), "train", *extra, "--out", str(out)], stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, env=ENV)
                  for name, extra in (("fresh", FIRST), ("resume", ["--resume"]))}
        for name, proc in others.items():
            try:
                _, err = proc.communicate(timeout=90)
            finally:
                proc.kill()
            refused[name] = (proc.returncode, err, time.monotonic() - started)
        # reading a run being trained works, and the lock stays out of the export
        while first.poll() is None and not list_checkpoints(out):
            time.sleep(0.1)
        assert main(["export", "--run", str(out), "--out", str(tmp_path / "policy")]) == 0
        assert not (tmp_path / "policy" / LOCK_FILE).exists()
        first.send_signal(signal.SIGINT)
        first.wait(timeout=120)
    finally:
        first.kill()
    log.seek(0)
    output = log.read()
    for name, (status, err, seconds) in refused.items():
        assert status == 2, (name, err[-3000:])
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"phased-amp train: {out}: a training run is writing"), lines
        assert f"pid {first.pid} on " in lines[0]
        assert seconds < 30, (name, seconds)
        print(f"\nsecond train ({name}) refused after {seconds:.1f} s: {lines[0]}")
    assert first.returncode == 130 and "checkpoint written" in output, output[-3000:]
    steps = [r["step"] for r in read_metrics(out / "metrics.jsonl")]
    assert steps == list(range(len(steps))) and len(steps) >= 2  # each step once, from one run
    assert load_checkpoint(latest_checkpoint(out))["step"] == len(steps)
    assert (out / "config.json").read_bytes() == config
    check_run_folder_free(out)  # the first's lock went with it


def test_the_cluster_placed_learner_task_meets_the_lock_and_writes_nothing(ray_local, tmp_path):
    from learner.app.learner_placement import run_on_cluster

    out = tmp_path / "run"
    config = preset_config("default", out=str(out), iterations=2, envs_per_actor=4, horizon=8,
                           learner_placement="cluster")
    with lock_run_folder(out):  # this process holds it; the task runs in a Ray worker
        with pytest.raises(Exception) as caught:
            run_on_cluster(config, out, False, 0.0, log=lambda line: None)
    cause = getattr(caught.value, "cause", caught.value)
    assert isinstance(cause, RunFolderBusy) and f"pid {os.getpid()} on " in str(cause), caught.value
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]


GRID = one_run_grid(2, horizon=8, minibatch=32)


def test_an_experiment_does_not_train_a_run_another_process_holds(ray_local, tmp_path):
    from learner.app.experiments.runner import run_experiment

    grid = tmp_path / "lock.toml"
    grid.write_text(GRID)
    out = tmp_path / "experiment"
    run = out / "runs" / "baseline-walk-s0"
    lines = []
    with lock_run_folder(run):  # another experiment command training that run, as far as this one can tell
        status = run_experiment(grid, "smoke", out, command="test", log=lines.append)
    assert status == 1, lines
    failed = [line for line in lines if line.startswith("failed: baseline-walk-s0: RunFolderBusy")]
    assert len(failed) == 1 and f"pid {os.getpid()} on " in failed[0], lines
    assert sorted(p.name for p in run.iterdir()) == [LOCK_FILE]  # no config, metrics or checkpoint
