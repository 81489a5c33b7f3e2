"""`phased-amp train --address` joins a Ray cluster that is already running (a head started with
`ray start --head`, as `ray up` does), instead of starting its own local Ray; the `ray up` files in
deploy/ (cloud and on-prem) pass Ray's validator and start Ray with the project's settings."""
import copy
import json
import os
import secrets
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


def test_address_auto_joins_a_starting_cluster_and_a_refused_token_is_one_line(tmp_path, free_port):
    port, agent_port = free_port(), free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=1",
         "--include-dashboard=false", f"--dashboard-agent-listen-port={agent_port}", "--disable-usage-stats",
         "--block"], stdout=open(tmp_path / "head.log", "wb"), stderr=subprocess.STDOUT, env=env)
    try:
        # started at once: the check waits within its timeout for the head to listen and its GCS to answer
        join = ("import ray; from actors.ray_setup import start_ray; start_ray('auto', connect_timeout=90); "
                "print(ray.is_initialized(), ray.get_runtime_context().gcs_address)")
        joined = subprocess.run([sys.executable, "-c", join], capture_output=True, text=True, timeout=180,
                                env={**env, "RAY_ADDRESS": f"127.0.0.1:{port}"})
        assert joined.returncode == 0, joined.stderr[-3000:] + (tmp_path / "head.log").read_text()[-2000:]
        initialized, gcs = joined.stdout.split()
        assert initialized == "True" and gcs.endswith(f":{port}")  # joined the head, not a Ray of its own

        out = tmp_path / "run"
        refused = subprocess.run(
            [str(BIN / "phased-amp"), "train", "--address", f"127.0.0.1:{port}", "--connect-timeout", "30",
             "--iterations", "2", "--out", str(out)], capture_output=True, text=True, timeout=120,
            env={**env, "RAY_AUTH_TOKEN": secrets.token_hex(32)})
        assert refused.returncode == 2, refused.stdout[-2000:] + refused.stderr[-2000:]
        lines = refused.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"phased-amp train: --address 127.0.0.1:{port}: "), lines
        assert "refused this client" in lines[0] and "token" in lines[0]
        assert not out.exists()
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


def test_prometheus_config_scrapes_rays_metrics_through_the_heads_service_discovery_file(tmp_path, free_port):
    """A Ray head with its dashboard (as `ray up` starts it) writes the service-discovery file that
    deploy/prometheus.yml's `ray` job reads, listing this node's metrics agent; a real Prometheus with
    that job then scrapes Ray's metrics."""
    import secrets
    import shutil
    import tempfile
    import urllib.request

    from conftest import prometheus_query

    temp_dir = Path(tempfile.mkdtemp(prefix="ray-sd-", dir="/tmp"))  # short: Ray's socket paths must fit
    port, dashboard, agent, client, metrics = (free_port() for _ in range(5))
    token = secrets.token_hex(32)  # this cluster's own token for Ray's token authentication
    (tmp_path / "auth_token").write_text(token + "\n")
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": token}
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=1",
         "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dashboard}",
         f"--dashboard-agent-listen-port={agent}", f"--ray-client-server-port={client}",
         f"--metrics-export-port={metrics}", f"--temp-dir={temp_dir}", "--disable-usage-stats", "--block"],
        stdout=open(tmp_path / "head.log", "wb"), stderr=subprocess.STDOUT, env=env)
    prometheus = None
    try:
        discovery = temp_dir / "prom_metrics_service_discovery.json"  # where deploy/prometheus.yml looks, under /tmp/ray
        deadline = time.monotonic() + 90
        while not (discovery.exists() and f":{metrics}" in discovery.read_text()):
            assert time.monotonic() < deadline and head.poll() is None, (tmp_path / "head.log").read_text()[-3000:]
            time.sleep(0.5)
        # Ray lists the node's own address; its metrics agent listens on every interface, and this test
        # stays on loopback: the same targets, on 127.0.0.1.
        groups = json.loads(discovery.read_text())
        for group in groups:
            group["targets"] = ["127.0.0.1:" + t.rsplit(":", 1)[1] for t in group["targets"]]
        loopback = tmp_path / "discovery.json"
        loopback.write_text(json.dumps(groups))

        config = yaml.safe_load((DEPLOY / "prometheus.yml").read_text())
        config["global"] = {"scrape_interval": "1s", "evaluation_interval": "1s"}
        config["rule_files"] = [str(DEPLOY / f) for f in config["rule_files"]]
        (ray_job,) = [job for job in config["scrape_configs"] if job["job_name"] == "ray"]
        assert ray_job["file_sd_configs"][0]["files"] == ["/tmp/ray/prom_metrics_service_discovery.json"]
        ray_job["file_sd_configs"][0]["files"] = [str(loopback)]
        ray_job["authorization"]["credentials_file"] = str(tmp_path / "auth_token")
        (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(config))
        web = free_port()
        prometheus = subprocess.Popen(
            [shutil.which("prometheus"), f"--config.file={tmp_path / 'prometheus.yml'}",
             f"--web.listen-address=127.0.0.1:{web}", f"--storage.tsdb.path={tmp_path / 'tsdb'}"],
            stdout=open(tmp_path / "prometheus.log", "wb"), stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{web}"
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(url + "/-/ready", timeout=1) as r:
                    if r.status == 200:
                        break
            except OSError:
                assert time.monotonic() < deadline, (tmp_path / "prometheus.log").read_text()[-3000:]
                time.sleep(0.3)
        up = prometheus_query(url, f'up{{job="ray", instance="127.0.0.1:{metrics}"}} == 1', timeout=60)
        if not up:
            with urllib.request.urlopen(url + "/api/v1/targets", timeout=5) as r:
                pytest.fail(f"Ray's metrics agent was not scraped: {r.read().decode()[:3000]}")
        assert prometheus_query(url, 'count({job="ray", __name__=~"ray_.+"}) > 0', timeout=30)
    finally:
        if prometheus is not None:
            prometheus.terminate()
            prometheus.wait(timeout=30)
        head.terminate()
        head.wait(timeout=60)
        shutil.rmtree(temp_dir, ignore_errors=True)
