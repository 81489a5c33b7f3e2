"""deploy/grafana-dashboard.json and deploy/alerts.yml against a real Prometheus that scraped a short real
training run (the learner's endpoint, with each actor's figures, and the balancer's)."""
import json
import re
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest
from conftest import prometheus_query

from learner.app.config import preset_config
from learner.app.trainer import Trainer

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
ITERATIONS = 20  # the phased schedule: initial to step 3, transition 4-5, adaptive from step 6


def dashboard() -> dict:
    return json.loads((DEPLOY / "grafana-dashboard.json").read_text())


def panel_targets(dash: dict) -> list[tuple[str, str]]:
    return [(p["title"], t["expr"]) for p in dash["panels"] if p["type"] != "row" for t in p["targets"]]


def _range_query(url: str, expr: str, start: float, end: float) -> list:
    q = urllib.parse.urlencode({"query": expr, "start": start, "end": end, "step": 1})
    with urllib.request.urlopen(f"{url}/api/v1/query_range?{q}", timeout=5) as r:
        return json.load(r)["data"]["result"]


def _scrape(address: str) -> str:
    with urllib.request.urlopen(f"http://{address}/metrics", timeout=5) as r:
        return r.read().decode()


def _free_pair(free_port) -> int:
    """A port P with P + 1 free as well (the learner's and the balancer's metrics)."""
    import socket

    for _ in range(50):
        port = free_port()
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    pytest.fail("no two consecutive free ports on 127.0.0.1")


def test_dashboard_is_grafana_json_with_unique_ids_and_prometheus_targets():
    dash = dashboard()
    assert dash["uid"] and dash["title"] and dash["schemaVersion"] >= 30
    ids = [p["id"] for p in dash["panels"]]
    assert len(ids) == len(set(ids))
    assert [v["name"] for v in dash["templating"]["list"]] == ["datasource"]
    titles = " ".join(p["title"].lower() for p in dash["panels"])
    for wanted in ("reward weights", "rewards", "approx kl", "explained variance", "discriminator accuracy",
                   "discriminator logits", "per actor", "restarts", "phase"):
        assert wanted in titles, wanted
    for p in dash["panels"]:
        if p["type"] == "row":
            continue
        assert p["datasource"]["uid"] == "${datasource}" and p["targets"], p["title"]
        assert all(t["expr"].strip() for t in p["targets"]), p["title"]
    progress = next(p for p in dash["panels"] if p["title"].startswith("Progress and phase"))
    marks = [s["value"] for s in progress["fieldConfig"]["defaults"]["thresholds"]["steps"]]
    assert marks == [None, 0.2, 0.3]  # the phased schedule's boundaries


def test_every_panel_and_alert_has_data_from_a_real_training_run(ray_local, tmp_path, free_port, prometheus_server):
    """Train in three parts (before, across and after the phase boundaries), letting Prometheus scrape in
    between; then every panel expression of the dashboard returns data, the phase-change annotation finds
    the changes, the alert rules evaluate without error, every metric an alert reads is exported, and
    both endpoints pass `promtool check metrics`."""
    port = _free_pair(free_port)
    url = prometheus_server([f"127.0.0.1:{port}", f"127.0.0.1:{port + 1}"], rule_files=(DEPLOY / "alerts.yml",))
    cfg = preset_config("default", iterations=ITERATIONS, actors=2, envs_per_actor=4, horizon=16, update_interval=1,
                        out=str(tmp_path / "run"), checkpoint_every=1000, metrics_port=port)
    start = time.time()
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    try:
        for until in (3, 6, ITERATIONS):
            trainer.train(until=until)
            assert prometheus_query(url, f"phased_amp_learner_step >= {until - 1}"), until
            time.sleep(1.5)  # one more scrape of the same values: rates over two samples
        assert prometheus_query(url, "count(up == 1) == 2")
        end = time.time()

        missing = [(title, expr) for title, expr in panel_targets(dashboard()) if not prometheus_query(url, expr, 5)]
        assert not missing, missing
        annotations = [a for a in dashboard()["annotations"]["list"] if "expr" in a]
        assert annotations
        for a in annotations:
            changes = _range_query(url, a["expr"], start, end)
            assert sorted({s["metric"]["phase"] for s in changes}) == ["adaptive", "transition"], changes

        with urllib.request.urlopen(f"{url}/api/v1/rules", timeout=5) as r:
            rules = [rule for g in json.load(r)["data"]["groups"] for rule in g["rules"]]
        assert len(rules) >= 6
        assert all(rule["health"] == "ok" for rule in rules), [(r["name"], r.get("lastError")) for r in rules]

        exposition = {address: _scrape(address) for address in (f"127.0.0.1:{port}", f"127.0.0.1:{port + 1}")}
        exported = set(re.findall(r"^(phased_amp_\w+?)(?:\{| )", "\n".join(exposition.values()), re.M))
        read_by_alerts = set(re.findall(r"phased_amp_\w+", (DEPLOY / "alerts.yml").read_text()))
        assert read_by_alerts and read_by_alerts <= exported, read_by_alerts - exported
        assert {"phased_amp_actor_env_steps_total", "phased_amp_actor_restarts_total"} <= exported
        actors = set(re.findall(r'phased_amp_actor_env_steps_per_second\{actor="([^"]+)"\}', exposition[f"127.0.0.1:{port}"]))
        assert actors == {"actor-0", "actor-1"}
        promtool = shutil.which("promtool")
        assert promtool, "promtool is missing: `make test` installs Debian's prometheus package"
        for address, text in exposition.items():
            check = subprocess.run([promtool, "check", "metrics"], input=text, capture_output=True, text=True)
            assert check.returncode == 0 and not (check.stdout + check.stderr).strip(), (address, check.stdout + check.stderr)
    finally:
        trainer.close()
