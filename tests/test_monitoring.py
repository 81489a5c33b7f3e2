"""The learner's Prometheus endpoint (its figures and each rollout actor's), scraped by a real Prometheus
on loopback; the learner's and the balancer's metric names checked by promtool."""
import shutil
import subprocess
import urllib.request

import numpy as np
from conftest import prometheus_query

from balancer.config import BalancerConfig
from balancer.core import RewardBalancer
from balancer.metrics import REJECT_REASONS, BalancerMetrics
from learner.app.monitoring import GAUGES, RUN_TOTALS, STEP_COUNTS, RunMetrics, read_metrics


def test_learner_metrics_scraped_by_prometheus(tmp_path, free_port, prometheus_server):
    metrics = RunMetrics(tmp_path / "metrics.jsonl", metrics_port=free_port())
    try:
        metrics.log({"step": 41, "w_task": 0.3125, "w_style": 0.6875, "phase": "adaptive", "fall_rate": float("nan")})
        url = prometheus_server([metrics.address])
        result = prometheus_query(url, "phased_amp_learner_w_task")
        assert result and float(result[0]["value"][1]) == 0.3125
        phase = prometheus_query(url, 'phased_amp_learner_phase{phase="adaptive"}')
        assert float(phase[0]["value"][1]) == 1.0
        step = prometheus_query(url, "phased_amp_learner_step")
        assert float(step[0]["value"][1]) == 41
    finally:
        metrics.close()
    records = read_metrics(tmp_path / "metrics.jsonl")
    assert records == [{"step": 41, "w_task": 0.3125, "w_style": 0.6875, "phase": "adaptive", "fall_rate": None}]


def _batch(actor_id, steps, seconds, episodes, length_sum, falls):
    return {"actor_id": actor_id, "task_rewards": np.zeros((steps // 4, 4), np.float32), "sample_seconds": seconds,
            "episodes": {"episodes": float(episodes), "length_sum": float(length_sum), "falls": float(falls)}}


def test_each_actors_figures_are_exported_with_an_actor_label(tmp_path):
    metrics = RunMetrics(tmp_path / "metrics.jsonl")
    try:
        metrics.log({"step": 0, "env_steps": 96}, [_batch("actor-0", 64, 0.5, 2, 30, 1), _batch("actor-1", 32, 0.25, 0, 0, 0)])
        metrics.log({"step": 1, "env_steps": 192}, [_batch("actor-0", 64, 0.25, 1, 20, 1), _batch("actor-1", 32, 0.5, 1, 12, 0)])
        metrics.actor_restarted("actor-1")
        metrics.actor_restarted("actor-2")  # recreated before its first batch: counted all the same
        value = lambda name, **labels: metrics.registry.get_sample_value(name, labels or None)
        assert value("phased_amp_actor_env_steps_total", actor="actor-0") == 128
        assert value("phased_amp_actor_env_steps_total", actor="actor-1") == 64
        assert value("phased_amp_actor_env_steps_per_second", actor="actor-0") == 256  # its last batch: 64 / 0.25 s
        assert value("phased_amp_actor_env_steps_per_second", actor="actor-1") == 64
        assert value("phased_amp_actor_episodes_total", actor="actor-0") == 3
        assert value("phased_amp_actor_falls_total", actor="actor-0") == 2
        assert value("phased_amp_actor_episode_steps_total", actor="actor-1") == 12
        assert value("phased_amp_actor_episode_length_mean", actor="actor-0") == 20  # last batch: one episode of 20
        assert value("phased_amp_actor_episode_length_mean", actor="actor-1") == 12
        assert value("phased_amp_actor_sample_seconds", actor="actor-1") == 0.5
        assert value("phased_amp_actor_restarts_total", actor="actor-0") == 0  # exported from 0
        assert value("phased_amp_actor_restarts_total", actor="actor-1") == 1
        assert value("phased_amp_actor_restarts_total", actor="actor-2") == 1
        assert value("phased_amp_learner_env_steps_total") == 192
    finally:
        metrics.close()


def test_run_totals_are_counters_that_start_from_the_resumed_total(tmp_path):
    """A resumed run's env_steps (a run total in metrics.jsonl) becomes a counter that starts at the saved
    total and grows by each step's difference; a total that did not grow leaves it alone."""
    metrics = RunMetrics(tmp_path / "metrics.jsonl")
    try:
        value = lambda name: metrics.registry.get_sample_value(name)
        assert value("phased_amp_learner_env_steps_total") == 0
        metrics.log({"step": 40, "env_steps": 4096 * 41, "balancer_restarts": 1, "episodes": 3.0})
        assert value("phased_amp_learner_env_steps_total") == 4096 * 41
        metrics.log({"step": 41, "env_steps": 4096 * 42, "balancer_restarts": 1, "episodes": 2.0})
        assert value("phased_amp_learner_env_steps_total") == 4096 * 42
        assert value("phased_amp_learner_balancer_restarts_total") == 1
        assert value("phased_amp_learner_actor_restarts_total") == 0
        assert value("phased_amp_learner_episodes_total") == 5
        metrics.log({"step": 42, "env_steps_per_s": 5120.0, "disc_agent_acc": 0.75, "progress": 0.25})
        assert value("phased_amp_learner_env_steps_per_second") == 5120
        assert value("phased_amp_learner_disc_agent_accuracy") == 0.75
        assert value("phased_amp_learner_progress_ratio") == 0.25
    finally:
        metrics.close()


def test_metric_names_pass_promtool_check_metrics(tmp_path, free_port):
    """What a scrape of the learner's and the balancer's endpoints returns has no promtool lint finding
    (units spelled out, `_total` on counters, help on every metric)."""
    promtool = shutil.which("promtool")
    assert promtool, "promtool is missing: `make test` installs Debian's prometheus package"
    record = {key: 0.5 for key in [m.key for m in GAUGES + RUN_TOTALS + STEP_COUNTS]}
    record.update(learner_rss_mb=0.5, learner_peak_rss_mb=0.5, actor_rss_mb_each=[0.5], actor_peak_rss_mb_each=[0.5])
    metrics = RunMetrics(tmp_path / "metrics.jsonl", metrics_port=free_port())
    balancer = BalancerMetrics()
    try:
        metrics.log({**record, "phase": "adaptive"}, [_batch("actor-0", 64, 0.5, 2, 30, 1)])
        metrics.actor_restarted("actor-0")
        balancer.update_from(RewardBalancer(BalancerConfig()))
        for reason in REJECT_REASONS:
            balancer.count_rejected(reason)
        balancer.serve(port=free_port())
        host, port = balancer.address
        for address in (metrics.address, f"{host}:{port}"):
            with urllib.request.urlopen(f"http://{address}/metrics", timeout=5) as r:
                text = r.read().decode()
            assert "phased_amp_" in text
            check = subprocess.run([promtool, "check", "metrics"], input=text, capture_output=True, text=True)
            assert check.returncode == 0 and not (check.stdout + check.stderr).strip(), check.stdout + check.stderr
    finally:
        metrics.close()
        balancer.close()


def test_promtool_flags_an_abbreviated_unit():
    """The check above can fail: promtool reports the name this project used to export."""
    text = "# HELP phased_amp_learner_env_steps_per_s x\n# TYPE phased_amp_learner_env_steps_per_s gauge\n" \
           "phased_amp_learner_env_steps_per_s 1\n"
    check = subprocess.run([shutil.which("promtool"), "check", "metrics"], input=text, capture_output=True, text=True)
    assert "abbreviated units" in check.stdout + check.stderr
