"""TensorBoard: `train` writes every numeric metrics.jsonl field as a scalar of the same name at its learner
step (read back with TensorBoard's own EventAccumulator, and from the `tensorboard` server), a resumed run
shows each step once, `--no-tensorboard` writes none, and `export-tensorboard` writes existing runs' events."""
import csv
import gzip
import json
import math
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from balancer.core import PHASES
from learner.app.cli import _train_config, build_parser, main
from learner.app.config import HOSTING_FIELDS, TrainConfig, differing_fields, preset_config
from learner.app.monitoring import read_metrics
from learner.app.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TINY = ["--iterations", "3", "--envs-per-actor", "8", "--horizon", "8"]


def _events(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar series under ``folder``, as TensorBoard's reader loads it (purges applied)."""
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _expected(records: list[dict]) -> dict[str, list[tuple[int, float]]]:
    """What the event files should hold for these records: float32 values at each record's step; the
    phase as its index in PHASES; step itself, nulls and other text left out."""
    series: dict[str, list[tuple[int, float]]] = {}
    for r in records:
        for key, value in r.items():
            if key == "phase":
                value = PHASES.index(value)
            elif key == "step" or isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                continue
            series.setdefault(key, []).append((int(r["step"]), float(np.float32(value))))
    return series


def test_train_writes_every_metrics_field_as_a_tensorboard_scalar(ray_local, tmp_path):
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    records = read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in records] == [0, 1, 2]
    events = _events(out / "tensorboard")
    numeric = {k for r in records for k, v in r.items() if isinstance(v, (int, float)) and k != "step"}
    assert set(events) == numeric | {"phase"}
    assert len(events) >= 40
    assert events == _expected(records)
    assert json.loads((out / "config.json").read_text())["run"]["tensorboard"] is True


def test_no_tensorboard_writes_no_event_files(ray_local, tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--iterations", "1", "--envs-per-actor", "8", "--horizon", "8", "--no-tensorboard",
                 "--out", str(out)]) == 0
    assert len(read_metrics(out / "metrics.jsonl")) == 1
    assert not (out / "tensorboard").exists()
    assert json.loads((out / "config.json").read_text())["run"]["tensorboard"] is False

    def resumed(*flags: str) -> TrainConfig:  # as `train --resume` reads its config, flags included
        return _train_config(build_parser().parse_args(["train", "--resume", "--out", str(out), *flags]))

    assert resumed("--no-tensorboard").run.tensorboard is False
    assert resumed().run.tensorboard is True  # the resuming command decides, as for --metrics-port


def _served_scalars(logdir: Path, run: str, tag: str, want: list, port: int, tmp_path: Path) -> list:
    """The ``tag`` series of ``run`` as the `tensorboard` server (its default data server) shows it:
    polled until it equals ``want`` or 60 s pass."""
    log = open(tmp_path / "tensorboard.log", "wb")
    proc = subprocess.Popen([str(BIN / "tensorboard"), "--logdir", str(logdir), "--host", "127.0.0.1",
                             "--port", str(port), "--reload_interval", "1"], stdout=log, stderr=subprocess.STDOUT)
    query = urllib.parse.urlencode({"run": run, "tag": tag})
    got: list = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and got != want:
            time.sleep(0.5)
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/data/plugin/scalars/scalars?{query}",
                                            timeout=5) as r:
                    got = [(step, value) for _, step, value in json.load(r)]
            except OSError:
                continue
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    return got


def test_a_resumed_run_shows_each_step_once(ray_local, tmp_path, free_port):
    run = tmp_path / "run"
    cfg = preset_config("default", iterations=6, envs_per_actor=8, horizon=8, checkpoint_every=2, seed=1,
                        out=str(run))
    first = Trainer(cfg, run, quiet=True)
    try:
        first.train(until=5)  # checkpoints at steps 2, 4 and 5
    finally:
        first.close()
    # Without step 5's checkpoint the folder is what a crash after logging step 4, before saving, leaves:
    # the resumed run starts at step 4 again.
    (run / "checkpoints" / "step-0000005.pt").unlink()
    before = _events(run / "tensorboard")
    assert [s for s, _ in before["iteration_seconds"]] == [0, 1, 2, 3, 4]
    resumed = Trainer(cfg, run, resume=True, quiet=True)
    try:
        assert resumed.step == 4
        resumed.train()
    finally:
        resumed.close()
    records = read_metrics(run / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(6))
    events = _events(run / "tensorboard")
    assert events == _expected(records)  # each step once, step 4 with the resumed run's figures
    assert events["iteration_seconds"][4] != before["iteration_seconds"][4]
    served = _served_scalars(tmp_path, "run/tensorboard", "iteration_seconds", events["iteration_seconds"],
                             free_port(), tmp_path)
    assert served == events["iteration_seconds"]


