"""`phased-amp train` and `experiment` as schedulers and operators meet them: SIGTERM checkpoints like Ctrl-C
(exit 143), and an unreachable --address fails within --connect-timeout with one line, exit 2, before writing
anything."""
import os
import secrets
import signal
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from learner.app.checkpoint import latest_checkpoint, load_checkpoint
from learner.app.monitoring import read_metrics
from grids import one_run_grid
from listeners import not_ray
from processes import wait_for_logged_steps

BIN = Path(sys.executable).parent
ENV = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
# Without a token for Ray's token authentication Ray refuses before it dials; with one it dials the address.
WITH_TOKEN = {**ENV, "RAY_AUTH_TOKEN": secrets.token_hex(32)}


def _sigterm_after_steps(args: list[str], metrics: Path, timeout: float) -> tuple[str, int, float]:
    """Start ``phased-amp ARGS`` and send it SIGTERM once ``metrics`` has 3 steps; checks it exits 143 with
    no traceback, and returns its output, the steps it logged and the seconds from the signal to its exit."""
    proc = subprocess.Popen([str(BIN / "phased-amp"), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=ENV)
    try:
        wait_for_logged_steps(proc, metrics, 3, poll=0.1)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=timeout)
        seconds = time.monotonic() - sent
    finally:
        proc.kill()
    assert proc.returncode == 143, output[-3000:]
    assert "Traceback" not in output, output[-3000:]
    steps = len(read_metrics(metrics))
    assert 3 <= steps < 500
    return output, steps, seconds


TINY_TRAIN = ["train", "--iterations", "500", "--envs-per-actor", "4", "--horizon", "16"]


def test_sigterm_finishes_the_step_checkpoints_and_exits_143(tmp_path):
    out = tmp_path / "run"
    output, steps, seconds = _sigterm_after_steps([*TINY_TRAIN, "--out", str(out)], out / "metrics.jsonl", 120)
    assert "SIGTERM: finishing this step" in output and "checkpoint written" in output
    assert "SIGTERM handler" not in output, output[-3000:]
    assert latest_checkpoint(out).name == f"step-{steps:07d}.pt"  # saved at the last finished step
    assert load_checkpoint(latest_checkpoint(out))["step"] == steps
    print(f"\nSIGTERM after {steps} steps: exit 143 {seconds:.1f} s later, checkpoint at step {steps}, 0 steps lost")


def test_sigterm_stops_a_cluster_placed_learner_at_its_last_step_and_exits_143(tmp_path):
    """The learner runs as a Ray task (placement ``cluster``): SIGTERM to the command becomes Ray's cancel,
    which the task takes like its own Ctrl-C."""
    out = tmp_path / "run"
    output, steps, _ = _sigterm_after_steps(
        [*TINY_TRAIN, "--set", 'run.learner_placement="cluster"', "--out", str(out)], out / "metrics.jsonl", 120)
    assert "learner placed by Ray" in output and "stopping: the learner finishes its step" in output, output[-3000:]
    assert f"interrupted after step {steps}: checkpoint written" in output, output[-3000:]
    assert load_checkpoint(latest_checkpoint(out))["step"] == steps


def test_sigterm_stops_an_experiment_checkpointing_its_running_run_and_exits_143(tmp_path):
    grid, out = tmp_path / "grid.toml", tmp_path / "grid"
    grid.write_text(one_run_grid(500))
    run = out / "runs" / "baseline-walk-s0"
    output, steps, _ = _sigterm_after_steps(["experiment", str(grid), "--budget", "smoke", "--out", str(out)],
                                            run / "metrics.jsonl", 180)
    assert "interrupted (SIGTERM); the same command resumes it" in output, output[-3000:]
    assert "SIGTERM received" not in output, output[-3000:]
    assert not (run / "result.json").exists()
    assert load_checkpoint(latest_checkpoint(run))["step"] == steps  # the run checkpointed its last step


