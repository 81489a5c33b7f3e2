"""Reward balancer: adapts the task/style reward weights of AMP training.

Data flow: rollout actors report raw mean |r_task| / |r_style| magnitudes
(``messages.RewardReport``) -> the balancer service (``core.RewardBalancer``)
-> weights broadcast (``messages.WeightsUpdate``) to the learner and actors.
``balancer.wire`` is the one msgpack codec used for every message.

Importing this package does not import Ray. The Ray service lives in
``balancer.service`` and must be imported explicitly.
"""
from . import wire
from .config import BalancerConfig, BalancerError
from .core import RewardBalancer, Weights
from .messages import RewardReport, WeightsUpdate

__all__ = [
    "BalancerConfig", "BalancerError", "RewardBalancer", "Weights",
    "RewardReport", "WeightsUpdate", "wire",
]