def test_an_old_config_without_the_field_has_tensorboard_on_and_a_resume_may_change_it():
    saved = preset_config("default", iterations=3).to_dict()
    del saved["run"]["tensorboard"]
    old = TrainConfig.from_dict(saved)
    assert old.run.tensorboard is True
    off = old.with_settings(["run.tensorboard=false"])
    assert off.run.tensorboard is False
    assert "tensorboard" in HOSTING_FIELDS and differing_fields(old, off, ignore_run=HOSTING_FIELDS) == []
    with pytest.raises(ValueError, match="run.tensorboard"):
        old.with_settings(["run.tensorboard=2"])


def test_a_file_where_the_event_folder_goes_is_one_line_before_anything_starts(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "tensorboard").write_text("mine\n")
    assert main(["train", *TINY, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tensorboard: exists and is not a folder" in err[0] and "--no-tensorboard" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["tensorboard"]
    assert (out / "tensorboard").read_text() == "mine\n"


def _jsonl_gz(path: Path) -> list[dict]:
    with gzip.open(path, "rt") as f:
        return [json.loads(line) for line in f]


def _curves(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: (v if k == "phase" else float(v)) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def test_export_writes_the_event_files_of_committed_runs(tmp_path):
    walk = ROOT / "results" / "budget-runs" / "walk-s1"  # metrics.jsonl.gz, 2,400 steps
    grid = ROOT / "experiments" / "results" / "paper-cpu" / "runs" / "baseline-walk-s0"  # curves.csv
    out = tmp_path / "tb"
    proc = subprocess.run([str(BIN / "phased-amp"), "export-tensorboard", "--run", str(walk), str(grid),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["baseline-walk-s0", "walk-s1"]
    for folder, records in ((out / "walk-s1", _jsonl_gz(walk / "metrics.jsonl.gz")),
                            (out / "baseline-walk-s0", _curves(grid / "curves.csv"))):
        events = _events(folder)
        assert events == _expected(records), folder.name
        assert len(events["env_steps"]) == len(records) > 100
    acc = EventAccumulator(str(out / "walk-s1"))
    acc.Reload()
    times = [e.wall_time for e in acc.Scalars("iteration_seconds")]
    seconds = [r["iteration_seconds"] for r in _jsonl_gz(walk / "metrics.jsonl.gz")]
    assert times[-1] - times[0] == pytest.approx(sum(seconds[1:]), rel=1e-6)  # the relative axis: training time


def test_export_refuses_bad_runs_and_filled_targets_writing_nothing(tmp_path, capsys):
    walk = ROOT / "results" / "budget-runs" / "walk-s1"
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "tb"
    assert main(["export-tensorboard", "--run", str(walk), str(empty), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phased-amp export-tensorboard: ") and str(empty) in err[0]
    assert not out.exists()
    assert main(["export-tensorboard", "--run", str(walk), str(walk), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "both are named 'walk-s1'" in err[0]
    assert not out.exists()

    (out / "walk-s1").mkdir(parents=True)
    (out / "walk-s1" / "notes.txt").write_text("mine\n")
    assert main(["export-tensorboard", "--run", str(walk), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds files" in err[0]
    assert [p.name for p in (out / "walk-s1").iterdir()] == ["notes.txt"]


def test_the_benchmark_measures_the_write_beside_a_learner_step(ray_local):
    """The cost itself is `phased-amp bench tensorboard`'s figure, not a timed test's."""
    import math

    from benchmarks.tensorboard import run_benchmark

    figures = run_benchmark(seconds=0.2)
    assert figures["tensorboard_scalars_per_step"] >= 40
    for key in ("tensorboard_write_seconds_per_step", "tensorboard_learner_step_seconds",
                "tensorboard_write_over_learner_step"):
        assert math.isfinite(figures[key]) and figures[key] > 0, key
