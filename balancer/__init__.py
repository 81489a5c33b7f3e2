"""The reward balancer: EMA task/style weights from the actors' raw reward magnitudes (``core``, no Ray),
its configuration, and the Ray service with its Prometheus metrics (``service``, imported explicitly)."""
from protocol.records import RewardReport, Weights

from .config import BalancerConfig, BalancerError
from .core import RewardBalancer

__all__ = ["BalancerConfig", "BalancerError", "RewardBalancer", "Weights", "RewardReport"]