@pytest.mark.parametrize("address", ["127.0.0.1:1", "notahost:6379"])
def test_unreachable_address_fails_within_the_connect_timeout_writing_nothing(tmp_path, address):
    out = tmp_path / "run"
    started = time.monotonic()
    proc = subprocess.run([str(BIN / "phased-amp"), "train", "--address", address, "--connect-timeout", "3",
                           "--iterations", "2", "--out", str(out)], capture_output=True, text=True, timeout=120,
                          env=ENV)
    seconds = time.monotonic() - started
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phased-amp train: --address ") and address in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()  # no config.json, nothing
    assert seconds < 3 + 20  # the timeout plus the command's start (imports), far from Ray's own retries
    print(f"\n--address {address} --connect-timeout 3: exit 2 after {seconds:.1f} s: {lines[0]}")


def test_address_auto_that_finds_an_unreachable_cluster_fails_within_the_connect_timeout(tmp_path):
    out = tmp_path / "run"
    started = time.monotonic()
    proc = subprocess.run([str(BIN / "phased-amp"), "train", "--address", "auto", "--connect-timeout", "3",
                           "--iterations", "2", "--out", str(out)], capture_output=True, text=True, timeout=120,
                          env={**ENV, "RAY_ADDRESS": "127.0.0.1:1"})  # what `auto` reads first
    seconds = time.monotonic() - started
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    # Ray's resolution turns 127.0.0.1 into this machine's address; the port stays
    assert lines == [lines[0]] and re.match(r"phased-amp train: --address auto found \S+:1, which does not answer",
                                            lines[0]), lines
    assert not out.exists() and seconds < 3 + 20


def _train_at(address: str, connect_timeout: float, out: Path, env=WITH_TOKEN):
    started = time.monotonic()
    proc = subprocess.run([str(BIN / "phased-amp"), "train", "--address", address, "--connect-timeout",
                           f"{connect_timeout:g}", "--iterations", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=connect_timeout + 60, env=env)
    return proc, time.monotonic() - started


@pytest.mark.parametrize("kind", ["silent", "http", "closes"])
def test_an_address_that_answers_but_is_not_ray_fails_within_the_connect_timeout(tmp_path, free_port, kind):
    host, port, out = "127.0.0.1", free_port(), tmp_path / "run"
    with not_ray(kind, host, port):
        proc, seconds = _train_at(f"{host}:{port}", 3, out)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"phased-amp train: --address {host}:{port}"), lines
    assert "within 3 s" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()
    assert seconds < 3 + 20
    print(f"\n{kind} server on {host}:{port}, --connect-timeout 3: exit 2 after {seconds:.1f} s: {lines[0]}")


def test_address_auto_that_finds_a_port_that_is_not_ray_fails_within_the_connect_timeout(tmp_path, free_port):
    ray_host, port, out = "127.0.0.1", free_port(), tmp_path / "run"
    with not_ray("silent", ray_host, port):
        proc, seconds = _train_at("auto", 3, out, env={**WITH_TOKEN, "RAY_ADDRESS": f"{ray_host}:{port}"})
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"phased-amp train: --address auto found {ray_host}:{port}, which does not answer")
    assert not out.exists() and seconds < 3 + 20


def test_sigterm_while_connecting_exits_at_once_leaving_no_process(tmp_path, free_port):
    ray_host, port, out = "127.0.0.1", free_port(), tmp_path / "run"
    with not_ray("silent", ray_host, port) as listener:
        proc = subprocess.Popen([str(BIN / "phased-amp"), "train", "--address", f"{ray_host}:{port}",
                                 "--connect-timeout", "120", "--iterations", "2", "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=WITH_TOKEN)
        try:
            # the TCP check's connection, then one that waits for Ray's answer
            assert listener.wait_accepted(2, timeout=60), proc.poll()
            time.sleep(1)
            sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)
            seconds = time.monotonic() - sent
        finally:
            proc.kill()
        peers_gone = listener.peers_gone(timeout=10)
    assert seconds < 5, f"exit {proc.returncode} {seconds:.1f} s after SIGTERM"
    assert proc.returncode in (-signal.SIGTERM, 128 + signal.SIGTERM), proc.stdout.read()[-2000:]
    assert peers_gone  # no process of the command still holds a connection to the address
    assert not out.exists()
    print(f"\nSIGTERM while connecting: exit {proc.returncode} {seconds:.1f} s later")


def test_connect_timeout_is_validated(tmp_path):
    proc = subprocess.run([str(BIN / "phased-amp"), "train", "--connect-timeout", "0", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 2 and "run.connect_timeout" in proc.stderr
    assert not (tmp_path / "x").exists()
