"""A worker node lost mid-training: a head and a second Ray node on 127.0.0.1 (`ray start --head` and
`ray start --address`, as on a cluster), the two actors spread over both, the second node's raylet
SIGKILLed; the run recreates the lost actor on the head and completes."""
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from actors.ray_setup import ray_system_config
from learner.app.monitoring import read_metrics
from processes import descendants, kill_all

BIN = Path(sys.executable).parent
ENV = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.2)


@pytest.mark.slow
def test_training_goes_on_when_a_worker_node_is_lost(tmp_path, free_port):
    port = free_port()
    common = ["--node-ip-address=127.0.0.1", "--disable-usage-stats", "--block"]
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
         f"--dashboard-agent-listen-port={free_port()}", f"--system-config={json.dumps(ray_system_config())}",
         *common], stdout=open(tmp_path / "head.log", "wb"), stderr=subprocess.STDOUT, env=ENV)
    worker_log = tmp_path / "worker.log"
    worker = trainer = None
    try:
        _wait_for(lambda: "Ray runtime started" in (tmp_path / "head.log").read_text(errors="replace"), 300, "the head")
        worker = subprocess.Popen(
            [str(BIN / "ray"), "start", f"--address=127.0.0.1:{port}", "--num-cpus=1",
             f"--dashboard-agent-listen-port={free_port()}", *common],
            stdout=open(worker_log, "wb"), stderr=subprocess.STDOUT, env=ENV)
        _wait_for(lambda: "Ray runtime started" in worker_log.read_text(errors="replace"), 300, "the second node")

        out = tmp_path / "run"
        iterations = 16
        trainer = subprocess.Popen(
            [str(BIN / "phased-amp"), "train", "--address", f"127.0.0.1:{port}", "--actors", "2",
             "--iterations", str(iterations), "--envs-per-actor", "4", "--horizon", "16", "--out", str(out)],
            stdout=open(tmp_path / "train.log", "wb"), stderr=subprocess.STDOUT, env=ENV)
        metrics = out / "metrics.jsonl"
        _wait_for(lambda: trainer.poll() is not None or (metrics.exists() and len(read_metrics(metrics)) >= 4),
                  300, "4 training steps")
        assert trainer.poll() is None, (tmp_path / "train.log").read_text()[-3000:]
        assert read_metrics(metrics)[0]["actor_nodes"] == 2  # one actor on each node

        raylets = [pid for pid, name in descendants(worker.pid).items() if name == "raylet"]
        assert len(raylets) == 1
        killed_after = len(read_metrics(metrics))
        kill_all(raylets)
        killed_at = time.monotonic()
        trainer.wait(timeout=600)
        run_seconds = time.monotonic() - killed_at
        log = (tmp_path / "train.log").read_text(errors="replace")
        assert trainer.returncode == 0, log[-4000:]
    finally:
        for proc in (trainer, worker, head):
            if proc is not None and proc.poll() is None:
                left = descendants(proc.pid)
                proc.terminate()
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                kill_all(left)

    records = read_metrics(metrics)
    assert [r["step"] for r in records] == list(range(iterations))  # each step once
    assert records[-1]["actor_restarts"] == 1 and records[-1]["actor_nodes"] == 1
    assert records[-1]["env_steps"] == iterations * 2 * 4 * 16
    lost = [line for line in log.splitlines() if " lost on node " in line]
    assert len(lost) == 1 and "recreated on node " in lost[0], log[-4000:]
    lost_on, placed_on = re.findall(r"on node \S+ \((\w+)\)", lost[0])
    assert lost_on != placed_on  # re-placed on the head
    status = [line for line in log.splitlines() if line.startswith("step ")]
    assert "actors on 1 node(s), 1 restart(s)" in status[-1]  # the last line also carries the memory figures
    restart_step = next(r["step"] for r in records if r["actor_restarts"] == 1)
    print(f"\nworker node's raylet SIGKILLed after {killed_after} steps; the restart came at step {restart_step}, "
          f"which took {records[restart_step]['iteration_seconds']:.1f} s; the run finished {run_seconds:.1f} s "
          f"after the kill; {lost[0]}")
