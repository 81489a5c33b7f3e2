"""The reward balancer: EMA task/style weights from the actors' raw reward magnitudes (``core``, no Ray),
its configuration, and the Ray service with its Prometheus metrics (``service``, imported explicitly)."""
from protocol.records import RewardReport, Weights

from .config import BalancerConfig, BalancerError, BalancerLimitError
from .core import RewardBalancer

__all__ = ["BalancerConfig", "BalancerError", "BalancerLimitError", "RewardBalancer", "Weights", "RewardReport"]
