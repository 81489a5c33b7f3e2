"""The learner's training metrics: one JSON line per step in ``metrics.jsonl`` and, on request, a Prometheus
endpoint on 127.0.0.1."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from prometheus_client import CollectorRegistry, Gauge, start_http_server

from balancer.core import PHASES

# Metrics exported to Prometheus as phased_amp_learner_<name>.
EXPORTED = ("step", "env_steps", "w_task", "w_style", "weights_version", "ma_task", "ma_style",
            "task_reward_mean", "style_reward_mean", "disc_loss", "disc_agent_acc", "disc_demo_acc",
            "policy_loss", "value_loss", "episode_length_mean", "fall_rate", "env_steps_per_s", "policy_lag",
            "progress", "approx_kl", "clip_fraction", "explained_variance", "action_std", "policy_entropy",
            "action_mean_abs", "disc_agent_logit", "disc_demo_logit", "grad_penalty", "style_reward_zero_share",
            "sample_seconds", "learner_seconds",
            "actor_restarts")


class RunMetrics:
    def __init__(self, path: Path, metrics_host: str = "127.0.0.1", metrics_port: int | None = None):
        self.path = Path(path)
        self.registry = CollectorRegistry()
        self._gauges = {name: Gauge(f"phased_amp_learner_{name}", f"learner metric {name}",
                                    registry=self.registry) for name in EXPORTED}
        self._phase = Gauge("phased_amp_learner_phase", "1 for the balancer phase of the current step",
                            ["phase"], registry=self.registry)
        self.address = ""
        self._server = None
        if metrics_port is not None:
            server, _thread = start_http_server(metrics_port, addr=metrics_host, registry=self.registry)
            self._server = server
            self.address = f"{metrics_host}:{server.server_port}"
        self._file = open(self.path, "a", buffering=1)  # only once the port is ours: a failure writes nothing

    def log(self, record: dict[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        self._file.write(json.dumps(clean, sort_keys=True) + "\n")
        for name, gauge in self._gauges.items():
            value = record.get(name)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                gauge.set(value)
        phase = record.get("phase")
        if isinstance(phase, str):
            for p in PHASES:
                self._phase.labels(phase=p).set(1.0 if p == phase else 0.0)

    def close(self) -> None:
        self._file.close()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """All records of a metrics.jsonl (a torn last line, from a crash, is skipped)."""
    records = []
    for line in Path(path).read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
