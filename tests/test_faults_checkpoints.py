"""Checkpoints through faults: a driver SIGKILLed mid-run resumes to exactly the uninterrupted run and
the partial files of a killed save are removed; a corrupt newest checkpoint is skipped (saying why) by
resume and eval; a code-executing pickle is refused with the project's own message; export refuses to
write over a run folder or anything it did not write."""
import io
import json
import os
import signal
import shutil
import subprocess
import sys

import pytest
import torch

from learner.app.checkpoint import CheckpointError, list_checkpoints, load_checkpoint
from learner.app.cli import main
from learner.app.config import preset_config
from learner.app.monitoring import MEMORY_KEYS, read_metrics
from learner.app.run_lock import LOCK_FILE, RunFolderBusy, check_run_folder_free
from learner.app.trainer import Trainer
from processes import descendants, kill_all, wait_for_logged_steps

TIMING = ("env_steps_per_s", "iteration_seconds", "sample_seconds", "learner_seconds", *MEMORY_KEYS)
RUN = dict(iterations=8, actors=1, envs_per_actor=4, horizon=16, update_interval=2, checkpoint_every=2, seed=5)


def _without_timing(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def test_driver_sigkill_resumes_to_the_uninterrupted_run_and_partial_saves_are_removed(ray_local, tmp_path, capsys):
    straight = Trainer(preset_config("default", out=str(tmp_path / "a"), **RUN), tmp_path / "a", quiet=True)
    try:
        straight.train()
    finally:
        straight.close()

    out = tmp_path / "b"
    script = ("import sys; from learner.app.config import preset_config; from learner.app.trainer import Trainer; "
              f"Trainer(preset_config('default', out={str(out)!r}, **{RUN!r}), sys.argv[1]).train()")
    driver = subprocess.Popen([sys.executable, "-c", script, str(out)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    ray_processes = []
    try:
        wait_for_logged_steps(driver, out / "metrics.jsonl", 5)
        assert driver.poll() is None, "the run ended before it could be killed"
        with pytest.raises(RunFolderBusy, match=f"pid {driver.pid} on "):  # it holds its folder
            check_run_folder_free(out)
        ray_processes = descendants(driver.pid)  # its own local Ray
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=30)
    finally:
        driver.kill()
        kill_all(ray_processes)
    killed_after = len(read_metrics(out / "metrics.jsonl"))
    assert 5 <= killed_after < RUN["iterations"]
    # What a kill during a save leaves behind (write_atomic's temporary file).
    partial = out / "checkpoints" / ".step-0000006.pt.tmp-4194999"
    partial.write_bytes(b"half a checkpoint")
    resumed_from = load_checkpoint(list_checkpoints(out)[-1])["step"]

    assert main(["train", "--resume", "--out", str(out)]) == 0
    assert f"removed {partial}" in capsys.readouterr().out
    assert not partial.exists()
    assert not [p for p in (out / "checkpoints").iterdir() if ".tmp-" in p.name]
    a = _without_timing(read_metrics(tmp_path / "a" / "metrics.jsonl"))
    b = _without_timing(read_metrics(out / "metrics.jsonl"))
    assert [r["step"] for r in b] == list(range(RUN["iterations"]))  # each step once
    assert b == a  # field for field, but for the timings
    print(f"\ndriver SIGKILLed after {killed_after} logged steps; resumed from step {resumed_from}: "
          f"{killed_after - resumed_from} step(s) computed again")


def test_corrupt_newest_checkpoint_is_skipped_by_eval_and_resume(ray_local, tmp_path, capsys):
    out = tmp_path / "run"
    run = {**RUN, "iterations": 4}
    trainer = Trainer(preset_config("default", out=str(out), **run), out, quiet=True)
    try:
        trainer.train()
    finally:
        trainer.close()
    older, newest = list_checkpoints(out)
    assert (older.name, newest.name) == ("step-0000002.pt", "step-0000004.pt")
    newest.write_bytes(newest.read_bytes()[:1000])

    assert main(["eval", "--run", str(out), "--episodes", "2"]) == 0
    err = capsys.readouterr().err
    assert f"skipping checkpoint {newest}: corrupt or truncated checkpoint" in err
    assert "using step-0000002.pt" in err and "weights_only" not in err
    assert json.loads((out / "eval.json").read_text())["step"] == 2

    assert main(["train", "--resume", "--out", str(out)]) == 0
    assert f"skipping checkpoint {newest}" in capsys.readouterr().err
    assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [0, 1, 2, 3]
    assert load_checkpoint(newest)["step"] == 4  # written again, whole


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_code_executing_pickle_is_refused_with_the_projects_message(tmp_path):
    marker = tmp_path / "code-ran"
    evil = tmp_path / "step-0000001.pt"
    buffer = io.BytesIO()
    torch.save({"format": "phased-amp-checkpoint", "payload": _RunsCode(marker)}, buffer)
    evil.write_bytes(buffer.getvalue())
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(evil)
    message = str(caught.value)
    assert message.startswith(f"{evil}: refused") and "system" in message
    assert "weights_only=False" not in message and "\n" not in message
    assert not marker.exists()

    truncated = tmp_path / "step-0000002.pt"
    truncated.write_bytes(buffer.getvalue()[:200])
    with pytest.raises(CheckpointError, match="corrupt or truncated") as caught:
        load_checkpoint(truncated)
    assert "weights_only" not in str(caught.value) and "\n" not in str(caught.value)


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_export_refuses_a_run_folder_and_files_it_did_not_write(ray_local, tmp_path, capsys):
    run = tmp_path / "run"
    trainer = Trainer(preset_config("default", out=str(run), **{**RUN, "iterations": 2}), run, quiet=True)
    try:
        trainer.train()
    finally:
        trainer.close()
    other = tmp_path / "other"
    shutil.copytree(run, other)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("mine\n")
    for target, words in ((run, "holds a training run"), (other, "holds a training run"), (notes, "todo.txt")):
        before = _files(target)
        capsys.readouterr()
        assert main(["export", "--run", str(run), "--out", str(target)]) == 2, target
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"phased-amp export: {target}") and words in lines[0], lines
        assert _files(target) == before  # checkpoint, config.json, metrics.jsonl byte for byte
    load_checkpoint(list_checkpoints(run)[-1])  # still a training checkpoint: the run resumes

    policy = tmp_path / "policy"
    policy.mkdir()  # an empty folder
    assert main(["export", "--run", str(run), "--out", str(policy)]) == 0
    (exported,) = list_checkpoints(policy)
    assert load_checkpoint(exported, policy_ok=True)["kind"] == "policy" and not (policy / LOCK_FILE).exists()
    shutil.copy(exported, policy / "checkpoints" / "step-0000001.pt")  # an older export's policy
    assert main(["export", "--run", str(run), "--out", str(policy)]) == 0  # over its own export: replaced
    assert list_checkpoints(policy) == [exported]
    assert main(["export", "--run", str(policy), "--out", str(tmp_path / "new" / "copy")]) == 0  # a new folder
