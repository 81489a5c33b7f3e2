"""The learner's Prometheus endpoint, scraped by a real Prometheus on loopback."""
from conftest import prometheus_query

from learner.app.monitoring import RunMetrics, read_metrics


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
