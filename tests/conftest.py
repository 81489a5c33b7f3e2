"""Shared fixtures: a real local Ray (started once per session) and per-test temporary run folders."""

import pytest

import motions  # noqa: F401  (the project's GL choice, made before test modules import mujoco)


@pytest.fixture(scope="session")
def ray_local():
    """A real single-node Ray on this machine, shared by every test that asks for it."""
    import ray

    from actors.ray_setup import start_ray  # the settings training runs under

    start_ray(namespace="phased-amp-tests")
    yield ray
    ray.shutdown()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port():
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port


@pytest.fixture
def prometheus_server(tmp_path):
    """Start a real Prometheus (Debian's `prometheus` binary) on loopback scraping the given targets.

    Usage: ``url = prometheus_server(["127.0.0.1:9100"])``; then query ``url + "/api/v1/query"``.
    The server scrapes (and evaluates the given ``rule_files``) every second and is stopped at the end of
    the test.
    """
    import shutil
    import subprocess
    import time
    import urllib.request

    binary = shutil.which("prometheus")
    if binary is None:
        pytest.fail("the `prometheus` binary is missing: `make test` installs it (apt-get install prometheus)")
    procs = []

    def start(targets: list[str], rule_files: tuple = ()) -> str:
        port = _free_port()
        config = tmp_path / f"prometheus-{port}.yml"
        rules = f"rule_files: [{', '.join(repr(str(f)) for f in rule_files)}]\n" if rule_files else ""
        config.write_text(
            "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\n" + rules +
            "scrape_configs:\n  - job_name: phased-amp\n    static_configs:\n"
            f"      - targets: [{', '.join(repr(t) for t in targets)}]\n")
        log = open(tmp_path / f"prometheus-{port}.log", "wb")
        proc = subprocess.Popen(
            [binary, f"--config.file={config}", f"--web.listen-address=127.0.0.1:{port}",
             f"--storage.tsdb.path={tmp_path / f'tsdb-{port}'}"], stdout=log, stderr=subprocess.STDOUT)
        procs.append(proc)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url + "/-/ready", timeout=1) as r:
                    if r.status == 200:
                        return url
            except OSError:
                time.sleep(0.2)
        pytest.fail(f"prometheus did not become ready; see {log.name}")

    yield start
    for proc in procs:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def prometheus_query(url: str, expr: str, timeout: float = 20.0) -> list:
    """Poll Prometheus' HTTP API until `expr` returns a non-empty vector (or fail after `timeout`)."""
    import json
    import time
    import urllib.parse
    import urllib.request

    deadline = time.monotonic() + timeout
    while True:
        q = urllib.parse.urlencode({"query": expr})
        with urllib.request.urlopen(f"{url}/api/v1/query?{q}", timeout=5) as r:
            result = json.load(r)["data"]["result"]
        if result or time.monotonic() > deadline:
            return result
        time.sleep(0.5)
