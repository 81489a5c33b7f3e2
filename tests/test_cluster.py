"""`phased-amp train --address` joins a Ray cluster that is already running (a head started with
`ray start --head`, as `ray up` does), instead of starting its own local Ray; the `ray up` files in
deploy/ (cloud and on-prem) pass Ray's validator and start Ray with the project's settings."""
import copy
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from actors.ray_setup import ray_system_config

BIN = Path(sys.executable).parent
DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
LAUNCH_FILES = ("cluster.yaml", "cluster-local.yaml")


def ray_up_config(config: dict) -> dict:
    """What `ray up` checks before it contacts any machine: the provider's defaults filled in, on-prem
    node types derived (prepare_config), then the schema and cross-field checks (validate_config)."""
    from ray.autoscaler._private.util import prepare_config, validate_config

    prepared = prepare_config(copy.deepcopy(config))
    validate_config(prepared)
    return prepared


def test_train_joins_a_running_cluster(tmp_path, free_port):
    port, agent_port = free_port(), free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2",
         "--include-dashboard=false", f"--dashboard-agent-listen-port={agent_port}", "--disable-usage-stats",
         f"--system-config={json.dumps(ray_system_config())}", "--block"],
        stdout=open(tmp_path / "head.log", "wb"), stderr=subprocess.STDOUT, env=env)
    try:
        out = tmp_path / "run"
        deadline = time.monotonic() + 60
        while True:  # the head takes a few seconds to accept drivers
            proc = subprocess.run(
                [str(BIN / "phased-amp"), "train", "--address", f"127.0.0.1:{port}", "--iterations", "2",
                 "--envs-per-actor", "4", "--horizon", "16", "--out", str(out)],
                capture_output=True, text=True, timeout=240, env=env)
            if proc.returncode == 0 or time.monotonic() > deadline or (out / "metrics.jsonl").exists():
                break
            time.sleep(2)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
        records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
        assert [r["step"] for r in records] == [0, 1]
        assert (out / "summary.json").is_file()
        assert head.poll() is None  # the cluster outlives the training driver
    finally:
        head.terminate()
        head.wait(timeout=60)


@pytest.mark.parametrize("name", LAUNCH_FILES)
def test_cluster_launch_file_starts_ray_with_the_projects_settings(name):
    """The head that `ray up` starts gets actors.ray_setup.ray_system_config(), printed by the command its
    start line runs."""
    config = yaml.safe_load((DEPLOY / name).read_text())
    heads = [line for line in config["head_start_ray_commands"] if "ray start --head" in line]
    assert len(heads) == 1
    assert '--system-config="$(phased-amp ray-config)"' in heads[0]
    printed = subprocess.run([str(BIN / "phased-amp"), "ray-config"], capture_output=True, text=True, check=True)
    assert json.loads(printed.stdout) == ray_system_config()


@pytest.mark.parametrize("name", LAUNCH_FILES)
def test_cluster_launch_file_passes_rays_validator(name):
    config = yaml.safe_load((DEPLOY / name).read_text())
    prepared = ray_up_config(config)
    assert prepared["head_node_type"] in prepared["available_node_types"]
    assert prepared["max_workers"] >= 1
    with pytest.raises(Exception, match="not_a_ray_up_field"):  # the validator does refuse what it does not know
        ray_up_config({**config, "not_a_ray_up_field": 1})


def test_on_prem_file_uses_the_local_provider_with_its_machines():
    prepared = ray_up_config(yaml.safe_load((DEPLOY / "cluster-local.yaml").read_text()))
    provider = prepared["provider"]
    assert provider["type"] == "local" and provider["head_ip"] and provider["worker_ips"]
    (node_type,) = prepared["available_node_types"].values()
    assert node_type["min_workers"] == node_type["max_workers"] == len(provider["worker_ips"])
